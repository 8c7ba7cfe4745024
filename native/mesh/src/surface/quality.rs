//! Triangle quality as a soft body sees it: the smallest corner angles and the spread of
//! edge lengths. Slivers (a corner under 10°) make stiff, unstable springs.
use serde::Serialize;

use crate::mesh::Mesh;

#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct TriangleQuality {
    /// Smallest corner angle over all faces, degrees.
    pub min_angle_deg: f64,
    /// Mean over faces of each face's smallest angle, degrees (60 for equilateral).
    pub mean_min_angle_deg: f64,
    /// Share of faces with a corner under 10°.
    pub share_under_10_deg: f64,
    pub edge_min: f64,
    pub edge_max: f64,
    pub edge_mean: f64,
}

/// Quality of `mesh`'s faces. Contract: valid indices; zero-area faces count as 0°; an
/// empty mesh gives zeros.
pub fn triangle_quality(mesh: &Mesh) -> TriangleQuality {
    let (mut min_angle, mut sum_min, mut slivers) = (180.0f64, 0.0f64, 0usize);
    let (mut edge_min, mut edge_max, mut edge_sum, mut edges) = (f64::INFINITY, 0.0f64, 0.0f64, 0usize);
    for f in 0..mesh.face_count() {
        let c = mesh.corners(f).map(|p| p.as_dvec3());
        let mut smallest = 180.0f64;
        for k in 0..3 {
            let (u, v) = (c[(k + 1) % 3] - c[k], c[(k + 2) % 3] - c[k]);
            let angle = if u.length() > 0.0 && v.length() > 0.0 { u.angle_between(v).to_degrees() } else { 0.0 };
            smallest = smallest.min(angle);
            let length = u.length();
            edge_min = edge_min.min(length);
            edge_max = edge_max.max(length);
            edge_sum += length;
            edges += 1;
        }
        min_angle = min_angle.min(smallest);
        sum_min += smallest;
        if smallest < 10.0 {
            slivers += 1;
        }
    }
    let faces = mesh.face_count();
    if faces == 0 {
        return TriangleQuality {
            min_angle_deg: 0.0,
            mean_min_angle_deg: 0.0,
            share_under_10_deg: 0.0,
            edge_min: 0.0,
            edge_max: 0.0,
            edge_mean: 0.0,
        };
    }
    TriangleQuality {
        min_angle_deg: min_angle,
        mean_min_angle_deg: sum_min / faces as f64,
        share_under_10_deg: slivers as f64 / faces as f64,
        edge_min,
        edge_max,
        // Each interior edge is counted from both faces: the mean is per face side.
        edge_mean: edge_sum / edges as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icosphere::icosphere;
    use glam::Vec3;

    #[test]
    fn an_icosphere_has_no_slivers_and_a_needle_is_one() {
        let q = triangle_quality(&icosphere(3).unwrap());
        assert!(q.min_angle_deg > 45.0 && q.share_under_10_deg == 0.0, "{q:?}");
        let needle = Mesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::new(0.5, 0.01, 0.0)], vec![[0, 1, 2]]);
        let q = triangle_quality(&needle);
        assert!(q.min_angle_deg < 2.0 && q.share_under_10_deg == 1.0, "{q:?}");
    }
}
