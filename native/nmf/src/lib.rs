//! meshflow-nmf: Neural Mesh Flow (Gupta & Chandraker, NeurIPS 2020) on candle, CPU.
//!
//! One struct per part of the official network, each built from a `VarBuilder` whose names
//! match the official state_dict keys: [`encoder::Encoder`], [`ode_func::OdeFunc`],
//! [`node_block::NodeBlock`], [`deform_block::DeformBlock`], [`instance_norm::InstanceNorm`],
//! tied together by [`model::NeuralMeshFlow`]. [`checkpoint`] reads the authors' torch
//! checkpoints and this project's safetensors; [`reconstruct`] is the user-facing path
//! (normalise, run, map back, certify with the mesh checker). [`ode`] holds the
//! torchdiffeq-exact solvers and [`dynamics_kernel`] the fused CPU evaluator of the dynamics.
pub mod checkpoint;
pub mod config;
pub mod deform_block;
pub mod dynamics_kernel;
pub mod encoder;
pub mod error;
pub mod fit;
pub mod instance_norm;
pub mod model;
pub mod node_block;
pub mod ode;
pub mod ode_func;
pub mod reconstruct;
pub mod svr;
pub mod template;
pub mod train;

pub use config::NmfConfig;
pub use error::{NmfError, Result};
pub use fit::{fit, Fit, FitOptions, FitStats};
pub use model::{FlowOutput, NeuralMeshFlow, Solver};
pub use node_block::Dynamics;
pub use reconstruct::{reconstruct, Reconstruction, ReconstructOptions};
pub use template::Template;
