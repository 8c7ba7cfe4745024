//! A training run's folder, shared by the point-cloud and the single-view trainers:
//! `ckpt-<step>/` folders with `latest` naming the newest complete one, `best/` for the
//! lowest validation score, JSON files, and the seeded epoch order that makes a resumed run
//! draw exactly the batches an uninterrupted one would.
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{NmfError, Result};
use meshflow_mesh::rng::SplitMix64;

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
