//! NMF's InstanceNorm (docs/nmf-architecture.md §1.6): centre the vertices on their plain mean
//! and scale each axis by `1 − sigmoid(MLP(z))` ∈ (0, 1). No learned shift, so every output
//! is zero-mean. Keys: `norm.0` (Linear latent→hidden), ReLU, `norm.2` (Linear hidden→3), Sigmoid.
use candle_core::{Result, Tensor};
use candle_nn::{linear, Linear, Module, VarBuilder};

#[derive(Debug, Clone)]
pub struct InstanceNorm {
    norm0: Linear,
    norm2: Linear,
}

impl InstanceNorm {
    pub fn new(latent: usize, hidden: usize, vb: VarBuilder) -> Result<Self> {
        let vb = vb.pp("norm");
        Ok(InstanceNorm { norm0: linear(latent, hidden, vb.pp("0"))?, norm2: linear(hidden, 3, vb.pp("2"))? })
    }

    /// The per-axis scale `1 − sigmoid(MLP(z))`, [1, 3], for a code of [1, latent].
    pub fn scale(&self, code: &Tensor) -> Result<Tensor> {
        let s = candle_nn::ops::sigmoid(&self.norm2.forward(&self.norm0.forward(code)?.relu()?)?)?;
        s.affine(-1.0, 1.0)
    }

    /// `x`: vertices [V, 3]; `code`: [1, latent].
    pub fn forward(&self, x: &Tensor, code: &Tensor) -> Result<Tensor> {
        x.broadcast_sub(&x.mean_keepdim(0)?)?.broadcast_mul(&self.scale(code)?)
    }
}
