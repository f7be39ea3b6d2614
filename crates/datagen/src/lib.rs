//! # reset-datagen
//!
//! Generates ReSET's three data sources from the simulator and stores each as a
//! LeRobotDataset v3.0 (paper section 5, DESIGN §1):
//! - **expert demos** per task, from in-distribution starts (`demos_id`) and from the test mix
//!   of starts (`demos_mix`, for the data-efficiency sweep): frames, robot state, actions and
//!   the instruction;
//! - **human videos** per task: a human hand rearranges an OOD start into an anchor state;
//!   frames and instruction only (action-agnostic);
//! - **robot play**, shared by all tasks: random feasible primitives on random scenes, with the
//!   end-effector pose and gripper per frame and the primitive being executed.
//!
//! Every dataset also carries the simulator's true object states in `sim.*` side columns, for
//! evaluation only: no learner may read them. Same seed ⇒ byte-identical datasets. Each dataset
//! is written atomically, so an interrupted generation resumes by skipping finished datasets.

pub mod dynamics_data;
pub mod gt_tracks;
pub mod play_labels;
pub mod samples;
pub mod state_tracks;
pub mod track_eval;

use reset_agents::{run_episode, Agent, EpisodeResult, PlayAgent, RunOptions, ScriptedAgent};
use reset_dataset::{
    Column, DatasetSpec, Dtype, EpisodeRecord, FeatureInfo, LeRobotDataset, LeRobotWriter,
};
use reset_render::Renderer;
use reset_sim::protocol::training_seed;
use reset_sim::rng::derive_seed;
use reset_sim::{
    play, Action, Embodiment, Episode, EpisodeSpec, ObjectKind, Scene, SimRng, Start, TaskId,
};
use serde::Serialize;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Camera resolution of every dataset (trackers and encoders use 224×224; policies resize).
pub const IMAGE_SIZE: u32 = 224;
/// Object slots in `sim.objects` (unused slots have kind −1).
pub const OBJECT_SLOTS: usize = 12;
/// Values per slot: kind id, x, y, θ, hidden, held (carried up off the table, where the camera
/// sees it nearer: `Scene::is_raised`).
pub const OBJECT_VALUES: usize = 6;
/// Length of one play episode (a new random scene each), control steps.
pub const PLAY_EPISODE_STEPS: usize = 600;
pub const CAMERA: &str = "observation.images.top";

#[derive(Debug, Error)]
pub enum GenError {
    #[error(transparent)]
    Sim(#[from] reset_sim::SimError),
    #[error(transparent)]
    Dataset(#[from] reset_dataset::DatasetError),
    #[error(transparent)]
    Track(#[from] reset_tracks::TrackError),
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, GenError>;

/// What to generate.
#[derive(Debug, Clone, Serialize)]
pub struct GenOptions {
    pub out: PathBuf,
    pub tasks: Vec<TaskId>,
    pub demos: usize,
    pub mix_demos: usize,
    pub human: usize,
    pub play_minutes: f32,
    pub seed: u64,
}

impl Default for GenOptions {
    fn default() -> Self {
        Self {
            out: PathBuf::from("out/data"),
            tasks: TaskId::ALL.to_vec(),
            demos: 20,
            mix_demos: 100,
            human: 20,
            play_minutes: 20.0,
            seed: 0,
        }
    }
}

/// The kinds of dataset, and where each lives under the output directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    DemosId,
    DemosMix,
    Human,
    Play,
}

impl Source {
    pub fn dir(self, out: &Path, task: Option<TaskId>) -> PathBuf {
        match (self, task) {
            (Source::Play, _) | (_, None) => out.join("play"),
            (Source::DemosId, Some(t)) => out.join(t.name()).join("demos_id"),
            (Source::DemosMix, Some(t)) => out.join(t.name()).join("demos_mix"),
            (Source::Human, Some(t)) => out.join(t.name()).join("human"),
        }
    }

    /// The version of how this source's episodes are generated: bumped whenever a change to
    /// the simulator, renderer or agents makes data generated before it stale (human videos
    /// 2: the robot is drawn parked in the person's scene; play 2: primitive classes follow
    /// each object's habits, [`reset_sim::play::class_weights`]; play 3: half the
    /// pick-and-places keep the object's heading, [`reset_sim::play::PLACE_KEEPS_HEADING`];
    /// all sources bumped once more (play 4, human 3, demos 2) when an object slid off or
    /// put down from above began to be drawn over the objects of its layer it came down
    /// among, not under those added after it, and each frame's drawing order was recorded,
    /// `sim.draw_rank`); play 5: the gripper acts near the object's middle
    /// ([`reset_sim::play::GRASP_SPREAD`]); play 6: on the object itself, not on what rests
    /// on its middle, and a primitive cut off by the episode's end is not recorded as one;
    /// play 7: an object pressed out of a container that had moved since it was put there is
    /// dragged, where before it stayed put, [`reset_sim::physics::Physics::drive_toward`];
    /// the human videos and demos were checked to be byte-identical across that change; play
    /// 8: covers are lifted 80% of the time, slid 10%, [`reset_sim::play::class_weights`];
    /// human 5: screwdriver_rack's people slide a straightened screwdriver back to its spot
    /// when the turn carried it off, where before they turned it again to no effect; human
    /// 6: the starts of each variant and instruction are spread over the table, [`spread_seed`];
    /// 7: a rod's heading counts with its direction in that spread, [`start_layout`]); all
    /// sources bumped (play 9, human 8, demos 3) when the camera became a pinhole that shows
    /// a carried object up at the lift height, `reset_render::camera`, and a pick-and-place
    /// began to rest a step before it closes and before it opens).
    pub fn generator_version(self) -> u32 {
        match self {
            Source::Play => 9,
            Source::Human => 8,
            Source::DemosId | Source::DemosMix => 3,
        }
    }
}

/// One generated (or reused) dataset.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetReport {
    pub source: Source,
    pub task: Option<TaskId>,
    pub path: PathBuf,
    pub episodes: usize,
    pub frames: usize,
    pub bytes: u64,
    /// Fraction of episodes in which the agent succeeded (demos), reached an anchor (human).
    pub agent_rate: Option<f64>,
    /// Already present from an earlier run.
    pub reused: bool,
}

fn object_slots(scene: &Scene) -> Vec<f32> {
    let mut v = vec![0.0; OBJECT_SLOTS * OBJECT_VALUES];
    for slot in v.chunks_exact_mut(OBJECT_VALUES) {
        slot[0] = -1.0;
    }
    for (o, slot) in scene
        .objects()
        .iter()
        .zip(v.chunks_exact_mut(OBJECT_VALUES))
    {
        // Lifted off the table: what the camera shows (a carried object rises once the hand
        // moves off), which object-state tracks project at the lift height.
        let is_held = scene.is_raised(o.id);
        slot.copy_from_slice(&[
            ObjectKind::ALL
                .iter()
                .position(|k| *k == o.kind)
                .unwrap_or(0) as f32,
            o.pose.x,
            o.pose.y,
            o.pose.theta,
            scene.is_hidden(o.id) as u8 as f32,
            is_held as u8 as f32,
        ]);
    }
    v
}

/// Each object slot's place in the renderer's drawing order (0: drawn first, at the bottom;
/// −1: an empty slot), as stored in `sim.draw_rank`: which of two overlapping objects is on
/// top, which the poses alone do not say (a plate stacked on the plate added after it).
pub fn draw_rank_row(scene: &Scene) -> Vec<f32> {
    let mut ranks = vec![-1.0; OBJECT_SLOTS];
    for (rank, id) in scene.draw_order().into_iter().enumerate() {
        if let Some(r) = ranks.get_mut(id) {
            *r = rank as f32;
        }
    }
    ranks
}

fn robot_state(scene: &Scene) -> [f32; 5] {
    let h = scene.hand();
    let a = Action::new(h.pose.x, h.pose.y, h.pose.theta, h.grip());
    a.to_vec()
}

fn scalar(dtype: Dtype) -> FeatureInfo {
    FeatureInfo {
        dtype,
        shape: vec![1],
        names: None,
        info: None,
    }
}

const STATE_NAMES: [&str; 5] = ["x", "y", "theta", "close", "press"];

fn spec_for(source: Source) -> DatasetSpec {
    let mut f = vec![(
        CAMERA.to_string(),
        FeatureInfo::video(IMAGE_SIZE, IMAGE_SIZE, 10.0),
    )];
    if source != Source::Human {
        f.push((
            "observation.state".into(),
            FeatureInfo::vector(Dtype::Float32, 5, Some(&STATE_NAMES)),
        ));
        f.push((
            "action".into(),
            FeatureInfo::vector(Dtype::Float32, 5, Some(&STATE_NAMES)),
        ));
    }
    if source == Source::Play {
        f.push(("play.primitive_index".into(), scalar(Dtype::Int64)));
        f.push(("play.primitive_class".into(), scalar(Dtype::Int64)));
        f.push((
            "play.primitive_params".into(),
            FeatureInfo::vector(
                Dtype::Float32,
                5,
                Some(&["start_x", "start_y", "end_x", "end_y", "angle"]),
            ),
        ));
    }
    // Side columns for evaluation only.
    f.push((
        "sim.objects".into(),
        FeatureInfo::vector(Dtype::Float32, OBJECT_SLOTS * OBJECT_VALUES, None),
    ));
    f.push((
        "sim.hand".into(),
        FeatureInfo::vector(Dtype::Float32, 5, Some(&STATE_NAMES)),
    ));
    f.push((
        "sim.draw_rank".into(),
        FeatureInfo::vector(Dtype::Float32, OBJECT_SLOTS, None),
    ));
    f.push(("sim.start_ood".into(), scalar(Dtype::Int64)));
    DatasetSpec {
        fps: 10.0,
        robot_type: Some("reset_sim_gripper".into()),
        features: f,
    }
}

/// Accumulates one episode's frames and columns, observation first, then the action taken.
struct Recorder {
    renderer: Renderer,
    frames: Vec<Vec<u8>>,
    state: Vec<f32>,
    action: Vec<f32>,
    objects: Vec<f32>,
    draw_ranks: Vec<f32>,
    hand: Vec<f32>,
    prim_index: Vec<i64>,
    prim_class: Vec<i64>,
    prim_params: Vec<f32>,
}

impl Recorder {
    /// Record the trailing frames of primitive `index` as between primitives.
    fn unmark_last_primitive(&mut self, index: i64) {
        for (k, i) in self.prim_index.iter_mut().enumerate().rev() {
            if *i != index {
                break;
            }
            *i = -1;
            self.prim_class[k] = -1;
            self.prim_params[5 * k..5 * k + 5].fill(0.0);
        }
    }

    fn new() -> Self {
        Self {
            renderer: Renderer::new(IMAGE_SIZE, IMAGE_SIZE),
            frames: Vec::new(),
            state: Vec::new(),
            action: Vec::new(),
            objects: Vec::new(),
            draw_ranks: Vec::new(),
            hand: Vec::new(),
            prim_index: Vec::new(),
            prim_class: Vec::new(),
            prim_params: Vec::new(),
        }
    }

    /// Record the observation of `scene` and the action about to be applied to it.
    fn observe(&mut self, scene: &Scene, action: &Action) {
        self.frames.push(self.renderer.render(scene).rgb);
        let s = robot_state(scene);
        self.state.extend(s);
        self.hand.extend(s);
        self.action.extend(action.to_vec());
        self.objects.extend(object_slots(scene));
        self.draw_ranks.extend(draw_rank_row(scene));
    }

    fn record(self, source: Source, task: String, ood: bool) -> EpisodeRecord {
        let n = self.frames.len();
        let mut columns = Vec::new();
        if source != Source::Human {
            columns.push((
                "observation.state".into(),
                Column::F32 {
                    width: 5,
                    data: self.state,
                },
            ));
            columns.push((
                "action".into(),
                Column::F32 {
                    width: 5,
                    data: self.action,
                },
            ));
        }
        if source == Source::Play {
            columns.push((
                "play.primitive_index".into(),
                Column::I64 {
                    width: 1,
                    data: self.prim_index,
                },
            ));
            columns.push((
                "play.primitive_class".into(),
                Column::I64 {
                    width: 1,
                    data: self.prim_class,
                },
            ));
            columns.push((
                "play.primitive_params".into(),
                Column::F32 {
                    width: 5,
                    data: self.prim_params,
                },
            ));
        }
        columns.push((
            "sim.objects".into(),
            Column::F32 {
                width: OBJECT_SLOTS * OBJECT_VALUES,
                data: self.objects,
            },
        ));
        columns.push((
            "sim.hand".into(),
            Column::F32 {
                width: 5,
                data: self.hand,
            },
        ));
        columns.push((
            "sim.draw_rank".into(),
            Column::F32 {
                width: OBJECT_SLOTS,
                data: self.draw_ranks,
            },
        ));
        columns.push((
            "sim.start_ood".into(),
            Column::I64 {
                width: 1,
                data: vec![ood as i64; n],
            },
        ));
        EpisodeRecord {
            task,
            length: n,
            columns,
            videos: vec![(CAMERA.into(), self.frames)],
        }
    }
}

/// An agent wrapper that shows the recorder each observation before its action is applied.
struct Recording<'a> {
    inner: &'a mut dyn Agent,
    rec: &'a mut Recorder,
}

impl Agent for Recording<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn reset(&mut self, episode: &Episode) {
        self.inner.reset(episode)
    }
    fn act(&mut self, episode: &Episode) -> Option<Action> {
        let a = self.inner.act(episode)?;
        self.rec.observe(&episode.scene, &a);
        Some(a)
    }
    fn primitives(&self) -> &[reset_sim::PrimitiveOutcome] {
        self.inner.primitives()
    }
}

/// Records a robot episode frame by frame with exactly the features of the expert demos
/// (`demos_id`), for demo datasets made outside this crate (the Dynamics-DP baseline's
/// recovery demos): the same camera, robot state, action and `sim.*` columns, so that a
/// policy trainer can mix them with the human-free expert demos.
pub struct DemoRecorder(Recorder);

impl Default for DemoRecorder {
    fn default() -> Self {
        Self::new()
    }
}

impl DemoRecorder {
    pub fn new() -> Self {
        Self(Recorder::new())
    }

    /// Record the observation of `scene` and the action about to be applied to it (call
    /// before `scene.step(action)`).
    pub fn observe(&mut self, scene: &Scene, action: &Action) {
        self.0.observe(scene, action);
    }

    /// Run `agent` on `ep` like the demo generator does, recording every step.
    pub fn run_agent(
        &mut self,
        ep: &mut Episode,
        agent: &mut dyn Agent,
        opts: RunOptions,
    ) -> reset_sim::Result<EpisodeResult> {
        run_episode(
            ep,
            &mut Recording {
                inner: agent,
                rec: &mut self.0,
            },
            opts,
            |_, _| {},
        )
    }

    /// Frames recorded so far.
    pub fn frames(&self) -> usize {
        self.0.frames.len()
    }

    /// Close the episode as the demo generator does (a last frame with a "stay" action shows
    /// the outcome) and return it with the episode's instruction and OOD flag.
    pub fn finish(mut self, ep: &Episode) -> EpisodeRecord {
        let h = ep.scene.hand().pose;
        let stay = Action::new(h.x, h.y, h.theta, ep.scene.hand().grip());
        self.0.observe(&ep.scene, &stay);
        self.0.record(
            Source::DemosId,
            ep.instruction_text().to_string(),
            ep.spec.start.is_ood(),
        )
    }
}

/// The feature layout of the expert demos (what [`DemoRecorder`] records).
pub fn demo_spec() -> DatasetSpec {
    spec_for(Source::DemosId)
}

/// The object-state row of `scene` as stored in `sim.objects` ([`OBJECT_SLOTS`] ×
/// [`OBJECT_VALUES`]: kind id in [`ObjectKind::ALL`] or −1, x, y, θ, hidden, held).
pub fn object_state_row(scene: &Scene) -> Vec<f32> {
    object_slots(scene)
}

/// The episode specs of a source for a task: ID starts, or the test mix (OOD variants and ID
/// in the protocol's proportions), all from training seeds.
///
/// Human videos cycle through the OOD variants and, within each variant, through the task's
/// instructions, as a person filming a data set would: a multi-task score and flow generator
/// learn an instruction's variant from the videos of that pair, and left to the seeds serve's
/// 20 videos held only 2 of "serve banana" with its plate far. Within each (variant,
/// instruction) pair the person also spreads the starts over the table
/// ([`spread_seed`]).
pub fn episode_specs(source: Source, task: TaskId, n: usize, seed: u64) -> Vec<EpisodeSpec> {
    let variants = task.task().variants();
    let instructions = task.task().instructions().len();
    // Per (variant, instruction) pair, the start layouts of the human videos chosen so far.
    let mut chosen: std::collections::HashMap<(usize, usize), Vec<Vec<f32>>> =
        std::collections::HashMap::new();
    (0..n)
        .map(|i| {
            let mut s = training_seed(seed, source_name(source), task, i as u64);
            let start = match source {
                Source::DemosId | Source::Play => Start::Id,
                Source::Human => Start::Ood(variants[i % variants.len()].to_string()),
                // The test mix: 4 in 5 out of distribution (the protocol's 80:20), variants cycling.
                Source::DemosMix if i % 5 == 4 => Start::Id,
                Source::DemosMix => Start::Ood(variants[(i - i / 5) % variants.len()].to_string()),
            };
            if source == Source::Human {
                let wanted = (i / variants.len()) % instructions;
                let group = chosen.entry((i % variants.len(), wanted)).or_default();
                s = spread_seed(task, &start, s, wanted, group);
            }
            EpisodeSpec {
                task,
                start,
                seed: s,
            }
        })
        .collect()
}

/// How many start layouts a person filming human videos considers for each video.
const SPREAD_CANDIDATES: u64 = 16;

/// The seed, among `SPREAD_CANDIDATES` derived from `seed` (each with instruction `wanted`),
/// whose start lies farthest from the starts already `chosen` for the same variant and
/// instruction (greedy farthest-point sampling; the first video keeps `seed` itself), and
/// its layout appended to `chosen`.
///
/// Why: a person filming twenty videos puts the far plate in different places on purpose,
/// while five independent draws cluster. Left to the seeds, serve's five "serve burger"
/// videos with the plate far all had it in the middle or on the right of the table; the
/// score network had never seen the plate in the left corners and scored 11 of the
/// validation set's 40 far-plate starts, all there, as ready (below Ĉ) without rearranging.
fn spread_seed(
    task: TaskId,
    start: &Start,
    seed: u64,
    wanted: usize,
    chosen: &mut Vec<Vec<f32>>,
) -> u64 {
    let layout_of = |s: u64| {
        let spec = EpisodeSpec {
            task,
            start: start.clone(),
            seed: s,
        };
        Episode::build(&spec, Embodiment::Human)
            .ok()
            .map(|ep| start_layout(&ep.scene))
    };
    let first = seed_with_instruction(task, seed, wanted);
    let candidates = std::iter::once(first).chain(
        (1..SPREAD_CANDIDATES)
            .map(|k| seed_with_instruction(task, derive_seed(seed, "spread", k), wanted)),
    );
    let mut best: Option<(f32, u64, Vec<f32>)> = None;
    for s in candidates {
        if Episode::instruction_of(task, s) != wanted {
            continue;
        }
        let Some(layout) = layout_of(s) else { continue };
        if chosen.is_empty() {
            best = Some((0.0, s, layout));
            break;
        }
        let gap = chosen
            .iter()
            .map(|c| layout_distance(c, &layout))
            .fold(f32::INFINITY, f32::min);
        if best.as_ref().is_none_or(|b| gap > b.0) {
            best = Some((gap, s, layout));
        }
    }
    match best {
        Some((_, s, layout)) => {
            chosen.push(layout);
            s
        }
        None => first,
    }
}

/// A start's layout as a vector: every object's position (metres) and, for objects that
/// are not round, its heading as `5 cm · (cos nθ, sin nθ)`, with n the footprint's
/// rotational symmetry for squares (headings a quarter turn apart look the same) and 1 for
/// rods, whose two ends look different (a screwdriver's handle, a carrot's leaves) and
/// need opposite turns: with n = 2 a screwdriver at −101° and one at 79° were one layout,
/// and 13 of screwdriver_rack's 20 videos turned the same way.
fn start_layout(scene: &Scene) -> Vec<f32> {
    let mut v = Vec::new();
    for o in scene.objects() {
        v.extend([o.pose.x, o.pose.y]);
        let n = match o.kind.spec().symmetry {
            2 => 1,
            n => n,
        };
        if n > 0 {
            let a = n as f32 * o.pose.theta;
            v.extend([0.05 * a.cos(), 0.05 * a.sin()]);
        }
    }
    v
}

/// Euclidean distance between two layouts (over their common prefix: a task's variant adds
/// the same objects in the same order, so the lengths agree).
fn layout_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        .sqrt()
}

/// `seed` if its episode is given instruction `wanted`, else the first seed derived from it
/// that is (each draw has probability 1/instructions, so a few tries suffice).
fn seed_with_instruction(task: TaskId, seed: u64, wanted: usize) -> u64 {
    std::iter::once(seed)
        .chain((0..64).map(|k| derive_seed(seed, "instruction", k)))
        .find(|&s| Episode::instruction_of(task, s) == wanted)
        .unwrap_or(seed)
}

fn source_name(s: Source) -> &'static str {
    match s {
        Source::DemosId => "demo",
        Source::DemosMix => "demo_mix",
        Source::Human => "human",
        Source::Play => "play",
    }
}

/// Where a generated dataset records how it was made (`generator`, `amount` — episodes, or
/// minutes of play — and `seed`), so that a stale one is regenerated instead of reused.
const STAMP: &str = "meta/reset_generator.json";

fn stamp(source: Source, amount: f64, seed: u64) -> serde_json::Value {
    serde_json::json!({"generator": source.generator_version(), "amount": amount, "seed": seed})
}

/// The existing dataset at `dir` if it was generated as asked; a stale one (another
/// generator version, amount or seed) is removed so that it is generated again.
/// Datasets from before the stamp count as version 1 of the asked count and seed.
fn reuse(
    dir: &Path,
    source: Source,
    task: Option<TaskId>,
    amount: f64,
    seed: u64,
) -> Result<Option<DatasetReport>> {
    if !dir.exists() {
        return Ok(None);
    }
    let want = stamp(source, amount, seed);
    let found = match std::fs::read_to_string(dir.join(STAMP)) {
        Ok(text) => serde_json::from_str(&text).unwrap_or(serde_json::Value::Null),
        Err(_) => {
            let mut old = want.clone();
            old["generator"] = serde_json::json!(1);
            old
        }
    };
    let ds = match LeRobotDataset::open(dir) {
        Ok(ds) if found == want => ds,
        _ => {
            eprintln!("regenerating {} (stale or unreadable)", dir.display());
            std::fs::remove_dir_all(dir).map_err(|e| {
                GenError::Invalid(format!(
                    "{}: cannot remove the stale dataset: {e}",
                    dir.display()
                ))
            })?;
            return Ok(None);
        }
    };
    Ok(Some(DatasetReport {
        source,
        task,
        path: dir.to_path_buf(),
        episodes: ds.num_episodes(),
        frames: ds.num_frames(),
        bytes: reset_dataset::fsutil::dir_size(dir),
        agent_rate: None,
        reused: true,
    }))
}

/// Whether `source`'s dataset under `out` (for `task`) is there, complete and generated with
/// this `amount` (episodes, or minutes of play) and `seed`: what a later stage checks before
/// it reads data that another process generated. Changes nothing on disk.
pub fn is_generated(
    out: &Path,
    source: Source,
    task: Option<TaskId>,
    amount: f64,
    seed: u64,
) -> bool {
    let dir = source.dir(out, task);
    let found = std::fs::read_to_string(dir.join(STAMP))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    found == Some(stamp(source, amount, seed)) && LeRobotDataset::open(&dir).is_ok()
}

/// Record how the dataset at `dir` was generated (see [`STAMP`]), atomically.
fn write_stamp(dir: &Path, source: Source, amount: f64, seed: u64) -> Result<()> {
    let text = stamp(source, amount, seed).to_string();
    Ok(reset_dataset::fsutil::atomic_bytes(
        &dir.join(STAMP),
        text.as_bytes(),
    )?)
}

/// Generate the demos or human videos of one task. `tick` is called after every episode.
pub fn generate_task_source(
    out: &Path,
    source: Source,
    task: TaskId,
    n: usize,
    seed: u64,
    mut tick: impl FnMut(),
) -> Result<DatasetReport> {
    let dir = source.dir(out, Some(task));
    if let Some(r) = reuse(&dir, source, Some(task), n as f64, seed)? {
        return Ok(r);
    }
    let mut writer = LeRobotWriter::create(&dir, spec_for(source))?;
    let mut good = 0;
    for spec in episode_specs(source, task, n, seed) {
        let human = source == Source::Human;
        let mut ep = Episode::build(
            &spec,
            if human {
                Embodiment::Human
            } else {
                Embodiment::Robot
            },
        )?;
        let mut rec = Recorder::new();
        let (mut expert, mut person);
        let agent: &mut dyn Agent = if human {
            person = ScriptedAgent::human_for(&spec);
            &mut person
        } else {
            expert = ScriptedAgent::expert();
            &mut expert
        };
        let opts = RunOptions {
            stop_on_success: !human,
            max_steps: None,
        };
        let res = run_episode(
            &mut ep,
            &mut Recording {
                inner: agent,
                rec: &mut rec,
            },
            opts,
            |_, _| {},
        )?;
        good += if human {
            res.in_distribution
        } else {
            res.success
        } as usize;
        // The final observation, with a "stay" action, so the last frame shows the outcome.
        let h = ep.scene.hand().pose;
        let stay = Action::new(h.x, h.y, h.theta, ep.scene.hand().grip());
        rec.observe(&ep.scene, &stay);
        writer.add_episode(&rec.record(
            source,
            ep.instruction_text().to_string(),
            spec.start.is_ood(),
        ))?;
        tick();
    }
    let s = writer.finish()?;
    write_stamp(&dir, source, n as f64, seed)?;
    Ok(DatasetReport {
        source,
        task: Some(task),
        path: dir,
        episodes: s.episodes,
        frames: s.frames,
        bytes: s.bytes,
        agent_rate: Some(good as f64 / n.max(1) as f64),
        reused: false,
    })
}

/// Generate `minutes` of simulated robot play. `tick` is called after every episode.
pub fn generate_play(
    out: &Path,
    minutes: f32,
    seed: u64,
    mut tick: impl FnMut(),
) -> Result<DatasetReport> {
    let dir = Source::Play.dir(out, None);
    if let Some(r) = reuse(&dir, Source::Play, None, minutes as f64, seed)? {
        return Ok(r);
    }
    let total = (minutes.max(0.0) * 60.0 * 10.0).round() as usize;
    let episodes = total.div_ceil(PLAY_EPISODE_STEPS).max(1);
    let mut writer = LeRobotWriter::create(&dir, spec_for(Source::Play))?;
    let mut remaining = total.max(1);
    for e in 0..episodes {
        let steps = remaining.min(PLAY_EPISODE_STEPS);
        remaining -= steps;
        let mut scene =
            play::play_scene(&mut SimRng::new(derive_seed(seed, "play/scene", e as u64)));
        let mut agent = PlayAgent::new(derive_seed(seed, "play/agent", e as u64));
        let mut rec = Recorder::new();
        let mut primitive = -1i64;
        let mut current: Option<reset_sim::Primitive> = None;
        for _ in 0..steps {
            let h = scene.hand().pose;
            let action = agent.act_on(&scene).unwrap_or(Action::new(
                h.x,
                h.y,
                h.theta,
                reset_sim::Grip::Open,
            ));
            if agent.current_primitive() != current {
                current = agent.current_primitive();
                primitive += 1;
            }
            rec.observe(&scene, &action);
            match current {
                Some(p) => {
                    rec.prim_index.push(primitive);
                    rec.prim_class.push(p.class().index() as i64);
                    rec.prim_params.extend(p.params());
                }
                None => {
                    rec.prim_index.push(-1);
                    rec.prim_class.push(-1);
                    rec.prim_params.extend([0.0; 5]);
                }
            }
            scene.step(&action)?;
        }
        if current.is_some() {
            // The episode ended in the middle of a primitive: its log would name a primitive
            // that the frames never finish (on the default play before, 9 of the 19 clips
            // that moved nothing were such), so its frames are recorded as between primitives.
            rec.unmark_last_primitive(primitive);
        }
        writer.add_episode(&rec.record(Source::Play, "play".into(), false))?;
        tick();
    }
    let s = writer.finish()?;
    write_stamp(&dir, Source::Play, minutes as f64, seed)?;
    Ok(DatasetReport {
        source: Source::Play,
        task: None,
        path: dir,
        episodes: s.episodes,
        frames: s.frames,
        bytes: s.bytes,
        agent_rate: None,
        reused: false,
    })
}
