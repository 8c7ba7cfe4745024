//! Triangle quality as a soft body sees it: the smallest angle of each triangle.
use serde::Serialize;

use crate::mesh::Mesh;

#[derive(Clone, Debug, Default, Serialize)]
pub struct TriangleQuality {
    /// Smallest angle of any triangle, degrees.
    pub min_angle_deg: f64,
    /// Mean over triangles of their smallest angle, degrees.
    pub mean_min_angle_deg: f64,
    /// Share of triangles with an angle under 10 degrees.
    pub share_under_10deg: f64,
    /// Shortest and longest edge, and their ratio.
    pub shortest_edge: f64,
    pub longest_edge: f64,
}

pub fn triangle_quality(mesh: &Mesh) -> TriangleQuality {
    if mesh.triangles.is_empty() {
        return TriangleQuality::default();
    }
    let (mut min, mut sum, mut under) = (f64::INFINITY, 0.0, 0usize);
    let (mut shortest, mut longest) = (f64::INFINITY, 0f64);
    for t in &mesh.triangles {
        let p = t.map(|v| mesh.positions[v as usize].as_dvec3());
        let mut smallest = f64::INFINITY;
        for c in 0..3 {
            let (u, w) = (p[(c + 1) % 3] - p[c], p[(c + 2) % 3] - p[c]);
            let angle = u.cross(w).length().atan2(u.dot(w)).to_degrees();
            smallest = smallest.min(angle);
            let e = u.length();
            shortest = shortest.min(e);
            longest = longest.max(e);
        }
        min = min.min(smallest);
        sum += smallest;
        if smallest < 10.0 {
            under += 1;
        }
    }
    let n = mesh.triangles.len() as f64;
    TriangleQuality {
        min_angle_deg: min,
        mean_min_angle_deg: sum / n,
        share_under_10deg: under as f64 / n,
        shortest_edge: shortest,
        longest_edge: longest,
    }
}
