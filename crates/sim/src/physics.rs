//! Thin wrapper over rapier2d: one world per scene, bodies for the objects that stand on the
//! table, fixed walls around it and a kinematic pusher for the lowered, empty gripper.
//!
//! Objects that are held, or that rest inside/on/under another object, have their rapier body
//! disabled: they move with their parent and do not collide (they are above the table plane).

use crate::geometry::{Pose, Rect, Shape};
use rapier2d::prelude::*;

/// Collision groups: objects on the table, walls, the pusher, and "ghosts" (objects that were
/// just set down overlapping another one: they collide only with walls until they separate, so
/// that overlap never turns into an explosive separation impulse).
pub const GROUP_OBJECT: Group = Group::GROUP_1;
pub const GROUP_WALL: Group = Group::GROUP_2;
pub const GROUP_PUSHER: Group = Group::GROUP_3;
pub const GROUP_GHOST: Group = Group::GROUP_4;

pub fn object_groups() -> InteractionGroups {
    InteractionGroups::new(
        GROUP_OBJECT,
        GROUP_OBJECT | GROUP_WALL | GROUP_PUSHER,
        InteractionTestMode::And,
    )
}
pub fn ghost_groups() -> InteractionGroups {
    InteractionGroups::new(GROUP_GHOST, GROUP_WALL, InteractionTestMode::And)
}
fn wall_groups() -> InteractionGroups {
    InteractionGroups::new(
        GROUP_WALL,
        GROUP_OBJECT | GROUP_GHOST,
        InteractionTestMode::And,
    )
}
fn pusher_groups() -> InteractionGroups {
    InteractionGroups::new(GROUP_PUSHER, GROUP_OBJECT, InteractionTestMode::And)
}

/// Table friction, modelled as viscous damping of the planar motion (top-down view, no gravity).
pub const LINEAR_DAMPING: f32 = 10.0;
pub const ANGULAR_DAMPING: f32 = 10.0;
/// Largest acceleration a drag or the pusher may impose (m/s²).
pub const DRIVE_ACCEL: f32 = 15.0;
/// Radius of the lowered gripper's contact disc.
pub const PUSHER_RADIUS: f32 = 0.012;
/// Areal density of the pusher: ~9 kg, an order of magnitude heavier than any object.
const PUSHER_DENSITY: f32 = 20_000.0;

/// The rapier state of one scene. Cloning it gives an exact copy (used for snapshots); the
/// pipeline holds only scratch buffers and is created fresh.
pub struct Physics {
    pub params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    pub islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    pub bodies: RigidBodySet,
    pub colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    pub pusher: RigidBodyHandle,
    pub pusher_collider: ColliderHandle,
}

impl Clone for Physics {
    fn clone(&self) -> Self {
        Self {
            params: self.params,
            pipeline: PhysicsPipeline::new(),
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            soft_bodies: self.soft_bodies.clone(),
            ccd: self.ccd.clone(),
            pusher: self.pusher,
            pusher_collider: self.pusher_collider,
        }
    }
}

fn to_pose(p: &Pose) -> rapier2d::math::Pose {
    rapier2d::math::Pose::new(Vector::new(p.x, p.y), p.theta)
}

impl Physics {
    /// A world with walls around `table` and a disabled pusher; `dt` is the physics step.
    pub fn new(table: Rect, dt: f32) -> Self {
        let params = IntegrationParameters {
            dt,
            // Objects are centimetres across: tell rapier the length scale so its tolerances fit.
            length_unit: 0.05,
            ..IntegrationParameters::default()
        };
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let walls = bodies.insert(RigidBodyBuilder::fixed());
        let t = 0.1; // wall half-thickness: thick walls cannot be tunnelled through
        let (cx, cy) = table.center();
        let hw = table.width() / 2.0;
        let hh = table.height() / 2.0;
        for (x, y, hx, hy) in [
            (cx, table.y_max + t, hw + 2.0 * t, t),
            (cx, table.y_min - t, hw + 2.0 * t, t),
            (table.x_max + t, cy, t, hh + 2.0 * t),
            (table.x_min - t, cy, t, hh + 2.0 * t),
        ] {
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(hx, hy)
                    .translation(Vector::new(x, y))
                    .collision_groups(wall_groups())
                    .friction(0.3),
                walls,
                &mut bodies,
            );
        }
        // The pusher is a heavy dynamic disc driven by velocity, not a kinematic body: pressed
        // against an object that is against a wall it stops (and slips) instead of squeezing
        // the object through the wall with infinite force.
        let pusher = bodies.insert(
            RigidBodyBuilder::dynamic()
                .enabled(false)
                .lock_rotations()
                .can_sleep(false),
        );
        let pusher_collider = colliders.insert_with_parent(
            ColliderBuilder::ball(PUSHER_RADIUS)
                .density(PUSHER_DENSITY)
                .collision_groups(pusher_groups())
                .friction(0.5),
            pusher,
            &mut bodies,
        );
        Self {
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::default(),
            narrow_phase: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            pusher,
            pusher_collider,
        }
    }

    /// Add a body for an object footprint; `fixed` objects never move.
    pub fn add_body(
        &mut self,
        shape: &Shape,
        pose: &Pose,
        density: f32,
        fixed: bool,
    ) -> (RigidBodyHandle, ColliderHandle) {
        let builder = if fixed {
            RigidBodyBuilder::fixed()
        } else {
            RigidBodyBuilder::dynamic()
                .linear_damping(LINEAR_DAMPING)
                .angular_damping(ANGULAR_DAMPING)
        };
        let body = self.bodies.insert(builder.pose(to_pose(pose)));
        let cb = match *shape {
            Shape::Disc { r } => ColliderBuilder::ball(r),
            Shape::Rect { hx, hy } => ColliderBuilder::cuboid(hx, hy),
            Shape::Capsule { half_len, r } => ColliderBuilder::capsule_x(half_len, r),
        };
        let collider = self.colliders.insert_with_parent(
            cb.density(density)
                .friction(0.4)
                .restitution(0.0)
                .collision_groups(object_groups()),
            body,
            &mut self.bodies,
        );
        (body, collider)
    }

    pub fn pose_of(&self, body: RigidBodyHandle) -> Pose {
        let rb = &self.bodies[body];
        let t = rb.translation();
        Pose::new(t.x, t.y, rb.rotation().angle())
    }

    /// Teleport a body (used when an object is put down) and stop it.
    pub fn place(&mut self, body: RigidBodyHandle, pose: &Pose) {
        let rb = &mut self.bodies[body];
        rb.set_position(to_pose(pose), true);
        rb.set_linvel(Vector::ZERO, true);
        rb.set_angvel(0.0, true);
    }

    pub fn set_enabled(&mut self, body: RigidBodyHandle, enabled: bool) {
        self.bodies[body].set_enabled(enabled);
    }

    pub fn set_ghost(&mut self, collider: ColliderHandle, ghost: bool) {
        self.colliders[collider].set_collision_groups(if ghost {
            ghost_groups()
        } else {
            object_groups()
        });
    }

    /// Drive a dynamic body toward `target` with a velocity command (used for dragging), so
    /// that walls and other objects still stop it.
    pub fn drive_toward(&mut self, body: RigidBodyHandle, target: &Pose, gain: f32, vmax: f32) {
        let dt = self.params.dt;
        let rb = &mut self.bodies[body];
        // A body enabled again after the physics stepped while it was disabled (an object in
        // a container that was moved, then set down by a press) has no mass until the next
        // step re-enables its collider, and the impulse divided by that mass made its
        // velocity NaN, after which the engine left the body out for good: pressed out of
        // a plate the robot had just dragged, a burger never moved again. It waits one
        // substep for its mass instead.
        if rb.mass() <= 0.0 {
            return;
        }
        let t = rb.translation();
        let mut v = Vector::new(target.x - t.x, target.y - t.y) * (gain / dt);
        let n = v.length();
        if n > vmax {
            v *= vmax / n;
        }
        // Force-limited: the drive may accelerate the body by at most DRIVE_ACCEL, so a body
        // jammed against a wall (or jamming another one) stalls and slips instead of
        // squeezing through with unbounded force.
        let mut impulse = (v - rb.linvel()) * rb.mass();
        let limit = rb.mass() * DRIVE_ACCEL * dt;
        if impulse.length() > limit {
            impulse *= limit / impulse.length();
        }
        let v = rb.linvel() + impulse / rb.mass();
        let dth = crate::geometry::wrap_angle(target.theta - rb.rotation().angle());
        let w = (dth * gain / dt).clamp(-8.0, 8.0);
        rb.set_linvel(v, true);
        rb.set_angvel(w, true);
    }

    /// Lower the pusher at (x, y) or lift it.
    pub fn set_pusher(&mut self, x: f32, y: f32, enabled: bool) {
        let rb = &mut self.bodies[self.pusher];
        if rb.is_enabled() != enabled {
            rb.set_enabled(enabled);
            rb.set_position(rapier2d::math::Pose::new(Vector::new(x, y), 0.0), true);
            rb.set_linvel(Vector::ZERO, true);
        }
    }

    /// Drive the lowered pusher toward (x, y); returns its current position.
    pub fn drive_pusher(&mut self, x: f32, y: f32) -> (f32, f32) {
        let pusher = self.pusher;
        self.drive_toward(
            pusher,
            &Pose::new(x, y, 0.0),
            0.8,
            2.0 * crate::scene::MAX_OBJECT_SPEED,
        );
        let t = self.bodies[pusher].translation();
        (t.x, t.y)
    }

    /// Whether any dynamic body is awake (if none is and nothing drives them, a step is a no-op).
    pub fn any_awake(&self) -> bool {
        self.islands.active_bodies().next().is_some()
    }

    /// Cap body speeds so that no impulse can fling an object through a wall.
    pub fn clamp_speeds(&mut self, handles: impl Iterator<Item = RigidBodyHandle>, vmax: f32) {
        for h in handles {
            let rb = &mut self.bodies[h];
            if !rb.is_enabled() || !rb.is_dynamic() {
                continue;
            }
            let v = rb.linvel();
            let n = v.length();
            if n > vmax {
                rb.set_linvel(v * (vmax / n), false);
            }
        }
    }

    pub fn step(&mut self) {
        self.pipeline.step(
            Vector::ZERO,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    /// Whether two colliders' shapes overlap when placed at the given poses.
    pub fn overlap_at(&self, a: ColliderHandle, pa: &Pose, b: ColliderHandle, pb: &Pose) -> bool {
        rapier2d::parry::query::intersection_test(
            &to_pose(pa),
            self.colliders[a].shape(),
            &to_pose(pb),
            self.colliders[b].shape(),
        )
        .map(|r| r.intersecting)
        .unwrap_or(true)
    }
}
