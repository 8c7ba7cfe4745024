//! The build variants: items sorted by Morton code, split where the highest differing bit
//! flips, leaves filled from the sorted items, node bounds taken bottom-up.
use rayon::prelude::*;

use super::aabb::bounds_of;
use super::leaf::LEAF_SIZE;
use super::morton::{morton_code, MortonOrder};
use super::{face_box, Aabb, Bvh, Leaf, Node, CHUNK, LEAF_NODE};
use crate::mesh::Mesh;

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
}

/// Depth to which the tree build forks.
const PARALLEL_BUILD_DEPTH: u32 = 4;

/// The nodes and leaves over items with sorted `codes`, `box_at(p)` = the box of the
/// item at sorted position `p`. The tree's shape depends on the codes alone; the
/// leaves are filled from the sorted items, and node bounds are then taken
/// bottom-up.
pub(super) fn assemble(codes: &[u32], box_at: impl Fn(usize) -> Aabb + Sync) -> (Vec<Node>, Vec<Leaf>) {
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
pub(super) fn leaf_ranges(nodes: &[Node]) -> Vec<(usize, usize)> {
    nodes.iter().filter(|n| n.is_leaf()).map(|n| (n.start as usize, n.end as usize)).collect()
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
