//! The learning-rate schedule of a fit: how Adam's rate moves from its initial value as the
//! budget is spent. A fit has a budget (seconds or steps), not a number of epochs, so the
//! schedules are functions of the share of the budget done.
use crate::error::{NmfError, Result};

/// How the rate of a fit moves; see the module documentation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RateSchedule {
    /// The initial rate throughout (the training step's behaviour).
    Constant,
    /// Half a cosine from the initial rate down to `floor` × it at the end of the budget:
    /// large steps while far from the shape, small ones to settle.
    Cosine { floor: f64 },
    /// After `patience` steps without a new lowest loss, multiply the rate by `factor`
    /// (and, when the fit keeps its best iterate, go back to it).
    Plateau { patience: usize, factor: f64 },
}

impl RateSchedule {
    pub fn validate(&self) -> Result<()> {
        match *self {
            RateSchedule::Constant => Ok(()),
            RateSchedule::Cosine { floor } if (0.0..=1.0).contains(&floor) => Ok(()),
            RateSchedule::Plateau { patience, factor } if patience >= 1 && factor > 0.0 && factor < 1.0 => Ok(()),
            other => Err(NmfError::Input(format!(
                "rate schedule {other:?}: the cosine floor must be in [0, 1], a plateau needs patience >= 1 and a factor in (0, 1)"
            ))),
        }
    }
}

/// The schedule's state over one fit.
pub(crate) struct RateController {
    schedule: RateSchedule,
    initial: f64,
    scale: f64,
    best: f64,
    since_best: usize,
    restore: bool,
}

impl RateController {
    pub(crate) fn new(schedule: RateSchedule, initial: f64) -> Self {
        RateController { schedule, initial, scale: 1.0, best: f64::INFINITY, since_best: 0, restore: false }
    }

    /// The rate of the step whose loss (before its update) is `loss`, with `done` ∈ [0, 1] of
    /// the budget spent before it.
    pub(crate) fn rate(&mut self, done: f64, loss: f64) -> f64 {
        match self.schedule {
            RateSchedule::Constant => self.initial,
            RateSchedule::Cosine { floor } => {
                let done = done.clamp(0.0, 1.0);
                self.initial * (floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * done).cos()))
            }
            RateSchedule::Plateau { patience, factor } => {
                if loss < self.best {
                    self.best = loss;
                    self.since_best = 0;
                } else {
                    self.since_best += 1;
                    if self.since_best >= patience {
                        self.scale *= factor;
                        self.since_best = 0;
                        self.restore = true;
                    }
                }
                self.initial * self.scale
            }
        }
    }

    /// Whether the last [`RateController::rate`] lowered the rate on a plateau (read once).
    pub(crate) fn take_restore(&mut self) -> bool {
        std::mem::take(&mut self.restore)
    }

    /// A new template level: its losses are on another scale, so the plateau's lowest loss
    /// starts again (the rate reached so far is kept).
    pub(crate) fn restart(&mut self) {
        self.best = f64::INFINITY;
        self.since_best = 0;
        self.restore = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_goes_from_the_initial_rate_to_the_floor() {
        let mut c = RateController::new(RateSchedule::Cosine { floor: 0.1 }, 1e-3);
        assert!((c.rate(0.0, 1.0) - 1e-3).abs() < 1e-12);
        assert!((c.rate(0.5, 1.0) - 0.55e-3).abs() < 1e-12);
        assert!((c.rate(1.0, 1.0) - 1e-4).abs() < 1e-12);
    }

    #[test]
    fn a_plateau_lowers_the_rate_and_asks_for_the_best_iterate() {
        let mut c = RateController::new(RateSchedule::Plateau { patience: 2, factor: 0.5 }, 1.0);
        assert_eq!(c.rate(0.0, 3.0), 1.0);
        assert_eq!(c.rate(0.1, 2.0), 1.0);
        assert_eq!(c.rate(0.2, 2.5), 1.0);
        assert!(!c.take_restore());
        assert_eq!(c.rate(0.3, 2.1), 0.5, "two steps without a new best");
        assert!(c.take_restore());
        assert!(!c.take_restore(), "read once");
        assert_eq!(c.rate(0.4, 1.0), 0.5);
    }

    #[test]
    fn bad_schedules_are_rejected() {
        assert!(RateSchedule::Cosine { floor: 1.5 }.validate().is_err());
        assert!(RateSchedule::Plateau { patience: 0, factor: 0.5 }.validate().is_err());
        assert!(RateSchedule::Plateau { patience: 3, factor: 1.0 }.validate().is_err());
    }
}
