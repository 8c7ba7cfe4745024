//! Progress and cancellation shared between a long native job and its caller
//! (the CLI's progress line, the add-on's `window_manager.progress_update`).
//! Lock-free so the worker never waits on the UI and the GIL can stay released.
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

#[derive(Debug, Default)]
pub struct Progress {
    fraction_bits: AtomicU32,
    cancelled: AtomicBool,
}

/// Returned by a job that saw `Progress::cancel`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cancelled by the user")]
pub struct Cancelled;

impl Progress {
    pub fn new() -> Self {
        Self::default()
    }

    /// Record completion in [0, 1]; values outside are clamped, NaN is ignored.
    pub fn set(&self, fraction: f32) {
        if fraction.is_nan() {
            return;
        }
        self.fraction_bits.store(fraction.clamp(0.0, 1.0).to_bits(), Ordering::Relaxed);
    }

    pub fn fraction(&self) -> f32 {
        f32::from_bits(self.fraction_bits.load(Ordering::Relaxed))
    }

    pub fn cancel(&self) {
        self.cancelled.store(true, Ordering::Relaxed);
    }

    pub fn is_cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }

    /// The cancel flag itself, for loops that poll it directly (a relaxed load per
    /// step) rather than through [`Progress::checkpoint`].
    pub fn cancel_flag(&self) -> &AtomicBool {
        &self.cancelled
    }

    /// `Err(Cancelled)` once cancel was requested: call between units of work.
    pub fn checkpoint(&self) -> Result<(), Cancelled> {
        if self.is_cancelled() { Err(Cancelled) } else { Ok(()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamps_and_cancels() {
        let p = Progress::new();
        p.set(1.5);
        assert_eq!(p.fraction(), 1.0);
        p.set(f32::NAN);
        assert_eq!(p.fraction(), 1.0);
        assert!(p.checkpoint().is_ok());
        p.cancel();
        assert_eq!(p.checkpoint(), Err(Cancelled));
    }
}
