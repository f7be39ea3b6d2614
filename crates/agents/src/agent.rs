//! The agent interface and the primitive-driven scripted agents.

use reset_sim::primitive::{MotionStyle, Primitive, PrimitiveExecutor, PrimitiveOutcome};
use reset_sim::{play, Action, Embodiment, Episode, Grip, Manipulator, Scene, SimRng};

/// Anything that acts on an episode step by step. `act` returns `None` when the agent is done.
pub trait Agent {
    fn name(&self) -> &str;
    /// Called once before the first step of an episode.
    fn reset(&mut self, episode: &Episode);
    fn act(&mut self, episode: &Episode) -> Option<Action>;
    /// Primitives executed so far in this episode (empty for agents that do not use them).
    fn primitives(&self) -> &[PrimitiveOutcome] {
        &[]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Expert,
    Human,
}

/// Expert or human: asks the task for the next primitive and executes it.
pub struct ScriptedAgent {
    role: Role,
    rng: SimRng,
    style: MotionStyle,
    executor: Option<PrimitiveExecutor>,
    done: Vec<PrimitiveOutcome>,
    /// Safety bound on primitives per episode (a plan that never converges must stop).
    pub max_primitives: usize,
}

impl ScriptedAgent {
    /// The expert (robot gripper, scripted controller).
    pub fn expert() -> Self {
        Self {
            role: Role::Expert,
            rng: SimRng::new(0),
            style: MotionStyle::robot(),
            executor: None,
            done: Vec::new(),
            max_primitives: 6,
        }
    }

    /// The human rearranger; `seed` drives its variation (targets, speed, paths).
    pub fn human(seed: u64) -> Self {
        Self {
            role: Role::Human,
            rng: SimRng::new(seed),
            style: MotionStyle::robot(),
            executor: None,
            done: Vec::new(),
            max_primitives: 4,
        }
    }

    /// The human of an episode: its variation is seeded from the episode's seed, so the same
    /// episode always gets the same person.
    pub fn human_for(spec: &reset_sim::EpisodeSpec) -> Self {
        Self::human(reset_sim::rng::derive_seed(spec.seed, "human", 0))
    }

    /// A person takes their hand back once the scene is arranged, so that the video ends on
    /// an unoccluded anchor state; the robot simply stops.
    fn withdraw(&self, ep: &Episode) -> Option<Action> {
        if self.role != Role::Human {
            return None;
        }
        let home = Manipulator::new(Embodiment::Human).pose;
        let h = ep.scene.hand().pose;
        (h.distance_to(home.x, home.y) > 0.01)
            .then(|| Action::new(home.x, home.y, home.theta, Grip::Open))
    }

    fn next_primitive(&mut self, ep: &Episode) -> Option<Primitive> {
        let task = ep.task();
        match self.role {
            Role::Expert => task.expert_primitive(&ep.scene, ep.instruction),
            Role::Human => task.human_primitive(&ep.scene, ep.instruction, &mut self.rng),
        }
    }
}

impl Agent for ScriptedAgent {
    fn name(&self) -> &str {
        match self.role {
            Role::Expert => "expert",
            Role::Human => "human",
        }
    }

    fn reset(&mut self, _episode: &Episode) {
        self.executor = None;
        self.done.clear();
        if self.role == Role::Human {
            self.style = MotionStyle::human(&mut self.rng);
        }
    }

    fn act(&mut self, ep: &Episode) -> Option<Action> {
        loop {
            if let Some(ex) = self.executor.as_mut() {
                if let Some(a) = ex.next_action(&ep.scene) {
                    return Some(a);
                }
                self.done.push(ex.outcome(&ep.scene));
                self.executor = None;
            }
            let next = if self.done.len() >= self.max_primitives {
                None
            } else {
                self.next_primitive(ep)
            };
            let Some(p) = next else {
                return self.withdraw(ep);
            };
            match PrimitiveExecutor::new(&ep.scene, p, &self.style) {
                Ok(ex) => self.executor = Some(ex),
                Err(why) => {
                    self.done.push(PrimitiveOutcome {
                        primitive: p,
                        feasible: Err(why),
                        completed: false,
                        moved: Vec::new(),
                        steps: 0,
                    });
                    return None;
                }
            }
        }
    }

    fn primitives(&self) -> &[PrimitiveOutcome] {
        &self.done
    }
}

/// Robot play: random feasible primitives, one after another, for as long as it is run.
pub struct PlayAgent {
    rng: SimRng,
    style: MotionStyle,
    executor: Option<PrimitiveExecutor>,
    done: Vec<PrimitiveOutcome>,
}

impl PlayAgent {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: SimRng::new(seed),
            style: MotionStyle::robot(),
            executor: None,
            done: Vec::new(),
        }
    }
}

impl PlayAgent {
    /// Next action on any scene (play scenes belong to no task).
    pub fn act_on(&mut self, scene: &Scene) -> Option<Action> {
        for _ in 0..3 {
            if let Some(ex) = self.executor.as_mut() {
                if let Some(a) = ex.next_action(scene) {
                    return Some(a);
                }
                self.done.push(ex.outcome(scene));
                self.executor = None;
            }
            let p = play::random_primitive(scene, &mut self.rng)?;
            self.executor = PrimitiveExecutor::new(scene, p, &self.style).ok();
        }
        None
    }

    /// The primitive being executed, if any.
    pub fn current_primitive(&self) -> Option<Primitive> {
        self.executor.as_ref().map(|e| e.primitive())
    }

    /// Outcomes of the primitives finished so far, oldest first; `take` empties the list.
    pub fn take_outcomes(&mut self) -> Vec<PrimitiveOutcome> {
        std::mem::take(&mut self.done)
    }
}

impl Agent for PlayAgent {
    fn name(&self) -> &str {
        "play"
    }
    fn reset(&mut self, _episode: &Episode) {
        self.executor = None;
        self.done.clear();
    }
    fn act(&mut self, ep: &Episode) -> Option<Action> {
        self.act_on(&ep.scene)
    }
    fn primitives(&self) -> &[PrimitiveOutcome] {
        &self.done
    }
}
