//! Self-intersecting pairs among faces that share no corner: the BVH's pairs of
//! overlapping boxes, minus the neighbours (which [`super::neighbours`] decides), each
//! through the full exact test. On a surface mesh these are few: faces two rings apart
//! whose boxes happen to touch, and the real crossings.
use glam::Vec3;

use super::{exact_test, DEGENERATE};
use crate::bvh::Bvh;

/// Intersecting pairs of faces with no common canonical corner, as sorted positions
/// of `bvh` (`ids[p]` = the corners of the face at sorted position `p`). Degenerate
/// faces must have empty boxes in `bvh` ([`super::find_with`] builds it so), so they
/// are never offered.
pub(super) fn intersecting_distant(bvh: &Bvh, ids: &[[u32; 3]], positions: &[Vec3]) -> Vec<[u32; 2]> {
    // Pairs sharing a corner id are dropped inside the leaf tests.
    let keys = bvh.leaf_keys(|p| ids[p]);
    bvh.self_overlaps_unshared(&keys, |p, q| {
        let (a, b) = (ids[p], ids[q]);
        debug_assert!(a[0] != DEGENERATE && b[0] != DEGENERATE, "a degenerate face was offered");
        exact_test(a, b, positions)
    })
}
