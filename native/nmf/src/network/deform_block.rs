//! `DeformBlock` (docs/nmf-architecture.md §1.5): two NODE blocks in sequence, `l1` then `l2`,
//! each integrated over [0, time] with its own dynamics.
use candle_nn::VarBuilder;

use crate::network::node_block::NodeBlock;

#[derive(Debug, Clone)]
pub struct DeformBlock {
    l1: NodeBlock,
    l2: NodeBlock,
}

impl DeformBlock {
    pub fn new(hidden: usize, latent: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(DeformBlock { l1: NodeBlock::new(hidden, latent, vb.pp("l1"))?, l2: NodeBlock::new(hidden, latent, vb.pp("l2"))? })
    }

    /// The two node blocks in the order they run.
    pub fn blocks(&self) -> [&NodeBlock; 2] {
        [&self.l1, &self.l2]
    }
}
