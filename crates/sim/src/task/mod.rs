//! The four benchmark tasks of the paper and what every task provides: an in-distribution
//! start sampler, named out-of-distribution start samplers, a success predicate, a time limit,
//! the instruction(s), the anchor-state predicate (is the scene back in the demos'
//! distribution?), and the scripted knowledge of the expert and of the human rearranger.
//!
//! To add a task: write a module implementing [`Task`], add a [`TaskId`] variant and list it in
//! [`TaskId::ALL`] and [`TaskId::task`].

pub mod carrot_bowl;
pub mod reveal_block;
pub mod screwdriver_rack;
pub mod serve;

use crate::error::{Result, SimError};
use crate::geometry::{Pose, Rect};
use crate::object::{ObjectId, ObjectKind};
use crate::primitive::Primitive;
use crate::rng::SimRng;
use crate::scene::{Embodiment, Scene};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Task names, used identically by the CLI, files and JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskId {
    CarrotBowl,
    RevealBlock,
    ScrewdriverRack,
    Serve,
}

impl TaskId {
    pub const ALL: [TaskId; 4] = [
        TaskId::CarrotBowl,
        TaskId::RevealBlock,
        TaskId::ScrewdriverRack,
        TaskId::Serve,
    ];

    pub fn name(self) -> &'static str {
        match self {
            TaskId::CarrotBowl => "carrot_bowl",
            TaskId::RevealBlock => "reveal_block",
            TaskId::ScrewdriverRack => "screwdriver_rack",
            TaskId::Serve => "serve",
        }
    }

    /// The task's implementation.
    pub fn task(self) -> &'static dyn Task {
        match self {
            TaskId::CarrotBowl => &carrot_bowl::CarrotBowl,
            TaskId::RevealBlock => &reveal_block::RevealBlock,
            TaskId::ScrewdriverRack => &screwdriver_rack::ScrewdriverRack,
            TaskId::Serve => &serve::Serve,
        }
    }

    fn valid_names() -> String {
        TaskId::ALL
            .iter()
            .map(|t| t.name())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TaskId {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self> {
        TaskId::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| SimError::UnknownTask {
                name: s.to_string(),
                valid: Self::valid_names(),
            })
    }
}

/// In-distribution start, or a named out-of-distribution one.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Start {
    Id,
    Ood(String),
}

impl Start {
    pub fn is_ood(&self) -> bool {
        matches!(self, Start::Ood(_))
    }
    /// `"id"` or the variant name.
    pub fn label(&self) -> &str {
        match self {
            Start::Id => "id",
            Start::Ood(v) => v,
        }
    }
    /// Parse `"id"` or a variant name of `task`.
    pub fn parse(task: TaskId, s: &str) -> Result<Self> {
        if s == "id" {
            return Ok(Start::Id);
        }
        let variants = task.task().variants();
        if variants.contains(&s) {
            Ok(Start::Ood(s.to_string()))
        } else {
            Err(SimError::UnknownVariant {
                task: task.name().to_string(),
                name: s.to_string(),
                valid: std::iter::once("id")
                    .chain(variants.iter().copied())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
        }
    }
}

/// Everything needed to rebuild an episode's start exactly.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct EpisodeSpec {
    pub task: TaskId,
    pub start: Start,
    pub seed: u64,
}

/// A built episode: the start scene and what is asked.
#[derive(Clone)]
pub struct Episode {
    pub spec: EpisodeSpec,
    /// Index into the task's instructions.
    pub instruction: usize,
    pub scene: Scene,
}

impl Episode {
    /// Build the start scene of `spec` (same spec ⇒ bitwise-identical scene).
    pub fn build(spec: &EpisodeSpec, embodiment: Embodiment) -> Result<Self> {
        let task = spec.task.task();
        let mut rng = SimRng::new(spec.seed);
        let instruction = draw_instruction(task, &mut rng);
        let mut scene = Scene::new(embodiment);
        task.populate(&mut scene, &spec.start, instruction, &mut rng)?;
        Ok(Self {
            spec: spec.clone(),
            instruction,
            scene,
        })
    }

    /// The instruction an episode built from `seed` is given (its start's first random draw),
    /// without building the scene: for data sets that want each instruction equally often.
    pub fn instruction_of(task: TaskId, seed: u64) -> usize {
        draw_instruction(task.task(), &mut SimRng::new(seed))
    }

    pub fn task(&self) -> &'static dyn Task {
        self.spec.task.task()
    }
    pub fn instruction_text(&self) -> &'static str {
        self.task().instructions()[self.instruction]
    }
    pub fn success(&self) -> bool {
        self.task().success(&self.scene, self.instruction)
    }
    pub fn in_distribution(&self) -> bool {
        self.task().in_distribution(&self.scene, self.instruction)
    }
    /// Control steps allowed.
    pub fn step_limit(&self) -> u64 {
        (self.task().time_limit() * crate::scene::CONTROL_HZ as f32).round() as u64
    }
}

/// The instruction is the first thing a start draws, so that it alone decides it.
fn draw_instruction(task: &dyn Task, rng: &mut SimRng) -> usize {
    rng.below(task.instructions().len())
}

/// A benchmark task.
pub trait Task: Send + Sync {
    fn id(&self) -> TaskId;
    fn description(&self) -> &'static str;
    /// Names of the out-of-distribution start samplers.
    fn variants(&self) -> &'static [&'static str];
    /// Natural-language instructions; multi-task scenes have several.
    fn instructions(&self) -> &'static [&'static str];
    /// Seconds the base policy gets.
    fn time_limit(&self) -> f32;
    /// Place the task's objects for `start`.
    fn populate(
        &self,
        scene: &mut Scene,
        start: &Start,
        instruction: usize,
        rng: &mut SimRng,
    ) -> Result<()>;
    fn success(&self, scene: &Scene, instruction: usize) -> bool;
    /// Anchor predicate: the scene is one the in-distribution demos cover (nothing held).
    fn in_distribution(&self, scene: &Scene, instruction: usize) -> bool;
    /// The expert's next primitive from the true state (rearrange first, then the task);
    /// `None` once the task is done.
    fn expert_primitive(&self, scene: &Scene, instruction: usize) -> Option<Primitive>;
    /// A human's next rearrangement from the true state, with natural variation; `None` once
    /// the scene is in distribution.
    fn human_primitive(
        &self,
        scene: &Scene,
        instruction: usize,
        rng: &mut SimRng,
    ) -> Option<Primitive>;
}

/// Find an object that a task placed (panics only on a task's own construction bug).
pub(crate) fn must(scene: &Scene, kind: ObjectKind) -> ObjectId {
    scene
        .find(kind)
        .unwrap_or_else(|| panic!("task scene has no {kind}"))
}

/// Sample a pose uniformly in a box around a centre.
pub(crate) fn around(
    rng: &mut SimRng,
    c: (f32, f32),
    h: (f32, f32),
    theta: f32,
    dtheta: f32,
) -> Pose {
    Pose::new(
        c.0 + rng.sym(h.0),
        c.1 + rng.sym(h.1),
        theta + rng.sym(dtheta),
    )
}

/// Sample a point in `region` at least `min_dist` from each of `avoid` (up to 200 tries; the
/// last try is returned if none satisfies it, which the regions used here make negligible).
pub(crate) fn point_away(
    rng: &mut SimRng,
    region: Rect,
    avoid: &[((f32, f32), f32)],
) -> (f32, f32) {
    let mut p = region.center();
    for _ in 0..200 {
        p = (
            rng.range(region.x_min, region.x_max),
            rng.range(region.y_min, region.y_max),
        );
        if avoid
            .iter()
            .all(|&((x, y), d)| ((p.0 - x).powi(2) + (p.1 - y).powi(2)).sqrt() >= d)
        {
            break;
        }
    }
    p
}

pub(crate) fn dist(a: (f32, f32), b: (f32, f32)) -> f32 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

pub(crate) fn xy(p: &Pose) -> (f32, f32) {
    (p.x, p.y)
}

/// A point on `id` where pressing drags `id` itself (not something lying on it), nearest to
/// `prefer` among a ring of candidates. Used to drag plates and bowls.
pub(crate) fn press_point(scene: &Scene, id: ObjectId, prefer: (f32, f32)) -> Option<(f32, f32)> {
    let c = scene.object(id).pose;
    let r = scene.object(id).spec.shape.bounding_radius();
    let mut best: Option<((f32, f32), f32)> = None;
    for ring in [0.0, 0.35, 0.55, 0.75] {
        let n = if ring == 0.0 { 1 } else { 16 };
        for k in 0..n {
            let a = k as f32 * std::f32::consts::TAU / n as f32;
            let p = (c.x + ring * r * a.cos(), c.y + ring * r * a.sin());
            if scene.topmost_at(p.0, p.1, 0.0) == Some(id)
                && crate::scene::WORKSPACE.contains(p.0, p.1)
            {
                let d = dist(p, prefer);
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((p, d));
                }
            }
        }
        if best.is_some() {
            break;
        }
    }
    best.map(|(p, _)| p)
}

/// A drag of `id` that brings its centre to `to`, pressing at a point on it.
pub(crate) fn drag_to(scene: &Scene, id: ObjectId, to: (f32, f32)) -> Option<Primitive> {
    let c = xy(&scene.object(id).pose);
    let p = press_point(scene, id, c)?;
    let end = (to.0 + p.0 - c.0, to.1 + p.1 - c.1);
    let (ex, ey) = crate::scene::WORKSPACE.clamp(end.0, end.1);
    Some(Primitive::PushPull {
        start: [p.0, p.1],
        end: [ex, ey],
    })
}

/// Pick `id` at its centre and place it so that its centre lands at `to` with heading `theta`.
pub(crate) fn pick_to(scene: &Scene, id: ObjectId, to: (f32, f32), theta: f32) -> Primitive {
    let c = scene.object(id).pose;
    Primitive::PickPlace {
        pick: [c.x, c.y],
        place: [to.0, to.1],
        theta,
    }
}
