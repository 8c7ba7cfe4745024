//! Neural Mesh Flow: `Model(path)` and `reconstruct(model, points, ...)`.
use std::path::PathBuf;
use std::sync::Arc;

use meshflow_nmf::reconstruct::{reconstruct as reconstruct_points, ReconstructOptions};
use meshflow_nmf::{NeuralMeshFlow, NmfError, Solver, Template};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert;
use crate::errors::{mesh_error, run_detached, value_error, Cancelled, MeshflowError};
use crate::mesh_api::report_dict;
use crate::progress::PyProgress;
use crate::threads;

fn nmf_error(err: NmfError) -> PyErr {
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
        NmfError::Cancelled => Cancelled::new_err("reconstruction cancelled"),
        NmfError::Ode(_) | NmfError::Candle(_) => MeshflowError::new_err(err.to_string()),
    }
}

/// Model(path): NMF weights, loaded once and shared by every `reconstruct` call:
/// this project's `.safetensors` (with its `.json` config) or the authors' torch checkpoint.
#[pyclass(module = "meshflow_native", name = "Model", frozen)]
pub struct PyModel {
    inner: Arc<NeuralMeshFlow>,
    #[pyo3(get)]
    path: PathBuf,
}

#[pymethods]
impl PyModel {
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let model = run_detached(py, || NeuralMeshFlow::load(&path).map_err(nmf_error))?;
        Ok(PyModel { inner: Arc::new(model), path })
    }

    fn __repr__(&self) -> String {
        format!("Model({:?})", self.path.display().to_string())
    }
}

/// reconstruct(model, points, template_level=4, rtol=None, progress=None, threads=0,
///             max_certification_rounds=3, seed=0) -> dict
///
/// A manifold mesh from a point cloud (float32/float64 [N,3]): the template icosphere
/// carried onto the points by the model's flows, in the points' coordinates, certified by
/// the exact checker (re-solved with a stricter solver when the first solve folds).
/// `rtol` sets dopri5's rtol = atol (default: the paper's 1e-5). With a `Progress`, the
/// fraction advances and `cancel()` stops the job with `Cancelled`.
/// Returns {"vertices", "faces", "uvs" (float32 [V,2] sphere UVs, one per template vertex),
/// "certified", "certification_rounds", "defects" (reasons certification failed),
/// "report" (the checker's dict), "nfe", "timings_ms", "centre", "scale"}.
#[pyfunction]
#[pyo3(signature = (model, points, template_level = 4, rtol = None, progress = None, threads = 0,
                    max_certification_rounds = 3, seed = 0))]
#[allow(clippy::too_many_arguments)]
pub fn reconstruct<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyModel>,
    points: &Bound<'py, PyAny>,
    template_level: i64,
    rtol: Option<f64>,
    progress: Option<&Bound<'py, PyProgress>>,
    threads: i64,
    max_certification_rounds: i64,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let level = u32::try_from(template_level)
        .map_err(|_| value_error(format!("template_level must be 0 or more, got {template_level}")))?;
    let rounds = usize::try_from(max_certification_rounds)
        .ok()
        .filter(|&r| r <= 20)
        .ok_or_else(|| value_error(format!("max_certification_rounds must be between 0 and 20, got {max_certification_rounds}")))?;
    let threads = threads::validate(threads)?;
    let cloud = convert::point_cloud(points)?;
    if cloud.is_empty() {
        return Err(value_error("points is empty: reconstruction needs at least one point"));
    }
    let template = Template::icosphere(level).map_err(nmf_error)?;
    let mut options = ReconstructOptions { template, seed, max_certification_rounds: rounds, ..ReconstructOptions::default() };
    if let Some(rtol) = rtol {
        if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
            return Err(value_error(format!("rtol must be in (0, 1), got {rtol}")));
        }
        options.solver = Solver::Dopri5 { rtol, atol: rtol, official_norm: true };
    }
    let model = model.get().inner.clone();
    let progress = match progress {
        Some(p) => p.get().inner.clone(),
        None => Arc::new(meshflow_mesh::progress::Progress::new()),
    };
    let result = run_detached(py, || {
        threads::run(threads, || reconstruct_points(&model, &cloud, &options, &progress))?.map_err(nmf_error)
    })?;

    let dict = convert::mesh_dict(py, &result.mesh)?;
    dict.set_item("uvs", convert::pairs_array(py, &result.uvs)?)?;
    dict.set_item("certified", result.certified)?;
    dict.set_item("certification_rounds", result.certification_rounds)?;
    dict.set_item("defects", result.defects().to_vec())?;
    dict.set_item("report", report_dict(py, &result.report)?)?;
    dict.set_item("nfe", result.nfe())?;
    let timings = PyDict::new(py);
    timings.set_item("prepare", result.timings.prepare_ms)?;
    timings.set_item("forward", result.timings.forward_ms)?;
    timings.set_item("check", result.timings.check_ms)?;
    timings.set_item("total", result.timings.total_ms)?;
    dict.set_item("timings_ms", timings)?;
    dict.set_item("centre", result.centre.to_array().to_vec())?;
    dict.set_item("scale", result.scale)?;
    Ok(dict)
}
