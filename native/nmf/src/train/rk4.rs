//! Fixed-step RK4 on candle tensors, so training backpropagates through the solver
//! (the authors use torchdiffeq's adjoint, docs/ode-solvers.md §1; backpropagating through a
//! fixed-step solver gives exact gradients of the discretised flow without one). The scheme
//! is Kutta's 3/8 rule with the same step sizes as [`crate::ode`]'s `rk4` (torchdiffeq
//! `method='rk4'`), so the flow a model is trained on is the flow `Solver::Rk4 { steps }`
//! integrates at inference.
use candle_core::{Result, Tensor};

/// Integrate `dx/dt = field(x)` from t = 0 to `time` in `steps` equal steps.
pub fn integrate(
    field: impl Fn(&Tensor) -> Result<Tensor>,
    x: &Tensor,
    time: f64,
    steps: usize,
) -> Result<Tensor> {
    if steps == 0 {
        candle_core::bail!("rk4 needs at least one step");
    }
    let third = (1.0f64 / 3.0) as f32 as f64;
    let h = time / steps as f64;
    let grid = |i: usize| if i == steps { time } else { i as f64 * h };
    let mut x = x.clone();
    for i in 0..steps {
        let dt = (grid(i + 1) - grid(i)) as f32 as f64;
        let k1 = field(&x)?;
        let k2 = field(&(&x + (&k1 * (dt * third))?)?)?;
        let k3 = field(&(&x + ((&k2 - (&k1 * third)?)? * dt)?)?)?;
        let k4 = field(&(&x + (((&k1 - &k2)? + &k3)? * dt)?)?)?;
        let increment = ((((&k2 + &k3)? * 3.0)? + (&k1 + &k4)?)? * (dt * 0.125))?;
        x = (x + increment)?;
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn matches_the_inference_solver_and_the_exact_solution() {
        // dx/dt = -x: exact x(t) = x0 e^{-t}; RK4's error at h = 0.1 is ~1e-7.
        let x0 = Tensor::new(&[[1.0f32, -2.0, 0.5]], &Device::Cpu).unwrap();
        let x = integrate(|x| x.neg(), &x0, 0.2, 2)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let e = (-0.2f32).exp();
        for (got, want) in x.iter().zip([e, -2.0 * e, 0.5 * e]) {
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        }
        let mut state = vec![1.0f32, -2.0, 0.5];
        struct Decay;
        impl crate::ode::VectorField for Decay {
            fn dim(&self) -> usize {
                3
            }
            fn eval(&mut self, s: &[f32], out: &mut [f32]) {
                for (o, v) in out.iter_mut().zip(s) {
                    *o = -v;
                }
            }
        }
        crate::ode::solve(
            &mut Decay,
            &mut state,
            0.0,
            0.2,
            &crate::ode::Method::Rk4 { steps: 2 },
        )
        .unwrap();
        for (got, want) in x.iter().zip(&state) {
            assert!((got - want).abs() < 1e-6, "{got} vs inference {want}");
        }
    }
}
