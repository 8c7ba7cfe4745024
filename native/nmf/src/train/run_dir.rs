//! A training run's folder, shared by the point-cloud and the single-view trainers:
//! `train_config.json` (the settings, fixed for the life of the run), `ckpt-<step>/` folders
//! with `latest` naming the newest complete one (`weights.safetensors` + `.json`,
//! `adam.safetensors`, `state.json`), `best/` for the lowest validation score, the CSV logs,
//! and the seeded epoch order that makes a resumed run draw exactly the batches an
//! uninterrupted one would. The loop that writes it is [`crate::train::training`].
use std::io::Write;
use std::path::{Path, PathBuf};

use candle_nn::VarMap;
use meshflow_mesh::rng::SplitMix64;
use serde::{Deserialize, Serialize};

use crate::error::{NmfError, Result};
use crate::train::adam::Adam;
use crate::train::training::TrainingConfig;

/// Where a run stands; saved as `state.json` in every checkpoint.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct TrainState {
    /// Adam steps taken.
    pub step: u64,
    /// Seconds spent training, summed over every process that ran or resumed this run.
    pub train_seconds: f64,
    pub best_val: Option<f64>,
    pub best_step: Option<u64>,
    /// Steps skipped because the loss was not finite.
    pub skipped_steps: u64,
}

/// The settings of the run in `run_dir` (created if missing): its saved `train_config.json`
/// when there is one (said on stderr when it differs from `config`), with `config`'s
/// `max_steps`, so a run can be extended; else `config`. Validated, then saved.
pub(crate) fn open_config<C: TrainingConfig>(run_dir: &Path, config: C, command: &str) -> Result<C> {
    std::fs::create_dir_all(run_dir).map_err(|e| io_error(run_dir, e))?;
    let config_file = run_dir.join("train_config.json");
    let config = if config_file.is_file() {
        let mut saved: C = read_json(&config_file)?;
        let mut asked = config.clone();
        asked.set_max_steps(saved.max_steps());
        if saved != asked {
            eprintln!("meshflow {command}: {} has its own settings; using them", config_file.display());
        }
        saved.set_max_steps(config.max_steps());
        saved
    } else {
        config
    };
    config.validate()?;
    write_json(&config_file, &config)?;
    Ok(config)
}

/// Whether `run_dir` has a checkpoint to resume from.
pub(crate) fn has_checkpoint(run_dir: &Path) -> bool {
    run_dir.join("latest").is_file()
}

/// The checkpoint folder `latest` names.
fn latest_checkpoint(run_dir: &Path) -> Result<PathBuf> {
    let latest = run_dir.join("latest");
    let name = std::fs::read_to_string(&latest).map_err(|source| NmfError::Io { path: latest.clone(), source })?;
    Ok(run_dir.join(name.trim()))
}

/// Loads the latest checkpoint of `run_dir` into `varmap` and `adam`; returns its state.
pub(crate) fn resume(run_dir: &Path, varmap: &mut VarMap, adam: &mut Adam, command: &str) -> Result<TrainState> {
    let ckpt = latest_checkpoint(run_dir)?;
    let state: TrainState = read_json(&ckpt.join("state.json"))?;
    let weights = ckpt.join("weights.safetensors");
    varmap
        .load(&weights)
        .map_err(|e| NmfError::Checkpoint { path: weights.clone(), message: format!("cannot resume from it: {e}") })?;
    adam.load(&ckpt.join("adam.safetensors"), state.step)?;
    eprintln!("meshflow {command}: resumed from {} at step {}", ckpt.display(), state.step);
    Ok(state)
}

/// A complete checkpoint of the run (nothing without a run folder): the weights
/// `save_weights` writes, Adam's moments and `state`, published by [`publish_checkpoint`].
pub(crate) fn checkpoint(
    run_dir: Option<&Path>,
    state: &TrainState,
    adam: &Adam,
    save_weights: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    let Some(run_dir) = run_dir else { return Ok(()) };
    publish_checkpoint(run_dir, state.step, |dir| {
        save_weights(&dir.join("weights.safetensors"))?;
        adam.save(&dir.join("adam.safetensors"))?;
        write_json(&dir.join("state.json"), state)
    })
}

/// Replaces `best/` with the weights `save_weights` writes and `state` (nothing without a
/// run folder).
pub(crate) fn save_best(run_dir: Option<&Path>, state: &TrainState, save_weights: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let Some(run_dir) = run_dir else { return Ok(()) };
    publish_best(run_dir, |dir| {
        save_weights(&dir.join("weights.safetensors"))?;
        write_json(&dir.join("state.json"), state)
    })
}

/// Appends `row` to the CSV log `file` of the run, writing `header` first into a new file
/// (nothing without a run folder).
pub(crate) fn append_csv(run_dir: Option<&Path>, file: &str, header: &str, row: String) -> Result<()> {
    let Some(run_dir) = run_dir else { return Ok(()) };
    let path = run_dir.join(file);
    let new = !path.is_file();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&path).map_err(|e| io_error(&path, e))?;
    if new {
        writeln!(f, "{header}").map_err(|e| io_error(&path, e))?;
    }
    writeln!(f, "{row}").map_err(|e| io_error(&path, e))
}

/// The weights a run exports: `best/`'s, else (no validation yet) the latest checkpoint's.
pub(crate) fn exported_weights(run_dir: &Path) -> Result<PathBuf> {
    let best = run_dir.join("best").join("weights.safetensors");
    if best.is_file() {
        return Ok(best);
    }
    Ok(latest_checkpoint(run_dir)?.join("weights.safetensors"))
}

pub(crate) fn io_error(path: &Path, source: std::io::Error) -> NmfError {
    NmfError::Write { path: path.to_path_buf(), source }
}

pub(crate) fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|source| NmfError::Io { path: path.to_path_buf(), source })?;
    serde_json::from_str(&text).map_err(|e| NmfError::Input(format!("{}: {e}", path.display())))
}

pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).expect("serialisable") + "\n";
    std::fs::write(path, text).map_err(|e| io_error(path, e))
}

/// Writes a complete checkpoint into a new `ckpt-<step>` folder (`write` fills it), then
/// points `latest` at it with an atomic rename and removes the one it replaced: an
/// interruption at any moment leaves `latest` naming a complete checkpoint.
pub(crate) fn publish_checkpoint(run_dir: &Path, step: u64, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = format!("ckpt-{step:08}");
    let dir = run_dir.join(&name);
    std::fs::create_dir_all(&dir).map_err(|e| io_error(&dir, e))?;
    write(&dir)?;
    let latest = run_dir.join("latest");
    let previous = std::fs::read_to_string(&latest).ok();
    let tmp = run_dir.join("latest.tmp");
    std::fs::write(&tmp, format!("{name}\n")).map_err(|e| io_error(&tmp, e))?;
    std::fs::rename(&tmp, &latest).map_err(|e| io_error(&latest, e))?;
    if let Some(prev) = previous.map(|p| p.trim().to_string()).filter(|p| *p != name && p.starts_with("ckpt-")) {
        std::fs::remove_dir_all(run_dir.join(prev)).ok();
    }
    Ok(())
}

/// Replaces `best/` with a folder that `write` fills (written beside it first, then renamed).
pub(crate) fn publish_best(run_dir: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = run_dir.join("best.tmp");
    std::fs::create_dir_all(&tmp).map_err(|e| io_error(&tmp, e))?;
    write(&tmp)?;
    let best = run_dir.join("best");
    std::fs::remove_dir_all(&best).ok();
    std::fs::rename(&tmp, &best).map_err(|e| io_error(&best, e))
}

/// Each epoch visits the training items in a permutation seeded by (seed, salt, epoch), so
/// the items of any step follow from the step alone. Caches the current epoch's order.
pub(crate) struct EpochOrder {
    salt: u64,
    current: Option<(u64, Vec<usize>)>,
}

impl EpochOrder {
    pub(crate) fn new(salt: u64) -> Self {
        EpochOrder { salt, current: None }
    }

    /// The `batch` item indices (of `items`) of training step `step`.
    pub(crate) fn batch(&mut self, seed: u64, step: u64, batch: usize, items: usize) -> Vec<usize> {
        let (n, b) = (items as u64, batch as u64);
        (0..b)
            .map(|k| {
                let position = step * b + k;
                let epoch = position / n;
                if self.current.as_ref().map(|(e, _)| *e) != Some(epoch) {
                    let mut order: Vec<usize> = (0..items).collect();
                    SplitMix64::new(seed ^ self.salt ^ epoch.wrapping_mul(0x2545_F491_4F6C_DD1D)).shuffle(&mut order);
                    self.current = Some((epoch, order));
                }
                self.current.as_ref().expect("set above").1[(position % n) as usize]
            })
            .collect()
    }
}
