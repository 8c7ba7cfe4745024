//! The add-on's "threads" preference: run a native call on one rayon pool of that size.
//!
//! The native calls run inside Blender, so they never take every core by default: 0
//! means every core but one, which stays free for Blender's UI and draw thread. There is
//! one pool, reused by every call, and rebuilt only when the requested size changes (the
//! preference was edited); the old pool's threads exit once its last running call is done,
//! so changing the preference back and forth never piles up idle threads.
use std::sync::{Arc, Mutex};

use pyo3::prelude::*;

use crate::errors::{value_error, MeshflowError};

const MAX_THREADS: usize = 1024;

/// The thread count that `threads = 0` stands for: every core but one (at least one).
fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).saturating_sub(1).max(1)
}

/// The shared pool, with `threads` threads (rebuilt when that differs from its size).
fn pool(threads: usize) -> PyResult<Arc<rayon::ThreadPool>> {
    static POOL: Mutex<Option<Arc<rayon::ThreadPool>>> = Mutex::new(None);
    let mut current = POOL.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(pool) = current.as_ref().filter(|pool| pool.current_num_threads() == threads) {
        return Ok(pool.clone());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("meshflow-{i}"))
        .build()
        .map_err(|e| MeshflowError::new_err(format!("cannot start {threads} threads: {e}")))?;
    let pool = Arc::new(pool);
    *current = Some(pool.clone());
    Ok(pool)
}

/// Checks a `threads` argument from Python (0: every core but one) and returns the
/// number of threads to use.
pub fn validate(threads: i64) -> PyResult<usize> {
    usize::try_from(threads)
        .ok()
        .filter(|&t| t <= MAX_THREADS)
        .map(|t| if t == 0 { default_threads() } else { t })
        .ok_or_else(|| value_error(format!("threads must be between 0 (every core but one) and {MAX_THREADS}, got {threads}")))
}

/// Runs `job` on the shared pool, sized to `threads` ([`validate`]'s result).
pub fn run<T: Send>(threads: usize, job: impl FnOnce() -> T + Send) -> PyResult<T> {
    Ok(pool(threads)?.install(job))
}
