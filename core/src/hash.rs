//! A 64-bit FNV-1a hash over the bit patterns of a trajectory's samples.

/// FNV-1a over u64 words; stable across platforms and runs.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct TrajectoryHash(u64);

impl Default for TrajectoryHash {
    fn default() -> Self {
        TrajectoryHash(0xcbf2_9ce4_8422_2325)
    }
}

impl TrajectoryHash {
    /// Mix one 64-bit word, byte by byte (little endian).
    pub fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    /// Mix the exact bit patterns of a slice of floats.
    pub fn floats(&mut self, xs: &[f64]) {
        for x in xs {
            self.word(x.to_bits());
        }
    }
    /// Mix one sample: its grid step, state and input.
    pub fn sample(&mut self, step: u64, x: &[f64], u: &[f64]) {
        self.word(step);
        self.floats(x);
        self.floats(u);
    }
    /// The hash as 16 lowercase hex digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}
