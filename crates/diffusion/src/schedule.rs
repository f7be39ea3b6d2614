//! Beta schedules, ᾱ (`alphas_cumprod`), the forward process q(x_t | x_0), inference timestep
//! spacings and the per-step coefficients shared by DDPM and DDIM.
//!
//! * `linear`: Ho, Jain & Abbeel, "Denoising Diffusion Probabilistic Models", NeurIPS 2020
//!   (arXiv:2006.11239), β linear from `beta_start` to `beta_end`.
//! * `scaled_linear`: Rombach et al., "High-Resolution Image Synthesis with Latent Diffusion
//!   Models", CVPR 2022: √β linear, then squared.
//! * `squaredcos_cap_v2`: Nichol & Dhariwal, "Improved Denoising Diffusion Probabilistic
//!   Models", ICML 2021 (arXiv:2102.09672), eq. 17: ᾱ(t) = cos²((t/T + s)/(1 + s) · π/2) with
//!   s = 0.008, β_t = min(1 − ᾱ(t+1)/ᾱ(t), 0.999). The Diffusion Policy default (Chi et al.,
//!   RSS 2023, arXiv:2303.04137).
//! * Timestep spacings `linspace` / `leading` / `trailing`: Lin et al., "Common Diffusion Noise
//!   Schedules and Sample Steps are Flawed", WACV 2024 (arXiv:2305.08891), Table 2.
//!
//! Everything follows Hugging Face diffusers (`DDPMScheduler` / `DDIMScheduler`, checked against
//! 0.35.2), but the tables are kept in f64 (diffusers keeps them in float32; the two agree to
//! about 1e-7).

use crate::names::named_enum;
use crate::rng::{uniform_timestep, UniformSource};
use crate::{DiffusionError, Result};

/// A floating-point element type the slice APIs accept (`f32` or `f64`). Arithmetic is done in
/// f64 and rounded once to `Self`.
pub trait Float: Copy + Send + Sync + 'static + private::Sealed {
    /// Widens to f64.
    fn to_f64(self) -> f64;
    /// Rounds from f64.
    fn from_f64(v: f64) -> Self;
}

mod private {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

impl Float for f32 {
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}

impl Float for f64 {
    fn to_f64(self) -> f64 {
        self
    }
    fn from_f64(v: f64) -> Self {
        v
    }
}

named_enum! {
    /// How the betas are spaced over the training timesteps.
    BetaSchedule, "beta schedule" {
        /// β linear in t (Ho et al. 2020; diffusers' default).
        #[default]
        Linear => "linear",
        /// √β linear in t (latent diffusion).
        ScaledLinear => "scaled_linear",
        /// The squared-cosine ᾱ of Nichol & Dhariwal 2021, β capped at 0.999.
        SquaredCosCapV2 => "squaredcos_cap_v2",
    }
}

named_enum! {
    /// What the denoising network predicts.
    PredictionType, "prediction type" {
        /// The noise ε (Ho et al. 2020; the Diffusion Policy default).
        #[default]
        Epsilon => "epsilon",
        /// The clean sample x₀ directly.
        Sample => "sample",
        /// The velocity v = √ᾱ·ε − √(1−ᾱ)·x₀ (Salimans & Ho, "Progressive Distillation", ICLR 2022).
        VPrediction => "v_prediction",
    }
}

named_enum! {
    /// How `set_timesteps(n)` picks n of the training timesteps (Lin et al. 2024, Table 2).
    TimestepSpacing, "timestep spacing" {
        /// `round(linspace(0, T−1, n))`, descending.
        Linspace => "linspace",
        /// `arange(n)·(T div n) + steps_offset`, descending (diffusers' default).
        #[default]
        Leading => "leading",
        /// `round(arange(T, 0, −T/n)) − 1`.
        Trailing => "trailing",
    }
}

/// The maximum beta of `squaredcos_cap_v2`.
pub const SQUAREDCOS_MAX_BETA: f64 = 0.999;

/// The squared-cosine ᾱ(t) of Nichol & Dhariwal (2021), t ∈ [0, 1], offset s = 0.008.
pub fn squaredcos_alpha_bar(t: f64) -> f64 {
    ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
        .cos()
        .powi(2)
}

/// The betas of a schedule, as diffusers computes them (in f64).
pub fn betas(
    schedule: BetaSchedule,
    num_train_timesteps: usize,
    beta_start: f64,
    beta_end: f64,
) -> Result<Vec<f64>> {
    let n = num_train_timesteps;
    if n == 0 {
        return Err(DiffusionError::NoTrainTimesteps);
    }
    let betas = match schedule {
        BetaSchedule::Linear => linspace(beta_start, beta_end, n),
        BetaSchedule::ScaledLinear => linspace(beta_start.sqrt(), beta_end.sqrt(), n)
            .into_iter()
            .map(|b| b * b)
            .collect(),
        BetaSchedule::SquaredCosCapV2 => (0..n)
            .map(|i| {
                let t1 = i as f64 / n as f64;
                let t2 = (i + 1) as f64 / n as f64;
                (1.0 - squaredcos_alpha_bar(t2) / squaredcos_alpha_bar(t1)).min(SQUAREDCOS_MAX_BETA)
            })
            .collect(),
    };
    Ok(betas)
}

/// `torch.linspace(start, end, n)` in f64.
fn linspace(start: f64, end: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![start];
    }
    let step = (end - start) / (n - 1) as f64;
    (0..n)
        .map(|i| {
            if i == n - 1 {
                end
            } else {
                start + step * i as f64
            }
        })
        .collect()
}

/// A discrete noise schedule: β_t, α_t = 1 − β_t and ᾱ_t = ∏_{s≤t} α_s for t in
/// `0..num_train_timesteps`, and the forward process
/// q(x_t | x₀) = N(√ᾱ_t·x₀, (1 − ᾱ_t)·I) (Ho et al. 2020, eq. 4).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    betas: Vec<f64>,
    alphas_cumprod: Vec<f64>,
}

impl NoiseSchedule {
    /// Builds a named schedule. `beta_start`/`beta_end` are ignored by `squaredcos_cap_v2`.
    pub fn new(
        schedule: BetaSchedule,
        num_train_timesteps: usize,
        beta_start: f64,
        beta_end: f64,
    ) -> Result<Self> {
        Self::from_betas(betas(schedule, num_train_timesteps, beta_start, beta_end)?)
    }

    /// Builds a schedule from explicit betas (diffusers' `trained_betas`); each must be in (0, 1).
    pub fn from_betas(betas: Vec<f64>) -> Result<Self> {
        if betas.is_empty() {
            return Err(DiffusionError::NoTrainTimesteps);
        }
        if let Some((index, &value)) = betas
            .iter()
            .enumerate()
            .find(|(_, b)| !(**b > 0.0 && **b < 1.0))
        {
            return Err(DiffusionError::InvalidBeta { index, value });
        }
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Ok(Self {
            betas,
            alphas_cumprod,
        })
    }

    /// Builds a schedule from ᾱ_t directly (for example a float32 table saved with a model);
    /// β_t = 1 − ᾱ_t/ᾱ_{t−1} must be in (0, 1), i.e. ᾱ strictly decreasing inside (0, 1).
    pub fn from_alphas_cumprod(alphas_cumprod: Vec<f64>) -> Result<Self> {
        let betas: Vec<f64> = alphas_cumprod
            .iter()
            .enumerate()
            .map(|(i, &a)| 1.0 - a / if i == 0 { 1.0 } else { alphas_cumprod[i - 1] })
            .collect();
        let mut s = Self::from_betas(betas)?;
        s.alphas_cumprod = alphas_cumprod;
        Ok(s)
    }

    /// Checks that this schedule has `num_train_timesteps` entries.
    pub(crate) fn check_len_matches(&self, num_train_timesteps: usize) -> Result<()> {
        if self.betas.len() == num_train_timesteps {
            Ok(())
        } else {
            Err(DiffusionError::InvalidParameter {
                name: "num_train_timesteps",
                value: num_train_timesteps as f64,
                reason: "must equal the length of the given schedule",
            })
        }
    }

    /// The number of training timesteps T.
    pub fn num_train_timesteps(&self) -> usize {
        self.betas.len()
    }

    /// β_t for every training timestep.
    pub fn betas(&self) -> &[f64] {
        &self.betas
    }

    /// ᾱ_t for every training timestep.
    pub fn alphas_cumprod(&self) -> &[f64] {
        &self.alphas_cumprod
    }

    /// Checks `t < T`.
    pub fn check_timestep(&self, t: usize) -> Result<()> {
        if t < self.betas.len() {
            Ok(())
        } else {
            Err(DiffusionError::TimestepOutOfRange {
                timestep: t,
                num_train_timesteps: self.betas.len(),
            })
        }
    }

    /// ᾱ_t.
    pub fn alpha_cumprod(&self, t: usize) -> Result<f64> {
        self.check_timestep(t)?;
        Ok(self.alphas_cumprod[t])
    }

    /// `n` training timesteps drawn uniformly from `0..T` with `rng` (Ho et al. 2020,
    /// Algorithm 1).
    pub fn sample_timesteps(&self, rng: &mut impl UniformSource, n: usize) -> Vec<usize> {
        (0..n)
            .map(|_| uniform_timestep(rng.next_uniform(), self.betas.len()))
            .collect()
    }

    /// The forward-process coefficients `(√ᾱ_t, √(1 − ᾱ_t))`:
    /// x_t = √ᾱ_t·x₀ + √(1 − ᾱ_t)·ε. Apply these to tensors when training.
    pub fn add_noise_coefficients(&self, t: usize) -> Result<(f64, f64)> {
        let a = self.alpha_cumprod(t)?;
        Ok((a.sqrt(), (1.0 - a).sqrt()))
    }

    /// Samples q(x_t | x₀) with the given standard-normal `noise` (diffusers' `add_noise`).
    pub fn add_noise<T: Float>(&self, x0: &[T], noise: &[T], t: usize) -> Result<Vec<T>> {
        check_len("noise", x0.len(), noise.len())?;
        let (a, b) = self.add_noise_coefficients(t)?;
        Ok(x0
            .iter()
            .zip(noise)
            .map(|(&x, &e)| T::from_f64(a * x.to_f64() + b * e.to_f64()))
            .collect())
    }

    /// The velocity target v = √ᾱ_t·ε − √(1 − ᾱ_t)·x₀ for `v_prediction` training
    /// (diffusers' `get_velocity`, taking x₀ where diffusers names it `sample`).
    pub fn velocity<T: Float>(&self, x0: &[T], noise: &[T], t: usize) -> Result<Vec<T>> {
        check_len("noise", x0.len(), noise.len())?;
        let (a, b) = self.add_noise_coefficients(t)?;
        Ok(x0
            .iter()
            .zip(noise)
            .map(|(&x, &e)| T::from_f64(a * e.to_f64() - b * x.to_f64()))
            .collect())
    }

    /// The noise a perfect ε-predictor would output at (x_t, t) given the true x₀:
    /// ε = (x_t − √ᾱ_t·x₀)/√(1 − ᾱ_t). Useful in tests and for oracle denoisers.
    pub fn predicted_noise<T: Float>(&self, x0: &[T], x_t: &[T], t: usize) -> Result<Vec<T>> {
        check_len("x_t", x0.len(), x_t.len())?;
        let (a, b) = self.add_noise_coefficients(t)?;
        Ok(x0
            .iter()
            .zip(x_t)
            .map(|(&x, &xt)| T::from_f64((xt.to_f64() - a * x.to_f64()) / b))
            .collect())
    }

    /// The coefficients that turn (sample x_t, model output) into the predicted x₀ and ε at
    /// timestep t, for a prediction type (diffusers' "predicted x_0", Ho et al. eq. 15).
    pub fn prediction_coefficients(
        &self,
        prediction_type: PredictionType,
        t: usize,
    ) -> Result<PredictionCoefficients> {
        let a = self.alpha_cumprod(t)?;
        let (sa, sb) = (a.sqrt(), (1.0 - a).sqrt());
        Ok(match prediction_type {
            // x0 = (x_t − √(1−ᾱ)·ε̂) / √ᾱ
            PredictionType::Epsilon => PredictionCoefficients {
                x0_from_sample: 1.0 / sa,
                x0_from_model: -sb / sa,
                eps_from_sample: 0.0,
                eps_from_model: 1.0,
            },
            // ε = (x_t − √ᾱ·x̂0) / √(1−ᾱ)
            PredictionType::Sample => PredictionCoefficients {
                x0_from_sample: 0.0,
                x0_from_model: 1.0,
                eps_from_sample: 1.0 / sb,
                eps_from_model: -sa / sb,
            },
            // x0 = √ᾱ·x_t − √(1−ᾱ)·v̂,  ε = √ᾱ·v̂ + √(1−ᾱ)·x_t
            PredictionType::VPrediction => PredictionCoefficients {
                x0_from_sample: sa,
                x0_from_model: -sb,
                eps_from_sample: sb,
                eps_from_model: sa,
            },
        })
    }
}

pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(DiffusionError::LengthMismatch {
            what,
            expected,
            got,
        })
    }
}

/// Linear maps from (sample x_t, model output m) to the predicted clean sample and noise:
/// x̂₀ = `x0_from_sample`·x_t + `x0_from_model`·m, ε̂ = `eps_from_sample`·x_t + `eps_from_model`·m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictionCoefficients {
    /// Weight of x_t in x̂₀.
    pub x0_from_sample: f64,
    /// Weight of the model output in x̂₀.
    pub x0_from_model: f64,
    /// Weight of x_t in ε̂.
    pub eps_from_sample: f64,
    /// Weight of the model output in ε̂.
    pub eps_from_model: f64,
}

/// The inference timesteps `set_timesteps(num_inference_steps)` picks, descending, as diffusers
/// computes them (numpy's round-half-to-even included).
pub fn inference_timesteps(
    spacing: TimestepSpacing,
    num_train_timesteps: usize,
    num_inference_steps: usize,
    steps_offset: usize,
) -> Result<Vec<usize>> {
    let (t_n, n) = (num_train_timesteps, num_inference_steps);
    if t_n == 0 {
        return Err(DiffusionError::NoTrainTimesteps);
    }
    if n == 0 || n > t_n {
        return Err(DiffusionError::InvalidInferenceSteps {
            num_inference_steps: n,
            num_train_timesteps: t_n,
        });
    }
    let ts: Vec<usize> = match spacing {
        TimestepSpacing::Linspace => {
            // np.linspace(0, T-1, n): arange(n) * step, the last element exactly T-1.
            let stop = (t_n - 1) as f64;
            (0..n)
                .rev()
                .map(|i| {
                    let v = if n > 1 && i == n - 1 {
                        stop
                    } else if n > 1 {
                        i as f64 * (stop / (n - 1) as f64)
                    } else {
                        0.0
                    };
                    v.round_ties_even() as usize
                })
                .collect()
        }
        TimestepSpacing::Leading => {
            let ratio = t_n / n;
            (0..n).rev().map(|i| i * ratio + steps_offset).collect()
        }
        TimestepSpacing::Trailing => {
            // np.round(np.arange(T, 0, -T/n)) - 1
            let ratio = t_n as f64 / n as f64;
            let len = (t_n as f64 / ratio).ceil() as usize;
            (0..len)
                .map(|i| (t_n as f64 - i as f64 * ratio).round_ties_even() as usize - 1)
                .collect()
        }
    };
    if let Some(&bad) = ts.iter().find(|&&t| t >= t_n) {
        return Err(DiffusionError::TimestepOutOfRange {
            timestep: bad,
            num_train_timesteps: t_n,
        });
    }
    Ok(ts)
}

/// One reverse step written as scalars, so that a model crate can apply it to tensors:
///
/// ```text
/// x̂₀  = clip(x0_from_sample·x_t + x0_from_model·m)            (clip to ±clip_range if set)
/// ε̂   = eps_from_sample·x_t + eps_from_model·m                 (from the unclipped x̂₀)
/// x_prev = prev_from_x0·x̂₀ + prev_from_sample·x_t + prev_from_eps·ε̂ + noise_std·z,  z ~ N(0, I)
/// ```
///
/// DDPM uses `prev_from_eps = 0` (posterior mean, Ho et al. eq. 7); DDIM uses
/// `prev_from_sample = 0` (Song et al. eq. 12).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCoefficients {
    /// The current timestep t.
    pub timestep: usize,
    /// The timestep stepped to; `None` past the end (diffusers' −1: ᾱ_prev is 1, or ᾱ₀ for DDIM
    /// with `set_alpha_to_one = false`).
    pub prev_timestep: Option<usize>,
    /// ᾱ_t.
    pub alpha_prod_t: f64,
    /// ᾱ_prev.
    pub alpha_prod_t_prev: f64,
    /// How x̂₀ and ε̂ follow from x_t and the model output.
    pub prediction: PredictionCoefficients,
    /// Clip x̂₀ to [−c, c] (diffusers' `clip_sample` with `clip_sample_range` c).
    pub clip: Option<f64>,
    /// Weight of x̂₀ in x_prev.
    pub prev_from_x0: f64,
    /// Weight of x_t in x_prev.
    pub prev_from_sample: f64,
    /// Weight of ε̂ in x_prev.
    pub prev_from_eps: f64,
    /// Standard deviation of the noise added to x_prev (0: deterministic step).
    pub noise_std: f64,
}

/// The result of one reverse step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutput<T> {
    /// x_{prev}: the sample at the previous (less noisy) timestep.
    pub prev_sample: Vec<T>,
    /// x̂₀ (clipped if clipping is on).
    pub pred_original_sample: Vec<T>,
}

impl StepCoefficients {
    /// Applies the step to slices. `noise` (standard normal, the sample's length) is required
    /// when `noise_std > 0` and ignored otherwise.
    pub fn apply<T: Float>(
        &self,
        model_output: &[T],
        sample: &[T],
        noise: Option<&[T]>,
    ) -> Result<StepOutput<T>> {
        let n = sample.len();
        check_len("model_output", n, model_output.len())?;
        let noise = if self.noise_std > 0.0 {
            let z = noise.ok_or(DiffusionError::MissingNoise {
                timestep: self.timestep,
                std: self.noise_std,
            })?;
            check_len("noise", n, z.len())?;
            Some(z)
        } else {
            None
        };
        let p = &self.prediction;
        let mut prev = Vec::with_capacity(n);
        let mut x0s = Vec::with_capacity(n);
        for i in 0..n {
            let (x, m) = (sample[i].to_f64(), model_output[i].to_f64());
            let mut x0 = p.x0_from_sample * x + p.x0_from_model * m;
            let eps = p.eps_from_sample * x + p.eps_from_model * m;
            if let Some(c) = self.clip {
                x0 = x0.clamp(-c, c);
            }
            let mut v =
                self.prev_from_x0 * x0 + self.prev_from_sample * x + self.prev_from_eps * eps;
            if let Some(z) = noise {
                v += self.noise_std * z[i].to_f64();
            }
            prev.push(T::from_f64(v));
            x0s.push(T::from_f64(x0));
        }
        Ok(StepOutput {
            prev_sample: prev,
            pred_original_sample: x0s,
        })
    }
}

pub(crate) fn check_clip_range(clip: bool, range: f64) -> Result<Option<f64>> {
    if !clip {
        return Ok(None);
    }
    if range > 0.0 && range.is_finite() {
        Ok(Some(range))
    } else {
        Err(DiffusionError::InvalidParameter {
            name: "clip_sample_range",
            value: range,
            reason: "must be finite and > 0",
        })
    }
}
