//! Noise schedulers for ReSET's Diffusion Policy base policy and the flow-matching (π0-style)
//! baseline, over plain `f32`/`f64` slices and with no neural-network dependency:
//!
//! * [`schedule`]: beta schedules `linear`, `scaled_linear` and `squaredcos_cap_v2`
//!   (Ho et al. 2020; Nichol & Dhariwal 2021), ᾱ, the forward process, inference timestep
//!   spacings, and [`StepCoefficients`], the scalars of one reverse step;
//! * [`ddpm`]: DDPM ancestral sampling (Ho, Jain & Abbeel, NeurIPS 2020), as diffusers'
//!   `DDPMScheduler`;
//! * [`ddim`]: DDIM (Song, Meng & Ermon, ICLR 2021), as diffusers' `DDIMScheduler`;
//! * [`flow`]: linear-path flow matching with Euler integration (Lipman et al. 2023; Liu et al.
//!   2023) in π0's convention (Black et al. 2024);
//! * [`rng`]: a small deterministic RNG (SplitMix64) and Gaussian noise.
//!
//! A model crate applies the per-timestep scalars ([`NoiseSchedule::add_noise_coefficients`],
//! [`DdimScheduler::step_coefficients`], [`FlowMatching::interpolation_coefficients`]) to its
//! tensors; the slice `step`s are the reference for those and for tests. The DDPM and DDIM
//! steps are checked against diffusers 0.35.2 (`tests/fixtures/make_diffusers_fixture.py`).
//!
//! Diffusion Policy as the ReSET authors configure it: train with DDPM over 100 steps
//! (`squaredcos_cap_v2`, ε-prediction, clipped), sample with 20 DDIM steps.
//!
//! ```
//! use reset_diffusion::{DdimConfig, DdimScheduler, DdpmConfig, DdpmScheduler, SplitMix64};
//!
//! let train = DdpmScheduler::new(DdpmConfig::diffusion_policy()).unwrap();
//! let mut rng = SplitMix64::new(7);
//! let x0: Vec<f32> = vec![0.5, -0.25, 0.75, 0.0];
//! let eps: Vec<f32> = rng.gaussian_vec(x0.len());
//! let x_t = train.add_noise(&x0, &eps, 99).unwrap(); // the network learns eps from (x_t, 99)
//!
//! // Sampling with a perfect ε-predictor recovers x0 (deterministic DDIM, η = 0).
//! let mut ddim = DdimScheduler::new(DdimConfig::from(train.config())).unwrap();
//! ddim.set_timesteps(20).unwrap();
//! let mut x = train.add_noise(&x0, &eps, ddim.timesteps()[0]).unwrap();
//! for &t in ddim.timesteps() {
//!     let eps_hat = ddim.schedule().predicted_noise(&x0, &x, t).unwrap();
//!     x = ddim.step(&eps_hat, t, &x, 0.0, None).unwrap().prev_sample;
//! }
//! assert!(x.iter().zip(&x0).all(|(a, b)| (a - b).abs() < 1e-5));
//! # let _ = x_t;
//! ```

#![warn(missing_docs)]

pub mod ddim;
pub mod ddpm;
mod error;
pub mod flow;
mod names;
pub mod rng;
pub mod schedule;

pub use ddim::{DdimConfig, DdimScheduler};
pub use ddpm::{DdpmConfig, DdpmScheduler, VarianceType};
pub use error::{DiffusionError, Result};
pub use flow::{FlowMatching, FlowMatchingConfig, TimeSampling};
pub use rng::{uniform_timestep, SplitMix64, UniformSource};
pub use schedule::{
    inference_timesteps, BetaSchedule, Float, NoiseSchedule, PredictionCoefficients,
    PredictionType, StepCoefficients, StepOutput, TimestepSpacing,
};
