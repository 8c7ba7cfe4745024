//! [`TargetCloud`]: the points a refinement pulls its mesh onto, with a nearest-point
//! search and a local plane per point.
//!
//! The plane (centroid and least-variance direction of the point's [`PLANE_NEIGHBOURS`]
//! nearest points, i.e. PCA) is what makes the mesh → cloud pull denoise: a vertex near
//! the surface is moved onto the plane fitted to the points around its nearest point,
//! along the plane's normal only, instead of onto one noisy sample. Far from the points
//! (more than [`PLANE_REACH`] plane radii) a plane says little, and the pull goes to the
//! nearest point itself.
//!
//! Very large clouds are subsampled (a fixed-seed draw): a flow step needs both
//! directions of nearest neighbours, and a million points add no detail at the face
//! budgets a flow runs at.
use glam::{Mat3, Vec3};
use rayon::prelude::*;

use crate::error::{MeshError, Result};
use crate::kdtree::KdTree;
use crate::rng::SplitMix64;

/// Points kept for the flow; above this count a uniform random subset is used.
pub const MAX_TARGET_POINTS: usize = 200_000;
/// Neighbours of a point that its local plane is fitted to.
pub const PLANE_NEIGHBOURS: usize = 12;
/// A vertex farther than this many plane radii from its nearest point's plane centre is
/// pulled to the point, not the plane.
pub const PLANE_REACH: f32 = 3.0;

/// A point's local plane: centroid, unit normal (unoriented), and radius (distance to the
/// farthest of the neighbours it was fitted to).
#[derive(Debug, Clone, Copy)]
struct Plane {
    centre: Vec3,
    normal: Vec3,
    radius: f32,
}

pub struct TargetCloud {
    points: Vec<Vec3>,
    planes: Vec<Plane>,
    tree: KdTree,
    spacing: f32,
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
        let points: Vec<Vec3> = if points.len() > MAX_TARGET_POINTS {
            let mut order: Vec<u32> = (0..points.len() as u32).collect();
            SplitMix64::new(seed).shuffle(&mut order);
            order.truncate(MAX_TARGET_POINTS);
            order.sort_unstable();
            order.iter().map(|&i| points[i as usize]).collect()
        } else {
            points.to_vec()
        };
        let tree = KdTree::new(&points)?;
        let neighbours = tree.k_nearest_batch(&points, PLANE_NEIGHBOURS + 1);
        let planes: Vec<Plane> = (0..points.len())
            .into_par_iter()
            .map(|i| fit_plane(&points, neighbours.indices_of(i), neighbours.dist2_of(i)))
            .collect();
        // Median distance to the nearest other point: the cloud's spacing.
        let mut nearest: Vec<f32> =
            (0..points.len()).map(|i| neighbours.dist2_of(i).get(1).copied().unwrap_or(0.0).sqrt()).collect();
        let middle = nearest.len() / 2;
        let spacing = *nearest.select_nth_unstable_by(middle, f32::total_cmp).1;
        Ok(TargetCloud { points, planes, tree, spacing })
    }

    pub fn points(&self) -> &[Vec3] {
        &self.points
    }

    /// Median distance from a point to its nearest other point.
    pub fn spacing(&self) -> f32 {
        self.spacing
    }

    /// Where the mesh → cloud pull moves `q`: onto the local plane of its nearest point
    /// when within reach of it, else to that point; and the squared distance from `q` to
    /// its nearest point.
    #[inline]
    pub fn target(&self, q: Vec3) -> (Vec3, f32) {
        let (i, d2) = self.tree.nearest(q).expect("a target cloud is never empty");
        let plane = self.planes[i as usize];
        let off = q - plane.centre;
        let target = if off.length() <= PLANE_REACH * plane.radius && plane.normal != Vec3::ZERO {
            q - off.dot(plane.normal) * plane.normal
        } else {
            self.points[i as usize]
        };
        (target, d2)
    }
}

/// PCA plane of the points `indices` (the first is the point itself).
fn fit_plane(points: &[Vec3], indices: &[u32], dist2: &[f32]) -> Plane {
    let n = indices.len().max(1) as f32;
    let centre = indices.iter().map(|&j| points[j as usize]).sum::<Vec3>() / n;
    let mut covariance = Mat3::ZERO;
    for &j in indices {
        let d = points[j as usize] - centre;
        covariance += Mat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    let radius = dist2.last().copied().unwrap_or(0.0).sqrt();
    Plane { centre, normal: least_variance_direction(covariance), radius }
}

/// Unit eigenvector of the smallest eigenvalue of the symmetric positive semi-definite
/// `c`, by power iteration on `trace(c)·I − c` (whose largest eigenvector it is); zero when
/// `c` is zero (all points equal) so that the caller falls back to the point.
fn least_variance_direction(c: Mat3) -> Vec3 {
    let trace = c.x_axis.x + c.y_axis.y + c.z_axis.z;
    if !(trace > 0.0) {
        return Vec3::ZERO;
    }
    let shifted = Mat3::from_diagonal(Vec3::splat(trace)) - c;
    // Start away from any axis so that no eigenvector is missed by symmetry.
    let mut v = Vec3::new(0.577, 0.593, 0.561);
    for _ in 0..32 {
        let next = shifted * v;
        let length = next.length();
        if !(length > 0.0) {
            return Vec3::ZERO;
        }
        v = next / length;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planes_of_a_noisy_flat_patch_point_along_z_and_pull_only_along_z() {
        let mut rng = SplitMix64::new(5);
        let points: Vec<Vec3> =
            (0..4000).map(|_| Vec3::new(rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(0.01))).collect();
        let cloud = TargetCloud::new(&points, 0).unwrap();
        let aligned = cloud.planes.iter().filter(|p| p.normal.z.abs() > 0.9).count();
        assert!(aligned > 3800, "{aligned} of 4000 planes face z");
        let (target, _) = cloud.target(Vec3::new(0.3, -0.2, 0.02));
        assert!((target.x - 0.3).abs() < 0.01 && (target.y + 0.2).abs() < 0.01 && target.z.abs() < 0.006, "{target}");
        // Far away, the pull goes to the nearest point itself.
        let (far, _) = cloud.target(Vec3::new(5.0, 0.0, 0.0));
        assert!(points.contains(&far));
        assert!(cloud.spacing() > 0.005 && cloud.spacing() < 0.05, "{}", cloud.spacing());
    }
}
