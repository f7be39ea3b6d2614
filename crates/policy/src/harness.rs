//! Runs a [`Policy`] on an [`Episode`]: renders what the robot sees, executes its commands
//! (pose targets directly, primitives through the skill library), and records the outcome,
//! the policy's events and — for evaluation only — the true object poses at the start and at
//! hand-over (the first low-level action after the primitives), from which the benchmark
//! computes tr(Σ₀) and tr(Σ_a).

use crate::policy::{Command, Observation, Policy};
use reset_render::Renderer;
use reset_sim::primitive::{MotionStyle, PrimitiveExecutor, PrimitiveOutcome};
use reset_sim::{Action, Episode, Primitive, Scene};
use serde::Serialize;

/// Something a policy reports while it acts (drawn into rollout animations, logged).
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RolloutEvent {
    /// The scene score at a step, and the threshold it is compared with.
    Score {
        step: u64,
        score: f32,
        threshold: f32,
    },
    /// A predicted relative flow of the query grid: `dxy[t][p]` in pixels of the observation.
    Flow {
        step: u64,
        grid: usize,
        dxy: Vec<Vec<[f32; 2]>>,
    },
    /// A primitive the policy chose.
    Primitive { step: u64, primitive: Primitive },
    /// The policy handed over to its base policy.
    Handover { step: u64 },
}

impl RolloutEvent {
    pub fn step(&self) -> u64 {
        match self {
            RolloutEvent::Score { step, .. }
            | RolloutEvent::Flow { step, .. }
            | RolloutEvent::Primitive { step, .. }
            | RolloutEvent::Handover { step } => *step,
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct RolloutOptions {
    /// Stop as soon as the task's success predicate holds.
    pub stop_on_success: bool,
    /// Control-step limit; `None` uses the task's time limit.
    pub max_steps: Option<u64>,
    /// Observation size (square), pixels.
    pub image_size: u32,
}

impl Default for RolloutOptions {
    fn default() -> Self {
        Self {
            stop_on_success: true,
            max_steps: None,
            image_size: 224,
        }
    }
}

/// One object's true pose `[x, y, θ]` (evaluation only).
pub type ObjectPose = [f32; 3];

/// What happened in one episode.
#[derive(Debug, Clone, Serialize)]
pub struct Rollout {
    pub method: String,
    pub task: String,
    pub start: String,
    pub seed: u64,
    pub success: bool,
    /// The scene was in an anchor state when the policy first acted at low level (or at the
    /// end, if it never did).
    pub anchor_at_handover: bool,
    pub in_distribution_at_end: bool,
    pub steps: u64,
    pub primitives: Vec<PrimitiveOutcome>,
    pub events: Vec<RolloutEvent>,
    /// True object poses at the start and at hand-over (evaluation only).
    pub start_poses: Vec<ObjectPose>,
    pub handover_poses: Vec<ObjectPose>,
    pub handover_step: u64,
}

fn poses(scene: &Scene) -> Vec<ObjectPose> {
    scene
        .objects()
        .iter()
        .map(|o| [o.pose.x, o.pose.y, o.pose.theta])
        .collect()
}

/// The robot's proprioception `[x, y, θ, close, press]`, as recorded in the datasets.
pub fn robot_state(scene: &Scene) -> [f32; 5] {
    let h = scene.hand();
    Action::new(h.pose.x, h.pose.y, h.pose.theta, h.grip()).to_vec()
}

/// Render the observation of `ep` at `size`×`size`.
pub fn observe(renderer: &mut Renderer, ep: &Episode, size: u32) -> Observation {
    let mut rgb = Vec::new();
    renderer.render_into(&ep.scene, &mut rgb);
    Observation {
        rgb,
        width: size,
        height: size,
        state: robot_state(&ep.scene),
        instruction: ep.instruction,
        task: ep.spec.task.name().to_string(),
        step: ep.scene.steps(),
    }
}

/// Run `policy` on `ep` until it is done, succeeds (if asked) or hits the step limit.
/// `on_step` sees every observation the policy was given and every intermediate scene of a
/// primitive (as `None` observation), for recording animations.
pub fn run_policy(
    ep: &mut Episode,
    policy: &mut dyn Policy,
    opts: RolloutOptions,
    mut on_frame: impl FnMut(&Episode, &[RolloutEvent]),
) -> crate::Result<Rollout> {
    let task = ep.spec.task.name().to_string();
    policy.seed_episode(ep.spec.seed);
    policy.reset(&task, ep.instruction);
    let mut renderer = Renderer::new(opts.image_size, opts.image_size);
    let limit = opts.max_steps.unwrap_or_else(|| ep.step_limit());
    let start_poses = poses(&ep.scene);
    // Where the policy handed over: at its `Handover` event, or, for a policy that emits none
    // (a base policy alone), at its first low-level action. A controller's own actions
    // (taking the arm home between primitives) are not a hand-over.
    let mut handover: Option<(u64, Vec<ObjectPose>, bool)> = None;
    let mut first_action: Option<(u64, Vec<ObjectPose>, bool)> = None;
    let mut primitives = Vec::new();
    let mut events = Vec::new();
    let mut steps = 0u64;
    let mut success = ep.success();
    let style = MotionStyle::robot();
    on_frame(ep, &[]);
    while steps < limit && !(opts.stop_on_success && success) {
        let obs = observe(&mut renderer, ep, opts.image_size);
        let command = resolve_wrist_turn(policy.act(&obs)?, &ep.scene);
        let fresh = policy.drain_events();
        if handover.is_none()
            && fresh
                .iter()
                .any(|e| matches!(e, RolloutEvent::Handover { .. }))
        {
            handover = Some((steps, poses(&ep.scene), ep.in_distribution()));
        }
        match command {
            Command::Done => {
                events.extend(fresh);
                break;
            }
            Command::Action(action) => {
                if first_action.is_none() {
                    first_action = Some((steps, poses(&ep.scene), ep.in_distribution()));
                }
                ep.scene.step(&action)?;
                steps += 1;
                on_frame(ep, &fresh);
            }
            Command::PickPlaceTurn { .. } => {
                unreachable!("`resolve_wrist_turn` made every wrist turn a primitive")
            }
            Command::Primitive(primitive) => {
                on_frame(ep, &fresh);
                match PrimitiveExecutor::new(&ep.scene, primitive, &style) {
                    Err(why) => primitives.push(PrimitiveOutcome {
                        primitive,
                        feasible: Err(why),
                        completed: false,
                        moved: Vec::new(),
                        steps: 0,
                    }),
                    Ok(mut ex) => {
                        while steps < limit {
                            let Some(a) = ex.next_action(&ep.scene) else {
                                break;
                            };
                            ep.scene.step(&a)?;
                            steps += 1;
                            on_frame(ep, &[]);
                        }
                        primitives.push(ex.outcome(&ep.scene));
                    }
                }
            }
        }
        events.extend(fresh);
        success = ep.success();
    }
    let (handover_step, handover_poses, anchor) = handover
        .or(first_action)
        .unwrap_or_else(|| (steps, poses(&ep.scene), ep.in_distribution()));
    Ok(Rollout {
        method: policy.name().to_string(),
        task,
        start: ep.spec.start.label().to_string(),
        seed: ep.spec.seed,
        success,
        anchor_at_handover: anchor,
        in_distribution_at_end: ep.in_distribution(),
        steps,
        primitives,
        events,
        start_poses,
        handover_poses,
        handover_step,
    })
}

/// The skill library's reading of a command: a [`Command::PickPlaceTurn`] becomes the
/// [`Primitive::PickPlace`] that sets the object it grasps down turned by `turn` (the
/// gripper's yaw then turns by exactly `turn`), read off the scene as a robot reads its own
/// wrist; other commands are returned as they are. Where nothing lies at the pick point the
/// executor refuses the pick-and-place as usual.
pub fn resolve_wrist_turn(command: Command, scene: &Scene) -> Command {
    match command {
        Command::PickPlaceTurn { pick, place, turn } => {
            let heading = scene
                .topmost_at(pick[0], pick[1], reset_sim::scene::GRASP_MARGIN)
                .map_or(0.0, |id| scene.object(id).pose.theta);
            Command::Primitive(Primitive::PickPlace {
                pick,
                place,
                theta: reset_sim::geometry::wrap_angle(heading + turn),
            })
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reset_sim::protocol::{scenarios, ScenarioSet};
    use reset_sim::{Embodiment, TaskId};

    #[test]
    fn a_pick_place_turn_sets_the_object_down_turned_by_it() {
        let mut scene = Scene::new(Embodiment::Robot);
        let block = scene.add(
            reset_sim::ObjectKind::Block,
            reset_sim::Pose::new(0.05, 0.0, 0.7),
        );
        let turn = Command::PickPlaceTurn {
            pick: [0.05, 0.0],
            place: [-0.1, 0.1],
            turn: 0.4,
        };
        let resolved = resolve_wrist_turn(turn, &scene);
        let Command::Primitive(primitive @ Primitive::PickPlace { pick, place, theta }) = resolved
        else {
            panic!("not a pick-and-place: {resolved:?}")
        };
        assert_eq!((pick, place), ([0.05, 0.0], [-0.1, 0.1]));
        assert!((theta - 1.1).abs() < 1e-6, "theta {theta}");
        // Run, the block ends at its heading plus the turn (0.7 + 0.4), where it was placed.
        let mut ex =
            PrimitiveExecutor::new(&scene, primitive, &MotionStyle::robot()).expect("feasible");
        while let Some(a) = ex.next_action(&scene) {
            scene.step(&a).unwrap();
        }
        let pose = scene.object(block).pose;
        assert!(
            reset_sim::geometry::wrap_angle(pose.theta - 1.1).abs() < 0.05,
            "{pose:?}"
        );
        assert!(pose.distance_to(-0.1, 0.1) < 0.01, "{pose:?}");
        // Other commands pass through or are not primitives.
        let rotate = Primitive::Rotate {
            at: [0.05, 0.0],
            delta: 0.3,
        };
        assert_eq!(
            resolve_wrist_turn(Command::Primitive(rotate), &scene),
            Command::Primitive(rotate)
        );
        assert_eq!(resolve_wrist_turn(Command::Done, &scene), Command::Done);
    }

    /// Moves the arm for `own` steps, then announces a hand-over, then keeps acting.
    struct Scripted {
        own: u64,
        announce: bool,
        events: Vec<RolloutEvent>,
    }

    impl Policy for Scripted {
        fn name(&self) -> &str {
            "scripted"
        }
        fn reset(&mut self, _: &str, _: usize) {}
        fn act(&mut self, obs: &Observation) -> crate::Result<Command> {
            if self.announce && obs.step == self.own {
                self.events.push(RolloutEvent::Handover { step: obs.step });
            }
            let s = obs.state;
            Ok(Command::Action(Action::new(
                s[0] + 0.01,
                s[1],
                s[2],
                reset_sim::Grip::Open,
            )))
        }
        fn drain_events(&mut self) -> Vec<RolloutEvent> {
            std::mem::take(&mut self.events)
        }
    }

    #[test]
    fn hand_over_is_the_policys_event_or_its_first_action() {
        let spec = &scenarios(TaskId::CarrotBowl, ScenarioSet::Test)[0];
        let opts = RolloutOptions {
            max_steps: Some(12),
            image_size: 32,
            ..RolloutOptions::default()
        };
        let handover_step = |announce: bool| {
            let mut policy = Scripted {
                own: 5,
                announce,
                events: Vec::new(),
            };
            let mut ep = Episode::build(spec, Embodiment::Robot).unwrap();
            run_policy(&mut ep, &mut policy, opts, |_, _| {})
                .unwrap()
                .handover_step
        };
        assert_eq!(
            handover_step(true),
            5,
            "the controller's own actions are not a hand-over"
        );
        assert_eq!(
            handover_step(false),
            0,
            "a base policy hands over at its first action"
        );
    }
}
