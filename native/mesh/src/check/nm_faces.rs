//! The paper's NM-Faces: pairs of faces adjacent across an edge whose normals point
//! against each other (negative dot product), as the official evaluation computes it
//! with trimesh's `face_adjacency`, which pairs the two faces of every two-face edge.
use rayon::prelude::*;

use super::topology::{EdgeTable, FORWARD};
use crate::mesh::Mesh;

/// Adjacent face pairs `[low, high]` with opposing normals, one per shared edge.
/// The normals are unnormalised cross products in f64, as only the sign matters.
pub fn find(mesh: &Mesh, edges: &EdgeTable) -> Vec<[u32; 2]> {
    let normal = |f: u32| {
        let [a, b, c] = mesh.triangles[f as usize].map(|v| mesh.positions[v as usize].as_dvec3());
        (b - a).cross(c - a)
    };
    let mut pairs: Vec<[u32; 2]> = (0..edges.len())
        .into_par_iter()
        .with_min_len(4096)
        .filter_map(|e| match edges.faces(e) {
            [a, b] => {
                let (a, b) = (a & !FORWARD, b & !FORWARD);
                (normal(a).dot(normal(b)) < 0.0).then_some([a.min(b), a.max(b)])
            }
            _ => None,
        })
        .collect();
    pairs.par_sort_unstable();
    pairs
}

/// Distinct faces appearing in `pairs`, sorted.
pub fn faces_of(pairs: &[[u32; 2]]) -> Vec<u32> {
    let mut faces: Vec<u32> = pairs.iter().flatten().copied().collect();
    faces.par_sort_unstable();
    faces.dedup();
    faces
}
