//! The policy interface: observations in, commands out.

use reset_sim::{Action, Primitive};

/// What a policy may see at one control step: the top camera frame, the robot's own state and
/// the instruction. Nothing of the simulator's true object state.
#[derive(Debug, Clone)]
pub struct Observation {
    /// RGB, row-major, `height × width × 3`.
    pub rgb: Vec<u8>,
    pub width: u32,
    pub height: u32,
    /// Proprioception `[x, y, θ, close, press]`, as the datasets' `observation.state`.
    pub state: [f32; 5],
    /// Index of the instruction in the task's list (multi-task conditioning).
    pub instruction: usize,
    /// The task's name, for policies that hold one model per task.
    pub task: String,
    /// Control steps since the episode began.
    pub step: u64,
}

/// What a policy asks the robot to do next.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// One 10 Hz pose target.
    Action(Action),
    /// A whole action primitive, executed by the skill library before the next observation.
    Primitive(Primitive),
    /// A pick-and-place whose wrist turns by `turn` radians between the grasp and the release,
    /// as a robot's skill library runs one: the reduction policy learned the turn (play's
    /// log records the gripper's heading, so a label's angle is the object's turn), and the
    /// object's heading, which [`Primitive::PickPlace`] asks for, is not in an observation.
    PickPlaceTurn {
        pick: [f32; 2],
        place: [f32; 2],
        turn: f32,
    },
    /// The policy is finished with this episode.
    Done,
}

/// A policy acting from observations. `reset` is called before each episode.
pub trait Policy {
    /// The method name used everywhere (`reset`, `dp`, …).
    fn name(&self) -> &str;
    /// Called by the harness before [`Policy::reset`] with the episode's own seed (its
    /// scenario's), so a stochastic policy draws the same samples for an episode however many
    /// episodes this instance ran before: shards, parallel workers and a single sequential run
    /// then give identical rollouts. Deterministic policies ignore it.
    fn seed_episode(&mut self, _episode_seed: u64) {}
    fn reset(&mut self, task: &str, instruction: usize);
    fn act(&mut self, obs: &Observation) -> crate::Result<Command>;
    /// The task's instructions as the policy's training data named them, in the order an
    /// observation's `instruction` indexes (`None`: the policy does not know them, e.g. a model
    /// saved before they were stored). A task of one's own has no other list.
    fn instructions(&self) -> Option<Vec<String>> {
        None
    }
    /// Events a policy wants drawn or logged (scores, predicted flows), drained by the harness
    /// after each `act`.
    fn drain_events(&mut self) -> Vec<crate::harness::RolloutEvent> {
        Vec::new()
    }
    /// The standard deviation of the initial noise a diffusion-type policy samples its
    /// chunks from (chosen after training, stored with the checkpoint); a policy that hands
    /// over to one reports its base's. `None` for policies that sample nothing. Evaluation
    /// reports it beside the success rate, since it changes what a checkpoint does.
    fn sampling_noise_scale(&self) -> Option<f32> {
        None
    }
}
