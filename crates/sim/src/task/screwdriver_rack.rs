//! Task 3, rotate-and-place: put the screwdriver in the rack, parallel to the other tools.
//! Out of distribution it lies at a large angle; a human rotates it first.

use super::*;
use crate::geometry::{heading_error, wrap_angle};
use crate::scene::Relation;

pub struct ScrewdriverRack;

pub const RACK_POSE: Pose = Pose::new(0.0, 0.19, 0.0);
/// The free slot, in the rack frame; the two tools lie at y = ±0.04.
pub const SLOT_LOCAL: (f32, f32) = (0.0, 0.0);
pub const TOOL_SLOTS: [f32; 2] = [0.04, -0.04];
const DRIVER_ID: (f32, f32) = (0.02, -0.12);
const POS_TOL: f32 = 0.05;
const ANGLE_TOL: f32 = 0.3;
/// Success: within this of the slot line, along it, and of parallel.
const SLOT_TOL_Y: f32 = 0.015;
const SLOT_TOL_X: f32 = 0.05;
const SLOT_TOL_ANGLE: f32 = 12.0 * std::f32::consts::PI / 180.0;

impl Task for ScrewdriverRack {
    fn id(&self) -> TaskId {
        TaskId::ScrewdriverRack
    }
    fn description(&self) -> &'static str {
        "rotate-and-place: put the screwdriver in the rack, parallel to the tools; OOD: it lies at a large angle"
    }
    fn variants(&self) -> &'static [&'static str] {
        &["rotated"]
    }
    fn instructions(&self) -> &'static [&'static str] {
        &["put the screwdriver in the rack"]
    }
    fn time_limit(&self) -> f32 {
        30.0
    }

    fn populate(&self, scene: &mut Scene, start: &Start, _: usize, rng: &mut SimRng) -> Result<()> {
        scene.add(ObjectKind::Rack, RACK_POSE);
        let mut pose = around(rng, DRIVER_ID, (0.03, 0.03), 0.0, 0.2);
        if start.is_ood() {
            let mag = rng.range(0.9, 2.2);
            pose.theta = if rng.chance(0.5) { mag } else { -mag };
        }
        scene.add(ObjectKind::Screwdriver, pose);
        Ok(())
    }

    fn success(&self, scene: &Scene, _: usize) -> bool {
        let rack = must(scene, ObjectKind::Rack);
        let d = scene.object(must(scene, ObjectKind::Screwdriver));
        if scene.held().is_some() || d.parent != Some((rack, Relation::Inside)) {
            return false;
        }
        let local = scene.object(rack).pose.relative(&d.pose);
        (local.y - SLOT_LOCAL.1).abs() <= SLOT_TOL_Y
            && (local.x - SLOT_LOCAL.0).abs() <= SLOT_TOL_X
            && heading_error(local.theta, 0.0, 2) <= SLOT_TOL_ANGLE
    }

    fn in_distribution(&self, scene: &Scene, _: usize) -> bool {
        let d = scene.object(must(scene, ObjectKind::Screwdriver));
        scene.held().is_none()
            && d.parent.is_none()
            && heading_error(d.pose.theta, 0.0, 1) <= ANGLE_TOL
            && dist(xy(&d.pose), DRIVER_ID) <= POS_TOL
    }

    fn expert_primitive(&self, scene: &Scene, i: usize) -> Option<Primitive> {
        if self.success(scene, i) {
            return None;
        }
        let d = scene.object(must(scene, ObjectKind::Screwdriver));
        if d.parent.is_none() && heading_error(d.pose.theta, 0.0, 1) > ANGLE_TOL {
            return Some(Primitive::Rotate {
                at: [d.pose.x, d.pose.y],
                delta: wrap_angle(-d.pose.theta),
            });
        }
        let slot = RACK_POSE.transform_point(SLOT_LOCAL.0, SLOT_LOCAL.1);
        Some(pick_to(scene, d.id, slot, RACK_POSE.theta))
    }

    fn human_primitive(&self, scene: &Scene, i: usize, rng: &mut SimRng) -> Option<Primitive> {
        if self.in_distribution(scene, i) {
            return None;
        }
        let d = scene.object(must(scene, ObjectKind::Screwdriver));
        if d.parent.is_none() && heading_error(d.pose.theta, 0.0, 1) <= ANGLE_TOL {
            // Straight but off its spot: turning it about an off-centre grip carried it up to
            // 3.6 cm. People slide it back; turning it again (what they did before) changes
            // nothing, and such videos ended, after two or three futile nudges, out of
            // distribution.
            let to = (DRIVER_ID.0 + rng.sym(0.015), DRIVER_ID.1 + rng.sym(0.015));
            return drag_to(scene, d.id, to);
        }
        // People grab it a little off-centre and leave it roughly, not exactly, straight.
        let (x, y) = d.pose.transform_point(rng.sym(0.02), 0.0);
        Some(Primitive::Rotate {
            at: [x, y],
            delta: wrap_angle(-d.pose.theta + rng.sym(0.1)),
        })
    }
}
