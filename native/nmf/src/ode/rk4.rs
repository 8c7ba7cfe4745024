//! torchdiffeq `method='rk4'`: the `RK4` fixed-grid solver, whose step is `rk4_alt_step_func`
//! (Kutta's 3/8 rule), in f32 with `dt = f32(t_{i+1} − t_i)`.

use super::{OdeError, Oriented, SolveStats};

pub(super) fn solve(
    field: &mut Oriented<'_>,
    state: &mut [f32],
    t0: f64,
    t1: f64,
    steps: usize,
) -> Result<SolveStats, OdeError> {
    let dim = state.len();
    let mut k1 = vec![0.0f32; dim];
    let mut k2 = vec![0.0f32; dim];
    let mut k3 = vec![0.0f32; dim];
    let mut k4 = vec![0.0f32; dim];
    let mut y_stage = vec![0.0f32; dim];
    let third = (1.0f64 / 3.0) as f32;
    let h = (t1 - t0) / steps as f64;
    let grid = |i: usize| if i == steps { t1 } else { t0 + i as f64 * h };
    let mut stats = SolveStats::default();

    for i in 0..steps {
        field.checkpoint(grid(i))?;
        let dt = (grid(i + 1) - grid(i)) as f32;
        field.eval(state, &mut k1);
        for e in 0..dim {
            y_stage[e] = state[e] + dt * k1[e] * third;
        }
        field.checkpoint(grid(i))?; // before every evaluation, as dopri5 does
        field.eval(&y_stage, &mut k2);
        for e in 0..dim {
            y_stage[e] = state[e] + dt * (k2[e] - k1[e] * third);
        }
        field.checkpoint(grid(i))?;
        field.eval(&y_stage, &mut k3);
        for e in 0..dim {
            y_stage[e] = state[e] + dt * (k1[e] - k2[e] + k3[e]);
        }
        field.checkpoint(grid(i))?;
        field.eval(&y_stage, &mut k4);
        for e in 0..dim {
            state[e] += (k1[e] + 3.0 * (k2[e] + k3[e]) + k4[e]) * dt * 0.125;
        }
        stats.nfe += 4;
        stats.accepted += 1;
        if state.iter().any(|v| !v.is_finite()) {
            return Err(OdeError::NonFiniteState { time: grid(i + 1) });
        }
    }
    Ok(stats)
}
