//! Runs an agent on an episode, with a per-step callback for recording.

use crate::agent::Agent;
use reset_sim::primitive::PrimitiveOutcome;
use reset_sim::{Action, Episode};
use serde::Serialize;

#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// Stop as soon as the task's success predicate holds.
    pub stop_on_success: bool,
    /// Control-step limit; `None` uses the task's time limit.
    pub max_steps: Option<u64>,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            stop_on_success: true,
            max_steps: None,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct EpisodeResult {
    pub success: bool,
    /// The scene ended in an anchor (in-distribution) state.
    pub in_distribution: bool,
    pub steps: u64,
    pub primitives: Vec<PrimitiveOutcome>,
}

/// Run `agent` on `ep` until it stops, succeeds (if asked) or hits the step limit.
/// `on_step` sees the scene after every control step and the action that led there.
pub fn run_episode(
    ep: &mut Episode,
    agent: &mut dyn Agent,
    opts: RunOptions,
    mut on_step: impl FnMut(&Episode, &Action),
) -> reset_sim::Result<EpisodeResult> {
    agent.reset(ep);
    let limit = opts.max_steps.unwrap_or_else(|| ep.step_limit());
    let mut steps = 0;
    let mut success = ep.success();
    while steps < limit && !(opts.stop_on_success && success) {
        let Some(action) = agent.act(ep) else { break };
        ep.scene.step(&action)?;
        steps += 1;
        on_step(ep, &action);
        success = ep.success();
    }
    Ok(EpisodeResult {
        success,
        in_distribution: ep.in_distribution(),
        steps,
        primitives: agent.primitives().to_vec(),
    })
}
