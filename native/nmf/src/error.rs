//! One error type for the NMF engine. Every variant says what is wrong in words a user
//! can act on (which file, which tensor, which input); the CLI prints it on one line
//! and the Python layer maps it to an exception. Nothing in this crate panics on bad input.
use std::path::PathBuf;

use meshflow_mesh::progress::Cancelled;
use meshflow_mesh::MeshError;

use crate::ode::OdeError;

#[derive(Debug, thiserror::Error)]
pub enum NmfError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, #[source] source: std::io::Error },
    #[error("cannot write {path}: {source}")]
    Write { path: PathBuf, #[source] source: std::io::Error },
    /// The file as a whole is unusable (unknown format, truncated container, bad header).
    #[error("checkpoint {path}: {message}")]
    Checkpoint { path: PathBuf, message: String },
    /// One tensor of a checkpoint is missing or has the wrong shape or dtype.
    #[error("checkpoint {path}: tensor `{key}` {message}")]
    Tensor { path: PathBuf, key: String, message: String },
    #[error("invalid model config: {0}")]
    Config(String),
    #[error("invalid template: {0}")]
    Template(String),
    #[error("invalid input: {0}")]
    Input(String),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("ODE solve failed: {0}")]
    Ode(#[from] OdeError),
    #[error("tensor computation failed: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("cancelled by the user")]
    Cancelled,
}

impl From<Cancelled> for NmfError {
    fn from(_: Cancelled) -> Self {
        NmfError::Cancelled
    }
}

pub type Result<T> = std::result::Result<T, NmfError>;
