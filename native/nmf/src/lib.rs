//! (in progress)
pub mod dynamics_kernel;
pub mod ode;
