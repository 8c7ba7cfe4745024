//! Bounding volume hierarchy over axis-aligned boxes: the broad phase of the
//! self-intersection check.
//!
//! Built as a linear BVH: items are sorted by the Morton code of their box centre
//! (parallel key pass, radix sort), and each node splits its range where the
//! highest differing Morton bit changes, so siblings are spatially separated, down
//! to leaves of at most [`LEAF_SIZE`] items. A leaf stores its boxes side by side
//! per axis ([`Leaf`]), so one box is tested against a whole leaf with a few vector
//! compares. Nodes live in one flat array in depth-first order (left child directly
//! after its parent) and every node covers a contiguous range of the sorted items. That range lets a query skip whole subtrees of items it has already been
//! paired with, which is how the self-overlap traversal reports each pair once
//! without a hash set.
use std::sync::atomic::{AtomicBool, Ordering};

use glam::Vec3;
use rayon::prelude::*;

use crate::mesh::Mesh;

/// Closed axis-aligned box. Overlap tests are exact comparisons of f32 bounds, so
/// touching boxes overlap and no candidate pair is lost to rounding.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb { min: Vec3::splat(f32::INFINITY), max: Vec3::splat(f32::NEG_INFINITY) };

    pub fn of_points(points: &[Vec3]) -> Aabb {
        points.iter().fold(Aabb::EMPTY, |b, &p| Aabb { min: b.min.min(p), max: b.max.max(p) })
    }

    /// [`Aabb::of_points`] for many points, in parallel.
    pub fn of_points_parallel(points: &[Vec3]) -> Aabb {
        bounds_of(points.len(), |i| points[i])
    }

    #[inline]
    pub fn union(self, other: Aabb) -> Aabb {
        Aabb { min: self.min.min(other.min), max: self.max.max(other.max) }
    }

    #[inline]
    pub fn overlaps(&self, other: &Aabb) -> bool {
        self.min.cmple(other.max).all() && other.min.cmple(self.max).all()
    }

    #[inline]
    pub fn centre(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }
}

/// Items per leaf: a box is tested against a whole leaf by 8-lane (AVX) or 4-lane
/// (SSE) compares, skipping blocks of lanes that cannot matter.
pub const LEAF_SIZE: usize = 32;
/// Every lane of a leaf, as a lane mask.
const ALL_LANES: u32 = u32::MAX >> (32 - LEAF_SIZE);

/// The boxes of one leaf, one array per bound and axis. Lanes past the last item
/// hold [`Aabb::EMPTY`], which overlaps nothing.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
struct Leaf {
    min: [[f32; LEAF_SIZE]; 3],
    max: [[f32; LEAF_SIZE]; 3],
}

impl Leaf {
    fn new(boxes: impl Iterator<Item = Aabb>) -> Leaf {
        let mut leaf = Leaf { min: [[f32::INFINITY; LEAF_SIZE]; 3], max: [[f32::NEG_INFINITY; LEAF_SIZE]; 3] };
        for (lane, b) in boxes.take(LEAF_SIZE).enumerate() {
            for axis in 0..3 {
                leaf.min[axis][lane] = b.min[axis];
                leaf.max[axis][lane] = b.max[axis];
            }
        }
        leaf
    }

    /// The box around every lane (empty lanes add nothing). Reduced 8 lanes at a
    /// time, element-wise, which compiles to vector min/max (a plain fold would be
    /// a serial chain).
    fn bounds(&self) -> Aabb {
        fn reduce(lanes: &[f32; LEAF_SIZE], start: f32, pick: impl Fn(f32, f32) -> f32) -> f32 {
            let mut acc = [start; 8];
            for block in lanes.chunks_exact(8) {
                for (a, &x) in acc.iter_mut().zip(block) {
                    *a = pick(*a, x);
                }
            }
            acc.into_iter().fold(start, &pick)
        }
        let low = |axis: usize| reduce(&self.min[axis], f32::INFINITY, |a, x| if x < a { x } else { a });
        let high = |axis: usize| reduce(&self.max[axis], f32::NEG_INFINITY, |a, x| if x > a { x } else { a });
        Aabb { min: Vec3::new(low(0), low(1), low(2)), max: Vec3::new(high(0), high(1), high(2)) }
    }

    fn lane(&self, lane: usize) -> Aabb {
        Aabb {
            min: Vec3::new(self.min[0][lane], self.min[1][lane], self.min[2][lane]),
            max: Vec3::new(self.max[0][lane], self.max[1][lane], self.max[2][lane]),
        }
    }

    /// Bit `lane` set when that lane's box overlaps `query` (closed boxes). `AVX`:
    /// the caller runs with AVX enabled ([`Bvh::self_overlaps`] checks the CPU once).
    #[inline(always)]
    fn overlapping_lanes<const AVX: bool>(&self, query: &Aabb, candidates: u32) -> u32 {
        #[cfg(target_arch = "x86_64")]
        {
            if AVX {
                // SAFETY: AVX is only requested from code compiled with AVX2 after
                // `is_x86_feature_detected!("avx2")` (`Bvh::drain_avx2`).
                return unsafe { self.overlapping_lanes_avx(query, candidates) };
            }
            // SSE is part of the x86-64 baseline: no feature detection needed.
            use std::arch::x86_64::*;
            // SAFETY: every load reads 4 floats at a multiple of 4 inside a
            // LEAF_SIZE-float array.
            by_blocks::<4>(candidates, |offset| unsafe {
                let mut all = _mm_castsi128_ps(_mm_set1_epi32(-1));
                for axis in 0..3 {
                    let lo = _mm_loadu_ps(self.min[axis].as_ptr().add(offset));
                    let hi = _mm_loadu_ps(self.max[axis].as_ptr().add(offset));
                    all = _mm_and_ps(all, _mm_cmple_ps(lo, _mm_set1_ps(query.max[axis])));
                    all = _mm_and_ps(all, _mm_cmple_ps(_mm_set1_ps(query.min[axis]), hi));
                }
                _mm_movemask_ps(all) as u32
            })
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let mut mask = 0u32;
            for lane in 0..LEAF_SIZE {
                let hit = (0..3).all(|axis| self.min[axis][lane] <= query.max[axis] && query.min[axis] <= self.max[axis][lane]);
                mask |= (hit as u32) << lane;
            }
            mask & candidates
        }
    }

    /// [`Leaf::overlapping_lanes`] with one 8-lane compare per bound and axis.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    unsafe fn overlapping_lanes_avx(&self, query: &Aabb, candidates: u32) -> u32 {
        use std::arch::x86_64::*;
        // SAFETY: `Leaf` is 32-byte aligned and each axis array a multiple of 8
        // floats, so every load is an aligned read of 8 floats inside one array.
        by_blocks::<8>(candidates, |offset| unsafe {
            let mut all = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
            for axis in 0..3 {
                let lo = _mm256_load_ps(self.min[axis].as_ptr().add(offset));
                let hi = _mm256_load_ps(self.max[axis].as_ptr().add(offset));
                all = _mm256_and_ps(all, _mm256_cmp_ps::<_CMP_LE_OQ>(lo, _mm256_set1_ps(query.max[axis])));
                all = _mm256_and_ps(all, _mm256_cmp_ps::<_CMP_LE_OQ>(_mm256_set1_ps(query.min[axis]), hi));
            }
            _mm256_movemask_ps(all) as u32
        })
    }
}

/// A lane mask built `WIDTH` lanes at a time by `block(offset)` (the mask of lanes
/// `offset..offset + WIDTH`), skipping blocks with no lane among `candidates`, and
/// kept to those.
#[inline(always)]
fn by_blocks<const WIDTH: usize>(candidates: u32, mut block: impl FnMut(usize) -> u32) -> u32 {
    let block_lanes = (1u32 << WIDTH) - 1;
    let mut mask = 0u32;
    for offset in (0..LEAF_SIZE).step_by(WIDTH) {
        if (candidates >> offset) & block_lanes != 0 {
            mask |= block(offset) << offset;
        }
    }
    mask & candidates
}

/// Three `u32` keys per item of one leaf, one array per key, lanes as in [`Leaf`]:
/// for [`Bvh::self_overlaps_unshared`], which never pairs items sharing a key (the
/// self-intersection check's canonical corner ids, so neighbours are never offered).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
pub struct LeafKeys {
    keys: [[u32; LEAF_SIZE]; 3],
}

impl LeafKeys {
    #[inline(always)]
    fn lane(&self, lane: usize) -> [u32; 3] {
        [self.keys[0][lane], self.keys[1][lane], self.keys[2][lane]]
    }

    /// Bit `lane` set, among `candidates`, when that lane shares a key with `query`.
    #[inline(always)]
    fn sharing_lanes<const AVX: bool>(&self, query: [u32; 3], candidates: u32) -> u32 {
        #[cfg(target_arch = "x86_64")]
        {
            if AVX {
                // SAFETY: as for `Leaf::overlapping_lanes` (AVX2 checked by the caller).
                return unsafe { self.sharing_lanes_avx2(query, candidates) };
            }
            use std::arch::x86_64::*;
            // SAFETY: every load reads 4 keys at a multiple of 4 inside a key array.
            by_blocks::<4>(candidates, |offset| unsafe {
                let mut any = _mm_setzero_si128();
                for key in &self.keys {
                    let lanes = _mm_loadu_si128(key.as_ptr().add(offset).cast());
                    for &q in &query {
                        any = _mm_or_si128(any, _mm_cmpeq_epi32(lanes, _mm_set1_epi32(q as i32)));
                    }
                }
                _mm_movemask_ps(_mm_castsi128_ps(any)) as u32
            })
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let mut mask = 0u32;
            for lane in 0..LEAF_SIZE {
                let shared = self.keys.iter().any(|key| query.contains(&key[lane]));
                mask |= (shared as u32) << lane;
            }
            mask & candidates
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn sharing_lanes_avx2(&self, query: [u32; 3], candidates: u32) -> u32 {
        use std::arch::x86_64::*;
        // SAFETY: `LeafKeys` is 32-byte aligned and each key array a multiple of 8
        // keys, so every load is an aligned read of 8 keys inside one array.
        by_blocks::<8>(candidates, |offset| unsafe {
            let mut any = _mm256_setzero_si256();
            for key in &self.keys {
                let lanes = _mm256_load_si256(key.as_ptr().add(offset).cast());
                for &q in &query {
                    any = _mm256_or_si256(any, _mm256_cmpeq_epi32(lanes, _mm256_set1_epi32(q as i32)));
                }
            }
            _mm256_movemask_ps(_mm256_castsi256_ps(any)) as u32
        })
    }
}

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    /// Range `start..end` of sorted items under this node.
    start: u32,
    end: u32,
    /// Index of the right child for an inner node; [`LEAF_NODE`] | the index of
    /// its [`Leaf`] for a leaf.
    right: u32,
}

/// Tag of a leaf node's `right` field.
const LEAF_NODE: u32 = 1 << 31;

impl Node {
    #[inline]
    fn is_leaf(&self) -> bool {
        self.right & LEAF_NODE != 0
    }

    #[inline]
    fn leaf(&self) -> usize {
        (self.right & !LEAF_NODE) as usize
    }
}

/// Morton bits per axis: 10 × 3 = 30 bits, a 1024³ grid over the box centres, fine
/// enough that cells rarely hold more than a leaf's worth of faces; items with
/// equal codes are split at the median.
const MORTON_BITS: u32 = 10;

#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Item index (e.g. face index) at each sorted position.
    order: Vec<u32>,
    /// Boxes of each leaf node's items, lane `k` = sorted position `start + k`.
    leaves: Vec<Leaf>,
}

impl Bvh {
    /// One box per triangle of `mesh`, item `f` = face `f`.
    pub fn over_faces(mesh: &Mesh) -> Bvh {
        // The vertices' bounds contain every face centre: one pass over the positions
        // instead of one over the faces.
        let bounds = Aabb::of_points_parallel(&mesh.positions);
        Bvh::build_within(mesh.triangles.len(), bounds, |f| face_box(mesh, f))
    }

    /// Builds the hierarchy over `boxes`; item `i` is `boxes[i]`.
    pub fn build(boxes: &[Aabb]) -> Bvh {
        Bvh::build_with(boxes.len(), |i| boxes[i])
    }

    /// Builds the hierarchy over `count` items whose boxes `box_of` computes (twice
    /// per item: for its Morton code and for its leaf), so that no array of boxes is
    /// ever held: the tree's shape depends on the Morton codes alone, the leaves are
    /// filled from the sorted items, and node bounds are then taken bottom-up.
    pub fn build_with(count: usize, box_of: impl Fn(usize) -> Aabb + Sync) -> Bvh {
        let bounds = bounds_of(count, |i| box_of(i).centre());
        Bvh::build_within(count, bounds, box_of)
    }

    /// [`Bvh::build_with`] with a box known to contain every item's box centre
    /// (items with an empty box, [`Aabb::EMPTY`], may be anywhere: they never overlap).
    pub fn build_within(count: usize, bounds: Aabb, box_of: impl Fn(usize) -> Aabb + Sync) -> Bvh {
        Bvh::build_from_codes(count, |i| morton_code(box_of(i).centre(), bounds), &box_of)
    }

    /// [`Bvh::build_with`] with each item's Morton code given (`code_of`: 30 bits,
    /// as [`morton_code`] makes them): the code of any point of the item's box will
    /// do, e.g. of a corner the caller has already sorted, which saves reading the
    /// item's geometry to make one.
    pub fn build_from_codes(count: usize, code_of: impl Fn(usize) -> u32 + Sync, box_of: impl Fn(usize) -> Aabb + Sync) -> Bvh {
        let sorted = MortonOrder::by_codes(count, code_of);
        let order = &sorted.order;
        let (nodes, leaves) = assemble(&sorted.codes, |p| box_of(order[p] as usize));
        Bvh { nodes, order: sorted.order, leaves }
    }

    /// The second half of [`Bvh::build_from_codes`], for a caller that has laid its
    /// own per-item data out in the sorted order first: `box_at(p)` is the box of the
    /// item at sorted position `p`. Reading the leaves' boxes in sorted order instead
    /// of through the item index saves a random access per item, which on 1.3M faces
    /// is most of the build's time.
    pub fn build_sorted(sorted: MortonOrder, box_at: impl Fn(usize) -> Aabb + Sync) -> Bvh {
        let (nodes, leaves) = assemble(&sorted.codes, box_at);
        Bvh { nodes, order: sorted.order, leaves }
    }

    pub fn len(&self) -> usize {
        self.order.len()
    }

    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Item index at sorted position `position`.
    #[inline]
    pub fn item(&self, position: usize) -> u32 {
        self.order[position]
    }

    /// Box of the item at sorted position `position`.
    pub fn item_box(&self, position: usize) -> Aabb {
        assert!(position < self.len(), "sorted position {position} out of range");
        let mut index = 0;
        loop {
            let node = &self.nodes[index];
            if node.is_leaf() {
                return self.leaves[node.leaf()].lane(position - node.start as usize);
            }
            // The left child directly follows its parent.
            let right = node.right as usize;
            index = if position < self.nodes[right].start as usize { index + 1 } else { right };
        }
    }

    /// Calls `visit(position)` for every sorted position `>= first_position` whose
    /// item box overlaps `query`. `stack` is scratch space, reused across calls.
    pub fn for_each_overlap(&self, query: &Aabb, first_position: usize, stack: &mut Vec<u32>, mut visit: impl FnMut(usize)) {
        if self.nodes.is_empty() {
            return;
        }
        stack.clear();
        stack.push(0);
        while let Some(index) = stack.pop() {
            let node = &self.nodes[index as usize];
            if node.end as usize <= first_position || !node.bounds.overlaps(query) {
                continue;
            }
            if node.is_leaf() {
                let base = node.start as usize;
                let mut lanes = self.leaves[node.leaf()].overlapping_lanes::<false>(query, ALL_LANES);
                while lanes != 0 {
                    let position = base + lanes.trailing_zeros() as usize;
                    lanes &= lanes - 1;
                    if position >= first_position {
                        visit(position);
                    }
                }
            } else {
                stack.push(node.right);
                stack.push(index + 1);
            }
        }
    }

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
    /// Stops early, as [`Bvh::self_overlaps_until`] does, once `stop` is set.
    pub fn self_overlaps_unshared<F>(&self, keys: &[LeafKeys], accept: F, stop: &AtomicBool) -> Vec<[u32; 2]>
    where
        F: Fn(usize, usize) -> bool + Sync,
    {
        assert_eq!(keys.len(), self.leaves.len(), "keys were made for a different BVH");
        self.traverse::<true, F>(keys, accept, stop, avx2_available())
    }

    /// The traversal, with the AVX2 leaf tests when `avx2` (which the CPU must have).
    fn traverse<const KEYED: bool, F>(&self, keys: &[LeafKeys], accept: F, stop: &AtomicBool, avx2: bool) -> Vec<[u32; 2]>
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
fn avx2_available() -> bool {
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
/// Depth to which the tree build forks.
const PARALLEL_BUILD_DEPTH: u32 = 4;
/// Items per parallel work unit in the flat passes.
const CHUNK: usize = 8192;

/// Bounds of `point(i)` over `0..count`, in parallel.
fn bounds_of(count: usize, point: impl Fn(usize) -> Vec3 + Sync) -> Aabb {
    (0..count)
        .into_par_iter()
        .with_min_len(CHUNK)
        .map(|i| {
            let c = point(i);
            Aabb { min: c, max: c }
        })
        .reduce(|| Aabb::EMPTY, Aabb::union)
}

/// Items `0..count` sorted by the Morton code of `point(i)` on a 1024³ grid over
/// `bounds`, which must contain every point (ties in index order): the codes, and the
/// item at each sorted position. Spatially close items end up close in the order,
/// which is what the BVH splits on.
pub fn morton_sorted_within(count: usize, bounds: Aabb, point: impl Fn(usize) -> Vec3 + Sync) -> (Vec<u32>, Vec<u32>) {
    sorted_by_code(count, |i| morton_code(point(i), bounds))
}

/// The Morton code of `point` on a 1024³ grid over `bounds` (points outside are
/// clamped onto it; a NaN coordinate counts as the low end).
#[inline]
pub fn morton_code(point: Vec3, bounds: Aabb) -> u32 {
    let top = ((1u32 << MORTON_BITS) - 1) as f32;
    let scale = Vec3::splat(top) / (bounds.max - bounds.min).max(Vec3::splat(f32::MIN_POSITIVE));
    let q = ((point - bounds.min) * scale).clamp(Vec3::ZERO, Vec3::splat(top));
    morton3(q.x as u32, q.y as u32, q.z as u32)
}

/// Items `0..count` sorted by `code_of(i)` (30 bits), ties in index order: the
/// sorted codes, and the item at each sorted position.
fn sorted_by_code(count: usize, code_of: impl Fn(usize) -> u32 + Sync) -> (Vec<u32>, Vec<u32>) {
    // The code in the high 32 bits, item index in the low 32: sorting by the high
    // half alone keeps equal codes in index order (LSD radix is stable).
    let mut keyed: Vec<u64> = (0..count).into_par_iter().with_min_len(CHUNK).map(|i| (code_of(i) as u64) << 32 | i as u64).collect();
    radix_sort_high_half(&mut keyed);
    let codes: Vec<u32> = keyed.par_iter().with_min_len(CHUNK).map(|k| (k >> 32) as u32).collect();
    let order: Vec<u32> = keyed.par_iter().with_min_len(CHUNK).map(|&k| k as u32).collect();
    (codes, order)
}

/// Stable LSD radix sort of `keys` by their high 32 bits, which hold a
/// `3 × MORTON_BITS`-bit code: 10 bits per pass. Each pass runs in parallel over
/// contiguous parts of the keys: every part counts its digits, and the offsets
/// (digit-major, part-minor) give each part its own disjoint slots per digit, so
/// the scatter needs no synchronisation and stays stable.
fn radix_sort_high_half(keys: &mut Vec<u64>) {
    const DIGIT: u32 = 10;
    const BUCKETS: usize = 1 << DIGIT;
    let n = keys.len();
    let part_len = n.div_ceil(4 * rayon::current_num_threads()).max(CHUNK);
    let mut buffer = vec![0u64; n];
    for pass in 0..(3 * MORTON_BITS).div_ceil(DIGIT) {
        let shift = 32 + DIGIT * pass;
        let digit_of = move |k: u64| ((k >> shift) as usize) & (BUCKETS - 1);
        let counts: Vec<Vec<usize>> = keys
            .par_chunks(part_len)
            .map(|part| {
                let mut counts = vec![0usize; BUCKETS];
                for &k in part {
                    counts[digit_of(k)] += 1;
                }
                counts
            })
            .collect();
        if (0..BUCKETS).any(|d| counts.iter().map(|c| c[d]).sum::<usize>() == n) {
            continue; // every key has the same digit: this pass would not move anything
        }
        let mut offsets = vec![vec![0usize; BUCKETS]; counts.len()];
        let mut running = 0;
        for d in 0..BUCKETS {
            for (part, part_counts) in counts.iter().enumerate() {
                offsets[part][d] = running;
                running += part_counts[d];
            }
        }
        let out = ScatterTarget(buffer.as_mut_ptr());
        let out = &out;
        keys.par_chunks(part_len).zip(offsets.into_par_iter()).for_each(|(part, mut slots)| {
            for &k in part {
                let d = digit_of(k);
                // SAFETY: the slots of (part, digit) are `counts[part][d]` distinct
                // indices below `n`, disjoint from every other part's and digit's,
                // and each is written once.
                unsafe { out.write(slots[d], k) };
                slots[d] += 1;
            }
        });
        std::mem::swap(keys, &mut buffer);
    }
}

/// The radix sort's output buffer, written at disjoint indices from several threads.
struct ScatterTarget(*mut u64);

// SAFETY: threads only write distinct elements (see `radix_sort_high_half`).
unsafe impl Sync for ScatterTarget {}

impl ScatterTarget {
    /// # Safety
    /// `index` is in bounds and no other thread touches it during the scatter.
    #[inline]
    unsafe fn write(&self, index: usize, value: u64) {
        unsafe { *self.0.add(index) = value };
    }
}

/// Items sorted by a 30-bit Morton code (ties in index order): the first half of a
/// build ([`Bvh::build_sorted`]).
pub struct MortonOrder {
    codes: Vec<u32>,
    order: Vec<u32>,
}

impl MortonOrder {
    /// Items `0..count` sorted by `code_of(i)`.
    pub fn by_codes(count: usize, code_of: impl Fn(usize) -> u32 + Sync) -> MortonOrder {
        // Node and leaf indices must stay below the leaf tag bit.
        assert!(count < 1 << 30, "too many items for a u32-indexed BVH");
        let (codes, order) = sorted_by_code(count, code_of);
        MortonOrder { codes, order }
    }

    /// An order sorted by the caller: `order[p]` = the item at sorted position `p`,
    /// `codes[p]` its code, non-decreasing.
    pub fn from_sorted(codes: Vec<u32>, order: Vec<u32>) -> MortonOrder {
        assert_eq!(codes.len(), order.len(), "one code per sorted item");
        assert!(order.len() < 1 << 30, "too many items for a u32-indexed BVH");
        debug_assert!(codes.windows(2).all(|w| w[0] <= w[1]), "codes are not sorted");
        MortonOrder { codes, order }
    }

    /// The item at each sorted position.
    pub fn items(&self) -> &[u32] {
        &self.order
    }
}

/// The nodes and leaves over items with sorted `codes`, `box_at(p)` = the box of the
/// item at sorted position `p`. The tree's shape depends on the codes alone; the
/// leaves are filled from the sorted items, and node bounds are then taken
/// bottom-up.
fn assemble(codes: &[u32], box_at: impl Fn(usize) -> Aabb + Sync) -> (Vec<Node>, Vec<Leaf>) {
    if codes.is_empty() {
        return (Vec::new(), Vec::new());
    }
    debug_assert!(codes.windows(2).all(|w| w[0] <= w[1]), "codes are not sorted");
    let (mut nodes, leaf_count) = build_parallel(codes, 0, codes.len(), PARALLEL_BUILD_DEPTH);
    let ranges = leaf_ranges(&nodes);
    debug_assert_eq!(ranges.len(), leaf_count as usize);
    let mut leaves = Vec::with_capacity(ranges.len());
    ranges.par_iter().with_min_len(CHUNK / LEAF_SIZE).map(|&(start, end)| Leaf::new((start..end).map(&box_at))).collect_into_vec(&mut leaves);
    // Children follow their parent in depth-first order, so a reverse sweep sees
    // both children of a node before the node.
    for index in (0..nodes.len()).rev() {
        let node = nodes[index];
        nodes[index].bounds = if node.is_leaf() {
            leaves[node.leaf()].bounds()
        } else {
            nodes[index + 1].bounds.union(nodes[node.right as usize].bounds)
        };
    }
    (nodes, leaves)
}

/// [`build_range`] with the top `depth` levels forked across threads; each half is
/// built into its own array and the two are appended behind their parent. Returns
/// the nodes and the number of leaves among them.
fn build_parallel(codes: &[u32], start: usize, end: usize, depth: u32) -> (Vec<Node>, u32) {
    if depth == 0 || end - start <= 4 * CHUNK {
        let mut nodes = Vec::with_capacity(2 * (end - start) / LEAF_SIZE + 1);
        let mut leaves = 0;
        build_range(codes, start, end, &mut nodes, &mut leaves);
        return (nodes, leaves);
    }
    let split = split_position(codes, start, end);
    let ((left, left_leaves), (right, right_leaves)) =
        rayon::join(|| build_parallel(codes, start, split, depth - 1), || build_parallel(codes, split, end, depth - 1));
    let mut nodes = Vec::with_capacity(1 + left.len() + right.len());
    let right_index = 1 + left.len() as u32;
    nodes.push(Node { bounds: Aabb::EMPTY, start: start as u32, end: end as u32, right: right_index });
    let shifted = |n: &Node, by: u32, leaves_by: u32| Node { right: n.right + if n.is_leaf() { leaves_by } else { by }, ..*n };
    nodes.extend(left.iter().map(|n| shifted(n, 1, 0)));
    nodes.extend(right.iter().map(|n| shifted(n, right_index, left_leaves)));
    (nodes, left_leaves + right_leaves)
}

/// The sorted-position range of every leaf, in leaf-index order (leaf nodes appear
/// in the node array in that order).
fn leaf_ranges(nodes: &[Node]) -> Vec<(usize, usize)> {
    nodes.iter().filter(|n| n.is_leaf()).map(|n| (n.start as usize, n.end as usize)).collect()
}

/// Closed bounds of face `f`.
#[inline]
pub fn face_box(mesh: &Mesh, f: usize) -> Aabb {
    let [a, b, c] = mesh.triangles[f].map(|v| mesh.positions[v as usize]);
    Aabb { min: a.min(b).min(c), max: a.max(b).max(c) }
}

/// Closed bounds of every triangle, in face order.
pub fn face_boxes(mesh: &Mesh) -> Vec<Aabb> {
    (0..mesh.triangles.len()).into_par_iter().with_min_len(CHUNK).map(|f| face_box(mesh, f)).collect()
}

/// Nodes over sorted items `start..end`, depth first, with their bounds left empty
/// (the caller fills them in from the leaves).
fn build_range(codes: &[u32], start: usize, end: usize, nodes: &mut Vec<Node>, leaves: &mut u32) {
    let index = nodes.len();
    nodes.push(Node { bounds: Aabb::EMPTY, start: start as u32, end: end as u32, right: 0 });
    if end - start <= LEAF_SIZE {
        nodes[index].right = LEAF_NODE | *leaves;
        *leaves += 1;
    } else {
        let split = split_position(codes, start, end);
        build_range(codes, start, split, nodes, leaves);
        nodes[index].right = nodes.len() as u32;
        build_range(codes, split, end, nodes, leaves);
    }
}

/// Where the highest differing Morton bit of the sorted range `start..end` flips,
/// or the middle if all codes are equal. Always strictly inside the range.
fn split_position(codes: &[u32], start: usize, end: usize) -> usize {
    let (first, last) = (codes[start], codes[end - 1]);
    if first == last {
        return (start + end) / 2;
    }
    let bit = 31 - (first ^ last).leading_zeros();
    let prefix_mask = !((1u32 << bit) - 1) & !(1u32 << bit);
    let high_half = (first & prefix_mask) | (1u32 << bit);
    // First position whose code has the bit set.
    start + codes[start..end].partition_point(|&c| c < high_half)
}

/// Interleaves the low 10 bits of x, y, z.
fn morton3(x: u32, y: u32, z: u32) -> u32 {
    fn spread(v: u32) -> u32 {
        let mut v = v & 0x3ff;
        v = (v | v << 16) & 0x030000ff;
        v = (v | v << 8) & 0x0300f00f;
        v = (v | v << 4) & 0x030c30c3;
        v = (v | v << 2) & 0x09249249;
        v
    }
    spread(x) | spread(y) << 1 | spread(z) << 2
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every pair `[i, j]`, i < j, of overlapping boxes that `keep` accepts.
    fn overlapping_pairs(boxes: &[Aabb], keep: impl Fn(usize, usize) -> bool) -> Vec<[u32; 2]> {
        let mut pairs = Vec::new();
        for i in 0..boxes.len() {
            for j in i + 1..boxes.len() {
                if boxes[i].overlaps(&boxes[j]) && keep(i, j) {
                    pairs.push([i as u32, j as u32]);
                }
            }
        }
        pairs
    }

    /// A seeded LCG drawing uniform floats in [0, 1).
    fn unit_lcg(mut seed: u64) -> impl FnMut() -> f32 {
        move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    #[test]
    fn self_overlaps_match_all_pairs() {
        // A jittered grid of boxes, some touching exactly.
        let mut boxes = Vec::new();
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 33) % 1000) as f32 / 100.0
        };
        for _ in 0..500 {
            let min = Vec3::new(rnd(), rnd(), rnd());
            let size = Vec3::new(rnd(), rnd(), rnd()) * 0.1;
            boxes.push(Aabb { min, max: min + size });
        }
        boxes.push(Aabb { min: Vec3::splat(20.0), max: Vec3::splat(21.0) });
        boxes.push(Aabb { min: Vec3::splat(21.0), max: Vec3::splat(22.0) });
        let bvh = Bvh::build(&boxes);
        let found = bvh.self_overlaps(|_, _| true);
        assert_eq!(found, overlapping_pairs(&boxes, |_, _| true));
        assert!(found.contains(&[500, 501]));
    }

    #[test]
    fn many_boxes_match_all_pairs() {
        // Enough boxes for the parallel build and the unrolled traversal to matter,
        // with clusters of identical centres (equal Morton codes).
        let mut rnd = unit_lcg(987654321);
        let mut boxes = Vec::new();
        for i in 0..6000 {
            let c = if i % 10 == 0 { Vec3::splat(0.5) } else { Vec3::new(rnd(), rnd(), rnd()) * 10.0 };
            let h = Vec3::new(rnd(), rnd(), rnd()) * 0.15;
            boxes.push(Aabb { min: c - h, max: c + h });
        }
        let found = Bvh::build(&boxes).self_overlaps(|_, _| true);
        assert_eq!(found, overlapping_pairs(&boxes, |_, _| true));
    }

    #[test]
    fn unshared_overlaps_match_all_pairs_on_both_leaf_paths() {
        // Boxes with keys drawn from a small range, so that many overlapping pairs
        // share one and must be dropped; the SSE and AVX2 leaf tests must agree.
        let mut rnd = unit_lcg(55555);
        let mut boxes = Vec::new();
        let mut keys = Vec::new();
        for i in 0..3000u32 {
            let c = Vec3::new(rnd(), rnd(), rnd()) * 6.0;
            let h = Vec3::new(rnd(), rnd(), rnd()) * 0.3;
            boxes.push(Aabb { min: c - h, max: c + h });
            keys.push([i % 97, 97 + i % 89, 200 + (i * 7) % 83]);
        }
        let bvh = Bvh::build(&boxes);
        let leaf_keys = bvh.leaf_keys(|p| keys[bvh.item(p) as usize]);
        let expected = overlapping_pairs(&boxes, |i, j| !keys[i].iter().any(|k| keys[j].contains(k)));
        assert!(expected.len() > 1000);
        for avx2 in [false, avx2_available()] {
            let found = bvh.item_pairs(bvh.traverse::<true, _>(&leaf_keys, |_, _| true, &AtomicBool::new(false), avx2));
            assert_eq!(found, expected, "avx2 = {avx2}");
            let all = bvh.item_pairs(bvh.traverse::<false, _>(&[], |_, _| true, &AtomicBool::new(false), avx2));
            assert_eq!(all, bvh.self_overlaps(|_, _| true), "avx2 = {avx2}");
        }
    }

    #[test]
    fn radix_sort_is_stable_on_the_high_half() {
        // Codes over the full 30 bits, with repeats.
        let mut keys: Vec<u64> = (0..100_000u64).map(|i| ((i % 12_000) * 2_654_435_761 % (1 << 30)) << 32 | i).collect();
        let mut expected = keys.clone();
        expected.sort_by_key(|k| k >> 32);
        radix_sort_high_half(&mut keys);
        assert_eq!(keys, expected);
    }

    #[test]
    fn morton_interleaves() {
        assert_eq!(morton3(1, 0, 0), 1);
        assert_eq!(morton3(0, 1, 0), 2);
        assert_eq!(morton3(0, 0, 1), 4);
        assert_eq!(morton3(3, 0, 0), 0b1001);
        assert_eq!(morton3(0x3ff, 0x3ff, 0x3ff), (1u32 << 30) - 1);
    }
}

