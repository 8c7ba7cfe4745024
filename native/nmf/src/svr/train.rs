//! Training the small SVR network (models/MODEL_CARD.md, "Single-view model"): Chamfer between the predicted points and the
//! shape's points, one random rendered view per sample, Adam with step decay, validation
//! Chamfer on the val renders, CSV logs, checkpoints that a restarted process resumes exactly.
//!
//! Data (`data/render_views.py`): `<data>/renders/<split>.npy` (uint8 (V, 137, 137, 4) RGBA)
//! with `<split>.json` naming the shape and view of each row, and the shapes' points
//! `<data>/points/<id>.npy` (the frame the renders were made in). Only the train split is
//! trained on and the val split validated on; the test renders are never read here.
//!
//! The loop, run folder and resume are the shared [`Training`]; this file is what the SVR
//! network brings to it ([`SingleViewTask`]) and its settings ([`SvrTrainConfig`]).
//!
//! Run directory (as the NMF trainer's): `train_config.json`, `latest` → `ckpt-<step>/`
//! (`weights.safetensors` + `weights.json`, `adam.safetensors`, `state.json`), `best/`,
//! `train_log.csv`, `val_log.csv`. Randomness: the shape order of epoch e is a permutation
//! seeded by (seed, e) and each step's views and point draws by (seed, step), so the step
//! number is the whole RNG state and a resumed run makes the draws an uninterrupted one would.
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use super::config::{EncoderConfig, SvrConfig};
use super::image_encoder::SMALL_FIRST_KERNEL;
use super::model::SvrModel;
use super::INPUT_SIZE;
use crate::error::{NmfError, Result};
use crate::train::chamfer::{batch_tensor, chamfer_distance, chamfer_loss};
use crate::train::dataset::load_points;
use meshflow_mesh::rng::SplitMix64;
use crate::train::run_dir::{self, io_error};
use crate::train::training::{LogPoint, Training, TrainingConfig, TrainingTask};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SvrTrainConfig {
    pub model: SvrConfig,
    /// Images per Adam step.
    pub batch: usize,
    /// Points drawn (with replacement) from the shape's points as the Chamfer target.
    pub target_points: usize,
    pub learning_rate: f64,
    /// StepLR: multiply the rate by `lr_gamma` every `lr_step` steps, down to `lr_min`.
    pub lr_gamma: f64,
    pub lr_step: u64,
    pub lr_min: f64,
    pub max_steps: u64,
    pub log_every: u64,
    pub val_every: u64,
    /// Val renders (spread evenly over the split) the validation Chamfer averages.
    pub val_images: usize,
    pub checkpoint_seconds: f64,
    pub seed: u64,
}

impl SvrTrainConfig {
    /// The settings the shipped `svr-small` is trained with (models/MODEL_CARD.md).
    pub fn cpu_default() -> Self {
        SvrTrainConfig {
            model: SvrConfig::small(),
            batch: 16,
            target_points: 2048,
            learning_rate: 1e-3,
            lr_gamma: 0.7,
            lr_step: 1500,
            lr_min: 1e-5,
            max_steps: 200_000,
            log_every: 20,
            val_every: 250,
            val_images: 96,
            checkpoint_seconds: 180.0,
            seed: 1,
        }
    }

    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        if !matches!(self.model.encoder, EncoderConfig::Small { .. }) {
            return Err(NmfError::Config("only the small SVR encoder is trained here (the ResNet-18 layout is load-only)".into()));
        }
        for (name, v) in [("batch", self.batch), ("target_points", self.target_points), ("val_images", self.val_images)] {
            if v == 0 {
                return Err(NmfError::Config(format!("{name} must be at least 1")));
            }
        }
        let rates = [self.learning_rate, self.lr_gamma, self.lr_min];
        if rates.iter().any(|r| !(r.is_finite() && *r > 0.0)) || self.lr_gamma > 1.0 {
            return Err(NmfError::Config(format!(
                "learning rate {} / gamma {} / minimum {} must be positive (gamma ≤ 1)",
                self.learning_rate, self.lr_gamma, self.lr_min
            )));
        }
        if self.lr_step == 0 || self.log_every == 0 || self.val_every == 0 {
            return Err(NmfError::Config("lr_step, log_every and val_every must be at least 1".into()));
        }
        Ok(())
    }

    pub fn learning_rate_at(&self, step: u64) -> f64 {
        (self.learning_rate * self.lr_gamma.powf((step / self.lr_step) as f64)).max(self.lr_min)
    }
}

impl TrainingConfig for SvrTrainConfig {
    fn max_steps(&self) -> u64 {
        self.max_steps
    }
    fn set_max_steps(&mut self, steps: u64) {
        self.max_steps = steps;
    }
    fn validate(&self) -> Result<()> {
        SvrTrainConfig::validate(self)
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
        SvrTrainConfig::learning_rate_at(self, step)
    }
}

/// Rendered views of one split and the points of their shapes.
pub struct RenderSet {
    /// Shape ids, in first-appearance order of the index.
    pub ids: Vec<String>,
    /// Flat N×3 positions per shape.
    pub points: Vec<Vec<f32>>,
    /// Rows of `pixels` per shape.
    pub views: Vec<Vec<usize>>,
    /// RGBA u8, row-major (V, H, W, 4).
    pixels: Vec<u8>,
}

#[derive(Deserialize)]
struct IndexRow {
    id: String,
    view: usize,
}

fn input_error(path: &Path, message: impl std::fmt::Display) -> NmfError {
    NmfError::Input(format!("{}: {message}", path.display()))
}

impl RenderSet {
    /// `<data>/renders/<split>.{npy,json}` and `<data>/points/<id>.npy` of its shapes.
    pub fn load(data_dir: &Path, split: &str) -> Result<Self> {
        let renders = data_dir.join("renders");
        let index_path = renders.join(format!("{split}.json"));
        let pixels_path = renders.join(format!("{split}.npy"));
        let text = std::fs::read_to_string(&index_path).map_err(|source| NmfError::Io { path: index_path.clone(), source })?;
        let index: Vec<IndexRow> = serde_json::from_str(&text).map_err(|e| input_error(&index_path, e))?;
        if !pixels_path.is_file() {
            return Err(NmfError::Io {
                path: pixels_path,
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file (run `make data`)"),
            });
        }
        let tensor = Tensor::read_npy(&pixels_path).map_err(|e| input_error(&pixels_path, format!("not a readable .npy: {e}")))?;
        let (h, w) = INPUT_SIZE;
        if tensor.dtype() != DType::U8 || tensor.dims() != [index.len(), h, w, 4] {
            return Err(input_error(
                &pixels_path,
                format!("is {:?} {:?}, expected uint8 [{}, {h}, {w}, 4] (one row per {} entry)", tensor.dtype(), tensor.dims(), index.len(), index_path.display()),
            ));
        }
        let pixels = tensor.flatten_all()?.to_vec1::<u8>()?;
        let mut ids: Vec<String> = Vec::new();
        let mut views: Vec<Vec<usize>> = Vec::new();
        let mut position: HashMap<String, usize> = HashMap::new();
        for (row, entry) in index.iter().enumerate() {
            let _ = entry.view;
            let k = *position.entry(entry.id.clone()).or_insert_with(|| {
                ids.push(entry.id.clone());
                views.push(Vec::new());
                ids.len() - 1
            });
            views[k].push(row);
        }
        if ids.is_empty() {
            return Err(input_error(&index_path, "lists no renders"));
        }
        let points = ids
            .iter()
            .map(|id| load_points(&data_dir.join("points").join(format!("{id}.npy"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(RenderSet { ids, points, views, pixels })
    }

    /// A set held in memory (tests): `images[k]` RGBA u8 of `INPUT_SIZE`, one view per shape.
    pub fn from_parts(ids: Vec<String>, points: Vec<Vec<f32>>, images: Vec<Vec<u8>>) -> Result<Self> {
        let (h, w) = INPUT_SIZE;
        if ids.len() != points.len() || ids.len() != images.len() || images.iter().any(|i| i.len() != h * w * 4) {
            return Err(NmfError::Input("render set: ids, points and RGBA images must match one to one".into()));
        }
        let views = (0..ids.len()).map(|k| vec![k]).collect();
        Ok(RenderSet { ids, points, views, pixels: images.concat() })
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Rows `rows` as the network input `[B, 3, H, W]`: RGB over `background` by alpha, in [0, 1]
    /// (what `image_input` makes of the same PNG).
    pub fn images(&self, rows: &[usize], background: [f32; 3]) -> Result<Tensor> {
        let (h, w) = INPUT_SIZE;
        let plane = h * w;
        let mut out = vec![0f32; rows.len() * 3 * plane];
        for (b, &row) in rows.iter().enumerate() {
            let src = &self.pixels[row * plane * 4..(row + 1) * plane * 4];
            for p in 0..plane {
                let a = src[4 * p + 3] as f32 / 255.0;
                for c in 0..3 {
                    out[(b * 3 + c) * plane + p] = src[4 * p + c] as f32 / 255.0 * a + background[c] * (1.0 - a);
                }
            }
        }
        Ok(Tensor::from_vec(out, (rows.len(), 3, h, w), &Device::Cpu)?)
    }

    fn draw(&self, shape: usize, count: usize, rng: &mut SplitMix64) -> Vec<f32> {
        let src = &self.points[shape];
        let n = src.len() / 3;
        let mut out = Vec::with_capacity(count * 3);
        for _ in 0..count {
            let j = rng.below(n) * 3;
            out.extend_from_slice(&src[j..j + 3]);
        }
        out
    }

    fn first(&self, shape: usize, count: usize) -> Vec<f32> {
        let src = &self.points[shape];
        src[..3 * (src.len() / 3).min(count)].to_vec()
    }
}

/// Every tensor of the small network with its shape, keyed like the checkpoint.
pub fn expected_tensors(config: &SvrConfig) -> Result<Vec<(String, Vec<usize>)>> {
    let EncoderConfig::Small { channels, feature } = &config.encoder else {
        return Err(NmfError::Config("expected_tensors: the small encoder only".into()));
    };
    let mut out = Vec::new();
    let mut inputs = 3;
    for (i, &c) in channels.iter().enumerate() {
        let k = if i == 0 { SMALL_FIRST_KERNEL } else { 3 };
        out.push((format!("encoder.conv{}.weight", i + 1), vec![c, inputs, k, k]));
        out.push((format!("encoder.conv{}.bias", i + 1), vec![c]));
        inputs = c;
    }
    out.push(("encoder.fc.weight".into(), vec![*feature, inputs]));
    out.push(("encoder.fc.bias".into(), vec![*feature]));
    let widths = [*feature, config.decoder_hidden[0], config.decoder_hidden[1], config.points * 3];
    for (layer, pair) in [0, 2, 4].iter().zip(widths.windows(2)) {
        out.push((format!("decoder.{layer}.weight"), vec![pair[1], pair[0]]));
        out.push((format!("decoder.{layer}.bias"), vec![pair[1]]));
    }
    Ok(out)
}

/// He-uniform weights (±√(6/fan_in)) for the ReLU layers, torch's default (±1/√fan_in) for
/// the last decoder layer (no ReLU after it); biases 0.
pub fn initial_varmap(config: &SvrConfig, rng: &mut SplitMix64) -> Result<VarMap> {
    let varmap = VarMap::new();
    {
        let mut data = varmap.data().lock().expect("varmap lock");
        for (key, shape) in expected_tensors(config)? {
            let count: usize = shape.iter().product();
            let values: Vec<f32> = if key.ends_with(".bias") {
                vec![0.0; count]
            } else {
                let fan_in: usize = shape[1..].iter().product();
                let bound = if key == "decoder.4.weight" { 1.0 / (fan_in as f32).sqrt() } else { (6.0 / fan_in as f32).sqrt() };
                (0..count).map(|_| rng.symmetric(bound)).collect()
            };
            data.insert(key, Var::from_tensor(&Tensor::from_vec(values, shape.as_slice(), &Device::Cpu)?)?);
        }
    }
    Ok(varmap)
}

/// Save named tensors as this project's SVR weights: safetensors + the JSON config beside it.
pub fn save_weights(path: &Path, config: &SvrConfig, tensors: &HashMap<String, Tensor>, dtype: DType) -> Result<()> {
    let converted = tensors
        .iter()
        .map(|(k, t)| Ok((k.clone(), t.to_dtype(dtype)?)))
        .collect::<Result<HashMap<_, _>>>()?;
    candle_core::safetensors::save(&converted, path)
        .map_err(|e| NmfError::Checkpoint { path: path.to_path_buf(), message: format!("cannot write: {e}") })?;
    let json = crate::network::checkpoint::config_path(path);
    std::fs::write(&json, config.to_json() + "\n").map_err(|e| io_error(&json, e))
}

/// What the single-view network brings to the training loop ([`Training`]): the network and
/// its variables, the train renders and the fixed validation renders.
pub struct SingleViewTask {
    varmap: VarMap,
    model: SvrModel,
    train: RenderSet,
    val: RenderSet,
    /// (shape, render row) pairs of the fixed validation subset.
    val_rows: Vec<(usize, usize)>,
}

/// The SVR trainer: the shared loop over [`SingleViewTask`].
pub type SvrTrainer = Training<SingleViewTask>;

impl SvrTrainer {
    /// Open `run_dir`: resume from its latest checkpoint when there is one (its saved settings
    /// win, except `max_steps`), else start fresh with `config`.
    pub fn open(run_dir: &Path, data_dir: &Path, config: SvrTrainConfig) -> Result<Self> {
        let config = Self::open_config(run_dir, config)?;
        let train = RenderSet::load(data_dir, "train")?;
        let val = RenderSet::load(data_dir, "val")?;
        let task = SingleViewTask::new(&config, train, val)?;
        Self::open_with(run_dir, config, task)
    }

    /// A trainer over given sets; `run_dir` None writes nothing.
    pub fn new(config: SvrTrainConfig, train: RenderSet, val: RenderSet, run_dir: Option<PathBuf>) -> Result<Self> {
        config.validate()?;
        let task = SingleViewTask::new(&config, train, val)?;
        Training::start(config, task, run_dir)
    }

    pub fn model(&self) -> &SvrModel {
        &self.task().model
    }
}

impl SingleViewTask {
    /// The initial weights (seeded by `config.seed`) and the validation subset:
    /// `config.val_images` shapes spread evenly over `val`, each by its first view.
    fn new(config: &SvrTrainConfig, train: RenderSet, val: RenderSet) -> Result<Self> {
        if train.is_empty() || val.is_empty() {
            return Err(NmfError::Input("SVR training needs train and val renders".into()));
        }
        let mut rng = SplitMix64::new(config.seed);
        let varmap = initial_varmap(&config.model, &mut rng)?;
        let model = SvrModel::new(&config.model, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))?;
        let count = config.val_images.min(val.len());
        let val_rows = (0..count).map(|i| i * val.len() / count).map(|s| (s, val.views[s][0])).collect();
        Ok(SingleViewTask { varmap, model, train, val, val_rows })
    }

    fn tensors(&self) -> HashMap<String, Tensor> {
        self.varmap.data().lock().expect("varmap lock").iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect()
    }
}

impl TrainingTask for SingleViewTask {
    type Config = SvrTrainConfig;
    type Losses = f64;
    type Validation = f64;
    const COMMAND: &'static str = "train-svr";
    const EPOCH_SALT: u64 = 0x5F20_0000;
    const STEP_SALT: u64 = 0x5B12_0000_0000;
    const LOSS_COLUMNS: &'static str = "loss";
    const VAL_LOG_HEADER: &'static str = "step,epoch,val_chamfer,train_seconds";

    fn varmap_mut(&mut self) -> &mut VarMap {
        &mut self.varmap
    }

    fn trained(&self) -> Vec<(String, Var)> {
        self.varmap.data().lock().expect("varmap lock").iter().map(|(k, v)| (k.clone(), v.clone())).collect()
    }

    fn train_len(&self) -> usize {
        self.train.len()
    }

    /// The Chamfer loss of one random view of each shape against points drawn from it.
    fn step(&mut self, config: &SvrTrainConfig, shapes: &[usize], rng: &mut SplitMix64) -> Result<(f64, Option<GradStore>)> {
        let rows: Vec<usize> = shapes.iter().map(|&s| self.train.views[s][rng.below(self.train.views[s].len())]).collect();
        let clouds: Vec<Vec<f32>> = shapes.iter().map(|&s| self.train.draw(s, config.target_points, rng)).collect();
        let images = self.train.images(&rows, config.model.background)?;
        let target = batch_tensor(&clouds, &Device::Cpu)?;
        let predicted = self.model.forward(&images)?;
        let loss = chamfer_loss(&predicted, &target)?;
        let value = loss.to_scalar::<f32>()? as f64;
        let grads = if value.is_finite() { Some(loss.backward()?) } else { None };
        Ok((value, grads))
    }

    /// Mean Chamfer (×1, squared L2, both directions) over the fixed val renders, against
    /// each shape's first `target_points` points.
    fn validate(&self, config: &SvrTrainConfig) -> Result<f64> {
        let mut sum = 0.0;
        for chunk in self.val_rows.chunks(32) {
            let rows: Vec<usize> = chunk.iter().map(|&(_, r)| r).collect();
            let predicted = self.model.forward(&self.val.images(&rows, config.model.background)?)?;
            for (k, &(shape, _)) in chunk.iter().enumerate() {
                let p = predicted.get(k)?.flatten_all()?.to_vec1::<f32>()?;
                sum += chamfer_distance(&p, &self.val.first(shape, config.target_points));
            }
        }
        Ok(sum / self.val_rows.len() as f64)
    }

    /// f32 safetensors + JSON config.
    fn save_weights(&self, config: &SvrTrainConfig, path: &Path) -> Result<()> {
        save_weights(path, &config.model, &self.tensors(), DType::F32)
    }

    fn loss_terms(loss: &f64) -> Vec<f64> {
        vec![*loss]
    }

    fn describe_losses(mean: &[f64]) -> String {
        format!("loss {:.3}e-3", mean[0] * 1e3)
    }

    fn score(chamfer: &f64) -> f64 {
        *chamfer
    }

    fn val_log_row(chamfer: &f64, at: LogPoint) -> String {
        format!("{},{:.4},{:.6e},{:.1}", at.step, at.epoch, chamfer, at.train_seconds)
    }

    fn describe_validation(chamfer: &f64) -> String {
        format!("{:.3}e-3", chamfer * 1e3)
    }

    fn describe(&self, config: &SvrTrainConfig) -> String {
        format!(
            "{} train shapes ({} views), {} val images, batch {}",
            self.train.len(),
            self.train.views.iter().map(Vec::len).sum::<usize>(),
            self.val_rows.len(),
            config.batch
        )
    }
}

/// Copy a run's best weights (else its latest checkpoint) to `output` (+ `.json`), as float16
/// when `half` (halves the file); loaded through [`SvrModel::load`] first so only a usable
/// file ships.
pub fn export(run_dir: &Path, output: &Path, half: bool) -> Result<PathBuf> {
    let dtype = if half { DType::F16 } else { DType::F32 };
    let source = run_dir::exported_weights(run_dir)?;
    let model = SvrModel::load(&source)?;
    let (tensors, _) = crate::network::checkpoint::read_tensors(&source)?;
    save_weights(output, model.config(), &tensors, dtype)?;
    SvrModel::load(output)?;
    Ok(source)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::svr::config::Preprocessing;

    fn tiny_config() -> SvrTrainConfig {
        SvrTrainConfig {
            model: SvrConfig {
                encoder: EncoderConfig::Small { channels: vec![4, 8], feature: 16 },
                decoder_hidden: [32, 32],
                points: 64,
                preprocessing: Preprocessing::Plain,
                background: [1.0, 1.0, 1.0],
            },
            batch: 2,
            target_points: 128,
            learning_rate: 3e-3,
            lr_gamma: 0.5,
            lr_step: 3,
            lr_min: 1e-5,
            max_steps: 4,
            log_every: 2,
            val_every: 2,
            val_images: 2,
            checkpoint_seconds: 1e9,
            seed: 3,
        }
    }

    /// Two shapes that look different: a dark disc on the left with a flat ring of points,
    /// a light square on the right with a tall line of points.
    fn two_shapes() -> (Vec<String>, Vec<Vec<f32>>, Vec<Vec<u8>>) {
        let (h, w) = INPUT_SIZE;
        let mut rng = SplitMix64::new(11);
        let mut images = Vec::new();
        for k in 0..2 {
            let mut rgba = vec![0u8; h * w * 4];
            for y in 0..h {
                for x in 0..w {
                    let inside = if k == 0 {
                        (x as f32 - 40.0).powi(2) + (y as f32 - 68.0).powi(2) < 900.0
                    } else {
                        (80..120).contains(&x) && (50..90).contains(&y)
                    };
                    if inside {
                        let v = if k == 0 { 60 } else { 200 };
                        rgba[(y * w + x) * 4..(y * w + x) * 4 + 4].copy_from_slice(&[v, v, v, 255]);
                    }
                }
            }
            images.push(rgba);
        }
        let ring: Vec<f32> = (0..500)
            .flat_map(|_| {
                let a = rng.next_f32() * std::f32::consts::TAU;
                [0.8 * a.cos(), 0.0, 0.8 * a.sin()]
            })
            .collect();
        let line: Vec<f32> = (0..500).flat_map(|_| [0.0, rng.symmetric(0.9), 0.05]).collect();
        (vec!["ring".into(), "line".into()], vec![ring, line], images)
    }

    fn sets() -> (RenderSet, RenderSet) {
        let (ids, points, images) = two_shapes();
        let train = RenderSet::from_parts(ids.clone(), points.clone(), images.clone()).unwrap();
        let val = RenderSet::from_parts(ids, points, images).unwrap();
        (train, val)
    }

    #[test]
    fn small_network_predicts_centred_points_of_the_configured_count() {
        let config = tiny_config();
        let varmap = initial_varmap(&config.model, &mut SplitMix64::new(1)).unwrap();
        let model = SvrModel::new(&config.model, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        let (train, _) = sets();
        let images = train.images(&[0, 1], [1.0, 1.0, 1.0]).unwrap();
        assert_eq!(images.dims(), &[2, 3, 137, 137]);
        let out = model.forward(&images).unwrap();
        assert_eq!(out.dims(), &[2, 64, 3]);
        let mean = out.mean(1).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(mean < 1e-5, "cloud mean {mean}");
        assert_eq!(model.predict_points(&images.narrow(0, 0, 1).unwrap()).unwrap().len(), 64);
        // A wrong image size is named, not a panic.
        let wrong = Tensor::zeros((1, 3, 64, 64), DType::F32, &Device::Cpu).unwrap();
        let err = model.predict_points(&wrong).unwrap_err().to_string();
        assert!(err.contains("[1, 3, 137, 137]"), "{err}");
    }

    #[test]
    fn training_lowers_the_loss_on_two_samples() {
        let (train, val) = sets();
        let mut trainer = SvrTrainer::new(SvrTrainConfig { lr_step: 1000, ..tiny_config() }, train, val, None).unwrap();
        let before = trainer.validate().unwrap();
        for _ in 0..40 {
            trainer.step().unwrap();
        }
        let after = trainer.validate().unwrap();
        assert!(after < 0.5 * before, "val Chamfer {before} -> {after}");
    }

    fn write_data(dir: &Path) {
        let (ids, points, images) = two_shapes();
        let renders = dir.join("renders");
        std::fs::create_dir_all(&renders).unwrap();
        std::fs::create_dir_all(dir.join("points")).unwrap();
        for split in ["train", "val"] {
            let t = Tensor::from_vec(images.concat(), (2, 137, 137, 4), &Device::Cpu).unwrap();
            t.write_npy(renders.join(format!("{split}.npy"))).unwrap();
            let index: Vec<serde_json::Value> = ids.iter().map(|id| serde_json::json!({"id": id, "view": 0})).collect();
            std::fs::write(renders.join(format!("{split}.json")), serde_json::to_string(&index).unwrap()).unwrap();
        }
        for (id, p) in ids.iter().zip(&points) {
            let t = Tensor::from_vec(p.clone(), (p.len() / 3, 3), &Device::Cpu).unwrap();
            t.write_npy(dir.join("points").join(format!("{id}.npy"))).unwrap();
        }
    }

    fn weights(trainer: &SvrTrainer) -> Vec<f32> {
        let mut keys: Vec<(String, Tensor)> = trainer.task().tensors().into_iter().collect();
        keys.sort_by(|a, b| a.0.cmp(&b.0));
        keys.iter().flat_map(|(_, t)| t.flatten_all().unwrap().to_vec1::<f32>().unwrap()).collect()
    }

    #[test]
    fn resuming_equals_an_uninterrupted_run_and_export_round_trips() {
        let root = std::env::temp_dir().join(format!("meshflow-svr-train-{}", std::process::id()));
        let data = root.join("data");
        write_data(&data);
        let straight = {
            let mut t = SvrTrainer::open(&root.join("straight"), &data, tiny_config()).unwrap();
            t.run().unwrap();
            weights(&t)
        };
        let run = root.join("resumed");
        {
            let mut t = SvrTrainer::open(&run, &data, SvrTrainConfig { max_steps: 2, ..tiny_config() }).unwrap();
            t.run().unwrap();
        }
        let mut t = SvrTrainer::open(&run, &data, tiny_config()).unwrap();
        assert_eq!(t.state.step, 2);
        t.run().unwrap();
        assert_eq!(weights(&t), straight, "resumed weights differ from the uninterrupted run");

        // Export (f32 and f16) loads back through SvrModel::load and predicts the same points.
        let (train, _) = sets();
        let image = train.images(&[0], [1.0, 1.0, 1.0]).unwrap();
        let best = SvrModel::load(&run.join("best/weights.safetensors")).unwrap().predict_points(&image).unwrap();
        for half in [false, true] {
            let out = root.join(format!("svr-{half}.safetensors"));
            export(&run, &out, half).unwrap();
            let loaded = SvrModel::load(&out).unwrap();
            assert_eq!(loaded.config(), &tiny_config().model);
            let points = loaded.predict_points(&image).unwrap();
            let err = points.iter().zip(&best).map(|(a, b)| (*a - *b).abs().max_element()).fold(0.0, f32::max);
            assert!(err < if half { 1e-2 } else { 1e-6 }, "half {half}: {err}");
        }
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn bad_checkpoints_are_named() {
        let root = std::env::temp_dir().join(format!("meshflow-svr-bad-{}", std::process::id()));
        std::fs::create_dir_all(&root).unwrap();
        let config = tiny_config().model;
        let varmap = initial_varmap(&config, &mut SplitMix64::new(1)).unwrap();
        let mut tensors: HashMap<String, Tensor> =
            varmap.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect();
        // A missing tensor names its key.
        tensors.remove("decoder.2.weight");
        let path = root.join("missing.safetensors");
        save_weights(&path, &config, &tensors, DType::F32).unwrap();
        let err = SvrModel::load(&path).unwrap_err().to_string();
        assert!(err.contains("decoder.2.weight") && err.contains("missing.safetensors"), "{err}");
        // A wrong shape names its key.
        tensors.insert("decoder.2.weight".into(), Tensor::zeros((5, 5), DType::F32, &Device::Cpu).unwrap());
        let path = root.join("shape.safetensors");
        save_weights(&path, &config, &tensors, DType::F32).unwrap();
        let err = SvrModel::load(&path).unwrap_err().to_string();
        assert!(err.contains("decoder.2.weight"), "{err}");
        // Weights without their JSON and not in the authors' layout.
        std::fs::remove_file(root.join("shape.json")).unwrap();
        let err = SvrModel::load(&path).unwrap_err().to_string();
        assert!(err.contains("not an SVR checkpoint"), "{err}");
        // A broken JSON config and a file that is no checkpoint at all.
        std::fs::write(root.join("missing.json"), "{\"encoder\": 3}").unwrap();
        let err = SvrModel::load(&root.join("missing.safetensors")).unwrap_err().to_string();
        assert!(err.contains("missing.json"), "{err}");
        std::fs::write(root.join("junk.safetensors"), b"hello, not weights").unwrap();
        let err = SvrModel::load(&root.join("junk.safetensors")).unwrap_err().to_string();
        assert!(err.contains("junk.safetensors"), "{err}");
        let err = SvrModel::load(&root.join("absent.safetensors")).unwrap_err().to_string();
        assert!(err.contains("absent.safetensors"), "{err}");
        std::fs::remove_dir_all(&root).ok();
    }
}
