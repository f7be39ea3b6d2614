//! A scene: the table, its objects, the manipulator (robot gripper or human hand) and the
//! physics world, advanced by low-level actions at 10 Hz (ten 100 Hz physics steps each).
//!
//! The rules that a planar physics engine cannot express are logical and live here:
//! - *relations*: an object can rest **inside** a container (carrot in bowl, food on plate,
//!   block in box, screwdriver in rack), lie **on** one (lid on box, plate stacked on a plate) or
//!   be **under** a cover (block under cup). Such an object moves with its parent and does not
//!   collide; objects under a cover, and inside a container that has something on it, are hidden:
//!   not drawn and not graspable.
//! - *grasp*: closing the gripper grasps the topmost visible object under it if it is graspable,
//!   within reach and (for rod-like objects) the gripper is aligned with it. A held object is
//!   lifted out of table collisions and carries what is inside/on it; what it covered stays.
//! - *press*: lowering the closed gripper onto an object drags it by friction (and twists it
//!   when the gripper turns); lowering it onto bare table makes it a pusher that collides.
//! - *release*: a lid released over a box closes it, a cup released over a small object covers
//!   it, anything released over a container lands inside it, otherwise it lands on the table.

use crate::error::{Result, SimError};
use crate::geometry::{heading_error, wrap_angle, Pose, Rect};
use crate::object::{ObjectId, ObjectKind, ObjectSpec};
use crate::physics::{Physics, PUSHER_RADIUS};
use rapier2d::prelude::{ColliderHandle, RigidBodyHandle};
use serde::{Deserialize, Serialize};

/// Physics rate.
pub const PHYSICS_HZ: u32 = 100;
/// Control (action) rate.
pub const CONTROL_HZ: u32 = 10;
/// Physics steps per control step.
pub const SUBSTEPS: u32 = PHYSICS_HZ / CONTROL_HZ;
/// The table top, in metres, origin at its centre, x to the right, y away from the robot.
pub const TABLE: Rect = Rect::new(-0.3, -0.3, 0.3, 0.3);
/// Where the manipulator may go: the table less a small margin.
pub const WORKSPACE: Rect = Rect::new(-0.29, -0.29, 0.29, 0.29);
/// Robot base position (just off the near edge) and its reach.
pub const ROBOT_BASE: (f32, f32) = (0.0, -0.36);
pub const REACH: f32 = 0.75;
/// How far outside an object's footprint a grasp still catches it.
pub const GRASP_MARGIN: f32 = 0.01;
/// Largest gripper/object heading misalignment for grasping rod-like objects.
pub const GRASP_ALIGN_TOL: f32 = 25.0 * std::f32::consts::PI / 180.0;
/// A dragged object that lags its grab point by more than this slips out of the drag.
pub const DRAG_SLIP: f32 = 0.03;
/// How high above the table a held object is carried (metres). Stacking is logical, so this
/// is the one height the simulator gives a lifted object; the camera model draws a carried
/// object at it (nearer the lens, so larger and further from the image's centre), which is
/// what shows a lift in a top-down image.
pub const LIFT_HEIGHT: f32 = 0.1;
/// Speed cap for objects, so that no contact impulse can fling one through a wall.
pub const MAX_OBJECT_SPEED: f32 = 1.0;

/// How an object rests on its parent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Relation {
    Inside,
    On,
    Under,
}

/// One object in a scene.
#[derive(Debug, Clone)]
pub struct Object {
    pub id: ObjectId,
    pub kind: ObjectKind,
    pub spec: ObjectSpec,
    /// World pose (metres, radians).
    pub pose: Pose,
    /// Parent and relation, if the object rests inside/on/under another one.
    pub parent: Option<(ObjectId, Relation)>,
    /// Pose in the parent's frame (meaningful when `parent` is set).
    local: Pose,
    body: Option<(RigidBodyHandle, ColliderHandle)>,
    /// Collides with walls only, until it no longer overlaps anything.
    pub ghost: bool,
    /// When it last came down onto the table from on or in another object, or out of the
    /// hand (the scene's count of such moves; 0: never). Among free objects of one layer the
    /// later is drawn on top: a plate slid off the plate it was stacked on stays above it
    /// while it slides, instead of slipping under it because it was added first.
    raised: u64,
}

/// Who is acting: drawn differently, moves the same way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Embodiment {
    Robot,
    Human,
}

/// Gripper command of a low-level action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Grip {
    /// Open and raised: moves over objects freely.
    Open,
    /// Closed: grasps what is under it on the transition from open.
    Close,
    /// Closed and lowered onto the table: drags what it presses on, or pushes.
    Press,
}

/// A low-level action: absolute target pose of the manipulator and the gripper command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Action {
    pub x: f32,
    pub y: f32,
    pub theta: f32,
    pub grip: Grip,
}

impl Action {
    /// Length of the vector form `[x, y, theta, close, press]`.
    pub const DIM: usize = 5;

    pub fn new(x: f32, y: f32, theta: f32, grip: Grip) -> Self {
        Self { x, y, theta, grip }
    }

    /// Vector form used by learned policies: `close`/`press` are 1.0 or 0.0.
    pub fn to_vec(&self) -> [f32; 5] {
        let (c, p) = match self.grip {
            Grip::Open => (0.0, 0.0),
            Grip::Close => (1.0, 0.0),
            Grip::Press => (0.0, 1.0),
        };
        [self.x, self.y, self.theta, c, p]
    }

    /// Parse the vector form; `close ≥ 0.5` wins over `press ≥ 0.5`. Rejects non-finite values.
    pub fn from_slice(v: &[f32]) -> Result<Self> {
        if v.len() != Self::DIM {
            return Err(SimError::ActionLength {
                got: v.len(),
                expected: Self::DIM,
            });
        }
        let a = Action {
            x: v[0],
            y: v[1],
            theta: v[2],
            grip: if v[3] >= 0.5 {
                Grip::Close
            } else if v[4] >= 0.5 {
                Grip::Press
            } else {
                Grip::Open
            },
        };
        for (i, name) in ["close", "press"].iter().enumerate() {
            if !v[3 + i].is_finite() {
                return Err(SimError::NonFiniteAction {
                    field: name,
                    value: v[3 + i],
                });
            }
        }
        a.validate()?;
        Ok(a)
    }

    pub fn validate(&self) -> Result<()> {
        for (field, value) in [("x", self.x), ("y", self.y), ("theta", self.theta)] {
            if !value.is_finite() {
                return Err(SimError::NonFiniteAction { field, value });
            }
        }
        Ok(())
    }
}

/// What the manipulator is doing with its gripper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Hold {
    /// Open, raised.
    Free,
    /// Closed on nothing (a grasp that missed).
    ClosedEmpty,
    /// Closed, holding `obj` lifted at `offset` in the gripper frame; `raised` while the hand
    /// carries it (it moved in the last step): the object is up at [`LIFT_HEIGHT`], which
    /// the camera shows, while the hand travels, and down at the table while the fingers
    /// close on it and when the hand has come to rest to set it down.
    Holding {
        obj: ObjectId,
        offset: Pose,
        raised: bool,
    },
    /// Lowered onto `obj`, dragging it with the grab point at `offset` in the gripper frame.
    Dragging { obj: ObjectId, offset: Pose },
    /// Lowered onto bare table: the gripper is a pusher disc.
    Pushing,
    /// Lowered, but the drag slipped: touches nothing until it is lifted.
    PressIdle,
}

/// The robot gripper or the human hand.
#[derive(Debug, Clone)]
pub struct Manipulator {
    pub embodiment: Embodiment,
    pub pose: Pose,
    pub target: Pose,
    pub hold: Hold,
    /// Metres per second.
    pub max_speed: f32,
    /// Radians per second.
    pub max_turn: f32,
}

impl Manipulator {
    pub fn new(embodiment: Embodiment) -> Self {
        let (pose, max_speed) = match embodiment {
            Embodiment::Robot => (Pose::new(0.0, -0.25, 0.0), 0.5),
            Embodiment::Human => (Pose::new(0.0, 0.27, 0.0), 0.6),
        };
        Self {
            embodiment,
            pose,
            target: pose,
            hold: Hold::Free,
            max_speed,
            max_turn: 3.0,
        }
    }

    /// The command the current hold state corresponds to.
    pub fn grip(&self) -> Grip {
        match self.hold {
            Hold::Free => Grip::Open,
            Hold::ClosedEmpty | Hold::Holding { .. } => Grip::Close,
            Hold::Dragging { .. } | Hold::Pushing | Hold::PressIdle => Grip::Press,
        }
    }

    pub fn held(&self) -> Option<ObjectId> {
        match self.hold {
            Hold::Holding { obj, .. } => Some(obj),
            _ => None,
        }
    }
}

/// Counters of the safety net, for the soak test: each is a physics failure if non-zero.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SafetyStats {
    /// Objects found outside the table (through a wall) and put back.
    pub escapes: u64,
    /// Non-finite poses found and reset.
    pub non_finite: u64,
}

/// A saved scene (see [`Scene::snapshot`]).
#[derive(Clone)]
pub struct SceneSnapshot(Scene);

/// A whole scene. `Clone` is an exact snapshot: a restored clone continues bit for bit as the
/// original would.
#[derive(Clone)]
pub struct Scene {
    objects: Vec<Object>,
    hand: Manipulator,
    physics: Physics,
    steps: u64,
    safety: SafetyStats,
    /// How many times an object came down onto the table from above ([`Object`]'s `raised`).
    raises: u64,
}

impl Scene {
    /// An empty table with a manipulator of the given embodiment.
    pub fn new(embodiment: Embodiment) -> Self {
        Self {
            objects: Vec::new(),
            hand: Manipulator::new(embodiment),
            physics: Physics::new(TABLE, 1.0 / PHYSICS_HZ as f32),
            steps: 0,
            safety: SafetyStats::default(),
            raises: 0,
        }
    }

    /// Add an object standing on the table at `pose`.
    pub fn add(&mut self, kind: ObjectKind, pose: Pose) -> ObjectId {
        let spec = kind.spec();
        let id = self.objects.len();
        let body = spec.physical.then(|| {
            self.physics
                .add_body(&spec.shape, &pose, spec.density, spec.fixed)
        });
        self.objects.push(Object {
            id,
            kind,
            spec,
            pose,
            parent: None,
            local: Pose::default(),
            body,
            ghost: false,
            raised: 0,
        });
        id
    }

    /// Put `child` inside/on/under `parent`, keeping its world pose (used to build scenes).
    pub fn attach(&mut self, child: ObjectId, parent: ObjectId, relation: Relation) -> Result<()> {
        if child >= self.objects.len() || parent >= self.objects.len() || child == parent {
            return Err(SimError::NoSuchObject(child.max(parent)));
        }
        let ppose = self.objects[parent].pose;
        let o = &mut self.objects[child];
        o.local = ppose.relative(&o.pose);
        o.parent = Some((parent, relation));
        o.ghost = false;
        if let Some((b, c)) = o.body {
            self.physics.set_enabled(b, false);
            self.physics.set_ghost(c, false);
        }
        Ok(())
    }

    /// Move an object (and what rests on it) instantly; scene set-up only.
    pub fn teleport(&mut self, id: ObjectId, pose: Pose) {
        self.objects[id].pose = pose;
        if let Some((b, _)) = self.objects[id].body {
            self.physics.place(b, &pose);
        }
        self.update_subtree(id);
    }

    /// Switch the manipulator (a scene is acted on by a robot or by a human).
    pub fn set_embodiment(&mut self, embodiment: Embodiment) {
        self.hand.embodiment = embodiment;
        self.hand.max_speed = Manipulator::new(embodiment).max_speed;
    }

    /// Move the manipulator instantly (scene set-up only; it must be open).
    pub fn set_hand_pose(&mut self, pose: Pose) {
        self.hand.pose = pose;
        self.hand.target = pose;
    }

    pub fn objects(&self) -> &[Object] {
        &self.objects
    }
    pub fn object(&self, id: ObjectId) -> &Object {
        &self.objects[id]
    }
    pub fn hand(&self) -> &Manipulator {
        &self.hand
    }
    pub fn held(&self) -> Option<ObjectId> {
        self.hand.held()
    }
    /// Control steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Simulated seconds elapsed.
    pub fn time(&self) -> f32 {
        self.steps as f32 / CONTROL_HZ as f32
    }
    pub fn safety(&self) -> &SafetyStats {
        &self.safety
    }

    /// First object of `kind`, if any.
    pub fn find(&self, kind: ObjectKind) -> Option<ObjectId> {
        self.objects.iter().position(|o| o.kind == kind)
    }

    /// Objects whose parent is `id`, with their relation.
    pub fn children(&self, id: ObjectId) -> impl Iterator<Item = (ObjectId, Relation)> + '_ {
        self.objects
            .iter()
            .filter_map(move |o| o.parent.and_then(|(p, r)| (p == id).then_some((o.id, r))))
    }

    /// Whether `id` is held or rests (directly or not) on what is held: out of the table's
    /// physics, moving with the hand.
    pub fn is_carried(&self, id: ObjectId) -> bool {
        self.held()
            .is_some_and(|h| h == id || self.is_descendant(id, h))
    }

    /// Whether `id` is carried and up at [`LIFT_HEIGHT`]: the hand carrying it moved in the
    /// last step (see [`Hold::Holding`]).
    pub fn is_raised(&self, id: ObjectId) -> bool {
        self.hand_raised() && self.is_carried(id)
    }

    /// Whether the hand holds something up at [`LIFT_HEIGHT`].
    pub fn hand_raised(&self) -> bool {
        matches!(self.hand.hold, Hold::Holding { raised: true, .. })
    }

    /// How high object `id` is above the table: [`LIFT_HEIGHT`] while it is carried up there
    /// ([`Scene::is_raised`]), else 0 (stacking is logical).
    pub fn object_height(&self, id: ObjectId) -> f32 {
        if self.is_raised(id) {
            LIFT_HEIGHT
        } else {
            0.0
        }
    }

    /// How high the hand is above the table: [`LIFT_HEIGHT`] while it carries something up
    /// there ([`Scene::hand_raised`]), else 0.
    pub fn hand_height(&self) -> f32 {
        if self.hand_raised() {
            LIFT_HEIGHT
        } else {
            0.0
        }
    }

    /// Whether `id` rests (directly or not) inside/on/under `ancestor`.
    pub fn is_descendant(&self, mut id: ObjectId, ancestor: ObjectId) -> bool {
        while let Some((p, _)) = self.objects[id].parent {
            if p == ancestor {
                return true;
            }
            id = p;
        }
        false
    }

    /// The object at the bottom of `id`'s stack.
    pub fn root_of(&self, mut id: ObjectId) -> ObjectId {
        while let Some((p, _)) = self.objects[id].parent {
            id = p;
        }
        id
    }

    /// Whether a container has a lid (or another object) on it.
    pub fn is_closed(&self, id: ObjectId) -> bool {
        self.children(id).any(|(_, r)| r == Relation::On)
    }

    /// Hidden: under a cover, or inside a closed container (or inside something hidden).
    pub fn is_hidden(&self, id: ObjectId) -> bool {
        match self.objects[id].parent {
            None => false,
            Some((_, Relation::Under)) => true,
            Some((p, Relation::Inside)) => self.is_closed(p) || self.is_hidden(p),
            Some((p, Relation::On)) => self.is_hidden(p),
        }
    }

    /// Objects in drawing order, bottom first. Hidden objects are included (renderers skip
    /// them); the held object and what it carries come last, as they are lifted.
    pub fn draw_order(&self) -> Vec<ObjectId> {
        let mut out = Vec::with_capacity(self.objects.len());
        let held = self.held();
        let mut roots: Vec<&Object> = self
            .objects
            .iter()
            .filter(|o| o.parent.is_none() && Some(o.id) != held)
            .collect();
        roots.sort_by_key(|o| (o.spec.layer, o.raised, o.id));
        for r in roots {
            self.push_subtree(r.id, &mut out);
        }
        if let Some(h) = held {
            self.push_subtree(h, &mut out);
        }
        out
    }

    fn push_subtree(&self, id: ObjectId, out: &mut Vec<ObjectId>) {
        let mut kids: Vec<(ObjectId, Relation)> = self.children(id).collect();
        kids.sort_by_key(|&(c, r)| {
            let rank = match r {
                Relation::Under => 0,
                Relation::Inside => 2,
                Relation::On => 3,
            };
            (rank, self.objects[c].spec.layer, c)
        });
        for &(c, _) in kids.iter().filter(|(_, r)| *r == Relation::Under) {
            self.push_subtree(c, out);
        }
        out.push(id);
        for &(c, _) in kids.iter().filter(|(_, r)| *r != Relation::Under) {
            self.push_subtree(c, out);
        }
    }

    /// Whether the world point lies on object `id` (footprint grown by `margin`).
    pub fn contains(&self, id: ObjectId, x: f32, y: f32, margin: f32) -> bool {
        let o = &self.objects[id];
        let (lx, ly) = o.pose.inverse_transform_point(x, y);
        o.spec.shape.contains_local(lx, ly, margin)
    }

    /// The topmost visible, physical object at a world point (footprint grown by `margin`),
    /// skipping the held object and what it carries.
    pub fn topmost_at(&self, x: f32, y: f32, margin: f32) -> Option<ObjectId> {
        self.topmost_excluding(x, y, margin, self.held())
    }

    /// [`Scene::topmost_at`], skipping `exclude` and what rests on it.
    fn topmost_excluding(
        &self,
        x: f32,
        y: f32,
        margin: f32,
        exclude: Option<ObjectId>,
    ) -> Option<ObjectId> {
        self.draw_order().into_iter().rev().find(|&id| {
            let o = &self.objects[id];
            o.spec.physical
                && !self.is_hidden(id)
                && exclude.is_none_or(|h| id != h && !self.is_descendant(id, h))
                && self.contains(id, x, y, margin)
        })
    }

    /// Whether the robot could grasp `id` from the gripper pose `at`.
    pub fn can_grasp(&self, id: ObjectId, at: &Pose) -> bool {
        let o = &self.objects[id];
        let reach = ((at.x - ROBOT_BASE.0).powi(2) + (at.y - ROBOT_BASE.1).powi(2)).sqrt();
        o.spec.graspable
            && !self.is_hidden(id)
            && reach <= REACH
            && (o.spec.symmetry != 2 || heading_error(at.theta, o.pose.theta, 2) <= GRASP_ALIGN_TOL)
    }

    /// Advance one control step (0.1 s): move toward the action's target pose at the
    /// manipulator's speed limits and apply its gripper command.
    pub fn step(&mut self, action: &Action) -> Result<()> {
        action.validate()?;
        let (tx, ty) = WORKSPACE.clamp(action.x, action.y);
        self.hand.target = Pose::new(tx, ty, wrap_angle(action.theta));
        self.apply_grip(action.grip);
        let before = self.hand.pose;
        let dt = 1.0 / PHYSICS_HZ as f32;
        for _ in 0..SUBSTEPS {
            self.move_hand(dt);
            let driving = match self.hand.hold {
                Hold::Dragging { obj, offset } => {
                    let goal = self.hand.pose.compose(&offset);
                    if let Some((b, _)) = self.objects[obj].body {
                        self.physics.drive_toward(b, &goal, 0.8, MAX_OBJECT_SPEED);
                    }
                    true
                }
                Hold::Pushing => {
                    let (px, py) = self
                        .physics
                        .drive_pusher(self.hand.pose.x, self.hand.pose.y);
                    // Blocked (an object jammed against a wall): the gripper slips off.
                    if self.hand.pose.distance_to(px, py) > DRAG_SLIP {
                        self.physics.set_pusher(px, py, false);
                        self.hand.hold = Hold::PressIdle;
                    }
                    true
                }
                _ => false,
            };
            // A step with every body asleep and nothing driving them changes nothing: skip it.
            if driving || self.physics.any_awake() {
                self.physics.step();
                let handles = self.objects.iter().filter_map(|o| o.body.map(|(b, _)| b));
                self.physics.clamp_speeds(handles, MAX_OBJECT_SPEED);
                self.sync_roots();
            }
            self.update_carried();
            if let Hold::Dragging { obj, offset } = self.hand.hold {
                let goal = self.hand.pose.compose(&offset);
                if self.objects[obj].pose.distance_to(goal.x, goal.y) > DRAG_SLIP {
                    self.hand.hold = Hold::PressIdle;
                }
            }
        }
        self.clear_ghosts();
        self.safety_net();
        // A held object is up while the hand carries it, down while the hand rests.
        if let Hold::Holding { raised, .. } = &mut self.hand.hold {
            let p = self.hand.pose;
            *raised = p.distance_to(before.x, before.y) > 1e-5
                || wrap_angle(p.theta - before.theta).abs() > 1e-5;
        }
        self.steps += 1;
        Ok(())
    }

    fn move_hand(&mut self, dt: f32) {
        let h = &mut self.hand;
        let dx = h.target.x - h.pose.x;
        let dy = h.target.y - h.pose.y;
        let d = (dx * dx + dy * dy).sqrt();
        let max = h.max_speed * dt;
        let k = if d > max { max / d } else { 1.0 };
        h.pose.x += dx * k;
        h.pose.y += dy * k;
        let dth = wrap_angle(h.target.theta - h.pose.theta);
        let mt = h.max_turn * dt;
        h.pose.theta = wrap_angle(h.pose.theta + dth.clamp(-mt, mt));
        // A held object is carried above the table, never beyond its edge: the hand stops.
        if let Hold::Holding { offset, .. } = h.hold {
            let c = h.pose.compose(&offset);
            let (cx, cy) = TABLE.inset(0.01).clamp(c.x, c.y);
            h.pose.x += cx - c.x;
            h.pose.y += cy - c.y;
        }
    }

    fn apply_grip(&mut self, grip: Grip) {
        let current = self.hand.grip();
        if current == grip {
            return;
        }
        // Leave the current mode.
        match self.hand.hold {
            Hold::Holding { obj, .. } => self.release(obj),
            Hold::Pushing => {
                let (x, y) = (self.hand.pose.x, self.hand.pose.y);
                self.physics.set_pusher(x, y, false);
            }
            _ => {}
        }
        self.hand.hold = Hold::Free;
        // Enter the new one.
        let at = self.hand.pose;
        match grip {
            Grip::Open => {}
            Grip::Close => {
                self.hand.hold = match self.topmost_at(at.x, at.y, GRASP_MARGIN) {
                    Some(id) if self.can_grasp(id, &at) => {
                        self.pick_up(id);
                        Hold::Holding {
                            obj: id,
                            offset: at.relative(&self.objects[id].pose),
                            raised: false,
                        }
                    }
                    _ => Hold::ClosedEmpty,
                }
            }
            Grip::Press => {
                self.hand.hold = match self.topmost_at(at.x, at.y, 0.0) {
                    Some(id) if self.objects[id].spec.pressable && !self.objects[id].spec.fixed => {
                        if self.objects[id].parent.is_some() {
                            self.set_down(id);
                        }
                        Hold::Dragging {
                            obj: id,
                            offset: at.relative(&self.objects[id].pose),
                        }
                    }
                    _ => {
                        self.physics.set_pusher(at.x, at.y, true);
                        Hold::Pushing
                    }
                }
            }
        }
    }

    /// Lift `id` off its support: it leaves physics; what it covered stays behind.
    fn pick_up(&mut self, id: ObjectId) {
        let former_parent = self.objects[id].parent;
        let covered: Vec<ObjectId> = self
            .children(id)
            .filter(|&(_, r)| r == Relation::Under)
            .map(|(c, _)| c)
            .collect();
        for c in covered {
            match former_parent {
                Some((p, _)) => self.attach(c, p, Relation::Inside).expect("valid ids"),
                None => self.make_root(c),
            }
        }
        self.objects[id].parent = None;
        if let Some((b, _)) = self.objects[id].body {
            self.physics.set_enabled(b, false);
        }
    }

    /// Put the held object down at its current pose, following the landing rules.
    fn release(&mut self, id: ObjectId) {
        let r = self.objects[id].spec.shape.bounding_radius().min(0.1);
        let p = self.objects[id].pose;
        let (x, y) = TABLE.inset(r).clamp(p.x, p.y);
        self.objects[id].pose = Pose::new(x, y, p.theta);
        self.update_subtree(id);
        // The hand no longer holds it while we look for where it lands.
        self.hand.hold = Hold::Free;
        let spec = self.objects[id].spec;
        if spec.lid {
            if let Some(c) = self
                .topmost_excluding(x, y, 0.0, Some(id))
                .map(|t| self.container_of(t))
            {
                if let Some(c) = c.filter(|&c| {
                    self.objects[c].kind == ObjectKind::Box && !self.is_closed(c) && c != id
                }) {
                    self.attach(id, c, Relation::On).expect("valid ids");
                    return;
                }
            }
        }
        if spec.cover {
            let covered = self
                .objects
                .iter()
                .filter(|o| {
                    o.id != id
                        && o.spec.graspable
                        && !o.spec.cover
                        && !o.spec.lid
                        && !self.is_hidden(o.id)
                        && self.contains(id, o.pose.x, o.pose.y, 0.0)
                })
                .min_by(|a, b| {
                    let da = a.pose.distance_to(x, y);
                    let db = b.pose.distance_to(x, y);
                    da.total_cmp(&db)
                })
                .map(|o| (o.id, o.parent));
            if let Some((c, c_parent)) = covered {
                match c_parent {
                    Some((pp, _)) => self.attach(id, pp, Relation::Inside).expect("valid ids"),
                    None => self.set_down(id),
                }
                self.attach(c, id, Relation::Under).expect("valid ids");
                return;
            }
        }
        let landing = self
            .topmost_excluding(x, y, 0.0, Some(id))
            .and_then(|t| self.container_of(t));
        if let Some(c) =
            landing.filter(|&c| c != id && !self.is_closed(c) && self.fits_inside(id, c))
        {
            self.attach(id, c, Relation::Inside).expect("valid ids");
            return;
        }
        self.set_down(id);
    }

    /// `id` comes down onto the table from on or in another object, or out of the hand: a
    /// free object ([`Scene::make_root`]) drawn over the free objects of its layer that came
    /// down before it.
    fn set_down(&mut self, id: ObjectId) {
        self.make_root(id);
        self.raises += 1;
        self.objects[id].raised = self.raises;
    }

    /// Whether `id`'s whole footprint lies within `container`'s (2 mm slack): only then does it
    /// land inside; otherwise it lands on the table beside it.
    fn fits_inside(&self, id: ObjectId, container: ObjectId) -> bool {
        let o = &self.objects[id];
        o.spec.shape.outline_points().into_iter().all(|(lx, ly)| {
            let (wx, wy) = o.pose.transform_point(lx, ly);
            self.contains(container, wx, wy, 0.002)
        })
    }

    /// The container that receives an object released over `t`: `t` itself or the container
    /// `t` lies inside.
    fn container_of(&self, t: ObjectId) -> Option<ObjectId> {
        let o = &self.objects[t];
        if o.spec.container {
            return Some(t);
        }
        match o.parent {
            Some((p, Relation::Inside)) if self.objects[p].spec.container => Some(p),
            _ => None,
        }
    }

    /// Make `id` a free object on the table at its current pose (ghost if it overlaps one).
    fn make_root(&mut self, id: ObjectId) {
        self.objects[id].parent = None;
        let pose = self.objects[id].pose;
        if let Some((b, c)) = self.objects[id].body {
            self.physics.set_enabled(b, true);
            self.physics.place(b, &pose);
            let ghost = self.overlaps_any(id);
            self.objects[id].ghost = ghost;
            self.physics.set_ghost(c, ghost);
        }
    }

    /// Whether `id`'s collider overlaps another free object's at their current poses.
    fn overlaps_any(&self, id: ObjectId) -> bool {
        let Some((_, c)) = self.objects[id].body else {
            return false;
        };
        let held = self.held();
        self.objects.iter().any(|o| {
            o.id != id
                && o.parent.is_none()
                && Some(o.id) != held
                && o.body.is_some_and(|(_, oc)| {
                    self.physics
                        .overlap_at(c, &self.objects[id].pose, oc, &o.pose)
                })
        })
    }

    fn clear_ghosts(&mut self) {
        for id in 0..self.objects.len() {
            if self.objects[id].ghost && self.objects[id].parent.is_none() && !self.overlaps_any(id)
            {
                self.objects[id].ghost = false;
                if let Some((_, c)) = self.objects[id].body {
                    self.physics.set_ghost(c, false);
                }
            }
        }
    }

    fn sync_roots(&mut self) {
        let held = self.held();
        for o in self.objects.iter_mut() {
            if o.parent.is_none() && Some(o.id) != held && !o.spec.fixed {
                if let Some((b, _)) = o.body {
                    o.pose = self.physics.pose_of(b);
                }
            }
        }
    }

    /// Move the held object with the gripper and every stacked object with its parent.
    fn update_carried(&mut self) {
        if let Hold::Holding { obj, offset, .. } = self.hand.hold {
            self.objects[obj].pose = self.hand.pose.compose(&offset);
        }
        for id in 0..self.objects.len() {
            if self.objects[id].parent.is_none() {
                self.update_subtree(id);
            }
        }
    }

    fn update_subtree(&mut self, id: ObjectId) {
        let pose = self.objects[id].pose;
        let kids: Vec<ObjectId> = self.children(id).map(|(c, _)| c).collect();
        for c in kids {
            let local = self.objects[c].local;
            self.objects[c].pose = pose.compose(&local);
            self.update_subtree(c);
        }
    }

    /// Last line of defence, counted so that tests can prove it never fires.
    fn safety_net(&mut self) {
        for id in 0..self.objects.len() {
            let o = &self.objects[id];
            if o.parent.is_some() || o.spec.fixed || Some(id) == self.held() {
                continue;
            }
            let mut pose = o.pose;
            let mut fix = false;
            if !pose.is_finite() {
                self.safety.non_finite += 1;
                pose = Pose::new(0.0, 0.0, 0.0);
                fix = true;
            } else if !TABLE.contains(pose.x, pose.y) {
                self.safety.escapes += 1;
                let (x, y) = TABLE.inset(0.02).clamp(pose.x, pose.y);
                pose = Pose::new(x, y, pose.theta);
                fix = true;
            }
            if fix {
                self.objects[id].pose = pose;
                if let Some((b, _)) = self.objects[id].body {
                    if Some(id) != self.held() {
                        self.physics.place(b, &pose);
                    }
                }
                self.update_subtree(id);
            }
        }
    }

    /// An exact copy of the whole scene (objects, relations, manipulator, physics state).
    pub fn snapshot(&self) -> SceneSnapshot {
        SceneSnapshot(self.clone())
    }

    /// Return to a snapshot; stepping on continues bit for bit as from the original.
    pub fn restore(&mut self, snapshot: &SceneSnapshot) {
        *self = snapshot.0.clone();
    }

    /// Distance of the pusher disc's edge; exposed for renderers.
    pub fn pusher_radius(&self) -> f32 {
        PUSHER_RADIUS
    }
}
