//! # reset-agents
//!
//! The scripted agents that generate every dataset of the benchmark, and the loop that runs an
//! agent on an episode:
//! - [`ScriptedAgent::expert`]: solves the task from any start with the true state, rearranging
//!   first when the start is out of distribution (the source of expert demos);
//! - [`ScriptedAgent::human`]: from an OOD start, moves the scene into an anchor state with a
//!   human hand and human variation, then stops (the source of human videos);
//! - [`PlayAgent`]: random feasible primitives (the source of robot play);
//! - [`ReplayAgent`]: repeats open-loop the actions of the nearest recorded demo, the simplest
//!   policy that knows only the demos (it shows how far out of reach the OOD starts are).

mod agent;
pub mod eval;
mod replay;
mod runner;

pub use agent::{Agent, PlayAgent, ScriptedAgent};
pub use replay::{start_features, Demo, ReplayAgent};
pub use runner::{run_episode, EpisodeResult, RunOptions};
