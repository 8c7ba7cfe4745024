//! Self-intersections: a BVH broad phase over face boxes and the exact narrow phase
//! of [`crate::triangle_intersection`]. Faces meeting beyond their shared corners
//! count (coplanar overlaps included); adjacent faces of a clean surface never do.
//! Exactly degenerate faces are left out (the degenerate check reports them).
use rayon::prelude::*;

use crate::bvh::Bvh;
use crate::mesh::Mesh;
use crate::predicates::TrianglePlane;
use crate::triangle_intersection::{nondegenerate_triangles_intersect, prepared_triangles_intersect};

use super::geometry::exactly_degenerate_mask;

/// Intersecting face pairs `[low, high]`, sorted. `bvh` must have been built over
/// this mesh's faces ([`Bvh::over_faces`]).
pub fn find(mesh: &Mesh, bvh: &Bvh) -> Vec<[u32; 2]> {
    find_excluding(mesh, bvh, &exactly_degenerate_mask(mesh))
}

/// [`find`] with the exactly-degenerate face mask already computed.
pub fn find_excluding(mesh: &Mesh, bvh: &Bvh, degenerate: &[bool]) -> Vec<[u32; 2]> {
    assert_eq!(bvh.len(), mesh.triangles.len(), "BVH was built over a different mesh");
    assert_eq!(degenerate.len(), mesh.triangles.len(), "degenerate mask has the wrong length");
    // Corners and flags in the BVH's sorted order: candidate pairs are spatially
    // close, so this keeps the narrow phase in cache.
    // Degenerate faces get no plane and are skipped.
    let sorted: Vec<Option<TrianglePlane>> = (0..bvh.len())
        .into_par_iter()
        .with_min_len(8192)
        .map(|p| {
            let f = bvh.item(p) as usize;
            (!degenerate[f]).then(|| TrianglePlane::new(mesh.corners(f)))
        })
        .collect();
    bvh.self_overlaps(|p, q| match (&sorted[p], &sorted[q]) {
        (Some(t1), Some(t2)) => prepared_triangles_intersect(t1, t2),
        _ => false,
    })
}

/// Reference all-pairs search with the same narrow phase, for tests and for
/// cross-checking the broad phase.
pub fn find_brute_force(mesh: &Mesh) -> Vec<[u32; 2]> {
    let degenerate = exactly_degenerate_mask(mesh);
    let mut pairs = Vec::new();
    for f in 0..mesh.triangles.len() {
        for g in f + 1..mesh.triangles.len() {
            if !degenerate[f] && !degenerate[g] && nondegenerate_triangles_intersect(mesh.corners(f), mesh.corners(g)) {
                pairs.push([f as u32, g as u32]);
            }
        }
    }
    pairs
}
