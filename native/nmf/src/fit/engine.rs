//! The fit engine: one Adam step of the fit loss ([`super`]'s module documentation) with a
//! hand-written backward instead of candle autograd.
//!
//! - Forward: InstanceNorm 0, then for each deform block its two NODE blocks by RK4 (3/8
//!   rule, as `train::rk4`; or the cheaper midpoint or Euler rule, [`super::scheme`]) and
//!   its InstanceNorm. The backward runs the dynamics'
//!   vector-Jacobian product ([`super::dynamics_grad`]) through each RK4 stage. Where the
//!   activations of every stage of every solve fit in [`KEEP_ACTIVATIONS_BYTES`] (the
//!   level-3 template of the shipped model: 95 MB), the forward keeps them and the backward
//!   reads them; otherwise only each RK4 step's start state is kept (checkpointed
//!   integration) and the backward recomputes a step's stages from it, one extra dynamics
//!   evaluation per VJP. Either way memory is a fixed workspace sized at construction: it
//!   does not grow with fit iterations.
//! - Threads: the dynamics act on each point alone, so the points are split into one
//!   contiguous chunk per rayon worker and each chunk integrates (and back-propagates)
//!   every NODE block by itself, with its own activations and gradient buffer; the chunk
//!   gradients are summed once per block. Only the InstanceNorms (a mean over all points)
//!   and the loss join the chunks.
//! - Loss: surface samples and KD-tree Chamfer ([`super::loss_grad`]).
use meshflow_mesh::kdtree::KdTree;
use meshflow_mesh::Vec3;
use rayon::prelude::*;

use super::dynamics_grad::{self, Activations, DynamicsGrad, DynamicsView, PackedWeights, VjpScratch};
use super::loss_grad::{ChamferGrad, SurfaceSamples};
use super::normal_term::NormalTerm;
use super::params::{DynamicsRanges, FlowLayout};
use super::regularise::MeshRegulariser;
use super::scheme::Scheme;
use crate::network::config::NmfConfig;
use crate::error::{NmfError, Result};
use meshflow_mesh::rng::SplitMix64;

/// Fewest points a chunk gets (below this a thread's share costs more than it saves).
const MIN_CHUNK_ROWS: usize = 64;

/// Most bytes of kept activations (all chunks, every stage of every solve) for which the
/// backward reads the forward's activations instead of recomputing them: a quarter of the
/// dynamics FLOPs of a step for memory that a desktop has to spare.
pub const KEEP_ACTIVATIONS_BYTES: usize = 160 << 20;

/// What one step draws and weighs: points per surface sample, the loss weights and the
/// regularisers on M_p2 ([`super::regularise`]).
#[derive(Clone, Copy, Debug)]
pub struct LossSettings {
    pub surface_samples: usize,
    /// Weights of L_v, L_p1, L_p2 (divided by their sum).
    pub weights: [f64; 3],
    /// Weight of the uniform Laplacian of M_p2's vertices (added to the normalised Chamfer).
    pub laplacian: f64,
    /// Weight of M_p2's mean squared edge length (added to the normalised Chamfer).
    pub edge_length: f64,
    /// Weight of the normal term on M_p2's samples ([`super::normal_term`]; added to the
    /// normalised Chamfer), applied when the step is given the target's normals.
    pub normal: f64,
}

impl LossSettings {
    /// The training loss alone: Chamfer terms with `weights`, no regulariser.
    pub fn chamfer(surface_samples: usize, weights: [f64; 3]) -> Self {
        LossSettings { surface_samples, weights, laplacian: 0.0, edge_length: 0.0, normal: 0.0 }
    }
}

/// Seconds of the phases of the last [`FitEngine::step`] (for the profile in bench/fit).
#[derive(Clone, Copy, Debug, Default)]
pub struct StepTimes {
    pub forward: f64,
    /// Surface sampling, KD-trees and Chamfer with its gradient.
    pub loss: f64,
    pub backward: f64,
    pub adam: f64,
}

/// One chunk of points: its share of every buffer the dynamics need.
struct Chunk {
    rows: usize,
    /// RK steps per solve.
    steps: usize,
    scheme: Scheme,
    /// Whether `act` holds every stage of every solve ([`KEEP_ACTIVATIONS_BYTES`]).
    keep: bool,
    /// Kept: the activations of every stage, `[node][step][stage]`. Otherwise those of the
    /// stages of one step, recomputed by the backward from the step's checkpoint.
    act: Vec<Activations>,
    /// Kept: every stage's input state, `[node][step][stage][rows × 3]`; otherwise empty.
    kept_stages: Vec<f32>,
    scratch: VjpScratch,
    grad: DynamicsGrad,
    /// Start state of every RK4 step of every NODE block: [block][step][rows × 3].
    checkpoints: Vec<f32>,
    stage: [Vec<f32>; 4],
    k: [Vec<f32>; 4],
    gk: [Vec<f32>; 4],
    gtmp: Vec<f32>,
}

/// The engine; see the module documentation.
pub struct FitEngine {
    config: NmfConfig,
    rk4_steps: usize,
    scheme: Scheme,
    layout: FlowLayout,
    /// The fitted parameters (layout [`FlowLayout`]); read them with [`FitEngine::params`].
    params: Vec<f32>,
    grad: Vec<f32>,
    adam_m: Vec<f32>,
    adam_v: Vec<f32>,
    adam_steps: i32,
    code: Vec<f32>,
    /// ∂loss/∂code of the last backward (what training back-propagates into the encoder).
    code_grad: Vec<f32>,
    template: Vec<f32>,
    faces: Vec<[u32; 3]>,
    n: usize,
    dts: Vec<f32>,
    chunk_rows: usize,
    chunks: Vec<Chunk>,
    /// Per NODE block: s = tanh(cond z).
    conditions: Vec<Vec<f32>>,
    /// Per NODE block: its weights in the dynamics path's layouts, repacked every forward.
    packed: Vec<PackedWeights>,
    /// Per InstanceNorm: relu(norm.0 z), sigmoid(norm.2 …), and the input it normalised.
    norm_hidden: Vec<Vec<f32>>,
    norm_sigmoid: Vec<[f32; 3]>,
    norm_inputs: Vec<Vec<f32>>,
    /// M_p0, M_p1, M_p2 of the last forward, and ∂loss/∂ each.
    stages: [Vec<f32>; 3],
    stage_grads: [Vec<f32>; 3],
    state: Vec<f32>,
    samples: SurfaceSamples,
    chamfer: ChamferGrad,
    vertex_points: Vec<Vec3>,
    regulariser: MeshRegulariser,
    normal_term: NormalTerm,
    /// The input normals paired with M_p2's samples, reused between steps.
    paired_normals: Vec<Vec3>,
    /// L_n of the last loss (NaN when it had no normals).
    normal_loss: f64,
    /// L_v, L_p1, L_p2 of the last loss (unweighted).
    terms: [f64; 3],
    loss: LossSettings,
    /// Phase times of the last step.
    pub times: StepTimes,
}

impl FitEngine {
    /// An engine for `config` starting from `params` (gathered by [`FlowLayout::gather`]),
    /// the fixed code `code`, the template (flat V×3 and its faces), the flow time and RK4
    /// steps. Splits the points over the current rayon pool's threads.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        config: &NmfConfig,
        params: Vec<f32>,
        code: &[f32],
        template: &[f32],
        faces: &[[u32; 3]],
        rk4_steps: usize,
        loss: LossSettings,
    ) -> Result<Self> {
        Self::with_activation_budget(config, params, code, template, faces, rk4_steps, loss, KEEP_ACTIVATIONS_BYTES)
    }

    /// [`FitEngine::new`] keeping activations only up to `keep_bytes` (0: always recompute).
    #[allow(clippy::too_many_arguments)]
    pub fn with_activation_budget(
        config: &NmfConfig,
        params: Vec<f32>,
        code: &[f32],
        template: &[f32],
        faces: &[[u32; 3]],
        rk4_steps: usize,
        loss: LossSettings,
        keep_bytes: usize,
    ) -> Result<Self> {
        Self::with_scheme(config, params, code, template, faces, Scheme::Rk4, rk4_steps, loss, keep_bytes)
    }

    /// [`FitEngine::with_activation_budget`] integrating with `scheme` in `rk4_steps` steps
    /// per solve ([`Scheme`]; the buffers hold its stages).
    #[allow(clippy::too_many_arguments)]
    pub fn with_scheme(
        config: &NmfConfig,
        params: Vec<f32>,
        code: &[f32],
        template: &[f32],
        faces: &[[u32; 3]],
        scheme: Scheme,
        rk4_steps: usize,
        loss: LossSettings,
        keep_bytes: usize,
    ) -> Result<Self> {
        let layout = FlowLayout::new(config);
        if params.len() != layout.len || code.len() != config.latent || template.len() % 3 != 0 || rk4_steps == 0 {
            return Err(NmfError::Input(format!(
                "fit engine: {} parameters (need {}), code of {} (need {}), {} template coordinates, {rk4_steps} RK4 steps",
                params.len(),
                layout.len,
                code.len(),
                config.latent,
                template.len()
            )));
        }
        let n = template.len() / 3;
        if faces.is_empty() || faces.iter().flatten().any(|&i| i as usize >= n) {
            return Err(NmfError::Input("fit engine: the template's faces must index its vertices".into()));
        }
        // The same f32 time grid as train::rk4.
        let time = config.time as f32 as f64;
        let h = time / rk4_steps as f64;
        let grid = |i: usize| if i == rk4_steps { time } else { i as f64 * h };
        let dts: Vec<f32> = (0..rk4_steps).map(|i| (grid(i + 1) - grid(i)) as f32).collect();
        let threads = rayon::current_num_threads().max(1);
        let chunk_count = threads.min(n / MIN_CHUNK_ROWS).max(1);
        let chunk_rows = n.div_ceil(chunk_count);
        let hidden = config.hidden;
        let stages = scheme.stages();
        let evals = 6 * rk4_steps * stages;
        let keep = evals.saturating_mul(Activations::bytes(n, hidden)) <= keep_bytes;
        let chunks = (0..n.div_ceil(chunk_rows))
            .map(|c| {
                let rows = chunk_rows.min(n - c * chunk_rows);
                let small = || vec![0.0f32; rows * 3];
                Chunk {
                    rows,
                    steps: rk4_steps,
                    scheme,
                    keep,
                    act: (0..if keep { evals } else { stages }).map(|_| Activations::new(rows, hidden)).collect(),
                    kept_stages: if keep { vec![0.0; evals * rows * 3] } else { Vec::new() },
                    scratch: VjpScratch::new(rows, hidden),
                    grad: DynamicsGrad::zeros(hidden),
                    checkpoints: vec![0.0; 6 * rk4_steps * rows * 3],
                    stage: [small(), small(), small(), small()],
                    k: [small(), small(), small(), small()],
                    gk: [small(), small(), small(), small()],
                    gtmp: small(),
                }
            })
            .collect();
        let len = layout.len;
        Ok(FitEngine {
            config: config.clone(),
            rk4_steps,
            scheme,
            regulariser: MeshRegulariser::new(faces, n),
            normal_term: NormalTerm::default(),
            paired_normals: Vec::new(),
            normal_loss: f64::NAN,
            terms: [f64::NAN; 3],
            params,
            grad: vec![0.0; len],
            adam_m: vec![0.0; len],
            adam_v: vec![0.0; len],
            adam_steps: 0,
            code: code.to_vec(),
            code_grad: vec![0.0; code.len()],
            template: template.to_vec(),
            faces: faces.to_vec(),
            n,
            dts,
            chunk_rows,
            chunks,
            conditions: vec![vec![0.0; hidden]; 6],
            packed: (0..6).map(|_| PackedWeights::new(hidden)).collect(),
            norm_hidden: vec![vec![0.0; config.norm_hidden]; 4],
            norm_sigmoid: vec![[0.0; 3]; 4],
            norm_inputs: vec![vec![0.0; n * 3]; 4],
            stages: [vec![0.0; n * 3], vec![0.0; n * 3], vec![0.0; n * 3]],
            stage_grads: [vec![0.0; n * 3], vec![0.0; n * 3], vec![0.0; n * 3]],
            state: vec![0.0; n * 3],
            samples: SurfaceSamples::default(),
            chamfer: ChamferGrad::default(),
            vertex_points: Vec::with_capacity(n),
            loss,
            layout,
            times: StepTimes::default(),
        })
    }

    /// The scheme each NODE block is integrated with.
    pub fn scheme(&self) -> Scheme {
        self.scheme
    }

    pub fn layout(&self) -> &FlowLayout {
        &self.layout
    }

    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Replaces the parameters (same layout and length as [`FitEngine::params`]), e.g. to go
    /// back to the best iterate; Adam's moments are kept.
    pub fn set_params(&mut self, params: &[f32]) {
        self.params.copy_from_slice(params);
    }

    /// The same network, parameters and Adam state on another template (flat V×3 and its
    /// faces), with `loss` as its loss settings: the step of coarse-to-fine fitting. The
    /// buffers are allocated for the new vertex count.
    pub fn on_template(self, template: &[f32], faces: &[[u32; 3]], loss: LossSettings) -> Result<Self> {
        let mut next = FitEngine::with_scheme(
            &self.config,
            self.params,
            &self.code,
            template,
            faces,
            self.scheme,
            self.rk4_steps,
            loss,
            KEEP_ACTIVATIONS_BYTES,
        )?;
        next.adam_m = self.adam_m;
        next.adam_v = self.adam_v;
        next.adam_steps = self.adam_steps;
        Ok(next)
    }

    /// The gradient of the last [`FitEngine::loss_and_gradient`].
    pub fn gradient(&self) -> &[f32] {
        &self.grad
    }

    /// ∂loss/∂code of the last [`FitEngine::loss_and_gradient`]: the code enters through
    /// every NODE block's `cond` layer and every InstanceNorm's scale MLP.
    pub fn code_gradient(&self) -> &[f32] {
        &self.code_grad
    }

    /// L_v, L_p1, L_p2 (unweighted Chamfer terms) of the last [`FitEngine::loss_and_gradient`].
    pub fn terms(&self) -> [f64; 3] {
        self.terms
    }

    /// The normal term L_n (unweighted) of the last loss; NaN when it had none.
    pub fn normal_loss(&self) -> f64 {
        self.normal_loss
    }

    /// Replaces the shape code (length `latent`): the next step is for another shape (training
    /// runs one engine over every shape of a batch).
    pub fn set_code(&mut self, code: &[f32]) -> Result<()> {
        if code.len() != self.code.len() {
            return Err(NmfError::Input(format!("fit engine: a code of {} values, need {}", code.len(), self.code.len())));
        }
        self.code.copy_from_slice(code);
        Ok(())
    }

    /// M_p0, M_p1, M_p2 (flat V×3) of the last forward pass.
    pub fn stages(&self) -> &[Vec<f32>; 3] {
        &self.stages
    }

    /// How many chunks (threads) the points are split into.
    pub fn chunk_count(&self) -> usize {
        self.chunks.len()
    }

    /// Whether the backward reads kept activations (true) or recomputes them from
    /// checkpoints (false); see [`KEEP_ACTIVATIONS_BYTES`].
    pub fn keeps_activations(&self) -> bool {
        self.chunks.first().is_some_and(|c| c.keep)
    }

    /// The fit loss against `target` (in the unit sphere) with surface samples drawn from
    /// `rng`, and its gradient (left in [`FitEngine::gradient`]). A non-finite loss (a
    /// degenerate or exploded flow) returns NaN and leaves the gradient undefined.
    pub fn loss_and_gradient(&mut self, target: &[Vec3], rng: &mut SplitMix64) -> Result<f64> {
        self.loss_and_gradient_with_normals(target, None, rng)
    }

    /// [`FitEngine::loss_and_gradient`] with the target's unit normals (one per target point)
    /// where the input has them: the loss then includes the normal term at the weight
    /// `LossSettings::normal` (nothing when that is 0).
    pub fn loss_and_gradient_with_normals(
        &mut self,
        target: &[Vec3],
        normals: Option<&[Vec3]>,
        rng: &mut SplitMix64,
    ) -> Result<f64> {
        if normals.is_some_and(|n| n.len() != target.len()) {
            return Err(NmfError::Input(format!(
                "fit engine: {} target normals for {} target points",
                normals.map_or(0, |n| n.len()),
                target.len()
            )));
        }
        let start = std::time::Instant::now();
        self.forward();
        let forward_done = std::time::Instant::now();
        let loss = self.loss(target, normals, rng)?;
        let loss_done = std::time::Instant::now();
        self.times.forward = (forward_done - start).as_secs_f64();
        self.times.loss = (loss_done - forward_done).as_secs_f64();
        let Some(loss) = loss else {
            return Ok(f64::NAN);
        };
        self.backward();
        self.times.backward = loss_done.elapsed().as_secs_f64();
        Ok(loss)
    }

    /// One Adam step (the update of `train::adam::Adam`, β = 0.9 / 0.999, ε = 1e-8) at rate
    /// `lr` on the loss of [`FitEngine::loss_and_gradient`]; returns the loss before the
    /// update. A non-finite loss changes nothing.
    pub fn step(&mut self, target: &[Vec3], rng: &mut SplitMix64, lr: f64) -> Result<f64> {
        let loss = self.loss_and_gradient(target, rng)?;
        if !loss.is_finite() || !self.adam_update(lr) {
            return Ok(f64::NAN);
        }
        Ok(loss)
    }

    /// Adam's update at rate `lr` with the gradient of the last
    /// [`FitEngine::loss_and_gradient`] (call it only after a finite loss). Returns false and
    /// changes nothing when the gradient is not finite.
    pub fn adam_update(&mut self, lr: f64) -> bool {
        if self.grad.iter().any(|g| !g.is_finite()) {
            return false;
        }
        let adam_start = std::time::Instant::now();
        self.adam_steps += 1;
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f32);
        let c1 = 1.0 - b1.powi(self.adam_steps);
        let c2 = 1.0 - b2.powi(self.adam_steps);
        let (b1f, b2f, ob1, ob2) = (b1 as f32, b2 as f32, (1.0 - b1) as f32, (1.0 - b2) as f32);
        let (c1, c2, lr) = (c1 as f32, c2 as f32, lr as f32);
        let work = self.params.par_iter_mut().zip(self.adam_m.par_iter_mut()).zip(self.adam_v.par_iter_mut());
        work.zip(self.grad.par_iter()).with_min_len(4096).for_each(|(((p, m), v), &g)| {
            *m = *m * b1f + g * ob1;
            *v = *v * b2f + g * g * ob2;
            let update = (*m / c1) / ((*v / c2).sqrt() + eps);
            *p -= update * lr;
        });
        self.times.adam = adam_start.elapsed().as_secs_f64();
        true
    }

    /// `dst = tanh`-free affine `W x + b` for a `[out, in]` weight.
    fn affine(params: &[f32], w: &std::ops::Range<usize>, b: &std::ops::Range<usize>, x: &[f32], out: &mut [f32]) {
        let inp = x.len();
        for ((o, row), &bias) in out.iter_mut().zip(params[w.clone()].chunks_exact(inp)).zip(&params[b.clone()]) {
            *o = row.iter().zip(x).map(|(a, b)| a * b).sum::<f32>() + bias;
        }
    }

    fn forward(&mut self) {
        // Per-shape constants: s of each NODE block, the scale of each InstanceNorm.
        for (d, s) in self.layout.dynamics.iter().zip(self.conditions.iter_mut()) {
            Self::affine(&self.params, &d.cond_w, &d.cond_b, &self.code, s);
            s.iter_mut().for_each(|v| *v = v.tanh());
        }
        for (node, packed) in self.packed.iter_mut().enumerate() {
            let view = Self::view(&self.params, &self.layout.dynamics[node], self.layout.hidden, &self.conditions[node]);
            packed.update(&view);
        }
        for k in 0..4 {
            let r = &self.layout.norms[k];
            Self::affine(&self.params, &r.w0, &r.b0, &self.code, &mut self.norm_hidden[k]);
            self.norm_hidden[k].iter_mut().for_each(|v| *v = v.max(0.0));
            let mut u = [0.0f32; 3];
            Self::affine(&self.params, &r.w2, &r.b2, &self.norm_hidden[k], &mut u);
            self.norm_sigmoid[k] = u.map(|u| 1.0 / (1.0 + (-u).exp()));
        }
        self.state.copy_from_slice(&self.template);
        self.norm_forward(0);
        for block in 0..3 {
            for node in [2 * block, 2 * block + 1] {
                self.node_forward(node);
            }
            self.norm_forward(block + 1);
            self.stages[block].copy_from_slice(&self.state);
        }
    }

    fn view<'a>(params: &'a [f32], d: &DynamicsRanges, hidden: usize, s: &'a [f32]) -> DynamicsView<'a> {
        DynamicsView {
            hidden,
            l1_w: &params[d.l1_w.clone()],
            l1_b: &params[d.l1_b.clone()],
            l2_w: &params[d.l2_w.clone()],
            l2_b: &params[d.l2_b.clone()],
            l3_w: &params[d.l3_w.clone()],
            l3_b: &params[d.l3_b.clone()],
            l4_w: &params[d.l4_w.clone()],
            l4_b: &params[d.l4_b.clone()],
            s,
        }
    }

    fn node_forward(&mut self, node: usize) {
        let view = Self::view(&self.params, &self.layout.dynamics[node], self.layout.hidden, &self.conditions[node]);
        let (dts, packed) = (&self.dts, &self.packed[node]);
        self.chunks.par_iter_mut().zip(self.state.par_chunks_mut(self.chunk_rows * 3)).for_each(|(chunk, y)| {
            chunk.integrate(&view, packed, node, dts, y);
        });
    }

    /// The backward of one NODE block: `self.state` holds ∂L/∂output on entry and ∂L/∂input
    /// on return; the block's parameter gradients are added into `self.grad`.
    fn node_backward(&mut self, node: usize) {
        let hidden = self.layout.hidden;
        let d = self.layout.dynamics[node].clone();
        let view = Self::view(&self.params, &d, hidden, &self.conditions[node]);
        let (dts, packed) = (&self.dts, &self.packed[node]);
        self.chunks.par_iter_mut().zip(self.state.par_chunks_mut(self.chunk_rows * 3)).for_each(|(chunk, g)| {
            chunk.grad.clear();
            chunk.backpropagate(&view, packed, node, dts, g);
        });
        // Sum the chunks' gradients into the block's ranges.
        let targets = [&d.l1_w, &d.l1_b, &d.l2_w, &d.l2_b, &d.l3_w, &d.l3_b, &d.l4_w, &d.l4_b];
        let mut gs = vec![0.0f32; hidden];
        for chunk in &mut self.chunks {
            let parts = chunk.grad.parts_mut();
            for (range, part) in targets.iter().zip(parts.iter()) {
                for (g, &p) in self.grad[(*range).clone()].iter_mut().zip(part.iter()) {
                    *g += p;
                }
            }
            for (a, &b) in gs.iter_mut().zip(parts[8].iter()) {
                *a += b;
            }
        }
        // s = tanh(cond z + b).
        let s = &self.conditions[node];
        let latent = self.code.len();
        for j in 0..hidden {
            let pre = gs[j] * (1.0 - s[j] * s[j]);
            self.grad[d.cond_b.start + j] += pre;
            let row = &mut self.grad[d.cond_w.start + j * latent..d.cond_w.start + (j + 1) * latent];
            for (g, &z) in row.iter_mut().zip(&self.code) {
                *g += pre * z;
            }
            let weights = &self.params[d.cond_w.start + j * latent..d.cond_w.start + (j + 1) * latent];
            for (gz, &w) in self.code_grad.iter_mut().zip(weights) {
                *gz += pre * w;
            }
        }
    }

    /// InstanceNorm `k` on `self.state`: centre on the mean, scale by 1 − sigmoid(…).
    fn norm_forward(&mut self, k: usize) {
        self.norm_inputs[k].copy_from_slice(&self.state);
        let mean = mean3(&self.state);
        let sig = self.norm_sigmoid[k];
        for p in self.state.chunks_exact_mut(3) {
            for c in 0..3 {
                p[c] = (p[c] - mean[c]) * (1.0 - sig[c]);
            }
        }
    }

    /// The backward of InstanceNorm `k`: `self.state` goes from ∂L/∂output to ∂L/∂input.
    fn norm_backward(&mut self, k: usize) {
        let sig = self.norm_sigmoid[k];
        let mean_in = mean3(&self.norm_inputs[k]);
        let mean_g = mean3(&self.state);
        let mut gscale = [0.0f64; 3];
        for (g, x) in self.state.chunks_exact_mut(3).zip(self.norm_inputs[k].chunks_exact(3)) {
            for c in 0..3 {
                gscale[c] += ((x[c] - mean_in[c]) * g[c]) as f64;
                g[c] = (g[c] - mean_g[c]) * (1.0 - sig[c]);
            }
        }
        let r = self.layout.norms[k].clone();
        let nh = self.layout.norm_hidden;
        let gu: [f32; 3] = std::array::from_fn(|c| -(gscale[c] as f32) * sig[c] * (1.0 - sig[c]));
        let hidden = &self.norm_hidden[k];
        for c in 0..3 {
            self.grad[r.b2.start + c] += gu[c];
            for j in 0..nh {
                self.grad[r.w2.start + c * nh + j] += gu[c] * hidden[j];
            }
        }
        let latent = self.code.len();
        for j in 0..nh {
            if hidden[j] <= 0.0 {
                continue;
            }
            let ga: f32 = (0..3).map(|c| self.params[r.w2.start + c * nh + j] * gu[c]).sum();
            self.grad[r.b0.start + j] += ga;
            let row = &mut self.grad[r.w0.start + j * latent..r.w0.start + (j + 1) * latent];
            for (g, &z) in row.iter_mut().zip(&self.code) {
                *g += ga * z;
            }
            let weights = &self.params[r.w0.start + j * latent..r.w0.start + (j + 1) * latent];
            for (gz, &w) in self.code_grad.iter_mut().zip(weights) {
                *gz += ga * w;
            }
        }
    }

    /// The loss of the last forward and ∂loss/∂stage in `self.stage_grads`; `None` when a
    /// stage is degenerate (not finite, or no area to sample).
    fn loss(&mut self, target: &[Vec3], normals: Option<&[Vec3]>, rng: &mut SplitMix64) -> Result<Option<f64>> {
        if target.is_empty() {
            return Err(NmfError::Input("fit engine: the target has no points".into()));
        }
        let Ok(target_tree) = KdTree::new(target) else {
            return Err(NmfError::Input("fit engine: the target has a non-finite point".into()));
        };
        let wsum: f64 = self.loss.weights.iter().sum();
        let mut total = 0.0f64;
        for g in &mut self.stage_grads {
            g.fill(0.0);
        }
        // L_v: the vertices of M_p0.
        self.vertex_points.clear();
        self.vertex_points.extend(self.stages[0].chunks_exact(3).map(Vec3::from_slice));
        let Some(l_v) = self.chamfer.evaluate(&self.vertex_points, &target_tree, target) else {
            return Ok(None);
        };
        let alpha = (self.loss.weights[0] / wsum) as f32;
        for (g, d) in self.stage_grads[0].chunks_exact_mut(3).zip(&self.chamfer.grad) {
            g.copy_from_slice(&(*d * alpha).to_array());
        }
        total += self.loss.weights[0] * l_v;
        self.terms = [l_v, f64::NAN, f64::NAN];
        self.normal_loss = f64::NAN;
        let mut normal_loss = 0.0f64;
        // L_p1, L_p2: points drawn on M_p1 and M_p2.
        for stage in 1..3 {
            if !self.samples.draw(&self.stages[stage], &self.faces, self.loss.surface_samples, rng) {
                return Ok(None);
            }
            let Some(l) = self.chamfer.evaluate(&self.samples.points, &target_tree, target) else {
                return Ok(None);
            };
            if let (2, Some(normals), true) = (stage, normals, self.loss.normal > 0.0) {
                self.paired_normals.clear();
                self.paired_normals.extend(self.chamfer.nearest_target().iter().map(|&(j, _)| normals[j as usize]));
                let w = self.loss.normal;
                let l_n = self.normal_term.evaluate(
                    &self.stages[2],
                    &self.samples.corners,
                    &self.paired_normals,
                    w as f32,
                    &mut self.stage_grads[2],
                );
                self.normal_loss = l_n;
                normal_loss = w * l_n;
            }
            let alpha = (self.loss.weights[stage] / wsum) as f32;
            self.chamfer.grad.iter_mut().for_each(|g| *g *= alpha);
            self.samples.scatter(&self.chamfer.grad, &mut self.stage_grads[stage]);
            total += self.loss.weights[stage] * l;
            self.terms[stage] = l;
        }
        let mut loss = total / wsum + normal_loss;
        // Regularisers on M_p2, added to the normalised Chamfer.
        if self.loss.laplacian > 0.0 {
            let w = self.loss.laplacian;
            loss += w * self.regulariser.laplacian(&self.stages[2], w as f32, &mut self.stage_grads[2]);
        }
        if self.loss.edge_length > 0.0 {
            let w = self.loss.edge_length;
            loss += w * self.regulariser.edge_length(&self.stages[2], w as f32, &mut self.stage_grads[2]);
        }
        Ok(loss.is_finite().then_some(loss))
    }

    fn backward(&mut self) {
        self.grad.fill(0.0);
        self.code_grad.fill(0.0);
        self.state.copy_from_slice(&self.stage_grads[2]);
        for block in (0..3).rev() {
            if block < 2 {
                for (g, &s) in self.state.iter_mut().zip(&self.stage_grads[block]) {
                    *g += s;
                }
            }
            self.norm_backward(block + 1);
            for node in [2 * block + 1, 2 * block] {
                self.node_backward(node);
            }
        }
        self.norm_backward(0);
    }

    /// Points in the template (its vertex count).
    pub fn vertex_count(&self) -> usize {
        self.n
    }
}

fn mean3(points: &[f32]) -> [f32; 3] {
    let mut sum = [0.0f64; 3];
    for p in points.chunks_exact(3) {
        for c in 0..3 {
            sum[c] += p[c] as f64;
        }
    }
    let n = (points.len() / 3).max(1) as f64;
    sum.map(|s| (s / n) as f32)
}

impl Chunk {
    /// Index into `act` of stage 0 of RK4 step `step` of NODE block `node`.
    fn act_base(&self, node: usize, step: usize) -> usize {
        if self.keep { (node * self.steps + step) * self.scheme.stages() } else { 0 }
    }

    /// `k[s] = f(stage[s])`, activations into `act[base + s]`.
    fn eval(&mut self, view: &DynamicsView, packed: &PackedWeights, base: usize, s: usize) {
        let rows = self.rows;
        let (stage, k) = (&self.stage[s][..rows * 3], &mut self.k[s][..rows * 3]);
        dynamics_grad::forward(view, packed, stage, &mut self.act[base + s], k);
    }

    /// Every stage state and slope of one RK step of the chunk's scheme from `self.stage[0]`:
    /// `stage[s]` and `k[s]` for each of its stages.
    fn step_stages(&mut self, view: &DynamicsView, packed: &PackedWeights, base: usize, dt: f32) {
        match self.scheme {
            Scheme::Rk4 => {
                self.rk4_stages(view, packed, base, dt);
                self.eval(view, packed, base, 3);
            }
            Scheme::Midpoint => {
                self.eval(view, packed, base, 0);
                let [y, y2, ..] = &mut self.stage;
                for ((o, &y), &k1) in y2.iter_mut().zip(y.iter()).zip(&self.k[0]) {
                    *o = y + k1 * (dt * 0.5);
                }
                self.eval(view, packed, base, 1);
            }
            Scheme::Euler => self.eval(view, packed, base, 0),
        }
    }

    /// The stage states of one RK4 (3/8 rule) step from `self.stage[0]`, with `k[0..3]`
    /// (the expression order of `train::rk4`, so both give the same floats).
    fn rk4_stages(&mut self, view: &DynamicsView, packed: &PackedWeights, base: usize, dt: f32) {
        let third = (1.0f64 / 3.0) as f32;
        self.eval(view, packed, base, 0);
        let [y, y2, ..] = &mut self.stage;
        for ((o, &y), &k1) in y2.iter_mut().zip(y.iter()).zip(&self.k[0]) {
            *o = y + k1 * (dt * third);
        }
        self.eval(view, packed, base, 1);
        let [y, _, y3b, _] = &mut self.stage;
        for (((o, &y), &k1), &k2) in y3b.iter_mut().zip(y.iter()).zip(&self.k[0]).zip(&self.k[1]) {
            *o = y + (k2 - k1 * third) * dt;
        }
        self.eval(view, packed, base, 2);
        let [y, _, _, y4] = &mut self.stage;
        for ((((o, &y), &k1), &k2), &k3) in y4.iter_mut().zip(y.iter()).zip(&self.k[0]).zip(&self.k[1]).zip(&self.k[2]) {
            *o = y + ((k1 - k2) + k3) * dt;
        }
    }

    /// Integrates NODE block `node` over the chunk's rows `y` in place, keeping each step's start.
    fn integrate(&mut self, view: &DynamicsView, packed: &PackedWeights, node: usize, dts: &[f32], y: &mut [f32]) {
        let n = self.rows * 3;
        for (step, &dt) in dts.iter().enumerate() {
            let at = (node * dts.len() + step) * n;
            self.checkpoints[at..at + n].copy_from_slice(y);
            self.stage[0].copy_from_slice(y);
            let base = self.act_base(node, step);
            self.step_stages(view, packed, base, dt);
            if self.keep {
                for s in 0..self.scheme.stages() {
                    self.kept_stages[(base + s) * n..(base + s + 1) * n].copy_from_slice(&self.stage[s]);
                }
            }
            let [k1, k2, k3, k4] = &self.k;
            match self.scheme {
                Scheme::Rk4 => {
                    for i in 0..n {
                        y[i] += ((k2[i] + k3[i]) * 3.0 + (k1[i] + k4[i])) * (dt * 0.125);
                    }
                }
                Scheme::Midpoint => y.iter_mut().zip(&k2[..n]).for_each(|(y, &k)| *y += k * dt),
                Scheme::Euler => y.iter_mut().zip(&k1[..n]).for_each(|(y, &k)| *y += k * dt),
            }
        }
    }

    /// The backward of [`Chunk::integrate`]: `g` goes from ∂L/∂(block output) to
    /// ∂L/∂(block input) over the chunk's rows; parameter gradients go into `self.grad`.
    fn backpropagate(&mut self, view: &DynamicsView, packed: &PackedWeights, node: usize, dts: &[f32], g: &mut [f32]) {
        let n = self.rows * 3;
        let third = (1.0f64 / 3.0) as f32;
        for (step, &dt) in dts.iter().enumerate().rev() {
            let base = self.act_base(node, step);
            if self.keep {
                for s in 0..self.scheme.stages() {
                    self.stage[s].copy_from_slice(&self.kept_stages[(base + s) * n..(base + s + 1) * n]);
                }
            } else {
                let at = (node * dts.len() + step) * n;
                self.stage[0].copy_from_slice(&self.checkpoints[at..at + n]);
                self.step_stages(view, packed, base, dt);
            }
            match self.scheme {
                Scheme::Rk4 => {}
                Scheme::Midpoint => {
                    // y' = y + dt k2, stage 2 = y + dt/2 k1.
                    for i in 0..n {
                        self.gk[1][i] = g[i] * dt;
                    }
                    self.vjp(view, packed, base, 1);
                    for i in 0..n {
                        let d = self.gtmp[i];
                        g[i] += d;
                        self.gk[0][i] = (dt * 0.5) * d;
                    }
                    self.vjp(view, packed, base, 0);
                    for i in 0..n {
                        g[i] += self.gtmp[i];
                    }
                    continue;
                }
                Scheme::Euler => {
                    for i in 0..n {
                        self.gk[0][i] = g[i] * dt;
                    }
                    self.vjp(view, packed, base, 0);
                    for i in 0..n {
                        g[i] += self.gtmp[i];
                    }
                    continue;
                }
            }
            let c = dt * 0.125;
            for i in 0..n {
                self.gk[0][i] = g[i] * c;
                self.gk[1][i] = g[i] * (3.0 * c);
                self.gk[2][i] = g[i] * (3.0 * c);
                self.gk[3][i] = g[i] * c;
            }
            // Stage 4: y4 = y + dt (k1 − k2 + k3).
            self.vjp(view, packed, base, 3);
            for i in 0..n {
                let d = self.gtmp[i];
                g[i] += d;
                self.gk[0][i] += dt * d;
                self.gk[1][i] -= dt * d;
                self.gk[2][i] += dt * d;
            }
            // Stage 3: y3 = y + dt (k2 − k1/3).
            self.vjp(view, packed, base, 2);
            for i in 0..n {
                let d = self.gtmp[i];
                g[i] += d;
                self.gk[1][i] += dt * d;
                self.gk[0][i] -= dt * third * d;
            }
            // Stage 2: y2 = y + dt/3 k1.
            self.vjp(view, packed, base, 1);
            for i in 0..n {
                let d = self.gtmp[i];
                g[i] += d;
                self.gk[0][i] += dt * third * d;
            }
            self.vjp(view, packed, base, 0);
            for i in 0..n {
                g[i] += self.gtmp[i];
            }
        }
    }

    /// `gtmp = (∂k_s/∂stage_s)ᵀ gk[s]`, adding the weight gradients; stage `s` was
    /// evaluated by [`Chunk::eval`] into `act[base + s]`.
    fn vjp(&mut self, view: &DynamicsView, packed: &PackedWeights, base: usize, s: usize) {
        let n = self.rows * 3;
        let (stage, gk) = (&self.stage[s][..n], &self.gk[s][..n]);
        let act = &self.act[base + s];
        dynamics_grad::backward(view, packed, stage, gk, act, &mut self.scratch, &mut self.grad, &mut self.gtmp[..n]);
    }
}
