//! Per-shape fitting (models/MODEL_CARD.md, "Per-shape fitting"): for a cloud unlike the training set,
//! start from the pretrained network and the input's pretrained encoding, optimise the flow
//! on that one cloud with the training loss, then run the fitted network through the same
//! certified path as [`crate::reconstruct`].
//!
//! What is optimised, and why: every weight of the three deform blocks (the six ODE
//! dynamics, their `cond` layers included) and of the four InstanceNorms; the encoder is
//! frozen and the code z is computed once from the input and held fixed. This is the
//! paper-faithful reading of "start from the pretrained encoding, then optimise the flow":
//! the flow is what maps the template onto the surface, and it stays a flow — each block
//! still integrates a velocity field — so every fitted output is a diffeomorphic image of
//! the template and keeps its manifoldness. Freezing the encoder also means the final
//! certified solve, which encodes the input again, gets exactly the z the fit used.
//!
//! The loss is the training loss ([`crate::train`]): (1·L_v + 2·L_p1 + 7·L_p2)/10, Chamfer
//! of M_p0's vertices and of points sampled differentiably on M_p1 and M_p2 against a fresh
//! draw of the input each iteration, on the level-3 template with RK4 backpropagation, and
//! Adam. The model the caller passes is never changed: the fit runs on copies of its tensors.
//!
//! How a step is computed ([`FitBackend`]): by default the [`engine::FitEngine`] (a
//! hand-written backward of the same graph with checkpointed RK4 and KD-tree Chamfer, its
//! buffers allocated once, so memory does not grow with the steps); candle autograd over
//! the training graph is kept as the reference it is tested against (`parity_tests`) and
//! benchmarked against (`bench/fit`).
//!
//! Threads: the fit runs on the calling thread's rayon pool, exactly like inference (the
//! engine splits the points into one chunk per worker), so the CLI uses every core and the
//! Python binding the pool of its `threads` argument.
pub mod dynamics_grad;
pub mod engine;
pub mod loss_grad;
pub mod normal_term;
pub mod params;
#[cfg(test)]
mod parity_tests;
pub mod profile;
pub mod regularise;
pub mod schedule;
pub mod scheme;

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::sample::sample_surface as sample_mesh_surface;
use meshflow_mesh::{Mesh, PointCloud, Vec3};

use crate::network::checkpoint::LoadedCheckpoint;
use crate::network::config::NmfConfig;
use crate::error::{NmfError, Result};
use crate::network::model::{NeuralMeshFlow, ProgressSpan};
use crate::reconstruct::{certified_reconstruction, prepare_input, resample, resample_indices, PreparedInput, Reconstruction, ReconstructOptions};
use crate::template::Template;
use crate::train::adam::Adam;
use crate::train::chamfer::{chamfer_distance, chamfer_loss};
use meshflow_mesh::rng::SplitMix64;
use crate::train::surface_sampling::sample_surface;
pub use schedule::RateSchedule;
pub use scheme::Scheme;
use schedule::RateController;

/// The default time budget of a fit, in seconds.
pub const DEFAULT_TIME_BUDGET: f64 = 30.0;
/// Points of the output surface and of the input that [`surface_chamfer`] compares.
pub const CHAMFER_SAMPLES: usize = 10_000;

#[derive(Debug, Clone)]
pub struct FitOptions {
    /// How the fitted (and the pretrained) network is solved and certified afterwards.
    pub reconstruct: ReconstructOptions,
    /// Seconds of optimisation allowed (the before/after certified solves are not counted).
    pub time_budget: f64,
    /// Adam steps allowed; `usize::MAX` for no limit. The fit stops at whichever budget
    /// runs out first.
    pub max_iterations: usize,
    /// Adam's initial rate: 1e-3. On 10 validation-split shapes, 20 steps at 1e-3 gave a
    /// certified Chamfer 0.69× (median) that of training's 3e-4, 2e-3 gave 0.81×, and a
    /// cosine decay or a plateau schedule from there did worse than the constant rate
    /// (bench/fit/RESULTS.md, "Convergence").
    pub learning_rate: f64,
    /// Input points drawn each iteration as the Chamfer target (training's `input_points`).
    pub target_points: usize,
    /// Points sampled on M_p1 and M_p2 for L_p1, L_p2.
    pub surface_samples: usize,
    /// RK steps per NODE solve while fitting (the shipped model was trained with 2 of RK4).
    /// Default 1, with `scheme` midpoint: see there.
    pub rk4_steps: usize,
    /// The scheme of those steps ([`Scheme`]). Default: the explicit midpoint rule, 1 step
    /// per solve, 0.27× the dynamics work of training's RK4 with 2 steps. On 10 validation
    /// shapes at equal cost (75 such steps against 20 of RK4 × 2) the certified output's
    /// Chamfer was 0.42× (median) that of RK4 × 2, better on 10 of 10, with 2.0% of faces
    /// under 10° against 2.5% (bench/fit/RESULTS.md, "Fewer FLOPs per step").
    pub scheme: Scheme,
    /// Icosphere level of the template the loss is computed on first (3, as in training).
    pub template_level: u32,
    /// Coarse-to-fine: the finest level of the loss's template. The fit starts on
    /// `template_level` and moves one level finer at equal shares of the budget (the larger
    /// of its time and iteration fractions), carrying the weights and Adam's state over.
    /// Equal to `template_level` for a single-level fit.
    pub final_template_level: u32,
    /// Each level finer multiplies `target_points` and `surface_samples` by this (the
    /// template's vertex count grows 4× per level).
    pub points_growth: usize,
    /// How the rate moves from `learning_rate` during the fit.
    pub schedule: RateSchedule,
    /// Finish on the iterate of lowest loss at the finest level reached, not the last one
    /// (each step's loss is on a fresh draw of the input, so a late step can be worse).
    pub keep_best: bool,
    /// Weight of the uniform Laplacian of M_p2 ([`regularise`]; 0: none). Default 10: on 6
    /// validation shapes it cut the certified output's faces under 10° from 2.0% to 0.85% at
    /// 0.98× the Chamfer of the same rate without it; 100 over-smoothed (1.2× plain's
    /// Chamfer), 0.1 did nothing (bench/fit/RESULTS.md, "Convergence").
    pub laplacian_weight: f64,
    /// Weight of M_p2's mean squared edge length ([`regularise`]; 0: none).
    pub edge_weight: f64,
    /// Weight of the normal term ([`normal_term`]) where the input has normals (0: none;
    /// inputs without normals are fitted without it). Default 0: at 0.1 with the default
    /// scheme it lowered the Chamfer on 7 of 10 validation shapes (0.81× median, 0.90× mean)
    /// but raised it by 37–47% on the two with thin parts (a stool, an airliner); 1
    /// over-constrained (bench/fit/RESULTS.md, "The normal term").
    pub normal_weight: f64,
    /// Weights of L_v, L_p1, L_p2.
    pub loss_weights: [f64; 3],
    /// Samples per side of the before/after Chamfer ([`surface_chamfer`]).
    pub chamfer_samples: usize,
    /// Seed of the per-iteration draws and of the Chamfer samples.
    pub seed: u64,
    /// Which implementation computes each step's gradient.
    pub backend: FitBackend,
}

/// How a fit step's gradient is computed. Both give the same loss on the same draws (the
/// backward agrees to float rounding, see the engine's parity tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FitBackend {
    /// [`engine::FitEngine`]: hand-written backward, checkpointed RK4, KD-tree Chamfer,
    /// points split over the rayon pool, buffers allocated once.
    #[default]
    Engine,
    /// candle autograd over the training graph with all-pairs Chamfer: the reference the
    /// engine replaced, kept for the benchmark and the parity test.
    Autograd,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            reconstruct: ReconstructOptions::default(),
            time_budget: DEFAULT_TIME_BUDGET,
            max_iterations: usize::MAX,
            learning_rate: 1e-3,
            target_points: 2048,
            surface_samples: 2048,
            rk4_steps: 1,
            scheme: Scheme::Midpoint,
            template_level: 3,
            final_template_level: 3,
            points_growth: 1,
            schedule: RateSchedule::Constant,
            keep_best: false,
            laplacian_weight: 10.0,
            edge_weight: 0.0,
            normal_weight: 0.0,
            loss_weights: [1.0, 2.0, 7.0],
            chamfer_samples: CHAMFER_SAMPLES,
            seed: 0,
            backend: FitBackend::Engine,
        }
    }
}

impl FitOptions {
    pub fn validate(&self) -> Result<()> {
        let bad = |message: String| Err(NmfError::Input(message));
        if self.time_budget.is_nan() || self.time_budget <= 0.0 {
            return bad(format!("the time budget must be a positive number of seconds, got {}", self.time_budget));
        }
        if self.max_iterations == 0 {
            return bad("the iteration budget must be at least 1".into());
        }
        if self.time_budget.is_infinite() && self.max_iterations == usize::MAX {
            return bad("a fit needs a finite time budget or an iteration budget".into());
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad(format!("the learning rate must be positive and finite, got {}", self.learning_rate));
        }
        for (name, value) in [
            ("target_points", self.target_points),
            ("surface_samples", self.surface_samples),
            ("rk4_steps", self.rk4_steps),
            ("chamfer_samples", self.chamfer_samples),
        ] {
            if value == 0 {
                return bad(format!("{name} must be at least 1"));
            }
        }
        if self.rk4_steps > 64 {
            return bad(format!("rk4_steps must be at most 64, got {}", self.rk4_steps));
        }
        if self.template_level > 5 || self.final_template_level > 5 {
            return bad(format!(
                "the fitting template levels must be at most 5, got {} and {}",
                self.template_level, self.final_template_level
            ));
        }
        if self.final_template_level < self.template_level {
            return bad(format!(
                "the final template level {} is coarser than the first {}",
                self.final_template_level, self.template_level
            ));
        }
        if !(1..=16).contains(&self.points_growth) {
            return bad(format!("points_growth must be in 1..=16, got {}", self.points_growth));
        }
        self.schedule.validate()?;
        for (name, w) in [
            ("laplacian_weight", self.laplacian_weight),
            ("edge_weight", self.edge_weight),
            ("normal_weight", self.normal_weight),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return bad(format!("{name} must be non-negative and finite, got {w}"));
            }
        }
        if self.backend == FitBackend::Autograd && !self.is_plain_step() {
            return bad("the autograd backend runs the plain training step only: one template level, a constant rate, \
                 no best-iterate, no regulariser and no normal term"
                .into());
        }
        if self.loss_weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) || self.loss_weights.iter().sum::<f64>() <= 0.0 {
            return bad(format!("loss weights {:?} must be non-negative and not all 0", self.loss_weights));
        }
        Ok(())
    }
}

impl FitOptions {
    /// The options of the plain training step (today's `FitOptions` before the convergence
    /// settings): one template level, a constant rate, the last iterate, no regulariser.
    pub fn is_plain_step(&self) -> bool {
        self.final_template_level == self.template_level
            && self.schedule == RateSchedule::Constant
            && !self.keep_best
            && self.laplacian_weight == 0.0
            && self.edge_weight == 0.0
            && self.normal_weight == 0.0
    }

    /// These options reduced to the plain training step (see [`FitOptions::is_plain_step`]).
    pub fn plain_step(&self) -> FitOptions {
        FitOptions {
            final_template_level: self.template_level,
            schedule: RateSchedule::Constant,
            keep_best: false,
            laplacian_weight: 0.0,
            edge_weight: 0.0,
            normal_weight: 0.0,
            ..self.clone()
        }
    }

    /// The loss settings at `level` (the points grow with the level, see `points_growth`).
    fn loss_at(&self, level: u32) -> (usize, engine::LossSettings) {
        let growth = self.points_growth.pow(level - self.template_level);
        let loss = engine::LossSettings {
            surface_samples: self.surface_samples * growth,
            weights: self.loss_weights,
            laplacian: self.laplacian_weight,
            edge_length: self.edge_weight,
            normal: self.normal_weight,
        };
        (self.target_points * growth, loss)
    }
}

/// One finished Adam step, as reported to the observer of [`fit_with_observer`].
#[derive(Debug, Clone, Copy)]
pub struct FitIteration {
    /// Steps done so far (1 after the first).
    pub iteration: usize,
    /// The training loss of this step, before its update.
    pub loss: f64,
    /// Seconds of optimisation so far.
    pub seconds: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitStop {
    TimeBudget,
    Iterations,
}

impl FitStop {
    pub fn as_str(self) -> &'static str {
        match self {
            FitStop::TimeBudget => "time budget",
            FitStop::Iterations => "iteration budget",
        }
    }
}

/// Serialised as [`FitStop::as_str`]'s words, as the reports print it.
impl serde::Serialize for FitStop {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

/// What a fit did, as the CLI's `--json` report (`"fit"`) and the Python module's result
/// dict carry it: both serialise this one derive (non-finite numbers become null / None).
#[derive(Debug, Clone, serde::Serialize)]
pub struct FitStats {
    /// Adam steps taken.
    pub iterations: usize,
    /// Seconds spent optimising (the budgeted part).
    pub seconds: f64,
    /// [`surface_chamfer`] of the pretrained network's certified output and of the fitted one.
    pub chamfer_before: f64,
    pub chamfer_after: f64,
    /// (chamfer_before − chamfer_after) / seconds: positive when fitting helped.
    pub improvement_per_second: f64,
    /// The training loss at the first and the last step.
    pub loss_first: f64,
    pub loss_last: f64,
    /// Steps skipped because their loss was not finite.
    pub skipped_steps: usize,
    pub stopped_by: FitStop,
    /// Seconds of the whole call (both certified solves and the Chamfer measurements included).
    pub total_seconds: f64,
}

#[derive(Debug, Clone)]
pub struct Fit {
    /// The fitted network's certified reconstruction.
    pub reconstruction: Reconstruction,
    /// The pretrained network's certified reconstruction of the same input (the "before").
    pub pretrained: Reconstruction,
    pub stats: FitStats,
    /// The fitted weights, keyed like the checkpoint (loadable with `NeuralMeshFlow::from_tensors`).
    pub fitted_tensors: HashMap<String, Tensor>,
}

/// Whether the fit optimises this checkpoint key: the deform blocks and InstanceNorms.
pub fn is_fitted_parameter(key: &str) -> bool {
    key.starts_with("db") || key.starts_with("norm")
}

/// Step `step`'s draw of a fit seeded with `seed`: `count` target points resampled from the
/// input, and the generator the step's surface samples then come from. Every fit loop and the
/// profile's backends use it, so the same seed gives each of them the same targets and samples.
pub(crate) fn step_draw(input: &PreparedInput, seed: u64, step: usize, count: usize) -> (SplitMix64, Vec<Vec3>) {
    let (rng, target, _) = step_draw_with_normals(input, seed, step, count);
    (rng, target)
}

/// [`step_draw`] with the drawn points' unit normals where the input has normals.
pub(crate) fn step_draw_with_normals(
    input: &PreparedInput,
    seed: u64,
    step: usize,
    count: usize,
) -> (SplitMix64, Vec<Vec3>, Option<Vec<Vec3>>) {
    let mut rng = SplitMix64::new(seed ^ 0xF17_0000_0000 ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let picked = resample_indices(input.unit_points.len(), count, rng.next_u64());
    let target = picked.iter().map(|&i| input.unit_points[i]).collect();
    let normals = input.unit_normals.as_ref().map(|n| picked.iter().map(|&i| n[i]).collect());
    (rng, target, normals)
}

/// Chamfer-L2 (squared distances, mean per direction, summed; the training definition)
/// between `samples` area-weighted points of `mesh` and `samples` points of the input
/// (all of them when it has fewer), both in the input's unit sphere.
pub fn surface_chamfer(mesh: &Mesh, input: &PreparedInput, samples: usize, seed: u64) -> Result<f64> {
    let on_mesh = sample_mesh_surface(mesh, samples, seed);
    if on_mesh.is_empty() {
        return Err(NmfError::Input("the mesh has no surface area to sample".into()));
    }
    let mesh_points: Vec<f32> =
        on_mesh.positions.iter().flat_map(|&p| ((p - input.centre) / input.scale).to_array()).collect();
    let count = samples.min(input.unit_points.len());
    let input_points: Vec<f32> = resample(&input.unit_points, count, seed).iter().flat_map(|p| p.to_array()).collect();
    Ok(chamfer_distance(&mesh_points, &input_points))
}

/// A trainable copy of `tensors`: fresh storage, so updating it never touches the caller's model.
fn copy_to_varmap(tensors: &HashMap<String, Tensor>) -> Result<VarMap> {
    let varmap = VarMap::new();
    {
        let mut data = varmap.data().lock().expect("varmap lock");
        for (key, tensor) in tensors {
            data.insert(key.clone(), Var::from_tensor(&tensor.to_dtype(DType::F32)?.copy()?)?);
        }
    }
    Ok(varmap)
}

/// The variables a fit optimises (`is_fitted_parameter`), with their keys, from the
/// trainable copy.
fn fitted_parameters(varmap: &VarMap) -> Vec<(String, Var)> {
    varmap
        .data()
        .lock()
        .expect("varmap lock")
        .iter()
        .filter(|(k, _)| is_fitted_parameter(k))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect()
}

fn varmap_tensors(varmap: &VarMap) -> HashMap<String, Tensor> {
    varmap.data().lock().expect("varmap lock").iter().map(|(k, v)| (k.clone(), v.as_tensor().detach())).collect()
}

/// M_p0, M_p1, M_p2 ([V, 3] each) of `template` for the fixed code `code` ([1, latent]):
/// the training forward pass of one shape, with z given instead of encoded, each NODE block
/// integrated by `scheme`.
fn flow_stages(
    model: &NeuralMeshFlow,
    code: &Tensor,
    template: &Tensor,
    scheme: Scheme,
    rk4_steps: usize,
) -> Result<[Tensor; 3]> {
    let time = model.solve_time();
    let stages = model.flow(
        template.clone(),
        |_, node, x| {
            let dynamics = node.odefunc();
            let s = dynamics.shape_condition(code)?;
            scheme::integrate(scheme, |y| dynamics.velocity(y, &s), &x, time, rk4_steps)
        },
        |norm, x| norm.forward(&x, code),
    )?;
    Ok(stages)
}

/// Fit the network of `pretrained` to `points` and reconstruct with the result; see the
/// module documentation. Honours `progress`: the fraction advances every iteration and a
/// cancel stops the call with [`NmfError::Cancelled`] (nothing is returned half-done).
pub fn fit(pretrained: &LoadedCheckpoint, points: &PointCloud, options: &FitOptions, progress: &Progress) -> Result<Fit> {
    fit_with_observer(pretrained, points, options, progress, &mut |_| {})
}

/// [`fit`], calling `observer` after every Adam step (for progress lines with the loss).
pub fn fit_with_observer(
    pretrained: &LoadedCheckpoint,
    points: &PointCloud,
    options: &FitOptions,
    progress: &Progress,
    observer: &mut dyn FnMut(&FitIteration),
) -> Result<Fit> {
    fit_tensors(&pretrained.config, &pretrained.tensors, points, options, progress, observer)
}

/// [`fit_with_observer`] on a config and its tensors (keyed like the official state_dict).
pub fn fit_tensors(
    config: &NmfConfig,
    tensors: &HashMap<String, Tensor>,
    points: &PointCloud,
    options: &FitOptions,
    progress: &Progress,
    observer: &mut dyn FnMut(&FitIteration),
) -> Result<Fit> {
    let call_start = Instant::now();
    progress.checkpoint()?;
    options.validate()?;
    let input = prepare_input(points, &options.reconstruct)?;
    let pretrained_model = NeuralMeshFlow::from_tensors(config, tensors.clone())?;

    // Before: the pretrained network through the certified path.
    let pretrained =
        certified_reconstruction(&pretrained_model, &input, &options.reconstruct, ProgressSpan { progress, start: 0.0, end: 0.05 })?;
    let chamfer_before = surface_chamfer(&pretrained.mesh, &input, options.chamfer_samples, options.seed)?;

    // The trainable copy, and z from the (frozen) encoder on the same encoder input.
    let varmap = copy_to_varmap(tensors)?;
    let model = NeuralMeshFlow::new(config, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))?;
    let code = pretrained_model.encode(&input.encoder_input)?;
    let code = Tensor::from_vec(code, (1, config.latent), &Device::Cpu)?;
    let params = fitted_parameters(&varmap);
    let mut adam = Adam::new(params)?;
    let template = Template::icosphere(options.template_level)?;
    let faces = template.mesh().triangles.clone();
    let mut level = options.template_level;
    let (mut target_points, loss_settings) = options.loss_at(level);
    let mut engine = match options.backend {
        FitBackend::Engine => {
            let layout = params::FlowLayout::new(config);
            Some(engine::FitEngine::with_scheme(
                config,
                layout.gather(tensors)?,
                &code.flatten_all()?.to_vec1::<f32>()?,
                &template.flat_vertices(),
                &faces,
                options.scheme,
                options.rk4_steps,
                loss_settings,
                engine::KEEP_ACTIVATIONS_BYTES,
            )?)
        }
        FitBackend::Autograd => None,
    };
    let levels = (options.final_template_level - options.template_level + 1) as f64;
    let mut rate = RateController::new(options.schedule, options.learning_rate);
    // The best iterate at the current level: its loss and its parameters.
    let mut best: (f64, Vec<f32>) = (f64::INFINITY, Vec::new());
    let template = Tensor::from_vec(template.flat_vertices(), (template.vertex_count(), 3), &Device::Cpu)?;
    let [w0, w1, w2] = options.loss_weights;
    let weight_sum = w0 + w1 + w2;

    let (span_start, span_end) = (0.05f32, 0.9f32);
    let fit_start = Instant::now();
    let mut iterations = 0usize;
    let mut skipped_steps = 0usize;
    let (mut loss_first, mut loss_last) = (f64::NAN, f64::NAN);
    let mut step_seconds = 0.0f64;
    let stopped_by = loop {
        if iterations >= options.max_iterations {
            break FitStop::Iterations;
        }
        // Stop before a step that would overrun the time budget, judged by the mean step so
        // far (the longest one would stop far too early on a loaded machine, where one step
        // in several can take many times the others). The first step always runs.
        let elapsed = fit_start.elapsed().as_secs_f64();
        if iterations > 0 && elapsed + step_seconds / iterations as f64 > options.time_budget {
            break FitStop::TimeBudget;
        }
        progress.checkpoint()?;
        let done = (elapsed / options.time_budget).max(iterations as f64 / options.max_iterations as f64).min(1.0);
        // Coarse-to-fine: the level of this share of the budget.
        let wanted = options.template_level + ((done * levels) as u32).min(options.final_template_level - options.template_level);
        if wanted > level {
            if let Some(current) = engine.take() {
                let mut current = current;
                if options.keep_best && !best.1.is_empty() {
                    current.set_params(&best.1);
                }
                let finer = Template::icosphere(wanted)?;
                let (points, settings) = options.loss_at(wanted);
                engine = Some(current.on_template(&finer.flat_vertices(), &finer.mesh().triangles, settings)?);
                target_points = points;
                best.0 = f64::INFINITY;
                rate.restart();
            }
            level = wanted;
        }
        let step_start = Instant::now();
        let (mut rng, target, normals) = step_draw_with_normals(&input, options.seed, iterations, target_points);
        let loss = if let Some(engine) = engine.as_mut() {
            let loss = engine.loss_and_gradient_with_normals(&target, normals.as_deref(), &mut rng)?;
            if loss.is_finite() {
                if options.keep_best && loss < best.0 {
                    best.0 = loss;
                    best.1.clear();
                    best.1.extend_from_slice(engine.params());
                }
                let step_rate = rate.rate(done, loss);
                if rate.take_restore() && options.keep_best && !best.1.is_empty() {
                    // A plateau: go back to the best iterate; the next steps run at the
                    // lower rate from there (this step's gradient was taken elsewhere).
                    engine.set_params(&best.1);
                    loss
                } else if engine.adam_update(step_rate) {
                    loss
                } else {
                    f64::NAN
                }
            } else {
                loss
            }
        } else {
            let target: Vec<f32> = target.iter().flat_map(|p| p.to_array()).collect();
            let target = Tensor::from_vec(target, (1, options.target_points, 3), &Device::Cpu)?;
            let [s0, s1, s2] = flow_stages(&model, &code, &template, options.scheme, options.rk4_steps)?;
            let l_v = chamfer_loss(&s0.unsqueeze(0)?, &target)?;
            let p1 = sample_surface(&s1.unsqueeze(0)?, &faces, options.surface_samples, &mut rng)?;
            let l_p1 = chamfer_loss(&p1, &target)?;
            let p2 = sample_surface(&s2.unsqueeze(0)?, &faces, options.surface_samples, &mut rng)?;
            let l_p2 = chamfer_loss(&p2, &target)?;
            let total = ((((&l_v * w0)? + (&l_p1 * w1)?)? + (&l_p2 * w2)?)? / weight_sum)?;
            let loss = total.to_scalar::<f32>()? as f64;
            if loss.is_finite() {
                let grads = total.backward()?;
                adam.step(&grads, options.learning_rate)?;
            }
            loss
        };
        if !loss.is_finite() {
            skipped_steps += 1;
        }
        iterations += 1;
        if iterations == 1 {
            loss_first = loss;
        }
        loss_last = loss;
        step_seconds += step_start.elapsed().as_secs_f64();
        let seconds = fit_start.elapsed().as_secs_f64();
        observer(&FitIteration { iteration: iterations, loss, seconds });
        let done = (seconds / options.time_budget).max(iterations as f64 / options.max_iterations as f64).min(1.0);
        progress.set(span_start + (span_end - span_start) * done as f32);
    };
    let seconds = fit_start.elapsed().as_secs_f64();
    progress.checkpoint()?;

    // After: the fitted weights, rebuilt as an inference model (the fused kernel copies its
    // weights at construction), through the same certified path.
    if let (Some(engine), true) = (engine.as_mut(), options.keep_best && !best.1.is_empty()) {
        engine.set_params(&best.1);
    }
    let fitted_tensors = match &engine {
        Some(engine) => engine.layout().scatter(engine.params(), tensors)?,
        None => varmap_tensors(&varmap),
    };
    let fitted_model = NeuralMeshFlow::from_tensors(config, fitted_tensors.clone())?;
    let reconstruction =
        certified_reconstruction(&fitted_model, &input, &options.reconstruct, ProgressSpan { progress, start: span_end, end: 0.99 })?;
    let chamfer_after = surface_chamfer(&reconstruction.mesh, &input, options.chamfer_samples, options.seed)?;
    progress.set(1.0);
    let stats = FitStats {
        iterations,
        seconds,
        chamfer_before,
        chamfer_after,
        improvement_per_second: (chamfer_before - chamfer_after) / seconds.max(1e-9),
        loss_first,
        loss_last,
        skipped_steps,
        stopped_by,
        total_seconds: call_start.elapsed().as_secs_f64(),
    };
    Ok(Fit { reconstruction, pretrained, stats, fitted_tensors })
}

#[cfg(test)]
mod tests {
    use super::*;
    use meshflow_mesh::Vec3;
    use std::path::PathBuf;

    fn repo_path(relative: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(relative)
    }

    fn shipped() -> LoadedCheckpoint {
        crate::network::checkpoint::load(&repo_path("models/nmf-small.safetensors")).expect("the shipped model loads")
    }

    /// The bundled test-split vase (a real shape, never trained on).
    fn vase() -> PointCloud {
        meshflow_mesh::io::read_points(&repo_path("blend-scenes/samples/vase.ply")).expect("the sample vase reads")
    }

    /// Small, fast settings: level-3 output template, one certification round.
    fn quick(max_iterations: usize) -> FitOptions {
        FitOptions {
            reconstruct: ReconstructOptions {
                template: Template::icosphere(3).unwrap(),
                max_certification_rounds: 1,
                ..ReconstructOptions::default()
            },
            max_iterations,
            // Far more than the steps need even on a loaded machine: the step budget governs.
            time_budget: 900.0,
            target_points: 1024,
            surface_samples: 1024,
            chamfer_samples: 4000,
            ..FitOptions::default()
        }
    }

    #[test]
    fn a_few_iterations_lower_the_chamfer_and_leave_the_model_alone() {
        let model = shipped();
        let before: HashMap<String, Vec<f32>> =
            model.tensors.iter().map(|(k, t)| (k.clone(), t.flatten_all().unwrap().to_vec1().unwrap())).collect();
        let mut seen = Vec::new();
        // 8 steps of the default midpoint rule cost about as much as 2 of RK4 × 2 (a step of
        // it is 0.27× one of those); its first 3 did not yet lower the vase's Chamfer.
        let result = fit_with_observer(&model, &vase(), &quick(8), &Progress::new(), &mut |it| seen.push(it.iteration))
            .unwrap();
        let stats = &result.stats;
        assert_eq!(stats.iterations, 8, "the iteration budget is the limit here");
        assert_eq!(stats.stopped_by, FitStop::Iterations);
        assert_eq!(seen, (1..=8).collect::<Vec<_>>());
        assert!(
            stats.chamfer_after < stats.chamfer_before,
            "Chamfer {} -> {}",
            stats.chamfer_before,
            stats.chamfer_after
        );
        assert!(stats.improvement_per_second > 0.0);
        assert!(result.reconstruction.certified, "{:?}", result.reconstruction.defects());
        assert_eq!(result.reconstruction.mesh.face_count(), 1280);
        // Only the flow was fitted; the encoder and the caller's tensors are untouched.
        let changed = |k: &str| {
            let a = result.fitted_tensors[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            a != before[k]
        };
        assert!(changed("db1.l1.odefunc.l1.weight") && changed("norm3.norm.2.bias"));
        assert!(!changed("encoder.conv1.weight"));
        for (k, t) in &model.tensors {
            assert_eq!(t.flatten_all().unwrap().to_vec1::<f32>().unwrap(), before[k], "{k} was modified in place");
        }
    }

    /// The before and after measurements go through one path: a step too small to matter
    /// gives the same mesh and the same Chamfer as the pretrained network.
    #[test]
    fn a_negligible_step_reproduces_the_pretrained_result() {
        let options = FitOptions { learning_rate: 1e-30, ..quick(1) };
        let result = fit(&shipped(), &vase(), &options, &Progress::new()).unwrap();
        let (after, before) = (&result.reconstruction.mesh.positions, &result.pretrained.mesh.positions);
        let moved = after.iter().zip(before).map(|(a, b)| (*a - *b).length()).fold(0.0f32, f32::max);
        assert!(moved < 1e-5, "a vertex moved by {moved}");
        let (a, b) = (result.stats.chamfer_after, result.stats.chamfer_before);
        assert!((a - b).abs() <= 1e-4 * b, "Chamfer {b} -> {a}");
    }

    #[test]
    fn cancellation_stops_the_fit() {
        let model = shipped();
        let progress = Progress::new();
        let mut iterations = 0;
        let err = fit_with_observer(&model, &vase(), &quick(1000), &progress, &mut |it| {
            iterations = it.iteration;
            if it.iteration == 2 {
                progress.cancel();
            }
        })
        .unwrap_err();
        assert!(matches!(err, NmfError::Cancelled), "{err}");
        assert_eq!(iterations, 2, "the fit stops at the next iteration's checkpoint");
    }

    #[test]
    fn the_time_budget_stops_the_fit() {
        // 1000 steps take minutes: ignoring the 0.5 s budget would end on the iteration budget.
        let options = FitOptions { time_budget: 0.5, ..quick(1000) };
        let result = fit(&shipped(), &vase(), &options, &Progress::new()).unwrap();
        assert_eq!(result.stats.stopped_by, FitStop::TimeBudget, "{:?}", result.stats);
        assert!(result.stats.iterations >= 1 && result.stats.iterations < 1000);
    }

    #[test]
    fn bad_options_and_inputs_are_rejected() {
        let model = shipped();
        let cases = [
            (FitOptions { time_budget: 0.0, ..quick(1) }, "time budget"),
            (FitOptions { time_budget: f64::NAN, ..quick(1) }, "time budget"),
            (FitOptions { max_iterations: 0, ..quick(1) }, "iteration budget"),
            (FitOptions { time_budget: f64::INFINITY, max_iterations: usize::MAX, ..quick(1) }, "finite time budget"),
            (FitOptions { learning_rate: -1.0, ..quick(1) }, "learning rate"),
            (FitOptions { target_points: 0, ..quick(1) }, "target_points"),
            (FitOptions { loss_weights: [0.0; 3], ..quick(1) }, "loss weights"),
        ];
        for (options, words) in cases {
            let err = fit(&model, &vase(), &options, &Progress::new()).unwrap_err().to_string();
            assert!(err.contains(words), "{words}: {err}");
        }
        let empty = PointCloud { positions: Vec::new(), normals: None };
        assert!(fit(&model, &empty, &quick(1), &Progress::new()).is_err());
        let same = PointCloud { positions: vec![Vec3::ONE; 10], normals: None };
        let err = fit(&model, &same, &quick(1), &Progress::new()).unwrap_err().to_string();
        assert!(err.contains("coincide"), "{err}");
    }
}
