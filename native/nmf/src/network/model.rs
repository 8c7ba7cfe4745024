//! `NeuralMeshFlow` (docs/nmf-architecture.md §1.1): encoder → z; template → norm0; then
//! three deform blocks, each followed by its InstanceNorm. The three normalised outputs are
//! the paper's stages M_p0, M_p1, M_p2 (one main flow and two refinement flows).
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use meshflow_mesh::progress::Progress;

use crate::network::checkpoint;
use crate::network::config::NmfConfig;
use crate::network::deform_block::DeformBlock;
use crate::network::encoder::Encoder;
use crate::error::{NmfError, Result};
use crate::network::instance_norm::InstanceNorm;
use crate::network::node_block::{Dynamics, NodeBlock};
use crate::ode::{ErrorNorm, Method, SolveStats};

/// The paper's solver tolerance (`--tolerance`, rtol = atol).
pub const PAPER_TOLERANCE: f64 = 1e-5;

/// How the six NODE solves are integrated. Unlike [`Method`] this does not depend on the
/// shape: the official error norm needs the shape code, which the forward pass supplies.
#[derive(Clone, Debug, PartialEq)]
pub enum Solver {
    /// torchdiffeq dopri5. `official_norm` reproduces the official run's error norm over the
    /// [x | z] state (1000 zero-error latent channels dilute it, docs/ode-solvers.md §2);
    /// without it the norm runs over the 3-D positions only, which is ~18× stricter.
    Dopri5 { rtol: f64, atol: f64, official_norm: bool },
    /// torchdiffeq `rk4` (3/8 rule) with a fixed number of steps per solve.
    Rk4 { steps: usize },
}

impl Default for Solver {
    /// The paper's test settings: dopri5, rtol = atol = 1e-5, official norm.
    fn default() -> Self {
        Solver::Dopri5 { rtol: PAPER_TOLERANCE, atol: PAPER_TOLERANCE, official_norm: true }
    }
}

impl Solver {
    pub fn validate(&self) -> Result<()> {
        match *self {
            Solver::Dopri5 { rtol, atol, .. } => {
                let ok = |v: f64| v.is_finite() && v > 0.0;
                if !ok(rtol) || !ok(atol) {
                    return Err(NmfError::Input(format!(
                        "dopri5 tolerances must be positive and finite, got rtol {rtol}, atol {atol}"
                    )));
                }
            }
            Solver::Rk4 { steps } => {
                if steps == 0 || steps > 100_000 {
                    return Err(NmfError::Input(format!("rk4 steps must be in 1..=100000, got {steps}")));
                }
            }
        }
        Ok(())
    }

    /// The solver method for one shape with code `code`.
    pub fn method(&self, code: &[f32]) -> Method {
        match *self {
            Solver::Dopri5 { rtol, atol, official_norm } => Method::Dopri5 {
                rtol,
                atol,
                norm: if official_norm { ErrorNorm::official_diluted(code) } else { ErrorNorm::State },
            },
            Solver::Rk4 { steps } => Method::Rk4 { steps },
        }
    }

    /// A stricter solver for re-solving an uncertified mesh: tolerances ÷10, or twice the steps.
    pub fn tightened(&self) -> Self {
        match *self {
            Solver::Dopri5 { rtol, atol, official_norm } => {
                Solver::Dopri5 { rtol: rtol / 10.0, atol: atol / 10.0, official_norm }
            }
            Solver::Rk4 { steps } => Solver::Rk4 { steps: steps.saturating_mul(2) },
        }
    }
}

/// Reports progress of one forward pass into the sub-range [start, end] of a [`Progress`],
/// and is where cancellation is honoured (between solves).
#[derive(Clone, Copy)]
pub struct ProgressSpan<'a> {
    pub progress: &'a Progress,
    pub start: f32,
    pub end: f32,
}

impl<'a> ProgressSpan<'a> {
    pub fn whole(progress: &'a Progress) -> Self {
        ProgressSpan { progress, start: 0.0, end: 1.0 }
    }

    fn at(&self, fraction: f32) -> Result<()> {
        self.progress.checkpoint()?;
        self.progress.set(self.start + (self.end - self.start) * fraction);
        Ok(())
    }
}

/// Everything one forward pass produces.
#[derive(Clone, Debug)]
pub struct FlowOutput {
    /// The shape code z.
    pub code: Vec<f32>,
    /// M_p0, M_p1, M_p2: template vertices after each deform block + InstanceNorm, flat V×3.
    pub stages: [Vec<f32>; 3],
    /// One entry per NODE solve, in order db1.l1, db1.l2, db2.l1, …, db3.l2.
    pub solves: Vec<SolveStats>,
    /// Wall time of the encoder, of each NODE solve, and of the four InstanceNorms together.
    pub encode_ms: f64,
    pub solve_ms: Vec<f64>,
    pub norm_ms: f64,
}

impl FlowOutput {
    pub fn nfe(&self) -> Vec<usize> {
        self.solves.iter().map(|s| s.nfe).collect()
    }

    /// The final vertices (M_p2), flat V×3.
    pub fn vertices(&self) -> &[f32] {
        &self.stages[2]
    }
}

#[derive(Debug, Clone)]
pub struct NeuralMeshFlow {
    config: NmfConfig,
    encoder: Encoder,
    db1: DeformBlock,
    db2: DeformBlock,
    db3: DeformBlock,
    norm0: InstanceNorm,
    norm1: InstanceNorm,
    norm2: InstanceNorm,
    norm3: InstanceNorm,
}

impl NeuralMeshFlow {
    /// Build from a `VarBuilder` whose names are the official keys (without `module.`).
    pub fn new(config: &NmfConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let (h, z, nh) = (config.hidden, config.latent, config.norm_hidden);
        Ok(NeuralMeshFlow {
            config: config.clone(),
            encoder: Encoder::new(config, vb.pp("encoder"))?,
            db1: DeformBlock::new(h, z, vb.pp("db1"))?,
            db2: DeformBlock::new(h, z, vb.pp("db2"))?,
            db3: DeformBlock::new(h, z, vb.pp("db3"))?,
            norm0: InstanceNorm::new(z, nh, vb.pp("norm0"))?,
            norm1: InstanceNorm::new(z, nh, vb.pp("norm1"))?,
            norm2: InstanceNorm::new(z, nh, vb.pp("norm2"))?,
            norm3: InstanceNorm::new(z, nh, vb.pp("norm3"))?,
        })
    }

    /// Load weights: this project's safetensors (+ `.json` config next to it) or an authors'
    /// `torch.save`d DataParallel state_dict (zip or legacy format). Tensors are checked
    /// against the config first, so a bad checkpoint names the offending key.
    pub fn load(path: &Path) -> Result<Self> {
        let loaded = checkpoint::load(path)?;
        Self::from_tensors(&loaded.config, loaded.tensors)
    }

    /// Build from already-checked f32 tensors keyed like the official state_dict.
    pub fn from_tensors(config: &NmfConfig, tensors: HashMap<String, Tensor>) -> Result<Self> {
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        Ok(Self::new(config, vb)?)
    }

    pub fn config(&self) -> &NmfConfig {
        &self.config
    }

    /// The end time of every NODE solve. The official time grid is f32
    /// (`torch.tensor([0, time]).type_as(x)`), so its end time is 0.2f32, not 0.2; every path
    /// (inference, fitting, training) uses the same value for identical step sizes.
    pub(crate) fn solve_time(&self) -> f64 {
        self.config.time as f32 as f64
    }

    /// The encoder on one cloud as a tensor, [N, 3] → [1, latent] (differentiable).
    pub fn encode_tensor(&self, points: &Tensor) -> candle_core::Result<Tensor> {
        self.encoder.forward(points)
    }

    /// The stage loop, the one place the network's order is written: `start` (the template)
    /// through norm0, then each deform block's two node blocks, `solve(k, block, state)` for
    /// k = 0..6 in order, followed by the block's InstanceNorm, `normalise(norm, state)`. The
    /// states after the three norms are the stages M_p0, M_p1, M_p2. The caller supplies the
    /// arithmetic: adaptive numeric solves for inference, tensor RK4 for fitting and training,
    /// one shape or a batch.
    pub(crate) fn flow<S: Clone, E>(
        &self,
        start: S,
        mut solve: impl FnMut(usize, &NodeBlock, S) -> std::result::Result<S, E>,
        mut normalise: impl FnMut(&InstanceNorm, S) -> std::result::Result<S, E>,
    ) -> std::result::Result<[S; 3], E> {
        let mut x = normalise(&self.norm0, start)?;
        let mut stages = Vec::with_capacity(3);
        for (i, (db, norm)) in [(&self.db1, &self.norm1), (&self.db2, &self.norm2), (&self.db3, &self.norm3)]
            .into_iter()
            .enumerate()
        {
            for (j, block) in db.blocks().into_iter().enumerate() {
                x = solve(2 * i + j, block, x)?;
            }
            x = normalise(norm, x)?;
            stages.push(x.clone());
        }
        match <[S; 3]>::try_from(stages) {
            Ok(stages) => Ok(stages),
            Err(_) => unreachable!("three deform blocks give three stages"),
        }
    }

    /// The shape code z for points (flat N×3), fed to the encoder as given.
    pub fn encode(&self, points: &[f32]) -> Result<Vec<f32>> {
        let n = check_points("points", points)?;
        let x = Tensor::from_slice(points, (n, 3), &Device::Cpu)?;
        Ok(self.encoder.forward(&x)?.flatten_all()?.to_vec1::<f32>()?)
    }

    /// The raw network: encode `points`, flow the `template` vertices (flat V×3) through the
    /// three deform blocks. Progress goes into `span`; cancellation is checked between solves
    /// and before every solver step.
    pub fn forward(
        &self,
        points: &[f32],
        template: &[f32],
        solver: &Solver,
        dynamics: Dynamics,
        span: ProgressSpan<'_>,
    ) -> Result<FlowOutput> {
        solver.validate()?;
        let v = check_points("template vertices", template)?;
        span.at(0.0)?;
        let clock = Instant::now();
        let code = self.encode(points)?;
        let encode_ms = elapsed_ms(clock);
        if let Some(i) = code.iter().position(|c| !c.is_finite()) {
            return Err(NmfError::Input(format!("the encoder produced a non-finite code (entry {i}): bad weights?")));
        }
        let code_t = Tensor::from_slice(&code, (1, code.len()), &Device::Cpu)?;
        let method = solver.method(&code);
        let time = self.solve_time();

        let mut norm_ms = 0.0;
        let mut solves = Vec::with_capacity(6);
        let mut solve_ms = Vec::with_capacity(6);
        let stages = self.flow(
            template.to_vec(),
            |k, block, mut x| -> Result<Vec<f32>> {
                span.at(k as f32 / 6.0)?;
                let clock = Instant::now();
                solves.push(block.integrate_until(&mut x, &code, time, &method, dynamics, span.progress.cancel_flag())?);
                solve_ms.push(elapsed_ms(clock));
                Ok(x)
            },
            |norm, x| -> Result<Vec<f32>> {
                let clock = Instant::now();
                let t = Tensor::from_slice(&x, (v, 3), &Device::Cpu)?;
                let normalised = norm.forward(&t, &code_t)?.flatten_all()?.to_vec1::<f32>()?;
                norm_ms += elapsed_ms(clock);
                Ok(normalised)
            },
        )?;
        span.at(1.0)?;
        Ok(FlowOutput { code, stages, solves, encode_ms, solve_ms, norm_ms })
    }
}

fn elapsed_ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

/// Number of points in a flat N×3 buffer, after checking it is non-empty and finite.
fn check_points(what: &str, flat: &[f32]) -> Result<usize> {
    if flat.is_empty() {
        return Err(NmfError::Input(format!("{what}: no points")));
    }
    if flat.len() % 3 != 0 {
        return Err(NmfError::Input(format!("{what}: {} values are not N×3", flat.len())));
    }
    if let Some(i) = flat.iter().position(|c| !c.is_finite()) {
        return Err(NmfError::Input(format!("{what}: point {} has a non-finite coordinate", i / 3)));
    }
    Ok(flat.len() / 3)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::trainer::initial_varmap;
    use meshflow_mesh::rng::SplitMix64;

    fn flow(model: &NeuralMeshFlow, points: &[f32], template: &[f32], dynamics: Dynamics) -> [Vec<f32>; 3] {
        let progress = Progress::new();
        model
            .forward(points, template, &Solver::Rk4 { steps: 2 }, dynamics, ProgressSpan::whole(&progress))
            .unwrap()
            .stages
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    /// A model built on a training `VarMap` shares its variables with the optimiser, which
    /// changes them in place: the fused kernel must integrate the weights as they are when it
    /// runs, as the candle dynamics do, not a copy taken when the model was built.
    #[test]
    fn fused_dynamics_follow_weights_changed_after_construction() {
        let config = NmfConfig::tiny(8);
        let varmap = initial_varmap(&config, &mut SplitMix64::new(3)).unwrap();
        let model = NeuralMeshFlow::new(&config, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        let mut rng = SplitMix64::new(9);
        let points: Vec<f32> = (0..200 * 3).map(|_| rng.symmetric(0.8)).collect();
        let template = crate::template::Template::icosphere(1).unwrap().flat_vertices();

        let before = flow(&model, &points, &template, Dynamics::Fused);
        let candle_before = flow(&model, &points, &template, Dynamics::Candle);
        for k in 0..3 {
            assert!(max_diff(&before[k], &candle_before[k]) <= 1e-5, "stage {k} before the update");
        }

        // What an optimiser step does: every variable overwritten in place.
        let other = initial_varmap(&config, &mut SplitMix64::new(4)).unwrap();
        let new_values = other.data().lock().unwrap();
        for (key, var) in varmap.data().lock().unwrap().iter() {
            var.set(new_values[key].as_tensor()).unwrap();
        }
        let after = flow(&model, &points, &template, Dynamics::Fused);
        let candle_after = flow(&model, &points, &template, Dynamics::Candle);
        assert!(max_diff(&after[2], &before[2]) > 1e-2, "the update changes the flow");
        for k in 0..3 {
            let d = max_diff(&after[k], &candle_after[k]);
            assert!(d <= 1e-5, "stage {k}: fused differs from candle by {d} after the update");
        }
        // And a model loaded from those values (fixed tensors, copied once) agrees.
        let tensors: HashMap<String, Tensor> =
            new_values.iter().map(|(k, v)| (k.clone(), v.as_tensor().copy().unwrap())).collect();
        let loaded = NeuralMeshFlow::from_tensors(&config, tensors).unwrap();
        let reloaded = flow(&loaded, &points, &template, Dynamics::Fused);
        assert!(max_diff(&reloaded[2], &after[2]) <= 1e-5);
    }
}
