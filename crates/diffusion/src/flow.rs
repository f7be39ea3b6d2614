//! Flow matching for the π0-style baseline: Lipman et al., "Flow Matching for Generative
//! Modeling", ICLR 2023 (arXiv:2210.02747), with the linear (rectified-flow) path of Liu, Gong &
//! Liu, "Flow Straight and Fast", ICLR 2023 (arXiv:2209.03003), in the convention of π0
//! (Black et al., "π0: A Vision-Language-Action Flow Model for General Robot Control", 2024,
//! arXiv:2410.24164) as its public implementation (openpi) writes it:
//!
//! ```text
//! x_t = (1 − t)·x₀ + t·ε,   ε ~ N(0, I),   t = 1 is pure noise, t = 0 is data
//! u_t = ε − x₀              (the velocity target; the network v(x_t, t) regresses it by MSE)
//! sampling: x ← ε at t = 1, then n Euler steps x ← x + Δ·v(x, t), Δ = −1/n, at t = 1, 1 − 1/n, …, 1/n
//! ```
//!
//! (The π0 paper writes the same path with τ = 1 − t.) Training times follow π0:
//! t = t_min + (1 − t_min)·s with s ~ Beta(1.5, 1), which puts more weight on noisy t, and
//! t_min = 0.001; `uniform` replaces s by U[0, 1). Beta(a, 1) is sampled exactly by inversion,
//! s = u^(1/a).

use serde::{Deserialize, Serialize};

use crate::names::named_enum;
use crate::rng::UniformSource;
use crate::schedule::{check_len, Float};
use crate::{DiffusionError, Result};

/// The first shape parameter of π0's Beta(1.5, 1) training-time distribution.
pub const PI0_BETA_ALPHA: f64 = 1.5;

named_enum! {
    /// How training times t ∈ [t_min, 1) are drawn.
    TimeSampling, "time sampling" {
        /// s ~ Beta(1.5, 1) (π0), density ∝ √s: more samples near the noise end.
        #[default]
        Pi0Beta => "pi0_beta",
        /// s ~ U[0, 1).
        Uniform => "uniform",
    }
}

/// The flow-matching configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FlowMatchingConfig {
    /// Euler steps at inference (π0: 10).
    pub num_inference_steps: usize,
    /// The training-time distribution.
    pub time_sampling: TimeSampling,
    /// The smallest training time (π0: 0.001), in [0, 1).
    pub time_min: f64,
}

impl Default for FlowMatchingConfig {
    /// π0's: 10 Euler steps, Beta(1.5, 1) times, t_min = 0.001.
    fn default() -> Self {
        Self {
            num_inference_steps: 10,
            time_sampling: TimeSampling::Pi0Beta,
            time_min: 0.001,
        }
    }
}

/// Linear-path flow matching with Euler integration (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct FlowMatching {
    config: FlowMatchingConfig,
}

impl FlowMatching {
    /// Validates the config (`num_inference_steps ≥ 1`, `time_min ∈ [0, 1)`).
    pub fn new(config: FlowMatchingConfig) -> Result<Self> {
        if config.num_inference_steps == 0 {
            return Err(DiffusionError::InvalidParameter {
                name: "num_inference_steps",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        if !(0.0..1.0).contains(&config.time_min) {
            return Err(DiffusionError::InvalidParameter {
                name: "time_min",
                value: config.time_min,
                reason: "must be in [0, 1)",
            });
        }
        Ok(Self { config })
    }

    /// The configuration.
    pub fn config(&self) -> &FlowMatchingConfig {
        &self.config
    }

    /// A training time from a uniform sample `u ∈ [0, 1)`.
    pub fn time_from_uniform(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        let s = match self.config.time_sampling {
            TimeSampling::Pi0Beta => u.powf(1.0 / PI0_BETA_ALPHA),
            TimeSampling::Uniform => u,
        };
        self.config.time_min + (1.0 - self.config.time_min) * s
    }

    /// `n` training times drawn with `rng`.
    pub fn sample_times(&self, rng: &mut impl UniformSource, n: usize) -> Vec<f64> {
        (0..n)
            .map(|_| self.time_from_uniform(rng.next_uniform()))
            .collect()
    }

    /// The path coefficients `(1 − t, t)` of (x₀, ε) at time t, for tensors.
    pub fn interpolation_coefficients(t: f64) -> Result<(f64, f64)> {
        check_time(t)?;
        Ok((1.0 - t, t))
    }

    /// x_t = (1 − t)·x₀ + t·ε.
    pub fn interpolate<T: Float>(x0: &[T], noise: &[T], t: f64) -> Result<Vec<T>> {
        check_len("noise", x0.len(), noise.len())?;
        let (a, b) = Self::interpolation_coefficients(t)?;
        Ok(x0
            .iter()
            .zip(noise)
            .map(|(&x, &e)| T::from_f64(a * x.to_f64() + b * e.to_f64()))
            .collect())
    }

    /// The regression target u = ε − x₀ (the same at every t on the linear path).
    pub fn velocity_target<T: Float>(x0: &[T], noise: &[T]) -> Result<Vec<T>> {
        check_len("noise", x0.len(), noise.len())?;
        Ok(x0
            .iter()
            .zip(noise)
            .map(|(&x, &e)| T::from_f64(e.to_f64() - x.to_f64()))
            .collect())
    }

    /// The clean sample implied by a velocity at (x_t, t): x̂₀ = x_t − t·v.
    pub fn x0_from_velocity<T: Float>(x_t: &[T], velocity: &[T], t: f64) -> Result<Vec<T>> {
        check_len("velocity", x_t.len(), velocity.len())?;
        check_time(t)?;
        Ok(x_t
            .iter()
            .zip(velocity)
            .map(|(&x, &v)| T::from_f64(x.to_f64() - t * v.to_f64()))
            .collect())
    }

    /// The Euler step size Δ = −1/n.
    pub fn dt(&self) -> f64 {
        -1.0 / self.config.num_inference_steps as f64
    }

    /// The times at which the velocity is evaluated: 1, 1 − 1/n, …, 1/n (computed as 1 − k/n,
    /// not by accumulating Δ).
    pub fn timesteps(&self) -> Vec<f64> {
        let n = self.config.num_inference_steps;
        (0..n).map(|k| 1.0 - k as f64 / n as f64).collect()
    }

    /// One Euler step in place: x ← x + dt·v.
    pub fn euler_step<T: Float>(x: &mut [T], velocity: &[T], dt: f64) -> Result<()> {
        check_len("velocity", x.len(), velocity.len())?;
        for (xi, &vi) in x.iter_mut().zip(velocity) {
            *xi = T::from_f64(xi.to_f64() + dt * vi.to_f64());
        }
        Ok(())
    }

    /// Integrates from `noise` at t = 1 to t = 0 with `num_inference_steps` Euler steps;
    /// `velocity(x_t, t)` is the model. Returns x at t = 0.
    pub fn sample<T: Float>(
        &self,
        noise: &[T],
        mut velocity: impl FnMut(&[T], f64) -> Vec<T>,
    ) -> Result<Vec<T>> {
        let dt = self.dt();
        let mut x = noise.to_vec();
        for t in self.timesteps() {
            let v = velocity(&x, t);
            Self::euler_step(&mut x, &v, dt)?;
        }
        Ok(x)
    }
}

fn check_time(t: f64) -> Result<()> {
    if (0.0..=1.0).contains(&t) {
        Ok(())
    } else {
        Err(DiffusionError::InvalidParameter {
            name: "t",
            value: t,
            reason: "flow-matching time must be in [0, 1]",
        })
    }
}
