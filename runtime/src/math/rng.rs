//! The one deterministic pseudo-random generator of the code base: SplitMix64 (Steele, Lea &
//! Flood 2014), a 64-bit state advanced by the golden-ratio increment and mixed by two
//! multiply-xorshift rounds. Small, fast, no dependency, and the same sequence on every
//! platform, so seeded results (the Lanczos start block of the modal solve, the cubature's
//! training poses, test data) are reproducible bit for bit.
//!
//! Not for cryptography.

/// Increment of the SplitMix64 state (2⁶⁴/φ, odd).
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64 generator. The state is the seed itself: `SplitMix64::new(s)` yields the
/// reference sequence of seed s.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`: the top 53 bits over 2⁵³.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[-1, 1)`: the top 53 bits over 2⁵², minus 1 (exactly `2·uniform() − 1`).
    pub fn symmetric(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    /// Standard normal by Box–Muller, `√(−2 ln u) cos 2πv` with `u = 1 − uniform()` (in
    /// `(0, 1]`, so the logarithm is finite) and `v = uniform()`; two draws per value.
    pub fn normal(&mut self) -> f64 {
        let u = 1.0 - self.uniform();
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// An integer in `0..n` (`next_u64() % n`; the modulo bias is below n/2⁶⁴). Panics if
    /// n = 0.
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_is_the_reference_splitmix64() {
        let mut g = SplitMix64::new(0);
        let got: Vec<u64> = (0..3).map(|_| g.next_u64()).collect();
        assert_eq!(
            got,
            [
                0xE220_A839_7B1D_CDAF,
                0x6E78_9E6A_A1B9_65F4,
                0x06C4_5D18_8009_454F
            ]
        );
    }

    #[test]
    fn floats_are_stable_bit_for_bit() {
        // The modal solve's default seed: the start of its Lanczos block.
        let mut g = SplitMix64::new(0x5eed_1e55_cafe_f00d);
        let got: Vec<u64> = (0..3).map(|_| g.symmetric().to_bits()).collect();
        assert_eq!(
            got,
            [
                0x3fdb_aede_76ce_39a0,
                0x3fa8_f9de_cca4_e820,
                0x3feb_1c26_e97c_5c86
            ]
        );
        // The cubature's default seed.
        let mut g = SplitMix64::new(0x5EED_C0BA);
        let got: Vec<u64> = (0..2).map(|_| g.uniform().to_bits()).collect();
        assert_eq!(got, [0x3fed_7f62_253d_7e74, 0x3fd3_07d5_d039_db4e]);
    }

    #[test]
    fn symmetric_is_twice_uniform_minus_one_and_ranges_hold() {
        let (mut a, mut b) = (SplitMix64::new(42), SplitMix64::new(42));
        for _ in 0..10_000 {
            let s = a.symmetric();
            assert_eq!(s, 2.0 * b.uniform() - 1.0);
            assert!((-1.0..1.0).contains(&s));
        }
        let mut g = SplitMix64::new(9);
        let n: Vec<f64> = (0..20_000).map(|_| g.normal()).collect();
        let mean = n.iter().sum::<f64>() / n.len() as f64;
        let var = n.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
        assert!((0..1000).all(|_| g.below(7) < 7));
    }
}
