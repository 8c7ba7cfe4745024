//! The add-on's "threads" preference: run a native call on a rayon pool of that size.
//! Pools are built once per size and kept, so repeated calls pay nothing.
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use pyo3::prelude::*;

use crate::errors::{value_error, MeshflowError};

const MAX_THREADS: usize = 1024;

fn pool(threads: usize) -> PyResult<Arc<rayon::ThreadPool>> {
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<rayon::ThreadPool>>>> = OnceLock::new();
    let mut pools = POOLS.get_or_init(Default::default).lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(pool) = pools.get(&threads) {
        return Ok(pool.clone());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("meshflow-{i}"))
        .build()
        .map_err(|e| MeshflowError::new_err(format!("cannot start {threads} threads: {e}")))?;
    let pool = Arc::new(pool);
    pools.insert(threads, pool.clone());
    Ok(pool)
}

/// Checks a `threads` argument from Python: 0 means every core.
pub fn validate(threads: i64) -> PyResult<usize> {
    usize::try_from(threads)
        .ok()
        .filter(|&t| t <= MAX_THREADS)
        .ok_or_else(|| value_error(format!("threads must be between 0 (every core) and {MAX_THREADS}, got {threads}")))
}

/// Runs `job` on `threads` threads (0: rayon's global pool, one thread per core).
pub fn run<T: Send>(threads: usize, job: impl FnOnce() -> T + Send) -> PyResult<T> {
    if threads == 0 {
        Ok(job())
    } else {
        Ok(pool(threads)?.install(job))
    }
}
