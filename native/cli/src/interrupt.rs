//! Ctrl-C for every command: a clean stop within half a second, never a half-written file.
//!
//! One handler for the whole process, installed before any command runs. What a Ctrl-C
//! does depends on the phase the command is in:
//! - during a job that polls a [`Progress`] (a check, a weld, a reconstruction), the
//!   progress is cancelled: the job stops at its next checkpoint and the command reports
//!   what it did not write, exiting with [`EXIT_CANCELLED`];
//! - while an output file is being written ([`finish_writing`]), the stop waits until the
//!   file is complete, then the process exits with [`EXIT_CANCELLED`];
//! - anywhere else (reading the input, a phase without checkpoints), the process exits at
//!   once with [`EXIT_CANCELLED`]: nothing has been written yet.
//!
//! A second Ctrl-C while a cancel is pending exits at once.
use std::sync::{Arc, Mutex};

use meshflow_mesh::progress::Progress;

/// The shell's convention for a process stopped by SIGINT (128 + 2).
pub const EXIT_CANCELLED: i32 = 130;

#[derive(Default)]
struct State {
    /// The running job's progress, cancelled by the first Ctrl-C.
    job: Option<Arc<Progress>>,
    /// Set while an output file is written: a Ctrl-C then waits for the end of the write.
    writing: bool,
    /// A Ctrl-C came while `writing`.
    pending: bool,
}

static STATE: Mutex<State> = Mutex::new(State { job: None, writing: false, pending: false });

fn state() -> std::sync::MutexGuard<'static, State> {
    STATE.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn exit_cancelled() -> ! {
    eprintln!("meshflow: cancelled");
    std::process::exit(EXIT_CANCELLED)
}

/// Installs the handler (once, at the start of `main`). Without it SIGINT kills the
/// process wherever it is, possibly halfway through an output file.
pub fn install() {
    let installed = ctrlc::set_handler(|| {
        let mut state = state();
        if state.writing {
            state.pending = true;
            return;
        }
        match state.job.as_ref() {
            Some(job) if !job.is_cancelled() => {
                eprintln!("meshflow: cancelling (Ctrl-C again to quit at once)");
                job.cancel();
            }
            _ => exit_cancelled(),
        }
    });
    if let Err(e) = installed {
        eprintln!("meshflow: warning: Ctrl-C will not cancel cleanly: {e}");
    }
}

/// From now on a Ctrl-C cancels `progress` instead of exiting, until [`job_done`] or
/// the next `cancel_job`.
pub fn cancel_job(progress: &Arc<Progress>) {
    state().job = Some(progress.clone());
}

/// The job has returned: a Ctrl-C exits at once again.
pub fn job_done() {
    state().job = None;
}

/// Runs `write` (the command's output files) with Ctrl-C held back until it returns; a
/// Ctrl-C that came meanwhile then exits with [`EXIT_CANCELLED`]. If the job had been
/// cancelled but finished anyway, that also stops the command here.
pub fn finish_writing<T>(write: impl FnOnce() -> T) -> T {
    let cancelled = {
        let mut state = state();
        state.writing = true;
        state.job.take().is_some_and(|job| job.is_cancelled())
    };
    if cancelled {
        state().writing = false;
        exit_cancelled();
    }
    let result = write();
    let pending = {
        let mut state = state();
        state.writing = false;
        std::mem::take(&mut state.pending)
    };
    if pending {
        exit_cancelled();
    }
    result
}
