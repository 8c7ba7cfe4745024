//! Bounding volume hierarchy over axis-aligned boxes: the broad phase of the
//! self-intersection check.
//!
//! Built as a linear BVH: items are sorted by the Morton code of their box centre
//! (parallel sort), and each node splits its range where the highest differing
//! Morton bit changes, so siblings are spatially separated. Nodes live in one flat
//! array in depth-first order (left child directly after its parent) and every node
//! covers a contiguous range of the sorted items. That range lets a query skip whole
//! subtrees of items it has already been paired with, which is how the self-overlap
//! traversal reports each pair once without a hash set.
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

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    /// Range `start..end` of sorted items under this node.
    start: u32,
    end: u32,
    /// Index of the right child for an inner node; 0 for a leaf (index 0 is the root,
    /// never anyone's child).
    right: u32,
}

/// Leaves hold at most this many items: small enough that a leaf test rarely
/// touches a box it did not need, large enough to keep the node array short.
const LEAF_SIZE: usize = 8;

/// Morton bits per axis: 10 × 3 = 30 bits, a 1024³ grid over the box centres, fine
/// enough that cells rarely hold more than a leaf's worth of faces; items with equal
/// codes are split at the median.
const MORTON_BITS: u32 = 10;

#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Item index (e.g. face index) at each sorted position.
    order: Vec<u32>,
    /// Item boxes in sorted order, so that leaf tests read memory linearly.
    boxes: Vec<Aabb>,
}

impl Bvh {
    /// Builds the hierarchy over `boxes`; item `i` is `boxes[i]`.
    pub fn build(boxes: &[Aabb]) -> Bvh {
        assert!(boxes.len() < u32::MAX as usize, "too many items for a u32-indexed BVH");
        if boxes.is_empty() {
            return Bvh { nodes: Vec::new(), order: Vec::new(), boxes: Vec::new() };
        }
        let centres_bounds = boxes
            .par_iter()
            .with_min_len(CHUNK)
            .map(|b| {
                let c = b.centre();
                Aabb { min: c, max: c }
            })
            .reduce(|| Aabb::EMPTY, Aabb::union);
        let top = ((1u32 << MORTON_BITS) - 1) as f32;
        let scale = Vec3::splat(top) / (centres_bounds.max - centres_bounds.min).max(Vec3::splat(f32::MIN_POSITIVE));
        // Morton code in the high 32 bits, item index in the low 32: sorting by the
        // high half alone keeps equal codes in index order (LSD radix is stable).
        let mut keyed: Vec<u64> = boxes
            .par_iter()
            .with_min_len(CHUNK)
            .enumerate()
            .map(|(i, b)| {
                let q = ((b.centre() - centres_bounds.min) * scale).clamp(Vec3::ZERO, Vec3::splat(top));
                (morton3(q.x as u32, q.y as u32, q.z as u32) as u64) << 32 | i as u64
            })
            .collect();
        radix_sort_high_half(&mut keyed);
        let codes: Vec<u32> = keyed.par_iter().with_min_len(CHUNK).map(|k| (k >> 32) as u32).collect();
        let order: Vec<u32> = keyed.par_iter().with_min_len(CHUNK).map(|&k| k as u32).collect();
        drop(keyed);
        let sorted_boxes: Vec<Aabb> = order.par_iter().with_min_len(CHUNK).map(|&i| boxes[i as usize]).collect();
        let nodes = build_parallel(&codes, &sorted_boxes, 0, boxes.len(), PARALLEL_BUILD_DEPTH);
        Bvh { nodes, order, boxes: sorted_boxes }
    }

    /// One box per triangle of `mesh`, item `f` = face `f`.
    pub fn over_faces(mesh: &Mesh) -> Bvh {
        Bvh::build(&face_boxes(mesh))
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
    #[inline]
    pub fn item_box(&self, position: usize) -> &Aabb {
        &self.boxes[position]
    }

    /// Calls `visit(position)` for every sorted position `>= first_position` whose
    /// item box overlaps `query`. `stack` is scratch space, reused across calls.
    pub fn for_each_overlap(&self, query: &Aabb, first_position: usize, stack: &mut Vec<u32>, mut visit: impl FnMut(usize)) {
        if self.nodes.is_empty() {
            return;
        }
        let first = first_position as u32;
        stack.clear();
        stack.push(0);
        while let Some(index) = stack.pop() {
            let node = &self.nodes[index as usize];
            if node.end <= first || !node.bounds.overlaps(query) {
                continue;
            }
            if node.right == 0 {
                for position in node.start.max(first)..node.end {
                    if self.boxes[position as usize].overlaps(query) {
                        visit(position as usize);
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
        if self.nodes.is_empty() {
            return Vec::new();
        }
        let mut tasks = Vec::new();
        self.split_self_task(0, PARALLEL_TRAVERSAL_DEPTH, &mut tasks);
        let mut pairs: Vec<[u32; 2]> = tasks
            .par_iter()
            .fold(
                || (Vec::with_capacity(128), Vec::new()),
                |(mut stack, mut found), &task| {
                    match task {
                        Task::Within(node) => self.within(node, &mut stack, &accept, &mut found),
                        Task::Between(a, b) => self.between(a, b, &mut stack, &accept, &mut found),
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
            });
        pairs.par_sort_unstable();
        pairs
    }

    fn split_self_task(&self, index: u32, depth: u32, tasks: &mut Vec<Task>) {
        let node = &self.nodes[index as usize];
        if depth == 0 || node.right == 0 {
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
        if depth == 0 || (na.right == 0 && nb.right == 0) {
            tasks.push(Task::Between(a, b));
            return;
        }
        // Descend into the larger inner node.
        if nb.right == 0 || (na.right != 0 && na.end - na.start >= nb.end - nb.start) {
            self.split_pair_task(a + 1, b, depth - 1, tasks);
            self.split_pair_task(na.right, b, depth - 1, tasks);
        } else {
            self.split_pair_task(a, b + 1, depth - 1, tasks);
            self.split_pair_task(a, nb.right, depth - 1, tasks);
        }
    }

    /// Every overlapping pair inside subtree `root`.
    fn within<F: Fn(usize, usize) -> bool>(&self, root: u32, stack: &mut Vec<(u32, u32)>, accept: &F, found: &mut Vec<[u32; 2]>) {
        // (a, a) on the stack means "pairs within a".
        stack.clear();
        stack.push((root, root));
        self.drain(stack, accept, found);
    }

    /// Every overlapping pair with one item under `a` and one under `b` (disjoint subtrees).
    fn between<F: Fn(usize, usize) -> bool>(&self, a: u32, b: u32, stack: &mut Vec<(u32, u32)>, accept: &F, found: &mut Vec<[u32; 2]>) {
        stack.clear();
        stack.push((a, b));
        self.drain(stack, accept, found);
    }

    fn drain<F: Fn(usize, usize) -> bool>(&self, stack: &mut Vec<(u32, u32)>, accept: &F, found: &mut Vec<[u32; 2]>) {
        while let Some((a, b)) = stack.pop() {
            let na = &self.nodes[a as usize];
            if a == b {
                if na.right == 0 {
                    for i in na.start..na.end {
                        let bi = &self.boxes[i as usize];
                        for j in i + 1..na.end {
                            if bi.overlaps(&self.boxes[j as usize]) {
                                self.offer(i, j, accept, found);
                            }
                        }
                    }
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
            match (na.right == 0, nb.right == 0) {
                (true, true) => {
                    for i in na.start..na.end {
                        let bi = &self.boxes[i as usize];
                        if !bi.overlaps(&nb.bounds) {
                            continue;
                        }
                        for j in nb.start..nb.end {
                            if bi.overlaps(&self.boxes[j as usize]) {
                                self.offer(i, j, accept, found);
                            }
                        }
                    }
                }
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

    #[inline]
    fn offer<F: Fn(usize, usize) -> bool>(&self, i: u32, j: u32, accept: &F, found: &mut Vec<[u32; 2]>) {
        if accept(i as usize, j as usize) {
            let (f, g) = (self.order[i as usize], self.order[j as usize]);
            found.push([f.min(g), f.max(g)]);
        }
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

/// Stable LSD radix sort of `keys` by their high 32 bits, 8 bits per pass.
fn radix_sort_high_half(keys: &mut Vec<u64>) {
    let mut buffer = vec![0u64; keys.len()];
    for pass in 0..4 {
        let shift = 32 + 8 * pass;
        let mut counts = [0usize; 256];
        for &k in keys.iter() {
            counts[((k >> shift) & 0xff) as usize] += 1;
        }
        if counts.contains(&keys.len()) {
            continue; // every key has the same digit: this pass would not move anything
        }
        let mut offset = 0;
        for c in counts.iter_mut() {
            let n = *c;
            *c = offset;
            offset += n;
        }
        for &k in keys.iter() {
            let digit = ((k >> shift) & 0xff) as usize;
            buffer[counts[digit]] = k;
            counts[digit] += 1;
        }
        std::mem::swap(keys, &mut buffer);
    }
}

/// [`build_range`] with the top `depth` levels forked across threads; each half is
/// built into its own array and the two are appended behind their parent.
fn build_parallel(codes: &[u32], boxes: &[Aabb], start: usize, end: usize, depth: u32) -> Vec<Node> {
    if depth == 0 || end - start <= 4 * CHUNK {
        let mut nodes = Vec::with_capacity(2 * (end - start) / LEAF_SIZE + 1);
        build_range(codes, boxes, start, end, &mut nodes);
        return nodes;
    }
    let split = split_position(codes, start, end);
    let (left, right) =
        rayon::join(|| build_parallel(codes, boxes, start, split, depth - 1), || build_parallel(codes, boxes, split, end, depth - 1));
    let mut nodes = Vec::with_capacity(1 + left.len() + right.len());
    let right_index = 1 + left.len() as u32;
    nodes.push(Node { bounds: left[0].bounds.union(right[0].bounds), start: start as u32, end: end as u32, right: right_index });
    let shifted = |n: &Node, by: u32| Node { right: if n.right == 0 { 0 } else { n.right + by }, ..*n };
    nodes.extend(left.iter().map(|n| shifted(n, 1)));
    nodes.extend(right.iter().map(|n| shifted(n, right_index)));
    nodes
}

/// Closed bounds of every triangle, in face order.
pub fn face_boxes(mesh: &Mesh) -> Vec<Aabb> {
    mesh.triangles
        .par_iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| mesh.positions[v as usize]);
            Aabb { min: a.min(b).min(c), max: a.max(b).max(c) }
        })
        .collect()
}

fn build_range(codes: &[u32], boxes: &[Aabb], start: usize, end: usize, nodes: &mut Vec<Node>) -> Aabb {
    let index = nodes.len();
    nodes.push(Node { bounds: Aabb::EMPTY, start: start as u32, end: end as u32, right: 0 });
    let bounds = if end - start <= LEAF_SIZE {
        boxes[start..end].iter().fold(Aabb::EMPTY, |b, x| b.union(*x))
    } else {
        let split = split_position(codes, start, end);
        let left = build_range(codes, boxes, start, split, nodes);
        nodes[index].right = nodes.len() as u32;
        let right = build_range(codes, boxes, split, end, nodes);
        left.union(right)
    };
    nodes[index].bounds = bounds;
    bounds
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
        let mut expected = Vec::new();
        for i in 0..boxes.len() {
            for j in i + 1..boxes.len() {
                if boxes[i].overlaps(&boxes[j]) {
                    expected.push([i as u32, j as u32]);
                }
            }
        }
        assert_eq!(found, expected);
        assert!(found.contains(&[500, 501]));
    }

    #[test]
    fn many_boxes_match_all_pairs() {
        // Enough boxes for the parallel build and the unrolled traversal to matter,
        // with clusters of identical centres (equal Morton codes).
        let mut seed = 987654321u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut boxes = Vec::new();
        for i in 0..6000 {
            let c = if i % 10 == 0 { Vec3::splat(0.5) } else { Vec3::new(rnd(), rnd(), rnd()) * 10.0 };
            let h = Vec3::new(rnd(), rnd(), rnd()) * 0.15;
            boxes.push(Aabb { min: c - h, max: c + h });
        }
        let found = Bvh::build(&boxes).self_overlaps(|_, _| true);
        let mut expected = Vec::new();
        for i in 0..boxes.len() {
            for j in i + 1..boxes.len() {
                if boxes[i].overlaps(&boxes[j]) {
                    expected.push([i as u32, j as u32]);
                }
            }
        }
        assert_eq!(found, expected);
    }

    #[test]
    fn radix_sort_is_stable_on_the_high_half() {
        let mut keys: Vec<u64> = (0..1000u64).map(|i| ((i * 7919) % 97) << 32 | i).collect();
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
