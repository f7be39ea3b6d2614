//! Action primitives (pick-and-place, push-pull, rotate) and the scripted controller that turns
//! one into low-level actions. The reduction policy of ReSET outputs primitives; the expert,
//! the human and the play agent act through them too.
//!
//! Parameters are end-effector positions on the table (metres) as a robot log would record
//! them: where the gripper closes or presses, where it opens, and headings in radians.

use crate::geometry::{heading_error, wrap_angle, Pose};
use crate::object::{ObjectId, ObjectKind};
use crate::rng::SimRng;
use crate::scene::{Action, Grip, Hold, Scene, GRASP_MARGIN, WORKSPACE};
use serde::{Deserialize, Serialize};
use std::f32::consts::PI;

/// The three primitive classes of the paper, in the order the reduction policy predicts them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PrimitiveClass {
    PushPull,
    PickPlace,
    Rotate,
}

impl PrimitiveClass {
    pub const ALL: [PrimitiveClass; 3] = [
        PrimitiveClass::PushPull,
        PrimitiveClass::PickPlace,
        PrimitiveClass::Rotate,
    ];
    pub fn name(self) -> &'static str {
        match self {
            PrimitiveClass::PushPull => "push_pull",
            PrimitiveClass::PickPlace => "pick_place",
            PrimitiveClass::Rotate => "rotate",
        }
    }
    pub fn index(self) -> usize {
        self as usize
    }
}

/// One action primitive with its continuous parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "class", rename_all = "snake_case")]
pub enum Primitive {
    /// Close at `pick`, carry, open at `place` so that the object ends with heading `theta`.
    PickPlace {
        pick: [f32; 2],
        place: [f32; 2],
        theta: f32,
    },
    /// Lower the closed gripper at `start` and slide it to `end` (drags what it presses on,
    /// pushes what it meets).
    PushPull { start: [f32; 2], end: [f32; 2] },
    /// Press on the object at `at` and turn it by `delta` radians.
    Rotate { at: [f32; 2], delta: f32 },
}

impl Primitive {
    pub fn class(&self) -> PrimitiveClass {
        match self {
            Primitive::PickPlace { .. } => PrimitiveClass::PickPlace,
            Primitive::PushPull { .. } => PrimitiveClass::PushPull,
            Primitive::Rotate { .. } => PrimitiveClass::Rotate,
        }
    }

    /// Fixed-length parameter vector `[start x, start y, end x, end y, angle]` shared by all
    /// classes (rotate: end = start, angle = delta; push-pull: angle = 0).
    pub fn params(&self) -> [f32; 5] {
        match *self {
            Primitive::PickPlace { pick, place, theta } => {
                [pick[0], pick[1], place[0], place[1], theta]
            }
            Primitive::PushPull { start, end } => [start[0], start[1], end[0], end[1], 0.0],
            Primitive::Rotate { at, delta } => [at[0], at[1], at[0], at[1], delta],
        }
    }

    /// Inverse of [`Primitive::class`] + [`Primitive::params`].
    pub fn from_params(class: PrimitiveClass, p: [f32; 5]) -> Self {
        match class {
            PrimitiveClass::PickPlace => Primitive::PickPlace {
                pick: [p[0], p[1]],
                place: [p[2], p[3]],
                theta: p[4],
            },
            PrimitiveClass::PushPull => Primitive::PushPull {
                start: [p[0], p[1]],
                end: [p[2], p[3]],
            },
            PrimitiveClass::Rotate => Primitive::Rotate {
                at: [p[0], p[1]],
                delta: p[4],
            },
        }
    }

    fn is_finite(&self) -> bool {
        self.params().iter().all(|v| v.is_finite())
    }
}

/// How the manipulator moves between waypoints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionStyle {
    /// Travel speed with the gripper open or holding (m/s).
    pub travel_speed: f32,
    /// Speed while pressing (pushing or dragging), m/s.
    pub press_speed: f32,
    /// Turning rate while twisting (rad/s).
    pub turn_speed: f32,
    /// Sideways bow of travel paths as a fraction of their length (humans move in arcs).
    pub bow: f32,
    /// Minimum-jerk timing (bell-shaped speed) instead of constant speed.
    pub min_jerk: bool,
    /// Control steps to wait after each gripper change.
    pub settle_steps: u32,
}

impl MotionStyle {
    /// The robot's scripted controller: straight lines at constant speed.
    pub fn robot() -> Self {
        Self {
            travel_speed: 0.35,
            press_speed: 0.2,
            turn_speed: 1.5,
            bow: 0.0,
            min_jerk: false,
            settle_steps: 2,
        }
    }

    /// A human hand: arcs with bell-shaped speed; speeds drawn around a person's pace.
    pub fn human(rng: &mut SimRng) -> Self {
        Self {
            travel_speed: rng.range(0.3, 0.45),
            press_speed: rng.range(0.16, 0.24),
            turn_speed: rng.range(1.2, 1.8),
            bow: rng.sym(0.15),
            min_jerk: true,
            settle_steps: 1 + rng.below(3) as u32,
        }
    }
}

/// Why a primitive could not be executed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Infeasible {
    NonFinite,
    OutsideWorkspace,
    NothingToGrasp,
    NotGraspable(ObjectKind),
    NothingToPress,
    TooShort,
}

impl std::fmt::Display for Infeasible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Infeasible::NonFinite => write!(f, "non-finite parameter"),
            Infeasible::OutsideWorkspace => write!(f, "a point lies outside the workspace"),
            Infeasible::NothingToGrasp => write!(f, "no visible object at the pick point"),
            Infeasible::NotGraspable(k) => write!(f, "the {k} at the pick point is not graspable"),
            Infeasible::NothingToPress => write!(f, "no movable object at the rotate point"),
            Infeasible::TooShort => write!(f, "the motion is shorter than 1 cm / 2 degrees"),
        }
    }
}

/// One object that a primitive moved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Moved {
    pub id: ObjectId,
    pub kind: ObjectKind,
    pub from: Pose,
    pub to: Pose,
}

/// The report of an executed primitive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrimitiveOutcome {
    pub primitive: Primitive,
    /// `Err` when the primitive was rejected before any motion.
    pub feasible: Result<(), Infeasible>,
    /// Every phase ran (for pick-and-place: the grasp held until release).
    pub completed: bool,
    pub moved: Vec<Moved>,
    /// Control steps spent.
    pub steps: u32,
}

#[derive(Debug, Clone, Copy)]
struct Waypoint {
    pose: Pose,
    grip: Grip,
    /// Steps to hold the gripper command before moving on (gripper changes settle).
    hold: u32,
    /// Bow of the path to this waypoint (fraction of length).
    bow: f32,
    speed: f32,
    /// Turning rate (rad/s) for the heading change of this segment.
    turn: f32,
}

/// Executes one primitive as a stream of low-level actions.
#[derive(Debug, Clone)]
pub struct PrimitiveExecutor {
    primitive: Primitive,
    waypoints: Vec<Waypoint>,
    index: usize,
    seg_from: Pose,
    seg_t: u32,
    seg_len: u32,
    holding_for: u32,
    expect_grasp: Option<ObjectId>,
    start_poses: Vec<Pose>,
    steps: u32,
    aborted: bool,
    max_steps: u32,
    min_jerk: bool,
}

/// A heading for the gripper that grasps a rod-like object at `obj_theta`: the symmetric
/// representative closest to the current gripper heading.
fn grasp_heading(obj_theta: f32, current: f32, symmetry: u32) -> f32 {
    if symmetry == 0 {
        return current;
    }
    let period = 2.0 * PI / symmetry as f32;
    let mut best = obj_theta;
    for k in -4..=4 {
        let c = wrap_angle(obj_theta + k as f32 * period);
        if heading_error(c, current, 1) < heading_error(best, current, 1) {
            best = c;
        }
    }
    best
}

impl PrimitiveExecutor {
    /// Check feasibility against the scene and plan the waypoints.
    pub fn new(
        scene: &Scene,
        primitive: Primitive,
        style: &MotionStyle,
    ) -> Result<Self, Infeasible> {
        if !primitive.is_finite() {
            return Err(Infeasible::NonFinite);
        }
        let inside = |p: [f32; 2]| WORKSPACE.contains(p[0], p[1]);
        let hand = scene.hand().pose;
        let wp =
            |x: f32, y: f32, theta: f32, grip: Grip, hold: u32, speed: f32, bow: f32| Waypoint {
                pose: Pose::new(x, y, theta),
                grip,
                hold,
                bow,
                speed,
                turn: 3.0,
            };
        let settle = style.settle_steps;
        let mut expect_grasp = None;
        let waypoints = match primitive {
            Primitive::PickPlace { pick, place, theta } => {
                if !inside(pick) || !inside(place) {
                    return Err(Infeasible::OutsideWorkspace);
                }
                let id = scene
                    .topmost_at(pick[0], pick[1], GRASP_MARGIN)
                    .ok_or(Infeasible::NothingToGrasp)?;
                let o = scene.object(id);
                if !o.spec.graspable {
                    return Err(Infeasible::NotGraspable(o.kind));
                }
                let yaw = grasp_heading(o.pose.theta, hand.theta, o.spec.symmetry);
                // The object keeps its heading offset to the gripper while carried.
                let carry_offset = wrap_angle(o.pose.theta - yaw);
                let place_yaw = wrap_angle(theta - carry_offset);
                expect_grasp = Some(id);
                vec![
                    // The hand comes to rest for a step before it closes, as people do: a
                    // video then shows the reach, the fingers closing and the carry (which
                    // raises the object toward the camera) as separate strokes.
                    wp(
                        pick[0],
                        pick[1],
                        yaw,
                        Grip::Open,
                        1,
                        style.travel_speed,
                        style.bow,
                    ),
                    wp(
                        pick[0],
                        pick[1],
                        yaw,
                        Grip::Close,
                        settle,
                        style.travel_speed,
                        0.0,
                    ),
                    // And comes to rest for a step before it opens: the object comes down
                    // to the table while still held, so it is set down, not dropped.
                    wp(
                        place[0],
                        place[1],
                        place_yaw,
                        Grip::Close,
                        1,
                        style.travel_speed,
                        style.bow,
                    ),
                    wp(
                        place[0],
                        place[1],
                        place_yaw,
                        Grip::Open,
                        settle,
                        style.travel_speed,
                        0.0,
                    ),
                ]
            }
            Primitive::PushPull { start, end } => {
                if !inside(start) || !inside(end) {
                    return Err(Infeasible::OutsideWorkspace);
                }
                if ((start[0] - end[0]).powi(2) + (start[1] - end[1]).powi(2)).sqrt() < 0.01 {
                    return Err(Infeasible::TooShort);
                }
                let th = hand.theta;
                vec![
                    wp(
                        start[0],
                        start[1],
                        th,
                        Grip::Open,
                        0,
                        style.travel_speed,
                        style.bow,
                    ),
                    wp(
                        start[0],
                        start[1],
                        th,
                        Grip::Press,
                        1,
                        style.travel_speed,
                        0.0,
                    ),
                    wp(
                        end[0],
                        end[1],
                        th,
                        Grip::Press,
                        settle + 2,
                        style.press_speed,
                        0.0,
                    ),
                    wp(end[0], end[1], th, Grip::Open, 1, style.travel_speed, 0.0),
                ]
            }
            Primitive::Rotate { at, delta } => {
                if !inside(at) {
                    return Err(Infeasible::OutsideWorkspace);
                }
                if delta.abs() < 2f32.to_radians() {
                    return Err(Infeasible::TooShort);
                }
                match scene.topmost_at(at[0], at[1], 0.0) {
                    Some(id) if scene.object(id).spec.pressable && !scene.object(id).spec.fixed => {
                    }
                    _ => return Err(Infeasible::NothingToPress),
                }
                // Twist in slices of at most 90° so that each waypoint turns the short way.
                let th = hand.theta;
                let mut v = vec![
                    wp(
                        at[0],
                        at[1],
                        th,
                        Grip::Open,
                        0,
                        style.travel_speed,
                        style.bow,
                    ),
                    wp(at[0], at[1], th, Grip::Press, 1, style.travel_speed, 0.0),
                ];
                let slices = (delta.abs() / (PI / 2.0)).ceil().max(1.0) as usize;
                for k in 1..=slices {
                    let a = wrap_angle(th + delta * k as f32 / slices as f32);
                    let mut w = wp(at[0], at[1], a, Grip::Press, 0, style.press_speed, 0.0);
                    w.turn = style.turn_speed;
                    v.push(w);
                }
                let last = v.last().expect("non-empty").pose;
                v.push(wp(
                    at[0],
                    at[1],
                    last.theta,
                    Grip::Press,
                    settle + 2,
                    style.press_speed,
                    0.0,
                ));
                v.push(wp(
                    at[0],
                    at[1],
                    last.theta,
                    Grip::Open,
                    1,
                    style.travel_speed,
                    0.0,
                ));
                v
            }
        };
        let mut ex = Self {
            primitive,
            waypoints,
            index: 0,
            seg_from: hand,
            seg_t: 0,
            seg_len: 1,
            holding_for: 0,
            expect_grasp,
            start_poses: scene.objects().iter().map(|o| o.pose).collect(),
            steps: 0,
            aborted: false,
            max_steps: 600,
            min_jerk: style.min_jerk,
        };
        ex.begin_segment(hand);
        Ok(ex)
    }

    fn begin_segment(&mut self, from: Pose) {
        self.seg_from = from;
        self.seg_t = 0;
        self.holding_for = 0;
        let w = self.waypoints[self.index];
        let d = from.distance_to(w.pose.x, w.pose.y);
        let turn = heading_error(from.theta, w.pose.theta, 1);
        let secs = (d / w.speed).max(turn / w.turn);
        self.seg_len = ((secs * crate::scene::CONTROL_HZ as f32).ceil() as u32).max(1);
    }

    /// The next low-level action, or `None` when the primitive is done (or was aborted).
    pub fn next_action(&mut self, scene: &Scene) -> Option<Action> {
        if self.aborted || self.index >= self.waypoints.len() || self.steps >= self.max_steps {
            return None;
        }
        // A pick that closed on the wrong thing (or nothing) aborts: carrying on would only
        // drag the arm around.
        if let Some(id) = self.expect_grasp {
            let w = self.waypoints[self.index];
            let closing_done = self.index >= 2 && w.grip == Grip::Close;
            if closing_done && scene.held() != Some(id) {
                self.aborted = true;
                return None;
            }
        }
        let w = self.waypoints[self.index];
        let pose = if self.seg_t < self.seg_len {
            self.seg_t += 1;
            let s = self.seg_t as f32 / self.seg_len as f32;
            let s = if self.min_jerk {
                s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
            } else {
                s
            };
            interpolate(&self.seg_from, &w.pose, s, w.bow)
        } else {
            w.pose
        };
        let action = Action::new(pose.x, pose.y, pose.theta, w.grip);
        // Move on once the commanded path is done, the hand has (nearly) arrived and the
        // gripper has settled.
        if self.seg_t >= self.seg_len {
            let hand = scene.hand().pose;
            let arrived = hand.distance_to(w.pose.x, w.pose.y) < 0.004
                && heading_error(hand.theta, w.pose.theta, 1) < 0.05;
            let stuck = matches!(scene.hand().hold, Hold::PressIdle);
            // Give up waiting after 3 s: a blocked push must not stall the episode.
            let timed_out = self.holding_for > 30;
            if (arrived || stuck || timed_out) && self.holding_for >= w.hold {
                self.index += 1;
                if self.index < self.waypoints.len() {
                    self.begin_segment(w.pose);
                }
            } else {
                self.holding_for += 1;
            }
        }
        self.steps += 1;
        Some(action)
    }

    /// The primitive being executed.
    pub fn primitive(&self) -> Primitive {
        self.primitive
    }

    /// Report what happened, comparing the scene with the one the primitive started from.
    pub fn outcome(&self, scene: &Scene) -> PrimitiveOutcome {
        let moved = scene
            .objects()
            .iter()
            .zip(&self.start_poses)
            .filter(|(o, from)| {
                o.pose.distance_to(from.x, from.y) > 0.005
                    || heading_error(o.pose.theta, from.theta, 1) > 3f32.to_radians()
            })
            .map(|(o, from)| Moved {
                id: o.id,
                kind: o.kind,
                from: *from,
                to: o.pose,
            })
            .collect();
        PrimitiveOutcome {
            primitive: self.primitive,
            feasible: Ok(()),
            completed: !self.aborted && self.index >= self.waypoints.len(),
            moved,
            steps: self.steps,
        }
    }
}

fn interpolate(a: &Pose, b: &Pose, s: f32, bow: f32) -> Pose {
    let dx = b.x - a.x;
    let dy = b.y - a.y;
    // Sideways bow: a parabola peaking at mid-path, perpendicular to the straight line.
    let side = bow * 4.0 * s * (1.0 - s);
    let x = a.x + dx * s - dy * side;
    let y = a.y + dy * s + dx * side;
    let th = wrap_angle(a.theta + wrap_angle(b.theta - a.theta) * s);
    let (x, y) = WORKSPACE.clamp(x, y);
    Pose::new(x, y, th)
}

/// Run a primitive to completion on `scene`, calling `on_step` after every control step with
/// the action taken. Infeasible primitives take no step.
pub fn execute(
    scene: &mut Scene,
    primitive: Primitive,
    style: &MotionStyle,
    mut on_step: impl FnMut(&Scene, &Action),
) -> crate::Result<PrimitiveOutcome> {
    let mut ex = match PrimitiveExecutor::new(scene, primitive, style) {
        Ok(ex) => ex,
        Err(why) => {
            return Ok(PrimitiveOutcome {
                primitive,
                feasible: Err(why),
                completed: false,
                moved: Vec::new(),
                steps: 0,
            })
        }
    };
    while let Some(a) = ex.next_action(scene) {
        scene.step(&a)?;
        on_step(scene, &a);
    }
    Ok(ex.outcome(scene))
}
