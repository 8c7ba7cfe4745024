//! The differentiable forward pass used for training: the same [`NeuralMeshFlow`] structs
//! (and so the same checkpoint keys) as inference, batched over B shapes, with every NODE
//! solve integrated by [`crate::train::rk4`] on tensors so that gradients reach every weight.
//!
//! BatchNorm stays in eval mode (its running statistics fixed at mean 0, variance 1, i.e. a
//! learned per-channel affine map). Reason: a batch of B codes is too small for stable batch
//! statistics in the encoder head (`fc_bn1/2` see one vector per shape), and eval-mode BN makes
//! training and inference compute exactly the same function.
use candle_core::{Result, Tensor};

use crate::network::instance_norm::InstanceNorm;
use crate::network::model::NeuralMeshFlow;
use crate::fit::scheme::{self, Scheme};
use crate::network::node_block::NodeBlock;

/// How each of the six deformation blocks moves the vertices.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arch {
    /// Neural Mesh Flow: each block integrates its velocity field over [0, time] (RK4), a
    /// diffeomorphism of R³, so the template cannot fold onto itself.
    #[default]
    Nmf,
    /// The MLP-deformation baseline (AtlasNet-sphere style, the paper's "regularizer's
    /// dilemma"): the same networks with the same keys and parameter count, but each block is
    /// one residual MLP step x ← x + f(x, z) with no ODE. Nothing keeps that map injective,
    /// so its meshes may fold and self-intersect.
    Mlp,
}

/// M_p0, M_p1, M_p2 as [B, V, 3] tensors, and the codes [B, latent].
pub struct Stages {
    pub code: Tensor,
    pub stages: [Tensor; 3],
}

/// Instance norm over the vertices of each shape: `x` [B, V, 3], `code` [B, latent].
fn normalise(norm: &InstanceNorm, x: &Tensor, code: &Tensor) -> Result<Tensor> {
    let scale = norm.scale(code)?.unsqueeze(1)?;
    x.broadcast_sub(&x.mean_keepdim(1)?)?.broadcast_mul(&scale)
}

/// One NODE block over [0, time] in `steps` steps of `scheme`: `x` [B, V, 3], `code` [B, latent].
fn solve(
    block: &NodeBlock,
    x: &Tensor,
    code: &Tensor,
    time: f64,
    scheme: Scheme,
    steps: usize,
    arch: Arch,
) -> Result<Tensor> {
    let (b, v, _) = x.dims3()?;
    let func = block.odefunc();
    // cond(z) once per shape, repeated over that shape's vertices, so every matmul is one
    // [B·V, H] × [H, H] product.
    let s = func.shape_condition(code)?;
    let hidden = s.dim(1)?;
    let s = s
        .unsqueeze(1)?
        .broadcast_as((b, v, hidden))?
        .contiguous()?
        .reshape((b * v, hidden))?;
    let flat = x.reshape((b * v, 3))?;
    let out = match arch {
        Arch::Nmf => scheme::integrate(scheme, |y| func.velocity(y, &s), &flat, time, steps)?,
        Arch::Mlp => (&flat + func.velocity(&flat, &s)?)?,
    };
    out.reshape((b, v, 3))
}

/// Encode each cloud of `points` [B, N, 3] and flow `template` [V, 3] through the network.
pub fn forward(
    model: &NeuralMeshFlow,
    points: &Tensor,
    template: &Tensor,
    rk4_steps: usize,
) -> Result<Stages> {
    forward_arch(model, points, template, rk4_steps, Arch::Nmf)
}

/// [`forward`] for either architecture (`rk4_steps` is unused by [`Arch::Mlp`]).
pub fn forward_arch(
    model: &NeuralMeshFlow,
    points: &Tensor,
    template: &Tensor,
    rk4_steps: usize,
    arch: Arch,
) -> Result<Stages> {
    forward_scheme(model, points, template, Scheme::Rk4, rk4_steps, arch)
}

/// [`forward_arch`] with every NODE block integrated in `steps` steps of `scheme` (the
/// fit engine's schemes, [`crate::fit::scheme`]; `Scheme::Rk4` is [`forward_arch`]).
pub fn forward_scheme(
    model: &NeuralMeshFlow,
    points: &Tensor,
    template: &Tensor,
    scheme: Scheme,
    steps: usize,
    arch: Arch,
) -> Result<Stages> {
    let (b, _, _) = points.dims3()?;
    let (v, _) = template.dims2()?;
    let codes = (0..b)
        .map(|i| model.encode_tensor(&points.get(i)?))
        .collect::<Result<Vec<_>>>()?;
    let code = Tensor::cat(&codes, 0)?;
    let time = model.solve_time();
    let start = template.unsqueeze(0)?.broadcast_as((b, v, 3))?.contiguous()?;
    let stages = model.flow(
        start,
        |_, block, x| solve(block, &x, &code, time, scheme, steps, arch),
        |norm, x| normalise(norm, &x, &code),
    )?;
    Ok(Stages { code, stages })
}

/// Inference through the training forward pass for one cloud: `points` flat N×3 (unit
/// sphere), `template` flat V×3; returns M_p2's vertices, flat V×3. This is how the MLP
/// baseline ([`Arch::Mlp`]) runs at test time, since it has no ODE for the inference engine.
pub fn deform(
    model: &NeuralMeshFlow,
    points: &[f32],
    template: &[f32],
    rk4_steps: usize,
    arch: Arch,
) -> Result<Vec<f32>> {
    let device = candle_core::Device::Cpu;
    let points = Tensor::from_slice(points, (1, points.len() / 3, 3), &device)?;
    let template = Tensor::from_slice(template, (template.len() / 3, 3), &device)?;
    let out = forward_arch(model, &points, &template, rk4_steps, arch)?;
    out.stages[2].flatten_all()?.to_vec1::<f32>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::config::NmfConfig;
    use crate::train::chamfer::chamfer_loss;
    use meshflow_mesh::rng::SplitMix64;
    use crate::train::trainer::initial_varmap;
    use candle_core::{DType, Device};
    use candle_nn::VarBuilder;

    /// Every trained parameter must get a gradient through the training forward pass: a
    /// non-differentiable shortcut anywhere in the network (e.g. a max-pool computed on
    /// plain values) would silently freeze the layers before it.
    #[test]
    fn every_parameter_receives_a_gradient() {
        // Wide enough that no layer's ReLUs are all inactive for both shapes.
        let config = NmfConfig::tiny(16);
        let mut rng = SplitMix64::new(2);
        let varmap = initial_varmap(&config, &mut rng).unwrap();
        let model = NeuralMeshFlow::new(&config, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        let points: Vec<f32> = (0..2 * 64 * 3).map(|_| rng.symmetric(0.8)).collect();
        let points = Tensor::from_vec(points, (2, 64, 3), &Device::Cpu).unwrap();
        let template = crate::template::Template::icosphere(1).unwrap();
        let template = Tensor::from_vec(template.flat_vertices(), (template.vertex_count(), 3), &Device::Cpu).unwrap();
        // Both architectures use every weight; they must compute different maps.
        let mut finals = Vec::new();
        for arch in [Arch::Nmf, Arch::Mlp] {
            let out = forward_arch(&model, &points, &template, 1, arch).unwrap();
            let loss = (chamfer_loss(&out.stages[0], &points).unwrap() + chamfer_loss(&out.stages[2], &points).unwrap())
                .unwrap();
            let grads = loss.backward().unwrap();
            for (key, var) in varmap.data().lock().unwrap().iter() {
                if key.contains("running_") {
                    continue;
                }
                let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{key} gets no gradient ({arch:?})"));
                let size = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(size > 0.0 && size.is_finite(), "{key}: gradient norm² {size}");
            }
            finals.push(out.stages[2].flatten_all().unwrap().to_vec1::<f32>().unwrap());
        }
        assert!(finals[0].iter().zip(&finals[1]).any(|(a, b)| (a - b).abs() > 1e-3));
    }
}
