//! Evaluation of any [`Policy`] on a list of scenarios: rollouts, success rates with 95%
//! Wilson intervals, the anchor rate at hand-over, and the paper's anchor-state spread
//! tr(Σ) of true object states (start states Σ₀ against states after reduction Σ_a).

use reset_sim::{Embodiment, Episode, EpisodeSpec};
use serde::Serialize;

use crate::harness::{run_policy, ObjectPose, Rollout, RolloutOptions};
use crate::policy::Policy;
use crate::Result;

/// Run `policy` on every scenario; `tick` is called after each (progress bars).
pub fn evaluate(
    policy: &mut dyn Policy,
    specs: &[EpisodeSpec],
    opts: RolloutOptions,
    mut tick: impl FnMut(&Rollout),
) -> Result<Vec<Rollout>> {
    let mut out = Vec::with_capacity(specs.len());
    for spec in specs {
        let mut ep = Episode::build(spec, Embodiment::Robot)?;
        let r = run_policy(&mut ep, policy, opts, |_, _| {})?;
        tick(&r);
        out.push(r);
    }
    Ok(out)
}

/// The 95% Wilson score interval of `k` successes in `n` trials (`[0, 1]` when `n` = 0).
pub fn wilson(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// What `reset-il eval --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub method: String,
    pub task: String,
    /// Success rate in [0, 1].
    pub success: f64,
    pub n: usize,
    /// 95% Wilson interval of the success rate.
    pub ci95: [f64; 2],
    /// Fraction of episodes whose scene was an anchor state at hand-over to the base policy.
    pub anchor_rate: f64,
    /// Mean primitives executed per episode.
    pub mean_primitives: f64,
    pub mean_steps: f64,
}

/// Aggregate rollouts of one method on one task.
pub fn summarize(method: &str, task: &str, rollouts: &[Rollout]) -> Summary {
    let n = rollouts.len();
    let k = rollouts.iter().filter(|r| r.success).count();
    let nf = n.max(1) as f64;
    Summary {
        method: method.to_string(),
        task: task.to_string(),
        success: k as f64 / nf,
        n,
        ci95: wilson(k, n),
        anchor_rate: rollouts.iter().filter(|r| r.anchor_at_handover).count() as f64 / nf,
        mean_primitives: rollouts.iter().map(|r| r.primitives.len()).sum::<usize>() as f64 / nf,
        mean_steps: rollouts.iter().map(|r| r.steps).sum::<u64>() as f64 / nf,
    }
}

/// tr(Σ) of object positions over a set of scenes: the sum over objects and axes of the
/// variance of x and y (m²). Every scene must list the same objects in the same order (scenes
/// of one task do); headings are left out because they wrap and mix units.
pub fn trace_covariance(scenes: &[Vec<ObjectPose>]) -> f64 {
    let Some(first) = scenes.first() else {
        return 0.0;
    };
    let n = scenes.len() as f64;
    let mut trace = 0.0;
    for obj in 0..first.len() {
        for axis in 0..2 {
            let values: Vec<f64> = scenes
                .iter()
                .filter_map(|s| s.get(obj).map(|p| p[axis] as f64))
                .collect();
            if values.len() < 2 {
                continue;
            }
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            // Population variance, as the paper's Σ of the state distribution.
            trace += values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        }
    }
    trace
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_hand_values() {
        // k = 8, n = 10: p = 0.8, z = 1.96 → [0.4902, 0.9433] (Wilson 1927; e.g. Agresti &
        // Coull 1998, Table 1 style computation by hand).
        let [lo, hi] = wilson(8, 10);
        assert!((lo - 0.4902).abs() < 1e-3, "{lo}");
        assert!((hi - 0.9433).abs() < 1e-3, "{hi}");
        let [lo, hi] = wilson(0, 20);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.1611).abs() < 1e-3, "{hi}");
        assert_eq!(wilson(0, 0), [0.0, 1.0]);
    }

    #[test]
    fn trace_of_two_points_is_half_the_squared_distance_over_two() {
        // Two scenes of one object at x = 0 and x = 0.2: variance 0.01, y constant.
        let scenes = vec![vec![[0.0, 0.1, 0.0]], vec![[0.2, 0.1, 3.0]]];
        assert!((trace_covariance(&scenes) - 0.01).abs() < 1e-9);
        assert_eq!(trace_covariance(&[]), 0.0);
    }
}
