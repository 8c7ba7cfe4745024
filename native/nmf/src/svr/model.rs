//! [`SvrModel`]: image encoder + point decoder, loaded from this project's safetensors (+ JSON
//! config) or the authors' `PointsSVR` torch checkpoint.
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use meshflow_mesh::Vec3;

use super::config::{EncoderConfig, Preprocessing, SvrConfig};
use super::image_encoder::{ResNet18, SmallEncoder};
use super::point_decoder::PointDecoder;
use super::INPUT_SIZE;
use crate::network::checkpoint::{config_path, read_tensors, CheckpointFormat};
use crate::error::{NmfError, Result};

#[derive(Debug, Clone)]
enum ImageEncoder {
    Small(SmallEncoder),
    ResNet18(ResNet18),
}

impl Module for ImageEncoder {
    fn forward(&self, image: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            ImageEncoder::Small(e) => e.forward(image),
            ImageEncoder::ResNet18(e) => e.forward(image),
        }
    }
}

#[derive(Debug, Clone)]
pub struct SvrModel {
    config: SvrConfig,
    encoder: ImageEncoder,
    decoder: PointDecoder,
}

/// A key only the ResNet-18 layout has.
const RESNET_PROBE_KEY: &str = "encoder.layer1.0.conv1.weight";

fn checkpoint_error(path: &Path, message: impl Into<String>) -> NmfError {
    NmfError::Checkpoint { path: path.to_path_buf(), message: message.into() }
}

impl SvrModel {
    /// Build from a `VarBuilder` whose names are `encoder.*` and `decoder.*`.
    pub fn new(config: &SvrConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let encoder = match &config.encoder {
            EncoderConfig::Small { channels, feature } => {
                ImageEncoder::Small(SmallEncoder::new(channels, *feature, vb.pp("encoder"))?)
            }
            EncoderConfig::ResNet18 => ImageEncoder::ResNet18(ResNet18::new(vb.pp("encoder"))?),
        };
        let decoder = PointDecoder::new(config.feature(), config.decoder_hidden, config.points, vb.pp("decoder"))?;
        Ok(SvrModel { config: config.clone(), encoder, decoder })
    }

    /// Build from named tensors (any float dtype; converted to f32). A missing or misshapen
    /// tensor is reported with its key and `path`.
    pub fn from_tensors(path: &Path, config: &SvrConfig, tensors: HashMap<String, Tensor>) -> Result<Self> {
        config.validate()?;
        let mut converted = HashMap::with_capacity(tensors.len());
        for (key, tensor) in tensors {
            if !(key.starts_with("encoder.") || key.starts_with("decoder.")) {
                continue;
            }
            if key.ends_with("num_batches_tracked") {
                continue;
            }
            if !tensor.dtype().is_float() {
                return Err(NmfError::Tensor {
                    path: path.to_path_buf(),
                    key,
                    message: format!("has dtype {:?}, expected a floating-point tensor", tensor.dtype()),
                });
            }
            converted.insert(key, tensor.to_dtype(DType::F32)?);
        }
        let vb = VarBuilder::from_tensors(converted, DType::F32, &Device::Cpu);
        SvrModel::new(config, vb).map_err(|e| checkpoint_error(path, format!("does not fit the SVR network: {e}")))
    }

    /// Load `path`: this project's safetensors with its JSON config beside it
    /// (`x.safetensors` → `x.json`), or the authors' `PointsSVR` checkpoint (torch zip or
    /// legacy `torch.save`, `module.` prefix stripped; sizes read from the tensors).
    pub fn load(path: &Path) -> Result<Self> {
        let (tensors, format) = read_tensors(path)?;
        let sidecar = config_path(path);
        let config = if format == CheckpointFormat::Safetensors && sidecar.is_file() {
            let text =
                std::fs::read_to_string(&sidecar).map_err(|source| NmfError::Io { path: sidecar.clone(), source })?;
            SvrConfig::from_json(&text).map_err(|e| checkpoint_error(&sidecar, e.to_string()))?
        } else if tensors.contains_key(RESNET_PROBE_KEY) {
            authors_config(path, &tensors)?
        } else {
            return Err(checkpoint_error(
                path,
                format!(
                    "is not an SVR checkpoint: no `{RESNET_PROBE_KEY}` (authors' layout) and no config {} beside it",
                    sidecar.display()
                ),
            ));
        };
        SvrModel::from_tensors(path, &config, tensors)
    }

    pub fn config(&self) -> &SvrConfig {
        &self.config
    }

    /// `(height, width)` of the image the network takes.
    pub fn input_size(&self) -> (usize, usize) {
        INPUT_SIZE
    }

    /// Whether the authors' input quirks apply (see [`Preprocessing`]).
    pub fn preprocessing(&self) -> Preprocessing {
        self.config.preprocessing
    }

    /// RGB to composite transparent pixels over before the network sees the image.
    pub fn background(&self) -> [f32; 3] {
        self.config.background
    }

    /// Number of points [`SvrModel::predict_points`] returns.
    pub fn points(&self) -> usize {
        self.config.points
    }

    /// `[B, 3, H, W]` → `[B, P, 3]` centred points (differentiable; training uses it).
    pub fn forward(&self, images: &Tensor) -> candle_core::Result<Tensor> {
        self.decoder.forward(&self.encoder.forward(images)?)
    }

    /// The feature the encoder hands the decoder, `[B, feature]`.
    pub fn encode(&self, images: &Tensor) -> candle_core::Result<Tensor> {
        self.encoder.forward(images)
    }

    /// One image `[1, 3, H, W]` f32 (already composited, sized and, per
    /// [`SvrModel::preprocessing`], quirk-processed) → its predicted points, centred.
    pub fn predict_points(&self, image: &Tensor) -> Result<Vec<Vec3>> {
        let (h, w) = self.input_size();
        let dims = image.dims();
        if dims.len() != 4 || dims[0] != 1 || dims[1] != 3 || dims[2] != h || dims[3] != w {
            return Err(NmfError::Input(format!("the SVR network takes a [1, 3, {h}, {w}] image tensor, got {dims:?}")));
        }
        if image.dtype() != DType::F32 {
            return Err(NmfError::Input(format!("the SVR image tensor must be f32, got {:?}", image.dtype())));
        }
        let flat: Vec<f32> = image.flatten_all()?.to_vec1()?;
        if flat.iter().any(|v| !v.is_finite()) {
            return Err(NmfError::Input("the SVR image tensor has a non-finite value".into()));
        }
        let points = self.forward(image)?.squeeze(0)?.to_vec2::<f32>()?;
        Ok(points.into_iter().map(|p| Vec3::new(p[0], p[1], p[2])).collect())
    }
}

/// The authors' layout with the decoder sizes read from the tensors.
fn authors_config(path: &Path, tensors: &HashMap<String, Tensor>) -> Result<SvrConfig> {
    let rows = |key: &str| -> Result<usize> {
        let t = tensors
            .get(key)
            .ok_or_else(|| NmfError::Tensor { path: path.to_path_buf(), key: key.into(), message: "is missing".into() })?;
        match t.dims() {
            [rows, _] => Ok(*rows),
            other => Err(NmfError::Tensor {
                path: path.to_path_buf(),
                key: key.into(),
                message: format!("has shape {other:?}, expected a matrix"),
            }),
        }
    };
    let mut config = SvrConfig::authors();
    config.decoder_hidden = [rows("decoder.0.weight")?, rows("decoder.2.weight")?];
    let out = rows("decoder.4.weight")?;
    if out % 3 != 0 {
        return Err(NmfError::Tensor {
            path: path.to_path_buf(),
            key: "decoder.4.weight".into(),
            message: format!("has {out} rows, not a multiple of 3 (P×3 points)"),
        });
    }
    config.points = out / 3;
    Ok(config)
}

/// Where [`SvrModel::load`] looks for the JSON config of `path`.
pub fn sidecar_config(path: &Path) -> PathBuf {
    config_path(path)
}
