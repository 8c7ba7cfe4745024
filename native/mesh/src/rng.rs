//! splitmix64 (Steele, Lea, Flood 2014): a tiny seedable generator whose whole state is one
//! `u64`. Seeded runs reproduce exactly on every platform (surface sampling, resampling),
//! and a training checkpoint can store the state so that a resumed run draws exactly the
//! numbers an uninterrupted one would.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitMix64 {
    pub state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform integer in 0..n (n > 0), by Lemire's multiply-shift (bias below 2^-32 for our n).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() >> 32) * n as u64 >> 32) as usize
    }

    /// Uniform integer in 0..n (n > 0) from all 64 bits: ⌊x · n / 2⁶⁴⌋ (the widening
    /// multiply-shift). For the same state it draws other numbers than [`SplitMix64::below`];
    /// the reconstruction's resampling (`meshflow_nmf::reconstruct::resample`) is seeded with
    /// it, so its seeded results and the fixtures made from them keep their values.
    pub fn below_wide(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Uniform in (−bound, bound).
    pub fn symmetric(&mut self, bound: f32) -> f32 {
        (self.next_f32() * 2.0 - 1.0) * bound
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resuming_from_the_saved_state_continues_the_sequence() {
        let mut a = SplitMix64::new(7);
        for _ in 0..10 {
            a.next_u64();
        }
        let mut b = SplitMix64::new(a.state);
        assert_eq!(a.next_u64(), b.next_u64());
        let mut counts = [0usize; 4];
        for _ in 0..40_000 {
            counts[a.below(4)] += 1;
        }
        assert!(
            counts.iter().all(|&c| (9_000..11_000).contains(&c)),
            "{counts:?}"
        );
        let f = a.next_f32();
        assert!((0.0..1.0).contains(&f));
        // The widening draw, against splitmix64's published first output for seed 0
        // (0xE220A8397B1DCDAF): ⌊x · 10 / 2⁶⁴⌋ = 8.
        assert_eq!(SplitMix64::new(0).below_wide(10), 8);
    }
}
