//! What the template needs to know about the cloud before any grid exists: which points
//! are outliers, the sampling spacing, the noise, and whether the points can bound a
//! volume at all.
//!
//! * Duplicates: exact repeats are merged first (a scanner stitching passes repeats
//!   points; a spacing measured over repeats would be 0).
//! * Outliers: each point's mean distance to its [`OUTLIER_K`] nearest neighbours, `m`.
//!   A point is an outlier when `m > max(OUTLIER_MEDIANS · median, median + OUTLIER_MADS
//!   · 1.4826 · MAD)`: the median/MAD pair is the robust mean/deviation of the
//!   distribution, and the median floor keeps clean, very uniform samples (MAD near 0)
//!   from losing their sparser points. A clump of more than `OUTLIER_K` stray points is
//!   not an outlier by this rule; it becomes a small shell that the shell rule drops.
//! * Spacing `d`: the median nearest-neighbour distance of the kept points.
//! * Noise `σ`: the median over a sample of points of the root-mean-square residual to
//!   the least-squares plane of the point's [`NOISE_K`] neighbours (local PCA's smallest
//!   eigenvalue). On a clean surface it is a small fraction of `d` (curvature); noise
//!   along the normal adds to it directly.
//! * Degenerate clouds: all points equal, or all on a line or a plane to within a
//!   relative 1e-5 of the cloud's size, are rejected here with their own message; a
//!   plane with noise, or an open patch, is left to the field's volume rule.
use rayon::prelude::*;

use crate::error::{MeshError, Result};
use crate::kdtree::KdTree;
use crate::progress::Progress;
use crate::Vec3;

pub const OUTLIER_K: usize = 8;
pub const OUTLIER_MEDIANS: f32 = 4.0;
pub const OUTLIER_MADS: f32 = 8.0;
pub const NOISE_K: usize = 16;
/// Points whose neighbourhoods are fitted for the noise estimate (evenly strided).
const NOISE_SAMPLES: usize = 4_000;
/// Fewest distinct points a template is built from.
pub const MIN_POINTS: usize = 4;

/// The cloud after cleaning, with its measured scales.
pub struct CloudStats {
    /// Distinct, non-outlier points.
    pub points: Vec<Vec3>,
    pub duplicates: usize,
    pub outliers: usize,
    /// Median nearest-neighbour distance.
    pub spacing: f32,
    /// Median local plane-fit residual (RMS).
    pub noise: f32,
    /// Axis-aligned bounds of `points`.
    pub bounds: (Vec3, Vec3),
}

/// Cleans and measures `points`. Errors: a non-finite coordinate (naming the point),
/// fewer than [`MIN_POINTS`] distinct points, all points on one point, a line or a plane.
pub fn analyse(points: &[Vec3], progress: &Progress) -> Result<CloudStats> {
    if let Some((i, p)) = points.iter().enumerate().find(|(_, p)| !p.is_finite()) {
        return Err(MeshError::Invalid(format!("point {i} has a non-finite coordinate {p:?}")));
    }
    let distinct = distinct_points(points);
    let duplicates = points.len() - distinct.len();
    reject_degenerate(&distinct, points.len())?;
    progress.checkpoint()?;

    let tree = KdTree::new(&distinct)?;
    let neighbours = tree.k_nearest_batch(&distinct, OUTLIER_K + 1);
    let mean_distance: Vec<f32> = (0..distinct.len())
        .into_par_iter()
        .map(|i| {
            let d = &neighbours.dist2_of(i)[1..];
            d.iter().map(|d| d.sqrt()).sum::<f32>() / d.len().max(1) as f32
        })
        .collect();
    let median = median_of(mean_distance.clone());
    let mad = median_of(mean_distance.iter().map(|m| (m - median).abs()).collect());
    let limit = (OUTLIER_MEDIANS * median).max(median + OUTLIER_MADS * 1.4826 * mad);
    let kept: Vec<Vec3> =
        distinct.iter().zip(&mean_distance).filter(|(_, &m)| m <= limit).map(|(p, _)| *p).collect();
    let outliers = distinct.len() - kept.len();
    if kept.len() < MIN_POINTS {
        return Err(MeshError::NoClosedSurface(format!(
            "only {} points remain after removing {outliers} outliers",
            kept.len()
        )));
    }
    reject_degenerate(&kept, points.len())?;
    progress.checkpoint()?;

    // Nearest-neighbour distances of the kept points, from the rows already found (an
    // outlier can be a kept point's nearest neighbour only rarely; the median ignores it).
    let nn: Vec<f32> = (0..distinct.len())
        .into_par_iter()
        .filter(|&i| mean_distance[i] <= limit)
        .map(|i| neighbours.dist2_of(i)[1].sqrt())
        .collect();
    let spacing = median_of(nn);
    drop(neighbours);

    let tree = KdTree::new(&kept)?;
    let stride = (kept.len() / NOISE_SAMPLES).max(1);
    let sample: Vec<Vec3> = kept.iter().step_by(stride).copied().collect();
    let fits = tree.k_nearest_batch(&sample, NOISE_K);
    let residuals: Vec<f32> = (0..sample.len())
        .into_par_iter()
        .map(|i| plane_residual(fits.indices_of(i).iter().map(|&j| kept[j as usize])))
        .collect();
    let noise = median_of(residuals);
    let bounds = bounds_of(&kept);
    Ok(CloudStats { points: kept, duplicates, outliers, spacing, noise, bounds })
}

/// The points with exact repeats removed (first occurrence order is not kept).
fn distinct_points(points: &[Vec3]) -> Vec<Vec3> {
    // +0.0 and -0.0 are the same point: normalise the sign of zero before comparing bits.
    let key = |p: &Vec3| [p.x + 0.0, p.y + 0.0, p.z + 0.0].map(f32::to_bits);
    let mut keys: Vec<[u32; 3]> = points.par_iter().map(key).collect();
    keys.par_sort_unstable();
    keys.dedup();
    keys.into_iter().map(|k| Vec3::new(f32::from_bits(k[0]), f32::from_bits(k[1]), f32::from_bits(k[2]))).collect()
}

/// Errors for clouds with fewer than [`MIN_POINTS`] distinct points, or whose points all
/// lie on a point, a line or a plane (relative tolerance 1e-5 of the largest spread).
fn reject_degenerate(points: &[Vec3], given: usize) -> Result<()> {
    if points.len() == 1 && given > 1 {
        return Err(MeshError::NoClosedSurface(format!("all {given} points are the same point")));
    }
    if points.len() < MIN_POINTS {
        return Err(MeshError::NoClosedSurface(format!(
            "{} distinct points; a closed surface needs at least {MIN_POINTS} that are not coplanar",
            points.len()
        )));
    }
    let spreads = principal_spreads(points);
    let tolerance = 1e-5 * spreads[0];
    if spreads[0] <= 0.0 {
        return Err(MeshError::NoClosedSurface(format!("all {given} points are the same point")));
    }
    if spreads[1] <= tolerance {
        return Err(MeshError::NoClosedSurface("the points lie on a line".into()));
    }
    if spreads[2] <= tolerance {
        return Err(MeshError::NoClosedSurface("the points lie on a plane (a flat patch has no inside)".into()));
    }
    Ok(())
}

/// Standard deviations along the principal axes, largest first.
pub(crate) fn principal_spreads(points: &[Vec3]) -> [f32; 3] {
    let n = points.len() as f64;
    let mean = points.iter().fold([0f64; 3], |a, p| [a[0] + p.x as f64, a[1] + p.y as f64, a[2] + p.z as f64]);
    let mean = mean.map(|m| m / n);
    let mut c = [[0f64; 3]; 3];
    for p in points {
        let d = [p.x as f64 - mean[0], p.y as f64 - mean[1], p.z as f64 - mean[2]];
        for (i, row) in c.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += d[i] * d[j] / n;
            }
        }
    }
    let mut e = symmetric_eigenvalues(c);
    e.sort_by(|a, b| b.total_cmp(a));
    e.map(|v| v.max(0.0).sqrt() as f32)
}

/// RMS distance of `points` to their least-squares plane.
fn plane_residual(points: impl Iterator<Item = Vec3>) -> f32 {
    let points: Vec<Vec3> = points.collect();
    if points.len() < 3 {
        return 0.0;
    }
    let spreads = principal_spreads(&points);
    spreads[2]
}

/// Eigenvalues of a symmetric 3×3 matrix (closed form, Smith 1961).
fn symmetric_eigenvalues(a: [[f64; 3]; 3]) -> [f64; 3] {
    let p1 = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
    let q = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
    if p1 <= 1e-30 * (q * q).max(1e-300) {
        return [a[0][0], a[1][1], a[2][2]];
    }
    let p2 = (a[0][0] - q).powi(2) + (a[1][1] - q).powi(2) + (a[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let b = |i: usize, j: usize| (a[i][j] - if i == j { q } else { 0.0 }) / p;
    let det = b(0, 0) * (b(1, 1) * b(2, 2) - b(1, 2) * b(2, 1)) - b(0, 1) * (b(1, 0) * b(2, 2) - b(1, 2) * b(2, 0))
        + b(0, 2) * (b(1, 0) * b(2, 1) - b(1, 1) * b(2, 0));
    let r = (det / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let e1 = q + 2.0 * p * phi.cos();
    let e3 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    [e1, 3.0 * q - e1 - e3, e3]
}

/// Median (upper median for even counts); 0 for an empty list.
pub fn median_of(mut values: Vec<f32>) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f32::total_cmp).1
}

fn bounds_of(points: &[Vec3]) -> (Vec3, Vec3) {
    points.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &p| (lo.min(p), hi.max(p)))
}
