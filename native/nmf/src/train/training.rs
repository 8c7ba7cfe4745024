//! The one training loop, shared by the point-cloud NMF trainer ([`crate::train::Trainer`])
//! and the single-view trainer ([`crate::svr::train::SvrTrainer`]): open or resume a run
//! folder ([`crate::train::run_dir`]), take Adam steps on seeded batches, log, validate,
//! keep the best weights, checkpoint on a timer and at the end.
//!
//! A model brings only what differs ([`TrainingTask`]): its settings, its weights and how
//! they are written, one step's losses and gradients, its validation and how the logs show
//! them. Everything a resumed run must reproduce lives here once:
//! - step `s`'s batch is the seeded epoch order's ([`EpochOrder`], salted per task), and its
//!   draws come from `SplitMix64(seed ^ STEP_SALT ^ s·φ)`, so the step number is the whole
//!   RNG state;
//! - the learning rate of step `s` is the config's step decay at `s`;
//! - a step whose loss or gradient is not finite is skipped (counted, Adam untouched).
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::backprop::GradStore;
use candle_core::Var;
use candle_nn::VarMap;
use meshflow_mesh::rng::SplitMix64;
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::Result;
use crate::train::adam::Adam;
use crate::train::run_dir::{self, EpochOrder};
pub use crate::train::run_dir::TrainState;

/// A trainer's settings as the loop and the run folder need them.
pub trait TrainingConfig: Clone + PartialEq + Serialize + DeserializeOwned {
    fn max_steps(&self) -> u64;
    fn set_max_steps(&mut self, steps: u64);
    /// Named errors for settings that cannot train.
    fn validate(&self) -> Result<()>;
    /// Items (shapes or images) per Adam step.
    fn batch(&self) -> usize;
    fn seed(&self) -> u64;
    fn log_every(&self) -> u64;
    fn val_every(&self) -> u64;
    fn checkpoint_seconds(&self) -> f64;
    /// The learning rate of `step`.
    fn learning_rate_at(&self, step: u64) -> f64;
}

/// Where a log row is taken.
#[derive(Clone, Copy, Debug)]
pub struct LogPoint {
    pub step: u64,
    pub epoch: f64,
    pub train_seconds: f64,
}

/// What one model brings to the loop.
pub trait TrainingTask {
    type Config: TrainingConfig;
    /// One step's losses, as [`Training::step`] returns them.
    type Losses: Copy;
    /// One validation's result, as [`Training::validate`] returns it.
    type Validation: Copy;
    /// The CLI subcommand that runs it, for messages.
    const COMMAND: &'static str;
    /// Salts of the epoch order and of each step's draws (distinct per task, fixed for the
    /// life of saved runs: changing one changes every seeded result).
    const EPOCH_SALT: u64;
    const STEP_SALT: u64;
    /// `train_log.csv`'s loss columns, one per [`TrainingTask::loss_terms`] value.
    const LOSS_COLUMNS: &'static str;
    /// `val_log.csv`'s header, matching [`TrainingTask::val_log_row`].
    const VAL_LOG_HEADER: &'static str;

    /// The variables the weights live in (what a checkpoint resumes into).
    fn varmap_mut(&mut self) -> &mut VarMap;
    /// The variables Adam optimises.
    fn trained(&self) -> Vec<(String, Var)>;
    /// Training items the epoch order permutes.
    fn train_len(&self) -> usize;
    /// The losses of one step on the training items `items`, its draws from `rng`, and the
    /// gradient of every trained variable; `None` for the gradient when the loss or the
    /// gradient is not finite (the step is then skipped).
    fn step(
        &mut self,
        config: &Self::Config,
        items: &[usize],
        rng: &mut SplitMix64,
    ) -> Result<(Self::Losses, Option<GradStore>)>;
    /// The validation score on the task's fixed validation subset.
    fn validate(&self, config: &Self::Config) -> Result<Self::Validation>;
    /// Writes the weights (a file the model's loader reads) to `path`.
    fn save_weights(&self, config: &Self::Config, path: &Path) -> Result<()>;
    /// The values the loss columns log, the total first.
    fn loss_terms(losses: &Self::Losses) -> Vec<f64>;
    /// The loss terms (window means) as the progress line shows them.
    fn describe_losses(mean: &[f64]) -> String;
    /// The number the best weights are chosen by (lower is better).
    fn score(validation: &Self::Validation) -> f64;
    fn val_log_row(validation: &Self::Validation, at: LogPoint) -> String;
    fn describe_validation(validation: &Self::Validation) -> String;
    /// The run's size, for the opening line.
    fn describe(&self, config: &Self::Config) -> String;
}

/// A training run of one task: its settings, where it stands, its optimiser, and the run
/// folder it writes (none for an in-memory run).
pub struct Training<T: TrainingTask> {
    pub config: T::Config,
    pub state: TrainState,
    run_dir: Option<PathBuf>,
    task: T,
    adam: Adam,
    epoch_order: EpochOrder,
}

impl<T: TrainingTask> Training<T> {
    /// A fresh run of `task` (already built from `config`); `run_dir` None writes nothing.
    pub(crate) fn start(config: T::Config, task: T, run_dir: Option<PathBuf>) -> Result<Self> {
        let adam = Adam::new(task.trained())?;
        Ok(Training { config, state: TrainState::default(), run_dir, task, adam, epoch_order: EpochOrder::new(T::EPOCH_SALT) })
    }

    /// The settings of the run in `run_dir` (its saved ones when it has some, with `config`'s
    /// `max_steps`; else `config`), validated and saved there.
    pub(crate) fn open_config(run_dir: &Path, config: T::Config) -> Result<T::Config> {
        run_dir::open_config(run_dir, config, T::COMMAND)
    }

    /// A run in `run_dir` of `task` built from [`Training::open_config`]'s settings: resumed
    /// from its latest checkpoint when there is one.
    pub(crate) fn open_with(run_dir: &Path, config: T::Config, task: T) -> Result<Self> {
        let mut training = Self::start(config, task, Some(run_dir.to_path_buf()))?;
        if run_dir::has_checkpoint(run_dir) {
            let state = run_dir::resume(run_dir, training.task.varmap_mut(), &mut training.adam, T::COMMAND)?;
            training.state = state;
        }
        Ok(training)
    }

    pub(crate) fn task(&self) -> &T {
        &self.task
    }

    pub fn train_shapes(&self) -> usize {
        self.task.train_len()
    }

    /// Write the weights to `path` (the task's format).
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        self.task.save_weights(&self.config, path)
    }

    /// A complete checkpoint in a new folder, then `latest` is pointed at it.
    pub fn checkpoint(&self) -> Result<()> {
        run_dir::checkpoint(self.run_dir.as_deref(), &self.state, &self.adam, |path| self.save_weights(path))
    }

    pub fn epoch(&self) -> f64 {
        (self.state.step * self.config.batch() as u64) as f64 / self.task.train_len() as f64
    }

    /// One Adam step on the next batch.
    pub fn step(&mut self) -> Result<T::Losses> {
        let step = self.state.step;
        let seed = self.config.seed();
        let items = self.epoch_order.batch(seed, step, self.config.batch(), self.task.train_len());
        let mut rng = SplitMix64::new(seed ^ T::STEP_SALT ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let (losses, grads) = self.task.step(&self.config, &items, &mut rng)?;
        match grads {
            Some(mut grads) => {
                // candle leaves a variable's gradient attached to the forward graph (only inner
                // nodes' gradients are detached), and Adam's moments are built from it, so each
                // step's whole graph would stay alive through the moment chain.
                for (_, var) in self.adam.params() {
                    if let Some(g) = grads.remove(var.as_tensor()) {
                        grads.insert(var.as_tensor(), g.detach());
                    }
                }
                self.adam.step(&grads, self.config.learning_rate_at(step))?;
            }
            None => self.state.skipped_steps += 1,
        }
        self.state.step += 1;
        Ok(losses)
    }

    /// The task's validation of the current weights.
    pub fn validate(&self) -> Result<T::Validation> {
        self.task.validate(&self.config)
    }

    fn append(&self, file: &str, header: &str, row: String) -> Result<()> {
        run_dir::append_csv(self.run_dir.as_deref(), file, header, row)
    }

    fn at(&self) -> LogPoint {
        LogPoint { step: self.state.step, epoch: self.epoch(), train_seconds: self.state.train_seconds }
    }

    /// Validates, logs the row, and keeps the weights in `best/` when they score best so far.
    fn run_validation(&mut self) -> Result<T::Validation> {
        let v = self.validate()?;
        self.append("val_log.csv", T::VAL_LOG_HEADER, T::val_log_row(&v, self.at()))?;
        let score = T::score(&v);
        if self.state.best_val.is_none_or(|b| score < b) {
            self.state.best_val = Some(score);
            self.state.best_step = Some(self.state.step);
            run_dir::save_best(self.run_dir.as_deref(), &self.state, |path| self.save_weights(path))?;
        }
        eprintln!(
            "meshflow {}: step {} val Chamfer {} (best {:.3}e-3 at step {})",
            T::COMMAND,
            self.state.step,
            T::describe_validation(&v),
            self.state.best_val.unwrap_or(f64::NAN) * 1e3,
            self.state.best_step.unwrap_or(0)
        );
        Ok(v)
    }

    /// Train until `max_steps`, logging, validating and checkpointing on the way.
    pub fn run(&mut self) -> Result<()> {
        eprintln!(
            "meshflow {}: {}, step {} of {}",
            T::COMMAND,
            self.task.describe(&self.config),
            self.state.step,
            self.config.max_steps()
        );
        if self.state.step == 0 && self.state.best_val.is_none() {
            self.run_validation()?;
        }
        let mut last_checkpoint = Instant::now();
        let mut window_start = Instant::now();
        let mut window_steps = 0usize;
        let mut sums: Vec<f64> = Vec::new();
        while self.state.step < self.config.max_steps() {
            let t = Instant::now();
            let losses = self.step()?;
            self.state.train_seconds += t.elapsed().as_secs_f64();
            window_steps += 1;
            let terms = T::loss_terms(&losses);
            sums.resize(terms.len(), 0.0);
            for (s, v) in sums.iter_mut().zip(terms) {
                *s += v;
            }
            if self.state.step % self.config.log_every() == 0 {
                let rate = (window_steps * self.config.batch()) as f64 / window_start.elapsed().as_secs_f64();
                let mean: Vec<f64> = sums.iter().map(|s| s / window_steps as f64).collect();
                let lr = self.config.learning_rate_at(self.state.step - 1);
                let at = self.at();
                let losses: Vec<String> = mean.iter().map(|m| format!("{m:.6e}")).collect();
                self.append(
                    "train_log.csv",
                    &format!("step,epoch,lr,{},samples_per_s,train_seconds", T::LOSS_COLUMNS),
                    format!("{},{:.4},{:.3e},{},{:.3},{:.1}", at.step, at.epoch, lr, losses.join(","), rate, at.train_seconds),
                )?;
                eprintln!(
                    "meshflow {}: step {} epoch {:.2} lr {:.2e} {} {:.2} samples/s",
                    T::COMMAND,
                    at.step,
                    at.epoch,
                    lr,
                    T::describe_losses(&mean),
                    rate
                );
                window_start = Instant::now();
                window_steps = 0;
                sums.clear();
            }
            if self.state.step % self.config.val_every() == 0 {
                self.run_validation()?;
            }
            if last_checkpoint.elapsed().as_secs_f64() >= self.config.checkpoint_seconds() {
                self.checkpoint()?;
                last_checkpoint = Instant::now();
            }
        }
        self.checkpoint()
    }
}
