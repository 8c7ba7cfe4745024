//! `NODEBlock` (docs/nmf-architecture.md §1.4): integrates its dynamics over t ∈ [0, time].
//! Two evaluators of the same field: the fused CPU kernel (inference) and candle
//! (the reference, and what a differentiable path builds on).
use std::sync::atomic::AtomicBool;

use candle_core::{Device, Module, Tensor};
use candle_nn::VarBuilder;

use crate::kernel::{FusedDynamics, OdeFuncWeights};
use crate::error::{NmfError, Result};
use crate::ode::{self, Method, OdeError, SolveStats, VectorField};
use crate::network::ode_func::{ConditionedOdeFunc, OdeFunc};

/// Which implementation evaluates the dynamics during a solve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Dynamics {
    /// The fused gemm kernel: cond(z) once, buffers reused, no allocation per evaluation.
    #[default]
    Fused,
    /// candle ops, one tensor per op: slow, kept as the reference implementation.
    Candle,
}

#[derive(Debug, Clone)]
pub struct NodeBlock {
    odefunc: OdeFunc,
    /// The same weights in the fused kernel's layout, copied once at load; `None` when the
    /// weights are variables (a model built from a training `VarMap`), whose values an
    /// optimiser changes in place after construction: each fused solve then copies them
    /// afresh, so it integrates the weights as they are now.
    fused_weights: Option<OdeFuncWeights>,
}

impl NodeBlock {
    pub fn new(hidden: usize, latent: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let odefunc = OdeFunc::new(hidden, latent, vb.pp("odefunc"))?;
        let fused_weights = if odefunc.has_variables() { None } else { Some(odefunc.weights()?) };
        Ok(NodeBlock { odefunc, fused_weights })
    }

    /// The block's dynamics, for the tensor (differentiable) solves of fitting and training.
    pub(crate) fn odefunc(&self) -> &OdeFunc {
        &self.odefunc
    }

    /// Flow `points` (flat N×3, row-major) in place from t = 0 to `time` for the shape code
    /// `code` (the latent vector, length `latent`); stops with [`NmfError::Cancelled`] once `cancel` is set,
    /// checked before every solver step (`ode::solve_until`), so that one long adaptive solve
    /// does not run to its end after the user asked to stop.
    pub fn integrate_until(
        &self,
        points: &mut [f32],
        code: &[f32],
        time: f64,
        method: &Method,
        dynamics: Dynamics,
        cancel: &AtomicBool,
    ) -> Result<SolveStats> {
        let cancelled = |e: OdeError| match e {
            OdeError::Cancelled { .. } => NmfError::Cancelled,
            other => other.into(),
        };
        if points.len() % 3 != 0 {
            return Err(NmfError::Input(format!("{} coordinates are not a whole number of points", points.len())));
        }
        if code.len() != self.odefunc.latent() {
            return Err(NmfError::Input(format!(
                "shape code has {} values, the network expects {}",
                code.len(),
                self.odefunc.latent()
            )));
        }
        let n_points = points.len() / 3;
        match dynamics {
            Dynamics::Fused => {
                let live;
                let weights = match &self.fused_weights {
                    Some(w) => w,
                    None => {
                        live = self.odefunc.weights()?;
                        &live
                    }
                };
                let mut field = FusedDynamics::try_new(weights, code, n_points).map_err(NmfError::Input)?;
                ode::solve_until(&mut field, points, 0.0, time, method, cancel).map_err(cancelled)
            }
            Dynamics::Candle => {
                let code = Tensor::from_slice(code, (1, code.len()), &Device::Cpu)?;
                let mut field = CandleField { func: self.odefunc.condition(&code)?, n_points, error: None };
                let solved = ode::solve_until(&mut field, points, 0.0, time, method, cancel);
                // A candle failure inside an evaluation surfaces as NaNs to the solver; report
                // the real cause first.
                if let Some(err) = field.error {
                    return Err(err.into());
                }
                solved.map_err(cancelled)
            }
        }
    }
}

/// The candle dynamics as a [`VectorField`] over a flat N×3 state.
struct CandleField<'a> {
    func: ConditionedOdeFunc<'a>,
    n_points: usize,
    error: Option<candle_core::Error>,
}

impl CandleField<'_> {
    fn try_eval(&self, state: &[f32], out: &mut [f32]) -> candle_core::Result<()> {
        let x = Tensor::from_slice(state, (self.n_points, 3), &Device::Cpu)?;
        let v = self.func.forward(&x)?.flatten_all()?.to_vec1::<f32>()?;
        out.copy_from_slice(&v);
        Ok(())
    }
}

impl VectorField for CandleField<'_> {
    fn dim(&self) -> usize {
        self.n_points * 3
    }

    fn eval(&mut self, state: &[f32], out: &mut [f32]) {
        if self.error.is_none() {
            if let Err(e) = self.try_eval(state, out) {
                self.error = Some(e);
            }
        }
        if self.error.is_some() {
            // `eval` cannot fail; NaN makes the solver stop at once with a non-finite state.
            out.fill(f32::NAN);
        }
    }
}
