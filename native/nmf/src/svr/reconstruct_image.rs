//! Single-view reconstruction end to end: one image in, a certified manifold mesh out.
//!
//! The image is framed into the SVR network's input ([`image_input::prepare`]), the network
//! predicts a point cloud, the points are re-centred (as the authors' `generate_svr` does)
//! and handed to the point-cloud path [`crate::reconstruct::reconstruct`], which normalises,
//! runs NMF and certifies exactly as it does for a scan. Every predicted point is fed to the
//! encoder (`encoder_points` is set to their count): the PointNet max-pools over points, so
//! resampling them would only repeat points without changing the shape code.
use std::time::Instant;

use meshflow_mesh::progress::Progress;
use meshflow_mesh::{PointCloud, Vec3};

use crate::error::{NmfError, Result};
use crate::model::NeuralMeshFlow;
use crate::reconstruct::{reconstruct, ReconstructOptions, Reconstruction};
use crate::svr::config::Preprocessing;
use crate::svr::image_input::{self, Framing, ImageInputOptions, InputImage, DEFAULT_OBJECT_FILL};
use crate::svr::SvrModel;

#[derive(Debug, Clone)]
pub struct ImageReconstructOptions {
    /// `None`: what the SVR model was trained on ([`SvrModel::preprocessing`]).
    pub preprocessing: Option<Preprocessing>,
    /// Share of the network's input taken by a masked object (see [`ImageInputOptions`]).
    pub object_fill: f32,
    /// The point-cloud reconstruction's options (template, solver, certification);
    /// `encoder_points` is replaced by the number of predicted points.
    pub reconstruct: ReconstructOptions,
}

impl Default for ImageReconstructOptions {
    fn default() -> Self {
        ImageReconstructOptions {
            preprocessing: None,
            object_fill: DEFAULT_OBJECT_FILL,
            reconstruct: ReconstructOptions::default(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct ImageReconstruction {
    /// The certified (or loudly uncertified) mesh, in the predicted points' frame: centred
    /// at the origin, about unit size.
    pub reconstruction: Reconstruction,
    /// The SVR network's points after re-centring: what the mesh was reconstructed from.
    pub predicted_points: Vec<Vec3>,
    /// Where the network's input came from in the image.
    pub framing: Framing,
    /// The input convention that was applied.
    pub preprocessing: Preprocessing,
    /// Framing and resampling the image.
    pub image_ms: f64,
    /// The SVR network's forward pass.
    pub predict_ms: f64,
}

/// Reconstruct a mesh from `image`: `svr` predicts the points, `nmf` meshes them. Honours
/// `progress` (fractions, and cancellation before and after the prediction and between the
/// NMF solves).
pub fn reconstruct_image(
    svr: &SvrModel,
    nmf: &NeuralMeshFlow,
    image: &InputImage,
    options: &ImageReconstructOptions,
    progress: &Progress,
) -> Result<ImageReconstruction> {
    progress.checkpoint()?;
    progress.set(0.0);
    let mut input = ImageInputOptions::for_model(svr);
    input.object_fill = options.object_fill;
    if let Some(preprocessing) = options.preprocessing {
        input.preprocessing = preprocessing;
    }
    let clock = Instant::now();
    let prepared = image_input::prepare(image, &input)?;
    let image_ms = ms(clock);
    progress.checkpoint()?;

    let clock = Instant::now();
    let predicted = svr.predict_points(&prepared.tensor)?;
    let predict_ms = ms(clock);
    if predicted.is_empty() {
        return Err(NmfError::Input("the SVR network predicted no points".into()));
    }
    if let Some(i) = predicted.iter().position(|p| !p.is_finite()) {
        return Err(NmfError::Input(format!(
            "the SVR network predicted a non-finite point (point {i}): are its weights broken?"
        )));
    }
    let mean = predicted.iter().fold(Vec3::ZERO.as_dvec3(), |acc, p| acc + p.as_dvec3()) / predicted.len() as f64;
    let centred: Vec<Vec3> = predicted.iter().map(|&p| p - mean.as_vec3()).collect();
    progress.set(0.02);
    progress.checkpoint()?;

    let reconstruct_options = ReconstructOptions { encoder_points: centred.len(), ..options.reconstruct.clone() };
    let reconstruction = reconstruct(nmf, &PointCloud::new(centred.clone()), &reconstruct_options, progress)?;
    Ok(ImageReconstruction {
        reconstruction,
        predicted_points: centred,
        framing: prepared.framing,
        preprocessing: input.preprocessing,
        image_ms,
        predict_ms,
    })
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}
