//! Typed errors for scheduler configuration and use.
//!
//! Every scheduler in this crate (DDPM, Ho et al. 2020; DDIM, Song et al. 2021; flow matching,
//! Lipman et al. 2023 / Liu et al. 2023) validates its configuration up front and reports misuse
//! (a timestep out of range, a slice of the wrong length, missing noise) as a [`DiffusionError`]
//! instead of panicking or returning NaN.

use thiserror::Error;

/// Everything that can go wrong when building or stepping a scheduler.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DiffusionError {
    /// A name (beta schedule, prediction type, …) that is not one of the valid ones.
    #[error("unknown {kind} {name:?}; valid: {valid}")]
    UnknownName {
        /// What was being parsed, e.g. `"beta schedule"`.
        kind: &'static str,
        /// The name given.
        name: String,
        /// The valid names, comma separated.
        valid: &'static str,
    },
    /// `num_train_timesteps` was 0.
    #[error("num_train_timesteps must be at least 1, got 0")]
    NoTrainTimesteps,
    /// A beta outside (0, 1): the schedule would divide by zero or produce NaN.
    #[error("beta[{index}] = {value} is outside (0, 1); check beta_start/beta_end")]
    InvalidBeta {
        /// The training timestep of the offending beta.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A discrete timestep outside `0..num_train_timesteps`.
    #[error("timestep {timestep} is out of range: valid timesteps are 0..={max} ({num_train_timesteps} training timesteps)", max = .num_train_timesteps.saturating_sub(1))]
    TimestepOutOfRange {
        /// The timestep given (or produced by `steps_offset`).
        timestep: usize,
        /// The number of training timesteps.
        num_train_timesteps: usize,
    },
    /// A DDPM step at a timestep that is not in the inference schedule set by `set_timesteps`.
    #[error("timestep {timestep} is not one of the inference timesteps {timesteps:?}")]
    TimestepNotInSchedule {
        /// The timestep given.
        timestep: usize,
        /// The inference timesteps.
        timesteps: Vec<usize>,
    },
    /// `num_inference_steps` of 0 or more than the training timesteps.
    #[error("num_inference_steps must be in 1..={num_train_timesteps}, got {num_inference_steps}")]
    InvalidInferenceSteps {
        /// The number requested.
        num_inference_steps: usize,
        /// The number of training timesteps (the maximum).
        num_train_timesteps: usize,
    },
    /// A DDIM step before `set_timesteps` was called.
    #[error("call set_timesteps(num_inference_steps) before DDIM step")]
    TimestepsNotSet,
    /// Two slices that must have the same length do not.
    #[error("{what} has {got} elements but the sample has {expected}")]
    LengthMismatch {
        /// Which argument, e.g. `"model_output"`.
        what: &'static str,
        /// The sample's length.
        expected: usize,
        /// The argument's length.
        got: usize,
    },
    /// A stochastic step (DDPM at t > 0, DDIM with eta > 0) was given no noise.
    #[error("this step adds noise with standard deviation {std} (t = {timestep}) but no noise was given; pass standard-normal noise of the sample's length")]
    MissingNoise {
        /// The step's timestep.
        timestep: usize,
        /// The standard deviation of the noise the step needs.
        std: f64,
    },
    /// A numeric parameter outside its valid range.
    #[error("{name} = {value} is invalid: {reason}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The valid range.
        reason: &'static str,
    },
}

/// `Result` with [`DiffusionError`].
pub type Result<T> = std::result::Result<T, DiffusionError>;
