//! Task 2, reveal-and-pick: grasp the block. Out of distribution, the block is under the cup,
//! inside the closed box, or both (two rearrangements in a row); a human takes the lid off and
//! lifts the cup aside.

use super::*;
use crate::scene::Relation;
use std::f32::consts::PI;

pub struct RevealBlock;

const BOX_ID: (f32, f32) = (0.0, 0.0);
const LID_ASIDE: (f32, f32) = (-0.19, 0.16);
const CUP_ASIDE: (f32, f32) = (0.19, 0.13);
const BLOCK_TOL: f32 = 0.05;

impl Task for RevealBlock {
    fn id(&self) -> TaskId {
        TaskId::RevealBlock
    }
    fn description(&self) -> &'static str {
        "reveal-and-pick: grasp the block; OOD: it is under the cup, in the closed box, or both"
    }
    fn variants(&self) -> &'static [&'static str] {
        &["under_cup", "in_box", "both"]
    }
    fn instructions(&self) -> &'static [&'static str] {
        &["pick up the block"]
    }
    fn time_limit(&self) -> f32 {
        35.0
    }

    fn populate(&self, scene: &mut Scene, start: &Start, _: usize, rng: &mut SimRng) -> Result<()> {
        let box_pose = around(rng, BOX_ID, (0.02, 0.02), 0.0, 0.1);
        let block_pose = {
            let (x, y) = box_pose.transform_point(rng.sym(0.02), rng.sym(0.02));
            Pose::new(x, y, rng.sym(0.3))
        };
        let variant = start.label();
        let covered = variant == "under_cup" || variant == "both";
        let closed = variant == "in_box" || variant == "both";
        let cup_pose = if covered {
            Pose::new(
                block_pose.x + rng.sym(0.008),
                block_pose.y + rng.sym(0.008),
                0.0,
            )
        } else {
            around(rng, CUP_ASIDE, (0.03, 0.04), 0.0, PI)
        };
        let lid_pose = if closed {
            Pose::new(
                box_pose.x + rng.sym(0.005),
                box_pose.y + rng.sym(0.005),
                box_pose.theta + rng.sym(0.05),
            )
        } else {
            around(rng, LID_ASIDE, (0.03, 0.03), 0.0, 0.3)
        };
        let bx = scene.add(ObjectKind::Box, box_pose);
        let block = scene.add(ObjectKind::Block, block_pose);
        let cup = scene.add(ObjectKind::Cup, cup_pose);
        let lid = scene.add(ObjectKind::Lid, lid_pose);
        scene.attach(block, bx, Relation::Inside)?;
        if covered {
            scene.attach(cup, bx, Relation::Inside)?;
            scene.attach(block, cup, Relation::Under)?;
        }
        if closed {
            scene.attach(lid, bx, Relation::On)?;
        }
        Ok(())
    }

    fn success(&self, scene: &Scene, _: usize) -> bool {
        scene.held() == Some(must(scene, ObjectKind::Block))
    }

    fn in_distribution(&self, scene: &Scene, _: usize) -> bool {
        let block = must(scene, ObjectKind::Block);
        scene.held().is_none()
            && !scene.is_hidden(block)
            && dist(xy(&scene.object(block).pose), BOX_ID) <= BLOCK_TOL
    }

    fn expert_primitive(&self, scene: &Scene, i: usize) -> Option<Primitive> {
        if self.success(scene, i) {
            return None;
        }
        Some(
            self.reveal_step(scene, LID_ASIDE, CUP_ASIDE)
                .unwrap_or_else(|| {
                    let block = must(scene, ObjectKind::Block);
                    let b = scene.object(block).pose;
                    pick_to(scene, block, (b.x, b.y - 0.12), b.theta)
                }),
        )
    }

    fn human_primitive(&self, scene: &Scene, i: usize, rng: &mut SimRng) -> Option<Primitive> {
        if self.in_distribution(scene, i) {
            return None;
        }
        let lid = (LID_ASIDE.0 + rng.sym(0.03), LID_ASIDE.1 + rng.sym(0.03));
        let cup = (CUP_ASIDE.0 + rng.sym(0.03), CUP_ASIDE.1 + rng.sym(0.04));
        self.reveal_step(scene, lid, cup)
    }
}

impl RevealBlock {
    /// The next uncovering move: lid off first (it hides everything in the box), then the cup.
    fn reveal_step(
        &self,
        scene: &Scene,
        lid_to: (f32, f32),
        cup_to: (f32, f32),
    ) -> Option<Primitive> {
        let bx = must(scene, ObjectKind::Box);
        let lid = must(scene, ObjectKind::Lid);
        let cup = must(scene, ObjectKind::Cup);
        let block = must(scene, ObjectKind::Block);
        if scene.is_closed(bx) {
            let th = scene.object(lid).pose.theta;
            return Some(pick_to(scene, lid, lid_to, th));
        }
        if scene
            .object(block)
            .parent
            .is_some_and(|(p, r)| p == cup && r == Relation::Under)
        {
            let th = scene.object(cup).pose.theta;
            return Some(pick_to(scene, cup, cup_to, th));
        }
        None
    }
}
