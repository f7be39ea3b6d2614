//! The soak test: many random low-level actions (targets beyond the table on purpose, random
//! gripper commands held for random durations so that pushes and drags really happen) across
//! every task's starts and random play scenes, checking after every step that no pose is
//! non-finite, no object left the table, and the safety net never had to act.

use crate::play::play_scene;
use crate::protocol::training_seed;
use crate::rng::SimRng;
use crate::scene::{Action, Grip, Scene, TABLE};
use crate::task::{Episode, EpisodeSpec, Start, TaskId};
use crate::Embodiment;
use serde::Serialize;

#[derive(Debug, Clone, Default, Serialize, PartialEq, Eq)]
pub struct SoakReport {
    pub steps: u64,
    pub scenes: u64,
    /// Steps after which some pose was not finite.
    pub non_finite: u64,
    /// Steps after which some object centre was outside the table.
    pub outside_table: u64,
    /// Times the scene's safety net had to put an object back (it should never fire).
    pub safety_escapes: u64,
    pub safety_non_finite: u64,
    /// Actions rejected because they were not finite (the soak also sends some on purpose).
    pub rejected_actions: u64,
}

impl SoakReport {
    pub fn clean(&self) -> bool {
        self.non_finite == 0
            && self.outside_table == 0
            && self.safety_escapes == 0
            && self.safety_non_finite == 0
    }
}

fn scene_for(i: u64, seed: u64) -> crate::Result<Scene> {
    let tasks = TaskId::ALL;
    let k = (i % (tasks.len() as u64 + 1)) as usize;
    if k == tasks.len() {
        return Ok(play_scene(&mut SimRng::new(training_seed(
            seed,
            "soak-play",
            TaskId::Serve,
            i,
        ))));
    }
    let task = tasks[k];
    let mut rng = SimRng::new(training_seed(seed, "soak", task, i));
    let variants = task.task().variants();
    let start = if rng.chance(0.3) {
        Start::Id
    } else {
        Start::Ood(rng.pick(variants).to_string())
    };
    let spec = EpisodeSpec {
        task,
        start,
        seed: rng.next_u64(),
    };
    Ok(Episode::build(&spec, Embodiment::Robot)?.scene)
}

/// `n` random low-level actions: targets anywhere over (and beyond) the table, gripper
/// commands held for 1–12 steps so that grasps, pushes and drags actually happen.
pub fn random_actions(rng: &mut SimRng, n: usize) -> Vec<Action> {
    let mut out = Vec::with_capacity(n);
    let mut action = Action::new(0.0, 0.0, 0.0, Grip::Open);
    let mut hold = 0;
    for _ in 0..n {
        if hold == 0 {
            let grip = *rng.pick(&[Grip::Open, Grip::Close, Grip::Press, Grip::Press]);
            action = Action::new(rng.sym(0.35), rng.sym(0.35), rng.sym(3.2), grip);
            hold = 1 + rng.below(12);
        }
        hold -= 1;
        out.push(action);
    }
    out
}

/// Run `total_steps` random actions, switching scene every `steps_per_scene`.
pub fn soak(total_steps: u64, steps_per_scene: u64, seed: u64) -> crate::Result<SoakReport> {
    let mut rep = SoakReport::default();
    let mut rng = SimRng::new(seed ^ 0x50A4);
    let mut scene_index = 0;
    while rep.steps < total_steps {
        let mut scene = scene_for(scene_index, seed)?;
        scene_index += 1;
        rep.scenes += 1;
        let n = steps_per_scene.min(total_steps - rep.steps) as usize;
        for action in random_actions(&mut rng, n) {
            if rng.chance(0.002) {
                let bad = Action::new(f32::NAN, action.y, f32::INFINITY, action.grip);
                if scene.step(&bad).is_err() {
                    rep.rejected_actions += 1;
                }
            }
            scene.step(&action)?;
            rep.steps += 1;
            let objs = scene.objects();
            if objs.iter().any(|o| !o.pose.is_finite()) {
                rep.non_finite += 1;
            }
            if objs.iter().any(|o| !TABLE.contains(o.pose.x, o.pose.y)) {
                rep.outside_table += 1;
            }
        }
        rep.safety_escapes += scene.safety().escapes;
        rep.safety_non_finite += scene.safety().non_finite;
    }
    Ok(rep)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_soak_is_clean() {
        let rep = soak(3000, 300, 1).unwrap();
        assert_eq!(rep.steps, 3000);
        assert!(rep.clean(), "{rep:?}");
    }
}
