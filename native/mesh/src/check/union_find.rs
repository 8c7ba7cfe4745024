//! Lock-free union–find for parallel connected components (shells).
//!
//! Roots are always linked from the larger index to the smaller one with a
//! compare-and-swap, so no cycle can form however threads interleave; path halving
//! only ever replaces a parent by an ancestor, which keeps every path valid.
use std::sync::atomic::{AtomicU32, Ordering::Relaxed};

pub struct ConcurrentUnionFind {
    parent: Vec<AtomicU32>,
}

impl ConcurrentUnionFind {
    pub fn new(n: usize) -> Self {
        ConcurrentUnionFind { parent: (0..n as u32).map(AtomicU32::new).collect() }
    }

    pub fn find(&self, mut x: u32) -> u32 {
        loop {
            let p = self.parent[x as usize].load(Relaxed);
            if p == x {
                return x;
            }
            let grandparent = self.parent[p as usize].load(Relaxed);
            if grandparent != p {
                // Path halving; losing the race is harmless.
                let _ = self.parent[x as usize].compare_exchange_weak(p, grandparent, Relaxed, Relaxed);
            }
            x = grandparent;
        }
    }

    pub fn union(&self, a: u32, b: u32) {
        let (mut a, mut b) = (a, b);
        loop {
            a = self.find(a);
            b = self.find(b);
            if a == b {
                return;
            }
            let (high, low) = if a > b { (a, b) } else { (b, a) };
            if self.parent[high as usize].compare_exchange(high, low, Relaxed, Relaxed).is_ok() {
                return;
            }
        }
    }

    /// Number of sets among the elements (after all unions have finished).
    pub fn count_roots(&self) -> usize {
        self.parent.iter().enumerate().filter(|(i, p)| p.load(Relaxed) == *i as u32).count()
    }
}

/// Sequential union–find with parity, for the orientability test: each element
/// carries a bit "flipped relative to its root".
pub struct ParityUnionFind {
    parent: Vec<u32>,
    parity: Vec<bool>,
}

impl ParityUnionFind {
    pub fn new(n: usize) -> Self {
        ParityUnionFind { parent: (0..n as u32).collect(), parity: vec![false; n] }
    }

    /// Root of `x` and the parity of `x` relative to it.
    pub fn find(&mut self, x: u32) -> (u32, bool) {
        let mut root = x;
        let mut parity = false;
        while self.parent[root as usize] != root {
            parity ^= self.parity[root as usize];
            root = self.parent[root as usize];
        }
        // Compress: point every node on the path straight at the root.
        let mut node = x;
        let mut node_parity = parity;
        while self.parent[node as usize] != root && node != root {
            let next = self.parent[node as usize];
            let next_parity = node_parity ^ self.parity[node as usize];
            self.parent[node as usize] = root;
            self.parity[node as usize] = node_parity;
            node = next;
            node_parity = next_parity;
        }
        (root, parity)
    }

    /// Records that `a` and `b` differ by `relation` (true = opposite). Returns false
    /// if that contradicts what is already known.
    pub fn relate(&mut self, a: u32, b: u32, relation: bool) -> bool {
        let (ra, pa) = self.find(a);
        let (rb, pb) = self.find(b);
        if ra == rb {
            return (pa ^ pb) == relation;
        }
        self.parent[rb as usize] = ra;
        self.parity[rb as usize] = pa ^ pb ^ relation;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parity_detects_odd_cycle() {
        let mut uf = ParityUnionFind::new(4);
        assert!(uf.relate(0, 1, true));
        assert!(uf.relate(1, 2, true));
        assert!(uf.relate(2, 3, false));
        assert!(uf.relate(0, 3, false));
        assert!(!uf.relate(0, 2, true));
        assert!(!(uf.find(3).1 ^ uf.find(0).1), "0 and 3 have the same orientation");
    }

    #[test]
    fn concurrent_components() {
        let uf = ConcurrentUnionFind::new(10);
        uf.union(3, 7);
        uf.union(7, 9);
        uf.union(0, 1);
        assert_eq!(uf.count_roots(), 7);
        assert_eq!(uf.find(9), uf.find(3));
    }
}
