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
//!   neighbours (dropped inside the leaf tests), each through the full exact test.
use glam::Vec3;
use rayon::prelude::*;

use crate::progress::{Cancelled, Progress, ProgressSpan};

use crate::bvh::{morton_sorted_within, Aabb, Bvh, MortonOrder};
use crate::mesh::Mesh;
use crate::predicates::TrianglePlane;
use crate::triangle_intersection::{nondegenerate_triangles_intersect, triangles_with_matches_intersect, NO_MATCH};

use super::geometry::{exactly_degenerate_mask, unwelded_and_canonical_vertices};

mod distant;
mod neighbours;
mod sink;

use sink::PairSink;

/// What [`search`] found: exact counts, every intersecting face, and the pairs up
/// to a cap.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Intersections {
    /// Exact number of intersecting pairs.
    pub pairs: u64,
    /// Every face in at least one intersecting pair, sorted (at most one per face).
    pub faces: Vec<u32>,
    /// Intersecting pairs `[low, high]`, sorted: all of them when `pairs` is at most
    /// the cap, otherwise that many of them (which ones may differ between runs).
    pub listed: Vec<[u32; 2]>,
}

/// Intersecting face pairs `[low, high]`, sorted.
pub fn find(mesh: &Mesh) -> Vec<[u32; 2]> {
    let canonical = unwelded_and_canonical_vertices(mesh).1;
    find_with(mesh, &exactly_degenerate_mask(mesh), canonical.as_deref())
}

/// Marks a face left out (exactly degenerate) in the canonical corner ids; no vertex
/// has this index.
const DEGENERATE: u32 = u32::MAX;

/// [`find`] with the degenerate mask and the canonical vertex map
/// ([`unwelded_and_canonical_vertices`]; `None` = every vertex is its own) already
/// computed.
///
/// Everything runs on a local copy laid out for the cache, whatever order the file
/// had: vertices renumbered in Morton order of their positions, and faces in
/// the BVH's (Morton) order, so that spatially close faces and corners are close in
/// memory. On the benchmark's icospheres, whose vertex order comes from numpy's edge
/// sort, that halves the time against working on the file's order.
pub fn find_with(mesh: &Mesh, degenerate: &[bool], canonical: Option<&[u32]>) -> Vec<[u32; 2]> {
    match search(mesh, degenerate, canonical, usize::MAX, ProgressSpan::whole(&Progress::new())) {
        Ok(found) => found.listed,
        Err(Cancelled) => unreachable!("nobody else holds this Progress"),
    }
}

/// [`find_with`] in memory bounded by the mesh's size: the pairs are counted
/// exactly but listed only up to `max_listed`. `span`'s cancel is polled before
/// every BVH node pair and every vertex, so a cancel stops the search within one
/// fan's tests; its fraction moves through `span` as the per-vertex pass goes.
pub fn search(
    mesh: &Mesh,
    degenerate: &[bool],
    canonical: Option<&[u32]>,
    max_listed: usize,
    span: ProgressSpan<'_>,
) -> Result<Intersections, Cancelled> {
    let progress = span.progress;
    assert_eq!(degenerate.len(), mesh.triangles.len(), "degenerate mask has the wrong length");
    if let Some(map) = canonical {
        assert_eq!(map.len(), mesh.positions.len(), "canonical vertex map has the wrong length");
    }
    let positions = &mesh.positions;
    let bounds = Aabb::of_points_parallel(positions);
    let (vertex_codes, vertex_order) = morton_sorted_within(positions.len(), bounds, |v| positions[v]);
    let mut rank = vec![0u32; positions.len()];
    for (r, &v) in vertex_order.iter().enumerate() {
        rank[v as usize] = r as u32;
    }
    let local_positions: Vec<Vec3> = vertex_order.par_iter().with_min_len(CHUNK).map(|&v| positions[v as usize]).collect();
    drop(vertex_order);
    // Canonical corners of every face in the new numbering, in face order.
    let face_ids: Vec<[u32; 3]> = mesh
        .triangles
        .par_iter()
        .zip(degenerate.par_iter())
        .with_min_len(CHUNK)
        .map(|(t, &degenerate)| match (degenerate, canonical) {
            (true, _) => [DEGENERATE; 3],
            (false, Some(map)) => t.map(|v| rank[map[v as usize] as usize]),
            (false, None) => t.map(|v| rank[v as usize]),
        })
        .collect();
    drop(rank);
    // Each face is placed by the Morton code of its lowest-numbered corner. The
    // vertices are in Morton order already, so sorting the faces by that corner's
    // number is the same sort, and a counting sort over the vertices does it.
    let order = faces_by_lowest_corner(&face_ids, local_positions.len());
    // The faces' corners in sorted order: the one random gather over the faces.
    // Every later pass, the BVH's leaves included, reads them in this order.
    let ids: Vec<[u32; 3]> = order.par_iter().with_min_len(CHUNK).map(|&f| face_ids[f as usize]).collect();
    drop(face_ids);
    let codes: Vec<u32> = ids
        .par_iter()
        .with_min_len(CHUNK)
        .map(|&t| match t {
            [DEGENERATE, ..] => 0,
            [a, b, c] => vertex_codes[a.min(b).min(c) as usize],
        })
        .collect();
    drop(vertex_codes);
    let sorted = MortonOrder::from_sorted(codes, order);
    // Degenerate faces get an empty box: the BVH never pairs them.
    let bvh = Bvh::build_sorted(sorted, |p| match ids[p] {
        [DEGENERATE, ..] => Aabb::EMPTY,
        corners => Aabb::of_points(&corners.map(|v| local_positions[v as usize])),
    });
    let sink = PairSink::new(ids.len(), max_listed);
    rayon::join(
        || distant::intersecting_distant(&bvh, &ids, &local_positions, &sink, progress.cancel_flag()),
        || {
            let fans = neighbours::CornerFans::build(&ids, local_positions.len());
            neighbours::intersecting_neighbours(&fans, &ids, &local_positions, &sink, span)
        },
    );
    progress.checkpoint()?;
    let (pairs, faces, listed) = sink.finish();
    // Back from sorted positions to face indices.
    let mut faces: Vec<u32> = faces.into_iter().map(|p| bvh.item(p as usize)).collect();
    faces.par_sort_unstable();
    Ok(Intersections { pairs, faces, listed: bvh.item_pairs(listed) })
}

/// Face indices sorted by their lowest corner id, ties in face order, with the faces
/// left out (`[DEGENERATE; 3]`) first: a counting sort with one bucket per vertex.
fn faces_by_lowest_corner(face_ids: &[[u32; 3]], vertex_count: usize) -> Vec<u32> {
    // Bucket 0 holds the left-out faces, bucket v + 1 the faces whose lowest corner is v.
    let bucket = |t: &[u32; 3]| match *t {
        [DEGENERATE, ..] => 0,
        [a, b, c] => a.min(b).min(c) as usize + 1,
    };
    let mut next = vec![0u32; vertex_count + 2];
    for t in face_ids {
        next[bucket(t) + 1] += 1;
    }
    for b in 1..next.len() {
        next[b] += next[b - 1];
    }
    let mut order = vec![0u32; face_ids.len()];
    for (f, t) in face_ids.iter().enumerate() {
        let slot = &mut next[bucket(t)];
        order[*slot as usize] = f as u32;
        *slot += 1;
    }
    order
}

/// Items per parallel work unit in the flat passes.
const CHUNK: usize = 8192;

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_sort_by_lowest_corner_with_left_out_faces_first_and_ties_in_face_order() {
        let face_ids = [[4, 2, 3], [DEGENERATE; 3], [0, 5, 1], [3, 2, 6], [1, 0, 2], [DEGENERATE; 3]];
        assert_eq!(faces_by_lowest_corner(&face_ids, 7), vec![1, 5, 2, 4, 0, 3]);
    }
}
