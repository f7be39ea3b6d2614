//! Open-loop replay of the nearest recorded demo: what a policy that only memorised its demos
//! would do. Nearness is measured on the true start state of the objects.

use crate::agent::Agent;
use reset_sim::{Action, Episode};

/// A recorded demo: its start features and its low-level actions.
#[derive(Debug, Clone)]
pub struct Demo {
    pub features: Vec<f32>,
    pub actions: Vec<Action>,
}

/// Start-state features: instruction, then (x, y, cos θ, sin θ) of every movable object in
/// scene order (the task builds scenes in a fixed order, so features line up across episodes).
pub fn start_features(ep: &Episode) -> Vec<f32> {
    let mut f = vec![ep.instruction as f32];
    for o in ep.scene.objects().iter().filter(|o| !o.spec.fixed) {
        f.extend([
            o.pose.x,
            o.pose.y,
            0.05 * o.pose.theta.cos(),
            0.05 * o.pose.theta.sin(),
        ]);
    }
    f
}

pub struct ReplayAgent {
    demos: Vec<Demo>,
    current: usize,
    t: usize,
}

impl ReplayAgent {
    pub fn new(demos: Vec<Demo>) -> Self {
        Self {
            demos,
            current: 0,
            t: 0,
        }
    }
}

fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    // Different instructions are never near each other.
    if a.first() != b.first() || a.len() != b.len() {
        return f32::INFINITY;
    }
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
}

impl Agent for ReplayAgent {
    fn name(&self) -> &str {
        "replay"
    }
    fn reset(&mut self, ep: &Episode) {
        let f = start_features(ep);
        self.current = (0..self.demos.len())
            .min_by(|&a, &b| {
                sq_dist(&self.demos[a].features, &f)
                    .total_cmp(&sq_dist(&self.demos[b].features, &f))
            })
            .unwrap_or(0);
        self.t = 0;
    }
    fn act(&mut self, _ep: &Episode) -> Option<Action> {
        let a = self.demos.get(self.current)?.actions.get(self.t).copied();
        self.t += 1;
        a
    }
}
