//! Neural Mesh Flow: `Model(path)`, `reconstruct(model, points, ...)` and
//! `fit(model, points, ...)` (per-shape fitting, then the same certified reconstruction).
use std::path::PathBuf;
use std::sync::Arc;

use meshflow_mesh::PointCloud;
use meshflow_nmf::network::checkpoint::{self, LoadedCheckpoint};
use meshflow_nmf::fit::{fit as fit_points, FitOptions, DEFAULT_TIME_BUDGET};
use meshflow_nmf::reconstruct::{reconstruct as reconstruct_points, ReconstructOptions, Reconstruction};
use meshflow_nmf::{NeuralMeshFlow, Solver, Template};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert;
use crate::errors::{guarded, nmf_error, run_detached, value_error};
use crate::mesh_api::report_dict;
use crate::progress::PyProgress;
use crate::threads;

/// Model(path): NMF weights, loaded once and shared by every `reconstruct` call:
/// this project's `.safetensors` (with its `.json` config) or the authors' torch checkpoint.
#[pyclass(module = "meshflow_native", name = "Model", frozen)]
pub struct PyModel {
    pub(crate) inner: Arc<NeuralMeshFlow>,
    /// The loaded tensors (sharing storage with `inner`), which `fit` copies and optimises.
    weights: Arc<LoadedCheckpoint>,
    #[pyo3(get)]
    path: PathBuf,
}

#[pymethods]
impl PyModel {
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let (model, weights) = run_detached(py, || {
            let weights = checkpoint::load(&path).map_err(nmf_error)?;
            let model = NeuralMeshFlow::from_tensors(&weights.config, weights.tensors.clone()).map_err(nmf_error)?;
            Ok((model, weights))
        })?;
        Ok(PyModel { inner: Arc::new(model), weights: Arc::new(weights), path })
    }

    fn __repr__(&self) -> String {
        format!("Model({:?})", self.path.display().to_string())
    }
}

/// The arguments `reconstruct` and `fit` share, checked.
struct Common {
    cloud: PointCloud,
    options: ReconstructOptions,
    progress: Arc<meshflow_mesh::progress::Progress>,
    threads: usize,
}

fn common_arguments(
    points: &Bound<'_, PyAny>,
    template_level: i64,
    rtol: Option<f64>,
    progress: Option<&Bound<'_, PyProgress>>,
    threads: i64,
    max_certification_rounds: i64,
    seed: u64,
) -> PyResult<Common> {
    let level = u32::try_from(template_level)
        .map_err(|_| value_error(format!("template_level must be 0 or more, got {template_level}")))?;
    let rounds = convert::count_in("max_certification_rounds", max_certification_rounds, 0, 20)?;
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
    let progress = match progress {
        Some(p) => p.get().inner.clone(),
        None => Arc::new(meshflow_mesh::progress::Progress::new()),
    };
    Ok(Common { cloud, options, progress, threads })
}

/// The reconstruction's serialised summary (the CLI's `--json` fields) as a dict, with the
/// mesh as numpy arrays, the UVs, and the report's defect index arrays.
pub(crate) fn reconstruction_dict<'py>(py: Python<'py>, result: &Reconstruction) -> PyResult<Bound<'py, PyDict>> {
    let dict = convert::mesh_dict(py, &result.mesh)?;
    let summary = convert::json_to_py(py, &result.to_json())?;
    let summary = summary.cast_into::<PyDict>().map_err(|_| value_error("the reconstruction summary is not a JSON object"))?;
    for (key, value) in summary.iter() {
        dict.set_item(key, value)?;
    }
    dict.set_item("uvs", convert::pairs_array(py, &result.uvs)?)?;
    dict.set_item("report", report_dict(py, &result.report)?)?;
    Ok(dict)
}

/// preview(model, points, template_level=4, rtol=None, progress=None, threads=0,
///         max_certification_rounds=3, seed=0) -> dict
///
/// The pretrained network alone, an instant genus-0 preview; the default path, the fitted
/// surface, is `reconstruct` (`surface_api.rs`).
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
pub fn preview<'py>(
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
    guarded(|| {
        let c = common_arguments(points, template_level, rtol, progress, threads, max_certification_rounds, seed)?;
        let model = model.get().inner.clone();
        let result = run_detached(py, || {
            threads::run(c.threads, || reconstruct_points(&model, &c.cloud, &c.options, &c.progress))?.map_err(nmf_error)
        })?;
        reconstruction_dict(py, &result)
    })
}

/// fit(model, points, time_budget=30.0, max_iterations=None, learning_rate=None,
///     template_level=4, rtol=None, progress=None, threads=0, max_certification_rounds=3,
///     seed=0) -> dict
///
/// Per-shape fitting: optimise the model's flow (a copy; `model` is unchanged) on this one
/// cloud for at most `time_budget` seconds and `max_iterations` steps (whichever ends first),
/// then reconstruct and certify with the fitted flow exactly as `reconstruct` does. The
/// `Progress` fraction advances every step and `cancel()` raises `Cancelled`.
/// Returns `reconstruct`'s dict plus "fit": {"iterations", "seconds", "chamfer_before",
/// "chamfer_after" (Chamfer-L2 of 10,000 output-surface samples and input points in the
/// input's unit sphere, pretrained vs fitted), "improvement_per_second", "loss_first",
/// "loss_last", "stopped_by" ("time budget" | "iteration budget"), "total_seconds"}.
#[pyfunction]
#[pyo3(signature = (model, points, time_budget = DEFAULT_TIME_BUDGET, max_iterations = None,
                    learning_rate = None, template_level = 4, rtol = None, progress = None,
                    threads = 0, max_certification_rounds = 3, seed = 0))]
#[allow(clippy::too_many_arguments)]
pub fn fit<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyModel>,
    points: &Bound<'py, PyAny>,
    time_budget: f64,
    max_iterations: Option<i64>,
    learning_rate: Option<f64>,
    template_level: i64,
    rtol: Option<f64>,
    progress: Option<&Bound<'py, PyProgress>>,
    threads: i64,
    max_certification_rounds: i64,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    guarded(|| {
        let c = common_arguments(points, template_level, rtol, progress, threads, max_certification_rounds, seed)?;
        let max_iterations = match max_iterations {
            None => usize::MAX,
            Some(n) => usize::try_from(n)
                .ok()
                .filter(|&n| n >= 1)
                .ok_or_else(|| value_error(format!("max_iterations must be at least 1, got {n}")))?,
        };
        let mut options = FitOptions { reconstruct: c.options, time_budget, max_iterations, seed, ..FitOptions::default() };
        if let Some(rate) = learning_rate {
            options.learning_rate = rate;
        }
        let weights = model.get().weights.clone();
        let fitted = run_detached(py, || {
            threads::run(c.threads, || fit_points(&weights, &c.cloud, &options, &c.progress))?.map_err(nmf_error)
        })?;
        let dict = reconstruction_dict(py, &fitted.reconstruction)?;
        let stats = serde_json::to_value(&fitted.stats).map_err(|e| value_error(format!("fit statistics: {e}")))?;
        dict.set_item("fit", convert::json_to_py(py, &stats)?)?;
        Ok(dict)
    })
}
