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
use crate::network::model::NeuralMeshFlow;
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

/// Writes an SVR model file with seeded random weights (`path` + its JSON config beside it):
/// a real model of `config`'s layout that loads through [`SvrModel::load`], for tests and
/// pipeline checks that must not wait for trained weights. Weights are uniform in
/// ±1/√fan-in (biases ±0.1); BatchNorm statistics are the identity.
pub fn write_seeded_random_model(path: &std::path::Path, config: &crate::svr::SvrConfig, seed: u64) -> Result<()> {
    use candle_core::{DType, Device, Tensor};
    use candle_nn::{VarBuilder, VarMap};

    config.validate()?;
    let varmap = VarMap::new();
    SvrModel::new(config, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))?;
    let vars = varmap.data().lock().map_err(|_| NmfError::Input("the variable map is poisoned".into()))?;
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    let mut rng = meshflow_mesh::rng::SplitMix64::new(seed);
    let mut tensors = std::collections::HashMap::new();
    for name in names {
        let dims = vars[name].dims().to_vec();
        let count: usize = dims.iter().product();
        let values: Vec<f32> = if name.ends_with("running_var") || (name.contains("bn") && name.ends_with("weight")) {
            vec![1.0; count]
        } else if name.ends_with("running_mean") {
            vec![0.0; count]
        } else {
            let bound = if dims.len() == 1 { 0.1 } else { 1.0 / (dims[1..].iter().product::<usize>() as f32).sqrt() };
            (0..count).map(|_| rng.symmetric(bound)).collect()
        };
        tensors.insert(name.clone(), Tensor::from_vec(values, dims, &Device::Cpu)?);
    }
    candle_core::safetensors::save(&tensors, path)
        .map_err(|e| NmfError::Write { path: path.to_path_buf(), source: std::io::Error::other(e.to_string()) })?;
    let sidecar = crate::svr::model::sidecar_config(path);
    std::fs::write(&sidecar, config.to_json()).map_err(|source| NmfError::Write { path: sidecar, source })
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::svr::{EncoderConfig, SvrConfig};
    use crate::template::Template;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("meshflow-reconstruct-image-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    /// A small random SVR network, written and loaded back like a shipped one.
    fn random_svr() -> SvrModel {
        let config = SvrConfig {
            encoder: EncoderConfig::Small { channels: vec![4, 8, 8, 8], feature: 16 },
            decoder_hidden: [32, 32],
            points: 300,
            ..SvrConfig::small()
        };
        let path = scratch("svr-random.safetensors");
        write_seeded_random_model(&path, &config, 7).unwrap();
        SvrModel::load(&path).unwrap()
    }

    fn nmf() -> NeuralMeshFlow {
        let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/nmf_small.pt");
        NeuralMeshFlow::load(&fixture).unwrap()
    }

    fn disc_image() -> InputImage {
        // A grey disc on a transparent 60×40 canvas.
        let (w, h) = (60usize, 40usize);
        let mut data = Vec::with_capacity(w * h * 4);
        for y in 0..h {
            for x in 0..w {
                let inside = ((x as f32 - 35.0).powi(2) + (y as f32 - 18.0).powi(2)).sqrt() < 12.0;
                data.extend_from_slice(&[0.4, 0.5, 0.6, if inside { 1.0 } else { 0.0 }]);
            }
        }
        InputImage::from_channels(w, h, 4, &data, "disc").unwrap()
    }

    fn options() -> ImageReconstructOptions {
        let mut options = ImageReconstructOptions::default();
        options.reconstruct.template = Template::icosphere(2).unwrap();
        options.reconstruct.max_certification_rounds = 1;
        options
    }

    #[test]
    fn an_image_becomes_a_certified_mesh_around_the_predicted_points() {
        let svr = random_svr();
        let progress = Progress::new();
        let result = reconstruct_image(&svr, &nmf(), &disc_image(), &options(), &progress).unwrap();
        assert_eq!(result.predicted_points.len(), 300);
        assert!(result.framing.masked);
        assert_eq!(result.preprocessing, Preprocessing::Plain);
        let mean = result.predicted_points.iter().fold(Vec3::ZERO, |a, &p| a + p) / 300.0;
        assert!(mean.length() < 1e-5, "re-centred: {mean}");
        let r = &result.reconstruction;
        assert_eq!((r.mesh.vertex_count(), r.mesh.face_count()), (162, 320));
        assert!(r.certified, "{:?}", r.defects());
        assert_eq!(r.report.shells, 1);
        assert_eq!(progress.fraction(), 1.0);
        // The reconstruction is the point-cloud path on the predicted points, nothing else.
        let direct = reconstruct(
            &nmf(),
            &PointCloud::new(result.predicted_points.clone()),
            &ReconstructOptions { encoder_points: 300, ..options().reconstruct },
            &Progress::new(),
        )
        .unwrap();
        assert_eq!(direct.mesh.positions, r.mesh.positions);

        // The same image under the authors' quirks is a different network input.
        let quirks = ImageReconstructOptions { preprocessing: Some(Preprocessing::AuthorsQuirks), ..options() };
        let other = reconstruct_image(&svr, &nmf(), &disc_image(), &quirks, &Progress::new()).unwrap();
        assert_eq!(other.preprocessing, Preprocessing::AuthorsQuirks);
        assert_ne!(other.predicted_points, result.predicted_points);
    }

    #[test]
    fn cancellation_and_bad_images_are_errors() {
        let svr = random_svr();
        let progress = Progress::new();
        progress.cancel();
        let err = reconstruct_image(&svr, &nmf(), &disc_image(), &options(), &progress).unwrap_err();
        assert!(matches!(err, NmfError::Cancelled), "{err}");

        let transparent = InputImage::from_channels(16, 16, 2, &[0.5f32, 0.0].repeat(256), "clear").unwrap();
        let err = reconstruct_image(&svr, &nmf(), &transparent, &options(), &Progress::new()).unwrap_err();
        assert!(err.to_string().contains("fully transparent"), "{err}");
    }

    #[test]
    fn the_seeded_model_file_is_reproducible() {
        let config = SvrConfig {
            encoder: EncoderConfig::Small { channels: vec![4], feature: 8 },
            decoder_hidden: [8, 8],
            points: 16,
            ..SvrConfig::small()
        };
        let (a, b) = (scratch("seeded-a.safetensors"), scratch("seeded-b.safetensors"));
        write_seeded_random_model(&a, &config, 3).unwrap();
        write_seeded_random_model(&b, &config, 3).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(SvrModel::load(&a).unwrap().config(), &config);
    }
}
