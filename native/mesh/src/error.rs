//! One error type for the mesh core. Every variant names the problem in words an
//! artist can act on; the CLI prints it on one line and the Python layer maps it
//! to an exception.
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, #[source] source: std::io::Error },
    #[error("{format} parse error{}: {message}", .location.as_ref().map(|l| format!(" at {l}")).unwrap_or_default())]
    Parse { format: &'static str, location: Option<String>, message: String },
    #[error("unsupported file type {0:?} (expected .obj, .ply, .stl, .xyz, .npy)")]
    UnsupportedFormat(String),
    #[error("invalid mesh: {0}")]
    Invalid(String),
    /// The points are finite but bound no volume (one point, a line, a flat or open
    /// patch): there is no closed surface to build, so no mesh is returned.
    #[error("the points support no closed surface: {0}")]
    NoClosedSurface(String),
    /// A long job saw `Progress::cancel` and stopped; nothing was produced.
    #[error("cancelled by the user")]
    Cancelled,
}

impl From<crate::progress::Cancelled> for MeshError {
    fn from(_: crate::progress::Cancelled) -> Self {
        MeshError::Cancelled
    }
}

impl MeshError {
    pub fn parse(format: &'static str, message: impl Into<String>) -> Self {
        MeshError::Parse { format, location: None, message: message.into() }
    }
    pub fn parse_at(format: &'static str, location: impl Into<String>, message: impl Into<String>) -> Self {
        MeshError::Parse { format, location: Some(location.into()), message: message.into() }
    }
}

pub type Result<T> = std::result::Result<T, MeshError>;
