//! The explicit Runge–Kutta scheme a fit integrates each NODE block with while it optimises
//! (the certified solve afterwards always uses `ReconstructOptions::solver`).
//!
//! Why more than RK4: the dynamics evaluations and their VJPs are over 99% of a fit step's
//! FLOPs (bench/fit/roofline.py), and a step does one per stage. Kutta's 3/8 rule (4 stages,
//! what the shipped model was trained with) is the reference; the explicit midpoint rule (2
//! stages) and forward Euler (1 stage) cost a half and a quarter of it per RK step. The fit
//! optimises the discretised flow it integrates, so a cheaper scheme is only worth its saving
//! if the certified output, solved accurately, still gets closer to the input per second
//! (bench/fit/RESULTS.md, "Fewer FLOPs per step").
use candle_core::{Result, Tensor};
use serde::{Deserialize, Serialize};

use crate::train::rk4;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scheme {
    /// Kutta's 3/8 rule, as `train::rk4` (4 stages).
    #[default]
    Rk4,
    /// Explicit midpoint: `k1 = f(y)`, `k2 = f(y + dt/2 k1)`, `y += dt k2` (2 stages).
    Midpoint,
    /// Forward Euler: `y += dt f(y)` (1 stage).
    Euler,
}

impl Scheme {
    /// Dynamics evaluations per RK step.
    pub fn stages(self) -> usize {
        match self {
            Scheme::Rk4 => 4,
            Scheme::Midpoint => 2,
            Scheme::Euler => 1,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Scheme::Rk4 => "rk4",
            Scheme::Midpoint => "midpoint",
            Scheme::Euler => "euler",
        }
    }

    /// The scheme called `name` (`rk4`, `midpoint`, `euler`); `None` for anything else.
    pub fn parse(name: &str) -> Option<Scheme> {
        [Scheme::Rk4, Scheme::Midpoint, Scheme::Euler].into_iter().find(|s| s.name() == name)
    }
}

/// Integrate `dx/dt = field(x)` on candle tensors from t = 0 to `time` in `steps` equal
/// steps with `scheme`, on the same f32 time grid as `train::rk4` (and the fit engine), so
/// autograd through it is the reference the engine's backward is tested against.
pub fn integrate(
    scheme: Scheme,
    field: impl Fn(&Tensor) -> Result<Tensor>,
    x: &Tensor,
    time: f64,
    steps: usize,
) -> Result<Tensor> {
    if scheme == Scheme::Rk4 {
        return rk4::integrate(field, x, time, steps);
    }
    if steps == 0 {
        candle_core::bail!("{} needs at least one step", scheme.name());
    }
    let h = time / steps as f64;
    let grid = |i: usize| if i == steps { time } else { i as f64 * h };
    let mut x = x.clone();
    for i in 0..steps {
        let dt = (grid(i + 1) - grid(i)) as f32;
        let k1 = field(&x)?;
        let increment = match scheme {
            Scheme::Midpoint => {
                let k2 = field(&(&x + (&k1 * (dt * 0.5) as f64)?)?)?;
                (k2 * dt as f64)?
            }
            _ => (k1 * dt as f64)?,
        };
        x = (x + increment)?;
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// dx/dt = -x from 1: one step of each scheme is its Taylor polynomial of e^{-dt}.
    #[test]
    fn each_scheme_takes_its_textbook_step() {
        let x0 = Tensor::new(&[[1.0f32]], &Device::Cpu).unwrap();
        let dt = 0.2f64;
        for (scheme, want) in [
            (Scheme::Euler, 1.0 - dt),
            (Scheme::Midpoint, 1.0 - dt + dt * dt / 2.0),
            (Scheme::Rk4, 1.0 - dt + dt * dt / 2.0 - dt.powi(3) / 6.0 + dt.powi(4) / 24.0),
        ] {
            let x = integrate(scheme, |x| x.neg(), &x0, dt, 1).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert!((x[0] as f64 - want).abs() < 1e-6, "{scheme:?}: {} vs {want}", x[0]);
        }
        assert_eq!(Scheme::parse("midpoint"), Some(Scheme::Midpoint));
        assert_eq!(Scheme::parse("rk45"), None);
    }
}
