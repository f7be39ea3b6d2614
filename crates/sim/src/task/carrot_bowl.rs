//! Task 1, pick-and-place: put the carrot in the bowl. Out of distribution, the bowl is far
//! from where the demos had it; a human first pulls the bowl back.

use super::*;
use crate::scene::Relation;
use std::f32::consts::PI;

pub struct CarrotBowl;

const CARROT_ID: (f32, f32) = (-0.12, -0.08);
const BOWL_ID: (f32, f32) = (0.08, 0.02);
/// Anchor tolerances: how far from the demos' positions still counts as in distribution.
const BOWL_TOL: f32 = 0.04;
const CARROT_TOL: f32 = 0.05;

impl Task for CarrotBowl {
    fn id(&self) -> TaskId {
        TaskId::CarrotBowl
    }
    fn description(&self) -> &'static str {
        "pick-and-place: put the carrot in the bowl; OOD: the bowl is far from where the demos had it"
    }
    fn variants(&self) -> &'static [&'static str] {
        &["bowl_far"]
    }
    fn instructions(&self) -> &'static [&'static str] {
        &["put the carrot in the bowl"]
    }
    fn time_limit(&self) -> f32 {
        25.0
    }

    fn populate(&self, scene: &mut Scene, start: &Start, _: usize, rng: &mut SimRng) -> Result<()> {
        let carrot = around(rng, CARROT_ID, (0.025, 0.025), 0.3, 0.25);
        let bowl = match start {
            Start::Id => around(rng, BOWL_ID, (0.02, 0.02), 0.0, PI),
            Start::Ood(_) => {
                // Far from the demos' bowl and from the carrot, and not in the carrot's corner
                // (so that dragging it back never sweeps the carrot away).
                let mut p = (0.2, 0.2);
                for _ in 0..500 {
                    p = (rng.range(-0.22, 0.22), rng.range(-0.22, 0.22));
                    if dist(p, BOWL_ID) >= 0.14
                        && dist(p, xy(&carrot)) >= 0.16
                        && !(p.0 < 0.0 && p.1 < 0.04)
                    {
                        break;
                    }
                }
                Pose::new(p.0, p.1, rng.sym(PI))
            }
        };
        scene.add(ObjectKind::Bowl, bowl);
        scene.add(ObjectKind::Carrot, carrot);
        Ok(())
    }

    fn success(&self, scene: &Scene, _: usize) -> bool {
        let carrot = must(scene, ObjectKind::Carrot);
        let bowl = must(scene, ObjectKind::Bowl);
        scene.held().is_none() && scene.object(carrot).parent == Some((bowl, Relation::Inside))
    }

    fn in_distribution(&self, scene: &Scene, _: usize) -> bool {
        let carrot = scene.object(must(scene, ObjectKind::Carrot));
        let bowl = scene.object(must(scene, ObjectKind::Bowl));
        scene.held().is_none()
            && carrot.parent.is_none()
            && dist(xy(&bowl.pose), BOWL_ID) <= BOWL_TOL
            && dist(xy(&carrot.pose), CARROT_ID) <= CARROT_TOL
    }

    fn expert_primitive(&self, scene: &Scene, i: usize) -> Option<Primitive> {
        if self.success(scene, i) {
            return None;
        }
        let carrot = must(scene, ObjectKind::Carrot);
        let bowl = must(scene, ObjectKind::Bowl);
        if dist(xy(&scene.object(bowl).pose), BOWL_ID) > BOWL_TOL {
            return drag_to(scene, bowl, BOWL_ID);
        }
        let b = scene.object(bowl).pose;
        Some(pick_to(
            scene,
            carrot,
            (b.x, b.y),
            scene.object(carrot).pose.theta,
        ))
    }

    fn human_primitive(&self, scene: &Scene, i: usize, rng: &mut SimRng) -> Option<Primitive> {
        if self.in_distribution(scene, i) {
            return None;
        }
        let bowl = must(scene, ObjectKind::Bowl);
        let goal = (BOWL_ID.0 + rng.sym(0.015), BOWL_ID.1 + rng.sym(0.015));
        drag_to(scene, bowl, goal)
    }
}
