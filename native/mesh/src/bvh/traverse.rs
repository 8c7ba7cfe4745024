//! The simultaneous descent behind the queries: a node against itself and its two children
//! against each other, the top levels unrolled into tasks that run in parallel.
use std::sync::atomic::{AtomicBool, Ordering};

use rayon::prelude::*;

use super::leaf::ALL_LANES;
use super::{Bvh, LeafKeys, Node};

impl Bvh {
    /// The traversal, with the AVX2 leaf tests when `avx2` (which the CPU must have).
    pub(super) fn traverse<const KEYED: bool, F>(&self, keys: &[LeafKeys], accept: F, stop: &AtomicBool, avx2: bool) -> Vec<[u32; 2]>
    where
        F: Fn(usize, usize) -> bool + Sync,
    {
        if self.nodes.is_empty() {
            return Vec::new();
        }
        let mut tasks = Vec::new();
        self.split_self_task(0, PARALLEL_TRAVERSAL_DEPTH, &mut tasks);
        tasks
            .par_iter()
            .fold(
                || (Vec::with_capacity(128), Vec::new()),
                |(mut stack, mut found), &task| {
                    stack.clear();
                    stack.push(match task {
                        Task::Within(node) => (node, node),
                        Task::Between(a, b) => (a, b),
                    });
                    if avx2 {
                        // SAFETY: the caller checked that the CPU has AVX2.
                        unsafe { self.drain_avx2::<KEYED, F>(&mut stack, keys, &accept, stop, &mut found) };
                    } else {
                        self.drain::<false, KEYED, F>(&mut stack, keys, &accept, stop, &mut found);
                    }
                    (stack, found)
                },
            )
            .map(|(_, found)| found)
            .reduce(Vec::new, |mut a, mut b| {
                if a.len() < b.len() {
                    std::mem::swap(&mut a, &mut b);
                }
                a.extend_from_slice(&b);
                a
            })
    }

    fn split_self_task(&self, index: u32, depth: u32, tasks: &mut Vec<Task>) {
        let node = &self.nodes[index as usize];
        if depth == 0 || node.is_leaf() {
            tasks.push(Task::Within(index));
            return;
        }
        self.split_self_task(index + 1, depth - 1, tasks);
        self.split_self_task(node.right, depth - 1, tasks);
        self.split_pair_task(index + 1, node.right, depth - 1, tasks);
    }

    fn split_pair_task(&self, a: u32, b: u32, depth: u32, tasks: &mut Vec<Task>) {
        let (na, nb) = (&self.nodes[a as usize], &self.nodes[b as usize]);
        if !na.bounds.overlaps(&nb.bounds) {
            return;
        }
        if depth == 0 || (na.is_leaf() && nb.is_leaf()) {
            tasks.push(Task::Between(a, b));
            return;
        }
        // Descend into the larger inner node.
        if nb.is_leaf() || (!na.is_leaf() && na.end - na.start >= nb.end - nb.start) {
            self.split_pair_task(a + 1, b, depth - 1, tasks);
            self.split_pair_task(na.right, b, depth - 1, tasks);
        } else {
            self.split_pair_task(a, b + 1, depth - 1, tasks);
            self.split_pair_task(a, nb.right, depth - 1, tasks);
        }
    }

    /// Every overlapping pair under the node pairs on `stack`: `(a, a)` means pairs
    /// within subtree `a`, `(a, b)` pairs with one item under each of two disjoint
    /// subtrees.
    #[inline(always)]
    fn drain<const AVX: bool, const KEYED: bool, F: Fn(usize, usize) -> bool>(
        &self,
        stack: &mut Vec<(u32, u32)>,
        keys: &[LeafKeys],
        accept: &F,
        stop: &AtomicBool,
        found: &mut Vec<[u32; 2]>,
    ) {
        while let Some((a, b)) = stack.pop() {
            if stop.load(Ordering::Relaxed) {
                stack.clear();
                return;
            }
            let na = &self.nodes[a as usize];
            if a == b {
                if na.is_leaf() {
                    self.leaf_pairs::<AVX, KEYED, F>(na, na, keys, accept, found);
                } else {
                    stack.push((a + 1, a + 1));
                    stack.push((na.right, na.right));
                    stack.push((a + 1, na.right));
                }
                continue;
            }
            let nb = &self.nodes[b as usize];
            if !na.bounds.overlaps(&nb.bounds) {
                continue;
            }
            match (na.is_leaf(), nb.is_leaf()) {
                (true, true) => self.leaf_pairs::<AVX, KEYED, F>(na, nb, keys, accept, found),
                (false, true) => {
                    stack.push((a + 1, b));
                    stack.push((na.right, b));
                }
                (true, false) => {
                    stack.push((a, b + 1));
                    stack.push((a, nb.right));
                }
                (false, false) => {
                    if na.end - na.start >= nb.end - nb.start {
                        stack.push((a + 1, b));
                        stack.push((na.right, b));
                    } else {
                        stack.push((a, b + 1));
                        stack.push((a, nb.right));
                    }
                }
            }
        }
    }

    /// [`Bvh::drain`] compiled with AVX2, for 8-lane leaf compares.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn drain_avx2<const KEYED: bool, F: Fn(usize, usize) -> bool>(
        &self,
        stack: &mut Vec<(u32, u32)>,
        keys: &[LeafKeys],
        accept: &F,
        stop: &AtomicBool,
        found: &mut Vec<[u32; 2]>,
    ) {
        self.drain::<true, KEYED, F>(stack, keys, accept, stop, found)
    }

    #[cfg(not(target_arch = "x86_64"))]
    unsafe fn drain_avx2<const KEYED: bool, F: Fn(usize, usize) -> bool>(
        &self,
        stack: &mut Vec<(u32, u32)>,
        keys: &[LeafKeys],
        accept: &F,
        stop: &AtomicBool,
        found: &mut Vec<[u32; 2]>,
    ) {
        self.drain::<false, KEYED, F>(stack, keys, accept, stop, found)
    }

    /// Overlapping pairs between leaf nodes `a` and `b`; within the leaf when they
    /// are the same node.
    #[inline(always)]
    fn leaf_pairs<const AVX: bool, const KEYED: bool, F: Fn(usize, usize) -> bool>(
        &self,
        a: &Node,
        b: &Node,
        keys: &[LeafKeys],
        accept: &F,
        found: &mut Vec<[u32; 2]>,
    ) {
        let same = std::ptr::eq(a, b);
        let (la, lb) = (&self.leaves[a.leaf()], &self.leaves[b.leaf()]);
        let (base_a, base_b) = (a.start as usize, b.start as usize);
        // Lanes of each leaf that reach the other leaf at all (padding lanes never
        // do); only those are paired, and blocks of `b` without one are skipped.
        let mut lanes = la.overlapping_lanes::<AVX>(&b.bounds, ALL_LANES);
        let reaching_a = if same { lanes } else { lb.overlapping_lanes::<AVX>(&a.bounds, ALL_LANES) };
        while lanes != 0 {
            let i = lanes.trailing_zeros() as usize;
            lanes &= lanes - 1;
            let mut candidates = reaching_a;
            if same {
                candidates &= !(2u32 << i).wrapping_sub(1);
            }
            let mut hits = lb.overlapping_lanes::<AVX>(&la.lane(i), candidates);
            if KEYED && hits != 0 {
                hits &= !keys[b.leaf()].sharing_lanes::<AVX>(keys[a.leaf()].lane(i), hits);
            }
            while hits != 0 {
                let j = hits.trailing_zeros() as usize;
                hits &= hits - 1;
                self.offer(base_a + i, base_b + j, accept, found);
            }
        }
    }

    #[inline]
    fn offer<F: Fn(usize, usize) -> bool>(&self, p: usize, q: usize, accept: &F, found: &mut Vec<[u32; 2]>) {
        if accept(p, q) {
            found.push([p as u32, q as u32]);
        }
    }
}

/// Whether the 8-lane leaf tests can run here.
pub(super) fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[derive(Clone, Copy, Debug)]
enum Task {
    Within(u32),
    Between(u32, u32),
}

/// Depth of the unrolled top of the self-overlap recursion: 2^10 subtrees give
/// thousands of tasks, plenty to balance across cores.
const PARALLEL_TRAVERSAL_DEPTH: u32 = 10;
