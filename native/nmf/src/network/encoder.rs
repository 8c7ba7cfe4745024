//! PointNet encoder (docs/nmf-architecture.md §1.2): shared per-point MLP as 1×1 Conv1d layers
//! with BatchNorm, max-pool over points, then a small fully connected head to the code z.
//!
//! Points are rows here ([N, C]), so a 1×1 convolution is a linear layer over the rows and
//! BatchNorm normalises the column (channel) axis, exactly as Conv1d/BatchNorm1d on [B, C, N].
use candle_core::{Module, ModuleT, Result, Tensor};
use candle_nn::{batch_norm, linear, BatchNorm, BatchNormConfig, Linear, VarBuilder};

use crate::network::config::NmfConfig;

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
    /// Both paths are differentiable; note that train mode over a single shape makes
    /// fc_bn1/fc_bn2 (which normalise over shapes) output their constant β.
    /// (An inherent method: candle's blanket `ModuleT for M: Module` covers the trait.)
    pub fn forward_t(&self, points: &Tensor, train: bool) -> Result<Tensor> {
        if !train {
            return self.forward_eval(points);
        }
        let x = self.bn1.forward_t(&self.conv1.forward(points)?, train)?.relu()?;
        let x = self.bn2.forward_t(&self.conv2.forward(&x)?, train)?.relu()?;
        let x = self.bn3.forward_t(&self.conv3.forward(&x)?, train)?.relu()?;
        // No ReLU after bn4 (official).
        let x = self.bn4.forward_t(&self.conv4.forward(&x)?, train)?;
        let pooled = column_max(&x)?;
        let x = self.fc_bn1.forward_t(&self.fc1.forward(&pooled)?, train)?.relu()?;
        let x = self.fc_bn2.forward_t(&self.fc2.forward(&x)?, train)?.relu()?;
        self.fc3.forward(&x)
    }

    /// Eval mode with each BatchNorm folded into the layer before it, from the current
    /// parameters at every call (so nothing goes stale). Same mathematics as
    /// `bn(linear(x))`, but one matmul and one bias add instead of five passes over the
    /// [N, C] activations, which dominate the encoder's time on a CPU.
    fn forward_eval(&self, points: &Tensor) -> Result<Tensor> {
        let x = folded(&self.conv1, &self.bn1)?.forward(points)?.relu()?;
        let x = folded(&self.conv2, &self.bn2)?.forward(&x)?.relu()?;
        let x = folded(&self.conv3, &self.bn3)?.forward(&x)?.relu()?;
        // No ReLU after bn4, so the bias commutes with the max-pool: pool the bare matmul and
        // add the bias to the pooled row only.
        let conv4 = folded(&self.conv4, &self.bn4)?;
        let pooled = column_max(&x.matmul(&conv4.weight().t()?)?)?;
        let pooled = match conv4.bias() {
            Some(b) => pooled.broadcast_add(b)?,
            None => pooled,
        };
        let x = folded(&self.fc1, &self.fc_bn1)?.forward(&pooled)?.relu()?;
        let x = folded(&self.fc2, &self.fc_bn2)?.forward(&x)?.relu()?;
        self.fc3.forward(&x)
    }
}

/// Max over the rows of an [N, C] tensor, as [1, C]. candle's `max_keepdim(0)` walks the
/// strided axis and takes ~27 ms on [2562, 1000]; here one pass over the rows finds each
/// column's arg-max and a `gather` picks those entries, which keeps the op differentiable
/// (the gradient goes to the selected entries, as max's does).
fn column_max(x: &Tensor) -> Result<Tensor> {
    let (rows, cols) = x.dims2()?;
    if rows == 0 {
        candle_core::bail!("max-pool over zero points");
    }
    let values = x.detach().contiguous()?.flatten_all()?.to_vec1::<f32>()?;
    let mut max = values[..cols].to_vec();
    let mut arg = vec![0u32; cols];
    for (r, row) in values.chunks_exact(cols).enumerate().skip(1) {
        for ((m, a), &v) in max.iter_mut().zip(arg.iter_mut()).zip(row) {
            // NaN propagates, as in torch.max.
            if v > *m || (v.is_nan() && !m.is_nan()) {
                *m = v;
                *a = r as u32;
            }
        }
    }
    let index = Tensor::from_vec(arg, (1, cols), x.device())?;
    x.contiguous()?.gather(&index, 0)
}

/// `bn ∘ layer` in eval mode as one linear layer: with `k = γ / sqrt(var + ε)`,
/// `W' = diag(k) W` and `b' = k (b − mean) + β`.
fn folded(layer: &Linear, bn: &BatchNorm) -> Result<Linear> {
    let k = (bn.running_var() + bn.eps())?.sqrt()?.recip()?;
    let (k, shift) = match bn.weight_and_bias() {
        Some((gamma, beta)) => ((k * gamma)?, beta.clone()),
        None => (k.clone(), k.zeros_like()?),
    };
    let weight = layer.weight().broadcast_mul(&k.unsqueeze(1)?)?;
    let bias = match layer.bias() {
        Some(b) => (b - bn.running_mean())?,
        None => bn.running_mean().neg()?,
    };
    let bias = ((bias * &k)? + shift)?;
    Ok(Linear::new(weight, Some(bias)))
}

impl Module for Encoder {
    /// Inference: BatchNorm in eval mode with the checkpoint's running statistics.
    fn forward(&self, points: &Tensor) -> Result<Tensor> {
        self.forward_t(points, false)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use candle_core::{DType, Device};

    use super::*;

    #[test]
    fn folded_eval_equals_batchnorm_after_each_layer() {
        let config = NmfConfig { encoder_conv: [8, 8, 16, 12], encoder_fc: [10, 6], latent: 5, ..NmfConfig::small() };
        let dev = Device::Cpu;
        let mut tensors = HashMap::new();
        let mut seed = 1.0f64;
        for (key, shape) in config.expected_tensors() {
            if !key.starts_with("encoder.") {
                continue;
            }
            seed += 1.0;
            let t = Tensor::rand(0.0f32, 1.0, shape.as_slice(), &dev).unwrap();
            // Variances in (0.3, 1.3); everything else in (-1, 1) and off zero-mean.
            let t = if key.ends_with("running_var") { (t + 0.3).unwrap() } else { t.affine(2.0, -1.0 + 0.01 * seed).unwrap() };
            tensors.insert(key, t);
        }
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &dev);
        let enc = Encoder::new(&config, vb.pp("encoder")).unwrap();
        let points = Tensor::randn(0.0f32, 1.0, (57, 3), &dev).unwrap();

        let x = enc.bn1.forward_t(&enc.conv1.forward(&points).unwrap(), false).unwrap().relu().unwrap();
        let x = enc.bn2.forward_t(&enc.conv2.forward(&x).unwrap(), false).unwrap().relu().unwrap();
        let x = enc.bn3.forward_t(&enc.conv3.forward(&x).unwrap(), false).unwrap().relu().unwrap();
        let x = enc.bn4.forward_t(&enc.conv4.forward(&x).unwrap(), false).unwrap();
        let x = x.max_keepdim(0).unwrap();
        let x = enc.fc_bn1.forward_t(&enc.fc1.forward(&x).unwrap(), false).unwrap().relu().unwrap();
        let x = enc.fc_bn2.forward_t(&enc.fc2.forward(&x).unwrap(), false).unwrap().relu().unwrap();
        let reference = enc.fc3.forward(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();

        let folded = enc.forward(&points).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let candle_max = enc.bn4.forward_t(&enc.conv4.forward(&x0(&enc, &points)).unwrap(), false).unwrap();
        assert_eq!(
            column_max(&candle_max).unwrap().to_vec2::<f32>().unwrap(),
            candle_max.max_keepdim(0).unwrap().to_vec2::<f32>().unwrap()
        );
        assert_eq!(folded.len(), 5);
        for (a, b) in folded.iter().zip(&reference) {
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{folded:?} vs {reference:?}");
        }
    }

    fn x0(enc: &Encoder, points: &Tensor) -> Tensor {
        let x = enc.bn1.forward_t(&enc.conv1.forward(points).unwrap(), false).unwrap().relu().unwrap();
        let x = enc.bn2.forward_t(&enc.conv2.forward(&x).unwrap(), false).unwrap().relu().unwrap();
        enc.bn3.forward_t(&enc.conv3.forward(&x).unwrap(), false).unwrap().relu().unwrap()
    }

    #[test]
    fn eval_path_is_differentiable_down_to_the_first_layer() {
        let config = NmfConfig { encoder_conv: [8, 8, 16, 12], encoder_fc: [10, 6], latent: 5, ..NmfConfig::small() };
        let dev = Device::Cpu;
        let varmap = candle_nn::VarMap::new();
        {
            let mut data = varmap.data().lock().unwrap();
            for (key, shape) in config.expected_tensors() {
                if key.starts_with("encoder.") {
                    let t = Tensor::rand(0.3f32, 1.0, shape.as_slice(), &dev).unwrap();
                    let t = if key.ends_with("running_var") { t } else { t.affine(2.0, -1.0).unwrap() };
                    data.insert(key, candle_core::Var::from_tensor(&t).unwrap());
                }
            }
        }
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
        let enc = Encoder::new(&config, vb.pp("encoder")).unwrap();
        let points = Tensor::randn(0.0f32, 1.0, (40, 3), &dev).unwrap();
        // Eval mode only: in train mode fc_bn1/fc_bn2 normalise over the batch of shapes,
        // and one shape (a batch of 1) makes their output the constant β.
        for train in [false] {
            let loss = enc.forward_t(&points, train).unwrap().sqr().unwrap().sum_all().unwrap();
            let grads = loss.backward().unwrap();
            let vars = varmap.data().lock().unwrap();
            let norms: Vec<f32> = ["encoder.conv1.weight", "encoder.conv4.weight", "encoder.fc1.weight"]
                .iter()
                .map(|key| {
                    let g = grads.get(vars[*key].as_tensor()).unwrap_or_else(|| panic!("no gradient for {key}"));
                    g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap()
                })
                .collect();
            assert!(norms.iter().all(|&n| n > 0.0), "train={train}: gradient norms {norms:?}");
        }
    }
}
