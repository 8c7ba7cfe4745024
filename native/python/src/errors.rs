//! Mapping from the core's errors to Python exceptions, and the guard that keeps a
//! Rust panic from ever reaching Python as anything but a `MeshflowError`.
use std::panic::{catch_unwind, AssertUnwindSafe};

use meshflow_mesh::MeshError;
use meshflow_nmf::NmfError;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;

pyo3::create_exception!(
    meshflow_native,
    MeshflowError,
    pyo3::exceptions::PyRuntimeError,
    "An error inside meshflow's native core that is not about the caller's input."
);
pyo3::create_exception!(
    meshflow_native,
    Cancelled,
    MeshflowError,
    "The job stopped because Progress.cancel() was called."
);

/// Bad arguments: wrong shape, dtype, NaN, indices out of range.
pub fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

pub fn mesh_error(err: MeshError) -> PyErr {
    match err {
        MeshError::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(err.to_string())
        }
        MeshError::Io { .. } => PyOSError::new_err(err.to_string()),
        // A file that exists but is not a mesh we can read: still "cannot read this file".
        MeshError::Parse { .. } | MeshError::UnsupportedFormat(_) => PyOSError::new_err(err.to_string()),
        MeshError::Invalid(message) => PyValueError::new_err(message),
        MeshError::NoClosedSurface(_) => PyValueError::new_err(err.to_string()),
        MeshError::Cancelled => Cancelled::new_err("cancelled"),
    }
}

/// The message of a caught panic, as the `MeshflowError` it becomes.
fn panic_error(payload: Box<dyn std::any::Any + Send>) -> PyErr {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".to_string());
    MeshflowError::new_err(format!("internal error in meshflow_native (please report): {what}"))
}

/// Runs the whole body of an entry point (argument conversion, the native call, the
/// result's conversion back to Python) and turns a panic anywhere in it into
/// `MeshflowError`. Without it a panic in a conversion would reach Python as pyo3's
/// `PanicException`, a `BaseException` that `except Exception` does not catch.
pub fn guarded<T>(body: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    catch_unwind(AssertUnwindSafe(body)).unwrap_or_else(|payload| Err(panic_error(payload)))
}

/// Runs `job` without the GIL and turns a panic into `MeshflowError`, so that no input,
/// however broken, can abort Blender.
pub fn run_detached<T, F>(py: Python<'_>, job: F) -> PyResult<T>
where
    T: Send,
    F: FnOnce() -> PyResult<T> + Send,
{
    py.detach(|| catch_unwind(AssertUnwindSafe(job)).unwrap_or_else(|payload| Err(panic_error(payload))))
}

/// The NMF engine's errors: missing file, unusable model file (OSError), bad input
/// (ValueError), cancellation, and internal failures (MeshflowError).
pub fn nmf_error(err: NmfError) -> PyErr {
    match err {
        NmfError::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(err.to_string())
        }
        NmfError::Io { .. } | NmfError::Write { .. } => PyOSError::new_err(err.to_string()),
        // A file that is not a usable model: "cannot read this model file".
        NmfError::Checkpoint { .. } | NmfError::Tensor { .. } | NmfError::Config(_) => {
            PyOSError::new_err(err.to_string())
        }
        NmfError::Input(_) | NmfError::Template(_) => PyValueError::new_err(err.to_string()),
        NmfError::Mesh(mesh) => mesh_error(mesh),
        NmfError::Cancelled | NmfError::Ode(meshflow_nmf::ode::OdeError::Cancelled { .. }) => Cancelled::new_err("cancelled"),
        NmfError::Ode(_) | NmfError::Candle(_) => MeshflowError::new_err(err.to_string()),
    }
}
