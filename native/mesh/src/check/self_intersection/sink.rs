//! Where the self-intersection search puts what it finds, in memory bounded by the
//! face count however many pairs intersect.
//!
//! A mesh can have a quadratic number of intersecting pairs: 100k faces stacked on
//! top of each other are 5 billion of them, 40 GB as a list. So the search keeps the
//! exact counts (one counter per face, so every face in a pair is known too) and
//! lists the pairs only up to a cap; the caller learns from the counts whether the
//! list is complete.
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Mutex;

/// Intersecting pairs, recorded by the search's threads at once.
pub(super) struct PairSink {
    /// Pairs each face (by sorted position) is part of. A face meets at most every
    /// other face, and face indices are u32, so a u32 cannot overflow.
    per_face: Vec<AtomicU32>,
    listed: Mutex<Vec<[u32; 2]>>,
    /// Set once `listed` holds `cap` pairs (or could not grow): later pairs are only
    /// counted, without taking the lock.
    full: AtomicBool,
    cap: usize,
}

impl PairSink {
    /// A sink for `faces` faces that lists at most `cap` pairs.
    pub(super) fn new(faces: usize, cap: usize) -> PairSink {
        PairSink {
            per_face: (0..faces).map(|_| AtomicU32::new(0)).collect(),
            listed: Mutex::new(Vec::new()),
            full: AtomicBool::new(cap == 0),
            cap,
        }
    }

    /// Records the intersecting pair of sorted positions `p` and `q` (p ≠ q), found once.
    pub(super) fn record(&self, p: u32, q: u32) {
        self.per_face[p as usize].fetch_add(1, Ordering::Relaxed);
        self.per_face[q as usize].fetch_add(1, Ordering::Relaxed);
        if self.full.load(Ordering::Relaxed) {
            return;
        }
        let mut listed = self.listed.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        // An allocation failure stops the list, not the process: the counts go on.
        if listed.len() >= self.cap || listed.try_reserve(1).is_err() {
            self.full.store(true, Ordering::Relaxed);
        } else {
            listed.push([p.min(q), p.max(q)]);
        }
    }

    /// Exact number of pairs recorded, the sorted positions of every face in one, and
    /// the listed pairs (all of them when their number is at most the cap).
    pub(super) fn finish(self) -> (u64, Vec<u32>, Vec<[u32; 2]>) {
        let mut total = 0u64;
        let mut faces = Vec::new();
        for (p, count) in self.per_face.into_iter().enumerate() {
            let count = count.into_inner();
            if count > 0 {
                total += u64::from(count);
                faces.push(p as u32);
            }
        }
        (total / 2, faces, self.listed.into_inner().unwrap_or_else(|poisoned| poisoned.into_inner()))
    }
}
