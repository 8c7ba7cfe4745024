use glam::Vec3;

use super::morton::{morton3, radix_sort_high_half};
use super::traverse::avx2_available;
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
        let found = bvh.item_pairs(bvh.traverse::<true, _>(&leaf_keys, |_, _| true, &std::sync::atomic::AtomicBool::new(false), avx2));
        assert_eq!(found, expected, "avx2 = {avx2}");
        let all = bvh.item_pairs(bvh.traverse::<false, _>(&[], |_, _| true, &std::sync::atomic::AtomicBool::new(false), avx2));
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
