//! The training loop (the authors' losses: docs/nmf-training.md): loss (1·L_v + 2·L_p1 + 7·L_p2)/10,
//! Adam, step-decay learning rate, validation Chamfer on a fixed val subset, CSV logs, and
//! checkpoints that a restarted process resumes from exactly.
//!
//! Run directory layout:
//! - `train_config.json`: the [`TrainConfig`] (fixed for the life of the run);
//! - `latest`: the name of the newest complete checkpoint folder `ckpt-<step>/`, which holds
//!   `weights.safetensors` + `weights.json` (loadable by `NeuralMeshFlow::load`),
//!   `adam.safetensors` and `state.json`. A checkpoint is written to a fresh folder and only
//!   then named in `latest` (written by rename), so an interruption never leaves a torn one;
//! - `best/`: the weights with the lowest validation Chamfer so far;
//! - `train_log.csv`, `val_log.csv`: one row per logged step / validation.
//!
//! Randomness: the batch order of epoch e is a permutation seeded by (seed, e), and each
//! step's point and surface draws by (seed, step), so the step number is the whole RNG state
//! and a resumed run continues with the draws an uninterrupted one would make.
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use crate::network::config::NmfConfig;
use crate::error::{NmfError, Result};
use crate::network::model::NeuralMeshFlow;
use crate::fit::engine::LossSettings;
use crate::template::Template;
use crate::train::adam::Adam;
use crate::train::chamfer::{batch_tensor, chamfer_distance, chamfer_loss};
use crate::train::dataset::ShapeSet;
use crate::train::engine_step::EngineStep;
use crate::train::flow;
use crate::train::flow::Arch;
use meshflow_mesh::rng::SplitMix64;
use crate::train::run_dir::{self, EpochOrder, RunConfig};
pub use crate::train::run_dir::TrainState;
use crate::train::surface_sampling::sample_surface;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// NMF (the shipped model) or the MLP-deformation baseline; runs before this field
    /// existed are NMF.
    #[serde(default)]
    pub arch: Arch,
    /// How a step's gradient is computed; runs before this field existed used autograd.
    #[serde(default = "autograd")]
    pub backend: TrainBackend,
    pub model: NmfConfig,
    /// Shapes per Adam step (one batched forward pass).
    pub batch: usize,
    /// Points drawn (with replacement) from each shape: the encoder input and the Chamfer target.
    pub input_points: usize,
    /// Points sampled from the M_p1 and M_p2 surfaces for L_p1, L_p2.
    pub surface_samples: usize,
    /// RK4 steps per NODE solve (6 solves per forward pass).
    pub rk4_steps: usize,
    /// Icosphere level of the training template (3 = 642 vertices, as the paper).
    pub template_level: u32,
    /// Loss weights of L_v, L_p1, L_p2 (official `--training_weights`).
    pub loss_weights: [f64; 3],
    pub learning_rate: f64,
    /// StepLR: multiply the rate by `lr_gamma` every `lr_step` steps, down to `lr_min`.
    pub lr_gamma: f64,
    pub lr_step: u64,
    pub lr_min: f64,
    pub max_steps: u64,
    pub log_every: u64,
    pub val_every: u64,
    /// `val_shapes` shapes spread evenly over the val split (a fixed subset).
    pub val_shapes: usize,
    pub checkpoint_seconds: f64,
    pub seed: u64,
}

/// How a training step's gradient is computed. Both minimise the same loss.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrainBackend {
    /// The fit engine's hand-written backward per shape ([`crate::train::engine_step`]),
    /// the encoder by candle; NMF only.
    #[default]
    Engine,
    /// candle autograd over the batched graph ([`flow::forward_arch`]); the MLP baseline
    /// needs it.
    Autograd,
}

fn autograd() -> TrainBackend {
    TrainBackend::Autograd
}

impl TrainConfig {
    /// The settings this project trains its shipped model with (see models/MODEL_CARD.md).
    pub fn cpu_default() -> Self {
        TrainConfig {
            arch: Arch::Nmf,
            backend: TrainBackend::Engine,
            model: NmfConfig::small(),
            batch: 8,
            input_points: 2048,
            surface_samples: 2048,
            rk4_steps: 2,
            template_level: 3,
            loss_weights: [1.0, 2.0, 7.0],
            learning_rate: 3e-4,
            lr_gamma: 0.9,
            lr_step: 1000,
            lr_min: 1e-5,
            max_steps: 100_000,
            log_every: 10,
            val_every: 250,
            val_shapes: 48,
            checkpoint_seconds: 180.0,
            seed: 1,
        }
    }

    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        let positive = [
            ("batch", self.batch),
            ("input_points", self.input_points),
            ("surface_samples", self.surface_samples),
            ("rk4_steps", self.rk4_steps),
            ("val_shapes", self.val_shapes),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(NmfError::Config(format!("{name} must be at least 1")));
            }
        }
        if self.template_level > 6 {
            return Err(NmfError::Config(format!(
                "template_level {} is above 6",
                self.template_level
            )));
        }
        let rates = [self.learning_rate, self.lr_gamma, self.lr_min];
        if rates.iter().any(|r| !(r.is_finite() && *r > 0.0)) || self.lr_gamma > 1.0 {
            return Err(NmfError::Config(format!(
                "learning rate {} / gamma {} / minimum {} must be positive (gamma ≤ 1)",
                self.learning_rate, self.lr_gamma, self.lr_min
            )));
        }
        if self
            .loss_weights
            .iter()
            .any(|w| !(w.is_finite() && *w >= 0.0))
            || self.loss_weights.iter().sum::<f64>() <= 0.0
        {
            return Err(NmfError::Config(format!(
                "loss weights {:?} must be non-negative, not all 0",
                self.loss_weights
            )));
        }
        if self.backend == TrainBackend::Engine && self.arch != Arch::Nmf {
            return Err(NmfError::Config("the engine backend trains NMF only; the MLP baseline needs backend autograd".into()));
        }
        if self.lr_step == 0 || self.log_every == 0 || self.val_every == 0 {
            return Err(NmfError::Config(
                "lr_step, log_every and val_every must be at least 1".into(),
            ));
        }
        Ok(())
    }

    /// The learning rate for `step` (StepLR, floored at `lr_min`).
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        (self.learning_rate * self.lr_gamma.powf((step / self.lr_step) as f64)).max(self.lr_min)
    }
}

impl RunConfig for TrainConfig {
    fn max_steps(&self) -> u64 {
        self.max_steps
    }
    fn set_max_steps(&mut self, steps: u64) {
        self.max_steps = steps;
    }
    fn validate(&self) -> Result<()> {
        TrainConfig::validate(self)
    }
}

/// One step's losses.
#[derive(Clone, Copy, Debug)]
pub struct StepLosses {
    pub total: f64,
    pub vertices: f64,
    pub surface1: f64,
    pub surface2: f64,
}

/// Validation metrics: mean Chamfer of M_p0's vertices and of M_p2's surface samples to the input.
#[derive(Clone, Copy, Debug)]
pub struct Validation {
    pub chamfer_p0: f64,
    pub chamfer_p2: f64,
}

/// torch's default Linear/Conv1d initialisation (uniform ±1/√fan_in for weight and bias);
/// BatchNorm weight 1, bias 0, running statistics 0 and 1.
pub fn initial_varmap(config: &NmfConfig, rng: &mut SplitMix64) -> Result<VarMap> {
    let varmap = VarMap::new();
    let expected = config.expected_tensors();
    {
        let mut data = varmap.data().lock().expect("varmap lock");
        for (key, shape) in &expected {
            let count: usize = shape.iter().product();
            let is_bn = key.contains(".bn") || key.contains(".fc_bn");
            let values: Vec<f32> = if key.ends_with("running_mean") {
                vec![0.0; count]
            } else if key.ends_with("running_var") || (is_bn && key.ends_with(".weight")) {
                vec![1.0; count]
            } else if is_bn {
                vec![0.0; count]
            } else {
                let weight_key = key
                    .strip_suffix(".bias")
                    .map(|k| format!("{k}.weight"))
                    .unwrap_or(key.clone());
                let fan_in: usize = expected[&weight_key][1..].iter().product();
                let bound = 1.0 / (fan_in as f32).sqrt();
                (0..count).map(|_| rng.symmetric(bound)).collect()
            };
            let t = Tensor::from_vec(values, shape.as_slice(), &Device::Cpu)?;
            data.insert(key.clone(), Var::from_tensor(&t)?);
        }
    }
    Ok(varmap)
}

pub struct Trainer {
    pub config: TrainConfig,
    pub state: TrainState,
    /// None for an in-memory run (benchmarks).
    run_dir: Option<PathBuf>,
    varmap: VarMap,
    model: NeuralMeshFlow,
    adam: Adam,
    train: ShapeSet,
    val: ShapeSet,
    template: Tensor,
    faces: Vec<[u32; 3]>,
    epoch_order: EpochOrder,
    engine_step: EngineStep,
}

impl Trainer {
    /// Open `run_dir`: resume from its latest checkpoint if there is one (keeping its saved
    /// config, except `max_steps`, which `config` may raise), else start fresh with `config`.
    pub fn open(run_dir: &Path, data_dir: &Path, config: TrainConfig) -> Result<Self> {
        let config = run_dir::open_config(run_dir, config, "train")?;
        let mut trainer = Self::build(config, data_dir, Some(run_dir.to_path_buf()))?;
        if run_dir::has_checkpoint(run_dir) {
            trainer.state = run_dir::resume(run_dir, &mut trainer.varmap, &mut trainer.adam, "train")?;
        }
        Ok(trainer)
    }

    /// A fresh run that writes nothing (the training speed benchmark).
    pub fn in_memory(
        data_dir: &Path,
        config: TrainConfig,
        train_limit: Option<usize>,
    ) -> Result<Self> {
        config.validate()?;
        Self::build_with_limit(config, data_dir, None, train_limit)
    }

    fn build(config: TrainConfig, data_dir: &Path, run_dir: Option<PathBuf>) -> Result<Self> {
        Self::build_with_limit(config, data_dir, run_dir, None)
    }

    fn build_with_limit(
        config: TrainConfig,
        data_dir: &Path,
        run_dir: Option<PathBuf>,
        train_limit: Option<usize>,
    ) -> Result<Self> {
        let mut rng = SplitMix64::new(config.seed);
        let varmap = initial_varmap(&config.model, &mut rng)?;
        let model = NeuralMeshFlow::new(
            &config.model,
            VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
        )?;
        // BatchNorm running statistics are fixed (see `flow`), so they are not optimised.
        let params: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .expect("varmap lock")
            .iter()
            .filter(|(k, _)| !k.contains("running_"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let adam = Adam::new(params)?;
        let train = ShapeSet::load(data_dir, "train", train_limit)?;
        let val = ShapeSet::load_spread(data_dir, "val", config.val_shapes)?;
        let template_mesh = Template::icosphere(config.template_level)?;
        let template = Tensor::from_vec(
            template_mesh.flat_vertices(),
            (template_mesh.vertex_count(), 3),
            &Device::Cpu,
        )?;
        let faces = template_mesh.mesh().triangles.clone();
        let engine_step = EngineStep::new(
            &config.model,
            template_mesh.flat_vertices(),
            faces.clone(),
            config.rk4_steps,
            LossSettings::chamfer(config.surface_samples, config.loss_weights),
        );
        Ok(Trainer {
            config,
            state: TrainState::default(),
            run_dir,
            varmap,
            model,
            adam,
            train,
            val,
            template,
            faces,
            epoch_order: EpochOrder::new(0xE90C_0000),
            engine_step,
        })
    }

    pub fn train_shapes(&self) -> usize {
        self.train.len()
    }

    /// Write the weights (our format: safetensors + JSON config) to `path`.
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        let tensors: HashMap<String, Tensor> = self
            .varmap
            .data()
            .lock()
            .expect("varmap lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        crate::network::checkpoint::save_safetensors(path, &self.config.model, &tensors)
    }

    /// A complete checkpoint in a new folder, then `latest` is pointed at it.
    pub fn checkpoint(&self) -> Result<()> {
        run_dir::checkpoint(self.run_dir.as_deref(), &self.state, &self.adam, |path| self.save_weights(path))
    }

    fn save_best(&self) -> Result<()> {
        run_dir::save_best(self.run_dir.as_deref(), &self.state, |path| self.save_weights(path))
    }

    /// The training shapes of `step`'s batch: epochs are seeded permutations.
    fn batch_indices(&mut self, step: u64) -> Vec<usize> {
        self.epoch_order.batch(self.config.seed, step, self.config.batch, self.train.len())
    }

    pub fn epoch(&self) -> f64 {
        (self.state.step * self.config.batch as u64) as f64 / self.train.len() as f64
    }

    /// One Adam step on the next batch.
    pub fn step(&mut self) -> Result<StepLosses> {
        let step = self.state.step;
        let indices = self.batch_indices(step);
        let mut rng = SplitMix64::new(
            self.config.seed ^ 0x5EED_0000_0000 ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let clouds: Vec<Vec<f32>> = indices
            .iter()
            .map(|&i| self.train.draw(i, self.config.input_points, &mut rng))
            .collect();
        if self.config.backend == TrainBackend::Engine {
            let lr = self.config.learning_rate_at(step);
            let losses = match self.engine_step.gradients(&self.model, &self.varmap, &clouds, &mut rng)? {
                Some((losses, grads)) => {
                    self.adam.step(&grads, lr)?;
                    losses
                }
                None => {
                    self.state.skipped_steps += 1;
                    StepLosses { total: f64::NAN, vertices: f64::NAN, surface1: f64::NAN, surface2: f64::NAN }
                }
            };
            self.state.step += 1;
            return Ok(losses);
        }
        let points = batch_tensor(&clouds, &Device::Cpu)?;
        let out = flow::forward_arch(
            &self.model,
            &points,
            &self.template,
            self.config.rk4_steps,
            self.config.arch,
        )?;
        let l_v = chamfer_loss(&out.stages[0], &points)?;
        let p1 = sample_surface(
            &out.stages[1],
            &self.faces,
            self.config.surface_samples,
            &mut rng,
        )?;
        let l_p1 = chamfer_loss(&p1, &points)?;
        let p2 = sample_surface(
            &out.stages[2],
            &self.faces,
            self.config.surface_samples,
            &mut rng,
        )?;
        let l_p2 = chamfer_loss(&p2, &points)?;
        let [w0, w1, w2] = self.config.loss_weights;
        let total = ((((&l_v * w0)? + (&l_p1 * w1)?)? + (&l_p2 * w2)?)? / (w0 + w1 + w2))?;
        let value = |t: &Tensor| -> Result<f64> { Ok(t.to_scalar::<f32>()? as f64) };
        let losses = StepLosses {
            total: value(&total)?,
            vertices: value(&l_v)?,
            surface1: value(&l_p1)?,
            surface2: value(&l_p2)?,
        };
        if losses.total.is_finite() {
            let grads = total.backward()?;
            self.adam.step(&grads, self.config.learning_rate_at(step))?;
        } else {
            self.state.skipped_steps += 1;
        }
        self.state.step += 1;
        Ok(losses)
    }

    /// Mean Chamfer on the fixed val subset (same template, solver and sample counts as training).
    pub fn validate(&self) -> Result<Validation> {
        let mut rng = SplitMix64::new(0x7A1_1DA7E);
        let (mut sum0, mut sum2) = (0.0, 0.0);
        let b = self.config.batch;
        for start in (0..self.val.len()).step_by(b) {
            let end = (start + b).min(self.val.len());
            let clouds: Vec<Vec<f32>> = (start..end)
                .map(|i| self.val.first(i, self.config.input_points))
                .collect();
            let points = batch_tensor(&clouds, &Device::Cpu)?;
            let out = flow::forward_arch(
            &self.model,
            &points,
            &self.template,
            self.config.rk4_steps,
            self.config.arch,
        )?;
            let p2 = sample_surface(
                &out.stages[2],
                &self.faces,
                self.config.surface_samples,
                &mut rng,
            )?;
            for (k, cloud) in clouds.iter().enumerate() {
                let v0 = out.stages[0].get(k)?.flatten_all()?.to_vec1::<f32>()?;
                let s2 = p2.get(k)?.flatten_all()?.to_vec1::<f32>()?;
                sum0 += chamfer_distance(&v0, cloud);
                sum2 += chamfer_distance(&s2, cloud);
            }
        }
        let n = self.val.len() as f64;
        Ok(Validation {
            chamfer_p0: sum0 / n,
            chamfer_p2: sum2 / n,
        })
    }

    fn append(&self, file: &str, header: &str, row: String) -> Result<()> {
        run_dir::append_csv(self.run_dir.as_deref(), file, header, row)
    }

    fn run_validation(&mut self) -> Result<Validation> {
        let v = self.validate()?;
        self.append(
            "val_log.csv",
            "step,epoch,train_seconds,val_chamfer_p0,val_chamfer_p2",
            format!(
                "{},{:.4},{:.1},{:.6e},{:.6e}",
                self.state.step,
                self.epoch(),
                self.state.train_seconds,
                v.chamfer_p0,
                v.chamfer_p2
            ),
        )?;
        if self.state.best_val.is_none_or(|b| v.chamfer_p2 < b) {
            self.state.best_val = Some(v.chamfer_p2);
            self.state.best_step = Some(self.state.step);
            self.save_best()?;
        }
        eprintln!(
            "meshflow train: step {} val Chamfer M_p0 {:.3}e-3, M_p2 {:.3}e-3 (best {:.3}e-3 at step {})",
            self.state.step,
            v.chamfer_p0 * 1e3,
            v.chamfer_p2 * 1e3,
            self.state.best_val.unwrap_or(f64::NAN) * 1e3,
            self.state.best_step.unwrap_or(0)
        );
        Ok(v)
    }

    /// Train until `max_steps`, logging, validating and checkpointing on the way.
    pub fn run(&mut self) -> Result<()> {
        eprintln!(
            "meshflow train: {} train shapes, {} val shapes, {} parameters, step {} of {}",
            self.train.len(),
            self.val.len(),
            self.config.model.parameter_count(),
            self.state.step,
            self.config.max_steps
        );
        if self.state.step == 0 && self.state.best_val.is_none() {
            self.run_validation()?;
        }
        let mut last_checkpoint = Instant::now();
        let mut window_start = Instant::now();
        let mut window_samples = 0usize;
        let mut sums = [0.0f64; 4];
        let mut window_steps = 0usize;
        while self.state.step < self.config.max_steps {
            let t = Instant::now();
            let l = self.step()?;
            self.state.train_seconds += t.elapsed().as_secs_f64();
            window_samples += self.config.batch;
            window_steps += 1;
            for (s, v) in sums
                .iter_mut()
                .zip([l.total, l.vertices, l.surface1, l.surface2])
            {
                *s += v;
            }
            if self.state.step % self.config.log_every == 0 {
                let rate = window_samples as f64 / window_start.elapsed().as_secs_f64();
                let m = sums.map(|s| s / window_steps as f64);
                let lr = self.config.learning_rate_at(self.state.step - 1);
                self.append(
                    "train_log.csv",
                    "step,epoch,lr,loss,l_v,l_p1,l_p2,samples_per_s,train_seconds",
                    format!(
                        "{},{:.4},{:.3e},{:.6e},{:.6e},{:.6e},{:.6e},{:.3},{:.1}",
                        self.state.step,
                        self.epoch(),
                        lr,
                        m[0],
                        m[1],
                        m[2],
                        m[3],
                        rate,
                        self.state.train_seconds
                    ),
                )?;
                eprintln!(
                    "meshflow train: step {} epoch {:.2} lr {:.2e} loss {:.3}e-3 (L_v {:.3}e-3 L_p1 {:.3}e-3 L_p2 {:.3}e-3) {:.2} samples/s",
                    self.state.step, self.epoch(), lr, m[0] * 1e3, m[1] * 1e3, m[2] * 1e3, m[3] * 1e3, rate
                );
                window_start = Instant::now();
                window_samples = 0;
                window_steps = 0;
                sums = [0.0; 4];
            }
            if self.state.step % self.config.val_every == 0 {
                self.run_validation()?;
            }
            if last_checkpoint.elapsed().as_secs_f64() >= self.config.checkpoint_seconds {
                self.checkpoint()?;
                last_checkpoint = Instant::now();
            }
        }
        self.checkpoint()
    }
}

/// Copy a run's best weights (or its latest checkpoint when no validation has run) to `output`
/// (`.safetensors`, with the `.json` config beside it).
pub fn export(run_dir: &Path, output: &Path) -> Result<PathBuf> {
    let source = run_dir::exported_weights(run_dir)?;
    // Load through the inference loader first, so only a checkpoint it accepts is exported.
    let loaded = crate::network::checkpoint::load(&source)?;
    crate::network::checkpoint::save_safetensors(output, &loaded.config, &loaded.tensors)?;
    Ok(source)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A data set of ellipsoids with different axes, written as the real build writes them
    /// (float16 (N, 6) .npy files, split lists).
    fn ellipsoid_data(dir: &Path) {
        std::fs::create_dir_all(dir.join("points")).unwrap();
        std::fs::create_dir_all(dir.join("splits")).unwrap();
        let mut rng = SplitMix64::new(5);
        let mut ids = Vec::new();
        for k in 0..6 {
            let axes = [0.4 + 0.1 * k as f32, 0.9 - 0.08 * k as f32, 0.6];
            let mut rows = Vec::new();
            for _ in 0..500 {
                let d = loop {
                    let d = [rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0)];
                    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    if n > 0.1 && n <= 1.0 {
                        break [d[0] / n, d[1] / n, d[2] / n];
                    }
                };
                rows.extend([
                    d[0] * axes[0],
                    d[1] * axes[1],
                    d[2] * axes[2],
                    d[0],
                    d[1],
                    d[2],
                ]);
            }
            let t = Tensor::from_vec(rows, (500, 6), &Device::Cpu)
                .unwrap()
                .to_dtype(DType::F16)
                .unwrap();
            let id = format!("ellipsoid-{k}");
            t.write_npy(dir.join("points").join(format!("{id}.npy")))
                .unwrap();
            ids.push(id);
        }
        std::fs::write(dir.join("splits/train.txt"), ids[..4].join("\n")).unwrap();
        std::fs::write(dir.join("splits/val.txt"), ids[4..].join("\n")).unwrap();
    }

    fn tiny_config(max_steps: u64) -> TrainConfig {
        TrainConfig {
            model: NmfConfig {
                hidden: 16,
                latent: 16,
                encoder_conv: [16, 16, 16, 16],
                encoder_fc: [16, 16],
                norm_hidden: 8,
                time: crate::network::config::PAPER_TIME,
            },
            batch: 2,
            input_points: 200,
            surface_samples: 200,
            rk4_steps: 1,
            template_level: 1,
            learning_rate: 3e-3,
            max_steps,
            log_every: 5,
            val_every: 10,
            val_shapes: 2,
            checkpoint_seconds: 1e9,
            ..TrainConfig::cpu_default()
        }
    }

    #[test]
    fn training_lowers_the_loss_resumes_exactly_and_exports_a_loadable_model() {
        let root = std::env::temp_dir().join(format!("meshflow-train-test-{}", std::process::id()));
        std::fs::remove_dir_all(&root).ok();
        let data = root.join("data");
        ellipsoid_data(&data);

        // Uninterrupted: 40 steps.
        let mut straight = Trainer::open(&root.join("straight"), &data, tiny_config(40)).unwrap();
        let before = straight.validate().unwrap();
        straight.run().unwrap();
        let after = straight.validate().unwrap();
        assert!(
            after.chamfer_p2 < 0.7 * before.chamfer_p2,
            "val Chamfer {} -> {}",
            before.chamfer_p2,
            after.chamfer_p2
        );

        // Interrupted at step 20 (the process "dies" after its checkpoint), then resumed.
        let run = root.join("resumed");
        Trainer::open(&run, &data, tiny_config(20))
            .unwrap()
            .run()
            .unwrap();
        let mut resumed = Trainer::open(&run, &data, tiny_config(40)).unwrap();
        assert_eq!(resumed.state.step, 20);
        resumed.run().unwrap();
        let a = straight.validate().unwrap().chamfer_p2;
        let b = resumed.validate().unwrap().chamfer_p2;
        assert!(
            (a - b).abs() <= 1e-6 * a.max(1e-12),
            "straight {a} vs resumed {b}"
        );

        let log = std::fs::read_to_string(run.join("train_log.csv")).unwrap();
        assert!(log.starts_with("step,epoch,lr,loss"), "{log}");
        assert!(run.join("best/weights.safetensors").is_file());

        let exported = root.join("model.safetensors");
        export(&run, &exported).unwrap();
        let model = NeuralMeshFlow::load(&exported).unwrap();
        assert_eq!(model.config(), &tiny_config(40).model);
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn bad_settings_and_missing_data_are_named() {
        let mut c = tiny_config(1);
        c.batch = 0;
        assert!(c.validate().unwrap_err().to_string().contains("batch"));
        let err = Trainer::in_memory(Path::new("/nonexistent-data"), tiny_config(1), None)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("train.txt"), "{err}");
    }
}
