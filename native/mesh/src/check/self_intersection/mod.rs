//! Self-intersections: faces meeting beyond their shared corners, decided by the exact
//! narrow phase of [`crate::triangle_intersection`] (coplanar overlaps included;
//! adjacent faces of a clean surface never count). Exactly degenerate faces are left
//! out (the degenerate check reports them).
//!
//! Corners are shared exactly when their positions are equal, as
//! [`crate::triangle_intersection`] defines it, so every face is read through its
//! canonical vertex ids (the lowest vertex index at each exact position) and unwelded
//! seams behave like welded ones. The candidate pairs split in two kinds, found in two
//! ways:
//! * pairs sharing a corner ([`neighbours`]): almost every candidate of a surface mesh,
//!   visited around each vertex and mostly settled by one or two certified plane-side
//!   tests;
//! * pairs sharing none ([`distant`]): the BVH's overlapping boxes, minus the
//!   neighbours, each through the full exact test.
use glam::Vec3;
use rayon::prelude::*;

use crate::bvh::Bvh;
use crate::mesh::Mesh;
use crate::predicates::TrianglePlane;
use crate::triangle_intersection::{nondegenerate_triangles_intersect, triangles_with_matches_intersect, NO_MATCH};

use super::geometry::{exactly_degenerate_mask, unwelded_and_canonical_vertices};

mod distant;
mod neighbours;

/// Intersecting face pairs `[low, high]`, sorted. `bvh` must have been built over
/// this mesh's faces ([`Bvh::over_faces`]).
pub fn find(mesh: &Mesh, bvh: &Bvh) -> Vec<[u32; 2]> {
    let canonical = unwelded_and_canonical_vertices(mesh).1;
    find_with(mesh, bvh, &exactly_degenerate_mask(mesh), canonical.as_deref())
}

/// [`find`] with the exactly-degenerate face mask already computed.
pub fn find_excluding(mesh: &Mesh, bvh: &Bvh, degenerate: &[bool]) -> Vec<[u32; 2]> {
    let canonical = unwelded_and_canonical_vertices(mesh).1;
    find_with(mesh, bvh, degenerate, canonical.as_deref())
}

/// Marks a face left out (exactly degenerate) in the canonical corner ids; no vertex
/// has this index.
const DEGENERATE: u32 = u32::MAX;

/// [`find`] with the degenerate mask and the canonical vertex map
/// ([`unwelded_and_canonical_vertices`]; `None` = every vertex is its own) already
/// computed.
pub fn find_with(mesh: &Mesh, bvh: &Bvh, degenerate: &[bool], canonical: Option<&[u32]>) -> Vec<[u32; 2]> {
    assert_eq!(bvh.len(), mesh.triangles.len(), "BVH was built over a different mesh");
    assert_eq!(degenerate.len(), mesh.triangles.len(), "degenerate mask has the wrong length");
    if let Some(map) = canonical {
        assert_eq!(map.len(), mesh.positions.len(), "canonical vertex map has the wrong length");
    }
    // Faces in the BVH's sorted order: spatially close faces are then close in
    // memory, for the leaf pairs and for the fans (whose faces are close in space).
    let ids: Vec<[u32; 3]> = (0..bvh.len())
        .into_par_iter()
        .with_min_len(8192)
        .map(|p| {
            let f = bvh.item(p) as usize;
            match (degenerate[f], canonical) {
                (true, _) => [DEGENERATE; 3],
                (false, Some(map)) => mesh.triangles[f].map(|v| map[v as usize]),
                (false, None) => mesh.triangles[f],
            }
        })
        .collect();
    let (mut pairs, neighbours) = rayon::join(
        || distant::intersecting_distant(bvh, &ids, &mesh.positions),
        || {
            let fans = neighbours::CornerFans::build(&ids, mesh.positions.len());
            neighbours::intersecting_neighbours(&fans, &ids, &mesh.positions)
        },
    );
    pairs.extend_from_slice(&neighbours);
    // Back from sorted positions to face indices.
    pairs.par_iter_mut().with_min_len(8192).for_each(|pair| {
        let (f, g) = (bvh.item(pair[0] as usize), bvh.item(pair[1] as usize));
        *pair = [f.min(g), f.max(g)];
    });
    pairs.par_sort_unstable();
    pairs
}

/// The full exact test of two non-degenerate faces given by their canonical corners.
#[cold]
#[inline(never)]
fn exact_test(a: [u32; 3], b: [u32; 3], positions: &[Vec3]) -> bool {
    // Distinct positions have distinct ids, so each corner matches at most once.
    let matched = a.map(|v| b.iter().position(|&w| w == v).map_or(NO_MATCH, |j| j as u8));
    let plane = |ids: [u32; 3]| TrianglePlane::new(ids.map(|v| positions[v as usize]));
    triangles_with_matches_intersect(&plane(a), &plane(b), matched)
}

/// Reference all-pairs search with the same narrow phase, shared corners found by
/// position, for tests and for cross-checking the broad phase and the id matching.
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
