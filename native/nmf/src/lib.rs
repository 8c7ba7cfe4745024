//! meshflow-nmf: Neural Mesh Flow (Gupta & Chandraker, NeurIPS 2020) on candle, CPU.
//!
//! [`network`] holds the network, one struct per part of the official model with names equal
//! to the official state_dict keys, tied together by [`NeuralMeshFlow`], and the checkpoint
//! reader (the authors' torch checkpoints and this project's safetensors); [`reconstruct`] is the user-facing path
//! (normalise, run, map back, certify with the mesh checker). [`ode`] holds the
//! torchdiffeq-exact solvers and [`kernel`] the fused CPU evaluator of the dynamics.
pub mod kernel;
pub mod error;
pub mod fit;
pub mod network;
pub mod ode;
pub mod reconstruct;
pub mod svr;
pub mod template;
pub mod train;

pub use error::{NmfError, Result};
pub use fit::{fit, Fit, FitOptions, FitStats};
pub use network::{Dynamics, FlowOutput, NeuralMeshFlow, NmfConfig, Solver};
pub use reconstruct::{reconstruct, Reconstruction, ReconstructOptions};
pub use template::Template;
