//! A static 3-d tree over points: built once (O(n log n)), then queried for the
//! nearest point, the k nearest points, or every point within a radius, one query at a
//! time or as a parallel batch (rayon).
//!
//! Layout, and why: the points are copied into tree order, so a leaf's points are
//! contiguous in memory (one cache-friendly scan per leaf instead of a pointer chase per
//! point). The tree is implicit and balanced: the node covering `[lo, hi)` splits at
//! `mid = lo + (hi - lo) / 2` with every point of `[lo, mid)` at or below, and every point
//! of `[mid, hi)` at or above, the node's split value on its axis. The children of heap
//! node `k` are `2k + 1` and `2k + 2`; the stored per-node data are the axis (one byte),
//! chosen as the widest extent of the node's points so that flat or elongated clouds
//! (scans of walls, cables) split well, and the split value (the right half's smallest
//! coordinate; it must be stored because building the children reorders their points). Ranges of at most [`LEAF`] points
//! are leaves, scanned linearly.
//!
//! Contract: every query is exact (ties between equally near points go to any one of
//! them), distances are returned squared, and indices refer to the slice given to
//! [`KdTree::new`].
use std::sync::atomic::{AtomicU32, AtomicU8, Ordering};

use rayon::prelude::*;

use crate::error::{MeshError, Result};
use crate::Vec3;

/// Most points in one leaf: small enough that a leaf scan is cheap, large enough that the
/// tree has few levels (measured: 8..16 within a few percent of each other here).
pub const LEAF: usize = 12;

/// Below this many points a subtree is built on the calling thread (the fork costs more).
const PARALLEL_BUILD: usize = 32_768;

/// A static KD-tree; see the module documentation.
pub struct KdTree {
    /// The points in tree order.
    points: Vec<Vec3>,
    /// `index[i]` is the caller's index of `points[i]`.
    index: Vec<u32>,
    /// Split axis of heap node `k` (internal nodes only).
    axes: Vec<u8>,
    /// Split value of heap node `k` on its axis.
    splits: Vec<f32>,
}

/// One query's k nearest neighbours kept sorted by squared distance; `k` is small
/// (tens), so insertion into a sorted array beats a heap.
struct Nearest<'a> {
    k: usize,
    found: &'a mut Vec<(u32, f32)>,
}

impl Nearest<'_> {
    /// Squared distance a candidate must beat to enter.
    #[inline]
    fn bound(&self) -> f32 {
        if self.found.len() < self.k { f32::INFINITY } else { self.found[self.k - 1].1 }
    }

    #[inline]
    fn offer(&mut self, i: u32, d: f32) {
        if d >= self.bound() {
            return;
        }
        if self.found.len() == self.k {
            self.found.pop();
        }
        let at = self.found.partition_point(|&(_, e)| e <= d);
        self.found.insert(at, (i, d));
    }
}

impl KdTree {
    /// Builds the tree over `points`. Errors (naming the point) when a coordinate is not
    /// finite, and when there are more points than `u32` indices.
    pub fn new(points: &[Vec3]) -> Result<KdTree> {
        if points.len() > u32::MAX as usize {
            return Err(MeshError::Invalid(format!("{} points exceed the u32 index range", points.len())));
        }
        if let Some((i, p)) = points.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(MeshError::Invalid(format!("point {i} has a non-finite coordinate {p:?}")));
        }
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        let nodes = heap_size(points.len());
        let axes: Vec<AtomicU8> = (0..nodes).map(|_| AtomicU8::new(0)).collect();
        let splits: Vec<AtomicU32> = (0..nodes).map(|_| AtomicU32::new(0)).collect();
        build(points, &mut order, 0, &Split { axes: &axes, values: &splits });
        let tree_points = order.iter().map(|&i| points[i as usize]).collect();
        Ok(KdTree {
            points: tree_points,
            index: order,
            axes: axes.into_iter().map(AtomicU8::into_inner).collect(),
            splits: splits.into_iter().map(|s| f32::from_bits(s.into_inner())).collect(),
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The points in tree order and, beside them, each one's index in the caller's slice
    /// (for scans that want the tree's memory order).
    pub fn points_in_tree_order(&self) -> (&[Vec3], &[u32]) {
        (&self.points, &self.index)
    }

    /// Index and squared distance of the point nearest to `q`; `None` for an empty tree.
    pub fn nearest(&self, q: Vec3) -> Option<(u32, f32)> {
        let mut found = Vec::with_capacity(1);
        self.k_nearest_into(q, 1, &mut found);
        found.first().copied()
    }

    /// The `k` points nearest to `q` (fewer when the tree has fewer), as
    /// `(index, squared distance)` sorted by distance, written into `found` (cleared first;
    /// pass the same vector to many queries to avoid allocating).
    pub fn k_nearest_into(&self, q: Vec3, k: usize, found: &mut Vec<(u32, f32)>) {
        found.clear();
        if k == 0 || self.points.is_empty() {
            return;
        }
        let mut best = Nearest { k, found };
        // Stack of (heap node, lo, hi, lower bound on the squared distance to its points).
        let mut stack: Vec<(usize, usize, usize, f32)> = Vec::with_capacity(64);
        stack.push((0, 0, self.points.len(), 0.0));
        while let Some((node, lo, hi, lower)) = stack.pop() {
            if lower >= best.bound() {
                continue;
            }
            if hi - lo <= LEAF {
                for i in lo..hi {
                    best.offer(self.index[i], (self.points[i] - q).length_squared());
                }
                continue;
            }
            let mid = lo + (hi - lo) / 2;
            let axis = self.axes[node] as usize;
            let delta = q[axis] - self.splits[node];
            let far_lower = lower.max(delta * delta);
            let (near, far) = if delta < 0.0 {
                ((2 * node + 1, lo, mid), (2 * node + 2, mid, hi))
            } else {
                ((2 * node + 2, mid, hi), (2 * node + 1, lo, mid))
            };
            stack.push((far.0, far.1, far.2, far_lower));
            stack.push((near.0, near.1, near.2, lower));
        }
    }

    /// Every point within distance `radius` of `q` (inclusive), as `(index, squared
    /// distance)` in no particular order, written into `found` (cleared first).
    pub fn within_radius_into(&self, q: Vec3, radius: f32, found: &mut Vec<(u32, f32)>) {
        found.clear();
        if self.points.is_empty() || !(radius >= 0.0) {
            return;
        }
        let r2 = radius * radius;
        let mut stack: Vec<(usize, usize, usize)> = Vec::with_capacity(64);
        stack.push((0, 0, self.points.len()));
        while let Some((node, lo, hi)) = stack.pop() {
            if hi - lo <= LEAF {
                for i in lo..hi {
                    let d = (self.points[i] - q).length_squared();
                    if d <= r2 {
                        found.push((self.index[i], d));
                    }
                }
                continue;
            }
            let mid = lo + (hi - lo) / 2;
            let axis = self.axes[node] as usize;
            let delta = q[axis] - self.splits[node];
            // Left holds coordinates <= split, right >= split: a side is skipped only
            // when the ball lies strictly on the other side of the plane.
            if delta >= -radius {
                stack.push((2 * node + 2, mid, hi));
            }
            if delta <= radius {
                stack.push((2 * node + 1, lo, mid));
            }
        }
    }

    /// Whether any point lies within `radius` of `q` (inclusive).
    pub fn any_within(&self, q: Vec3, radius: f32) -> bool {
        self.nearest(q).is_some_and(|(_, d)| d <= radius * radius)
    }

    /// [`KdTree::nearest`] for every query, in parallel; `None` rows only for an empty tree.
    pub fn nearest_batch(&self, queries: &[Vec3]) -> Vec<Option<(u32, f32)>> {
        queries.par_iter().map(|&q| self.nearest(q)).collect()
    }

    /// [`KdTree::k_nearest_into`] for every query, in parallel, as one flat
    /// [`Neighbours`] table with `min(k, len)` columns per query.
    pub fn k_nearest_batch(&self, queries: &[Vec3], k: usize) -> Neighbours {
        let k = k.min(self.points.len());
        let mut indices = vec![0u32; queries.len() * k];
        let mut dist2 = vec![0f32; queries.len() * k];
        if k > 0 {
            indices
                .par_chunks_mut(k)
                .zip(dist2.par_chunks_mut(k))
                .zip(queries.par_iter())
                .for_each_init(
                    || Vec::with_capacity(k),
                    |found, ((row_i, row_d), &q)| {
                        self.k_nearest_into(q, k, found);
                        for (c, &(i, d)) in found.iter().enumerate() {
                            row_i[c] = i;
                            row_d[c] = d;
                        }
                    },
                );
        }
        Neighbours { k, indices, dist2 }
    }
}

/// The answer of [`KdTree::k_nearest_batch`]: row `q` holds query `q`'s neighbours sorted
/// by squared distance.
#[derive(Clone, Debug, Default)]
pub struct Neighbours {
    /// Columns per row.
    pub k: usize,
    pub indices: Vec<u32>,
    pub dist2: Vec<f32>,
}

impl Neighbours {
    pub fn rows(&self) -> usize {
        if self.k == 0 { 0 } else { self.indices.len() / self.k }
    }

    /// Indices of query `q`'s neighbours, nearest first.
    pub fn indices_of(&self, q: usize) -> &[u32] {
        &self.indices[q * self.k..(q + 1) * self.k]
    }

    /// Squared distances of query `q`'s neighbours, ascending.
    pub fn dist2_of(&self, q: usize) -> &[f32] {
        &self.dist2[q * self.k..(q + 1) * self.k]
    }
}

/// Heap slots needed for `n` points: the deepest internal node of a balanced split.
fn heap_size(n: usize) -> usize {
    let mut size = n;
    let mut depth = 0;
    while size > LEAF {
        size = size.div_ceil(2);
        depth += 1;
    }
    (1usize << depth).max(1)
}

/// Per-node outputs of the build, written by disjoint subtrees (possibly in parallel).
struct Split<'a> {
    axes: &'a [AtomicU8],
    values: &'a [AtomicU32],
}

/// Orders `order` (one node's range) into tree order and records the axes and split
/// values of heap node `node` and its descendants.
fn build(points: &[Vec3], order: &mut [u32], node: usize, split: &Split) {
    if order.len() <= LEAF {
        return;
    }
    let (lo, hi) = order.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &i| {
        let p = points[i as usize];
        (lo.min(p), hi.max(p))
    });
    let extent = hi - lo;
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&a, &b| points[a as usize][axis].total_cmp(&points[b as usize][axis]));
    split.axes[node].store(axis as u8, Ordering::Relaxed);
    split.values[node].store(points[order[mid] as usize][axis].to_bits(), Ordering::Relaxed);
    let (left, right) = order.split_at_mut(mid);
    if left.len() + right.len() > PARALLEL_BUILD {
        rayon::join(|| build(points, left, 2 * node + 1, split), || build(points, right, 2 * node + 2, split));
    } else {
        build(points, left, 2 * node + 1, split);
        build(points, right, 2 * node + 2, split);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn cloud(n: usize, seed: u64) -> Vec<Vec3> {
        let mut rng = SplitMix64::new(seed);
        // Anisotropic, with duplicates and a dense cluster: the cases a scan has.
        let mut p: Vec<Vec3> = (0..n)
            .map(|_| Vec3::new(rng.symmetric(10.0), rng.symmetric(1.0), rng.symmetric(0.01)))
            .collect();
        for i in 0..n / 10 {
            p[i] = p[i + n / 2];
        }
        for i in n / 10..n / 5 {
            p[i] = Vec3::splat(0.5) + p[i] * 1e-4;
        }
        p
    }

    fn brute_k(points: &[Vec3], q: Vec3, k: usize) -> Vec<f32> {
        let mut d: Vec<f32> = points.iter().map(|p| (*p - q).length_squared()).collect();
        d.sort_by(f32::total_cmp);
        d.truncate(k);
        d
    }

    #[test]
    fn nearest_and_k_nearest_match_brute_force() {
        for &n in &[0usize, 1, 5, 12, 13, 100, 3_000] {
            let points = cloud(n, n as u64 + 1);
            let tree = KdTree::new(&points).unwrap();
            assert_eq!(tree.len(), n);
            let mut rng = SplitMix64::new(99);
            let queries: Vec<Vec3> = (0..200)
                .map(|i| {
                    if i % 4 == 0 && n > 0 {
                        points[rng.below(n)]
                    } else {
                        Vec3::new(rng.symmetric(12.0), rng.symmetric(2.0), rng.symmetric(0.5))
                    }
                })
                .collect();
            let mut found = Vec::new();
            for &q in &queries {
                for k in [1usize, 3, 16] {
                    tree.k_nearest_into(q, k, &mut found);
                    let want = brute_k(&points, q, k);
                    let got: Vec<f32> = found.iter().map(|f| f.1).collect();
                    assert_eq!(got, want, "n={n} k={k} q={q:?}");
                    for &(i, d) in &found {
                        assert_eq!((points[i as usize] - q).length_squared(), d);
                    }
                }
                match tree.nearest(q) {
                    None => assert_eq!(n, 0),
                    Some((i, d)) => assert_eq!(d, brute_k(&points, q, 1)[0], "{i}"),
                }
            }
            let batch = tree.k_nearest_batch(&queries, 5);
            assert_eq!(batch.k, 5.min(n));
            for (r, &q) in queries.iter().enumerate().take(if n == 0 { 0 } else { queries.len() }) {
                assert_eq!(batch.dist2_of(r), brute_k(&points, q, 5).as_slice());
            }
            let nearest = tree.nearest_batch(&queries);
            assert_eq!(nearest.len(), queries.len());
            assert!(nearest.iter().zip(&queries).all(|(f, &q)| f.map(|f| f.1) == brute_k(&points, q, 1).first().copied()));
        }
    }

    #[test]
    fn radius_query_matches_brute_force() {
        let points = cloud(2_000, 7);
        let tree = KdTree::new(&points).unwrap();
        let mut rng = SplitMix64::new(3);
        let mut found = Vec::new();
        for i in 0..300 {
            let q = if i % 3 == 0 { points[rng.below(points.len())] } else { Vec3::new(rng.symmetric(11.0), rng.symmetric(1.5), 0.0) };
            let r = [0.0f32, 0.05, 0.5, 3.0][i % 4];
            tree.within_radius_into(q, r, &mut found);
            let mut got: Vec<u32> = found.iter().map(|f| f.0).collect();
            got.sort_unstable();
            let want: Vec<u32> =
                (0..points.len() as u32).filter(|&j| (points[j as usize] - q).length_squared() <= r * r).collect();
            assert_eq!(got, want, "q={q:?} r={r}");
            assert_eq!(tree.any_within(q, r), !want.is_empty());
        }
        tree.within_radius_into(Vec3::ZERO, f32::NAN, &mut found);
        assert!(found.is_empty());
    }

    #[test]
    fn large_parallel_build_is_exact() {
        let points = cloud(100_000, 11);
        let tree = KdTree::new(&points).unwrap();
        let mut rng = SplitMix64::new(5);
        let queries: Vec<Vec3> = (0..50).map(|_| Vec3::new(rng.symmetric(10.0), rng.symmetric(1.0), 0.0)).collect();
        for (got, &q) in tree.nearest_batch(&queries).iter().zip(&queries) {
            assert_eq!(got.unwrap().1, brute_k(&points, q, 1)[0]);
        }
    }

    #[test]
    fn rejects_non_finite_points() {
        let e = KdTree::new(&[Vec3::ZERO, Vec3::new(0.0, f32::NAN, 0.0)]).err().unwrap().to_string();
        assert!(e.contains("point 1") && e.contains("non-finite"), "{e}");
        assert!(KdTree::new(&[Vec3::INFINITY]).is_err());
    }
}
