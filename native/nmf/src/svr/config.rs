//! SVR network sizes and the preprocessing contract, stored as the JSON next to the
//! safetensors weights (`svr-small.safetensors` → `svr-small.json`).
use serde::{Deserialize, Serialize};

use crate::error::{NmfError, Result};

/// How a decoded image becomes the network input (see `svr/mod.rs` for the whole contract).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preprocessing {
    /// This project's models: `[1, 3, H, W]` RGB in [0, 1], nothing else.
    Plain,
    /// The authors' `PointsSVR` input (docs/nmf-single-view.md §2), reproduced so `epoch_370`
    /// sees what it was trained on. Starting from the plain H×W×3 image in [0, 1]:
    /// - `normalize_imagenet` indexes dimension 1 of the H×W×3 array, so it "normalises"
    ///   pixel **columns** 0, 1, 2 (all channels): column c ← (column c − mean[c]) / std[c]
    ///   with mean = [0.485, 0.456, 0.406], std = [0.229, 0.224, 0.225]; all other pixels
    ///   stay un-normalised;
    /// - `.transpose(0, 2)` turns H×W×3 into 3×W×H: the image is spatially transposed
    ///   (tensor element [c, x, y] = pixel at row y, column x).
    AuthorsQuirks,
}

/// The authors' (ImageNet) mean and std that `normalize_imagenet` applies to columns 0–2.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EncoderConfig {
    /// Strided 3×3 convolutions (the first 5×5) with ReLU, global average pool, one linear
    /// layer to the feature. `channels[i]` is the width of conv{i+1}; each halves the size.
    Small { channels: Vec<usize>, feature: usize },
    /// torchvision ResNet-18 including its ImageNet `fc` (feature = its 1000 logits).
    ResNet18,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SvrConfig {
    pub encoder: EncoderConfig,
    /// Widths of the decoder's two hidden layers (`decoder.0`, `decoder.2`).
    pub decoder_hidden: [usize; 2],
    /// Number of predicted points P (`decoder.4` outputs P×3).
    pub points: usize,
    pub preprocessing: Preprocessing,
    /// RGB the image front composites transparent pixels over (the training renders' ground).
    pub background: [f32; 3],
}

impl SvrConfig {
    /// The authors' `PointsSVR`: ResNet-18 → 1000 → 2000 → 2000 → 3072 (1024 points).
    /// Their renders are read with alpha dropped, so the ground is whatever RGB R2N2 stored
    /// under alpha 0; black (the PNG's zeroed transparent pixels) is assumed here.
    pub fn authors() -> Self {
        SvrConfig {
            encoder: EncoderConfig::ResNet18,
            decoder_hidden: [2000, 2000],
            points: 1024,
            preprocessing: Preprocessing::AuthorsQuirks,
            background: [0.0, 0.0, 0.0],
        }
    }

    /// This project's CPU-trained network (sizes measured in tools/svr/RESULTS.md).
    pub fn small() -> Self {
        SvrConfig {
            encoder: EncoderConfig::Small { channels: vec![32, 64, 128, 256], feature: 256 },
            decoder_hidden: [512, 512],
            points: 1024,
            preprocessing: Preprocessing::Plain,
            background: [1.0, 1.0, 1.0],
        }
    }

    /// Width of the feature the encoder hands the decoder.
    pub fn feature(&self) -> usize {
        match &self.encoder {
            EncoderConfig::Small { feature, .. } => *feature,
            EncoderConfig::ResNet18 => 1000,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(NmfError::Config(m));
        if let EncoderConfig::Small { channels, feature } = &self.encoder {
            if channels.is_empty() || channels.len() > 6 {
                return bad(format!("the small encoder needs 1..=6 conv layers, got {}", channels.len()));
            }
            for (i, &c) in channels.iter().enumerate() {
                if c == 0 || c > 4096 {
                    return bad(format!("encoder channels[{i}] = {c} is outside 1..=4096"));
                }
            }
            if *feature == 0 || *feature > 65536 {
                return bad(format!("encoder feature = {feature} is outside 1..=65536"));
            }
        }
        for (i, &w) in self.decoder_hidden.iter().enumerate() {
            if w == 0 || w > 65536 {
                return bad(format!("decoder_hidden[{i}] = {w} is outside 1..=65536"));
            }
        }
        if self.points < 4 || self.points > 1 << 16 {
            return bad(format!("points = {} is outside 4..=65536", self.points));
        }
        if self.background.iter().any(|c| !(0.0..=1.0).contains(c)) {
            return bad(format!("background {:?} is not RGB in [0, 1]", self.background));
        }
        Ok(())
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("SvrConfig serialises")
    }

    pub fn from_json(text: &str) -> Result<Self> {
        let config: SvrConfig =
            serde_json::from_str(text).map_err(|e| NmfError::Config(format!("SVR config JSON: {e}")))?;
        config.validate()?;
        Ok(config)
    }
}
