//! The NMF dynamics `ODEFunc` (docs/nmf-architecture.md §1.3), autonomous:
//! `p = relu(l1 x)`, `s = tanh(cond z)`, `h = p ⊙ s`, `h = relu(l2 h) + h`,
//! `h = relu(l3 h) + h`, `v = tanh(l4 h)`.
//!
//! z is constant during a solve, so `s` is computed once per shape ([`OdeFunc::condition`])
//! and only the 3-D positions are integrated. The candle path here is the reference (and
//! what training differentiates through); inference runs the fused kernel
//! ([`crate::kernel::FusedDynamics`]) on the weights from [`OdeFunc::weights`].
use candle_core::{Module, Result, Tensor, D};
use candle_nn::{linear, Linear, VarBuilder};

use crate::kernel::OdeFuncWeights;

#[derive(Debug, Clone)]
pub struct OdeFunc {
    l1: Linear,
    cond: Linear,
    l2: Linear,
    l3: Linear,
    l4: Linear,
    hidden: usize,
    latent: usize,
}

impl OdeFunc {
    pub fn new(hidden: usize, latent: usize, vb: VarBuilder) -> Result<Self> {
        Ok(OdeFunc {
            l1: linear(3, hidden, vb.pp("l1"))?,
            cond: linear(latent, hidden, vb.pp("cond"))?,
            l2: linear(hidden, hidden, vb.pp("l2"))?,
            l3: linear(hidden, hidden, vb.pp("l3"))?,
            l4: linear(hidden, 3, vb.pp("l4"))?,
            hidden,
            latent,
        })
    }

    pub fn latent(&self) -> usize {
        self.latent
    }

    /// The shape conditioning `s = tanh(cond(z))`, [1, hidden], for a code of [1, latent].
    pub fn shape_condition(&self, code: &Tensor) -> Result<Tensor> {
        self.cond.forward(code)?.tanh()
    }

    /// The field at positions `x` ([N, 3]) for a precomputed conditioning `s` ([1, hidden]).
    pub fn velocity(&self, x: &Tensor, s: &Tensor) -> Result<Tensor> {
        let h = self.l1.forward(x)?.relu()?.broadcast_mul(s)?;
        let h = (self.l2.forward(&h)?.relu()? + &h)?;
        let h = (self.l3.forward(&h)?.relu()? + &h)?;
        self.l4.forward(&h)?.tanh()
    }

    /// This dynamics bound to one shape code ([1, latent]): a `Module` on [N, 3].
    pub fn condition(&self, code: &Tensor) -> Result<ConditionedOdeFunc<'_>> {
        Ok(ConditionedOdeFunc { func: self, s: self.shape_condition(code)? })
    }

    /// Whether any weight is a variable (`candle_core::Var`, e.g. from a training `VarMap`),
    /// whose values can change after this function was built.
    pub fn has_variables(&self) -> bool {
        [&self.l1, &self.cond, &self.l2, &self.l3, &self.l4]
            .iter()
            .any(|l| l.weight().is_variable() || l.bias().is_some_and(|b| b.is_variable()))
    }

    /// Weights in torch Linear layout, for the fused CPU kernel.
    pub fn weights(&self) -> Result<OdeFuncWeights> {
        let flat = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
        let w = |l: &Linear| flat(l.weight());
        let b = |l: &Linear| match l.bias() {
            Some(b) => flat(b),
            None => candle_core::bail!("odefunc layer without bias"),
        };
        Ok(OdeFuncWeights {
            hidden: self.hidden,
            latent: self.latent,
            l1_w: w(&self.l1)?,
            l1_b: b(&self.l1)?,
            cond_w: w(&self.cond)?,
            cond_b: b(&self.cond)?,
            l2_w: w(&self.l2)?,
            l2_b: b(&self.l2)?,
            l3_w: w(&self.l3)?,
            l3_b: b(&self.l3)?,
            l4_w: w(&self.l4)?,
            l4_b: b(&self.l4)?,
        })
    }
}

impl Module for OdeFunc {
    /// The official form on the concatenated state `[x | z]` ([N, 3 + latent]): returns
    /// `[v | 0]`, the latent part having zero derivative. Costs `cond` on every row; the
    /// solvers use [`ConditionedOdeFunc`] instead, which is the same mathematics.
    fn forward(&self, xz: &Tensor) -> Result<Tensor> {
        let x = xz.narrow(D::Minus1, 0, 3)?;
        let z = xz.narrow(D::Minus1, 3, self.latent)?;
        let p = self.l1.forward(&x)?.relu()?;
        let s = self.cond.forward(&z)?.tanh()?;
        let h = (p * s)?;
        let h = (self.l2.forward(&h)?.relu()? + &h)?;
        let h = (self.l3.forward(&h)?.relu()? + &h)?;
        let v = self.l4.forward(&h)?.tanh()?;
        Tensor::cat(&[v, z.zeros_like()?], D::Minus1)
    }
}

/// [`OdeFunc`] with `s = tanh(cond(z))` fixed for one shape.
#[derive(Debug, Clone)]
pub struct ConditionedOdeFunc<'a> {
    func: &'a OdeFunc,
    s: Tensor,
}

impl Module for ConditionedOdeFunc<'_> {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.func.velocity(x, &self.s)
    }
}
