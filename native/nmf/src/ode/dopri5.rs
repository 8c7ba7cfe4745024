//! Dormand–Prince 5(4) exactly as torchdiffeq's `Dopri5Solver` (`RKAdaptiveStepsizeODESolver`
//! with `_DORMAND_PRINCE_SHAMPINE_TABLEAU` and `DPS_C_MID`), default options: safety 0.9,
//! ifactor 10, dfactor 0.2, order 5, `min_step` 0, `max_step` ∞.
//!
//! Precision follows torchdiffeq with an `f32` state: the tableau is rounded to `f32`, every
//! stage coefficient is `f32(beta) * f32(dt)`, norms and the error ratio are `f32` values (we
//! accumulate the sums in `f64`, which only changes the last bit), while `t`, `dt` and the
//! step-size controller run in `f64`.

use super::{ErrorNorm, OdeError, Oriented, SolveStats};

/// Step attempts (accepted + rejected) before the solver gives up. torchdiffeq's default is
/// 2³¹−1; at NMF sizes 100 000 steps are hours of work, so a solve that needs more is broken.
pub const DOPRI5_MAX_STEPS: usize = 100_000;

/// Rows of the Butcher tableau (`beta`), in f64 as torchdiffeq writes them.
const BETA: [&[f64]; 6] = [
    &[1.0 / 5.0],
    &[3.0 / 40.0, 9.0 / 40.0],
    &[44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0],
    &[19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0],
    &[9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0],
    &[35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
];

const C_ERROR: [f64; 7] = [
    35.0 / 384.0 - 1951.0 / 21600.0,
    0.0,
    500.0 / 1113.0 - 22642.0 / 50085.0,
    125.0 / 192.0 - 451.0 / 720.0,
    -2187.0 / 6784.0 - -12231.0 / 42400.0,
    11.0 / 84.0 - 649.0 / 6300.0,
    -1.0 / 60.0,
];

/// `DPS_C_MID`: weights of the dense-output midpoint.
const C_MID: [f64; 7] = [
    6025192743.0 / 30085553152.0 / 2.0,
    0.0,
    51252292925.0 / 65400821598.0 / 2.0,
    -2691868925.0 / 45128329728.0 / 2.0,
    187940372067.0 / 1594534317056.0 / 2.0,
    -1776094331.0 / 19743644256.0 / 2.0,
    11237099.0 / 235043384.0 / 2.0,
];

const SAFETY: f64 = 0.9;
const IFACTOR: f64 = 10.0;
const DFACTOR: f64 = 0.2;
const ORDER: f64 = 5.0;

/// Elements of the official `[x | z]` state that are not integrated here: they count in every
/// RMS denominator and add their values to `d0`, and contribute zero everywhere else.
pub(super) struct DilutionTerms {
    extra_elements: f64,
    d0_extra_sum_sq: f64,
}

impl DilutionTerms {
    pub(super) fn new(norm: &ErrorNorm, dim: usize, rtol: f64, atol: f64) -> Result<Self, OdeError> {
        match norm {
            ErrorNorm::State => Ok(DilutionTerms { extra_elements: 0.0, d0_extra_sum_sq: 0.0 }),
            ErrorNorm::OfficialDiluted { latent } => {
                if !dim.is_multiple_of(3) {
                    return Err(OdeError::InvalidParameter(format!(
                        "the official diluted norm needs an N×3 state, got length {dim}"
                    )));
                }
                if let Some(i) = latent.iter().position(|v| !v.is_finite()) {
                    return Err(OdeError::InvalidParameter(format!("latent code is non-finite at element {i}")));
                }
                let points = (dim / 3) as f64;
                let (rtol, atol) = (rtol as f32, atol as f32);
                let per_point: f64 = latent
                    .iter()
                    .map(|&z| {
                        let q = z / (atol + z.abs() * rtol);
                        (q * q) as f64
                    })
                    .sum();
                Ok(DilutionTerms {
                    extra_elements: points * latent.len() as f64,
                    d0_extra_sum_sq: points * per_point,
                })
            }
        }
    }
}

/// torchdiffeq `_rms_norm` of a tensor with `count` elements whose squares sum to `sum_sq`.
fn rms(sum_sq: f64, count: f64) -> f32 {
    ((sum_sq / count) as f32).sqrt()
}

/// torchdiffeq `_optimal_step_size` (f64).
fn optimal_step_size(dt: f64, error_ratio: f64) -> f64 {
    if error_ratio == 0.0 {
        return dt * IFACTOR;
    }
    let dfactor = if error_ratio < 1.0 { 1.0 } else { DFACTOR };
    let factor = IFACTOR.min((SAFETY / error_ratio.powf(1.0 / ORDER)).max(dfactor));
    dt * factor
}

#[allow(clippy::too_many_arguments)]
pub(super) fn solve(
    field: &mut Oriented<'_>,
    state: &mut [f32],
    t0: f64,
    t1: f64,
    rtol: f64,
    atol: f64,
    dilution: &DilutionTerms,
) -> Result<SolveStats, OdeError> {
    let dim = state.len();
    let (rtol32, atol32) = (rtol as f32, atol as f32);
    let count = dim as f64 + dilution.extra_elements;
    // All buffers for the whole solve: the stages, one stage input and the candidate y1.
    let mut k: Vec<Vec<f32>> = (0..7).map(|_| vec![0.0f32; dim]).collect();
    let mut y_stage = vec![0.0f32; dim];
    let mut y_new = vec![0.0f32; dim];
    let mut stats = SolveStats::default();

    // `_before_integrate`: f0, then `_select_initial_step` (one more evaluation).
    field.eval(state, &mut k[0]);
    stats.nfe += 1;
    if k[0].iter().any(|v| !v.is_finite()) {
        // torchdiffeq would go on with a NaN step size and fail on "underflow in dt".
        return Err(OdeError::NonFiniteState { time: t0 });
    }
    field.checkpoint(t0)?;
    let mut dt = select_initial_step(field, state, &mut k, &mut y_stage, rtol32, atol32, count, dilution, &mut stats);

    let mut t = t0;
    let mut steps = 0usize;
    loop {
        field.checkpoint(t)?;
        if steps >= DOPRI5_MAX_STEPS {
            return Err(OdeError::TooManySteps { steps, limit: DOPRI5_MAX_STEPS, time: t });
        }
        steps += 1;
        if !dt.is_finite() {
            dt = 0.0; // torchdiffeq: a non-finite dt becomes min_step, which underflows below
        }
        dt = dt.max(0.0);
        let t_end = t + dt;
        if t_end <= t {
            return Err(OdeError::StepSizeUnderflow { time: t, dt });
        }
        if state.iter().any(|v| !v.is_finite()) {
            return Err(OdeError::NonFiniteState { time: t });
        }
        let dt32 = dt as f32;

        // Stages 1..=6; stage 6's input is the 5th-order solution y1 (FSAL tableau).
        for (stage, beta) in BETA.iter().enumerate() {
            let mut coeff_buf = [0.0f32; 6];
            let coeffs = &mut coeff_buf[..beta.len()];
            for (c, &b) in coeffs.iter_mut().zip(beta.iter()) {
                *c = b as f32 * dt32;
            }
            let target = if stage == 5 { &mut y_new } else { &mut y_stage };
            for e in 0..dim {
                let mut acc = k[0][e] * coeffs[0];
                for (j, &c) in coeffs.iter().enumerate().skip(1) {
                    acc += k[j][e] * c;
                }
                target[e] = state[e] + acc;
            }
            // Before every evaluation, not only every step: one evaluation of the network on a
            // level-6 template is a tenth of a second on one busy core, a step six of them.
            field.checkpoint(t)?;
            let (_, rest) = k.split_at_mut(stage + 1);
            field.eval(target, &mut rest[0]);
            stats.nfe += 1;
        }

        // `_compute_error_ratio` with the mixed rtol/atol tolerance.
        let err_coeffs: [f32; 7] = std::array::from_fn(|j| C_ERROR[j] as f32 * dt32);
        let mut sum_sq = 0.0f64;
        for e in 0..dim {
            let mut err = k[0][e] * err_coeffs[0];
            for (j, &c) in err_coeffs.iter().enumerate().skip(1) {
                err += k[j][e] * c;
            }
            let tol = atol32 + rtol32 * state[e].abs().max(y_new[e].abs());
            let q = err / tol;
            sum_sq += (q * q) as f64;
        }
        let error_ratio = rms(sum_sq, count);
        if error_ratio.is_nan() {
            return Err(OdeError::NonFiniteState { time: t });
        }
        let accept = error_ratio <= 1.0;
        let dt_next = optimal_step_size(dt, error_ratio as f64);

        if accept {
            stats.accepted += 1;
            if t_end >= t1 {
                // torchdiffeq steps past t1 and evaluates the dense output there.
                let x = ((t1 - t) / (t_end - t)) as f32;
                interpolate(state, &y_new, &k, dt32, x);
                return Ok(stats);
            }
            state.copy_from_slice(&y_new);
            k.swap(0, 6);
            t = t_end;
        } else {
            stats.rejected += 1;
        }
        dt = dt_next;
    }
}

/// torchdiffeq `_select_initial_step` (Hairer, Nørsett & Wanner II.4) with `order = 4`; `k[0]`
/// holds f0, `k[1]` is used as scratch for f1. Returns the first step in f64 (computed in f32).
#[allow(clippy::too_many_arguments)]
fn select_initial_step(
    field: &mut Oriented<'_>,
    y0: &[f32],
    k: &mut [Vec<f32>],
    y_scratch: &mut [f32],
    rtol: f32,
    atol: f32,
    count: f64,
    dilution: &DilutionTerms,
    stats: &mut crate::ode::SolveStats,
) -> f64 {
    let scale = |y: f32| atol + y.abs() * rtol;
    let sq = |v: f32| (v * v) as f64;
    let mut d0_sum = dilution.d0_extra_sum_sq;
    let mut d1_sum = 0.0f64;
    for (&y, &f) in y0.iter().zip(&k[0]) {
        let s = scale(y);
        d0_sum += sq(y / s);
        d1_sum += sq(f / s);
    }
    let d0 = rms(d0_sum, count);
    let d1 = rms(d1_sum, count);
    let h0: f32 = if d0 < 1e-5 || d1 < 1e-5 { 1e-6 } else { 0.01f32 * d0 / d1 }.abs();

    for ((ys, &y), &f) in y_scratch.iter_mut().zip(y0).zip(&k[0]) {
        *ys = y + h0 * f;
    }
    let (f0, rest) = k.split_at_mut(1);
    let f1 = &mut rest[0];
    field.eval(y_scratch, f1);
    stats.nfe += 1;

    let mut d2_sum = 0.0f64;
    for ((&y, &a), &b) in y0.iter().zip(&f0[0]).zip(f1.iter()) {
        d2_sum += sq((b - a) / scale(y));
    }
    let d2 = (rms(d2_sum, count) / h0).abs();

    let h1: f32 = if d1 <= 1e-15 && d2 <= 1e-15 {
        1e-6f32.max(h0 * 1e-3)
    } else {
        (0.01f32 / d1.max(d2)).powf(1.0 / 5.0)
    }
    .abs();
    (100.0f32 * h0).min(h1) as f64
}

/// torchdiffeq `_interp_fit` (with `DPS_C_MID`) followed by `_interp_evaluate` at fraction `x`
/// of the last step, in f32, written into `y0_out` (which holds the step's start state).
fn interpolate(y0_out: &mut [f32], y1: &[f32], k: &[Vec<f32>], dt: f32, x: f32) {
    let mid: [f32; 7] = std::array::from_fn(|j| C_MID[j] as f32 * dt);
    let two_dt = 2.0f32 * dt;
    let x2 = x * x;
    let x3 = x2 * x;
    let x4 = x3 * x;
    for e in 0..y0_out.len() {
        let y0 = y0_out[e];
        let y1 = y1[e];
        let f0 = k[0][e];
        let f1 = k[6][e];
        let mut acc = k[0][e] * mid[0];
        for (j, &m) in mid.iter().enumerate().skip(1) {
            acc += k[j][e] * m;
        }
        let y_mid = y0 + acc;
        let a = two_dt * (f1 - f0) - 8.0 * (y1 + y0) + 16.0 * y_mid;
        let b = dt * (5.0 * f0 - 3.0 * f1) + 18.0 * y0 + 14.0 * y1 - 32.0 * y_mid;
        let c = dt * (f1 - 4.0 * f0) - 11.0 * y0 - 5.0 * y1 + 16.0 * y_mid;
        let d = dt * f0;
        let mut total = y0 + x * d;
        total += x2 * c;
        total += x3 * b;
        total += x4 * a;
        y0_out[e] = total;
    }
}
