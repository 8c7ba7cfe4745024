//! ODE solvers with torchdiffeq's exact semantics (torchdiffeq 0.2.x, `_impl/rk_common.py`,
//! `dopri5.py`, `misc.py`, `fixed_grid.py`).
//!
//! The NMF dynamics are autonomous (the official `ODEFunc` ignores `t`), so a solver only needs
//! `f(y)`. The state is a flat `f32` slice (N×3 row-major for NMF); stage arithmetic runs in `f32`
//! like torchdiffeq does for an `f32` state, and time-like quantities run in `f64`.
//!
//! Matching the official run: the official code passes the time grid as `f32`
//! (`torch.tensor([0, 0.2]).type_as(x)`), so its end time is `0.2f32 as f64` (0.20000000298…),
//! not `0.2`. Pass `0.2f32 as f64` as `t1` to reproduce it bit-for-bit.

mod dopri5;
mod rk4;

use std::sync::atomic::{AtomicBool, Ordering};

pub use dopri5::DOPRI5_MAX_STEPS;

/// An autonomous vector field `dy/dt = f(y)` over a flat state of length [`VectorField::dim`].
pub trait VectorField {
    /// Length of the state vector.
    fn dim(&self) -> usize;
    /// Writes `f(state)` into `out`. Both slices have length `dim()`.
    fn eval(&mut self, state: &[f32], out: &mut [f32]);
}

/// How the adaptive solver measures the local error (and the initial-step norms).
#[derive(Clone, Debug, PartialEq)]
pub enum ErrorNorm {
    /// torchdiffeq's RMS norm over the integrated state itself.
    State,
    /// The norm of the official NMF run, whose torchdiffeq state is `[x | z]` per point
    /// (3 + L channels) with `dz/dt = 0`: the RMS runs over `3N + L·N` elements, the latent
    /// elements contribute exactly zero error, and they contribute their values
    /// `|z| / (atol + rtol·|z|)` to the initial-step norm `d0`. This dilutes the error ratio by
    /// about `sqrt(3/(3+L))`. The integrated state must be N×3; `latent` is the shape code `z`.
    OfficialDiluted { latent: Vec<f32> },
}

impl ErrorNorm {
    /// The official norm for the shape code `z` (the encoder output, L = 1000 in the paper).
    pub fn official_diluted(latent: &[f32]) -> Self {
        ErrorNorm::OfficialDiluted { latent: latent.to_vec() }
    }
}

/// Integration method.
#[derive(Clone, Debug, PartialEq)]
pub enum Method {
    /// torchdiffeq `method='dopri5'` (also its default) with `rtol`/`atol` and default options.
    Dopri5 { rtol: f64, atol: f64, norm: ErrorNorm },
    /// torchdiffeq `method='rk4'` (the 3/8 rule, `rk4_alt_step_func`) on a uniform grid of
    /// `steps` intervals: `t_i = t0 + i·(t1−t0)/steps` in f64, the last point exactly `t1`.
    Rk4 { steps: usize },
}

impl Method {
    /// dopri5 with torchdiffeq's plain RMS norm over the integrated state.
    pub fn dopri5(rtol: f64, atol: f64) -> Self {
        Method::Dopri5 { rtol, atol, norm: ErrorNorm::State }
    }
}

/// What a solve did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SolveStats {
    /// Number of vector-field evaluations (torchdiffeq's `nfe`).
    pub nfe: usize,
    /// Accepted steps (fixed-step methods: every step).
    pub accepted: usize,
    /// Rejected steps (always 0 for fixed-step methods).
    pub rejected: usize,
}

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum OdeError {
    #[error("ODE state became non-finite (NaN or infinity) at t = {time}")]
    NonFiniteState { time: f64 },
    #[error("ODE solver gave up after {steps} steps at t = {time} (limit {limit})")]
    TooManySteps { steps: usize, limit: usize, time: f64 },
    #[error("ODE step size underflow: dt = {dt:e} at t = {time}")]
    StepSizeUnderflow { time: f64, dt: f64 },
    #[error("ODE state has length {actual} but the vector field expects {expected}")]
    DimensionMismatch { expected: usize, actual: usize },
    #[error("invalid ODE solver parameter: {0}")]
    InvalidParameter(String),
    /// [`solve_until`]'s flag was set; the state is left part-way.
    #[error("ODE solve cancelled at t = {time}")]
    Cancelled { time: f64 },
}

/// Integrates `state` from `t0` to `t1` in place. `t1 < t0` integrates backwards (torchdiffeq
/// negates the field and the times; the negation is exact). `t1 == t0` leaves the state unchanged
/// with no evaluations (torchdiffeq would return NaN from its 0/0 interpolation there).
pub fn solve(
    field: &mut dyn VectorField,
    state: &mut [f32],
    t0: f64,
    t1: f64,
    method: &Method,
) -> Result<SolveStats, OdeError> {
    solve_with(field, state, t0, t1, method, None)
}

/// [`solve`] that stops with [`OdeError::Cancelled`] once `cancel` is set: the flag is read
/// before every evaluation of the field (one relaxed load), so one solve of up to [`DOPRI5_MAX_STEPS`] steps
/// stops within one evaluation of the field, not at the end of the solve.
pub fn solve_until(
    field: &mut dyn VectorField,
    state: &mut [f32],
    t0: f64,
    t1: f64,
    method: &Method,
    cancel: &AtomicBool,
) -> Result<SolveStats, OdeError> {
    solve_with(field, state, t0, t1, method, Some(cancel))
}

fn solve_with(
    field: &mut dyn VectorField,
    state: &mut [f32],
    t0: f64,
    t1: f64,
    method: &Method,
    cancel: Option<&AtomicBool>,
) -> Result<SolveStats, OdeError> {
    if field.dim() != state.len() {
        return Err(OdeError::DimensionMismatch { expected: field.dim(), actual: state.len() });
    }
    if !t0.is_finite() || !t1.is_finite() {
        return Err(OdeError::InvalidParameter(format!("times must be finite, got t0 = {t0}, t1 = {t1}")));
    }
    if let Some(i) = state.iter().position(|v| !v.is_finite()) {
        return Err(OdeError::InvalidParameter(format!("initial state is non-finite at element {i}")));
    }
    if t0 == t1 || state.is_empty() {
        return Ok(SolveStats::default());
    }
    let mut oriented = Oriented { field, negate: t1 < t0, cancel };
    let (t0, t1) = if t1 < t0 { (-t0, -t1) } else { (t0, t1) };
    match method {
        Method::Dopri5 { rtol, atol, norm } => {
            // atol > 0 keeps every tolerance positive (torchdiffeq divides 0/0 on zero entries).
            if !(rtol.is_finite() && atol.is_finite() && *rtol >= 0.0 && *atol > 0.0) {
                return Err(OdeError::InvalidParameter(format!(
                    "dopri5 needs finite rtol >= 0 and atol > 0, got rtol = {rtol}, atol = {atol}"
                )));
            }
            let extra = dopri5::DilutionTerms::new(norm, state.len(), *rtol, *atol)?;
            dopri5::solve(&mut oriented, state, t0, t1, *rtol, *atol, &extra)
        }
        Method::Rk4 { steps } => {
            if *steps == 0 {
                return Err(OdeError::InvalidParameter("rk4 needs at least 1 step".into()));
            }
            rk4::solve(&mut oriented, state, t0, t1, *steps)
        }
    }
}

/// torchdiffeq's `_ReverseFunc(mul=-1)`: for `t1 < t0` it integrates `-f` over the negated times.
struct Oriented<'a> {
    field: &'a mut dyn VectorField,
    negate: bool,
    cancel: Option<&'a AtomicBool>,
}

impl Oriented<'_> {
    /// `Err(Cancelled)` once the caller's flag is set: the solvers call it before every evaluation of the field.
    fn checkpoint(&self, time: f64) -> Result<(), OdeError> {
        match self.cancel {
            Some(flag) if flag.load(Ordering::Relaxed) => Err(OdeError::Cancelled { time }),
            _ => Ok(()),
        }
    }

    fn eval(&mut self, state: &[f32], out: &mut [f32]) {
        self.field.eval(state, out);
        if self.negate {
            out.iter_mut().for_each(|v| *v = -*v);
        }
    }
}

#[cfg(test)]
mod tests;
