//! Training the point-cloud NMF (the authors' losses: docs/nmf-training.md): loss
//! (1·L_v + 2·L_p1 + 7·L_p2)/10, Adam, step-decay learning rate, validation Chamfer on a fixed
//! val subset, CSV logs, and checkpoints that a restarted process resumes from exactly. The
//! loop, run folder and resume are the shared [`Training`]; this file is what NMF brings to
//! it ([`PointCloudTask`]) and its settings ([`TrainConfig`]).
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

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use meshflow_mesh::rng::SplitMix64;
use serde::{Deserialize, Serialize};

use crate::error::{NmfError, Result};
use crate::fit::engine::LossSettings;
use crate::fit::scheme::Scheme;
use crate::network::config::NmfConfig;
use crate::network::model::NeuralMeshFlow;
use crate::template::Template;
use crate::train::chamfer::{batch_tensor, chamfer_distance, chamfer_loss};
use crate::train::dataset::ShapeSet;
use crate::train::engine_step::EngineStep;
use crate::train::flow;
use crate::train::flow::Arch;
use crate::train::run_dir;
use crate::train::surface_sampling::sample_surface;
use crate::train::training::{LogPoint, Training, TrainingConfig, TrainingTask};
pub use crate::train::training::TrainState;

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
    /// How each NODE solve is integrated in training (the fit engine's schemes); runs before
    /// this field existed used RK4. Inference solves with dopri5 whatever trained the weights.
    #[serde(default)]
    pub scheme: Scheme,
    /// Steps of `scheme` per NODE solve (6 solves per forward pass); the name is the one the
    /// run folders' configs have always carried.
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
    /// Weights the run starts from instead of the seeded initialisation (a model file
    /// `NeuralMeshFlow::load` reads, same sizes); Adam's moments start at zero and the step
    /// count, learning-rate schedule and batch order at step 0. Runs before this field existed
    /// started from the seeded weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_weights: Option<PathBuf>,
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
            scheme: Scheme::Rk4,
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
            init_weights: None,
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

impl TrainingConfig for TrainConfig {
    fn max_steps(&self) -> u64 {
        self.max_steps
    }
    fn set_max_steps(&mut self, steps: u64) {
        self.max_steps = steps;
    }
    fn validate(&self) -> Result<()> {
        TrainConfig::validate(self)
    }
    fn batch(&self) -> usize {
        self.batch
    }
    fn seed(&self) -> u64 {
        self.seed
    }
    fn log_every(&self) -> u64 {
        self.log_every
    }
    fn val_every(&self) -> u64 {
        self.val_every
    }
    fn checkpoint_seconds(&self) -> f64 {
        self.checkpoint_seconds
    }
    fn learning_rate_at(&self, step: u64) -> f64 {
        TrainConfig::learning_rate_at(self, step)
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

/// Overwrites every variable of `varmap` with the tensor of the same key in the model file
/// `path`, whose sizes must be `model`'s.
fn load_initial_weights(varmap: &VarMap, model: &NmfConfig, path: &Path) -> Result<()> {
    let loaded = crate::network::checkpoint::load(path)?;
    if &loaded.config != model {
        return Err(NmfError::Config(format!(
            "{}: its sizes {:?} differ from the run's {:?}",
            path.display(),
            loaded.config,
            model
        )));
    }
    let data = varmap.data().lock().expect("varmap lock");
    for (key, var) in data.iter() {
        let t = loaded.tensors.get(key).ok_or_else(|| {
            NmfError::Config(format!("{}: no tensor {key}", path.display()))
        })?;
        var.set(&t.to_dtype(DType::F32)?.reshape(var.shape())?)?;
    }
    Ok(())
}

/// What the point-cloud NMF brings to the training loop ([`Training`]): the network and its
/// variables, the train and val shapes, the template, and the engine's step.
pub struct PointCloudTask {
    varmap: VarMap,
    model: NeuralMeshFlow,
    train: ShapeSet,
    val: ShapeSet,
    template: Tensor,
    faces: Vec<[u32; 3]>,
    engine_step: EngineStep,
}

/// The NMF trainer: the shared loop over [`PointCloudTask`].
pub type Trainer = Training<PointCloudTask>;

impl Trainer {
    /// Open `run_dir`: resume from its latest checkpoint if there is one (keeping its saved
    /// config, except `max_steps`, which `config` may raise), else start fresh with `config`.
    pub fn open(run_dir: &Path, data_dir: &Path, config: TrainConfig) -> Result<Self> {
        let config = Self::open_config(run_dir, config)?;
        let task = PointCloudTask::new(&config, data_dir, None)?;
        Self::open_with(run_dir, config, task)
    }

    /// A fresh run that writes nothing (the training speed benchmark).
    pub fn in_memory(data_dir: &Path, config: TrainConfig, train_limit: Option<usize>) -> Result<Self> {
        config.validate()?;
        let task = PointCloudTask::new(&config, data_dir, train_limit)?;
        Training::start(config, task, None)
    }
}

impl PointCloudTask {
    /// The initial weights (seeded by `config.seed`), the data set's train split (its first
    /// `train_limit` shapes when given) and the fixed val subset, the template.
    fn new(config: &TrainConfig, data_dir: &Path, train_limit: Option<usize>) -> Result<Self> {
        let mut rng = SplitMix64::new(config.seed);
        let varmap = initial_varmap(&config.model, &mut rng)?;
        if let Some(path) = &config.init_weights {
            load_initial_weights(&varmap, &config.model, path)?;
        }
        let model = NeuralMeshFlow::new(&config.model, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))?;
        let train = ShapeSet::load(data_dir, "train", train_limit)?;
        let val = ShapeSet::load_spread(data_dir, "val", config.val_shapes)?;
        let template_mesh = Template::icosphere(config.template_level)?;
        let template =
            Tensor::from_vec(template_mesh.flat_vertices(), (template_mesh.vertex_count(), 3), &Device::Cpu)?;
        let faces = template_mesh.mesh().triangles.clone();
        let engine_step = EngineStep::with_scheme(
            &config.model,
            template_mesh.flat_vertices(),
            faces.clone(),
            config.scheme,
            config.rk4_steps,
            LossSettings::chamfer(config.surface_samples, config.loss_weights),
        );
        Ok(PointCloudTask { varmap, model, train, val, template, faces, engine_step })
    }

    /// The autograd step: the batched graph, its loss and candle's backward.
    fn autograd_step(
        &self,
        config: &TrainConfig,
        clouds: &[Vec<f32>],
        rng: &mut SplitMix64,
    ) -> Result<(StepLosses, Option<GradStore>)> {
        let points = batch_tensor(clouds, &Device::Cpu)?;
        let out = flow::forward_scheme(&self.model, &points, &self.template, config.scheme, config.rk4_steps, config.arch)?;
        let l_v = chamfer_loss(&out.stages[0], &points)?;
        let p1 = sample_surface(&out.stages[1], &self.faces, config.surface_samples, rng)?;
        let l_p1 = chamfer_loss(&p1, &points)?;
        let p2 = sample_surface(&out.stages[2], &self.faces, config.surface_samples, rng)?;
        let l_p2 = chamfer_loss(&p2, &points)?;
        let [w0, w1, w2] = config.loss_weights;
        let total = ((((&l_v * w0)? + (&l_p1 * w1)?)? + (&l_p2 * w2)?)? / (w0 + w1 + w2))?;
        let value = |t: &Tensor| -> Result<f64> { Ok(t.to_scalar::<f32>()? as f64) };
        let losses = StepLosses {
            total: value(&total)?,
            vertices: value(&l_v)?,
            surface1: value(&l_p1)?,
            surface2: value(&l_p2)?,
        };
        let grads = if losses.total.is_finite() { Some(total.backward()?) } else { None };
        Ok((losses, grads))
    }
}

impl TrainingTask for PointCloudTask {
    type Config = TrainConfig;
    type Losses = StepLosses;
    type Validation = Validation;
    const COMMAND: &'static str = "train";
    const EPOCH_SALT: u64 = 0xE90C_0000;
    const STEP_SALT: u64 = 0x5EED_0000_0000;
    const LOSS_COLUMNS: &'static str = "loss,l_v,l_p1,l_p2";
    const VAL_LOG_HEADER: &'static str = "step,epoch,train_seconds,val_chamfer_p0,val_chamfer_p2";

    fn varmap_mut(&mut self) -> &mut VarMap {
        &mut self.varmap
    }

    /// Every variable but BatchNorm's running statistics, which are fixed (see `flow`).
    fn trained(&self) -> Vec<(String, Var)> {
        let data = self.varmap.data().lock().expect("varmap lock");
        data.iter().filter(|(k, _)| !k.contains("running_")).map(|(k, v)| (k.clone(), v.clone())).collect()
    }

    fn train_len(&self) -> usize {
        self.train.len()
    }

    fn step(
        &mut self,
        config: &TrainConfig,
        items: &[usize],
        rng: &mut SplitMix64,
    ) -> Result<(StepLosses, Option<GradStore>)> {
        let clouds: Vec<Vec<f32>> = items.iter().map(|&i| self.train.draw(i, config.input_points, rng)).collect();
        if config.backend == TrainBackend::Autograd {
            return self.autograd_step(config, &clouds, rng);
        }
        Ok(match self.engine_step.gradients(&self.model, &self.varmap, &clouds, rng)? {
            Some((losses, grads)) => (losses, Some(grads)),
            None => (StepLosses { total: f64::NAN, vertices: f64::NAN, surface1: f64::NAN, surface2: f64::NAN }, None),
        })
    }

    /// Mean Chamfer on the fixed val subset (same template, solver and sample counts as training).
    fn validate(&self, config: &TrainConfig) -> Result<Validation> {
        let mut rng = SplitMix64::new(0x7A1_1DA7E);
        let (mut sum0, mut sum2) = (0.0, 0.0);
        let b = config.batch;
        for start in (0..self.val.len()).step_by(b) {
            let end = (start + b).min(self.val.len());
            let clouds: Vec<Vec<f32>> = (start..end).map(|i| self.val.first(i, config.input_points)).collect();
            let points = batch_tensor(&clouds, &Device::Cpu)?;
            let out = flow::forward_scheme(&self.model, &points, &self.template, config.scheme, config.rk4_steps, config.arch)?;
            let p2 = sample_surface(&out.stages[2], &self.faces, config.surface_samples, &mut rng)?;
            for (k, cloud) in clouds.iter().enumerate() {
                let v0 = out.stages[0].get(k)?.flatten_all()?.to_vec1::<f32>()?;
                let s2 = p2.get(k)?.flatten_all()?.to_vec1::<f32>()?;
                sum0 += chamfer_distance(&v0, cloud);
                sum2 += chamfer_distance(&s2, cloud);
            }
        }
        let n = self.val.len() as f64;
        Ok(Validation { chamfer_p0: sum0 / n, chamfer_p2: sum2 / n })
    }

    /// Our format: safetensors + JSON config.
    fn save_weights(&self, config: &TrainConfig, path: &Path) -> Result<()> {
        let tensors: HashMap<String, Tensor> = self
            .varmap
            .data()
            .lock()
            .expect("varmap lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        crate::network::checkpoint::save_safetensors(path, &config.model, &tensors)
    }

    fn loss_terms(l: &StepLosses) -> Vec<f64> {
        vec![l.total, l.vertices, l.surface1, l.surface2]
    }

    fn describe_losses(m: &[f64]) -> String {
        format!(
            "loss {:.3}e-3 (L_v {:.3}e-3 L_p1 {:.3}e-3 L_p2 {:.3}e-3)",
            m[0] * 1e3,
            m[1] * 1e3,
            m[2] * 1e3,
            m[3] * 1e3
        )
    }

    fn score(v: &Validation) -> f64 {
        v.chamfer_p2
    }

    fn val_log_row(v: &Validation, at: LogPoint) -> String {
        format!("{},{:.4},{:.1},{:.6e},{:.6e}", at.step, at.epoch, at.train_seconds, v.chamfer_p0, v.chamfer_p2)
    }

    fn describe_validation(v: &Validation) -> String {
        format!("M_p0 {:.3}e-3, M_p2 {:.3}e-3", v.chamfer_p0 * 1e3, v.chamfer_p2 * 1e3)
    }

    fn describe(&self, config: &TrainConfig) -> String {
        format!(
            "{} train shapes, {} val shapes, {} parameters",
            self.train.len(),
            self.val.len(),
            config.model.parameter_count()
        )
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
            model: NmfConfig::tiny(8),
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

        // A new run started from the exported weights: step 0, exactly the file's weights,
        // and it trains on from there.
        let config = TrainConfig { init_weights: Some(exported.clone()), ..tiny_config(5) };
        let mut continued = Trainer::open(&root.join("continued"), &data, config).unwrap();
        assert_eq!(continued.state.step, 0);
        let file = crate::network::checkpoint::load(&exported).unwrap();
        for (key, var) in continued.task().varmap.data().lock().unwrap().iter() {
            let d = (var.as_tensor() - &file.tensors[key]).unwrap().abs().unwrap().max_all().unwrap();
            assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0, "{key}");
        }
        let best = resumed.state.best_val.unwrap();
        let start = continued.validate().unwrap().chamfer_p2;
        assert!((start - best).abs() <= 1e-6 * best, "the exported best ({best}) scores {start} as a start");
        continued.run().unwrap();
        assert_eq!(continued.state.step, 5);
        let wrong = TrainConfig {
            init_weights: Some(exported.clone()),
            model: NmfConfig { hidden: 8, ..tiny_config(1).model },
            ..tiny_config(1)
        };
        let err = Trainer::open(&root.join("wrong-size"), &data, wrong).err().unwrap().to_string();
        assert!(err.contains("sizes"), "{err}");
        std::fs::remove_dir_all(&root).ok();
    }

    /// The midpoint rule trains too (5.9x the samples per CPU second of the autograd RK4 x 2
    /// step, bench/train/RESULTS.md), and a run folder written before `scheme` existed reads
    /// as RK4, the integrator it was trained with.
    #[test]
    fn midpoint_training_lowers_the_loss_and_older_configs_read_as_rk4() {
        let root = std::env::temp_dir().join(format!("meshflow-train-midpoint-{}", std::process::id()));
        std::fs::remove_dir_all(&root).ok();
        let data = root.join("data");
        ellipsoid_data(&data);
        let config = TrainConfig { scheme: Scheme::Midpoint, ..tiny_config(40) };
        let mut trainer = Trainer::open(&root.join("run"), &data, config).unwrap();
        let before = trainer.validate().unwrap();
        trainer.run().unwrap();
        let after = trainer.validate().unwrap();
        assert!(after.chamfer_p2 < 0.7 * before.chamfer_p2, "val Chamfer {} -> {}", before.chamfer_p2, after.chamfer_p2);

        let mut json = serde_json::to_value(tiny_config(1)).unwrap();
        assert_eq!(json["scheme"], "rk4");
        json.as_object_mut().unwrap().remove("scheme");
        let older: TrainConfig = serde_json::from_value(json).unwrap();
        assert_eq!(older.scheme, Scheme::Rk4);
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
