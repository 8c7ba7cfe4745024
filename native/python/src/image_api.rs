//! Single-view reconstruction: `SvrModel(path)` and
//! `reconstruct_image(svr_model, nmf_model, image, ...)`.
use std::path::PathBuf;
use std::sync::Arc;

use meshflow_nmf::svr::image_input::{InputImage, DEFAULT_OBJECT_FILL};
use meshflow_nmf::svr::reconstruct_image::{reconstruct_image as reconstruct_from_image, ImageReconstructOptions};
use meshflow_nmf::svr::{Preprocessing, SvrModel};
use meshflow_nmf::{NeuralMeshFlow, Solver, Template};
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert;
use crate::errors::{guarded, nmf_error, run_detached, value_error};
use crate::nmf_api::{reconstruction_dict, PyModel};
use crate::progress::PyProgress;
use crate::threads;

/// SvrModel(path): single-view weights (image → points), loaded once: this project's
/// `.safetensors` (with its `.json` config) or the authors' PointsSVR torch checkpoint.
#[pyclass(module = "meshflow_native", name = "SvrModel", frozen)]
pub struct PySvrModel {
    inner: Arc<SvrModel>,
    #[pyo3(get)]
    path: PathBuf,
}

#[pymethods]
impl PySvrModel {
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let model = run_detached(py, || SvrModel::load(&path).map_err(nmf_error))?;
        Ok(PySvrModel { inner: Arc::new(model), path })
    }

    /// `(height, width)` of the network's input.
    #[getter]
    fn input_size(&self) -> (usize, usize) {
        self.inner.input_size()
    }

    /// Number of points the network predicts.
    #[getter]
    fn points(&self) -> usize {
        self.inner.points()
    }

    fn __repr__(&self) -> String {
        format!("SvrModel({:?})", self.path.display().to_string())
    }
}

/// An image argument: a path, or an H×W / H×W×C (C = 1, 2, 3, 4) uint8, uint16 or float32
/// array, top row first, floats in [0, 1].
fn input_image(py: Python<'_>, image: &Bound<'_, PyAny>) -> PyResult<InputImage> {
    if let Ok(path) = image.extract::<PathBuf>() {
        return run_detached(py, || InputImage::read(&path).map_err(nmf_error));
    }
    let describe = || {
        let dtype = image.getattr("dtype").and_then(|d| d.str()).map(|s| s.to_string()).unwrap_or_else(|_| "?".into());
        let shape = image.getattr("shape").and_then(|s| s.str()).map(|s| s.to_string()).unwrap_or_else(|_| "?".into());
        format!("dtype {dtype} and shape {shape}")
    };
    fn layout(shape: &[usize]) -> Option<(usize, usize, usize)> {
        match *shape {
            [h, w] => Some((h, w, 1)),
            [h, w, c] if (1..=4).contains(&c) => Some((h, w, c)),
            _ => None,
        }
    }
    let bad_shape =
        || value_error(format!("image must have shape (H, W) or (H, W, C) with C in 1..4, got {}", describe()));
    let (values, shape): (Vec<f32>, Vec<usize>) = if let Ok(a) = image.cast::<PyArrayDyn<u8>>() {
        let a = a.readonly();
        (a.as_array().iter().map(|&v| v as f32 / 255.0).collect(), a.shape().to_vec())
    } else if let Ok(a) = image.cast::<PyArrayDyn<u16>>() {
        let a = a.readonly();
        (a.as_array().iter().map(|&v| v as f32 / 65535.0).collect(), a.shape().to_vec())
    } else if let Ok(a) = image.cast::<PyArrayDyn<f32>>() {
        let a = a.readonly();
        (a.as_array().iter().copied().collect(), a.shape().to_vec())
    } else {
        return Err(value_error(format!(
            "image must be a file path or a uint8, uint16 or float32 numpy array, got {}",
            if image.hasattr("dtype").unwrap_or(false) {
                describe()
            } else {
                image.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into())
            }
        )));
    };
    let (h, w, c) = layout(&shape).ok_or_else(bad_shape)?;
    InputImage::from_channels(w, h, c, &values, "image").map_err(nmf_error)
}

/// The NMF model argument: a `Model` (its loaded network is shared, not reloaded) or a path.
fn nmf_model_of(py: Python<'_>, model: &Bound<'_, PyAny>) -> PyResult<Arc<NeuralMeshFlow>> {
    if let Ok(loaded) = model.cast::<PyModel>() {
        return Ok(loaded.get().inner.clone());
    }
    let path: PathBuf =
        model.extract().map_err(|_| value_error("nmf_model must be a meshflow_native.Model or a path"))?;
    run_detached(py, || NeuralMeshFlow::load(&path).map(Arc::new).map_err(nmf_error))
}

/// reconstruct_image(svr_model, nmf_model, image, template_level=4, rtol=None, progress=None,
///                   threads=0, max_certification_rounds=3, official_quirks=None,
///                   object_fill=0.8) -> dict
///
/// A certified manifold mesh from one image. `image` is a PNG/JPEG path or an array of
/// shape (H, W) or (H, W, C), C = 1 (gray), 2 (gray + alpha), 3 (RGB) or 4 (RGBA), dtype
/// uint8, uint16 or float32 in [0, 1], **top row first** (a Blender image's `pixels` are
/// bottom row first: flip them). Alpha, when present and not opaque everywhere, is the
/// object's mask. `svr_model` is an `SvrModel`; `nmf_model` a `Model` or a path.
/// `official_quirks` forces (True) or disables (False) the authors' input quirks; None
/// follows the SVR model's config. The GIL is released; `progress.cancel()` stops the job
/// with `Cancelled`. Returns `reconstruct`'s dict (centred at the origin, about unit size)
/// plus "points" (the predicted point cloud, float32 [P,3]), "masked", "crop"
/// (left, top, side in image pixels), "preprocessing" and "image_size" (width, height).
#[pyfunction]
#[pyo3(signature = (svr_model, nmf_model, image, template_level = 4, rtol = None, progress = None, threads = 0,
                    max_certification_rounds = 3, official_quirks = None, object_fill = DEFAULT_OBJECT_FILL))]
#[allow(clippy::too_many_arguments)]
pub fn reconstruct_image<'py>(
    py: Python<'py>,
    svr_model: &Bound<'py, PySvrModel>,
    nmf_model: &Bound<'py, PyAny>,
    image: &Bound<'py, PyAny>,
    template_level: i64,
    rtol: Option<f64>,
    progress: Option<&Bound<'py, PyProgress>>,
    threads: i64,
    max_certification_rounds: i64,
    official_quirks: Option<bool>,
    object_fill: f32,
) -> PyResult<Bound<'py, PyDict>> {
    guarded(|| {
        let level = u32::try_from(template_level)
            .map_err(|_| value_error(format!("template_level must be 0 or more, got {template_level}")))?;
        let rounds = convert::count_in("max_certification_rounds", max_certification_rounds, 0, 20)?;
        let threads = threads::validate(threads)?;
        let input = input_image(py, image)?;
        let nmf = nmf_model_of(py, nmf_model)?;
        let mut options = ImageReconstructOptions {
            preprocessing: official_quirks.map(|on| if on { Preprocessing::AuthorsQuirks } else { Preprocessing::Plain }),
            object_fill,
            ..ImageReconstructOptions::default()
        };
        options.reconstruct.template = Template::icosphere(level).map_err(nmf_error)?;
        options.reconstruct.max_certification_rounds = rounds;
        if let Some(rtol) = rtol {
            if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
                return Err(value_error(format!("rtol must be in (0, 1), got {rtol}")));
            }
            options.reconstruct.solver = Solver::Dopri5 { rtol, atol: rtol, official_norm: true };
        }
        let svr = svr_model.get().inner.clone();
        let progress = match progress {
            Some(p) => p.get().inner.clone(),
            None => Arc::new(meshflow_mesh::progress::Progress::new()),
        };
        let result = run_detached(py, || {
            threads::run(threads, || reconstruct_from_image(&svr, &nmf, &input, &options, &progress))?.map_err(nmf_error)
        })?;

        let r = &result.reconstruction;
        let dict = reconstruction_dict(py, r)?;
        // The image's own steps, and a total that covers them too.
        let timings = dict.get_item("timings_ms")?.ok_or_else(|| value_error("the summary has no timings"))?;
        timings.set_item("image", result.image_ms)?;
        timings.set_item("predict", result.predict_ms)?;
        timings.set_item("total", result.image_ms + result.predict_ms + r.timings.total_ms)?;
        dict.set_item("points", convert::vec3_array(py, &result.predicted_points)?)?;
        dict.set_item("masked", result.framing.masked)?;
        dict.set_item("crop", (result.framing.crop_left, result.framing.crop_top, result.framing.crop_side))?;
        dict.set_item(
            "preprocessing",
            match result.preprocessing {
                Preprocessing::Plain => "plain",
                Preprocessing::AuthorsQuirks => "authors_quirks",
            },
        )?;
        dict.set_item("image_size", (input.width(), input.height()))?;
        Ok(dict)
    })
}
