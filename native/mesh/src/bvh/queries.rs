//! The public self-overlap queries: every overlapping pair once, or those whose items share
//! no key, as sorted positions or item pairs.
use std::sync::atomic::AtomicBool;

use rayon::prelude::*;

use super::leaf::LEAF_SIZE;
use super::build::leaf_ranges;
use super::traverse::avx2_available;
use super::{Bvh, LeafKeys, CHUNK};

impl Bvh {
    /// All pairs of items whose boxes overlap, each once, passed to `accept(p, q)` as
    /// sorted positions (see [`Bvh::item`]; callers keep per-item data in sorted
    /// order so that the narrow phase reads memory linearly), which decides whether
    /// the pair is kept. Returns the kept pairs as item indices `[low, high]`, sorted.
    ///
    /// Simultaneous descent: a node is tested against itself and its two children
    /// against each other, so overlapping subtrees are paired once rather than every
    /// item walking down from the root. The top of that recursion is unrolled into
    /// independent tasks that run in parallel.
    pub fn self_overlaps<F>(&self, accept: F) -> Vec<[u32; 2]>
    where
        F: Fn(usize, usize) -> bool + Sync,
    {
        self.item_pairs(self.traverse::<false, F>(&[], accept, &AtomicBool::new(false), avx2_available()))
    }

    /// [`Bvh::self_overlaps`] as sorted positions `[p, q]` in no particular order, and
    /// stopping early (with the pairs found so far) once `stop` is set: it is read
    /// before every node pair, so a caller's cancel takes effect within one leaf test.
    pub fn self_overlaps_until<F>(&self, accept: F, stop: &AtomicBool) -> Vec<[u32; 2]>
    where
        F: Fn(usize, usize) -> bool + Sync,
    {
        self.traverse::<false, F>(&[], accept, stop, avx2_available())
    }

    /// Pairs of sorted positions `[p, q]`, in any order, as item pairs `[low, high]`,
    /// sorted: what [`Bvh::self_overlaps`] returns, for callers of
    /// [`Bvh::self_overlaps_unshared`] that work in sorted order throughout.
    pub fn item_pairs(&self, mut pairs: Vec<[u32; 2]>) -> Vec<[u32; 2]> {
        pairs.par_iter_mut().with_min_len(CHUNK).for_each(|pair| {
            let (f, g) = (self.order[pair[0] as usize], self.order[pair[1] as usize]);
            *pair = [f.min(g), f.max(g)];
        });
        pairs.par_sort_unstable();
        pairs
    }

    /// The keys of every item, three per item, for [`Bvh::self_overlaps_unshared`]:
    /// `key_of(p)` for the item at sorted position `p`.
    pub fn leaf_keys(&self, key_of: impl Fn(usize) -> [u32; 3] + Sync) -> Vec<LeafKeys> {
        leaf_ranges(&self.nodes)
            .par_iter()
            .with_min_len(CHUNK / LEAF_SIZE)
            .map(|&(start, end)| {
                let mut leaf = LeafKeys { keys: [[u32::MAX; LEAF_SIZE]; 3] };
                for (lane, p) in (start..end).enumerate() {
                    let k = key_of(p);
                    for (key, &value) in leaf.keys.iter_mut().zip(&k) {
                        key[lane] = value;
                    }
                }
                leaf
            })
            .collect()
    }

    /// The overlapping pairs of [`Bvh::self_overlaps`] without those whose items share
    /// a key (`keys` from [`Bvh::leaf_keys`]), which are dropped with a few vector
    /// compares per leaf lane instead of being offered one by one. `accept` sees only
    /// the rest; the kept pairs come back as sorted positions `[p, q]` in no
    /// particular order ([`Bvh::item_pairs`] turns them into item pairs).
    ///
    /// Stops early, as [`Bvh::self_overlaps_until`] does, once `stop` is set.
    pub fn self_overlaps_unshared<F>(&self, keys: &[LeafKeys], accept: F, stop: &AtomicBool) -> Vec<[u32; 2]>
    where
        F: Fn(usize, usize) -> bool + Sync,
    {
        assert_eq!(keys.len(), self.leaves.len(), "keys were made for a different BVH");
        self.traverse::<true, F>(keys, accept, stop, avx2_available())
    }
}
