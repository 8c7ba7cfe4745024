//! numpy <-> core conversions. Input arrays are read in place through `PyReadonlyArray2`
//! (no intermediate numpy copy); the only copy is into the core's own `Mesh`/`PointCloud`.
//! Every shape, dtype and value problem comes back as a `ValueError` naming it.
use meshflow_mesh::{Mesh, PointCloud, Vec3};
use numpy::{Element, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::errors::value_error;

/// "ndarray float16 of shape (4, 2)" or the Python type name, for error messages.
fn describe(obj: &Bound<'_, PyAny>) -> String {
    let dtype = obj.getattr("dtype").and_then(|d| d.str()).map(|s| s.to_string());
    let shape = obj.getattr("shape").and_then(|s| s.str()).map(|s| s.to_string());
    match (dtype, shape) {
        (Ok(dtype), Ok(shape)) => format!("an array of dtype {dtype} and shape {shape}"),
        _ => {
            let name = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
            format!("a {name}")
        }
    }
}

fn check_columns(what: &str, shape: &[usize], expected: &str) -> PyResult<()> {
    if shape.len() != 2 || shape[1] != 3 {
        return Err(value_error(format!("{what} must have shape ({expected}, 3), got shape {shape:?}")));
    }
    Ok(())
}

fn rows_of_three<T: Element + Copy, U>(
    array: &PyReadonlyArray2<'_, T>,
    mut convert: impl FnMut(usize, [T; 3]) -> PyResult<U>,
) -> PyResult<Vec<U>> {
    let view = array.as_array();
    let mut out = Vec::with_capacity(view.nrows());
    // Fast path for C-contiguous input (what foreach_get and np.asarray produce). `as_slice`
    // alone also accepts Fortran order, whose flat data is column-major.
    if let (true, Ok(flat)) = (array.is_c_contiguous(), array.as_slice()) {
        for (row, chunk) in flat.chunks_exact(3).enumerate() {
            out.push(convert(row, [chunk[0], chunk[1], chunk[2]])?);
        }
    } else {
        for (row, r) in view.rows().into_iter().enumerate() {
            out.push(convert(row, [r[0], r[1], r[2]])?);
        }
    }
    Ok(out)
}

/// (V, 3) float32 (read in place) or float64 (narrowed) -> positions. NaN and infinity are
/// rejected here, with the row, because every algorithm downstream assumes finite input.
pub fn positions(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<Vec3>> {
    fn finite(what: &str, row: usize, p: Vec3) -> PyResult<Vec3> {
        if p.is_finite() {
            Ok(p)
        } else {
            Err(value_error(format!("{what}: row {row} has a non-finite coordinate {:?}", p.to_array())))
        }
    }
    if let Ok(array) = obj.cast::<PyArray2<f32>>() {
        let array = array.readonly();
        check_columns(what, array.shape(), "N")?;
        return rows_of_three(&array, |row, [x, y, z]| finite(what, row, Vec3::new(x, y, z)));
    }
    if let Ok(array) = obj.cast::<PyArray2<f64>>() {
        let array = array.readonly();
        check_columns(what, array.shape(), "N")?;
        return rows_of_three(&array, |row, [x, y, z]| {
            finite(what, row, Vec3::new(x as f32, y as f32, z as f32))
        });
    }
    Err(value_error(format!(
        "{what} must be a float32 or float64 numpy array of shape (N, 3), got {}",
        describe(obj)
    )))
}

fn index_rows<T>(what: &str, obj: &Bound<'_, PyArray2<T>>) -> PyResult<Vec<[u32; 3]>>
where
    T: Element + Copy + TryInto<u32> + std::fmt::Display,
{
    let array = obj.readonly();
    check_columns(what, array.shape(), "F")?;
    rows_of_three(&array, |row, corners| {
        let mut face = [0u32; 3];
        for (slot, value) in face.iter_mut().zip(corners) {
            *slot = value
                .try_into()
                .map_err(|_| value_error(format!("{what}: row {row} has the index {value}, which is not a valid vertex index")))?;
        }
        Ok(face)
    })
}

/// (F, 3) int32 / uint32 / int64 / uint64 -> triangles. Range against the vertex count is
/// checked by `Mesh::validate`.
pub fn triangles(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<[u32; 3]>> {
    if let Ok(a) = obj.cast::<PyArray2<i32>>() {
        return index_rows(what, a);
    }
    if let Ok(a) = obj.cast::<PyArray2<u32>>() {
        return index_rows(what, a);
    }
    if let Ok(a) = obj.cast::<PyArray2<i64>>() {
        return index_rows(what, a);
    }
    if let Ok(a) = obj.cast::<PyArray2<u64>>() {
        return index_rows(what, a);
    }
    Err(value_error(format!(
        "{what} must be an int32, uint32, int64 or uint64 numpy array of shape (F, 3), got {}",
        describe(obj)
    )))
}

/// A Python integer argument that counts something, within `lo..=hi`; else a `ValueError`
/// that names the argument and the range.
pub fn count_in(name: &str, value: i64, lo: i64, hi: i64) -> PyResult<usize> {
    usize::try_from(value)
        .ok()
        .filter(|_| (lo..=hi).contains(&value))
        .ok_or_else(|| value_error(format!("{name} must be between {lo} and {hi}, got {value}")))
}

/// Vertices + faces -> a validated `Mesh` (indices in range).
pub fn mesh(vertices: &Bound<'_, PyAny>, faces: &Bound<'_, PyAny>) -> PyResult<Mesh> {
    let mesh = Mesh::new(positions("vertices", vertices)?, triangles("faces", faces)?);
    mesh.validate().map_err(|e| value_error(e.to_string()))?;
    Ok(mesh)
}

pub fn point_cloud(points: &Bound<'_, PyAny>) -> PyResult<PointCloud> {
    Ok(PointCloud::new(positions("points", points)?))
}

pub fn vec3_array<'py>(py: Python<'py>, points: &[Vec3]) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let flat: Vec<f32> = points.iter().flat_map(|p| p.to_array()).collect();
    PyArray1::from_vec(py, flat).reshape([points.len(), 3])
}

pub fn pairs_array<'py, T: Element + Copy, const K: usize>(
    py: Python<'py>,
    rows: &[[T; K]],
) -> PyResult<Bound<'py, PyArray2<T>>> {
    let flat: Vec<T> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    PyArray1::from_vec(py, flat).reshape([rows.len(), K])
}

/// A mesh as the dict `{"vertices": (V,3) float32, "faces": (F,3) uint32}` (+ normals).
pub fn mesh_dict<'py>(py: Python<'py>, mesh: &Mesh) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    dict.set_item("vertices", vec3_array(py, &mesh.positions)?)?;
    dict.set_item("faces", pairs_array(py, &mesh.triangles)?)?;
    if let Some(normals) = &mesh.normals {
        dict.set_item("normals", vec3_array(py, normals)?)?;
    }
    Ok(dict)
}

/// serde_json value -> plain Python objects (dict, list, int, float, str, bool, None).
pub fn json_to_py<'py>(py: Python<'py>, value: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value;
    Ok(match value {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => {
            if let Some(i) = n.as_i64() {
                i.into_pyobject(py)?.into_any()
            } else if let Some(u) = n.as_u64() {
                u.into_pyobject(py)?.into_any()
            } else {
                n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any()
            }
        }
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Array(items) => {
            let list = PyList::empty(py);
            for item in items {
                list.append(json_to_py(py, item)?)?;
            }
            list.into_any()
        }
        Value::Object(map) => {
            let dict = PyDict::new(py);
            for (key, item) in map {
                dict.set_item(key, json_to_py(py, item)?)?;
            }
            dict.into_any()
        }
    })
}
