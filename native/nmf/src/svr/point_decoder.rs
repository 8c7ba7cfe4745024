//! The authors' point decoder (`decoder = Sequential(Linear, ReLU, Linear, ReLU, Linear)`,
//! keys `decoder.{0,2,4}`): feature → P×3 points, centred at their mean.
use candle_core::{Module, Result, Tensor, D};
use candle_nn::{linear, Linear, VarBuilder};

#[derive(Debug, Clone)]
pub struct PointDecoder {
    fc0: Linear,
    fc2: Linear,
    fc4: Linear,
    points: usize,
}

impl PointDecoder {
    pub fn new(feature: usize, hidden: [usize; 2], points: usize, vb: VarBuilder) -> Result<Self> {
        Ok(PointDecoder {
            fc0: linear(feature, hidden[0], vb.pp("0"))?,
            fc2: linear(hidden[0], hidden[1], vb.pp("2"))?,
            fc4: linear(hidden[1], points * 3, vb.pp("4"))?,
            points,
        })
    }
}

impl Module for PointDecoder {
    /// `[B, feature]` → `[B, P, 3]`, each cloud centred (official: `points - points.mean(1)`).
    fn forward(&self, feature: &Tensor) -> Result<Tensor> {
        let x = self.fc0.forward(feature)?.relu()?;
        let x = self.fc2.forward(&x)?.relu()?;
        let x = self.fc4.forward(&x)?;
        let batch = x.dim(0)?;
        let points = x.reshape((batch, self.points, 3))?;
        points.broadcast_sub(&points.mean_keepdim(D::Minus2)?)
    }
}
