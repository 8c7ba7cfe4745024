//! Bounding volume hierarchy over axis-aligned boxes: the broad phase of the
//! self-intersection check.
//!
//! Built as a linear BVH: items are sorted by the Morton code of their box centre
//! (parallel key pass, radix sort), and each node splits its range where the
//! highest differing Morton bit changes, so siblings are spatially separated, down
//! to leaves of at most [`LEAF_SIZE`] items. A leaf stores its boxes side by side
//! per axis ([`Leaf`]), so one box is tested against a whole leaf with a few vector
//! compares. Nodes live in one flat array in depth-first order (left child directly
//! after its parent) and every node covers a contiguous range of the sorted items. That
//! range lets a query skip whole subtrees of items it has already been
//! paired with, which is how the self-overlap traversal reports each pair once
//! without a hash set.
//!
//! The parts, by job: [`Aabb`] and face boxes (`aabb`), the SIMD leaves and their keys
//! (`leaf`), Morton codes and the radix sort (`morton`), the build variants (`build`), the
//! public self-overlap queries (`queries`) and the simultaneous-descent traversal behind
//! them (`traverse`).

mod aabb;
mod build;
mod leaf;
mod morton;
mod queries;
mod traverse;

pub use aabb::{face_box, face_boxes, Aabb};
pub use leaf::{LeafKeys, LEAF_SIZE};
pub use morton::{morton_code, morton_sorted_within, MortonOrder};

use leaf::Leaf;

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

#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Item index (e.g. face index) at each sorted position.
    order: Vec<u32>,
    /// Boxes of each leaf node's items, lane `k` = sorted position `start + k`.
    leaves: Vec<Leaf>,
}

impl Bvh {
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
}

/// Items per parallel work unit in the flat passes.
const CHUNK: usize = 8192;

#[cfg(test)]
mod tests;
