//! PointNet encoder (official-nmf-code.md §1.2): shared per-point MLP as 1×1 Conv1d layers
//! with BatchNorm, max-pool over points, then a small fully connected head to the code z.
//!
//! Points are rows here ([N, C]), so a 1×1 convolution is a linear layer over the rows and
//! BatchNorm normalises the column (channel) axis, exactly as Conv1d/BatchNorm1d on [B, C, N].
use candle_core::{Module, ModuleT, Result, Tensor};
use candle_nn::{batch_norm, linear, BatchNorm, BatchNormConfig, Linear, VarBuilder};

use crate::config::NmfConfig;

/// torch's BatchNorm1d defaults; only eps matters in eval mode.
fn bn_config() -> BatchNormConfig {
    BatchNormConfig { eps: 1e-5, remove_mean: true, affine: true, momentum: 0.1 }
}

/// A Conv1d with kernel size 1, stored as torch does ([out, in, 1]), applied as a linear map.
fn pointwise_conv(inputs: usize, outputs: usize, vb: VarBuilder) -> Result<Linear> {
    let weight = vb.get((outputs, inputs, 1), "weight")?.reshape((outputs, inputs))?;
    let bias = vb.get(outputs, "bias")?;
    Ok(Linear::new(weight, Some(bias)))
}

#[derive(Debug, Clone)]
pub struct Encoder {
    conv1: Linear,
    conv2: Linear,
    conv3: Linear,
    conv4: Linear,
    bn1: BatchNorm,
    bn2: BatchNorm,
    bn3: BatchNorm,
    bn4: BatchNorm,
    fc1: Linear,
    fc2: Linear,
    fc_bn1: BatchNorm,
    fc_bn2: BatchNorm,
    fc3: Linear,
}

impl Encoder {
    pub fn new(config: &NmfConfig, vb: VarBuilder) -> Result<Self> {
        let [c1, c2, c3, c4] = config.encoder_conv;
        let [f1, f2] = config.encoder_fc;
        Ok(Encoder {
            conv1: pointwise_conv(3, c1, vb.pp("conv1"))?,
            conv2: pointwise_conv(c1, c2, vb.pp("conv2"))?,
            conv3: pointwise_conv(c2, c3, vb.pp("conv3"))?,
            conv4: pointwise_conv(c3, c4, vb.pp("conv4"))?,
            bn1: batch_norm(c1, bn_config(), vb.pp("bn1"))?,
            bn2: batch_norm(c2, bn_config(), vb.pp("bn2"))?,
            bn3: batch_norm(c3, bn_config(), vb.pp("bn3"))?,
            bn4: batch_norm(c4, bn_config(), vb.pp("bn4"))?,
            fc1: linear(c4, f1, vb.pp("fc1"))?,
            fc2: linear(f1, f2, vb.pp("fc2"))?,
            fc_bn1: batch_norm(f1, bn_config(), vb.pp("fc_bn1"))?,
            fc_bn2: batch_norm(f2, bn_config(), vb.pp("fc_bn2"))?,
            fc3: linear(f2, config.latent, vb.pp("fc3"))?,
        })
    }
}

impl Encoder {
    /// `points`: [N, 3] for one shape; returns the code z as [1, latent].
    /// `train` selects BatchNorm's batch statistics (training) or running statistics (eval).
    /// (An inherent method: candle's blanket `ModuleT for M: Module` covers the trait.)
    pub fn forward_t(&self, points: &Tensor, train: bool) -> Result<Tensor> {
        let x = self.bn1.forward_t(&self.conv1.forward(points)?, train)?.relu()?;
        let x = self.bn2.forward_t(&self.conv2.forward(&x)?, train)?.relu()?;
        let x = self.bn3.forward_t(&self.conv3.forward(&x)?, train)?.relu()?;
        // No ReLU after bn4 (official).
        let x = self.bn4.forward_t(&self.conv4.forward(&x)?, train)?;
        let pooled = x.max_keepdim(0)?;
        let x = self.fc_bn1.forward_t(&self.fc1.forward(&pooled)?, train)?.relu()?;
        let x = self.fc_bn2.forward_t(&self.fc2.forward(&x)?, train)?.relu()?;
        self.fc3.forward(&x)
    }
}

impl Module for Encoder {
    /// Inference: BatchNorm in eval mode with the checkpoint's running statistics.
    fn forward(&self, points: &Tensor) -> Result<Tensor> {
        self.forward_t(points, false)
    }
}
