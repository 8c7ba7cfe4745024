//! Self-intersecting pairs among faces that share no corner: the BVH's pairs of
//! overlapping boxes, minus the neighbours (which [`super::neighbours`] decides), each
//! through the full exact test. On a surface mesh these are few: faces two rings apart
//! whose boxes happen to touch, and the real crossings.
use glam::Vec3;

use super::{exact_test, DEGENERATE};
use crate::bvh::Bvh;

/// Intersecting pairs of faces with no common canonical corner, as sorted positions
/// of `bvh` (`ids[p]` = the corners of the face at sorted position `p`).
pub(super) fn intersecting_distant(bvh: &Bvh, ids: &[[u32; 3]], positions: &[Vec3]) -> Vec<[u32; 2]> {
    bvh.self_overlaps_positions(|p, q| {
        let (a, b) = (ids[p], ids[q]);
        a[0] != DEGENERATE && b[0] != DEGENERATE && !shares_corner(a, b) && exact_test(a, b, positions)
    })
}

#[inline(always)]
fn shares_corner(a: [u32; 3], b: [u32; 3]) -> bool {
    // Branch-free: which corner is shared varies from pair to pair, so an early exit
    // would mispredict.
    let hit = |v: u32| (v == b[0]) | (v == b[1]) | (v == b[2]);
    hit(a[0]) | hit(a[1]) | hit(a[2])
}
