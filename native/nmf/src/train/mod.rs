//! Training NMF on the CPU with candle autograd (the authors' training: docs/nmf-training.md).
//!
//! - [`dataset`]: the built point set (`.cache/data/points/<id>.npy`, f16 x y z nx ny nz) by split.
//! - [`flow`]: the differentiable, batched forward pass through the same network structs the
//!   inference engine uses ([`crate::NeuralMeshFlow`]), integrated by [`rk4`].
//! - [`rk4`]: fixed-step Kutta 3/8 RK4 on tensors, the same scheme as [`crate::ode`]'s `rk4`
//!   (torchdiffeq `method='rk4'`), so a model trained with `steps` runs identically at
//!   inference under `Solver::Rk4 { steps }`; gradients are exact for the discretised flow.
//! - [`surface_sampling`]: area-weighted points on a deformed mesh, differentiable in the vertices.
//! - [`chamfer`]: the paper's Chamfer loss (squared L2, mean per direction, summed).
//! - [`adam`]: Adam whose moments can be checkpointed; the seedable RNG
//!   ([`meshflow_mesh::rng::SplitMix64`]) has its state saved too, so an interrupted run resumes exactly.
//! - [`run_dir`]: checkpoints with an atomic `latest`, `best/`, JSON, the seeded epoch order
//!   (shared with the single-view trainer).
//! - [`engine_step`]: the step's gradient through the fit engine's hand-written backward
//!   (the default [`trainer::TrainBackend`]), the encoder's share by candle.
//! - [`training`]: the one training loop, shared with the single-view trainer: seeded
//!   batches and draws, Adam with step-decay learning rate, CSV logs, validation and `best/`,
//!   checkpoints and resume; each model brings a [`training::TrainingTask`].
//! - [`trainer`]: NMF's task: loss 1·L_v + 2·L_p1 + 7·L_p2 over 10 (engine or autograd),
//!   validation Chamfer of M_p0 and M_p2.
pub mod adam;
pub mod chamfer;
pub mod dataset;
pub mod engine_step;
pub mod flow;
pub mod rk4;
pub(crate) mod run_dir;
pub mod surface_sampling;
pub mod trainer;
pub mod training;

pub use trainer::{TrainConfig, Trainer};
