//! DDPM: Ho, Jain & Abbeel, "Denoising Diffusion Probabilistic Models", NeurIPS 2020
//! (arXiv:2006.11239), as Hugging Face diffusers' `DDPMScheduler` implements it — ancestral
//! sampling with the posterior q(x_{t−1} | x_t, x̂₀) (eqs. 6–7, 15), `fixed_small` variance
//! β̃_t = (1 − ᾱ_{t−1})/(1 − ᾱ_t)·β_t, optional clipping of x̂₀, and `set_timesteps` for
//! inference with fewer steps (the step then goes to the next inference timestep, with
//! β_t replaced by 1 − ᾱ_t/ᾱ_prev).
//!
//! Diffusion Policy (Chi et al., RSS 2023, arXiv:2303.04137) trains with this scheduler:
//! 100 timesteps, `squaredcos_cap_v2`, ε-prediction, `fixed_small`, `clip_sample = true`
//! ([`DdpmConfig::diffusion_policy`]).

use serde::{Deserialize, Serialize};

use crate::names::named_enum;
use crate::schedule::{
    check_clip_range, inference_timesteps, BetaSchedule, Float, NoiseSchedule, PredictionType,
    StepCoefficients, StepOutput, TimestepSpacing,
};
use crate::{DiffusionError, Result};

named_enum! {
    /// The variance of the noise added by a DDPM step.
    VarianceType, "variance type" {
        /// σ_t² = β̃_t, the posterior variance (Ho et al. 2020, "σ_t² = β̃_t"; the DP default).
        #[default]
        FixedSmall => "fixed_small",
        /// The same σ_t, computed as exp(½·log β̃_t) (diffusers' `fixed_small_log`).
        FixedSmallLog => "fixed_small_log",
    }
}

/// The DDPM scheduler's configuration: the fields and defaults of diffusers' `DDPMScheduler`
/// config (a diffusers `scheduler_config.json` deserializes into it; fields this crate does not
/// implement, like `thresholding`, are ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DdpmConfig {
    /// T, the number of training timesteps.
    pub num_train_timesteps: usize,
    /// β₀ for `linear` / `scaled_linear`.
    pub beta_start: f64,
    /// β_{T−1} for `linear` / `scaled_linear`.
    pub beta_end: f64,
    /// The beta schedule.
    pub beta_schedule: BetaSchedule,
    /// The variance of the added noise.
    pub variance_type: VarianceType,
    /// Clip x̂₀ to ±`clip_sample_range`.
    pub clip_sample: bool,
    /// The clip range (> 0).
    pub clip_sample_range: f64,
    /// What the network predicts.
    pub prediction_type: PredictionType,
    /// How `set_timesteps` spaces the inference timesteps.
    pub timestep_spacing: TimestepSpacing,
    /// Added to every `leading` inference timestep.
    pub steps_offset: usize,
}

impl Default for DdpmConfig {
    /// diffusers' defaults: 1000 steps, linear β from 1e-4 to 0.02, ε, `fixed_small`, clipped.
    fn default() -> Self {
        Self {
            num_train_timesteps: 1000,
            beta_start: 1e-4,
            beta_end: 0.02,
            beta_schedule: BetaSchedule::Linear,
            variance_type: VarianceType::FixedSmall,
            clip_sample: true,
            clip_sample_range: 1.0,
            prediction_type: PredictionType::Epsilon,
            timestep_spacing: TimestepSpacing::Leading,
            steps_offset: 0,
        }
    }
}

impl DdpmConfig {
    /// Diffusion Policy's noise scheduler (Chi et al. 2023, and the ReSET authors' base policy):
    /// 100 training steps, `squaredcos_cap_v2`, ε-prediction, `fixed_small`, `clip_sample`.
    pub fn diffusion_policy() -> Self {
        Self {
            num_train_timesteps: 100,
            beta_schedule: BetaSchedule::SquaredCosCapV2,
            ..Self::default()
        }
    }
}

/// Diffusers' `DDPMScheduler` over slices, with a per-timestep coefficient API.
#[derive(Debug, Clone, PartialEq)]
pub struct DdpmScheduler {
    config: DdpmConfig,
    schedule: NoiseSchedule,
    clip: Option<f64>,
    /// Descending; all training timesteps until `set_timesteps` is called.
    timesteps: Vec<usize>,
    num_inference_steps: Option<usize>,
}

impl DdpmScheduler {
    /// Validates the config and builds the schedule.
    pub fn new(config: DdpmConfig) -> Result<Self> {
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
    pub fn with_schedule(config: DdpmConfig, schedule: NoiseSchedule) -> Result<Self> {
        schedule.check_len_matches(config.num_train_timesteps)?;
        let clip = check_clip_range(config.clip_sample, config.clip_sample_range)?;
        let timesteps = (0..config.num_train_timesteps).rev().collect();
        Ok(Self {
            config,
            schedule,
            clip,
            timesteps,
            num_inference_steps: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DdpmConfig {
        &self.config
    }

    /// β, ᾱ and the forward process.
    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    /// The timesteps to step through, descending (all T until `set_timesteps`).
    pub fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    /// The number of inference steps set, if any.
    pub fn num_inference_steps(&self) -> Option<usize> {
        self.num_inference_steps
    }

    /// Picks `num_inference_steps` of the training timesteps for sampling (1..=T).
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

    /// The timestep a step from `t` goes to: `t − 1` with the full schedule, else the next
    /// inference timestep; `None` after the last one.
    pub fn previous_timestep(&self, t: usize) -> Result<Option<usize>> {
        self.schedule.check_timestep(t)?;
        if self.num_inference_steps.is_none() {
            return Ok(t.checked_sub(1));
        }
        let i = self.timesteps.iter().position(|&s| s == t).ok_or_else(|| {
            DiffusionError::TimestepNotInSchedule {
                timestep: t,
                timesteps: self.timesteps.clone(),
            }
        })?;
        Ok(self.timesteps.get(i + 1).copied())
    }

    /// The scalars of the step from timestep `t` (see [`StepCoefficients`]).
    pub fn step_coefficients(&self, t: usize) -> Result<StepCoefficients> {
        let prev_t = self.previous_timestep(t)?;
        let ac = self.schedule.alphas_cumprod();
        let alpha_prod_t = ac[t];
        let alpha_prod_t_prev = prev_t.map_or(1.0, |p| ac[p]);
        let beta_prod_t = 1.0 - alpha_prod_t;
        let beta_prod_t_prev = 1.0 - alpha_prod_t_prev;
        let current_alpha_t = alpha_prod_t / alpha_prod_t_prev;
        let current_beta_t = 1.0 - current_alpha_t;
        // Ho et al. eq. 7: μ̃ = √ᾱ_{t−1}·β_t/(1−ᾱ_t)·x̂₀ + √α_t·(1−ᾱ_{t−1})/(1−ᾱ_t)·x_t
        let prev_from_x0 = alpha_prod_t_prev.sqrt() * current_beta_t / beta_prod_t;
        let prev_from_sample = current_alpha_t.sqrt() * beta_prod_t_prev / beta_prod_t;
        // β̃_t, clamped as diffusers does before taking logs.
        let variance = (beta_prod_t_prev / beta_prod_t * current_beta_t).max(1e-20);
        let noise_std = if t > 0 {
            match self.config.variance_type {
                VarianceType::FixedSmall => variance.sqrt(),
                VarianceType::FixedSmallLog => (0.5 * variance.ln()).exp(),
            }
        } else {
            0.0
        };
        Ok(StepCoefficients {
            timestep: t,
            prev_timestep: prev_t,
            alpha_prod_t,
            alpha_prod_t_prev,
            prediction: self
                .schedule
                .prediction_coefficients(self.config.prediction_type, t)?,
            clip: self.clip,
            prev_from_x0,
            prev_from_sample,
            prev_from_eps: 0.0,
            noise_std,
        })
    }

    /// One reverse step from `t` (diffusers' `DDPMScheduler.step`). `noise` is standard-normal
    /// noise of the sample's length, required for every t > 0 (at t = 0 nothing is added).
    pub fn step<T: Float>(
        &self,
        model_output: &[T],
        t: usize,
        sample: &[T],
        noise: Option<&[T]>,
    ) -> Result<StepOutput<T>> {
        self.step_coefficients(t)?
            .apply(model_output, sample, noise)
    }

    /// Samples q(x_t | x₀) (see [`NoiseSchedule::add_noise`]).
    pub fn add_noise<T: Float>(&self, x0: &[T], noise: &[T], t: usize) -> Result<Vec<T>> {
        self.schedule.add_noise(x0, noise, t)
    }
}
