//! `meshflow_native`: the Python face of meshflow's Rust core, used by the Blender add-on.
//!
//! Each function is thin: convert numpy input, release the GIL, call one core function,
//! convert the result. Bad input raises `ValueError`, unreadable files `OSError`, a
//! cancelled job `Cancelled`, anything else `MeshflowError`; a panic in the core is caught
//! and raised as `MeshflowError`, never unwound into the interpreter.
use pyo3::prelude::*;

mod convert;
mod errors;
mod image_api;
mod mesh_api;
mod nmf_api;
mod progress;
mod surface_api;
mod threads;

/// Version of the native library (the Cargo workspace version).
#[pyfunction]
fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

#[pymodule]
fn meshflow_native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("MeshflowError", py.get_type::<errors::MeshflowError>())?;
    m.add("Cancelled", py.get_type::<errors::Cancelled>())?;
    m.add_class::<progress::PyProgress>()?;
    m.add_class::<nmf_api::PyModel>()?;
    m.add_class::<image_api::PySvrModel>()?;
    m.add_function(wrap_pyfunction!(mesh_api::check, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_api::read_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_api::read_points, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_api::write_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_api::weld, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_api::smooth, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_api::remesh, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_api::sample_surface, m)?)?;
    m.add_function(wrap_pyfunction!(mesh_api::icosphere, m)?)?;
    m.add_function(wrap_pyfunction!(surface_api::reconstruct, m)?)?;
    m.add_function(wrap_pyfunction!(nmf_api::preview, m)?)?;
    m.add_function(wrap_pyfunction!(nmf_api::fit, m)?)?;
    m.add_function(wrap_pyfunction!(image_api::reconstruct_image, m)?)?;
    m.add_function(wrap_pyfunction!(version, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
