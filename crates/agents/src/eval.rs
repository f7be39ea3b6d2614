//! Rates of the scripted agents on a scenario set: the evidence that the benchmark is sound
//! (the expert solves everything, the human reaches anchors, and the OOD starts are beyond what
//! replaying the demos can do).

use crate::agent::{Agent, ScriptedAgent};
use crate::replay::{start_features, Demo, ReplayAgent};
use crate::runner::{run_episode, RunOptions};
use reset_sim::protocol::{scenarios, training_seed, ScenarioSet};
use reset_sim::{Embodiment, Episode, EpisodeSpec, Start, TaskId};
use serde::Serialize;

/// Per-task rates, in [0, 1].
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AgentRates {
    pub expert_id: f64,
    pub expert_ood: f64,
    pub human_anchor_ood: f64,
    pub replay_id: f64,
    pub replay_ood: f64,
    pub n_id: usize,
    pub n_ood: usize,
    pub n_demos: usize,
}

/// Record `n` expert demos from in-distribution starts drawn from the training stream.
pub fn expert_demos(task: TaskId, n: usize, seed: u64) -> reset_sim::Result<Vec<Demo>> {
    let mut demos = Vec::with_capacity(n);
    for i in 0..n {
        let spec = EpisodeSpec {
            task,
            start: Start::Id,
            seed: training_seed(seed, "demo", task, i as u64),
        };
        let mut ep = Episode::build(&spec, Embodiment::Robot)?;
        let features = start_features(&ep);
        let mut actions = Vec::new();
        let mut expert = ScriptedAgent::expert();
        run_episode(&mut ep, &mut expert, RunOptions::default(), |_, a| {
            actions.push(*a)
        })?;
        demos.push(Demo { features, actions });
    }
    Ok(demos)
}

/// Run expert, human and replay on every scenario of `set` for `task`.
/// `tick` is called once per scenario (for progress bars).
pub fn agent_rates(
    task: TaskId,
    set: ScenarioSet,
    n_demos: usize,
    seed: u64,
    mut tick: impl FnMut(),
) -> reset_sim::Result<AgentRates> {
    let demos = expert_demos(task, n_demos, seed)?;
    let mut replay = ReplayAgent::new(demos);
    let (mut e_id, mut e_ood, mut h_ood, mut r_id, mut r_ood) = (0, 0, 0, 0, 0);
    let (mut n_id, mut n_ood) = (0, 0);
    for spec in scenarios(task, set) {
        let ood = spec.start.is_ood();
        let start = Episode::build(&spec, Embodiment::Robot)?;
        let run =
            |agent: &mut dyn Agent, ep: &Episode| -> reset_sim::Result<crate::EpisodeResult> {
                let mut ep = ep.clone();
                run_episode(&mut ep, agent, RunOptions::default(), |_, _| {})
            };
        let expert = run(&mut ScriptedAgent::expert(), &start)?.success as usize;
        let replayed = run(&mut replay, &start)?.success as usize;
        if ood {
            n_ood += 1;
            e_ood += expert;
            r_ood += replayed;
            let mut human_ep = start.clone();
            human_ep.scene.set_embodiment(Embodiment::Human);
            let mut human = ScriptedAgent::human_for(&spec);
            let res = run_episode(
                &mut human_ep,
                &mut human,
                RunOptions {
                    stop_on_success: false,
                    max_steps: None,
                },
                |_, _| {},
            )?;
            h_ood += res.in_distribution as usize;
        } else {
            n_id += 1;
            e_id += expert;
            r_id += replayed;
        }
        tick();
    }
    let rate = |k: usize, n: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    Ok(AgentRates {
        expert_id: rate(e_id, n_id),
        expert_ood: rate(e_ood, n_ood),
        human_anchor_ood: rate(h_ood, n_ood),
        replay_id: rate(r_id, n_id),
        replay_ood: rate(r_ood, n_ood),
        n_id,
        n_ood,
        n_demos,
    })
}
