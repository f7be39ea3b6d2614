//! A small deterministic random source for timestep and noise sampling, so that this crate needs
//! no RNG dependency: SplitMix64 (Steele, Lea & Flood, "Fast Splittable Pseudorandom Number
//! Generators", OOPSLA 2014) and Box–Muller Gaussians (Box & Muller, Ann. Math. Statist. 1958).
//!
//! Samplers take any [`UniformSource`]; a closure `FnMut() -> f64` returning values in [0, 1) is
//! one, so callers can plug in their own RNG (for example the simulator's `SimRng`).

use crate::schedule::Float;

/// A source of uniform samples in [0, 1).
pub trait UniformSource {
    /// The next sample, in [0, 1).
    fn next_uniform(&mut self) -> f64;
}

impl<F: FnMut() -> f64> UniformSource for F {
    fn next_uniform(&mut self) -> f64 {
        self()
    }
}

/// SplitMix64: 64 bits of state, full period, passes BigCrush; identical on every platform.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed` (any value, 0 included).
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform f64 in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform integer in `0..n` (`n > 0`; Lemire's multiply-shift, bias below 2⁻⁶⁴·n).
    pub fn below(&mut self, n: usize) -> usize {
        assert!(n > 0, "SplitMix64::below(0)");
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// A standard-normal sample (Box–Muller, one of the pair).
    pub fn next_gaussian(&mut self) -> f64 {
        // 1 − u ∈ (0, 1] keeps the logarithm finite.
        let u1 = 1.0 - self.next_f64();
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// `n` standard-normal samples.
    pub fn gaussian_vec<T: Float>(&mut self, n: usize) -> Vec<T> {
        (0..n).map(|_| T::from_f64(self.next_gaussian())).collect()
    }
}

impl UniformSource for SplitMix64 {
    fn next_uniform(&mut self) -> f64 {
        self.next_f64()
    }
}

/// A uniform training timestep in `0..num_train_timesteps` from a uniform sample `u ∈ [0, 1)`
/// (how DDPM training picks t, Ho et al. 2020, Algorithm 1).
pub fn uniform_timestep(u: f64, num_train_timesteps: usize) -> usize {
    ((u * num_train_timesteps as f64) as usize).min(num_train_timesteps.saturating_sub(1))
}
