//! DDIM: Song, Meng & Ermon, "Denoising Diffusion Implicit Models", ICLR 2021
//! (arXiv:2010.02502), as Hugging Face diffusers' `DDIMScheduler` implements it. A step from
//! timestep t to t − T/n (eq. 12):
//!
//! ```text
//! x_prev = √ᾱ_prev·x̂₀ + √(1 − ᾱ_prev − σ_t²)·ε̂ + σ_t·z,
//! σ_t = η·√((1 − ᾱ_prev)/(1 − ᾱ_t)·(1 − ᾱ_t/ᾱ_prev))                      (eq. 16)
//! ```
//!
//! η = 0 is the deterministic sampler; η = 1 matches DDPM's variance. The noise z comes from
//! the caller. Diffusion Policy (Chi et al. 2023) samples its DDPM-trained model with DDIM; the
//! ReSET authors use 20 inference steps over 100 training steps.

use serde::{Deserialize, Serialize};

use crate::ddpm::DdpmConfig;
use crate::schedule::{
    check_clip_range, inference_timesteps, BetaSchedule, Float, NoiseSchedule, PredictionType,
    StepCoefficients, StepOutput, TimestepSpacing,
};
use crate::{DiffusionError, Result};

/// The DDIM scheduler's configuration: the fields and defaults of diffusers' `DDIMScheduler`
/// config (unimplemented diffusers fields, like `thresholding`, are ignored when reading JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DdimConfig {
    /// T, the number of training timesteps.
    pub num_train_timesteps: usize,
    /// β₀ for `linear` / `scaled_linear`.
    pub beta_start: f64,
    /// β_{T−1} for `linear` / `scaled_linear`.
    pub beta_end: f64,
    /// The beta schedule.
    pub beta_schedule: BetaSchedule,
    /// Clip x̂₀ to ±`clip_sample_range`.
    pub clip_sample: bool,
    /// The clip range (> 0).
    pub clip_sample_range: f64,
    /// ᾱ past the last step: 1 if true, else ᾱ₀.
    pub set_alpha_to_one: bool,
    /// Added to every `leading` inference timestep.
    pub steps_offset: usize,
    /// What the network predicts.
    pub prediction_type: PredictionType,
    /// How `set_timesteps` spaces the inference timesteps.
    pub timestep_spacing: TimestepSpacing,
}

impl Default for DdimConfig {
    /// diffusers' defaults: 1000 steps, linear β from 1e-4 to 0.02, ε, clipped,
    /// `set_alpha_to_one`, `leading` spacing, no offset.
    fn default() -> Self {
        Self {
            num_train_timesteps: 1000,
            beta_start: 1e-4,
            beta_end: 0.02,
            beta_schedule: BetaSchedule::Linear,
            clip_sample: true,
            clip_sample_range: 1.0,
            set_alpha_to_one: true,
            steps_offset: 0,
            prediction_type: PredictionType::Epsilon,
            timestep_spacing: TimestepSpacing::Leading,
        }
    }
}

impl DdimConfig {
    /// Diffusion Policy's DDIM scheduler: 100 training steps, `squaredcos_cap_v2`, ε, clipped,
    /// `set_alpha_to_one`, `steps_offset = 0`.
    pub fn diffusion_policy() -> Self {
        Self {
            num_train_timesteps: 100,
            beta_schedule: BetaSchedule::SquaredCosCapV2,
            ..Self::default()
        }
    }
}

impl From<&DdpmConfig> for DdimConfig {
    /// The DDIM sampler for a model trained with a DDPM config: same schedule, prediction type,
    /// clipping and spacing; `set_alpha_to_one = true`.
    fn from(c: &DdpmConfig) -> Self {
        Self {
            num_train_timesteps: c.num_train_timesteps,
            beta_start: c.beta_start,
            beta_end: c.beta_end,
            beta_schedule: c.beta_schedule,
            clip_sample: c.clip_sample,
            clip_sample_range: c.clip_sample_range,
            set_alpha_to_one: true,
            steps_offset: c.steps_offset,
            prediction_type: c.prediction_type,
            timestep_spacing: c.timestep_spacing,
        }
    }
}

/// Diffusers' `DDIMScheduler` over slices, with a per-timestep coefficient API.
#[derive(Debug, Clone, PartialEq)]
pub struct DdimScheduler {
    config: DdimConfig,
    schedule: NoiseSchedule,
    clip: Option<f64>,
    final_alpha_cumprod: f64,
    timesteps: Vec<usize>,
    num_inference_steps: Option<usize>,
}

impl DdimScheduler {
    /// Validates the config and builds the schedule. Call [`set_timesteps`](Self::set_timesteps)
    /// before stepping.
    pub fn new(config: DdimConfig) -> Result<Self> {
        let schedule = NoiseSchedule::new(
            config.beta_schedule,
            config.num_train_timesteps,
            config.beta_start,
            config.beta_end,
        )?;
        Self::with_schedule(config, schedule)
    }

    /// Like [`new`](Self::new) but with a given schedule (e.g. one saved with a model), which
    /// replaces `beta_schedule`, `beta_start` and `beta_end`; its length must be
    /// `num_train_timesteps`.
    pub fn with_schedule(config: DdimConfig, schedule: NoiseSchedule) -> Result<Self> {
        schedule.check_len_matches(config.num_train_timesteps)?;
        let clip = check_clip_range(config.clip_sample, config.clip_sample_range)?;
        let final_alpha_cumprod = if config.set_alpha_to_one {
            1.0
        } else {
            schedule.alphas_cumprod()[0]
        };
        let timesteps = (0..config.num_train_timesteps).rev().collect();
        Ok(Self {
            config,
            schedule,
            clip,
            final_alpha_cumprod,
            timesteps,
            num_inference_steps: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DdimConfig {
        &self.config
    }

    /// β, ᾱ and the forward process.
    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    /// The inference timesteps, descending (all T until `set_timesteps`).
    pub fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    /// The number of inference steps set, if any.
    pub fn num_inference_steps(&self) -> Option<usize> {
        self.num_inference_steps
    }

    /// Picks `num_inference_steps` (1..=T) timesteps for sampling.
    pub fn set_timesteps(&mut self, num_inference_steps: usize) -> Result<()> {
        self.timesteps = inference_timesteps(
            self.config.timestep_spacing,
            self.config.num_train_timesteps,
            num_inference_steps,
            self.config.steps_offset,
        )?;
        self.num_inference_steps = Some(num_inference_steps);
        Ok(())
    }

    /// `t − T div n`, or `None` when that is negative (ᾱ_prev is then the final ᾱ).
    pub fn previous_timestep(&self, t: usize) -> Result<Option<usize>> {
        self.schedule.check_timestep(t)?;
        let n = self
            .num_inference_steps
            .ok_or(DiffusionError::TimestepsNotSet)?;
        Ok(t.checked_sub(self.config.num_train_timesteps / n))
    }

    /// The scalars of the step from `t` with noise weight `eta` (≥ 0; see [`StepCoefficients`]).
    /// σ_t is 0 when `eta` is 0. For η > 1, 1 − ᾱ_prev − σ_t² may be negative: it is clamped to
    /// 0 (diffusers would give NaN).
    pub fn step_coefficients(&self, t: usize, eta: f64) -> Result<StepCoefficients> {
        if !(eta >= 0.0 && eta.is_finite()) {
            return Err(DiffusionError::InvalidParameter {
                name: "eta",
                value: eta,
                reason: "must be finite and >= 0",
            });
        }
        let prev_t = self.previous_timestep(t)?;
        let ac = self.schedule.alphas_cumprod();
        let alpha_prod_t = ac[t];
        let alpha_prod_t_prev = prev_t.map_or(self.final_alpha_cumprod, |p| ac[p]);
        let beta_prod_t = 1.0 - alpha_prod_t;
        let beta_prod_t_prev = 1.0 - alpha_prod_t_prev;
        let variance = (beta_prod_t_prev / beta_prod_t) * (1.0 - alpha_prod_t / alpha_prod_t_prev);
        let std_dev_t = eta * variance.sqrt();
        Ok(StepCoefficients {
            timestep: t,
            prev_timestep: prev_t,
            alpha_prod_t,
            alpha_prod_t_prev,
            prediction: self
                .schedule
                .prediction_coefficients(self.config.prediction_type, t)?,
            clip: self.clip,
            prev_from_x0: alpha_prod_t_prev.sqrt(),
            prev_from_sample: 0.0,
            prev_from_eps: (1.0 - alpha_prod_t_prev - std_dev_t * std_dev_t)
                .max(0.0)
                .sqrt(),
            noise_std: if eta > 0.0 { std_dev_t } else { 0.0 },
        })
    }

    /// One DDIM step from `t` (diffusers' `DDIMScheduler.step` with `variance_noise`). `noise`
    /// (standard normal, the sample's length) is required when the step is stochastic (η > 0).
    pub fn step<T: Float>(
        &self,
        model_output: &[T],
        t: usize,
        sample: &[T],
        eta: f64,
        noise: Option<&[T]>,
    ) -> Result<StepOutput<T>> {
        self.step_coefficients(t, eta)?
            .apply(model_output, sample, noise)
    }

    /// Samples q(x_t | x₀) (see [`NoiseSchedule::add_noise`]).
    pub fn add_noise<T: Float>(&self, x0: &[T], noise: &[T], t: usize) -> Result<Vec<T>> {
        self.schedule.add_noise(x0, noise, t)
    }
}
