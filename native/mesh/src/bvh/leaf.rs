//! The leaves: the boxes of up to [`LEAF_SIZE`] items side by side per axis, and their keys,
//! each tested against a query in a few 4- or 8-lane compares.
use glam::Vec3;

use super::Aabb;

/// Items per leaf: a box is tested against a whole leaf by 8-lane (AVX) or 4-lane
/// (SSE) compares, skipping blocks of lanes that cannot matter.
pub const LEAF_SIZE: usize = 32;
/// Every lane of a leaf, as a lane mask.
pub(super) const ALL_LANES: u32 = u32::MAX >> (32 - LEAF_SIZE);

/// The boxes of one leaf, one array per bound and axis. Lanes past the last item
/// hold [`Aabb::EMPTY`], which overlaps nothing.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
pub(super) struct Leaf {
    min: [[f32; LEAF_SIZE]; 3],
    max: [[f32; LEAF_SIZE]; 3],
}

impl Leaf {
    pub(super) fn new(boxes: impl Iterator<Item = Aabb>) -> Leaf {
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
    pub(super) fn bounds(&self) -> Aabb {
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

    pub(super) fn lane(&self, lane: usize) -> Aabb {
        Aabb {
            min: Vec3::new(self.min[0][lane], self.min[1][lane], self.min[2][lane]),
            max: Vec3::new(self.max[0][lane], self.max[1][lane], self.max[2][lane]),
        }
    }

    /// Bit `lane` set when that lane's box overlaps `query` (closed boxes). `AVX`:
    /// the caller runs with AVX enabled ([`Bvh::self_overlaps`] checks the CPU once).
    #[inline(always)]
    pub(super) fn overlapping_lanes<const AVX: bool>(&self, query: &Aabb, candidates: u32) -> u32 {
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
/// kept to those. Only the x86 SIMD paths use it; other targets run the scalar loops.
#[cfg(target_arch = "x86_64")]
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
    pub(super) keys: [[u32; LEAF_SIZE]; 3],
}

impl LeafKeys {
    #[inline(always)]
    pub(super) fn lane(&self, lane: usize) -> [u32; 3] {
        [self.keys[0][lane], self.keys[1][lane], self.keys[2][lane]]
    }

    /// Bit `lane` set, among `candidates`, when that lane shares a key with `query`.
    #[inline(always)]
    pub(super) fn sharing_lanes<const AVX: bool>(&self, query: [u32; 3], candidates: u32) -> u32 {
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
