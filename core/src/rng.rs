//! A tiny deterministic generator (SplitMix64) for drawing states from a box.
//! Deterministic on purpose: the same `train` gives the same weights bit for bit.

/// SplitMix64 (Steele, Lea, Flood 2014).
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }
    /// `count` states uniform in the box [-half_i, half_i].
    pub fn box_states(&mut self, half: &[f64], count: usize) -> Vec<Vec<f64>> {
        (0..count)
            .map(|_| half.iter().map(|&h| self.uniform(-h, h)).collect())
            .collect()
    }
}
