//! Self-intersections: a BVH broad phase over face boxes and the exact narrow phase
//! of [`crate::triangle_intersection`]. Faces meeting beyond their shared corners
//! count (coplanar overlaps included); adjacent faces of a clean surface never do.
//! Exactly degenerate faces are left out (the degenerate check reports them).
//!
//! Almost every candidate pair of a surface mesh is a pair of neighbours (their
//! boxes always overlap), so the narrow phase finds shared corners by comparing
//! canonical vertex ids (the lowest vertex index at each exact position) instead of
//! positions, and then needs only one or two plane-side tests for most pairs.
//! Corners are shared exactly when their positions are equal, as
//! [`crate::triangle_intersection`] defines it, so unwelded seams behave like welded
//! ones.
use glam::Vec3;
use rayon::prelude::*;

use crate::bvh::Bvh;
use crate::mesh::Mesh;
use crate::predicates::{PlaneFilter, TrianglePlane};
use crate::triangle_intersection::{nondegenerate_triangles_intersect, triangles_with_matches_intersect, NO_MATCH};

use super::geometry::{exactly_degenerate_mask, unwelded_and_canonical_vertices};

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

/// Marks a degenerate face in [`Face::ids`]; no vertex has this index.
const DEGENERATE: u32 = u32::MAX;

/// What the narrow phase keeps per face, in the BVH's sorted order (candidate pairs
/// are spatially close, so this stays in cache): 36 bytes, the corners come from
/// the mesh through the canonical ids.
#[derive(Clone, Copy)]
struct Face {
    /// Canonical vertex of each corner; `[DEGENERATE; 3]` for a face left out.
    ids: [u32; 3],
    filter: PlaneFilter,
}

/// [`find`] with the degenerate mask and the canonical vertex map
/// ([`unwelded_and_canonical_vertices`]; `None` = every vertex is its own) already
/// computed.
pub fn find_with(mesh: &Mesh, bvh: &Bvh, degenerate: &[bool], canonical: Option<&[u32]>) -> Vec<[u32; 2]> {
    assert_eq!(bvh.len(), mesh.triangles.len(), "BVH was built over a different mesh");
    assert_eq!(degenerate.len(), mesh.triangles.len(), "degenerate mask has the wrong length");
    if let Some(map) = canonical {
        assert_eq!(map.len(), mesh.positions.len(), "canonical vertex map has the wrong length");
    }
    let positions = &mesh.positions;
    let faces: Vec<Face> = (0..bvh.len())
        .into_par_iter()
        .with_min_len(8192)
        .map(|p| {
            let f = bvh.item(p) as usize;
            if degenerate[f] {
                return Face { ids: [DEGENERATE; 3], filter: PlaneFilter::new([Vec3::ZERO; 3]) };
            }
            let t = mesh.triangles[f];
            let ids = match canonical {
                Some(map) => t.map(|v| map[v as usize]),
                None => t,
            };
            Face { ids, filter: PlaneFilter::new(ids.map(|v| positions[v as usize])) }
        })
        .collect();
    bvh.self_overlaps(|p, q| faces_intersect(&faces[p], &faces[q], positions))
}

/// The narrow phase for one candidate pair. Neighbours sharing an edge are decided
/// by one plane-side test (they meet beyond the edge only when coplanar), neighbours
/// sharing a corner usually by two (the other face's far corners strictly on one
/// side of this one's plane); everything else goes to the full exact test.
#[inline(always)]
fn faces_intersect(f1: &Face, f2: &Face, positions: &[Vec3]) -> bool {
    use std::cmp::Ordering::Equal;
    if f1.ids[0] == DEGENERATE || f2.ids[0] == DEGENERATE {
        return false;
    }
    // A non-degenerate face has three distinct positions, hence distinct ids,
    // so each corner matches at most one corner of the other face.
    let matched = f1.ids.map(|v| {
        if v == f2.ids[0] {
            0
        } else if v == f2.ids[1] {
            1
        } else if v == f2.ids[2] {
            2
        } else {
            NO_MATCH
        }
    });
    let shared = matched.iter().filter(|&&m| m != NO_MATCH).count();
    let corner0 = positions[f1.ids[0] as usize];
    match shared {
        2 => {
            // The corner of t2 off the shared edge: strictly off t1's plane means the
            // faces meet only on the edge.
            let i = matched.iter().position(|&m| m == NO_MATCH).unwrap_or(0);
            let j = 3 - matched[(i + 1) % 3] as usize - matched[(i + 2) % 3] as usize;
            let b = positions[f2.ids[j] as usize];
            if matches!(f1.filter.filtered_side(corner0, b), Some(s) if s != Equal) {
                return false;
            }
        }
        1 => {
            // The two corners of t2 away from the shared one strictly on one side of
            // t1's plane: t2 touches that plane only at the shared corner.
            let j = matched.iter().copied().find(|&m| m != NO_MATCH).unwrap_or(0) as usize;
            let c = positions[f2.ids[(j + 1) % 3] as usize];
            let d = positions[f2.ids[(j + 2) % 3] as usize];
            if let (Some(sc), Some(sd)) = (f1.filter.filtered_side(corner0, c), f1.filter.filtered_side(corner0, d)) {
                if sc != Equal && sc == sd {
                    return false;
                }
            }
        }
        3 => return true,
        _ => {}
    }
    full_test(f1, f2, positions, matched)
}

#[cold]
#[inline(never)]
fn full_test(f1: &Face, f2: &Face, positions: &[Vec3], matched: [u8; 3]) -> bool {
    let corners = |f: &Face| f.ids.map(|v| positions[v as usize]);
    let (t1, t2) = (TrianglePlane::from_parts(corners(f1), f1.filter), TrianglePlane::from_parts(corners(f2), f2.filter));
    triangles_with_matches_intersect(&t1, &t2, matched)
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
