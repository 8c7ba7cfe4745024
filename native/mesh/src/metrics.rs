//! The paper's geometric metrics, computed as the official evaluation computes them
//! (`evaluation/tools.py` `compute_geometric_metrics_points`, docs/metrics.md §1):
//!
//! - ground truth: points and normals, centred on their mean and divided by their largest
//!   norm (unit sphere);
//! - prediction: the mesh is centred on the mean of surface samples and divided by its
//!   largest *vertex* norm (after centring), then `samples` points with face normals are
//!   drawn uniformly by area;
//! - Chamfer-L2: mean squared nearest-neighbour distance pred→GT plus GT→pred (raw; the
//!   tables multiply by 10³);
//! - normal consistency: mean cosine between each point's normal and its nearest
//!   neighbour's, averaged over both directions (signed, and `|cos|` as the official
//!   `AbsNormalConsistency`);
//! - precision / recall / F-score at a (non-squared) distance threshold, 0.01 = 1% of the
//!   unit radius.
//!
//! Documented differences from the official code: the official GT is 10 000 indices drawn
//! with replacement (no seed) from the stored points; here every stored point is used
//! (the data set stores exactly 10 000), so the metric is deterministic. Prediction samples
//! use a fixed seed instead of PyTorch3D's unseeded sampler.
use crate::mesh::{Mesh, PointCloud};
use crate::sample::sample_surface;
use crate::{MeshError, Result, Vec3};
use serde::Serialize;

/// The official number of samples per side.
pub const PAPER_SAMPLES: usize = 10_000;
/// F-score threshold: 1% of the unit sphere's radius.
pub const PAPER_F_THRESHOLD: f32 = 0.01;

/// A static 3-d tree over points (median splits), for exact nearest-neighbour queries.
pub struct KdTree {
    points: Vec<Vec3>,
    /// Point indices in tree order: node `[lo, hi)` has its splitting point at the middle.
    order: Vec<u32>,
}

impl KdTree {
    pub fn new(points: &[Vec3]) -> KdTree {
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        Self::build(points, &mut order, 0);
        KdTree { points: points.to_vec(), order }
    }

    fn build(points: &[Vec3], order: &mut [u32], depth: usize) {
        if order.len() <= 1 {
            return;
        }
        let axis = depth % 3;
        let mid = order.len() / 2;
        order.select_nth_unstable_by(mid, |&a, &b| {
            points[a as usize][axis].total_cmp(&points[b as usize][axis])
        });
        let (left, right) = order.split_at_mut(mid);
        Self::build(points, left, depth + 1);
        Self::build(points, &mut right[1..], depth + 1);
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Index and squared distance of the nearest point to `q` (None for an empty tree).
    pub fn nearest(&self, q: Vec3) -> Option<(usize, f32)> {
        if self.points.is_empty() {
            return None;
        }
        let mut best = (0usize, f32::INFINITY);
        self.search(q, 0, self.order.len(), 0, &mut best);
        Some(best)
    }

    fn search(&self, q: Vec3, lo: usize, hi: usize, depth: usize, best: &mut (usize, f32)) {
        if lo >= hi {
            return;
        }
        let mid = lo + (hi - lo) / 2;
        let index = self.order[mid] as usize;
        let p = self.points[index];
        let d = (p - q).length_squared();
        if d < best.1 {
            *best = (index, d);
        }
        let axis = depth % 3;
        let delta = q[axis] - p[axis];
        let (near, far) = if delta < 0.0 { ((lo, mid), (mid + 1, hi)) } else { ((mid + 1, hi), (lo, mid)) };
        self.search(q, near.0, near.1, depth + 1, best);
        if delta * delta < best.1 {
            self.search(q, far.0, far.1, depth + 1, best);
        }
    }
}

#[derive(Serialize, Clone, Copy, Debug, PartialEq)]
pub struct GeometricMetrics {
    /// Raw Chamfer-L2 (squared distances, both directions summed); tables show ×10³.
    pub chamfer_l2: f64,
    /// Signed normal consistency (inside-out faces count against it).
    pub normal_consistency: f64,
    /// The official `AbsNormalConsistency` (|cos|).
    pub abs_normal_consistency: f64,
    /// Fraction of predicted points within the threshold of the GT, and the converse.
    pub precision: f64,
    pub recall: f64,
    pub fscore: f64,
    pub threshold: f32,
}

/// One direction: mean squared distance, mean cosine, mean |cos|, fraction within `threshold`.
fn one_way(from: &PointCloud, to: &PointCloud, tree: &KdTree, threshold: f32) -> (f64, f64, f64, f64) {
    let (mut d2, mut cos, mut abs_cos, mut within) = (0.0f64, 0.0f64, 0.0f64, 0usize);
    let limit = threshold * threshold;
    for (i, &p) in from.positions.iter().enumerate() {
        let (j, d) = tree.nearest(p).expect("non-empty target");
        d2 += d as f64;
        if d <= limit {
            within += 1;
        }
        if let (Some(a), Some(b)) = (&from.normals, &to.normals) {
            let c = a[i].normalize_or_zero().dot(b[j].normalize_or_zero()) as f64;
            cos += c;
            abs_cos += c.abs();
        }
    }
    let n = from.positions.len() as f64;
    (d2 / n, cos / n, abs_cos / n, within as f64 / n)
}

/// Chamfer, normal consistency and F-score between two clouds already in the same frame.
/// Both must be non-empty; normal consistency is 0 unless both carry normals.
pub fn compare_clouds(predicted: &PointCloud, truth: &PointCloud, threshold: f32) -> Result<GeometricMetrics> {
    if predicted.positions.is_empty() || truth.positions.is_empty() {
        return Err(MeshError::Invalid(format!(
            "metrics need points on both sides (predicted {}, ground truth {})",
            predicted.positions.len(),
            truth.positions.len()
        )));
    }
    for (name, cloud) in [("predicted", predicted), ("ground truth", truth)] {
        if let Some(n) = &cloud.normals {
            if n.len() != cloud.positions.len() {
                return Err(MeshError::Invalid(format!(
                    "{name} cloud has {} normals for {} points",
                    n.len(),
                    cloud.positions.len()
                )));
            }
        }
    }
    let truth_tree = KdTree::new(&truth.positions);
    let predicted_tree = KdTree::new(&predicted.positions);
    let (d_pt, c_pt, a_pt, precision) = one_way(predicted, truth, &truth_tree, threshold);
    let (d_tp, c_tp, a_tp, recall) = one_way(truth, predicted, &predicted_tree, threshold);
    let fscore = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    Ok(GeometricMetrics {
        chamfer_l2: d_pt + d_tp,
        normal_consistency: 0.5 * (c_pt + c_tp),
        abs_normal_consistency: 0.5 * (a_pt + a_tp),
        precision,
        recall,
        fscore,
        threshold,
    })
}

/// Centre on the mean and divide by the largest norm (the official GT normalisation).
pub fn normalise_to_unit_sphere(cloud: &PointCloud) -> Result<PointCloud> {
    if cloud.positions.is_empty() {
        return Err(MeshError::Invalid("an empty point cloud cannot be normalised".into()));
    }
    let mean = cloud.positions.iter().fold(Vec3::ZERO, |a, &p| a + p) / cloud.positions.len() as f32;
    let radius = cloud.positions.iter().map(|&p| (p - mean).length()).fold(0.0f32, f32::max);
    if !(radius.is_finite() && radius > 0.0) {
        return Err(MeshError::Invalid(format!("point cloud radius {radius} (all points coincide or are not finite)")));
    }
    Ok(PointCloud {
        positions: cloud.positions.iter().map(|&p| (p - mean) / radius).collect(),
        normals: cloud.normals.clone(),
    })
}

/// The official prediction normalisation and sampling: centre on the mean of `samples`
/// surface points, divide by the largest vertex norm, then draw `samples` points with face
/// normals (seeded).
pub fn sample_prediction(mesh: &Mesh, samples: usize, seed: u64) -> Result<PointCloud> {
    mesh.validate()?;
    let first = sample_surface(mesh, samples, seed);
    if first.positions.is_empty() {
        return Err(MeshError::Invalid("the predicted mesh has no surface area to sample".into()));
    }
    let centre = first.positions.iter().fold(Vec3::ZERO, |a, &p| a + p) / first.positions.len() as f32;
    let radius = mesh.positions.iter().map(|&p| (p - centre).length()).fold(0.0f32, f32::max);
    if !(radius.is_finite() && radius > 0.0) {
        return Err(MeshError::Invalid(format!("predicted mesh radius {radius}")));
    }
    let unit = Mesh::new(mesh.positions.iter().map(|&p| (p - centre) / radius).collect(), mesh.triangles.clone());
    Ok(sample_surface(&unit, samples, seed ^ 0x5A3B_1E5))
}

/// The paper's geometric metrics of `mesh` against ground-truth points with normals
/// (any frame: both sides are normalised as the official code does).
pub fn geometric_metrics(mesh: &Mesh, truth: &PointCloud, samples: usize, seed: u64) -> Result<GeometricMetrics> {
    let truth = normalise_to_unit_sphere(truth)?;
    let predicted = sample_prediction(mesh, samples, seed)?;
    compare_clouds(&predicted, &truth, PAPER_F_THRESHOLD)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icosphere::icosphere;
    use crate::rng::SplitMix64;

    fn sphere_cloud(radius: f32, n: usize, seed: u64) -> PointCloud {
        let mut rng = SplitMix64::new(seed);
        let mut positions = Vec::with_capacity(n);
        let mut normals = Vec::with_capacity(n);
        while positions.len() < n {
            let d = Vec3::new(rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0));
            let l = d.length();
            if l > 0.05 && l <= 1.0 {
                positions.push(d / l * radius);
                normals.push(d / l);
            }
        }
        PointCloud { positions, normals: Some(normals) }
    }

    #[test]
    fn kd_tree_matches_brute_force() {
        let cloud = sphere_cloud(1.0, 500, 3).positions;
        let queries = sphere_cloud(1.3, 200, 4).positions;
        let tree = KdTree::new(&cloud);
        for q in queries {
            let brute = cloud.iter().map(|&p| (p - q).length_squared()).fold(f32::INFINITY, f32::min);
            assert_eq!(tree.nearest(q).unwrap().1, brute);
        }
        assert!(KdTree::new(&[]).nearest(Vec3::ZERO).is_none());
    }

    #[test]
    fn identical_clouds_give_zero_chamfer_and_perfect_scores() {
        let a = sphere_cloud(1.0, 2000, 1);
        let m = compare_clouds(&a, &a, PAPER_F_THRESHOLD).unwrap();
        assert_eq!(m.chamfer_l2, 0.0);
        assert_eq!(m.fscore, 1.0);
        assert!((m.normal_consistency - 1.0).abs() < 1e-6);
    }

    /// Concentric spheres of radii 1 and r: every nearest neighbour is (almost) radial, so
    /// each direction's mean squared distance tends to (1 - r)², Chamfer to 2(1 - r)², and
    /// with a gap above the threshold the F-score is 0 while NC stays 1.
    #[test]
    fn concentric_spheres_have_the_analytic_chamfer() {
        let r = 0.9f32;
        let inner = sphere_cloud(r, 20_000, 7);
        let outer = sphere_cloud(1.0, 20_000, 8);
        let m = compare_clouds(&inner, &outer, PAPER_F_THRESHOLD).unwrap();
        let expected = 2.0 * (1.0 - r as f64).powi(2);
        assert!((m.chamfer_l2 - expected).abs() < 0.05 * expected, "{} vs {expected}", m.chamfer_l2);
        assert_eq!(m.fscore, 0.0);
        assert!(m.normal_consistency > 0.99);
        // Flipped normals: NC −1, |NC| still 1.
        let flipped = PointCloud {
            positions: inner.positions.clone(),
            normals: inner.normals.as_ref().map(|n| n.iter().map(|&v| -v).collect()),
        };
        let f = compare_clouds(&flipped, &outer, PAPER_F_THRESHOLD).unwrap();
        assert!(f.normal_consistency < -0.99 && f.abs_normal_consistency > 0.99);
    }

    /// A fine icosphere against exact sphere points at another scale and position: after
    /// both normalisations only the sampling gap is left. Two independent 10,000-point
    /// samples of the unit sphere are ~0.035 apart, so Chamfer is ~1e-3, not 0, and the
    /// F-score is measured at 5% here (at 1% it is dominated by that spacing).
    #[test]
    fn a_mesh_of_the_same_sphere_at_another_scale_scores_nearly_perfectly() {
        let sphere = icosphere(5).unwrap();
        let scaled = Mesh::new(sphere.positions.iter().map(|&p| p * 3.0 + Vec3::new(1.0, 2.0, 3.0)).collect(), sphere.triangles.clone());
        let truth = sphere_cloud(0.5, PAPER_SAMPLES, 9);
        let m = geometric_metrics(&scaled, &truth, PAPER_SAMPLES, 1).unwrap();
        assert!(m.chamfer_l2 < 2e-3, "{}", m.chamfer_l2);
        assert!(m.normal_consistency > 0.99, "{}", m.normal_consistency);
        let unit_truth = normalise_to_unit_sphere(&truth).unwrap();
        let loose = compare_clouds(&sample_prediction(&scaled, PAPER_SAMPLES, 1).unwrap(), &unit_truth, 0.05).unwrap();
        assert!(loose.fscore > 0.99, "{}", loose.fscore);
        // A sphere of half the size inside it (not normalised away: compared directly).
        let half = PointCloud { positions: unit_truth.positions.iter().map(|&p| p * 0.5).collect(), normals: unit_truth.normals.clone() };
        assert!(compare_clouds(&half, &unit_truth, 0.01).unwrap().chamfer_l2 > 0.4);
        let empty = PointCloud::default();
        assert!(compare_clouds(&truth, &empty, 0.01).unwrap_err().to_string().contains("ground truth 0"));
    }
}
