//! Triangle quality: how far each face is from a sliver, the property a soft body and a
//! cloth solver care about (a thin triangle makes a stiff, badly conditioned element).
//!
//! Per face the **minimum angle** (0° for a degenerate face, at most 60° for an equilateral
//! one) and the **edge ratio** (its longest edge over its shortest; 1 for equilateral,
//! infinite when an edge has zero length); over the mesh their distribution (minimum, low
//! percentiles, median, a histogram of the minimum angle), the share of faces with an angle
//! under 10°, and the ratio of the mesh's longest unique edge to its shortest.
//!
//! Percentiles come from a fine histogram (0.01° bins) filled in one parallel pass, not from
//! a sort: exact to 0.01°, and linear in the face count, so the checker's cost grows by one
//! cheap per-face pass.
use rayon::prelude::*;
use serde::Serialize;

use super::geometry::EdgeLengthStats;
use crate::mesh::Mesh;

/// Faces per parallel work unit.
const FACE_CHUNK: usize = 8192;
/// Width of the report's histogram bins of the minimum angle, degrees.
pub const HISTOGRAM_BIN_DEG: f64 = 5.0;
/// Bins of the report's histogram: 0–5°, 5–10°, …, 55–60°.
pub const HISTOGRAM_BINS: usize = 12;
/// A face with an angle under this many degrees is a sliver in [`TriangleQuality::under_10_deg_percent`].
pub const SLIVER_ANGLE_DEG: f64 = 10.0;
/// Resolution of the percentiles, degrees.
const FINE_BIN_DEG: f64 = 0.01;
const FINE_BINS: usize = 6000; // 60° / 0.01°
/// Edge-ratio percentiles are read from bins of ln(ratio) this wide (0.1% steps of the ratio).
const RATIO_LOG_BIN: f64 = 1e-3;
/// ln-ratio bins up to ratio e^16 ≈ 8.9e6; larger (and infinite) ratios fall in the last one.
const RATIO_BINS: usize = 16_000;

/// The triangle-quality part of a [`Report`](super::Report). Angles are in degrees.
/// All zero (and an empty histogram of zeros) for a mesh without faces.
#[derive(Serialize, Clone, Debug, Default, PartialEq)]
pub struct TriangleQuality {
    /// Smallest angle of any face.
    pub min_angle_deg: f64,
    /// Mean over faces of each face's minimum angle.
    pub mean_min_angle_deg: f64,
    /// 1st, 5th, 10th percentile and median of the faces' minimum angles (to 0.01°).
    pub min_angle_p1_deg: f64,
    pub min_angle_p5_deg: f64,
    pub min_angle_p10_deg: f64,
    pub min_angle_median_deg: f64,
    /// Faces per [`HISTOGRAM_BIN_DEG`]-wide bin of the minimum angle, from 0° up to 60°.
    pub min_angle_histogram: Vec<usize>,
    /// Faces with a minimum angle under [`SLIVER_ANGLE_DEG`].
    pub under_10_deg: usize,
    /// Those faces as a share of all faces, percent.
    pub under_10_deg_percent: f64,
    /// Median, 95th percentile and maximum over faces of longest edge / shortest edge (to
    /// 0.1%; null in JSON when infinite, i.e. a face has a zero-length edge).
    pub edge_ratio_median: f64,
    pub edge_ratio_p95: f64,
    pub edge_ratio_max: f64,
    /// The mesh's longest unique edge over its shortest (null in JSON when an edge has zero length).
    pub longest_over_shortest_edge: f64,
}

/// Minimum angle (degrees) and longest/shortest edge ratio of the triangle `a b c`.
///
/// Contract: finite corners. A face with a zero-length edge has angle 0 and ratio +∞; a
/// face whose corners are collinear but distinct has angle 0 and a finite ratio.
pub fn face_quality(a: glam::DVec3, b: glam::DVec3, c: glam::DVec3) -> (f64, f64) {
    let edges = [c - b, a - c, b - a]; // edge i is opposite corner i
    let lengths = edges.map(|e| e.length());
    let (mut shortest, mut longest) = (0, 0);
    for i in 1..3 {
        if lengths[i] < lengths[shortest] {
            shortest = i;
        }
        if lengths[i] > lengths[longest] {
            longest = i;
        }
    }
    let ratio = if lengths[shortest] > 0.0 { lengths[longest] / lengths[shortest] } else { f64::INFINITY };
    // The smallest angle is the one opposite the shortest edge; it lies between the other two
    // edges. atan2(|u × v|, u · v) is accurate for small angles, where acos of the cosine is not.
    let u = edges[(shortest + 1) % 3];
    let v = edges[(shortest + 2) % 3];
    let angle = if lengths[shortest] > 0.0 {
        // u and v run head to tail around the face; the interior angle is between u and −v.
        u.cross(v).length().atan2(-u.dot(v)).to_degrees()
    } else {
        0.0
    };
    (angle, ratio)
}

/// Per-worker accumulation of the fine histograms.
struct Tally {
    angles: Vec<u32>,
    ratios: Vec<u32>,
    min_angle: f64,
    max_ratio: f64,
    angle_sum: f64,
}

impl Tally {
    fn new() -> Self {
        Tally { angles: vec![0; FINE_BINS], ratios: vec![0; RATIO_BINS], min_angle: f64::INFINITY, max_ratio: 0.0, angle_sum: 0.0 }
    }

    fn add(mut self, (angle, ratio): (f64, f64)) -> Self {
        self.angles[((angle / FINE_BIN_DEG) as usize).min(FINE_BINS - 1)] += 1;
        let log_bin = if ratio.is_finite() { (ratio.max(1.0).ln() / RATIO_LOG_BIN) as usize } else { RATIO_BINS };
        self.ratios[log_bin.min(RATIO_BINS - 1)] += 1;
        self.min_angle = self.min_angle.min(angle);
        self.max_ratio = self.max_ratio.max(ratio);
        self.angle_sum += angle;
        self
    }

    fn merge(mut self, other: Tally) -> Self {
        self.angles.iter_mut().zip(&other.angles).for_each(|(a, b)| *a += b);
        self.ratios.iter_mut().zip(&other.ratios).for_each(|(a, b)| *a += b);
        self.min_angle = self.min_angle.min(other.min_angle);
        self.max_ratio = self.max_ratio.max(other.max_ratio);
        self.angle_sum += other.angle_sum;
        self
    }
}

/// The smallest bin index whose cumulative count reaches `q` of `total` (q in (0, 1]).
fn quantile_bin(bins: &[u32], total: usize, q: f64) -> usize {
    let rank = ((q * total as f64).ceil() as usize).max(1);
    let mut seen = 0usize;
    for (i, &n) in bins.iter().enumerate() {
        seen += n as usize;
        if seen >= rank {
            return i;
        }
    }
    bins.len() - 1
}

/// The triangle quality of every face of `mesh`; `edges` are the mesh's unique-edge
/// lengths (for the longest/shortest ratio).
///
/// Contract: `mesh` is validated (indices in range, finite coordinates).
pub fn measure(mesh: &Mesh, edges: &EdgeLengthStats) -> TriangleQuality {
    let faces = mesh.triangles.len();
    if faces == 0 {
        return TriangleQuality { min_angle_histogram: vec![0; HISTOGRAM_BINS], ..TriangleQuality::default() };
    }
    let tally = mesh
        .triangles
        .par_iter()
        .with_min_len(FACE_CHUNK)
        .map(|t| {
            let [a, b, c] = t.map(|v| mesh.positions[v as usize].as_dvec3());
            face_quality(a, b, c)
        })
        .fold(Tally::new, Tally::add)
        .reduce(Tally::new, Tally::merge);

    let per_coarse = (HISTOGRAM_BIN_DEG / FINE_BIN_DEG).round() as usize;
    let histogram: Vec<usize> =
        tally.angles.chunks(per_coarse).map(|c| c.iter().map(|&n| n as usize).sum()).collect();
    let under = (SLIVER_ANGLE_DEG / FINE_BIN_DEG).round() as usize;
    let under_10: usize = tally.angles[..under].iter().map(|&n| n as usize).sum();
    // A percentile is reported as the lower edge of its bin, so a mesh of equal faces reads
    // their exact angle (to the bin).
    let angle_at = |q: f64| quantile_bin(&tally.angles, faces, q) as f64 * FINE_BIN_DEG;
    let ratio_at = |q: f64| {
        let bin = quantile_bin(&tally.ratios, faces, q);
        if bin == RATIO_BINS - 1 && !tally.max_ratio.is_finite() {
            f64::INFINITY
        } else {
            (bin as f64 * RATIO_LOG_BIN).exp()
        }
    };
    TriangleQuality {
        min_angle_deg: tally.min_angle,
        mean_min_angle_deg: tally.angle_sum / faces as f64,
        min_angle_p1_deg: angle_at(0.01),
        min_angle_p5_deg: angle_at(0.05),
        min_angle_p10_deg: angle_at(0.10),
        min_angle_median_deg: angle_at(0.5),
        min_angle_histogram: histogram,
        under_10_deg: under_10,
        under_10_deg_percent: 100.0 * under_10 as f64 / faces as f64,
        edge_ratio_median: ratio_at(0.5),
        edge_ratio_p95: ratio_at(0.95),
        edge_ratio_max: tally.max_ratio,
        longest_over_shortest_edge: if edges.min > 0.0 { edges.max / edges.min } else { f64::INFINITY },
    }
}

#[cfg(test)]
mod tests {
    use glam::{DVec3, Vec3};

    use super::*;
    use crate::icosphere::icosphere;

    fn d(x: f64, y: f64, z: f64) -> DVec3 {
        DVec3::new(x, y, z)
    }

    #[test]
    fn equilateral_right_and_degenerate_faces() {
        let (a, r) = face_quality(d(0.0, 0.0, 0.0), d(1.0, 0.0, 0.0), d(0.5, 3f64.sqrt() / 2.0, 0.0));
        assert!((a - 60.0).abs() < 1e-9 && (r - 1.0).abs() < 1e-12, "{a} {r}");
        // A 1 × 2 right triangle: smallest angle atan(1/2), sides 1, 2, √5.
        let (a, r) = face_quality(d(0.0, 0.0, 0.0), d(2.0, 0.0, 0.0), d(0.0, 1.0, 0.0));
        assert!((a - 0.5f64.atan().to_degrees()).abs() < 1e-9, "{a}");
        assert!((r - 5f64.sqrt()).abs() < 1e-12, "{r}");
        // Corner order does not matter.
        let (a2, r2) = face_quality(d(0.0, 1.0, 0.0), d(0.0, 0.0, 0.0), d(2.0, 0.0, 0.0));
        assert!((a - a2).abs() < 1e-9 && (r - r2).abs() < 1e-12);
        // Collinear distinct corners: angle 0, finite ratio 2.
        let (a, r) = face_quality(d(0.0, 0.0, 0.0), d(1.0, 0.0, 0.0), d(2.0, 0.0, 0.0));
        assert_eq!(a, 0.0);
        assert!((r - 2.0).abs() < 1e-12);
        // Repeated corner: angle 0, infinite ratio.
        let (a, r) = face_quality(d(0.0, 0.0, 0.0), d(0.0, 0.0, 0.0), d(1.0, 0.0, 0.0));
        assert_eq!(a, 0.0);
        assert!(r.is_infinite());
        // A needle of 0.5°: the small angle is measured accurately.
        let t = 0.5f64.to_radians();
        let (a, _) = face_quality(d(0.0, 0.0, 0.0), d(1.0, 0.0, 0.0), d(t.cos(), t.sin(), 0.0));
        assert!((a - 0.5).abs() < 1e-9, "{a}");
    }

    #[test]
    fn distribution_of_a_mesh_with_known_slivers() {
        // 90 equilateral faces and 10 slivers of 2°, in separate (unconnected) triangles.
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for k in 0..100u32 {
            let x = 3.0 * k as f32;
            let apex = if k < 10 {
                let t = 2f32.to_radians();
                Vec3::new(x + t.cos(), t.sin(), 0.0)
            } else {
                Vec3::new(x + 0.5, 3f32.sqrt() / 2.0, 0.0)
            };
            positions.extend([Vec3::new(x, 0.0, 0.0), Vec3::new(x + 1.0, 0.0, 0.0), apex]);
            triangles.push([3 * k, 3 * k + 1, 3 * k + 2]);
        }
        let mesh = Mesh::new(positions, triangles);
        let q = measure(&mesh, &EdgeLengthStats { min: 0.5, max: 2.0, mean: 1.0 });
        assert_eq!(q.under_10_deg, 10);
        assert!((q.under_10_deg_percent - 10.0).abs() < 1e-12);
        assert!((q.min_angle_deg - 2.0).abs() < 1e-3, "{}", q.min_angle_deg);
        // p1, p5, p10 are slivers (the 10th of 100 faces is the last sliver); the median is equilateral.
        assert!((q.min_angle_p1_deg - 2.0).abs() <= 0.011, "{}", q.min_angle_p1_deg);
        assert!((q.min_angle_p10_deg - 2.0).abs() <= 0.011, "{}", q.min_angle_p10_deg);
        assert!((q.min_angle_median_deg - 60.0).abs() <= 0.011, "{}", q.min_angle_median_deg);
        assert_eq!(q.min_angle_histogram.len(), HISTOGRAM_BINS);
        assert_eq!(q.min_angle_histogram[0], 10);
        assert_eq!(q.min_angle_histogram[HISTOGRAM_BINS - 1], 90);
        assert_eq!(q.min_angle_histogram.iter().sum::<usize>(), 100);
        assert!((q.edge_ratio_median - 1.0).abs() < 2e-3, "{}", q.edge_ratio_median);
        assert!((q.longest_over_shortest_edge - 4.0).abs() < 1e-12);
    }

    #[test]
    fn icosphere_is_well_shaped_and_empty_mesh_is_zero() {
        let sphere = icosphere(3).expect("level 3");
        let q = measure(&sphere, &EdgeLengthStats { min: 1.0, max: 1.2, mean: 1.1 });
        assert_eq!(q.under_10_deg, 0);
        assert!(q.min_angle_deg > 45.0 && q.min_angle_deg <= 60.0, "{}", q.min_angle_deg);
        assert!(q.edge_ratio_max < 1.3, "{}", q.edge_ratio_max);
        let empty = measure(&Mesh::new(Vec::new(), Vec::new()), &EdgeLengthStats::default());
        assert_eq!(empty.min_angle_histogram, vec![0; HISTOGRAM_BINS]);
        assert_eq!(empty.under_10_deg_percent, 0.0);
    }
}
