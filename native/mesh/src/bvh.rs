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
const LEAF_SIZE: usize = 4;

/// Morton bits per axis: 21 × 3 = 63 bits of a u64.
const MORTON_BITS: u32 = 21;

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
            .map(|b| {
                let c = b.centre();
                Aabb { min: c, max: c }
            })
            .reduce(|| Aabb::EMPTY, Aabb::union);
        let scale = {
            let extent = (centres_bounds.max - centres_bounds.min).max(Vec3::splat(f32::MIN_POSITIVE));
            Vec3::splat(((1u32 << MORTON_BITS) - 1) as f32) / extent
        };
        let mut keyed: Vec<(u64, u32)> = boxes
            .par_iter()
            .enumerate()
            .map(|(i, b)| {
                let q = ((b.centre() - centres_bounds.min) * scale).clamp(Vec3::ZERO, Vec3::splat(((1u32 << MORTON_BITS) - 1) as f32));
                (morton3(q.x as u32, q.y as u32, q.z as u32), i as u32)
            })
            .collect();
        keyed.par_sort_unstable();
        let codes: Vec<u64> = keyed.iter().map(|k| k.0).collect();
        let order: Vec<u32> = keyed.iter().map(|k| k.1).collect();
        drop(keyed);
        let sorted_boxes: Vec<Aabb> = order.par_iter().map(|&i| boxes[i as usize]).collect();

        let mut nodes = Vec::with_capacity(2 * boxes.len() / LEAF_SIZE + 1);
        build_range(&codes, &sorted_boxes, 0, boxes.len(), &mut nodes);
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

    /// All pairs of items whose boxes overlap, each once as `(a, b)` with `a < b`
    /// in sorted-position order, passed to `accept` which decides whether the pair is
    /// kept. Runs in parallel over the items; the result is sorted.
    pub fn self_overlaps<F>(&self, accept: F) -> Vec<[u32; 2]>
    where
        F: Fn(u32, u32) -> bool + Sync,
    {
        let mut pairs: Vec<[u32; 2]> = (0..self.len())
            .into_par_iter()
            .with_min_len(1024)
            .fold(
                || (Vec::with_capacity(64), Vec::new()),
                |(mut stack, mut found), position| {
                    let item = self.order[position];
                    self.for_each_overlap(&self.boxes[position], position + 1, &mut stack, |other| {
                        let other = self.order[other];
                        if accept(item, other) {
                            found.push([item.min(other), item.max(other)]);
                        }
                    });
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

fn build_range(codes: &[u64], boxes: &[Aabb], start: usize, end: usize, nodes: &mut Vec<Node>) -> Aabb {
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
fn split_position(codes: &[u64], start: usize, end: usize) -> usize {
    let (first, last) = (codes[start], codes[end - 1]);
    if first == last {
        return (start + end) / 2;
    }
    let bit = 63 - (first ^ last).leading_zeros();
    let prefix_mask = !((1u64 << bit) - 1) & !(1u64 << bit);
    let high_half = (first & prefix_mask) | (1u64 << bit);
    // First position whose code has the bit set.
    start + codes[start..end].partition_point(|&c| c < high_half)
}

/// Interleaves the low 21 bits of x, y, z.
fn morton3(x: u32, y: u32, z: u32) -> u64 {
    fn spread(v: u32) -> u64 {
        let mut v = (v as u64) & 0x1f_ffff;
        v = (v | v << 32) & 0x1f00000000ffff;
        v = (v | v << 16) & 0x1f0000ff0000ff;
        v = (v | v << 8) & 0x100f00f00f00f00f;
        v = (v | v << 4) & 0x10c30c30c30c30c3;
        v = (v | v << 2) & 0x1249249249249249;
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
    fn morton_interleaves() {
        assert_eq!(morton3(1, 0, 0), 1);
        assert_eq!(morton3(0, 1, 0), 2);
        assert_eq!(morton3(0, 0, 1), 4);
        assert_eq!(morton3(3, 0, 0), 0b1001);
        assert_eq!(morton3(0x1f_ffff, 0x1f_ffff, 0x1f_ffff), (1u64 << 63) - 1);
    }
}
