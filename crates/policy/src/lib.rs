//! # reset-policy
//!
//! Everything that acts in an episode from what a robot would see, never from the simulator's
//! true state:
//! - [`Policy`]: the interface shared by the ReSET controller, the Diffusion Policy and every
//!   baseline (reset, act on an [`Observation`], name). A policy answers with a [`Command`]:
//!   a low-level [`reset_sim::Action`] (10 Hz pose target) or a whole
//!   [`reset_sim::Primitive`], which the robot's skill library executes (here the simulator's
//!   scripted primitive controller; on a real robot, the lab's own).
//! - [`harness`]: runs a policy on an episode (renders observations, executes commands,
//!   records what happened), so the evaluation treats all methods alike;
//! - [`reset`]: the rearrange-then-act controller (ReSET and ReSET-Naive);
//! - [`dp`]: Diffusion Policy (and its flow-matching twin): training, the runner, timing;
//! - [`task`]: which task a network is trained for ([`TaskName`]: the simulator's, or a lab's
//!   own known by its name and data);
//! - [`noise_scale`]: a trained Diffusion Policy's sampling temperature, chosen on validation
//!   rollouts and stored with its checkpoint.

pub mod checkpoint;
pub mod dp;
pub mod dynamics_dp;
pub mod error;
pub mod eval;
pub mod grasp;
pub mod harness;
pub mod noise_scale;
pub mod policy;
pub mod reset;
pub mod task;

pub use error::{PolicyError, Result};
pub use harness::{run_policy, Rollout, RolloutEvent, RolloutOptions};
pub use policy::{Command, Observation, Policy};
pub use task::TaskName;
