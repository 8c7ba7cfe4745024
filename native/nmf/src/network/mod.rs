//! The Neural Mesh Flow network (Gupta & Chandraker, NeurIPS 2020), one model in one folder.
//!
//! One struct per part of the official network, each built from a `VarBuilder` whose names
//! match the official state_dict keys: `Encoder` (PointNet), `OdeFunc` (the conditioned
//! dynamics), `NodeBlock` (one solve), `DeformBlock` (two solves), `InstanceNorm`, tied
//! together by [`NeuralMeshFlow`]. [`config`] gives the widths and [`checkpoint`] reads the
//! authors' torch checkpoints and this project's safetensors.
pub mod checkpoint;
pub mod config;
pub(crate) mod deform_block;
pub(crate) mod encoder;
pub(crate) mod instance_norm;
pub mod model;
pub(crate) mod node_block;
pub(crate) mod ode_func;

pub use config::NmfConfig;
pub use model::{FlowOutput, NeuralMeshFlow, ProgressSpan, Solver, PAPER_TOLERANCE};
pub use node_block::Dynamics;
