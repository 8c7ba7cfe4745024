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

/// A fraction `[from, to]` of a caller's progress bar, with the bar's cancel: what a
/// stage of a longer job reports into, so that the caller's bar stays one monotone bar.
#[derive(Clone, Copy)]
pub struct ProgressSpan<'a> {
    pub progress: &'a Progress,
    pub from: f32,
    pub to: f32,
}

impl<'a> ProgressSpan<'a> {
    pub fn whole(progress: &'a Progress) -> Self {
        ProgressSpan { progress, from: 0.0, to: 1.0 }
    }

    /// `progress`'s cancel without its bar: [`ProgressSpan::set`] leaves the bar where it
    /// is. For a check inside a stage that reports its own progress (the certification of
    /// a remeshing pass or a flow step), which must stop on cancel but not move the bar.
    pub fn cancel_only(progress: &'a Progress) -> Self {
        // Progress::set ignores NaN, and every fraction of this span is NaN.
        ProgressSpan { progress, from: f32::NAN, to: f32::NAN }
    }

    /// Sets the bar to `fraction` (clamped to [0, 1]) of the way through this span.
    pub fn set(&self, fraction: f32) {
        self.progress.set(self.from + (self.to - self.from) * fraction.clamp(0.0, 1.0));
    }

    /// The part `[from, to]` (fractions of this span) of this span.
    pub fn part(&self, from: f32, to: f32) -> ProgressSpan<'a> {
        let width = self.to - self.from;
        ProgressSpan { progress: self.progress, from: self.from + width * from, to: self.from + width * to }
    }

    /// [`Progress::checkpoint`] of the whole bar, as the crate's error.
    pub fn checkpoint(&self) -> crate::error::Result<()> {
        self.progress.checkpoint().map_err(|_| crate::error::MeshError::Cancelled)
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

    #[test]
    fn spans_map_into_the_bar_and_cancel_only_leaves_it() {
        let p = Progress::new();
        let span = ProgressSpan::whole(&p).part(0.5, 1.0);
        span.part(0.5, 1.0).set(0.5);
        assert_eq!(p.fraction(), 0.875);
        ProgressSpan::cancel_only(&p).set(0.1);
        ProgressSpan::cancel_only(&p).part(0.0, 0.5).set(1.0);
        assert_eq!(p.fraction(), 0.875);
        assert!(ProgressSpan::cancel_only(&p).checkpoint().is_ok());
        p.cancel();
        assert!(matches!(ProgressSpan::cancel_only(&p).checkpoint(), Err(crate::error::MeshError::Cancelled)));
    }
}
