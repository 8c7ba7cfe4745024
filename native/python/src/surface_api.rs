//! `reconstruct(points, ...)`: the default path, the fitted surface
//! ([`meshflow_mesh::surface::reconstruct_surface`]): a template with the chosen topology
//! carried onto the points by a certified flow. The network alone is `preview`.
use std::sync::Arc;

use meshflow_mesh::progress::Progress;
use meshflow_mesh::surface::{reconstruct_surface, SurfaceOptions, TopologyChoice, DEFAULT_FACES, DEFAULT_TIME_BUDGET};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::convert;
use crate::errors::{guarded, mesh_error, run_detached, value_error};
use crate::mesh_api::report_dict;
use crate::progress::PyProgress;
use crate::threads;

/// The `template` argument: a (vertices, faces) pair or a dict with those keys.
fn template_mesh(template: &Bound<'_, PyAny>) -> PyResult<meshflow_mesh::Mesh> {
    if let Ok(dict) = template.cast::<PyDict>() {
        let get = |key: &str| {
            dict.get_item(key)?.ok_or_else(|| value_error(format!("template dict has no {key:?} entry")))
        };
        return convert::mesh(&get("vertices")?, &get("faces")?);
    }
    if let Ok(pair) = template.cast::<PyTuple>() {
        if pair.len() == 2 {
            return convert::mesh(&pair.get_item(0)?, &pair.get_item(1)?);
        }
    }
    Err(value_error("template must be a (vertices, faces) pair or a dict with \"vertices\" and \"faces\""))
}

/// reconstruct(points, *, faces=5000, topology="auto", template=None, close_gaps=None,
///             time_budget=8.0, progress=None, threads=0, seed=0) -> dict
///
/// A certified closed mesh of the shape of `points` (float32/float64 [N, 3], any units).
/// `topology`: "auto" (the genus and shells the points support) or "sphere" (genus 0 from
/// the icosphere: one vertex order and sphere UVs for every result); `template`: the
/// caller's own closed mesh of any genus instead, as (vertices, faces) or a dict with
/// them. `faces`: face budget. `close_gaps` (auto): gaps and holes narrower than this
/// width are closed (default from the point spacing). `time_budget`: seconds for the flow.
/// With a `Progress`, the fraction advances and `cancel()` raises `Cancelled`.
/// Returns {"vertices", "faces", "uvs" (float32 [V, 2], sphere topology only, else None),
/// "certified" (always True: nothing uncertified is returned), "surface" (genus, shells,
/// genus_reason, stages, quality, timings, template report), "report" (the checker's dict)}.
/// Bad input (too few points, points on a line or plane, a template that is not closed)
/// raises ValueError naming the problem.
#[pyfunction]
#[pyo3(signature = (points, *, faces = DEFAULT_FACES as i64, topology = "auto", template = None, close_gaps = None,
                    time_budget = DEFAULT_TIME_BUDGET, progress = None, threads = 0, seed = 0))]
#[allow(clippy::too_many_arguments)]
pub fn reconstruct<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    faces: i64,
    topology: &str,
    template: Option<&Bound<'py, PyAny>>,
    close_gaps: Option<f64>,
    time_budget: f64,
    progress: Option<&Bound<'py, PyProgress>>,
    threads: i64,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    // The whole body, conversion included, under the panic guard.
    guarded(|| {
        let faces = usize::try_from(faces).map_err(|_| value_error(format!("faces must be positive, got {faces}")))?;
        let topology = match (template, topology) {
            (Some(t), "auto" | "template") => TopologyChoice::Template(template_mesh(t)?),
            (Some(_), other) => {
                return Err(value_error(format!("a template sets the topology itself; topology={other:?} conflicts with it")))
            }
            (None, "auto") => TopologyChoice::Auto,
            (None, "sphere") => TopologyChoice::Sphere,
            (None, other) => return Err(value_error(format!("topology must be \"auto\" or \"sphere\", got {other:?}"))),
        };
        let threads = threads::validate(threads)?;
        let cloud = convert::point_cloud(points)?;
        let options = SurfaceOptions {
            topology,
            faces,
            close_gaps: close_gaps.map(|g| g as f32),
            time_budget,
            seed,
        };
        let progress: Arc<Progress> = match progress {
            Some(p) => p.get().inner.clone(),
            None => Arc::new(Progress::new()),
        };
        let surface = run_detached(py, || {
            threads::run(threads, || reconstruct_surface(&cloud.positions, &options, &progress))?.map_err(mesh_error)
        })?;
        let dict = convert::mesh_dict(py, &surface.mesh)?;
        match &surface.uvs {
            Some(uvs) => dict.set_item("uvs", convert::pairs_array(py, uvs)?)?,
            None => dict.set_item("uvs", py.None())?,
        }
        dict.set_item("certified", surface.report.certified)?;
        let report = serde_json::to_value(&surface.report).map_err(|e| value_error(e.to_string()))?;
        dict.set_item("surface", convert::json_to_py(py, &report)?)?;
        dict.set_item("report", report_dict(py, &surface.check)?)?;
        Ok(dict)
    })
}
