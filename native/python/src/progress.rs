//! `meshflow_native.Progress`: the core's lock-free progress/cancel flag, shared between
//! a worker thread running a native call (GIL released) and the UI that polls it.
use std::sync::Arc;

use pyo3::prelude::*;

#[pyclass(module = "meshflow_native", name = "Progress", frozen)]
pub struct PyProgress {
    pub inner: Arc<meshflow_mesh::progress::Progress>,
}

#[pymethods]
impl PyProgress {
    #[new]
    fn new() -> Self {
        PyProgress { inner: Arc::new(meshflow_mesh::progress::Progress::new()) }
    }

    /// Completion of the running job in [0, 1].
    #[getter]
    fn fraction(&self) -> f32 {
        self.inner.fraction()
    }

    /// Ask the running job to stop at its next checkpoint; it then raises `Cancelled`.
    fn cancel(&self) {
        self.inner.cancel();
    }

    #[getter]
    fn cancelled(&self) -> bool {
        self.inner.is_cancelled()
    }

    fn __repr__(&self) -> String {
        format!("Progress(fraction={:.3}, cancelled={})", self.inner.fraction(), self.inner.is_cancelled())
    }
}
