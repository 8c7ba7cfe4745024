//! Mesh functions: check, I/O, weld, smooth, remesh to a face budget, sampling, icospheres.
use std::path::PathBuf;
use std::sync::Arc;

use meshflow_mesh::check::{check_with, CheckOptions, Defects, Report};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::{io, sample, smooth as smoothing, weld as welding};
use numpy::PyArray2;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert;
use crate::progress::PyProgress;
use crate::errors::{guarded, mesh_error, run_detached, value_error};
use crate::threads;

/// The caller's `Progress`, or a private one nobody can cancel.
fn progress_of(progress: Option<&Bound<'_, PyProgress>>) -> Arc<Progress> {
    match progress {
        Some(p) => p.get().inner.clone(),
        None => Arc::new(Progress::new()),
    }
}

/// A core job's cancellation as Python's `Cancelled`.
fn cancelled(_: meshflow_mesh::progress::Cancelled) -> PyErr {
    mesh_error(meshflow_mesh::MeshError::Cancelled)
}

/// Index arrays of every defect kind: `[K, 2]` uint32 for edges and face pairs, `[K]` for
/// vertices and faces.
fn defects_dict<'py>(py: Python<'py>, defects: &Defects) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    let pairs: [(&str, &Vec<[u32; 2]>); 4] = [
        ("boundary_edges", &defects.boundary_edges),
        ("non_manifold_edges", &defects.non_manifold_edges),
        ("inconsistent_edges", &defects.inconsistent_edges),
        ("self_intersecting_pairs", &defects.self_intersecting_pairs),
    ];
    for (name, rows) in pairs {
        dict.set_item(name, convert::pairs_array(py, rows)?)?;
    }
    let singles: [(&str, &Vec<u32>); 6] = [
        ("non_manifold_vertices", &defects.non_manifold_vertices),
        ("nm_faces", &defects.nm_faces),
        ("self_intersecting_faces", &defects.self_intersecting_faces),
        ("duplicate_faces", &defects.duplicate_faces),
        ("degenerate_faces", &defects.degenerate_faces),
        ("unwelded_vertices", &defects.unwelded_vertices),
    ];
    for (name, items) in singles {
        dict.set_item(name, numpy::PyArray1::from_slice(py, items))?;
    }
    Ok(dict)
}

/// The report as the CLI's JSON object (a dict) plus `"defects"`: the index arrays.
pub fn report_dict<'py>(py: Python<'py>, report: &Report) -> PyResult<Bound<'py, PyDict>> {
    let value = convert::json_to_py(py, &report.to_json())?;
    let dict = value.cast_into::<PyDict>().map_err(|_| value_error("the report is not a JSON object"))?;
    dict.set_item("defects", defects_dict(py, &report.defects)?)?;
    Ok(dict)
}

/// check(vertices, faces, degenerate_relative_area=0.0, self_intersections=True, threads=0,
/// progress=None) -> dict
///
/// Every check of the exact checker on a triangle mesh. `vertices` is float32 (read in
/// place) or float64 [V, 3]; `faces` int32/uint32/int64/uint64 [F, 3]. Returns the CLI's
/// `check --json` object as a dict, plus `"defects"`: the offending indices as arrays
/// (self-intersecting pairs capped at 1,048,576; `"self_intersecting_pairs_listed"` says
/// how many are listed, `"self_intersecting_pairs"` is exact). A `Progress` gets the
/// fraction done, and its `cancel()` stops the check within one step (raises `Cancelled`).
#[pyfunction]
#[pyo3(signature = (vertices, faces, degenerate_relative_area = 0.0, self_intersections = true, threads = 0, progress = None))]
pub fn check<'py>(
    py: Python<'py>,
    vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    degenerate_relative_area: f64,
    self_intersections: bool,
    threads: i64,
    progress: Option<&Bound<'py, PyProgress>>,
) -> PyResult<Bound<'py, PyDict>> {
    guarded(|| {
        if !(degenerate_relative_area.is_finite() && degenerate_relative_area >= 0.0) {
            return Err(value_error(format!(
                "degenerate_relative_area must be a finite number >= 0, got {degenerate_relative_area}"
            )));
        }
        let threads = threads::validate(threads)?;
        let mesh = convert::mesh(vertices, faces)?;
        let options = CheckOptions { degenerate_relative_area, self_intersections, ..CheckOptions::default() };
        let progress = progress_of(progress);
        let report = run_detached(py, || threads::run(threads, || check_with(&mesh, &options, &progress))?.map_err(mesh_error))?;
        report_dict(py, &report)
    })
}

/// read_mesh(path) -> {"vertices": float32 [V,3], "faces": uint32 [F,3], ("normals")}
///
/// OBJ, PLY (ascii, binary) or STL (ascii, binary), as stored: nothing is welded.
#[pyfunction]
pub fn read_mesh<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    guarded(|| {
        let mesh = run_detached(py, || io::read_mesh(&path).map_err(mesh_error))?;
        convert::mesh_dict(py, &mesh)
    })
}

/// read_points(path) -> float32 [N,3]: a point cloud from PLY, OBJ vertices, XYZ text or .npy.
#[pyfunction]
pub fn read_points<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f32>>> {
    guarded(|| {
        let cloud = run_detached(py, || io::read_points(&path).map_err(mesh_error))?;
        convert::vec3_array(py, &cloud.positions)
    })
}

/// write_mesh(path, vertices, faces): OBJ, PLY or STL, chosen by the extension.
#[pyfunction]
pub fn write_mesh(py: Python<'_>, path: PathBuf, vertices: &Bound<'_, PyAny>, faces: &Bound<'_, PyAny>) -> PyResult<()> {
    guarded(|| {
        let mesh = convert::mesh(vertices, faces)?;
        run_detached(py, || io::write_mesh(&path, &mesh).map_err(mesh_error))
    })
}

/// weld(vertices, faces, tolerance=0.0, progress=None) -> {"vertices", "faces",
/// "vertices_before", "vertices_after", "merged", "collapsed_faces"}: merges vertices at
/// bit-identical positions, or with `tolerance > 0` each vertex into the first earlier one
/// within that distance. A `Progress` gets the fraction done; its `cancel()` raises
/// `Cancelled` within 65,536 vertices. One thread: the weld is one hashing pass.
#[pyfunction]
#[pyo3(signature = (vertices, faces, tolerance = 0.0, progress = None))]
pub fn weld<'py>(
    py: Python<'py>,
    vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    tolerance: f64,
    progress: Option<&Bound<'py, PyProgress>>,
) -> PyResult<Bound<'py, PyDict>> {
    guarded(|| {
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(value_error(format!("tolerance must be a finite distance >= 0, got {tolerance}")));
        }
        let mesh = convert::mesh(vertices, faces)?;
        let progress = progress_of(progress);
        let (welded, report) = run_detached(py, || welding::weld_with(&mesh, tolerance as f32, &progress).map_err(cancelled))?;
        let dict = convert::mesh_dict(py, &welded)?;
        dict.set_item("vertices_before", report.vertices_before)?;
        dict.set_item("vertices_after", report.vertices_after)?;
        dict.set_item("merged", report.merged)?;
        dict.set_item("collapsed_faces", report.collapsed_faces)?;
        Ok(dict)
    })
}

/// smooth(vertices, faces, iterations, lam=0.5, mu=None, threads=0, progress=None) -> float32
/// [V,3]: Laplacian smoothing, `iterations` steps of p += lam * (mean of neighbours - p). With
/// `mu` (negative, |mu| slightly above lam, e.g. -0.53 for lam 0.5) every step is followed by
/// one with factor mu: Taubin's lambda|mu smoothing, which removes noise without the shrinkage
/// of the plain Laplacian (that one loses volume every step on a closed surface). Runs on the
/// shared pool of `threads` (0: every core but one); a `Progress` gets the fraction done and
/// its `cancel()` raises `Cancelled` within one pass over the vertices.
#[pyfunction]
#[pyo3(signature = (vertices, faces, iterations, lam = 0.5, mu = None, threads = 0, progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn smooth<'py>(
    py: Python<'py>,
    vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    iterations: i64,
    lam: f64,
    mu: Option<f64>,
    threads: i64,
    progress: Option<&Bound<'py, PyProgress>>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    guarded(|| {
        let iterations = convert::count_in("iterations", iterations, 0, 100_000)? as u32;
        if !(lam.is_finite() && lam > 0.0 && lam <= 1.0) {
            return Err(value_error(format!("lam must be in (0, 1], got {lam}")));
        }
        if let Some(mu) = mu {
            if !(mu.is_finite() && mu < -lam && mu >= -1.0) {
                return Err(value_error(format!("mu must be in [-1, -lam) = [-1, {}), got {mu}", -lam)));
            }
        }
        let threads = threads::validate(threads)?;
        let mesh = convert::mesh(vertices, faces)?;
        let progress = progress_of(progress);
        let smoothed = run_detached(py, || {
            threads::run(threads, || smoothing::smooth_with(&mesh, iterations, lam as f32, mu.map(|m| m as f32), &progress))?
                .map_err(cancelled)
        })?;
        convert::vec3_array(py, &smoothed.positions)
    })
}

/// remesh(vertices, faces, target_faces, threads=0, progress=None) -> {"vertices", "faces",
/// "remeshed", "stage", "notes"}: the certified isotropic remesh of the core (the one the
/// reconstruction ends with) applied to a closed mesh: about `target_faces` even triangles,
/// the same shells and genus, every pass certified closed, oriented and intersection-free,
/// vertices projected back onto the input's surface. Unlike a voxel remesh it keeps walls
/// thinner than its edge length. The input must earn that certificate itself (else
/// `ValueError` with the checker's reasons). `"remeshed"` is False when no pass could be
/// certified and the (certified) input came back. A `Progress`'s `cancel()` raises
/// `Cancelled` within a few milliseconds of work.
#[pyfunction]
#[pyo3(signature = (vertices, faces, target_faces, threads = 0, progress = None))]
pub fn remesh<'py>(
    py: Python<'py>,
    vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    target_faces: i64,
    threads: i64,
    progress: Option<&Bound<'py, PyProgress>>,
) -> PyResult<Bound<'py, PyDict>> {
    guarded(|| {
        let target_faces = convert::count_in("target_faces", target_faces, 4, 10_000_000)?;
        let threads = threads::validate(threads)?;
        let mesh = convert::mesh(vertices, faces)?;
        let progress = progress_of(progress);
        let outcome = run_detached(py, || {
            threads::run(threads, || meshflow_mesh::wrap::remesh::remesh_to_faces(&mesh, target_faces, &progress))?
                .map_err(mesh_error)
        })?;
        let dict = convert::mesh_dict(py, &outcome.mesh)?;
        dict.set_item("remeshed", !outcome.is_iso)?;
        dict.set_item("stage", outcome.stage)?;
        dict.set_item("notes", outcome.notes)?;
        Ok(dict)
    })
}

/// sample_surface(vertices, faces, n, seed=0, progress=None) -> float32 [n,3]: points
/// uniformly distributed over the surface by area, deterministic for a seed. A `Progress`
/// gets the fraction done; its `cancel()` raises `Cancelled` within 65,536 samples.
#[pyfunction]
#[pyo3(signature = (vertices, faces, n, seed = 0, progress = None))]
pub fn sample_surface<'py>(
    py: Python<'py>,
    vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    n: i64,
    seed: u64,
    progress: Option<&Bound<'py, PyProgress>>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    guarded(|| {
        let count = convert::count_in("n", n, 0, 100_000_000)?;
        let mesh = convert::mesh(vertices, faces)?;
        let progress = progress_of(progress);
        let cloud = run_detached(py, || sample::sample_surface_with(&mesh, count, seed, &progress).map_err(cancelled))?;
        if count > 0 && cloud.is_empty() {
            return Err(value_error("the mesh has no face with a positive area to sample"));
        }
        convert::vec3_array(py, &cloud.positions)
    })
}

/// icosphere(level) -> {"vertices", "faces"}: unit icosphere with 10 * 4**level + 2
/// vertices, faces wound outward (levels 0 to 6).
#[pyfunction]
pub fn icosphere<'py>(py: Python<'py>, level: i64) -> PyResult<Bound<'py, PyDict>> {
    guarded(|| {
        let level = u32::try_from(level).map_err(|_| value_error(format!("icosphere level must be 0 or more, got {level}")))?;
        let mesh = run_detached(py, || meshflow_mesh::icosphere::icosphere(level).map_err(mesh_error))?;
        convert::mesh_dict(py, &mesh)
    })
}
