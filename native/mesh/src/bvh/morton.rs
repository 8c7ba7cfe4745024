//! Morton codes on a 1024³ grid and the parallel radix sort that orders items by them.
use glam::Vec3;
use rayon::prelude::*;

use super::{Aabb, CHUNK};

/// Morton bits per axis: 10 × 3 = 30 bits, a 1024³ grid over the box centres, fine
/// enough that cells rarely hold more than a leaf's worth of faces; items with
/// equal codes are split at the median.
const MORTON_BITS: u32 = 10;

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
pub(super) fn radix_sort_high_half(keys: &mut Vec<u64>) {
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
    pub(super) codes: Vec<u32>,
    pub(super) order: Vec<u32>,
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

/// Interleaves the low 10 bits of x, y, z.
pub(super) fn morton3(x: u32, y: u32, z: u32) -> u32 {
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
