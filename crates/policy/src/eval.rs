//! Evaluation of any [`Policy`] on a list of scenarios: rollouts, success rates with 95%
//! Wilson intervals, the anchor rate at hand-over, and the paper's anchor-state spread
//! tr(Σ) of true object states (start states Σ₀ against states after reduction Σ_a).

use reset_sim::{Embodiment, Episode, EpisodeSpec, ObjectSpec, Scene, Shape};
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
/// of one task do). Headings are left out: see [`trace_covariance_with_heading`] for the
/// whole pose.
pub fn trace_covariance(scenes: &[Vec<ObjectPose>]) -> f64 {
    let objects = scenes.first().map_or(0, Vec::len);
    trace_covariance_with_heading(scenes, &vec![0.0; objects])
}

/// tr(Σ) of whole object poses: each object's state is `(x, y, l·cos θ, l·sin θ)`, its centre
/// and its heading as a point on a circle of radius `l = levers[object]` metres. With `l` the
/// distance from the centre to the object's farthest point, a small turn by δ moves the
/// heading part by l·δ, which is how far that point moves: positions and headings add up in
/// one unit (m²), and a heading that wraps from π to −π is the same state, as it should be.
/// A lever of 0 leaves the heading out (round or fixed objects, whose heading is no part of
/// the task's state). Objects past the end of `levers` count without heading.
pub fn trace_covariance_with_heading(scenes: &[Vec<ObjectPose>], levers: &[f32]) -> f64 {
    let Some(first) = scenes.first() else {
        return 0.0;
    };
    let n = scenes.len() as f64;
    // Population variance, as the paper's Σ of the state distribution.
    let variance = |values: Vec<f64>| {
        if values.len() < 2 {
            return 0.0;
        }
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n
    };
    let mut trace = 0.0;
    for obj in 0..first.len() {
        let of = |g: &dyn Fn(&ObjectPose) -> f64| -> Vec<f64> {
            scenes.iter().filter_map(|s| s.get(obj).map(g)).collect()
        };
        trace += variance(of(&|p| p[0] as f64)) + variance(of(&|p| p[1] as f64));
        let lever = levers.get(obj).copied().unwrap_or(0.0) as f64;
        if lever > 0.0 {
            trace += variance(of(&|p| lever * (p[2] as f64).cos()))
                + variance(of(&|p| lever * (p[2] as f64).sin()));
        }
    }
    trace
}

/// The lever arm with which an object's heading enters [`trace_covariance_with_heading`]:
/// the distance from its centre to its footprint's farthest point; 0 for round objects (a
/// disc's heading cannot be seen and changes nothing) and for fixed ones (they never move).
pub fn heading_lever(spec: &ObjectSpec) -> f32 {
    if spec.fixed {
        return 0.0;
    }
    match spec.shape {
        Shape::Disc { .. } => 0.0,
        Shape::Rect { hx, hy } => hx.hypot(hy),
        Shape::Capsule { half_len, r } => half_len + r,
    }
}

/// [`heading_lever`] of every object of a scene, in the scene's order (the order of
/// [`Rollout`]'s poses).
pub fn scene_levers(scene: &Scene) -> Vec<f32> {
    scene
        .objects()
        .iter()
        .map(|o| heading_lever(&o.spec))
        .collect()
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

    #[test]
    fn heading_enters_as_a_point_on_a_circle_of_the_lever() {
        // One object turned to 0 and π with lever 0.1: (l cos θ, l sin θ) = (±0.1, 0), so the
        // heading adds the variance of ±0.1, i.e. 0.01; positions are the same (no spread).
        let turned = vec![
            vec![[0.3, 0.1, 0.0]],
            vec![[0.3, 0.1, std::f32::consts::PI]],
        ];
        assert!(trace_covariance(&turned).abs() < 1e-12);
        let t = trace_covariance_with_heading(&turned, &[0.1]);
        assert!((t - 0.01).abs() < 1e-9, "{t}");
        // Headings ±π are one state: no spread across the wrap.
        let wrapped = vec![
            vec![[0.0, 0.0, std::f32::consts::PI - 1e-4]],
            vec![[0.0, 0.0, -std::f32::consts::PI + 1e-4]],
        ];
        assert!(trace_covariance_with_heading(&wrapped, &[0.1]) < 1e-9);
        // A quarter turn between the two scenes: the points (0.1, 0) and (0, 0.1), half the
        // squared distance between them over two axes: 0.02 / 4 · 2 = 0.005.
        let quarter = vec![
            vec![[0.0, 0.0, 0.0], [0.5, 0.5, 1.0]],
            vec![[0.0, 0.0, std::f32::consts::FRAC_PI_2], [0.5, 0.5, 2.0]],
        ];
        let t = trace_covariance_with_heading(&quarter, &[0.1, 0.0]);
        assert!((t - 0.005).abs() < 1e-9, "{t}");
        // Missing levers count as 0 (positions only).
        assert_eq!(
            trace_covariance_with_heading(&quarter, &[]),
            trace_covariance(&quarter)
        );
    }

    #[test]
    fn levers_follow_the_footprint() {
        use reset_sim::ObjectKind;
        let driver = ObjectKind::Screwdriver.spec();
        assert!((heading_lever(&driver) - 0.082).abs() < 1e-6);
        assert_eq!(heading_lever(&ObjectKind::Bowl.spec()), 0.0);
        assert_eq!(heading_lever(&ObjectKind::Rack.spec()), 0.0);
    }
}
