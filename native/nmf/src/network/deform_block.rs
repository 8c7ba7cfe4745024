//! `DeformBlock` (docs/nmf-architecture.md §1.5): two NODE blocks in sequence, `l1` then `l2`,
//! each integrated over [0, time] with its own dynamics.
use candle_nn::VarBuilder;

use crate::error::Result;
use crate::network::node_block::{Dynamics, NodeBlock};
use crate::ode::{Method, SolveStats};

#[derive(Debug, Clone)]
pub struct DeformBlock {
    pub l1: NodeBlock,
    pub l2: NodeBlock,
}

impl DeformBlock {
    pub fn new(hidden: usize, latent: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(DeformBlock { l1: NodeBlock::new(hidden, latent, vb.pp("l1"))?, l2: NodeBlock::new(hidden, latent, vb.pp("l2"))? })
    }

    pub fn blocks(&self) -> [&NodeBlock; 2] {
        [&self.l1, &self.l2]
    }

    /// Flow `points` (flat N×3) through both blocks; one [`SolveStats`] per block.
    pub fn integrate(
        &self,
        points: &mut [f32],
        code: &[f32],
        time: f64,
        method: &Method,
        dynamics: Dynamics,
    ) -> Result<[SolveStats; 2]> {
        let first = self.l1.integrate(points, code, time, method, dynamics)?;
        let second = self.l2.integrate(points, code, time, method, dynamics)?;
        Ok([first, second])
    }
}
