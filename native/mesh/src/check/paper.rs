//! The paper's manifoldness metrics, normalised as the official `worker.py` does
//! (docs/metrics.md §2): E is trimesh's `mesh.edges`
//! count, which is 3F (half-edges, not unique edges).
use serde::Serialize;

#[derive(Serialize, Clone, Copy, Debug, Default, PartialEq)]
pub struct PaperMetrics {
    /// Open3D non-manifold vertices / V × 10⁵.
    pub nm_vertices_1e5: f64,
    /// Open3D non-manifold edges with `allow_boundary_edges=False` / 3F × 10⁵.
    pub nm_edges_1e5: f64,
    /// NM-Faces pairs / 3F × 100.
    pub nm_faces_percent: f64,
    /// Self-intersecting pairs / F × 100: torch-mesh-isect's collision rows count
    /// one triangle per colliding pair.
    pub self_intersection_percent: f64,
}

pub fn metrics(vertices: usize, faces: usize, nm_vertices: usize, nm_edges_open3d: usize, nm_face_pairs: usize, intersecting_pairs: usize) -> PaperMetrics {
    let ratio = |count: usize, of: usize| if of == 0 { 0.0 } else { count as f64 / of as f64 };
    PaperMetrics {
        nm_vertices_1e5: ratio(nm_vertices, vertices) * 1e5,
        nm_edges_1e5: ratio(nm_edges_open3d, 3 * faces) * 1e5,
        nm_faces_percent: ratio(nm_face_pairs, 3 * faces) * 100.0,
        self_intersection_percent: ratio(intersecting_pairs, faces) * 100.0,
    }
}
