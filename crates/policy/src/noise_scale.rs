//! Choosing a Diffusion Policy's sampling temperature on validation rollouts, and storing it
//! with the checkpoint (as the score network stores its threshold Ĉ).
//!
//! A chunk is sampled from Gaussian noise; starting from noise of standard deviation `s < 1`
//! gathers the chunks towards the likeliest ones. Whether that helps depends on the task:
//! screwdriver_rack's grasp angle is drawn from the demos' spread rather than read from the
//! frame, and narrowing the draw keeps it inside the rack's 12° (60 fresh ID starts, the
//! same run: 80% at 1, 95% at 0.5, 97% at 0.25), while reveal_block needs the spread (98% at
//! 1, 72% at 0.25). So each trained policy tries a few scales on its own validation starts —
//! ID starts from a seed stream of their own, disjoint from the demos', from the protocol's
//! and from `dp_eval --val`'s — and keeps the best, ties going to the larger scale (the
//! distribution it was trained to sample).

use std::path::Path;
use std::time::Instant;

use reset_sim::protocol::training_seed;
use reset_sim::{Embodiment, Episode, EpisodeSpec, Start, TaskId};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::dp::{resolve_checkpoint, DiffusionPolicyRunner};
use crate::harness::{run_policy, RolloutOptions};
use crate::{PolicyError, Result};

/// The scales tried by default, largest first.
pub const DEFAULT_SCALES: [f32; 4] = [1.0, 0.75, 0.5, 0.25];

/// Validation episodes per scale by default.
pub const DEFAULT_EPISODES: usize = 60;

/// How one scale did on the validation starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScaleTrial {
    /// Standard deviation of the initial noise.
    pub scale: f32,
    /// Episodes that succeeded.
    pub successes: usize,
    /// Episodes run.
    pub episodes: usize,
    /// The trial stopped before its last start, once even winning every remaining one could
    /// not beat the best scale so far (its `successes` then count the episodes run only).
    #[serde(default)]
    pub stopped_early: bool,
}

impl ScaleTrial {
    /// Fraction of the episodes that succeeded.
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }
}

/// The outcome of [`select_noise_scale`], stored in the checkpoint's `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoiseScaleSelection {
    /// The scale the policy samples with from now on.
    pub chosen: f32,
    /// Every scale tried, in the order tried.
    pub trials: Vec<ScaleTrial>,
    /// Seed of the validation stream.
    pub seed: u64,
    /// Wall time of the selection.
    pub seconds: f64,
}

/// The validation starts: `n` ID starts of `task` from the stream `dp-noise-scale`.
pub fn validation_specs(task: TaskId, n: usize, seed: u64) -> Vec<EpisodeSpec> {
    (0..n as u64)
        .map(|i| EpisodeSpec {
            task,
            start: Start::Id,
            seed: training_seed(seed, "dp-noise-scale", task, i),
        })
        .collect()
}

/// Run `runner` on `episodes` validation starts of `task` at each of `scales` and return the
/// best (highest success; ties go to the scale listed first, so list the largest first).
/// `max_steps` limits each episode (`None`: the task's time limit); `progress(done, total)` is
/// called after every episode.
pub fn select_noise_scale(
    runner: DiffusionPolicyRunner,
    task: TaskId,
    scales: &[f32],
    episodes: usize,
    seed: u64,
    max_steps: Option<u64>,
    mut progress: impl FnMut(usize, usize),
) -> Result<NoiseScaleSelection> {
    if scales.is_empty() || episodes == 0 {
        return Err(PolicyError::Config(
            "noise-scale selection needs at least one scale and one episode".into(),
        ));
    }
    let t0 = Instant::now();
    let specs = validation_specs(task, episodes, seed);
    let total = scales.len() * episodes;
    let mut runner = runner;
    let opts = RolloutOptions {
        max_steps,
        ..RolloutOptions::default()
    };
    let trials = run_trials(scales, episodes, |k, i| {
        if i == 0 {
            // The same sampling seed for every scale: the scales differ only in the noise's
            // size.
            runner.set_sampling(scales[k], seed)?;
        }
        let mut ep = Episode::build(&specs[i], Embodiment::Robot)?;
        let r = run_policy(&mut ep, &mut runner, opts, |_, _| {})?;
        progress(k * episodes + i + 1, total);
        Ok(r.success)
    })?;
    Ok(NoiseScaleSelection {
        chosen: best_scale(&trials),
        trials,
        seed,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Run the trials: `episode(k, i)` runs validation start `i` at scale `k` and says whether
/// it succeeded (starts run in order, `i = 0` first for each scale). A scale after the first
/// stops as soon as it cannot beat the best so far even by winning every start left (ties go
/// to the earlier scale): [`best_scale`] then chooses exactly what it would after every
/// episode, and the validation costs less (a policy perfect at the first scale runs the
/// others not at all).
pub fn run_trials(
    scales: &[f32],
    episodes: usize,
    mut episode: impl FnMut(usize, usize) -> Result<bool>,
) -> Result<Vec<ScaleTrial>> {
    let mut trials: Vec<ScaleTrial> = Vec::with_capacity(scales.len());
    for (k, &scale) in scales.iter().enumerate() {
        // Every earlier trial that could win ran to its end, so the best of them is exact.
        let best = trials.iter().map(|t| t.successes).max();
        let mut trial = ScaleTrial {
            scale,
            successes: 0,
            episodes: 0,
            stopped_early: false,
        };
        for i in 0..episodes {
            if best.is_some_and(|b| trial.successes + (episodes - i) <= b) {
                trial.stopped_early = true;
                break;
            }
            trial.successes += usize::from(episode(k, i)?);
            trial.episodes += 1;
        }
        trials.push(trial);
    }
    Ok(trials)
}

/// The scale of the trial with the most successes, the earliest of equals (1 if none).
pub fn best_scale(trials: &[ScaleTrial]) -> f32 {
    trials
        .iter()
        .fold(None::<&ScaleTrial>, |best, t| match best {
            Some(b) if b.successes >= t.successes => Some(b),
            _ => Some(t),
        })
        .map_or(1.0, |t| t.scale)
}

impl NoiseScaleSelection {
    /// Add `noise_scale` (the choice) and `noise_scale_selection` (everything) to a training
    /// report (a JSON object, or null, which becomes one).
    pub fn add_to_report(&self, report: &mut Value) {
        report["noise_scale"] = Value::from(self.chosen);
        report["noise_scale_selection"] = serde_json::to_value(self).unwrap_or(Value::Null);
    }
}

/// Record `selection` in the `state.json` of the checkpoint at `run` (a run directory or a
/// checkpoint directory), replacing the file atomically; the runner loads it from there.
pub fn store_noise_scale(run: &Path, selection: &NoiseScaleSelection) -> Result<()> {
    let dir = resolve_checkpoint(run)?;
    let path = dir.join("state.json");
    let err = |m: String| PolicyError::File {
        path: path.clone(),
        message: m,
    };
    let text = std::fs::read(&path).map_err(|e| err(e.to_string()))?;
    let mut v: Value = serde_json::from_slice(&text).map_err(|e| err(e.to_string()))?;
    let state = v
        .get_mut("state")
        .and_then(Value::as_object_mut)
        .ok_or_else(|| err("no `state` object".into()))?;
    let mut added = Value::Null;
    selection.add_to_report(&mut added);
    if let Value::Object(fields) = added {
        state.extend(fields);
    }
    let bytes = serde_json::to_vec_pretty(&v).map_err(|e| err(e.to_string()))?;
    reset_dataset::fsutil::atomic_bytes(&path, &bytes).map_err(|e| err(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_best_scale_wins_and_ties_go_to_the_earlier() {
        let t = |scale, successes| ScaleTrial {
            scale,
            successes,
            episodes: 10,
            stopped_early: false,
        };
        assert_eq!(best_scale(&[t(1.0, 8), t(0.5, 9), t(0.25, 9)]), 0.5);
        assert_eq!(best_scale(&[t(1.0, 9), t(0.5, 9)]), 1.0);
        assert_eq!(best_scale(&[t(1.0, 3), t(0.5, 2), t(0.25, 7)]), 0.25);
        assert_eq!(best_scale(&[]), 1.0);
        assert_eq!(t(0.5, 3).success_rate(), 0.3);
    }

    #[test]
    fn stopping_a_hopeless_scale_early_chooses_what_running_every_start_does() {
        // Every pattern of outcomes over 3 scales × 4 starts (4,096 of them).
        let (scales, episodes) = ([1.0, 0.5, 0.25], 4);
        let mut saved = 0;
        for pattern in 0u32..(1 << 12) {
            let outcome = |k: usize, i: usize| pattern >> (k * episodes + i) & 1 == 1;
            let full: Vec<ScaleTrial> = (0..scales.len())
                .map(|k| ScaleTrial {
                    scale: scales[k],
                    successes: (0..episodes).filter(|&i| outcome(k, i)).count(),
                    episodes,
                    stopped_early: false,
                })
                .collect();
            let mut ran = 0;
            let trials = run_trials(&scales, episodes, |k, i| {
                ran += 1;
                Ok(outcome(k, i))
            })
            .unwrap();
            assert_eq!(
                best_scale(&trials),
                best_scale(&full),
                "pattern {pattern:b}"
            );
            // A trial runs its starts in order, and only a stopped one runs fewer.
            for (t, f) in trials.iter().zip(&full) {
                assert_eq!(t.stopped_early, t.episodes < episodes);
                assert!(t.successes <= f.successes);
            }
            assert!(!trials[0].stopped_early);
            saved += scales.len() * episodes - ran;
        }
        assert!(saved > 0);
        // A perfect first scale runs no other start.
        let mut ran = 0;
        let trials = run_trials(&scales, episodes, |_, _| {
            ran += 1;
            Ok(true)
        })
        .unwrap();
        assert_eq!(ran, episodes);
        assert_eq!(best_scale(&trials), 1.0);
        assert!(trials[1].stopped_early && trials[1].episodes == 0);
    }

    #[test]
    fn validation_starts_are_in_distribution_and_differ_from_the_demos() {
        let v = validation_specs(TaskId::CarrotBowl, 5, 0);
        assert_eq!(v.len(), 5);
        assert!(v.iter().all(|s| !s.start.is_ood()));
        let demos =
            reset_datagen::episode_specs(reset_datagen::Source::DemosId, TaskId::CarrotBowl, 5, 0);
        for s in &v {
            assert!(demos.iter().all(|d| d.seed != s.seed));
        }
        // Deterministic in the seed.
        assert_eq!(v, validation_specs(TaskId::CarrotBowl, 5, 0));
        assert_ne!(v, validation_specs(TaskId::CarrotBowl, 5, 1));
    }
}
