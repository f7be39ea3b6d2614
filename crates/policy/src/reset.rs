//! The rearrange-then-act controller (paper Figure 3): score the observation; while the score
//! is above the task's threshold Ĉ (at most K times, default 3), propose a primitive, execute
//! it, observe again; then hand over to the base policy.
//!
//! Two proposers share the loop:
//! - ReSET: the flow generator `g` predicts how a person would move the objects (the 20×20
//!   query grid's relative flow) and the reduction policy `π′` maps that flow (+ image) to a
//!   primitive;
//! - ReSET-Naive: one network maps the image to a primitive directly.
//!
//! Positions: the networks predict primitive positions on the table (metres). With
//! [`Grounding::Flow`] the ReSET proposer instead grounds them in the predicted flow: the
//! points the flow moves are mapped from pixels to the table through the camera model, the
//! start is where they are, the end where the flow carries them, and a rotation's or a
//! pick-and-place's turn is a rigid fit of the moved points; the reduction policy still
//! chooses the class. Which is better is measured, not assumed (see the README).
//!
//! A pick-and-place leaves as [`Command::PickPlaceTurn`]: its angle is a turn of the wrist
//! (what play's labels hold), which the skill library turns into the final heading it needs.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use burn::tensor::{Device, Int, Tensor, TensorData};
use reset_encoders::cnn::SimCnnEncoder;
use reset_encoders::{frames_from_rgb8, Encoder};
use reset_models::flow_generator::{FlowGenerator, FlowGeneratorConfig};
use reset_models::naive::{NaiveConfig, NaivePolicy};
use reset_models::reduction::{ReductionConfig, ReductionOutput, ReductionPolicy};
use reset_models::score::{ScoreConfig, ScoreNet};
use reset_nn::Init;
use reset_render::Camera;
use reset_sim::{Action, Embodiment, Grip, Manipulator, Primitive, PrimitiveClass};
use reset_tracks::augment::GridShift;
use reset_tracks::flow::ZERO_BELOW_PX;

use crate::checkpoint::load_model;
use crate::error::{PolicyError, Result};
use crate::harness::RolloutEvent;
use crate::policy::{Command, Observation, Policy};
use crate::task::TaskName;

/// Where the ReSET proposer takes primitive positions from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Grounding {
    /// The reduction policy's predicted parameters, as the paper.
    Network,
    /// The predicted flow's moved points, through the camera model.
    Flow,
    /// As `Flow`, with the grasp (pick-and-place) and press (rotate) points snapped onto the
    /// object the observation shows there ([`crate::grasp`]).
    FlowSnap,
}

impl FromStr for Grounding {
    type Err = PolicyError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "network" => Ok(Self::Network),
            "flow" => Ok(Self::Flow),
            "flow-snap" => Ok(Self::FlowSnap),
            _ => Err(PolicyError::Config(format!(
                "unknown grounding `{s}` (valid: network, flow, flow-snap)"
            ))),
        }
    }
}

/// Pixels a point must travel in the predicted flow to count as moved (2 cm at 224 px).
const MOVED_PX: f32 = 2.0 * 224.0 / 60.0;
/// A point turning with an object moves more than this (pixels) over the flow.
const TURNING_PX: f32 = 1.5;

/// How primitives are proposed.
pub enum Proposer {
    Flow {
        // Boxed, as the naive network is: the variants' networks differ much in size.
        generator: Box<FlowGenerator>,
        /// More generators of the task, trained from other seeds (`RUNS/TASK/flow-2`, …):
        /// their flows for the grid and two shifted copies only add turn readings (see
        /// [`is_member_shift`]).
        turn_members: Vec<FlowGenerator>,
        /// The instruction texts the generator was trained with (empty: unconditioned).
        instructions: Vec<String>,
        reduction: Box<ReductionPolicy>,
        grounding: Grounding,
    },
    Naive(Box<NaivePolicy>),
}

/// The trained networks of one task.
pub struct ResetNetworks {
    pub task: TaskName,
    /// The task's instructions, in the order an observation's `instruction` indexes: the
    /// simulator's list, or for a task of one's own the one its score network was trained on.
    pub instructions: Vec<String>,
    pub encoder: SimCnnEncoder,
    pub score: ScoreNet,
    /// The instruction texts the score network was trained with (empty: unconditioned).
    pub score_instructions: Vec<String>,
    /// Ĉ: the scene is ready when the score is at or below it.
    pub threshold: f32,
    /// A rotation read from the flow is scaled by this before it is made (1: as read). For
    /// calibrating a generator whose turns run long or short, chosen on starts that are not
    /// the ones reported (`eval --turn-gain`).
    pub turn_gain: f32,
    pub proposer: Proposer,
    device: Device,
}

/// A primitive proposal with what led to it.
#[derive(Debug, Clone)]
pub struct Proposal {
    pub primitive: Primitive,
    /// The predicted flow `[T][400]` (px), for the ReSET proposer.
    pub flow: Option<Vec<Vec<[f32; 2]>>>,
    /// The group of points the flow moves most, before and after (table, m).
    pub group: Option<GroupMotion>,
}

/// Only the instructions a network was trained with (more than one) condition it; a single
/// one is the single-task case.
fn conditioning(instructions: Vec<String>) -> Vec<String> {
    if instructions.len() > 1 {
        instructions
    } else {
        Vec::new()
    }
}

impl ResetNetworks {
    /// Load the score network of `score_dir`, the encoder at `encoder_path` and a proposer.
    pub fn load(
        task: &TaskName,
        encoder_path: &Path,
        score_dir: &Path,
        proposer: ProposerPaths<'_>,
        device: &Device,
    ) -> Result<Self> {
        let encoder = SimCnnEncoder::load(encoder_path, device).map_err(|e| PolicyError::File {
            path: encoder_path.to_path_buf(),
            message: e.to_string(),
        })?;
        let (score, _, info) = load_model(score_dir, "score network", |c: &ScoreConfig| {
            c.init(&mut Init::new(device, 0))
        })?;
        let threshold = info.state["threshold"]
            .as_f64()
            .ok_or_else(|| PolicyError::File {
                path: score_dir.to_path_buf(),
                message: "the score checkpoint stores no threshold".into(),
            })? as f32;
        check_task(score_dir, &info.state, task)?;
        check_encoder(score_dir, &info.state, &encoder)?;
        let instructions = task_instructions(score_dir, &info.state, task)?;
        let score_instructions = conditioning(crate::checkpoint::stored_instructions(&info.state));
        let proposer = match proposer {
            ProposerPaths::Flow {
                flow_dir,
                member_dirs,
                reduction_dir,
                grounding,
            } => {
                let load_generator = |dir: &Path| -> Result<(FlowGenerator, Vec<String>)> {
                    let (generator, _, finfo) =
                        load_model(dir, "flow generator", |c: &FlowGeneratorConfig| {
                            c.init(&mut Init::new(device, 0))
                        })?;
                    check_task(dir, &finfo.state, task)?;
                    check_encoder(dir, &finfo.state, &encoder)?;
                    Ok((
                        generator,
                        crate::checkpoint::stored_instructions(&finfo.state),
                    ))
                };
                let (generator, flow_instructions) = load_generator(flow_dir)?;
                let mut turn_members = Vec::new();
                for dir in member_dirs {
                    let (member, texts) = load_generator(dir)?;
                    // The members are fed the generator's instruction ids.
                    if texts != flow_instructions {
                        return Err(PolicyError::File {
                            path: dir.clone(),
                            message: format!(
                                "trained with the instructions {texts:?}, but the flow \
                                 generator of {} with {flow_instructions:?}",
                                flow_dir.display()
                            ),
                        });
                    }
                    turn_members.push(member);
                }
                let (reduction, _, rinfo) =
                    load_model(reduction_dir, "reduction policy", |c: &ReductionConfig| {
                        c.init(&mut Init::new(device, 0))
                    })?;
                check_encoder(reduction_dir, &rinfo.state, &encoder)?;
                Proposer::Flow {
                    generator: Box::new(generator),
                    turn_members,
                    instructions: conditioning(flow_instructions),
                    reduction: Box::new(reduction),
                    grounding,
                }
            }
            ProposerPaths::Naive { naive_dir } => {
                let (net, _, ninfo) = load_model(naive_dir, "ReSET-Naive", |c: &NaiveConfig| {
                    c.init(&mut Init::new(device, 0))
                })?;
                check_task(naive_dir, &ninfo.state, task)?;
                check_encoder(naive_dir, &ninfo.state, &encoder)?;
                Proposer::Naive(Box::new(net))
            }
        };
        Ok(Self {
            task: task.clone(),
            instructions,
            encoder,
            score,
            score_instructions,
            threshold,
            turn_gain: 1.0,
            proposer,
            device: device.clone(),
        })
    }

    /// The encoder's patch grid of one observation: `[1, 20, 20, C]`.
    pub fn encode(&self, obs: &Observation) -> Result<Tensor<4>> {
        let bad = |e: reset_encoders::EncoderError| PolicyError::Config(e.to_string());
        let frames = frames_from_rgb8(
            &obs.rgb,
            1,
            obs.height as usize,
            obs.width as usize,
            &self.device,
        )
        .map_err(bad)?;
        self.encoder.encode(frames).map_err(bad)
    }

    /// The id tensor `[1]` of `obs`'s instruction among `instructions` (those a network of
    /// `what` was trained with; `None` if it is unconditioned).
    fn instruction_id(
        &self,
        instructions: &[String],
        obs: &Observation,
        what: &str,
    ) -> Result<Option<Tensor<1, Int>>> {
        if instructions.is_empty() {
            return Ok(None);
        }
        let text = self
            .instructions
            .get(obs.instruction)
            .map(String::as_str)
            .unwrap_or("");
        let id = instructions.iter().position(|t| t == text).ok_or_else(|| {
            PolicyError::Config(format!(
                "{}: the {what} was not trained on the instruction `{text}`",
                self.task.name()
            ))
        })?;
        Ok(Some(Tensor::<1, Int>::from_data(
            TensorData::new(vec![id as i64], [1]),
            &self.device,
        )))
    }

    /// The scene score of a patch grid (of observation `obs`, whose instruction conditions
    /// the score in the multi-task case).
    pub fn score(&self, grid: Tensor<4>, obs: &Observation) -> Result<f32> {
        let ids = self.instruction_id(&self.score_instructions, obs, "score network")?;
        let v = first(
            self.score
                .forward(grid, ids)
                .into_data()
                .try_to_vec::<f32>(),
        )?;
        finite(v, "scene score")
    }

    /// Propose the next primitive for the scene of `grid` (observation `obs`), of the most
    /// likely class not in `skip` (the controller
    /// skips classes whose primitive changed nothing earlier in the episode).
    pub fn propose(&self, grid: Tensor<4>, obs: &Observation, skip: &[usize]) -> Result<Proposal> {
        match &self.proposer {
            Proposer::Naive(net) => {
                let out = net.forward(grid);
                Ok(Proposal {
                    primitive: decode(out, skip, ParamFrame::Table)?,
                    flow: None,
                    group: None,
                })
            }
            Proposer::Flow {
                generator,
                turn_members,
                instructions,
                reduction,
                grounding,
            } => {
                let ids = self.instruction_id(instructions, obs, "flow generator")?;
                // The generator's flows for the patch grid as observed and moved by up to
                // SHIFT_REACH cells each way (the observed one first; one batch), each with the
                // reduction policy's reading of it. The class is their vote; the positions
                // are the observed flow's; a turn is the median of their turns and the turn
                // members' (the other seeds' generators).
                let shifted = shifted_grids(&grid)?;
                let batch = shifted.len();
                // One instruction id per grid, [9].
                let ids = ids.map(|id| id.repeat_dim(0, batch));
                // The members' grids: the observed one and a cell up and down.
                let member_grids: Vec<Tensor<4>> = shifted
                    .iter()
                    .zip(GridShift::within(SHIFT_REACH))
                    .filter(|(_, sh)| is_member_shift(sh))
                    .map(|(g, _)| g.clone())
                    .collect();
                // [9, G, G, C] → flows [9 · T · N · 2], then each grid's flow `[T][N]` (px).
                let grids = Tensor::cat(shifted, 0);
                let (values, [t, n]) = generated_flows(generator, grids.clone(), ids.clone())?;
                let mut flows = per_grid(&values, t, n);
                let flow =
                    Tensor::<4>::from_data(TensorData::new(values, [batch, t, n, 2]), &self.device);
                let keep = Tensor::<1>::ones([batch], &self.device);
                let (logits, params) = read_outputs(reduction.forward(flow, grids, keep), batch)?;
                let class = voted_class(&logits.chunks_exact(3).collect::<Vec<_>>(), skip);
                let frame = ParamFrame::of(reduction, obs.width, obs.height);
                let decoded =
                    Primitive::from_params(PrimitiveClass::ALL[class], frame.to_table(params));
                let dxy = flows.swap_remove(0);
                let (grounded, group) =
                    ground_in_flow_with_group(decoded, &dxy, obs.width, obs.height);
                // (Not with the network's own parameters: a turn read over shifted grids is
                // the flow's, whatever the network makes of it.)
                let reads_turn = matches!(grounded, Primitive::Rotate { .. })
                    && !matches!(grounding, Grounding::Network);
                // The members' flows, for the turn's readings only: run only when there is a
                // turn to read (the same primitive as running them always, sooner).
                let mut member_flows = Vec::new();
                if reads_turn && !turn_members.is_empty() {
                    let count = member_grids.len();
                    let member_grids = Tensor::cat(member_grids, 0);
                    let member_ids = ids.map(|id| id.narrow(0, 0, count));
                    for member in turn_members {
                        let (v, _) =
                            generated_flows(member, member_grids.clone(), member_ids.clone())?;
                        member_flows.extend(per_grid(&v, t, n));
                    }
                }
                let grounded = match grounded {
                    Primitive::Rotate { at, delta } if reads_turn => {
                        let readings = flows
                            .iter()
                            .chain(&member_flows)
                            .map(|f| ground_in_flow(decoded, f, obs.width, obs.height));
                        Primitive::Rotate {
                            at,
                            delta: self.turn_gain * median_turn(delta, readings),
                        }
                    }
                    other => other,
                };
                let primitive = match grounding {
                    Grounding::Network => decoded,
                    Grounding::Flow => grounded,
                    Grounding::FlowSnap => {
                        let grid = (n as f32).sqrt().round().max(1.0);
                        crate::grasp::snap_primitive(grounded, obs, obs.width as f32 / grid, group)
                    }
                };
                Ok(Proposal {
                    primitive,
                    flow: Some(dxy),
                    group,
                })
            }
        }
    }
}

/// Which networks propose primitives, by run directory.
pub enum ProposerPaths<'a> {
    Flow {
        flow_dir: &'a Path,
        /// Generators of the same task from other seeds, which add turn readings (may be
        /// empty).
        member_dirs: &'a [PathBuf],
        reduction_dir: &'a Path,
        grounding: Grounding,
    },
    Naive {
        naive_dir: &'a Path,
    },
}

fn check_task(dir: &Path, state: &serde_json::Value, task: &TaskName) -> Result<()> {
    match state["task"].as_str() {
        Some(t) if t != task.name() => Err(PolicyError::File {
            path: dir.to_path_buf(),
            message: format!("trained for task {t}, not {}", task.name()),
        }),
        _ => Ok(()),
    }
}

/// The task's instruction list: the simulator's for its tasks; for a task of one's own, the
/// list its score network stored (`task_instructions`, the distinct instructions of its human
/// videos in order of first appearance), without which an observation's index means nothing.
fn task_instructions(
    dir: &Path,
    state: &serde_json::Value,
    task: &TaskName,
) -> Result<Vec<String>> {
    if let Some(list) = task.sim_instructions() {
        return Ok(list);
    }
    let stored = crate::checkpoint::stored_strings(state, "task_instructions");
    if stored.is_empty() {
        return Err(PolicyError::File {
            path: dir.to_path_buf(),
            message: format!(
                "stores no task_instructions, which a task of one's own (`{}`) takes its \
                 instruction list from (retrain it with `reset-il train score`)",
                task.name()
            ),
        });
    }
    Ok(stored)
}

fn check_encoder(dir: &Path, state: &serde_json::Value, encoder: &SimCnnEncoder) -> Result<()> {
    match state["encoder_weights"].as_str() {
        Some(h) if h != encoder.weight_hash() => Err(PolicyError::File {
            path: dir.to_path_buf(),
            message: format!(
                "trained on encoder weights {h}, but the encoder given has {} (retrain, or pass the encoder it was trained with)",
                encoder.weight_hash()
            ),
        }),
        _ => Ok(()),
    }
}

fn first(v: std::result::Result<Vec<f32>, burn::tensor::DataError>) -> Result<f32> {
    v.ok()
        .and_then(|v| v.first().copied())
        .ok_or_else(|| PolicyError::NonFinite("empty network output".into()))
}

fn finite(v: f32, what: &str) -> Result<f32> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(PolicyError::NonFinite(format!("non-finite {what}")))
    }
}

/// Class logits + normalised parameters of a batch of one → a primitive in table units, of
/// the most likely class not in `skip`; `frame` says what the parameters are in.
fn decode(out: ReductionOutput, skip: &[usize], frame: ParamFrame) -> Result<Primitive> {
    let (logits, params) = read_output(out)?;
    let class = best_class(&logits, skip);
    Ok(Primitive::from_params(
        PrimitiveClass::ALL[class],
        frame.to_table(params),
    ))
}

/// A primitive network's class logits and five parameters on the host, checked.
fn read_output(out: ReductionOutput) -> Result<(Vec<f32>, [f32; 5])> {
    read_outputs(out, 1)
}

/// A primitive network's output for a batch of `batch`, checked: every row's three class
/// logits (`batch × 3`, row-major) and the first row's five parameters.
fn read_outputs(out: ReductionOutput, batch: usize) -> Result<(Vec<f32>, [f32; 5])> {
    let (logits, params) = out.into_vecs();
    if logits.len() != 3 * batch
        || params.len() != 5 * batch
        || logits.iter().chain(&params).any(|v| !v.is_finite())
    {
        return Err(PolicyError::NonFinite(
            "the primitive network produced a non-finite or mis-shaped output".into(),
        ));
    }
    let mut p = [0.0f32; 5];
    p.copy_from_slice(&params[..5]);
    Ok((logits, p))
}

/// The class (not in `skip`) with the most probability summed over several readings' logits
/// (a soft vote: each row's softmax).
///
/// Why: the reduction policy reads each of the nine shifted grids' flows (see
/// [`shifted_grids`]), and which primitive a flow asks for does not depend on where in the
/// frame it lies, but one reading may tip over: on serve's far plates 11 of 80 first
/// primitives lifted the burger off its plate instead of dragging the plate (`out/bench/v25`'s
/// runs, extended set). Voted, without the base policy (extended / validation, three
/// reduction trainings on the same play): serve 87.5 / 88.75, 95 / 95, 91.25 / 97.5% →
/// 95 / 96.25, 95 / 96.25, 95 / 97.5%; screwdriver_rack 82.5 / 81.25, 80 / 77.5, 82.5 /
/// 78.75% → 85 / 82.5, 86.25 / 82.5, 86.25 / 81.25%; carrot_bowl and reveal_block the same
/// on every start set.
fn voted_class(logits: &[&[f32]], skip: &[usize]) -> usize {
    let mut mass = vec![0.0f32; logits.first().map_or(0, |l| l.len())];
    for row in logits {
        let top = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let e: Vec<f32> = row.iter().map(|v| (v - top).exp()).collect();
        let z: f32 = e.iter().sum();
        for (m, v) in mass.iter_mut().zip(e) {
            *m += v / z;
        }
    }
    best_class(&mass, skip)
}

/// What a primitive network's five normalised parameters are in: table units (metres / 0.3,
/// radians / π: ReSET-Naive, and reduction policies saved before
/// [`ReductionConfig::image_params`]) or image units of a `width × height` frame (`px /
/// (side / 2) − 1`, x right, y down; a turn in the image plane / π), which map to the table
/// through the camera model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamFrame {
    /// Metres / 0.3 and radians / π on the table.
    Table,
    /// Image units of a frame of this many pixels.
    Image { width: u32, height: u32 },
}

impl ParamFrame {
    /// The frame a reduction policy's parameters are in, for observations `width × height`.
    pub fn of(policy: &ReductionPolicy, width: u32, height: u32) -> Self {
        if policy.image_params() {
            Self::Image { width, height }
        } else {
            Self::Table
        }
    }

    /// Normalised parameters in this frame → table units (metres, radians).
    pub fn to_table(self, p: [f32; 5]) -> [f32; 5] {
        match self {
            Self::Table => ReductionPolicy::denormalize_params(p),
            Self::Image { width, height } => {
                let camera = Camera::new(width, height);
                let (hw, hh) = (width as f32 / 2.0, height as f32 / 2.0);
                let (sx, sy) = camera.pixel_to_world((p[0] + 1.0) * hw, (p[1] + 1.0) * hh);
                let (ex, ey) = camera.pixel_to_world((p[2] + 1.0) * hw, (p[3] + 1.0) * hh);
                let turn = p[4] * std::f32::consts::PI;
                [sx, sy, ex, ey, if mirrors(&camera) { -turn } else { turn }]
            }
        }
    }

    /// Table-unit parameters → this frame's normalised ones (the inverse of
    /// [`ParamFrame::to_table`]: training targets).
    pub fn from_table(self, p: [f32; 5]) -> [f32; 5] {
        match self {
            Self::Table => ReductionPolicy::normalize_params(p),
            Self::Image { width, height } => {
                let camera = Camera::new(width, height);
                let (hw, hh) = (width as f32 / 2.0, height as f32 / 2.0);
                let (su, sv) = camera.world_to_pixel(p[0], p[1]);
                let (eu, ev) = camera.world_to_pixel(p[2], p[3]);
                let turn = if mirrors(&camera) { -p[4] } else { p[4] };
                [
                    su / hw - 1.0,
                    sv / hh - 1.0,
                    eu / hw - 1.0,
                    ev / hh - 1.0,
                    turn / std::f32::consts::PI,
                ]
            }
        }
    }
}

/// Does the camera's pixel → table map mirror (the image's rows run against the table's y),
/// so that a turn counter-clockwise on the table is clockwise in the image?
fn mirrors(camera: &Camera) -> bool {
    let (x0, y0) = camera.pixel_to_world(0.0, 0.0);
    let (x1, y1) = camera.pixel_to_world(1.0, 0.0);
    let (x2, y2) = camera.pixel_to_world(0.0, 1.0);
    (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0) < 0.0
}

/// The command for a proposed primitive. The reduction policy's pick-and-place angle is the
/// object's turn (what play's log shows: the gripper's heading from grasp to release), not the
/// heading [`Primitive::PickPlace`] sets, so it goes to the skill library as a turn of the
/// wrist ([`Command::PickPlaceTurn`]). Until 2026-12-23 it went as the final heading: every
/// pick-and-place set the object down at a heading equal to the predicted turn.
pub fn skill_command(primitive: Primitive) -> Command {
    match primitive {
        Primitive::PickPlace { pick, place, theta } => Command::PickPlaceTurn {
            pick,
            place,
            turn: theta,
        },
        other => Command::Primitive(other),
    }
}

/// Replace a primitive's positions by the predicted flow's: the start is the centroid of the
/// moved points (the connected group of them that moves most), the end that centroid carried by their mean total displacement (mapped to the
/// table through the camera model). The class and the rotation stay the network's. When the
/// flow moves nothing, the primitive is unchanged.
pub fn ground_in_flow(
    primitive: Primitive,
    dxy: &[Vec<[f32; 2]>],
    width: u32,
    height: u32,
) -> Primitive {
    ground_in_flow_with_group(primitive, dxy, width, height).0
}

/// How the predicted flow moves its strongest group (table, m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroupMotion {
    /// The group's centroid before the flow...
    pub start: [f32; 2],
    /// ...and after it.
    pub end: [f32; 2],
    /// Where the points that move *with* the group (every grid point whose displacement is
    /// the group's, within [`CO_MOVING_SHARE`] of its length or a pixel, connected to it or
    /// not) end, on average: the place the flow sends the object to. See
    /// [`co_moving_end`].
    pub lands: [f32; 2],
}

/// [`ground_in_flow`], with the moved group's centroid before and after the flow (`None`
/// when the flow moves nothing).
pub fn ground_in_flow_with_group(
    primitive: Primitive,
    dxy: &[Vec<[f32; 2]>],
    width: u32,
    height: u32,
) -> (Primitive, Option<GroupMotion>) {
    let n = dxy.first().map_or(0, Vec::len);
    let grid = (n as f64).sqrt().round() as usize;
    if grid * grid != n || n == 0 {
        return (primitive, None);
    }
    let camera = Camera::new(width, height);
    let total: Vec<[f32; 2]> = (0..n)
        .map(|p| {
            dxy.iter()
                .fold([0.0, 0.0], |a, step| [a[0] + step[p][0], a[1] + step[p][1]])
        })
        .collect();
    let is_moved: Vec<bool> = (0..n)
        .map(|p| total[p][0].hypot(total[p][1]) > MOVED_PX)
        .collect();
    let moved = strongest_component(&is_moved, &total, grid);
    if moved.is_empty() {
        return (primitive, None);
    }
    // Grid query pixel of point p (row-major, cell centres), as reset_tracks::grid_queries.
    let (cw, ch) = (width as f32 / grid as f32, height as f32 / grid as f32);
    let query = |p: usize| {
        [
            ((p % grid) as f32 + 0.5) * cw,
            ((p / grid) as f32 + 0.5) * ch,
        ]
    };
    let k = moved.len() as f32;
    let (mut su, mut sv, mut du, mut dv) = (0.0, 0.0, 0.0, 0.0);
    for &p in &moved {
        let q = query(p);
        su += q[0];
        sv += q[1];
        du += total[p][0];
        dv += total[p][1];
    }
    let (u0, v0) = (su / k, sv / k);
    let (x0, y0) = camera.pixel_to_world(u0, v0);
    let (x1, y1) = camera.pixel_to_world(u0 + du / k, v0 + dv / k);
    let lands = co_moving_end(&total, [du / k, dv / k], query).map_or([x1, y1], |l| {
        let (x, y) = camera.pixel_to_world(l[0], l[1]);
        [x, y]
    });
    let group = Some(GroupMotion {
        start: [x0, y0],
        end: [x1, y1],
        lands,
    });
    let grounded = match primitive {
        // The turn too is the flow's: the same weighted rigid fit as a rotation's, over the
        // moved group (a predicted lift that turns nothing fits a turn near zero).
        Primitive::PickPlace { theta, .. } => Primitive::PickPlace {
            pick: [x0, y0],
            place: [x1, y1],
            theta: flow_rotation(&moved, &total, query, &camera).unwrap_or(theta),
        },
        Primitive::PushPull { .. } => {
            // Drag by the group's rim: at its centre the gripper would press on whatever
            // rests there (the food on a plate that moves with it) and drag that instead.
            // A rim point may be a stray point beside the object, so press a quarter of a
            // cell in from it, towards the centre (the grasp snap then puts a start still off
            // the object onto it). Half a cell, as before 2026-12-20, pressed on the burger
            // of a plate (radius 7 cm, burger 3.5 cm) and dragged it off: serve's OOD success
            // 36% → 42.5% with a quarter, the other tasks within two episodes.
            let rim = rim_point(&moved, grid, [u0, v0], query);
            let (cu, cv) = (u0 - rim[0], v0 - rim[1]);
            let len = cu.hypot(cv);
            let inward = if len > 1e-3 {
                (0.25 * cw).min(len) / len
            } else {
                0.0
            };
            let rim = [rim[0] + cu * inward, rim[1] + cv * inward];
            let (xs, ys) = camera.pixel_to_world(rim[0], rim[1]);
            let (xe, ye) = camera.pixel_to_world(rim[0] + du / k, rim[1] + dv / k);
            Primitive::PushPull {
                start: [xs, ys],
                end: [xe, ye],
            }
        }
        Primitive::Rotate { delta, .. } => {
            // Points near the turning centre move little: a 2 cm threshold splits a turned
            // screwdriver into its two ends, so a turn takes the group moving > 1.5 px.
            let is_turning: Vec<bool> = (0..n)
                .map(|p| total[p][0].hypot(total[p][1]) > TURNING_PX)
                .collect();
            let turning = strongest_component(&is_turning, &total, grid);
            let k = turning.len().max(1) as f32;
            let (su, sv) = turning.iter().fold((0.0, 0.0), |(su, sv), &p| {
                let q = query(p);
                (su + q[0], sv + q[1])
            });
            // Press at the group's centre, or, where no member is within a grid cell of it
            // (a bent group: a screwdriver 2 cm wide turned about one end), on the member
            // nearest it, so that there is something to press.
            let centre = [su / k, sv / k];
            let nearest = nearest_to(turning.iter().map(|&p| query(p)), centre).unwrap_or(centre);
            let press =
                if (nearest[0] - centre[0]).hypot(nearest[1] - centre[1]) <= cw.max(ch) * 1.01 {
                    centre
                } else {
                    nearest
                };
            let (x, y) = camera.pixel_to_world(press[0], press[1]);
            Primitive::Rotate {
                at: [x, y],
                delta: chord_rotation(&turning, &total, query, &camera)
                    .or_else(|| flow_rotation(&turning, &total, query, &camera))
                    .unwrap_or(delta),
            }
        }
    };
    (grounded, group)
}

/// A point moves with a group when its displacement differs from the group's by at most this
/// share of the group's displacement (or a pixel, whichever is more).
pub const CO_MOVING_SHARE: f32 = 0.1;

/// Where the points moving with a group of mean displacement `group` (px) end, on average
/// (pixels): each grid point whose total displacement (`total`) is the group's within
/// [`CO_MOVING_SHARE`] of its length, wherever it lies; `None` when no point does (a group
/// whose own members' displacements spread wider: a turn).
///
/// Why not the group's own end: the flow generator's group head moves its members as one, by
/// the displacement that takes *all* members' centroid to the place it chose, and it can count
/// a second object among the members. On serve's far plates it often took the other plate
/// too, so that the requested plate's points, the strongest group, moved by a displacement
/// aimed at a point between the two plates: the plate was dragged to 4–6 cm beyond its spot,
/// where the anchor wants 4 cm (8 of the 15 failures on the validation set, `out/bench/v20`'s
/// runs). The members' centroid, the other plate included, does end at the place.
fn co_moving_end(
    total: &[[f32; 2]],
    group: [f32; 2],
    query: impl Fn(usize) -> [f32; 2],
) -> Option<[f32; 2]> {
    let tol = (CO_MOVING_SHARE * group[0].hypot(group[1])).max(1.0);
    let (mut su, mut sv, mut k) = (0.0, 0.0, 0usize);
    for (p, d) in total.iter().enumerate() {
        if (d[0] - group[0]).hypot(d[1] - group[1]) <= tol {
            let q = query(p);
            su += q[0] + d[0];
            sv += q[1] + d[1];
            k += 1;
        }
    }
    (k > 0).then(|| [su / k as f32, sv / k as f32])
}

/// The rotation (radians, on the table) that best carries the moved points' start positions
/// to their ends, by a least-squares rigid fit of the centred point sets (2-D Procrustes),
/// each point weighted by its squared displacement; `None` when the points are too few or
/// too close together to say.
///
/// Why the weights: for a true rigid motion any positive weights give the same, exact angle,
/// but a predicted flow also moves points around the object a little and in no coherent
/// direction (the group takes every point moving more than 1.5 px), and unweighted those
/// stray points, far from the centre, pulled the fitted turn down. On the validation set's 80
/// rotated screwdrivers, with a flow generator that turns them the right way, the unweighted
/// fit gave a median 0.33 of the needed turn, weights |d| 0.66 and |d|² 0.85, where the four
/// most-moved points alone give 0.86.
fn flow_rotation(
    moved: &[usize],
    total: &[[f32; 2]],
    query: impl Fn(usize) -> [f32; 2],
    camera: &Camera,
) -> Option<f32> {
    let (points, weight) = table_points(moved, total, query, camera)?;
    let (ca, cb) = (
        weighted_mean(&points, weight, |w| w.0),
        weighted_mean(&points, weight, |w| w.1),
    );
    let (mut dot, mut cross, mut spread) = (0.0f32, 0.0f32, 0.0f32);
    for (a, b, w) in &points {
        let (ax, ay) = (a.0 - ca.0, a.1 - ca.1);
        let (bx, by) = (b.0 - cb.0, b.1 - cb.1);
        dot += w * (ax * bx + ay * by);
        cross += w * (ax * by - ay * bx);
        spread += w * (ax * ax + ay * ay);
    }
    // Points within a centimetre of their centre carry no usable direction.
    (spread / weight > 1e-4).then(|| cross.atan2(dot))
}

/// Whether a turn member reads the grid shifted by `shift`: the observed grid and the two
/// moved a cell up and down. Why three of the nine: on screwdriver_rack (v26's generator at
/// 1,600 steps with members of 800 steps, seeds 1 and 2, without the base policy, extended /
/// validation) members reading the observed grid alone gave 86.25 / 83.75% anchors, three
/// (up and down; left and right; the two diagonals) 92.5 / 88.75, 92.5 / 87.5 and 92.5 /
/// 88.75%, the observed and its four neighbours 96.25 / 88.75%, all nine 95 / 90%, against
/// 85 / 82.5% with no members; a decision took 41–49 ms with three members' grids, 52–62 ms
/// with five (22–28 ms without members), and the target is 50.
fn is_member_shift(shift: &GridShift) -> bool {
    shift.dx == 0 && shift.dy.abs() <= 1
}

/// The flows `generator` predicts for `grids` `[B, G, G, C]` (instruction `ids` `[B]`), as
/// host values `[B · T · N · 2]` (px) with `[T, N]`, checked finite and with steps under a
/// pixel zeroed as in the flows the reduction policy learned from: a regression leaves a
/// little motion everywhere, and the policy's per-step unit directions would turn it into
/// full-strength noise on every still point.
fn generated_flows(
    generator: &FlowGenerator,
    grids: Tensor<4>,
    ids: Option<Tensor<1, Int>>,
) -> Result<(Vec<f32>, [usize; 2])> {
    let flow = generator.forward(grids, ids); // [B, T, N, 2]
    let [_, t, n, _] = flow.dims();
    let mut values = flow
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| PolicyError::NonFinite(format!("flow generator output: {e:?}")))?;
    if values.iter().any(|v| !v.is_finite()) {
        return Err(PolicyError::NonFinite(
            "the flow generator produced a non-finite flow".into(),
        ));
    }
    for d in values.chunks_exact_mut(2) {
        if d[0].hypot(d[1]) < ZERO_BELOW_PX {
            d.fill(0.0);
        }
    }
    Ok((values, [t, n]))
}

/// Host flow values `[B · T · N · 2]` as one flow `[T][N]` (px) per grid.
fn per_grid(values: &[f32], t: usize, n: usize) -> Vec<Vec<Vec<[f32; 2]>>> {
    values
        .chunks_exact(t * n * 2)
        .map(|one| {
            one.chunks_exact(n * 2)
                .map(|step| step.chunks_exact(2).map(|d| [d[0], d[1]]).collect())
                .collect()
        })
        .collect()
}

/// Cells the patch grid is shifted by, each way, for [`shifted_grids`].
const SHIFT_REACH: usize = 1;

/// The patch grid `[1, G, G, C]` as observed and moved by up to [`SHIFT_REACH`] whole cells
/// each way (the observed one first): nine grids, whose flows the controller reads together.
/// A flow's kind and a turn's angle do not depend on where in the frame they lie, and the
/// generator of a task whose humans turn things is trained on such shifted copies (`train
/// flow --shift 1`).
fn shifted_grids(grid: &Tensor<4>) -> Result<Vec<Tensor<4>>> {
    let [_, side, _, channels] = grid.dims();
    let cells = grid
        .clone()
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| PolicyError::NonFinite(format!("patch grid: {e:?}")))?;
    let mut grids = vec![grid.clone()];
    for shift in GridShift::within(SHIFT_REACH).into_iter().skip(1) {
        let Some(moved) = shift.apply_cells(&cells, side, channels) else {
            return Err(PolicyError::Config(format!(
                "a patch grid of {} values is not {side}×{side}×{channels}",
                cells.len()
            )));
        };
        grids.push(Tensor::<4>::from_data(
            TensorData::new(moved, [1, side, side, channels]),
            &grid.device(),
        ));
    }
    Ok(grids)
}

/// A rotation's turn as the median of `turn` (the observed flow's reading) and the turns
/// read from the shifted grids' flows (`readings`, the same decoded primitive grounded in
/// each; those that ground as no turn are left out). The press point stays the observed
/// reading's.
///
/// Why: each reading scatters by a median 8° (screwdriver_rack, validation), against a 17°
/// tolerance. The median of the nine, without the base policy (2026-12-24, `eval
/// --no-base`): anchors at hand-over 67.5 / 70% → 80 / 80% (extended / validation,
/// `out/bench/v8`'s runs), 67.5 / 73.75% → 70 / 80% (`out/bench/v7`'s), the other tasks
/// identical; their circular mean did less (71.25 / 63.75%): one reading of a flow that moved
/// the wrong points is far off.
fn median_turn(turn: f32, readings: impl Iterator<Item = Primitive>) -> f32 {
    let mut turns = vec![turn];
    turns.extend(readings.filter_map(|p| match p {
        Primitive::Rotate { delta, .. } => Some(delta),
        _ => None,
    }));
    turns.sort_by(f32::total_cmp);
    turns[turns.len() / 2]
}

/// A moved point on the table: (start, end or displacement, weight), in m.
type Weighted = ((f32, f32), (f32, f32), f32);

/// The moved points' (start, end, weight) on the table, each weighted by its squared
/// displacement in pixels, and the weights' sum; `None` when there are under three or they
/// do not move.
fn table_points(
    moved: &[usize],
    total: &[[f32; 2]],
    query: impl Fn(usize) -> [f32; 2],
    camera: &Camera,
) -> Option<(Vec<Weighted>, f32)> {
    if moved.len() < 3 {
        return None;
    }
    let points: Vec<Weighted> = moved
        .iter()
        .map(|&p| {
            let q = query(p);
            let [du, dv] = total[p];
            (
                camera.pixel_to_world(q[0], q[1]),
                camera.pixel_to_world(q[0] + du, q[1] + dv),
                du * du + dv * dv,
            )
        })
        .collect();
    let weight: f32 = points.iter().map(|p| p.2).sum();
    (weight > 0.0).then_some((points, weight))
}

/// The weighted mean of one member (`pick`) of `points`, whose weights sum to `weight`.
fn weighted_mean(
    points: &[Weighted],
    weight: f32,
    pick: impl Fn(&Weighted) -> (f32, f32),
) -> (f32, f32) {
    let (sx, sy) = points.iter().fold((0.0, 0.0), |a, w| {
        let v = pick(w);
        (a.0 + w.2 * v.0, a.1 + w.2 * v.1)
    });
    (sx / weight, sy / weight)
}

/// The turn (radians, on the table) of a rotation about an unknown centre, read from the
/// *directions* of the moved points' displacements, not their lengths; `None` when the points
/// are too few or too close together, or barely move, to say.
///
/// A point at `r` from the centre of a turn by θ moves by `(R(θ) − I)·r`, and `R(θ) − I` is
/// a rotation by `90° + θ/2` (for θ > 0; `θ/2 − 90°` for θ < 0) scaled by `2·|sin(θ/2)|`. So
/// the least-squares scaled rotation `M` with `d ≈ M·(p − p̄) + d̄` over the moved points
/// has angle φ with θ = 2φ − 180° (wrapped), whatever its scale. A Procrustes fit of start
/// to end positions ([`flow_rotation`]) is not scale-free: a generator trained by squared
/// error shrinks an uncertain displacement, and `p + s·(R − I)·p` with s < 1 is a smaller
/// turn. On the validation set's 80 rotated screwdrivers (2026-12-24, the benchmark's flow
/// generator) the weighted Procrustes turn was a median 0.78 of the needed one, 36 of the
/// 80 within the 17° the demos start in; read from the directions, 0.99 and 64 of 80.
/// Weighted by the squared displacement, as [`flow_rotation`] is, for the same stray points.
/// A pure translation has no such angle (M ≈ 0): then `None`, and the caller falls back.
fn chord_rotation(
    moved: &[usize],
    total: &[[f32; 2]],
    query: impl Fn(usize) -> [f32; 2],
    camera: &Camera,
) -> Option<f32> {
    let (ends, weight) = table_points(moved, total, query, camera)?;
    // (start, displacement, weight) of each moved point on the table.
    let points: Vec<Weighted> = ends
        .into_iter()
        .map(|(a, b, w)| (a, (b.0 - a.0, b.1 - a.1), w))
        .collect();
    let (cp, cd) = (
        weighted_mean(&points, weight, |w| w.0),
        weighted_mean(&points, weight, |w| w.1),
    );
    let (mut dot, mut cross, mut spread, mut sway) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for (p, d, w) in &points {
        let (px, py) = (p.0 - cp.0, p.1 - cp.1);
        let (dx, dy) = (d.0 - cd.0, d.1 - cd.1);
        dot += w * (px * dx + py * dy);
        cross += w * (px * dy - py * dx);
        spread += w * (px * px + py * py);
        sway += w * (dx * dx + dy * dy);
    }
    // Points within a centimetre of their centre carry no usable direction, and a motion
    // whose displacements hardly differ from point to point (under 2 mm about their mean) is
    // a translation, whose angle φ is noise.
    if spread / weight <= 1e-4 || sway / weight <= 4e-6 {
        return None;
    }
    let phi = cross.atan2(dot);
    Some(reset_sim::geometry::wrap_angle(
        2.0 * phi - std::f32::consts::PI,
    ))
}

/// The query pixel of a member of `group` (grid points) on its boundary (a 4-neighbour
/// outside it or off the grid): the one at the median distance from `centre`.
fn rim_point(
    group: &[usize],
    grid: usize,
    centre: [f32; 2],
    query: impl Fn(usize) -> [f32; 2],
) -> [f32; 2] {
    let inside = |r: isize, c: isize| {
        r >= 0
            && c >= 0
            && (r as usize) < grid
            && (c as usize) < grid
            && group.contains(&(r as usize * grid + c as usize))
    };
    let rim = group
        .iter()
        .filter(|&&p| {
            let (r, c) = ((p / grid) as isize, (p % grid) as isize);
            !(inside(r - 1, c) && inside(r + 1, c) && inside(r, c - 1) && inside(r, c + 1))
        })
        .map(|&p| query(p));
    // The rim cell at the median distance from the centre: a typical point of the outline.
    // The nearest one (before 2026-12-24) is where the outline is most indented, which on a
    // plate is often beside the food it carries: on serve's extended set 10 of 28 first drags
    // of a far plate pressed on its food, 3–5 cm from the centre of a 7 cm plate, and pulled
    // it out. With the median, serve's anchors at hand-over (no base policy) rose from 65% to
    // 75% (validation) and 52.5% to 60% (extended); the other tasks within one start.
    let d = |q: &[f32; 2]| (q[0] - centre[0]).hypot(q[1] - centre[1]);
    let mut rim: Vec<[f32; 2]> = rim.collect();
    rim.sort_by(|a, b| d(a).total_cmp(&d(b)));
    rim.get(rim.len() / 2).copied().unwrap_or(centre)
}

/// The point of `points` nearest to `centre` (pixels).
fn nearest_to(points: impl Iterator<Item = [f32; 2]>, centre: [f32; 2]) -> Option<[f32; 2]> {
    let d = |q: &[f32; 2]| (q[0] - centre[0]).hypot(q[1] - centre[1]);
    points.min_by(|a, b| d(a).total_cmp(&d(b)))
}

/// The 4-connected component of moved grid points with the largest summed motion: one
/// object's points (a predicted flow also moves stray points, e.g. where a hand would be).
fn strongest_component(moved: &[bool], total: &[[f32; 2]], grid: usize) -> Vec<usize> {
    let mut label = vec![usize::MAX; moved.len()];
    let mut best: (f32, Vec<usize>) = (0.0, Vec::new());
    for seed in 0..moved.len() {
        if !moved[seed] || label[seed] != usize::MAX {
            continue;
        }
        let mut members = Vec::new();
        let mut stack = vec![seed];
        label[seed] = seed;
        while let Some(p) = stack.pop() {
            members.push(p);
            let (r, c) = (p / grid, p % grid);
            let mut neighbours = Vec::with_capacity(4);
            if r > 0 {
                neighbours.push(p - grid);
            }
            if r + 1 < grid {
                neighbours.push(p + grid);
            }
            if c > 0 {
                neighbours.push(p - 1);
            }
            if c + 1 < grid {
                neighbours.push(p + 1);
            }
            for q in neighbours {
                if moved[q] && label[q] == usize::MAX {
                    label[q] = seed;
                    stack.push(q);
                }
            }
        }
        let mass: f32 = members
            .iter()
            .map(|&p| total[p][0].hypot(total[p][1]))
            .sum();
        if mass > best.0 {
            best = (mass, members);
        }
    }
    best.1
}

/// Where the controller is in an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Rearrange,
    /// Taking the arm back to where the base policy's demonstrations started it.
    Homing {
        steps: usize,
    },
    Base,
}

/// Homing ends within this distance (m) and turn (rad) of the home pose, or after this many
/// steps (the arm covers the table in well under a second).
const HOME_TOLERANCE: (f32, f32) = (0.01, 0.05);
const MAX_HOMING_STEPS: usize = 30;

/// The controller: ReSET (or ReSET-Naive) in front of a base policy.
pub struct ResetController {
    name: String,
    nets: ResetNetworks,
    base: Option<Box<dyn Policy>>,
    /// At most this many primitives per episode (K) that change the scene; one whose scene
    /// looks unchanged afterwards (the skill found nothing it could grasp, say) is not
    /// counted, and its class is not proposed again, so at most one per class is retried.
    pub max_primitives: usize,
    /// Keep scoring every observation after hand-over (for plots; costs one encode per step).
    pub score_every_step: bool,
    /// After a first primitive, go on below Ĉ while the predicted flow still moves the object
    /// the last primitive moved, the same way (see `finishes_last`); off (the default): the
    /// paper's loop, the score alone decides. It was on by default while the flow
    /// generator's soft group blend left dragged objects short of their place; since the
    /// members move as one at inference it costs more than it gains (README, the networks).
    pub refine: bool,
    phase: Phase,
    /// Primitives made in this episode.
    done: usize,
    /// The frame the last primitive was proposed on and its class index.
    last: Option<(Vec<u8>, usize)>,
    /// Classes whose primitive changed nothing in this episode (one each: those primitives
    /// are not counted toward K).
    skip: Vec<usize>,
    /// Steps spent taking the arm home since the last primitive.
    homing: usize,
    /// Where the last primitive's predicted group ended (table, m) and the primitive's class
    /// index (`None` before the first primitive, or when its flow moved nothing).
    last_move: Option<([f32; 2], usize)>,
    /// Where the last primitive, if a drag, let go (table, m): see [`continue_drag`].
    last_drag_end: Option<[f32; 2]>,
    events: Vec<RolloutEvent>,
}

impl ResetController {
    /// `name` is the method name (`reset`, `reset-naive`); `base` runs after hand-over (`None`:
    /// the episode ends there, which measures the rearrangement alone).
    pub fn new(name: &str, nets: ResetNetworks, base: Option<Box<dyn Policy>>) -> Self {
        Self {
            name: name.to_string(),
            nets,
            base,
            max_primitives: 3,
            score_every_step: false,
            refine: false,
            phase: Phase::Rearrange,
            done: 0,
            last: None,
            skip: Vec::new(),
            homing: 0,
            last_move: None,
            last_drag_end: None,
            events: Vec::new(),
        }
    }

    pub fn networks(&self) -> &ResetNetworks {
        &self.nets
    }

    /// One controller decision (score, and if needed flow + primitive) on `obs`, without
    /// changing the controller's state: what `policy bench` times.
    pub fn decide(&self, obs: &Observation) -> Result<(f32, Option<Proposal>)> {
        let grid = self.nets.encode(obs)?;
        let score = self.nets.score(grid.clone(), obs)?;
        if score <= self.nets.threshold {
            return Ok((score, None));
        }
        Ok((score, Some(self.nets.propose(grid, obs, &[])?)))
    }
}

impl Policy for ResetController {
    fn name(&self) -> &str {
        &self.name
    }

    fn sampling_noise_scale(&self) -> Option<f32> {
        self.base.as_ref().and_then(|b| b.sampling_noise_scale())
    }

    fn instructions(&self) -> Option<Vec<String>> {
        Some(self.nets.instructions.clone())
    }

    fn seed_episode(&mut self, episode_seed: u64) {
        if let Some(base) = self.base.as_mut() {
            base.seed_episode(episode_seed);
        }
    }

    fn reset(&mut self, task: &str, instruction: usize) {
        self.phase = Phase::Rearrange;
        self.done = 0;
        self.last = None;
        self.skip.clear();
        self.homing = 0;
        self.last_move = None;
        self.last_drag_end = None;
        self.events.clear();
        if let Some(base) = self.base.as_mut() {
            base.reset(task, instruction);
        }
    }

    fn act(&mut self, obs: &Observation) -> Result<Command> {
        if obs.task != self.nets.task.name() {
            return Err(PolicyError::Config(format!(
                "the {} networks were given an episode of task {}",
                self.nets.task.name(),
                obs.task
            )));
        }
        if self.phase == Phase::Rearrange {
            // Every observation is scored from home: the networks learned from scenes with
            // the robot parked there (human videos, demo starts), and an arm left where a
            // primitive ended reads as a scene still to rearrange.
            if self.done > 0 {
                if let Some(action) = homing_action(&obs.state, self.homing) {
                    self.homing += 1;
                    return Ok(Command::Action(action));
                }
            }
            let grid = self.nets.encode(obs)?;
            let score = self.nets.score(grid.clone(), obs)?;
            self.events.push(RolloutEvent::Score {
                step: obs.step,
                score,
                threshold: self.nets.threshold,
            });
            // The score says whether to go on. With `refine`, once rearranging, the flow
            // also says when a move is finished: below Ĉ, another primitive is made only to
            // finish the last one (a bowl dragged 3 cm short scores like an anchor state, but
            // the generator still wants it moved).
            // A class whose primitive changed nothing (the skill found nothing it could
            // grasp, say) is not proposed again in this episode: the next most likely is. The
            // wasted primitive does not count toward K (at most one per class is forgiven).
            if let Some((frame, class)) = self.last.take() {
                if same_frame(&frame, &obs.rgb) && !self.skip.contains(&class) {
                    self.skip.push(class);
                }
            }
            let refining = self.refine && self.done > 0 && score <= self.nets.threshold;
            // Each skipped class stands for one wasted primitive.
            let budget_left = self.done - self.skip.len() < self.max_primitives;
            if (score > self.nets.threshold || refining) && budget_left {
                let proposal = self.nets.propose(grid, obs, &self.skip)?;
                if !refining || finishes_last(self.last_move, &proposal) {
                    let primitive = if refining {
                        continue_drag(self.last_drag_end, proposal.primitive)
                    } else {
                        proposal.primitive
                    };
                    self.last_drag_end = match primitive {
                        Primitive::PushPull { end, .. } => Some(end),
                        _ => None,
                    };
                    let class = primitive.class().index();
                    self.last_move = proposal.group.map(|g| (g.end, class));
                    self.last = Some((obs.rgb.clone(), class));
                    if let Some(dxy) = proposal.flow {
                        self.events.push(RolloutEvent::Flow {
                            step: obs.step,
                            grid: 20,
                            dxy,
                        });
                    }
                    self.events.push(RolloutEvent::Primitive {
                        step: obs.step,
                        primitive,
                    });
                    self.done += 1;
                    self.homing = 0;
                    return Ok(skill_command(primitive));
                }
            }
            // A primitive leaves the arm where it ended; the base policy was only ever shown
            // starts with the arm at home, so the arm goes back there first (as a real robot
            // is homed before a policy runs).
            self.phase = if self.done > 0 {
                Phase::Homing { steps: 0 }
            } else {
                self.handover(obs.step)
            };
        }
        if let Phase::Homing { steps } = self.phase {
            if let Some(action) = homing_action(&obs.state, steps) {
                self.phase = Phase::Homing { steps: steps + 1 };
                return Ok(Command::Action(action));
            }
            self.phase = self.handover(obs.step);
        } else if self.phase == Phase::Base && self.score_every_step {
            let score = self.nets.score(self.nets.encode(obs)?, obs)?;
            self.events.push(RolloutEvent::Score {
                step: obs.step,
                score,
                threshold: self.nets.threshold,
            });
        }
        match self.base.as_mut() {
            Some(base) => {
                let command = base.act(obs)?;
                self.events.extend(base.drain_events());
                Ok(command)
            }
            None => Ok(Command::Done),
        }
    }

    fn drain_events(&mut self) -> Vec<RolloutEvent> {
        std::mem::take(&mut self.events)
    }
}

/// A refining primitive's moved group starts at most this far (m) from where the last
/// one's ended.
const REFINE_RADIUS: f32 = 0.05;

/// Whether `proposal`, made below Ĉ, finishes the last primitive (which left its moved
/// group at `last_move`'s point, with its class index): the flow must still move something,
/// begin where the last primitive left off (not take up another object, which on a scene
/// already made ready is the generator's invention), and be the same kind of move (a drag
/// finished by a drag, a turn by a turn). Why the class: on a screwdriver turned to within
/// a few degrees the generator, which never saw a straight one, invents a motion that the
/// reduction policy reads as a pick-and-place half the time, and carried out it turned the
/// screwdriver away again; requiring the class raised screwdriver_rack's anchors at hand-over
/// from 41 / 25 / 30% to 50 / 38 / 41% (three reduction splits, `eval --no-base`), the other
/// tasks within two episodes.
///
/// A turn is not finished this way (since 2026-12-24): its angle is read from the flow's
/// directions ([`chord_rotation`]), which gives the whole turn at once, and on a screwdriver
/// already straight the generator's invented flow read that way is a turn of any size (62°
/// to −3°, then a "finishing" 161°). Without refining turns screwdriver_rack's anchors at
/// hand-over were 67.5 / 75% (extended / validation, `eval --no-base`, `out/bench/v7`'s
/// runs) against 60 / 63.75% with them.
fn finishes_last(last_move: Option<([f32; 2], usize)>, proposal: &Proposal) -> bool {
    match (last_move, proposal.group) {
        (Some((end, class)), Some(GroupMotion { start, .. })) => {
            (start[0] - end[0]).hypot(start[1] - end[1]) <= REFINE_RADIUS
                && class == proposal.primitive.class().index()
                && class != PrimitiveClass::Rotate.index()
        }
        _ => false,
    }
}

/// A refining drag, pressed where the last drag let go (`last_end`, table m) and carried by
/// the new flow's displacement; any other primitive, or with no last drag, as it is.
///
/// Why: the gripper let go on the rim of what it dragged, and that object has not moved
/// since, so the point is still on its rim. The refinement's own flow is short (1–3 cm), so
/// few points pass the moved test and its group is the middle of the object, whose rim is
/// near the centre: on serve's extended set (no base policy) the refining drags pressed 2–3
/// cm from the plate's centre, on its food, and pulled the food out of the plate, where the
/// first drags pressed 4–6 cm out, on the plate.
fn continue_drag(last_end: Option<[f32; 2]>, primitive: Primitive) -> Primitive {
    match (last_end, primitive) {
        (Some(from), Primitive::PushPull { start, end }) => Primitive::PushPull {
            start: from,
            end: [from[0] + end[0] - start[0], from[1] + end[1] - start[1]],
        },
        (_, other) => other,
    }
}

/// The index of the largest logit not in `skip` (of all, when every class is skipped).
fn best_class(logits: &[f32], skip: &[usize]) -> usize {
    (0..logits.len())
        .filter(|c| !skip.contains(c))
        .max_by(|&a, &b| logits[a].total_cmp(&logits[b]))
        .unwrap_or_else(|| reset_models::reduction::class_of(logits))
}

/// Whether two frames show the same scene: mean absolute difference under half a grey level
/// (the renderer is deterministic; a camera's noise would need a looser bound).
fn same_frame(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .map(|(x, y)| x.abs_diff(*y) as u64)
            .sum::<u64>()
            * 2
            < a.len() as u64
}

/// The next homing action for robot state `state` (`[x, y, θ, …]`) after `steps` of homing:
/// a pose target at home with the gripper open, or `None` once the arm is there (or homing
/// has taken [`MAX_HOMING_STEPS`]).
fn homing_action(state: &[f32], steps: usize) -> Option<Action> {
    let home = Manipulator::new(Embodiment::Robot).pose;
    let near = state.len() >= 3
        && (state[0] - home.x).hypot(state[1] - home.y) <= HOME_TOLERANCE.0
        && reset_sim::geometry::wrap_angle(state[2] - home.theta).abs() <= HOME_TOLERANCE.1;
    (!near && steps < MAX_HOMING_STEPS).then(|| Action::new(home.x, home.y, home.theta, Grip::Open))
}

impl ResetController {
    /// Record the hand-over at `step`; the base phase follows.
    fn handover(&mut self, step: u64) -> Phase {
        self.events.push(RolloutEvent::Handover { step });
        Phase::Base
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turn_members_read_the_observed_grid_and_a_cell_up_and_down() {
        let read: Vec<(i32, i32)> = GridShift::within(SHIFT_REACH)
            .into_iter()
            .filter(is_member_shift)
            .map(|s| (s.dx, s.dy))
            .collect();
        assert_eq!(read, vec![(0, 0), (0, -1), (0, 1)]);
    }

    #[test]
    fn image_unit_parameters_map_to_the_table_through_the_camera() {
        let frame = ParamFrame::Image {
            width: 224,
            height: 224,
        };
        let camera = Camera::new(224, 224);
        // The frame's centre, its top-left corner, and a quarter turn in the image plane.
        let p = frame.to_table([0.0, 0.0, -1.0, -1.0, 0.5]);
        let centre = camera.pixel_to_world(112.0, 112.0);
        let corner = camera.pixel_to_world(0.0, 0.0);
        let near = |a: f32, b: f32| (a - b).abs() < 1e-5;
        assert!(near(p[0], centre.0) && near(p[1], centre.1), "{p:?}");
        assert!(near(p[2], corner.0) && near(p[3], corner.1), "{p:?}");
        // The image's rows run against the table's y: clockwise on screen (x right, y down,
        // positive) is clockwise on the table, a negative turn there.
        assert!(mirrors(&camera));
        assert!(near(p[4], -std::f32::consts::FRAC_PI_2), "{}", p[4]);
        // And back again.
        let table = [0.12, -0.05, -0.2, 0.1, 0.7];
        let back = frame.to_table(frame.from_table(table));
        assert!(table.iter().zip(back).all(|(&a, b)| near(a, b)), "{back:?}");
        let plain = ParamFrame::Table;
        assert_eq!(
            plain.from_table(table),
            ReductionPolicy::normalize_params(table)
        );
    }

    #[test]
    fn a_refinement_finishes_the_last_move_of_the_same_kind_where_it_ended() {
        let proposal = |primitive, start: [f32; 2]| Proposal {
            primitive,
            flow: None,
            group: Some(GroupMotion {
                start,
                end: [start[0] + 0.1, start[1]],
                lands: [start[0] + 0.1, start[1]],
            }),
        };
        let drag = Primitive::PushPull {
            start: [0.0, 0.0],
            end: [0.1, 0.0],
        };
        let turn = Primitive::Rotate {
            at: [0.0, 0.0],
            delta: 0.3,
        };
        let pushed = Some(([0.10, 0.02], PrimitiveClass::PushPull.index()));
        // A drag that goes on from where the last drag left the object finishes it.
        assert!(finishes_last(pushed, &proposal(drag, [0.12, 0.03])));
        // Another object (beyond 5 cm), another kind of move, or no moved group: it does not.
        assert!(!finishes_last(pushed, &proposal(drag, [0.17, 0.02])));
        assert!(!finishes_last(pushed, &proposal(turn, [0.12, 0.03])));
        // A turn is never finished by another: the chord fit reads the whole turn at once.
        let turned = Some(([0.10, 0.02], PrimitiveClass::Rotate.index()));
        assert!(!finishes_last(turned, &proposal(turn, [0.10, 0.02])));
        let still = Proposal {
            group: None,
            ..proposal(drag, [0.1, 0.02])
        };
        assert!(!finishes_last(pushed, &still));
        assert!(!finishes_last(None, &proposal(drag, [0.1, 0.02])));
    }

    #[test]
    fn a_refining_drag_presses_where_the_last_drag_let_go() {
        let short = Primitive::PushPull {
            start: [0.02, 0.01],
            end: [0.05, -0.01],
        };
        // Pressed at the last drag's end, carried by the new flow's 3 cm × −2 cm.
        let Primitive::PushPull { start, end } = continue_drag(Some([0.10, 0.20]), short) else {
            panic!("a drag stays a drag");
        };
        assert_eq!(start, [0.10, 0.20]);
        assert!(
            (end[0] - 0.13).abs() < 1e-6 && (end[1] - 0.18).abs() < 1e-6,
            "{end:?}"
        );
        // With no last drag, or for another kind of primitive, nothing changes.
        assert_eq!(continue_drag(None, short), short);
        let turn = Primitive::Rotate {
            at: [0.0, 0.0],
            delta: 0.3,
        };
        assert_eq!(continue_drag(Some([0.1, 0.2]), turn), turn);
    }

    #[test]
    fn groundings_parse_by_name_and_bad_names_list_the_valid_ones() {
        assert_eq!(
            "flow-snap".parse::<Grounding>().ok(),
            Some(Grounding::FlowSnap)
        );
        assert_eq!("flow".parse::<Grounding>().ok(), Some(Grounding::Flow));
        let err = "snap"
            .parse::<Grounding>()
            .expect_err("unknown name")
            .to_string();
        assert!(
            err.contains("`snap`") && err.contains("network, flow, flow-snap"),
            "{err}"
        );
    }

    #[test]
    fn drags_start_on_the_rim_of_the_moved_group() {
        // A 3×3 block (rows and columns 1..=3) of a 5×5 grid; query pixel = (col, row).
        let group: Vec<usize> = (1..4)
            .flat_map(|r| (1..4).map(move |c| r * 5 + c))
            .collect();
        let q = |p: usize| [(p % 5) as f32, (p / 5) as f32];
        let rim = rim_point(&group, 5, [2.0, 2.0], q);
        // The centre (2, 2) is inside; of the 8 rim cells 4 are one cell away and 4 (the
        // corners) √2: the median (the fifth nearest) is a corner.
        assert_ne!(rim, [2.0, 2.0]);
        assert!(
            ((rim[0] - 2.0).hypot(rim[1] - 2.0) - 2f32.sqrt()).abs() < 1e-6,
            "{rim:?}"
        );
        // A single point is its own rim.
        assert_eq!(rim_point(&[7], 5, [2.0, 1.0], q), [2.0, 1.0]);
        // A 5×5 block (rows and columns 1..=5 of a 7×7 grid, centre (3, 3)) with a notch: the
        // cell right of the centre is missing, so the centre itself is on the boundary. The
        // press stays on the outline (√5 from the centre), not at the notch by the centre.
        let q7 = |p: usize| [(p % 7) as f32, (p / 7) as f32];
        let notched: Vec<usize> = (1..6)
            .flat_map(|r| (1..6).map(move |c| r * 7 + c))
            .filter(|&p| p != 3 * 7 + 4)
            .collect();
        let rim = rim_point(&notched, 7, [3.0, 3.0], q7);
        assert!(
            ((rim[0] - 3.0).hypot(rim[1] - 3.0) - 5f32.sqrt()).abs() < 1e-6,
            "{rim:?}"
        );
    }

    #[test]
    fn classes_by_rank_and_unchanged_frames() {
        let logits = [0.1, 2.0, -1.0];
        assert_eq!(best_class(&logits, &[]), 1);
        assert_eq!(best_class(&logits, &[1]), 0);
        assert_eq!(best_class(&logits, &[1, 0]), 2);
        assert_eq!(best_class(&logits, &[0, 1, 2]), 1, "all skipped: the best");
        let a = vec![100u8; 12];
        let mut b = a.clone();
        b[0] = 105; // mean difference 5/12 < 0.5: the same scene
        assert!(same_frame(&a, &b));
        b[1] = 110; // 15/12 > 0.5: something changed
        assert!(!same_frame(&a, &b));
        assert!(!same_frame(&a, &a[..6]));
    }

    #[test]
    fn homing_targets_home_until_the_arm_is_there() {
        let home = Manipulator::new(Embodiment::Robot).pose;
        let away = [0.2, 0.1, 1.0, 0.0, 0.0];
        let a = homing_action(&away, 0).expect("the arm is away");
        assert_eq!(
            (a.x, a.y, a.theta, a.grip),
            (home.x, home.y, home.theta, Grip::Open)
        );
        // Within 1 cm and 0.05 rad: done; and homing gives up after its step budget.
        let there = [home.x + 0.005, home.y, home.theta + 0.02, 0.0, 0.0];
        assert!(homing_action(&there, 3).is_none());
        assert!(homing_action(&away, MAX_HOMING_STEPS).is_none());
    }

    /// A two-step flow on a 2×2 query grid (cells 112 px on a 224 image) in which the points
    /// `moving` go 14 px right per step, and an unplaced drag to ground in it.
    fn two_step_flow(moving: &[usize]) -> (Vec<Vec<[f32; 2]>>, Primitive) {
        let mut step = vec![[0.0f32; 2]; 4];
        for &p in moving {
            step[p] = [14.0, 0.0];
        }
        let drag = Primitive::PushPull {
            start: [0.0, 0.0],
            end: [0.0, 0.0],
        };
        (vec![step.clone(), step], drag)
    }

    /// Total flow of a 20×20 grid on 224 px in which the 3×3 block centred on grid point
    /// (10, 10) turns by `a` rad on the table about its centre (−a on the image, whose v runs
    /// against the table's y) and moves `right` px to the right.
    fn turned_block(a: f32, right: f32) -> Vec<[f32; 2]> {
        let (grid, cell) = (20usize, 224.0 / 20.0);
        let centre = [10.5 * cell, 10.5 * cell];
        let mut total = vec![[0.0f32; 2]; grid * grid];
        for r in 9..12 {
            for c in 9..12 {
                let q = [(c as f32 + 0.5) * cell, (r as f32 + 0.5) * cell];
                let (du, dv) = (q[0] - centre[0], q[1] - centre[1]);
                let (s, co) = (-a).sin_cos();
                let end = [
                    centre[0] + right + du * co - dv * s,
                    centre[1] + du * s + dv * co,
                ];
                total[r * grid + c] = [end[0] - q[0], end[1] - q[1]];
            }
        }
        total
    }

    #[test]
    fn a_pick_place_goes_to_the_skill_library_as_a_turn_taken_from_the_flow() {
        // A 3×3 block of a 20×20 grid carried 20 px right and turned by +0.5 rad on the table
        // about its centre.
        let (size, a) = (224u32, 0.5f32);
        let total = turned_block(a, 20.0);
        let lift = Primitive::PickPlace {
            pick: [0.0, 0.0],
            place: [0.0, 0.0],
            theta: -2.0,
        };
        let grounded = ground_in_flow(lift, &[total], size, size);
        let Primitive::PickPlace { theta, .. } = grounded else {
            panic!("class changed: {grounded:?}")
        };
        assert!((theta - a).abs() < 1e-3, "turn {theta}");
        match skill_command(grounded) {
            Command::PickPlaceTurn { turn, .. } => assert_eq!(turn, theta),
            other => panic!("{other:?}"),
        }
        let rotate = Primitive::Rotate {
            at: [0.0, 0.0],
            delta: 0.2,
        };
        assert_eq!(skill_command(rotate), Command::Primitive(rotate));
    }

    #[test]
    fn a_drag_presses_a_quarter_cell_in_from_the_groups_rim() {
        // A 2×2 grid on a 224 image (cells 112 px): the bottom row, query pixels (56, 168) and
        // (168, 168), moves right; the group's centre is (112, 168) and both points are on its
        // rim, 56 px from it. The press is a quarter cell (28 px) in from the rim point.
        let (dxy, p) = two_step_flow(&[2, 3]);
        let camera = Camera::new(224, 224);
        let Primitive::PushPull { start, end } = ground_in_flow(p, &dxy, 224, 224) else {
            panic!("class changed")
        };
        let (u, v) = camera.world_to_pixel(start[0], start[1]);
        assert!(((u - 112.0).abs() - 28.0).abs() < 1e-3, "{u}");
        assert!((v - 168.0).abs() < 1e-3, "{v}");
        // The drag keeps the group's displacement: 28 px right.
        let (ue, _) = camera.world_to_pixel(end[0], end[1]);
        assert!((ue - u - 28.0).abs() < 1e-3, "{ue} - {u}");
    }

    #[test]
    fn flow_grounding_maps_moved_points_through_the_camera() {
        // A 2×2 grid on a 224 image: point 3 (bottom right, query pixel (168, 168)) moves
        // 28 px right in total over two steps; the others stay.
        let (dxy, p) = two_step_flow(&[3]);
        let camera = Camera::new(224, 224);
        match ground_in_flow(p, &dxy, 224, 224) {
            Primitive::PushPull { start, end } => {
                let (x0, y0) = camera.pixel_to_world(168.0, 168.0);
                let (x1, y1) = camera.pixel_to_world(196.0, 168.0);
                assert!((start[0] - x0).abs() < 1e-6 && (start[1] - y0).abs() < 1e-6);
                assert!((end[0] - x1).abs() < 1e-6 && (end[1] - y1).abs() < 1e-6);
                // 28 px on the 0.6 m, 224 px table is 7.5 cm.
                assert!(((end[0] - start[0]).abs() - 0.075).abs() < 1e-4);
            }
            other => panic!("class changed: {other:?}"),
        }
        // The moved group: from point 3's query pixel to 28 px right of it.
        let (_, group) = ground_in_flow_with_group(p, &dxy, 224, 224);
        let GroupMotion {
            start: from,
            end: to,
            lands,
        } = group.expect("a group moves");
        let (x0, y0) = camera.pixel_to_world(168.0, 168.0);
        let (x1, y1) = camera.pixel_to_world(196.0, 168.0);
        assert!((from[0] - x0).abs() < 1e-6 && (from[1] - y0).abs() < 1e-6);
        assert!((to[0] - x1).abs() < 1e-6 && (to[1] - y1).abs() < 1e-6);
        // Only the group moves, so what moves with it lands where it does.
        assert!((lands[0] - x1).abs() < 1e-6 && (lands[1] - y1).abs() < 1e-6);
        // Nothing moves: unchanged, and no group.
        let still = vec![vec![[0.5f32, 0.0]; 4]; 2];
        assert_eq!(ground_in_flow(p, &still, 224, 224), p);
        assert_eq!(ground_in_flow_with_group(p, &still, 224, 224).1, None);
    }

    #[test]
    fn the_landing_is_where_everything_moving_with_the_group_ends() {
        // A 20×20 grid on 224 px (cells of 11.2 px). Two separate 2×2 blocks move by the
        // same (+20, -10) px, as a group head moves its members as one; a fifth point moves
        // elsewhere, and one by a little less than the group (within 10%).
        let n = 400;
        let mut total = vec![[0.0f32, 0.0]; n];
        let block = |r: usize, c: usize| {
            [
                r * 20 + c,
                r * 20 + c + 1,
                (r + 1) * 20 + c,
                (r + 1) * 20 + c + 1,
            ]
        };
        for p in block(2, 2)
            .into_iter()
            .chain(block(2, 3))
            .chain(block(12, 14))
        {
            total[p] = [20.0, -10.0];
        }
        total[0] = [-15.0, 0.0];
        total[399] = [19.0, -9.5];
        let dxy = vec![total.clone()];
        let p = Primitive::PushPull {
            start: [0.0, 0.0],
            end: [0.0, 0.0],
        };
        let (_, group) = ground_in_flow_with_group(p, &dxy, 224, 224);
        let g = group.expect("a group moves");
        let cell = 224.0 / 20.0;
        let query = |p: usize| {
            [
                ((p % 20) as f32 + 0.5) * cell,
                ((p / 20) as f32 + 0.5) * cell,
            ]
        };
        // The strongest group is the 2×3 block (rows 2–3, columns 2–4); the 2×2 block at
        // (12, 14) and point 399 move with it; point 0 does not.
        let with: Vec<usize> = block(2, 2)
            .into_iter()
            .chain(block(2, 3))
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .chain(block(12, 14))
            .chain([399])
            .collect();
        let (mut u, mut v) = (0.0, 0.0);
        for &p in &with {
            u += query(p)[0] + total[p][0];
            v += query(p)[1] + total[p][1];
        }
        let camera = Camera::new(224, 224);
        let (x, y) = camera.pixel_to_world(u / with.len() as f32, v / with.len() as f32);
        assert!(
            (g.lands[0] - x).abs() < 1e-5 && (g.lands[1] - y).abs() < 1e-5,
            "{g:?}"
        );
        // The group's own end is its 6 points' centroid carried by (+20, -10) px.
        let (gu, gv) = (0..6).fold((0.0, 0.0), |a, i| {
            let p = [42, 43, 44, 62, 63, 64][i];
            (a.0 + query(p)[0] / 6.0, a.1 + query(p)[1] / 6.0)
        });
        let (ex, ey) = camera.pixel_to_world(gu + 20.0, gv - 10.0);
        assert!((g.end[0] - ex).abs() < 1e-5 && (g.end[1] - ey).abs() < 1e-5);
        // A turn: the members' displacements differ, none within 10% of their mean: the
        // landing falls back to the group's end.
        let mut turn = vec![[0.0f32, 0.0]; n];
        for (i, p) in [210, 211].into_iter().enumerate() {
            turn[p] = if i == 0 { [0.0, 12.0] } else { [0.0, -12.0] };
        }
        turn[212] = [30.0, 0.0];
        let (_, group) = ground_in_flow_with_group(p, &[turn], 224, 224);
        let g = group.expect("a group moves");
        assert_eq!(g.lands, g.end);
    }

    #[test]
    fn rotations_come_from_a_rigid_fit_of_the_moved_points() {
        // A 20×20 grid on 224 px; a 3×3 block of points centred on grid (10, 10) turns by
        // +0.6 rad about its centre on the table. In pixels (v grows down the table's −y) a
        // turn by +a on the table is a turn by −a on the image.
        let (grid, size, a) = (20usize, 224u32, 0.6f32);
        let cell = size as f32 / grid as f32;
        let centre = [10.5 * cell, 10.5 * cell];
        let total = turned_block(a, 0.0);
        let dxy = vec![total.clone()];
        let p = Primitive::Rotate {
            at: [0.0, 0.0],
            delta: -2.0,
        };
        let camera = Camera::new(size, size);
        match ground_in_flow(p, &dxy, size, size) {
            Primitive::Rotate { at, delta } => {
                assert!((delta - a).abs() < 1e-3, "delta {delta}");
                let (x, y) = camera.pixel_to_world(centre[0], centre[1]);
                assert!((at[0] - x).abs() < 1e-4 && (at[1] - y).abs() < 1e-4);
            }
            other => panic!("class changed: {other:?}"),
        }
        // Stray points around the block, each nudged 2 px in one direction (more than the
        // 1.5 px that makes a point part of the turning group, no part of any turn): weighted
        // by their displacement they barely change the fitted turn (unweighted it fell to
        // 0.26 rad of the 0.6).
        let mut stray = total.clone();
        for (r, c) in [
            (8, 8),
            (8, 12),
            (12, 8),
            (12, 12),
            (8, 10),
            (12, 10),
            (10, 8),
            (10, 12),
        ] {
            stray[r * grid + c] = [2.0, 0.0];
        }
        match ground_in_flow(p, &[stray], size, size) {
            Primitive::Rotate { delta, .. } => {
                assert!((delta - a).abs() < 0.1 * a, "delta {delta} against {a}");
            }
            other => panic!("class changed: {other:?}"),
        }
        // The centre point does not move (so only 8 are "moved"); two points are too few.
        let mut two = vec![[0.0f32; 2]; grid * grid];
        two[0] = [5.0, 0.0];
        two[1] = [5.0, 0.0];
        match ground_in_flow(p, &[two], size, size) {
            Primitive::Rotate { delta, .. } => assert_eq!(delta, -2.0),
            other => panic!("class changed: {other:?}"),
        }
    }

    #[test]
    fn a_turn_is_read_from_the_displacements_directions_whatever_their_length() {
        // The 3×3 block turned by a about its centre, every displacement shrunk to 60% (a
        // generator unsure of how far): the chord fit still reads a, the Procrustes fit a
        // smaller turn. Both signs, and turns past a right angle.
        let (grid, size) = (20usize, 224u32);
        let cell = size as f32 / grid as f32;
        let camera = Camera::new(size, size);
        let query = |p: usize| {
            [
                ((p % grid) as f32 + 0.5) * cell,
                ((p / grid) as f32 + 0.5) * cell,
            ]
        };
        let block: Vec<usize> = (9..12)
            .flat_map(|r| (9..12).map(move |c| r * grid + c))
            .collect();
        for a in [0.3f32, -0.9, 1.6, -2.4] {
            let shrunk: Vec<[f32; 2]> = turned_block(a, 0.0)
                .iter()
                .map(|d| [0.6 * d[0], 0.6 * d[1]])
                .collect();
            let chord = chord_rotation(&block, &shrunk, query, &camera).expect("a turn");
            assert!((chord - a).abs() < 1e-3, "chord {chord} against {a}");
            let rigid = flow_rotation(&block, &shrunk, query, &camera).expect("a turn");
            assert!(
                rigid.abs() < 0.9 * a.abs() && rigid.signum() == a.signum(),
                "Procrustes {rigid} against {a}"
            );
            // The same turn about a centre off the block (its displacements then also carry
            // it along): exact again.
            let about_corner: Vec<[f32; 2]> =
                block
                    .iter()
                    .fold(vec![[0.0f32; 2]; grid * grid], |mut t, &p| {
                        let q = query(p);
                        let o = [9.0 * cell, 9.0 * cell];
                        let (du, dv) = (q[0] - o[0], q[1] - o[1]);
                        let (s, co) = (-a).sin_cos();
                        let end = [o[0] + du * co - dv * s, o[1] + du * s + dv * co];
                        t[p] = [0.5 * (end[0] - q[0]), 0.5 * (end[1] - q[1])];
                        t
                    });
            let chord = chord_rotation(&block, &about_corner, query, &camera).expect("a turn");
            assert!(
                (chord - a).abs() < 1e-3,
                "chord {chord} against {a} (off-centre)"
            );
        }
        // A translation has no turn to read: None (the caller falls back to Procrustes).
        let mut slid = vec![[0.0f32; 2]; grid * grid];
        for &p in &block {
            slid[p] = [6.0, -3.0];
        }
        assert_eq!(chord_rotation(&block, &slid, query, &camera), None);
        // In the grounding, a rotate takes the chord turn: the shrunk block turns by a.
        let a = 1.2f32;
        let shrunk: Vec<[f32; 2]> = turned_block(a, 0.0)
            .iter()
            .map(|d| [0.6 * d[0], 0.6 * d[1]])
            .collect();
        let p = Primitive::Rotate {
            at: [0.0, 0.0],
            delta: 0.0,
        };
        match ground_in_flow(p, &[shrunk], size, size) {
            Primitive::Rotate { delta, .. } => assert!((delta - a).abs() < 1e-3, "{delta}"),
            other => panic!("class changed: {other:?}"),
        }
    }

    #[test]
    fn the_shifted_grids_move_the_observed_one_a_cell_each_way() {
        // A 4×4 grid of 2 channels with one hot cell at (row 1, column 2): the first grid is
        // the observed one, and each of the other eight has its hot cell somewhere else.
        let device = Device::flex();
        let (side, channels) = (4usize, 2usize);
        let mut cells = vec![0.0f32; side * side * channels];
        cells[(side + 2) * channels] = 1.0;
        let grid =
            Tensor::<4>::from_data(TensorData::new(cells, [1, side, side, channels]), &device);
        let grids = shifted_grids(&grid).expect("shifts");
        assert_eq!(grids.len(), 9);
        let hot: Vec<usize> = grids
            .into_iter()
            .map(|g| {
                let v = g.into_data().try_to_vec::<f32>().expect("f32");
                v.chunks(channels)
                    .position(|c| c[0] == 1.0)
                    .expect("hot cell kept")
            })
            .collect();
        assert_eq!(hot[0], side + 2);
        let mut places = hot[1..].to_vec();
        places.sort();
        places.dedup();
        assert_eq!(places.len(), 8, "{hot:?}");
        assert!(!places.contains(&(side + 2)));
    }

    #[test]
    fn a_turn_is_the_median_of_its_readings_over_the_shifted_grids() {
        let rotate = |delta: f32| Primitive::Rotate {
            at: [0.0, 0.0],
            delta,
        };
        // The observed reading, 5.0, is an outlier among 0.1 … 0.8: the median is 0.5.
        let turn = median_turn(5.0, (1..=8).map(|k| rotate(0.1 * k as f32)));
        assert!((turn - 0.5).abs() < 1e-6, "median {turn}");
        // A shifted reading that is not a turn is left out: the median of the rest.
        let drag = Primitive::PushPull {
            start: [0.0, 0.0],
            end: [0.1, 0.0],
        };
        assert_eq!(median_turn(0.3, std::iter::repeat_n(drag, 8)), 0.3);
    }

    #[test]
    fn the_class_is_the_soft_vote_of_the_readings() {
        // Two readings lean a little to class 1, one strongly to class 0: by hand, softmax
        // rows (0.4223, 0.5761, 0.0016) twice and (0.9997, 0.0002, 0.0001) sum to class 0's
        // 1.844 against class 1's 1.152.
        let leaning: &[f32] = &[0.0, 0.311, -5.5];
        let sure: &[f32] = &[9.0, 0.5, -0.5];
        assert_eq!(voted_class(&[leaning, leaning, sure], &[]), 0);
        // One reading alone is its own argmax; a skipped class is never chosen.
        assert_eq!(voted_class(&[leaning], &[]), 1);
        assert_eq!(voted_class(&[leaning, leaning, sure], &[0]), 1);
    }

    #[test]
    fn a_bent_group_is_pressed_on_one_of_its_points() {
        // An L of moved points on a 20×20 grid: row 5, columns 5..=9, and column 9, rows
        // 6..=9. Their centre lies off the L, more than a cell from any member; the press
        // point must be a member (the one nearest that centre).
        let (grid, size) = (20usize, 224u32);
        let cell = size as f32 / grid as f32;
        let mut total = vec![[0.0f32; 2]; grid * grid];
        let members: Vec<(usize, usize)> = (5..=9)
            .map(|c| (5, c))
            .chain((6..=9).map(|r| (r, 9)))
            .collect();
        for &(r, c) in &members {
            total[r * grid + c] = [0.0, 10.0];
        }
        let p = Primitive::Rotate {
            at: [0.0, 0.0],
            delta: 0.5,
        };
        let camera = Camera::new(size, size);
        let Primitive::Rotate { at, .. } = ground_in_flow(p, &[total], size, size) else {
            panic!("class changed");
        };
        let on_member = members.iter().any(|&(r, c)| {
            let (x, y) = camera.pixel_to_world((c as f32 + 0.5) * cell, (r as f32 + 0.5) * cell);
            (x - at[0]).abs() < 1e-5 && (y - at[1]).abs() < 1e-5
        });
        assert!(on_member, "pressed at {at:?}, off the L");
    }
}
