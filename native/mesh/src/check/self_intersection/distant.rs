//! Self-intersecting pairs among faces that share no corner: the BVH's pairs of
//! overlapping boxes, minus the neighbours (which [`super::neighbours`] decides), each
//! through the full exact test. On a surface mesh these are few: faces two rings apart
//! whose boxes happen to touch, and the real crossings.
use std::sync::atomic::AtomicBool;

use glam::Vec3;

use super::{exact_test, PairSink, DEGENERATE};
use crate::bvh::Bvh;

/// Intersecting pairs of faces with no common canonical corner, as sorted positions
/// of `bvh` (`ids[p]` = the corners of the face at sorted position `p`). Degenerate
/// faces must have empty boxes in `bvh` ([`super::find_with`] builds it so), so they
/// are never offered. Each one goes to `sink`; the search stops early once `stop` is set.
pub(super) fn intersecting_distant(bvh: &Bvh, ids: &[[u32; 3]], positions: &[Vec3], sink: &PairSink, stop: &AtomicBool) {
    // Pairs sharing a corner id are dropped inside the leaf tests. Nothing is kept by
    // the traversal itself (the sink counts and lists), so it returns no pairs.
    let keys = bvh.leaf_keys(|p| ids[p]);
    let kept = bvh.self_overlaps_unshared(
        &keys,
        |p, q| {
            let (a, b) = (ids[p], ids[q]);
            debug_assert!(a[0] != DEGENERATE && b[0] != DEGENERATE, "a degenerate face was offered");
            if exact_test(a, b, positions) {
                sink.record(p as u32, q as u32);
            }
            false
        },
        stop,
    );
    debug_assert!(kept.is_empty());
}
