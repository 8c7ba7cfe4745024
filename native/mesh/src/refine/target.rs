//! [`TargetCloud`]: the points a refinement pulls its mesh onto, with a nearest-point
//! search. Very large clouds are subsampled (a fixed-seed draw) because a flow step needs
//! both directions of nearest neighbours, and a million points add no detail at the face
//! budgets a flow runs at.
use glam::Vec3;

use crate::error::{MeshError, Result};
use crate::metrics::KdTree;
use crate::rng::SplitMix64;

/// Points kept for the flow; above this count a uniform random subset is used.
pub const MAX_TARGET_POINTS: usize = 200_000;

pub struct TargetCloud {
    points: Vec<Vec3>,
    tree: KdTree,
}

impl TargetCloud {
    /// The cloud `points` (at most [`MAX_TARGET_POINTS`] kept, drawn with `seed`). Errors:
    /// an empty cloud or a non-finite coordinate, named.
    pub fn new(points: &[Vec3], seed: u64) -> Result<TargetCloud> {
        if points.is_empty() {
            return Err(MeshError::Invalid("the point cloud is empty".into()));
        }
        if let Some(i) = points.iter().position(|p| !p.is_finite()) {
            return Err(MeshError::Invalid(format!("point {i} has a non-finite coordinate {:?}", points[i])));
        }
        let points = if points.len() > MAX_TARGET_POINTS {
            let mut order: Vec<u32> = (0..points.len() as u32).collect();
            SplitMix64::new(seed).shuffle(&mut order);
            order.truncate(MAX_TARGET_POINTS);
            order.sort_unstable();
            order.iter().map(|&i| points[i as usize]).collect()
        } else {
            points.to_vec()
        };
        let tree = KdTree::new(&points);
        Ok(TargetCloud { points, tree })
    }

    pub fn points(&self) -> &[Vec3] {
        &self.points
    }

    /// The nearest cloud point to `q` and the squared distance to it.
    #[inline]
    pub fn nearest(&self, q: Vec3) -> (Vec3, f32) {
        let (i, d2) = self.tree.nearest(q).expect("a target cloud is never empty");
        (self.points[i], d2)
    }
}
