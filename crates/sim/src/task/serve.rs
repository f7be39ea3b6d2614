//! Task 4, multi-task: "serve burger" or "serve banana": put the requested food in the serving
//! zone. Out of distribution, the requested plate is far away, or blocked (the other plate is
//! stacked on it, hiding its food). The right rearrangement depends on the instruction.

use super::*;
use crate::scene::Relation;
use std::f32::consts::PI;

pub struct Serve;

const PLATE_ID: [(f32, f32); 2] = [(-0.12, 0.08), (0.12, 0.08)];
pub const ZONE: (f32, f32) = (0.0, -0.2);
const PLATE_TOL: f32 = 0.04;

/// (plate, food) kinds for instruction `i` (0: burger, 1: banana).
fn kinds(i: usize) -> (ObjectKind, ObjectKind) {
    if i == 0 {
        (ObjectKind::BurgerPlate, ObjectKind::Burger)
    } else {
        (ObjectKind::BananaPlate, ObjectKind::Banana)
    }
}

impl Task for Serve {
    fn id(&self) -> TaskId {
        TaskId::Serve
    }
    fn description(&self) -> &'static str {
        "multi-task: serve the requested food (burger or banana) into the serving zone; OOD: its plate is far or blocked"
    }
    fn variants(&self) -> &'static [&'static str] {
        &["plate_far", "plate_blocked"]
    }
    fn instructions(&self) -> &'static [&'static str] {
        &["serve burger", "serve banana"]
    }
    fn time_limit(&self) -> f32 {
        30.0
    }

    fn populate(
        &self,
        scene: &mut Scene,
        start: &Start,
        instr: usize,
        rng: &mut SimRng,
    ) -> Result<()> {
        let other = 1 - instr;
        let mut plate = [Pose::default(); 2];
        plate[instr] = around(rng, PLATE_ID[instr], (0.02, 0.02), 0.0, PI);
        plate[other] = around(rng, PLATE_ID[other], (0.02, 0.02), 0.0, PI);
        let mut stacked = false;
        match start.label() {
            "plate_far" => {
                let avoid = [
                    (PLATE_ID[instr], 0.14),
                    (xy(&plate[other]), 0.16),
                    (ZONE, 0.16),
                ];
                let p = point_away(rng, Rect::new(-0.22, -0.05, 0.22, 0.22), &avoid);
                plate[instr] = Pose::new(p.0, p.1, rng.sym(PI));
            }
            "plate_blocked" => {
                let c = plate[instr];
                plate[other] = Pose::new(c.x + rng.sym(0.02), c.y + rng.sym(0.02), rng.sym(PI));
                stacked = true;
            }
            _ => {
                // The plate not asked for is sometimes elsewhere: the demos see that variation.
                if rng.chance(0.5) {
                    let avoid = [(xy(&plate[instr]), 0.17), (ZONE, 0.16)];
                    let p = point_away(rng, Rect::new(-0.22, -0.06, 0.22, 0.22), &avoid);
                    plate[other] = Pose::new(p.0, p.1, rng.sym(PI));
                }
            }
        }
        scene.add(ObjectKind::ServingZone, Pose::new(ZONE.0, ZONE.1, 0.0));
        let mut ids = [0; 2];
        for k in 0..2 {
            let (pk, fk) = kinds(k);
            ids[k] = scene.add(pk, plate[k]);
            let (fx, fy) = plate[k].transform_point(rng.sym(0.01), rng.sym(0.01));
            let food = scene.add(fk, Pose::new(fx, fy, rng.sym(0.4)));
            scene.attach(food, ids[k], Relation::Inside)?;
        }
        if stacked {
            scene.attach(ids[other], ids[instr], Relation::On)?;
        }
        Ok(())
    }

    fn success(&self, scene: &Scene, instr: usize) -> bool {
        let food = scene.object(must(scene, kinds(instr).1));
        let zone = scene.object(must(scene, ObjectKind::ServingZone));
        scene.held().is_none()
            && food.parent.is_none()
            && scene.contains(zone.id, food.pose.x, food.pose.y, 0.0)
    }

    fn in_distribution(&self, scene: &Scene, instr: usize) -> bool {
        let (pk, fk) = kinds(instr);
        let plate = must(scene, pk);
        let food = must(scene, fk);
        let other = must(scene, kinds(1 - instr).0);
        scene.held().is_none()
            && scene.object(food).parent == Some((plate, Relation::Inside))
            && !scene.is_hidden(food)
            && scene.object(plate).parent.is_none()
            && scene.object(other).parent.is_none()
            && dist(xy(&scene.object(plate).pose), PLATE_ID[instr]) <= PLATE_TOL
            && dist(xy(&scene.object(plate).pose), xy(&scene.object(other).pose)) >= 0.15
    }

    fn expert_primitive(&self, scene: &Scene, instr: usize) -> Option<Primitive> {
        if self.success(scene, instr) {
            return None;
        }
        if let Some(p) = self.rearrange(scene, instr, PLATE_ID[instr], PLATE_ID[1 - instr]) {
            return Some(p);
        }
        let food = must(scene, kinds(instr).1);
        let th = scene.object(food).pose.theta;
        Some(pick_to(scene, food, ZONE, th))
    }

    fn human_primitive(&self, scene: &Scene, instr: usize, rng: &mut SimRng) -> Option<Primitive> {
        if self.in_distribution(scene, instr) {
            return None;
        }
        let own = (
            PLATE_ID[instr].0 + rng.sym(0.015),
            PLATE_ID[instr].1 + rng.sym(0.015),
        );
        let away = (
            PLATE_ID[1 - instr].0 + rng.sym(0.03),
            PLATE_ID[1 - instr].1 + rng.sym(0.03),
        );
        self.rearrange(scene, instr, own, away)
    }
}

impl Serve {
    /// Unstack the other plate (to `away`), or bring the requested plate back (to `own`).
    fn rearrange(
        &self,
        scene: &Scene,
        instr: usize,
        own: (f32, f32),
        away: (f32, f32),
    ) -> Option<Primitive> {
        let plate = must(scene, kinds(instr).0);
        let other = must(scene, kinds(1 - instr).0);
        if scene.object(other).parent.is_some() || scene.is_closed(plate) {
            return drag_to(scene, other, away);
        }
        if dist(xy(&scene.object(plate).pose), PLATE_ID[instr]) > PLATE_TOL {
            return drag_to(scene, plate, own);
        }
        None
    }
}
