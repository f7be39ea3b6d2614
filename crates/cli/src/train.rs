//! `reset-il train …`: training the ReSET networks. Built so far: the scene-score network
//! (`train score`), the flow generator (`train flow`) and the reduction policy
//! (`train reduction`); Diffusion Policy follows.
//!
//! `train score` reads a task's human videos (`DATA/TASK/human`) and its in-distribution demos
//! (`DATA/TASK/demos_id`, whose first frames are anchor states), encodes every frame with the
//! default encoder through the feature cache, labels frames with the right-aligned parabola
//! `10·(1 − (t/N)²)`, holds out a seeded fifth of the videos, trains [`ScoreNet`] with AdamW
//! (warm-up + cosine, clipping), and reports on the held-out videos: Spearman correlation of
//! the predicted score with the label (i.e. with time, reversed) and AUROC separating the
//! videos' OOD first frames from anchor states; the threshold Ĉ that best separates them
//! (balanced accuracy) is stored with the checkpoint.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use reset_datagen::play_labels::WorldLabel;
use reset_datagen::samples::{
    human_flow_samples_split, play_samples, score_samples, FlowSample, PlaySample, ScoreSample,
};
use reset_datagen::CAMERA;
use reset_dataset::LeRobotDataset;
use reset_encoders::burn::module::Module;
use reset_encoders::burn::tensor::{Device, Int, Tensor, TensorData};
use reset_encoders::cache::FeatureCache;
use reset_encoders::Encoder;
use reset_models::flow_generator::FlowGeneratorConfig;
use reset_models::naive::NaiveConfig;
use reset_models::reduction::{class_of, ReductionConfig, ReductionPolicy};
use reset_models::score::{ScoreConfig, ScoreNet};
use reset_nn::train::{
    adamw, train_step, train_val_split, BatchSampler, Checkpointer, WarmupCosine,
};
use reset_nn::Init;
use reset_policy::reset::ParamFrame;
use reset_policy::TaskName;
use reset_tracks::augment::{Dihedral, GridShift};
use reset_tracks::{grid_queries, KltTracker, Sampling, TrackError, Tracker, Tracks};
use serde_json::json;

use crate::net_config::{NetChoice, NetPreset};

#[derive(Args)]
pub struct TrainArgs {
    #[command(subcommand)]
    command: TrainCommand,
}

/// What the commands that score a saved run (`flow-eval`, `score-eval`) share.
#[derive(Args)]
struct SavedRunArgs {
    #[arg(long)]
    task: String,
    /// The trained run's directory (`reset-il train flow|score --out`).
    #[arg(long)]
    run: PathBuf,
    /// Data root whose TASK/human videos (and, for a score network, TASK/demos_id) are
    /// scored.
    #[arg(long)]
    data: PathBuf,
    /// The default encoder's weights (the ones the run was trained on).
    #[arg(long, default_value = "out/cache/encoders/sim-cnn-v1.safetensors")]
    encoder: PathBuf,
    /// Feature cache directory.
    #[arg(long, default_value = "out/cache/features")]
    cache: PathBuf,
}

/// What every training command shares.
#[derive(Args)]
struct RunArgs {
    /// Data root written by `reset-il data gen` (TASK/human, TASK/demos_id, play/).
    #[arg(long, default_value = "out/data")]
    data: PathBuf,
    /// Run directory: checkpoints, metrics.json, metrics.jsonl.
    #[arg(long)]
    out: PathBuf,
    /// The default encoder's weights (trained there first if missing).
    #[arg(long, default_value = "out/cache/encoders/sim-cnn-v1.safetensors")]
    encoder: PathBuf,
    /// Feature cache directory.
    #[arg(long, default_value = "out/cache/features")]
    cache: PathBuf,
    /// Optimiser steps (default: score 600, flow 800, reduction 1500).
    #[arg(long)]
    steps: Option<u64>,
    /// Batch size (default: score 32, flow 16, reduction 128).
    #[arg(long)]
    batch: Option<usize>,
    /// Peak learning rate (warm-up, then cosine decay; default: flow 2e-3, the others 1e-3).
    #[arg(long)]
    lr: Option<f64>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Flows to learn from: `state` (the dataset's recorded object poses: exact object flows,
    /// simulated data only) or `klt` (Lucas–Kanade on the video).
    #[arg(long, value_enum, default_value = "state")]
    tracks: FlowTracks,
    /// Print the held-out report as one JSON object.
    #[arg(long)]
    json: bool,
    /// The network's size to start from: `cpu` (trains in minutes on two cores) or `paper`
    /// (the authors' sizes, for GPU users).
    #[arg(long, value_enum, default_value = "cpu")]
    preset: NetPreset,
    /// A TOML file of the network's config fields over the preset's (e.g. `d_model = 128`;
    /// the names are those of the `config` in a run's `state.json`).
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(Subcommand)]
enum TrainCommand {
    /// Every network one task's ReSET needs (score, flow generator and turn members, the
    /// shared reduction policy if missing, the base policy), into the run layout that `eval`
    /// and `policy serve` read; a simulator task with the benchmark's recipe.
    All(crate::train_all::TrainAllArgs),
    /// The scene-score network of one task, from its human videos (+ ID demos as anchors).
    Score {
        #[arg(long)]
        task: String,
        /// Also learn the first frames of four fifths of the ID demos, labelled 0 (ready);
        /// by default the network learns from the human videos alone, as the paper's does.
        #[arg(long)]
        learn_anchors: bool,
        #[command(flatten)]
        run: RunArgs,
    },
    /// The flow generator of one task, from its human videos split into actions (Lucas–Kanade
    /// flows, re-tracked after each action), conditioned on the instruction.
    Flow {
        #[arg(long)]
        task: String,
        /// Also draw each held-out action's true and predicted flow over its first frame
        /// (`OUT/viz/action-K.png`: truth left, prediction right).
        #[arg(long)]
        viz: bool,
        /// Dihedral views of each video to train on (1: as recorded; 8: every flip and
        /// quarter turn, for tasks whose goal is symmetric).
        #[arg(long, default_value_t = 1)]
        views: usize,
        /// How the loss weighs the points that move against the still ones (a screwdriver
        /// is five of 400 points): `none` alike (the default), `full` together as much as the
        /// still ones, `sqrt` by the square root of that weight.
        #[arg(long, default_value = "none")]
        balance: MotionBalance,
        /// Also train on each video moved by up to this many query-grid cells (11.2 px) on
        /// each axis, `(2·N + 1)²` copies: for rearrangements relative to the object (a turn
        /// in place), not for those that bring it to a fixed place (0: off, the default).
        #[arg(long, default_value_t = 0)]
        shift: usize,
        /// Move the object that moves as one, to a place learned per instruction (the
        /// generator's group head): for rearrangements that bring an object to a fixed place
        /// (the bowl home), not for turns in place.
        #[arg(long)]
        group_head: bool,
        /// With the group head (implies `--group-head`), choose among this many learned
        /// places, shared by the instructions, by what the moving object looks like: for
        /// tasks where which object moves decides where it goes (serve: either plate goes to
        /// its own spot), not only the instruction.
        #[arg(long, value_parser = clap::value_parser!(u16).range(1..=16))]
        group_places: Option<u16>,
        /// Also score the trained generator on every action of the human videos of this
        /// data root (e.g. `reset-il data gen --seed 1 --human 40 --out DIR`): keys `eval_*`.
        #[arg(long)]
        eval_data: Option<PathBuf>,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Score a trained flow generator, without training, on every action of another data
    /// root's human videos (e.g. `reset-il data gen --seed 1 --human 40 --out DIR`): the
    /// `eval_*` figures of `train flow --eval-data`, for runs trained without it.
    FlowEval {
        #[command(flatten)]
        saved: SavedRunArgs,
        /// Where the flows come from (as for training).
        #[arg(long, value_enum, default_value = "state")]
        tracks: FlowTracks,
        #[arg(long)]
        json: bool,
    },
    /// Score a trained score network, without training, on another data root's human videos
    /// and ID demos (e.g. `reset-il data gen --seed 1 --human 40 --demos 20 --out DIR`): each
    /// video's Spearman with time, AUROC of its first frames against the demos' first frames
    /// (anchor states), and how the stored threshold Ĉ splits them, with every frame's score
    /// (`eval_frame_scores`) to see where a video's correlation is lost. Four held-out videos
    /// make a noisy figure; forty fresh ones do not.
    ScoreEval {
        #[command(flatten)]
        saved: SavedRunArgs,
        #[arg(long)]
        json: bool,
    },
    /// The reduction policy (shared by all tasks), from the robot-play data labelled by its
    /// end-effector log (or, `--play-labels video`, by the gripper read in its video); flows of
    /// each primitive's clip from `--tracks` (object states by default).
    Reduction {
        #[command(flatten)]
        run: RunArgs,
        /// Where the primitives and their labels come from: `log` (the recorded end-effector
        /// state and primitive index) or `video` (the gripper read in every frame, for play
        /// recorded without a log).
        #[arg(long, value_enum, default_value = "log")]
        play_labels: PlayLabels,
        /// With `--play-labels video`: how your gripper looks (a JSON `GripperLook`, as
        /// `reset-il track label --json` prints it); the simulated gripper's by default.
        #[arg(long)]
        gripper: Option<PathBuf>,
    },
    /// Diffusion Policy (or its flow-matching twin) of one task, from its ID demos (+ extras).
    Dp(crate::train_dp::DpArgs),
    /// The Dynamics-DP baseline's dynamics model (object states, from robot play).
    Dynamics(crate::dynamics::TrainDynamicsArgs),
    /// The ReSET-Naive baseline of one task: image → primitive, trained on the frame where each
    /// human action starts, labelled with the robot-play primitive of nearest flow.
    Naive {
        #[arg(long)]
        task: String,
        #[command(flatten)]
        run: RunArgs,
    },
}

/// One training run's settings, with the network's default steps and batch filled in.
pub(crate) struct Job<'a> {
    pub data: &'a Path,
    pub out: &'a Path,
    pub encoder: &'a Path,
    pub cache: &'a Path,
    pub steps: u64,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    /// The tracker whose flows the flow generator, reduction policy and ReSET-Naive learn.
    pub tracks: FlowTracks,
    /// The network's preset and config file (`--preset`, `--config`).
    pub net: NetChoice<'a>,
}

/// The flow generator's peak learning rate. Why not the others' 1e-3: at 800 steps the
/// generator under-shoots, predicting about 80% of the displacement that brings carrot_bowl's
/// bowl home on its OOD starts (mean ratio 0.80 over 40 starts), so drags stop 4–7 cm short;
/// with 2e-3 its held-out flow MSE fell from 0.92 to 0.85 px² and ReSET's OOD success on
/// carrot_bowl rose from 34% to 50% (anchors at hand-over 61% → 86%), the other runs the full
/// benchmark's. 1,600 steps at 1e-3 did about as well (49%) at twice the time.
pub(crate) const FLOW_LR: f64 = 2e-3;

/// The reduction policy's batch (clips of eight views each; 64 until 2026-12-25). On three
/// splits of `out/bench/v20/data`'s play at 1,500 steps, 64 → 128: class accuracy 0.897 /
/// 0.923 / 0.906 → 0.925 / 0.952 / 0.906, positions 1.54 / 1.26 / 1.35 → 1.38 / 1.41 /
/// 1.21 cm, rotation 2.4 / 1.6 / 2.2 → 2.5 / 2.0 / 2.4°, and the controller's anchors without
/// the base policy (the other runs `out/bench/v22`'s, extended set) a mean 92.9 → 92.5% on
/// serve and 85.0 → 84.6% on screwdriver_rack, the others within one start: the held-out
/// figures gain, the closed loop does not move beyond the splits' own spread. Twice the
/// steps at 64 gained as much on play (0.918 mean class accuracy, 1.17–1.29 cm) but lost
/// 3.3 and 4.2 points of those anchors.
pub(crate) const REDUCTION_BATCH: usize = 128;

/// The peak learning rate of the other networks (score, reduction, ReSET-Naive).
pub(crate) const DEFAULT_LR: f64 = 1e-3;

/// Each trainer's default steps and batch (`train score|flow|reduction|naive`, and `train
/// all`, which must train as they do).
pub(crate) const SCORE_STEPS: u64 = 600;
pub(crate) const SCORE_BATCH: usize = 32;
pub(crate) const FLOW_STEPS: u64 = 800;
pub(crate) const FLOW_BATCH: usize = 16;
pub(crate) const REDUCTION_STEPS: u64 = 1500;
const NAIVE_STEPS: u64 = 800;
const NAIVE_BATCH: usize = 32;

impl<'a> Job<'a> {
    fn new(run: &'a RunArgs, steps: u64, batch: usize, lr: f64) -> Self {
        Self {
            data: &run.data,
            out: &run.out,
            encoder: &run.encoder,
            cache: &run.cache,
            steps: run.steps.unwrap_or(steps),
            batch: run.batch.unwrap_or(batch),
            lr: run.lr.unwrap_or(lr),
            seed: run.seed,
            tracks: run.tracks,
            net: NetChoice {
                preset: run.preset,
                config: run.config.as_deref(),
            },
        }
    }
}

/// The config fields a trainer sets from the data, which `--config` may not.
const SET_BY_DATA: &[&str] = &["channels", "n_instructions"];
/// Those of the networks that read flows: also the encoder's patch grid (20×20, the query
/// grid) and the 17 steps of the tracked clips.
const SET_BY_FLOWS: &[&str] = &["channels", "n_instructions", "grid", "steps"];

/// The score network's config: the job's preset and `--config` file, the encoder's
/// `channels` and the number of instructions it is conditioned on (0: single-task).
fn score_config(job: &Job, channels: usize, instructions: usize) -> Result<ScoreConfig> {
    let c = job.net.build(
        || ScoreConfig::cpu(channels),
        || ScoreConfig::paper(channels),
        "score network",
        SET_BY_DATA,
    )?;
    Ok(c.with_n_instructions(instructions))
}

/// The flow generator's config: the preset with the group head asked for, then the job's
/// `--config` file, then the data's channels and instructions.
fn flow_config(
    job: &Job,
    channels: usize,
    instructions: usize,
    group: GroupHead,
) -> Result<FlowGeneratorConfig> {
    let chosen = matches!(group, GroupHead::Chosen(_));
    let with_group = |c: FlowGeneratorConfig| {
        c.with_group_head((group != GroupHead::Off).then_some(GROUP_MEMBERSHIP_WEIGHT))
            .with_group_places(match group {
                GroupHead::Chosen(k) => Some(k),
                _ => None,
            })
            .with_group_sharpness((group != GroupHead::Off).then_some(GROUP_SHARPNESS))
            // Chosen places: chosen by what the moving object looks like, and one of them
            // (the flow generator's module docs say why).
            .with_choice_by_appearance(chosen.then_some(true))
            .with_hard_choice(chosen.then_some(true))
    };
    let c = job.net.build(
        || with_group(FlowGeneratorConfig::cpu(channels)),
        || with_group(FlowGeneratorConfig::paper(channels)),
        "flow generator",
        SET_BY_FLOWS,
    )?;
    if c.group == 0 || c.grid % c.group != 0 {
        bail!(
            "{}: the flow generator's group {} does not divide its {}×{} grid into tokens",
            job.net
                .config
                .map_or("the preset".into(), |p| p.display().to_string()),
            c.group,
            c.grid,
            c.grid
        );
    }
    // The group head is built on the goal head, which needs cumulative displacements and the
    // per-point head (the cpu preset's; the authors' linear head has neither).
    let heads = c.goal_head && c.cumulative && c.cell_head > 0;
    if c.group_head.is_some() && !heads {
        bail!(
            "the group head (--group-head, --group-places) needs goal_head = true, cumulative = true \
             and cell_head > 0 in the flow generator's config (the cpu preset has them; the \
             paper preset is the authors' linear head)"
        );
    }
    Ok(c.with_n_instructions(instructions))
}

/// The reduction policy's config: the job's preset and `--config` file, the encoder's channels.
fn reduction_config(job: &Job, channels: usize) -> Result<ReductionConfig> {
    job.net.build(
        || ReductionConfig::cpu(channels),
        || ReductionConfig::paper(channels),
        "reduction policy",
        SET_BY_FLOWS,
    )
}

/// ReSET-Naive's config: the job's preset and `--config` file, the encoder's channels.
fn naive_config(job: &Job, channels: usize) -> Result<NaiveConfig> {
    job.net.build(
        || NaiveConfig::cpu(channels),
        || NaiveConfig::paper(channels),
        "ReSET-Naive",
        SET_BY_FLOWS,
    )
}

/// A task's human videos (at least two, so that one can be held out).
fn open_human(job: &Job, task: &TaskName) -> Result<(PathBuf, LeRobotDataset)> {
    let dir = job.data.join(task.name()).join("human");
    let human = LeRobotDataset::open(&dir).with_context(|| {
        format!(
            "{}: no human videos (run `reset-il data gen --out {}` first)",
            dir.display(),
            job.data.display()
        )
    })?;
    // A simulator task's networks are fed its own instructions at evaluation: videos of
    // another (another task's, copied into the wrong directory) would train an id no
    // episode ever asks for.
    if let Some(known) = task.sim_instructions() {
        if let Some(foreign) = human.tasks.iter().find(|t| !known.contains(t)) {
            bail!(
                "{}: a video has the instruction `{foreign}`, which is not one of {}'s ({})",
                dir.display(),
                task.name(),
                known.join("; ")
            );
        }
    }
    if human.num_episodes() < 2 {
        bail!(
            "{}: {} human video(s); need at least 2 (one to hold out)",
            dir.display(),
            human.num_episodes()
        );
    }
    Ok((dir, human))
}

/// Create the run directory and its JSON-lines metrics log.
fn open_run(out: &Path) -> Result<reset_nn::train::MetricsWriter> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create the run directory {}", out.display()))?;
    Ok(reset_nn::train::MetricsWriter::create(
        &out.join("metrics.jsonl"),
    )?)
}

/// The loop every network here trains with: AdamW (weight decay 10⁻²), linear warm-up over
/// `warmup` steps (at most a tenth of the run) then cosine decay to the job's step count,
/// gradient clipping at norm 1, seeded batches drawn from `items`, a progress bar, and
/// `OUT/metrics.jsonl`. `loss` builds a batch's loss from the model and the batch's items.
fn fit<M: Module>(
    job: &Job,
    mut net: M,
    items: &[usize],
    warmup: u64,
    label: &str,
    mut loss: impl FnMut(&M, &[usize]) -> Tensor<1>,
) -> Result<(M, reset_encoders::burn::optim::ModuleOptimizer)> {
    let mut optim = adamw(1e-2);
    let schedule = WarmupCosine::new(job.lr, warmup.min(job.steps / 10), job.steps);
    let sampler = BatchSampler::new(items.len(), job.batch, job.seed);
    let mut metrics = open_run(job.out)?;
    let pb = crate::progress_bar(job.steps, label);
    for step in 0..job.steps {
        let idx: Vec<usize> = sampler.batch(step).iter().map(|&i| items[i]).collect();
        let l = loss(&net, &idx);
        let (next, stats) = train_step(net, &mut optim, l, schedule.lr(step), Some(1.0), step)?;
        net = next;
        metrics.write(&json!({"step": step, "loss": stats.loss, "lr": stats.lr}))?;
        pb.set_message(format!("loss {:.4}", stats.loss));
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok((net, optim))
}

/// Write the final checkpoint (weights, optimizer, `config` and `state` JSON),
/// `metrics.json` (the held-out report), both atomically, and `loss.png` (the training loss
/// from `metrics.jsonl`).
fn finish_run<M: Module>(
    job: &Job,
    model: &M,
    optim: &reset_encoders::burn::optim::ModuleOptimizer,
    (config, state): (&serde_json::Value, &serde_json::Value),
    report: &serde_json::Value,
) -> Result<()> {
    Checkpointer::new(job.out).save(job.steps, model, optim, None::<&M>, config, state)?;
    reset_dataset::fsutil::atomic_bytes(
        &job.out.join("metrics.json"),
        serde_json::to_string_pretty(report)?.as_bytes(),
    )?;
    let records = reset_nn::train::read_jsonl(&job.out.join("metrics.jsonl"))?;
    let points: Vec<(f64, f64)> = records
        .iter()
        .filter_map(|r| Some((r["step"].as_f64()?, r["loss"].as_f64()?)))
        .collect();
    let curve = reset_nn::train::Curve {
        label: "training loss".into(),
        points,
    };
    let title = format!("{} — training loss", job.out.display());
    reset_nn::train::plot_curves(
        &job.out.join("loss.png"),
        &title,
        &[curve],
        true,
        (800, 480),
    )?;
    Ok(())
}

fn num(report: &serde_json::Value, key: &str) -> f64 {
    report[key].as_f64().unwrap_or(f64::NAN)
}

pub fn run(args: TrainArgs) -> Result<()> {
    let (report, json, line) = match args.command {
        TrainCommand::All(args) => return crate::train_all::run(args),
        TrainCommand::Score {
            task,
            learn_anchors,
            run,
        } => {
            let task = TaskName::parse(&task)?;
            let anchors = if learn_anchors {
                ScoreAnchors::Learned
            } else {
                ScoreAnchors::HeldOutOnly
            };
            let job = Job::new(&run, SCORE_STEPS, SCORE_BATCH, DEFAULT_LR);
            // A bad --config fails before any data is read.
            score_config(&job, 1, 0)?;
            let r = train_score(&job, &task, anchors)?;
            let line = format!(
                "{}: held-out AUROC {:.3}, Spearman {:.3}, threshold {:.2} ({:.0} s)",
                task.name(),
                num(&r, "auroc"),
                num(&r, "spearman"),
                num(&r, "threshold"),
                num(&r, "train_seconds")
            );
            (r, run.json, line)
        }
        TrainCommand::Flow {
            task,
            viz,
            views,
            balance,
            shift,
            group_head,
            group_places,
            eval_data,
            run,
        } => {
            let task = TaskName::parse(&task)?;
            let group = match (group_places, group_head) {
                (Some(k), _) => GroupHead::Chosen(k as usize),
                (None, true) => GroupHead::PerInstruction,
                (None, false) => GroupHead::Off,
            };
            let job = Job::new(&run, FLOW_STEPS, FLOW_BATCH, FLOW_LR);
            flow_config(&job, 1, 0, group)?;
            let r = train_flow(
                &job,
                &task,
                viz,
                FlowAugment {
                    views,
                    balance,
                    shift,
                },
                group,
                eval_data.as_deref(),
            )?;
            let line = format!(
                "{}: held-out end within 2 cm {:.3}, right object {:.3} ({:.0} s)",
                task.name(),
                num(&r, "end_within_2cm"),
                num(&r, "right_object"),
                num(&r, "train_seconds")
            );
            (r, run.json, line)
        }
        TrainCommand::FlowEval {
            saved:
                SavedRunArgs {
                    task,
                    run,
                    data,
                    encoder,
                    cache,
                },
            tracks,
            json,
        } => {
            let task = TaskName::parse(&task)?;
            let r = eval_flow_run(&task, &run, &data, &encoder, &cache, tracks)?;
            let line = format!(
                "{}: {} actions of {}: end within 2 cm {:.3}, right object {:.3}",
                task.name(),
                num(&r, "eval_actions"),
                data.display(),
                num(&r, "eval_end_within_2cm"),
                num(&r, "eval_right_object"),
            );
            (r, json, line)
        }
        TrainCommand::ScoreEval {
            saved:
                SavedRunArgs {
                    task,
                    run,
                    data,
                    encoder,
                    cache,
                },
            json,
        } => {
            let task = TaskName::parse(&task)?;
            let r = eval_score_run(&task, &run, &data, &encoder, &cache)?;
            let line = format!(
                "{}: {} videos of {}: Spearman {:.3}, AUROC {:.3} against {} anchors",
                task.name(),
                num(&r, "eval_videos"),
                data.display(),
                num(&r, "eval_spearman"),
                num(&r, "eval_auroc"),
                num(&r, "eval_anchor_states"),
            );
            (r, json, line)
        }
        TrainCommand::Naive { task, run } => {
            let task = TaskName::parse(&task)?;
            let job = Job::new(&run, NAIVE_STEPS, NAIVE_BATCH, DEFAULT_LR);
            naive_config(&job, 1)?;
            let r = train_naive(&job, &task)?;
            let line = format!(
                "{}: ReSET-Naive held-out class agreement with the nearest play primitive {:.3}, positions {:.2} cm ({:.0} s)",
                task.name(),
                num(&r, "class_acc"),
                num(&r, "pos_err_cm"),
                num(&r, "train_seconds")
            );
            (r, run.json, line)
        }
        TrainCommand::Dynamics(args) => {
            // Prints its own summary (JSON with --json).
            crate::dynamics::run_train_dynamics(args)?;
            return Ok(());
        }
        TrainCommand::Dp(args) => {
            let r = crate::train_dp::run_train_dp(&args)?;
            let line = crate::train_dp::summary_line(&r);
            (r, args.json, line)
        }
        TrainCommand::Reduction {
            run,
            play_labels,
            gripper,
        } => {
            let labels = match (play_labels, gripper) {
                (PlayLabels::Log, Some(_)) => {
                    bail!("--gripper describes the gripper read in the video: it needs --play-labels video")
                }
                (PlayLabels::Log, None) => Labels::Log,
                (PlayLabels::Video, path) => Labels::Video(crate::track::gripper_look(
                    path.as_deref(),
                    &reset_render::Camera::new(224, 224),
                )?),
            };
            let job = Job::new(&run, REDUCTION_STEPS, REDUCTION_BATCH, DEFAULT_LR);
            reduction_config(&job, 1)?;
            let r = train_reduction(&job, &labels)?;
            let line = format!(
                "reduction policy: held-out class accuracy {:.3}, positions {:.2} cm, rotation {:.1}° ({:.0} s)",
                num(&r, "class_acc"),
                num(&r, "pos_err_cm"),
                num(&r, "rot_err_deg"),
                num(&r, "train_seconds")
            );
            (r, run.json, line)
        }
    };
    if json {
        println!("{report}");
    } else {
        println!("{line}");
    }
    Ok(())
}

/// The median of `v` (the upper one of an even count); NaN when empty, which JSON writes as
/// null.
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Where the reduction policy's primitives and labels come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum PlayLabels {
    /// The recorded end-effector log (`observation.state`, `play.primitive_index`).
    Log,
    /// The gripper read in every frame (`reset_datagen::play_labels::label_play_video`).
    Video,
}

/// The reduction policy's label source, with the gripper's look for video.
pub(crate) enum Labels {
    /// The recorded end-effector log.
    Log,
    /// The gripper, as it looks, read in every frame.
    Video(reset_tracks::gripper::GripperLook),
}

impl Labels {
    fn name(&self) -> &'static str {
        match self {
            Self::Log => "log",
            Self::Video(_) => "video",
        }
    }
}

pub(crate) fn train_reduction(job: &Job, labels: &Labels) -> Result<serde_json::Value> {
    let t0 = Instant::now();
    let play = open_play(job)?;
    let play_dir = play.root().to_path_buf();
    let samples = match labels {
        Labels::Log => track_play(&play, job.tracks)?,
        Labels::Video(look) => track_play_video(&play, job.tracks, look)?,
    };
    // How often the labels name the class the play agent ran (where the dataset says).
    let known: Vec<bool> = samples
        .iter()
        .filter_map(|s| s.executed.map(|e| e == s.label.class))
        .collect();
    let labels_agree = (!known.is_empty())
        .then(|| known.iter().filter(|&&k| k).count() as f64 / known.len() as f64);
    if samples.len() < 10 {
        bail!(
            "{}: only {} labelled primitive clips; the reduction policy needs more play",
            play_dir.display(),
            samples.len()
        );
    }
    let device = Device::flex();
    let encoder = crate::encoder::default_encoder(job.encoder, &device)?;
    let cache = FeatureCache::new(job.cache);
    let wanted: Vec<(usize, usize)> = samples
        .iter()
        .map(|s| (s.episode, s.frames.start))
        .collect();
    // Eight views of every clip (flips and quarter turns of frame, flow and primitive together):
    // a primitive seen mirrored is another valid primitive, and the play data is small.
    let views = Dihedral::all();
    let nv_views = views.len();
    let images = encode_views(&play, &wanted, &views, &encoder, &cache)?;
    let view_flows: Vec<reset_tracks::Flow> = samples
        .iter()
        .flat_map(|s| {
            views
                .iter()
                .map(|v| v.apply_flow(&s.flow, 20).unwrap_or_else(|| s.flow.clone()))
        })
        .collect();
    let view_labels: Vec<WorldLabel> = samples
        .iter()
        .flat_map(|s| views.iter().map(|v| dihedral_label(s.label, *v)))
        .collect();
    // Hold out a fifth of the episodes (clips of one episode share a scene); with fewer than
    // five episodes, a fifth of the clips.
    let (train_idx, val_idx): (Vec<usize>, Vec<usize>) = if play.num_episodes() >= 5 {
        let (_, val_eps) = train_val_split(play.num_episodes(), 0.2, job.seed);
        (0..samples.len()).partition(|&i| !val_eps.contains(&samples[i].episode))
    } else {
        let (train, val) = train_val_split(samples.len(), 0.2, job.seed);
        (train, val)
    };
    // A clip whose flow moves nothing (the primitive slipped, or pressed on nothing that could
    // move) cannot say which primitive ran: every class fits it equally. The held-out figures
    // count such clips apart too. (They stay in training: leaving them out took seed 0's
    // held-out class accuracy from 0.906 to 0.860.)
    let moved: Vec<bool> = samples.iter().map(|s| flow_moves(&s.flow)).collect();
    if train_idx.is_empty() || val_idx.is_empty() {
        bail!(
            "{}: {} play episode(s) cannot be split into training and held-out parts",
            play_dir.display(),
            play.num_episodes()
        );
    }
    let train_dev = device.clone().autodiff();
    let config = reduction_config(job, images.shape[2])?;
    let net = config.init(&mut Init::new(&train_dev, job.seed));
    // Play frames are the renderer's 224 × 224, the flows' frame.
    let frame = ParamFrame::of(&net, 224, 224);
    let mut drop_rng = reset_nn::NnRng::derive(job.seed, 0xD0);
    let train_items: Vec<usize> = train_idx
        .iter()
        .flat_map(|&i| (0..nv_views).map(move |j| i * nv_views + j))
        .collect();
    let val_items: Vec<usize> = val_idx.iter().map(|&i| i * nv_views).collect();
    let flow_tensor = |idx: &[usize], dev: &Device| {
        let (t, n) = (view_flows[idx[0]].steps, view_flows[idx[0]].points);
        let v: Vec<f32> = idx
            .iter()
            .flat_map(|&i| view_flows[i].dxy.iter().flat_map(|d| *d))
            .collect();
        Tensor::<4>::from_data(TensorData::new(v, [idx.len(), t, n, 2]), dev)
    };
    let (net, optim) = fit(
        job,
        net,
        &train_items,
        100,
        "training reduction policy",
        |net, idx| {
            let keep: Vec<f32> = idx
                .iter()
                .map(|_| {
                    if drop_rng.uniform() < config.image_dropout {
                        0.0
                    } else {
                        1.0
                    }
                })
                .collect();
            let keep = Tensor::<1>::from_data(TensorData::new(keep, [idx.len()]), &train_dev);
            let classes: Vec<i64> = idx
                .iter()
                .map(|&i| view_labels[i].class.index() as i64)
                .collect();
            let classes =
                Tensor::<1, Int>::from_data(TensorData::new(classes, [idx.len()]), &train_dev);
            let params: Vec<f32> = idx
                .iter()
                .flat_map(|&i| frame.from_table(view_labels[i].params))
                .collect();
            let params =
                Tensor::<2>::from_data(TensorData::new(params, [idx.len(), 5]), &train_dev);
            let out = net.forward(
                flow_tensor(idx, &train_dev),
                batch_tensor(&images, idx, &train_dev),
                keep,
            );
            net.loss(&out, classes, params)
        },
    )?;
    let model = net.valid();
    // Held-out evaluation with the image token kept.
    let (mut correct, mut pos, mut rot) = (0usize, Vec::new(), Vec::new());
    // confusion[truth][predicted], classes in `PrimitiveClass::ALL` order.
    let mut confusion = [[0usize; 3]; 3];
    // Position errors per true class: a rotate's pivot is where the flow turns about, while
    // where a slide or a lift took hold of the object shows in the flow only as far as play
    // acted on a consistent point of it.
    let mut pos_by_class: [Vec<f64>; 3] = Default::default();
    let mut correct_moved = 0usize;
    // Which held-out clips were taken for another class, to look at (`data viz`).
    let mut mistaken = Vec::new();
    let (mut place_heading, mut g_place_heading) = (Vec::new(), Vec::new());
    // The same primitives with their positions (and a rotation's angle) taken from the flow
    // as the controller does by default (`ground_in_flow`, without the snap onto the image).
    let (mut g_pos, mut g_rot) = (Vec::new(), Vec::new());
    let mut g_pos_by_class: [Vec<f64>; 3] = Default::default();
    for chunk in val_items.chunks(64) {
        let keep = Tensor::<1>::ones([chunk.len()], &device);
        let out = model.forward(
            flow_tensor(chunk, &device),
            batch_tensor(&images, chunk, &device),
            keep,
        );
        let (logits, params) = out.into_vecs();
        for (j, &i) in chunk.iter().enumerate() {
            let truth = view_labels[i];
            let predicted = class_of(&logits[j * 3..j * 3 + 3]);
            confusion[truth.class.index()][predicted] += 1;
            correct += usize::from(predicted == truth.class.index());
            if moved[i / nv_views] {
                correct_moved += usize::from(predicted == truth.class.index());
            }
            if predicted != truth.class.index() {
                let s = &samples[i / nv_views];
                mistaken.push(json!({
                    "episode": s.episode,
                    "frames": [s.frames.start, s.frames.end],
                    "truth": truth.class.name(),
                    "predicted": reset_sim::PrimitiveClass::ALL[predicted].name(),
                    "moved": moved[i / nv_views],
                }));
            }
            let network = frame.to_table(first_five(&params[j * 5..j * 5 + 5]));
            world_errors(network, truth, &mut pos, &mut rot);
            pos_by_class[truth.class.index()].extend(pos.last());
            place_heading.extend(place_turn_err_deg(network, truth));
            let grounded = grounded_primitive(predicted, network, &view_flows[i]).params();
            world_errors(grounded, truth, &mut g_pos, &mut g_rot);
            g_place_heading.extend(place_turn_err_deg(grounded, truth));
            g_pos_by_class[truth.class.index()].extend(g_pos.last());
        }
    }
    let by_class = |v: [Vec<f64>; 3]| -> serde_json::Map<String, serde_json::Value> {
        reset_sim::PrimitiveClass::ALL
            .iter()
            .zip(v)
            .map(|(c, v)| (c.name().to_string(), json!(median(v))))
            .collect()
    };
    let class_acc = correct as f64 / val_idx.len() as f64;
    let val_moved = val_idx.iter().filter(|&&i| moved[i]).count();
    let class_acc_moved = correct_moved as f64 / val_moved.max(1) as f64;
    let (pos_err_cm, rot_err_deg) = (median(pos), median(rot));
    let train_seconds = t0.elapsed().as_secs_f64();
    let config_json = serde_json::to_value(&config)?;
    let state = json!({"encoder": encoder.name(), "encoder_weights": encoder.weight_hash()});
    let report = json!({
        "class_acc": class_acc,
        "pos_err_cm": pos_err_cm,
        "rot_err_deg": rot_err_deg,
        "class_acc_moved": class_acc_moved,
        "held_out_moved_nothing": val_idx.len() - val_moved,
        "pos_err_cm_by_class": by_class(pos_by_class),
        "grounded_pos_err_cm": median(g_pos),
        "grounded_rot_err_deg": median(g_rot),
        "grounded_pos_err_cm_by_class": by_class(g_pos_by_class),
        "place_turn_err_deg": median(place_heading),
        "grounded_place_turn_err_deg": median(g_place_heading),
        "anchor_rate_ood": serde_json::Value::Null,
        "class_confusion": class_confusion_json(&confusion),
        "held_out_mistaken": mistaken,
        "train_clips": train_idx.len(),
        "views": nv_views,
        "held_out_clips": val_idx.len(),
        "steps": job.steps,
        "tracks": job.tracks.name(),
        "play_labels": labels.name(),
        "labelled_clips": samples.len(),
        "labels_agree_with_executed": labels_agree,
        "train_seconds": train_seconds,
    });
    finish_run(job, &model, &optim, (&config_json, &state), &report)?;
    Ok(report)
}

/// The held-out confusion matrix as `{truth class: {predicted class: count}}`, so that a
/// class accuracy can be read as which primitives are taken for which.
fn class_confusion_json(confusion: &[[usize; 3]; 3]) -> serde_json::Value {
    let names = reset_sim::PrimitiveClass::ALL.map(|c| c.name());
    let rows: serde_json::Map<String, serde_json::Value> = names
        .iter()
        .zip(confusion)
        .map(|(truth, row)| {
            let cells = names
                .iter()
                .zip(row)
                .map(|(p, &n)| (p.to_string(), json!(n)));
            (
                truth.to_string(),
                serde_json::Value::Object(cells.collect()),
            )
        })
        .collect();
    serde_json::Value::Object(rows)
}

/// A primitive label seen through a dihedral view of the 224×224 frame: positions are mapped
/// through the camera (world → pixel, the view, pixel → world), and the angle, which for every
/// class is the gripper's turn over the primitive (`label_from_log`), changes sign under a
/// mirror (an odd number of reflections). Until 2026-12-24 a pick-and-place's angle was mapped
/// as a heading pointing somewhere, so seven of the eight views taught a wrong turn (a quarter
/// turn of the frame added 90° to it).
fn dihedral_label(label: WorldLabel, view: Dihedral) -> WorldLabel {
    if view == Dihedral::IDENTITY {
        return label;
    }
    let camera = reset_render::Camera::new(224, 224);
    let side = 224.0;
    let map = |x: f32, y: f32| {
        let (u, v) = camera.world_to_pixel(x, y);
        let (mut u, mut v) = if view.transpose { (v, u) } else { (u, v) };
        if view.flip_x {
            u = side - u;
        }
        if view.flip_y {
            v = side - v;
        }
        camera.pixel_to_world(u, v)
    };
    let p = label.params;
    let (sx, sy) = map(p[0], p[1]);
    let (ex, ey) = map(p[2], p[3]);
    let mirrored = view.transpose ^ view.flip_x ^ view.flip_y;
    WorldLabel {
        class: label.class,
        params: [sx, sy, ex, ey, if mirrored { -p[4] } else { p[4] }],
    }
}

fn open_play(job: &Job) -> Result<LeRobotDataset> {
    let play_dir = job.data.join("play");
    LeRobotDataset::open(&play_dir).with_context(|| {
        format!(
            "{}: no robot play (run `reset-il data gen --out {}` first)",
            play_dir.display(),
            job.data.display()
        )
    })
}

/// Does `flow` move some point more than the reduction policy's moved threshold
/// ([`reset_models::reduction::MOVED_PX`]) in all, its end from its start?
fn flow_moves(flow: &reset_tracks::Flow) -> bool {
    (0..flow.points).any(|p| {
        let [dx, dy] = flow.total(p);
        dx.hypot(dy) > reset_models::reduction::MOVED_PX
    })
}

/// Append the position error (cm, start and end points summed as the reduction policy
/// reports it) and rotation error (degrees, rotate primitives only) of predicted normalised
/// `pred` against world-unit `truth` to `pos` and `rot`.
fn primitive_errors(pred: &[f32], truth: WorldLabel, pos: &mut Vec<f64>, rot: &mut Vec<f64>) {
    world_errors(network_params(pred), truth, pos, rot);
}

/// A table-unit network's normalised parameters (the first 5 of `pred`) in table units.
fn network_params(pred: &[f32]) -> [f32; 5] {
    ParamFrame::Table.to_table(first_five(pred))
}

/// The first five values of `pred` (a network's normalised parameters).
fn first_five(pred: &[f32]) -> [f32; 5] {
    let mut p = [0.0f32; 5];
    p.copy_from_slice(&pred[..5]);
    p
}

/// For a true pick-and-place, how far (°) the turn of `p` (table units) is from the label's
/// (the gripper's turn from grasp to release); `None` for other classes.
fn place_turn_err_deg(p: [f32; 5], truth: WorldLabel) -> Option<f64> {
    (truth.class == reset_sim::PrimitiveClass::PickPlace).then(|| {
        let gap = reset_sim::geometry::wrap_angle(p[4] - truth.params[4]);
        f64::from(gap.abs()).to_degrees()
    })
}

/// The network's primitive of class `class` (parameters `params` in table units) with its
/// positions and turn taken from `flow` (224-px frame), as the controller grounds it.
fn grounded_primitive(
    class: usize,
    params: [f32; 5],
    flow: &reset_tracks::Flow,
) -> reset_sim::Primitive {
    let decoded = reset_sim::Primitive::from_params(reset_sim::PrimitiveClass::ALL[class], params);
    let dxy: Vec<Vec<[f32; 2]>> = flow.dxy.chunks(flow.points).map(<[_]>::to_vec).collect();
    reset_policy::reset::ground_in_flow(decoded, &dxy, 224, 224)
}

/// Position error (cm, the mean of start and end) and, for a true rotate, angle error (°) of
/// a primitive `p` in table units against `truth`.
fn world_errors(p: [f32; 5], truth: WorldLabel, pos: &mut Vec<f64>, rot: &mut Vec<f64>) {
    let t = truth.params;
    let d = |k: usize| ((p[k] - t[k]) as f64).hypot((p[k + 1] - t[k + 1]) as f64);
    pos.push(50.0 * (d(0) + d(2)));
    if truth.class == reset_sim::PrimitiveClass::Rotate {
        rot.push(((p[4] - t[4]) as f64).abs().to_degrees());
    }
}

pub(crate) fn train_naive(job: &Job, task: &TaskName) -> Result<serde_json::Value> {
    let t0 = Instant::now();
    let (human_dir, human) = open_human(job, task)?;
    let lens: Vec<usize> = (0..human.num_episodes())
        .map(|k| human.episode(k).map(|e| e.len()))
        .collect::<std::result::Result<_, _>>()?;
    let actions = track_human(&human, &lens, job.tracks)?;
    let play = open_play(job)?;
    let clips = track_play(&play, job.tracks)?;
    if actions.len() < 2 || clips.is_empty() {
        bail!(
            "{}: {} human action(s) and {} play clip(s); need at least 2 and 1",
            human_dir.display(),
            actions.len(),
            clips.len()
        );
    }
    // Pair every human action with the play primitive of nearest flow.
    let play_flows: Vec<_> = clips.iter().map(|c| c.flow.clone()).collect();
    let human_flows: Vec<_> = actions.iter().map(|a| a.flow.clone()).collect();
    let nearest = reset_tracks::pairing::nearest_flows(&human_flows, &play_flows)?;
    let labels: Vec<WorldLabel> = nearest.iter().map(|n| clips[n.index].label).collect();
    let device = Device::flex();
    let encoder = crate::encoder::default_encoder(job.encoder, &device)?;
    let cache = FeatureCache::new(job.cache);
    let wanted: Vec<(usize, usize)> = actions
        .iter()
        .map(|a| (a.episode, a.frames.start))
        .collect();
    let images = encode_frames(&human, &wanted, &encoder, &cache)?;
    let (_, val_eps) = train_val_split(human.num_episodes(), 0.2, job.seed);
    let (train_idx, val_idx): (Vec<usize>, Vec<usize>) =
        (0..actions.len()).partition(|&i| !val_eps.contains(&actions[i].episode));
    if train_idx.is_empty() || val_idx.is_empty() {
        bail!("{}: too few actions to hold some out", human_dir.display());
    }
    let train_dev = device.clone().autodiff();
    let config = naive_config(job, images.shape[2])?;
    let net = config.init(&mut Init::new(&train_dev, job.seed));
    let targets = |idx: &[usize], dev: &Device| {
        let c: Vec<i64> = idx
            .iter()
            .map(|&i| labels[i].class.index() as i64)
            .collect();
        let p: Vec<f32> = idx
            .iter()
            .flat_map(|&i| ReductionPolicy::normalize_params(labels[i].params))
            .collect();
        (
            Tensor::<1, Int>::from_data(TensorData::new(c, [idx.len()]), dev),
            Tensor::<2>::from_data(TensorData::new(p, [idx.len(), 5]), dev),
        )
    };
    let (net, optim) = fit(
        job,
        net,
        &train_idx,
        100,
        "training ReSET-Naive",
        |net, idx| {
            let out = net.forward(batch_tensor(&images, idx, &train_dev));
            let (classes, params) = targets(idx, &train_dev);
            net.loss(&out, classes, params)
        },
    )?;
    let model = net.valid();
    let (mut correct, mut pos, mut rot) = (0usize, Vec::new(), Vec::new());
    for chunk in val_idx.chunks(64) {
        let out = model.forward(batch_tensor(&images, chunk, &device));
        let (logits, params) = out.into_vecs();
        for (j, &i) in chunk.iter().enumerate() {
            correct += usize::from(class_of(&logits[j * 3..j * 3 + 3]) == labels[i].class.index());
            primitive_errors(&params[j * 5..j * 5 + 5], labels[i], &mut pos, &mut rot);
        }
    }
    let train_seconds = t0.elapsed().as_secs_f64();
    let config_json = serde_json::to_value(&config)?;
    let state = json!({"task": task.name(), "encoder": encoder.name(),
                       "encoder_weights": encoder.weight_hash()});
    let report = json!({
        "task": task.name(),
        "class_acc": correct as f64 / val_idx.len() as f64,
        "pos_err_cm": median(pos),
        "rot_err_deg": median(rot),
        "mean_pair_distance_px": nearest.iter().map(|n| (n.distance_sq / (18.0 * 400.0)).sqrt()).sum::<f64>() / nearest.len() as f64,
        "train_actions": train_idx.len(),
        "held_out_actions": val_idx.len(),
        "steps": job.steps,
        "tracks": job.tracks.name(),
        "train_seconds": train_seconds,
    });
    finish_run(job, &model, &optim, (&config_json, &state), &report)?;
    Ok(report)
}

/// Pixels per centimetre at 224 px for the 0.6 m table.
const PX_PER_CM: f64 = 224.0 / 60.0;

/// A point whose total motion over a training flow exceeds this (pixels) counts as moving
/// when the loss is balanced.
const BALANCE_MOVING_PX: f32 = 2.0;
/// The most a moving point may weigh against a still one.
const BALANCE_MAX_WEIGHT: f32 = 40.0;

/// How the flow generator's loss weighs moving points against still ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionBalance {
    /// Every point alike.
    None,
    /// The square root of `Full`'s weight.
    Sqrt,
    /// The moving points together weigh as much as the still ones.
    Full,
}

/// The loss mask of `flow` ([`reset_tracks::Flow::tracked_prefix`]) with every point that
/// moves more than [`BALANCE_MOVING_PX`] weighted by w = (still points / moving points), at
/// most [`BALANCE_MAX_WEIGHT`] (`Full`), or by √w (`Sqrt`). Unweighted, a thin object's few
/// points are lost in the table's and the generator learns that nothing moves
/// (screwdriver_rack: held-out error above predicting nothing). Measured with the
/// controller alone (80 OOD starts), one training each: screwdriver_rack anchors 0.10 (none)
/// / 0.04 (sqrt) / 0.33 (full); carrot_bowl 0.46 / 0.36 / 0.40. Over three trainings of each
/// (two seeds this session, one the last), though, `none` anchored carrot_bowl on 0.595 of
/// its starts against 0.41 for `full`, and screwdriver_rack on 0.14 against 0.20: `None` is
/// the default, `Full` the option for thin objects.
fn motion_balanced_mask(flow: &reset_tracks::Flow, balance: MotionBalance) -> Vec<f32> {
    let mut mask = flow.tracked_prefix();
    if balance == MotionBalance::None {
        return mask;
    }
    let n = flow.points;
    let moving: Vec<bool> = (0..n)
        .map(|p| {
            let [x, y] = flow.total(p);
            x.hypot(y) > BALANCE_MOVING_PX
        })
        .collect();
    let k = moving.iter().filter(|&&m| m).count();
    if k == 0 || k == n {
        return mask;
    }
    let full = ((n - k) as f32 / k as f32).clamp(1.0, BALANCE_MAX_WEIGHT);
    let weight = if balance == MotionBalance::Sqrt {
        full.sqrt()
    } else {
        full
    };
    for (i, m) in mask.iter_mut().enumerate() {
        if moving[i % n] {
            *m *= weight;
        }
    }
    mask
}

/// What a flow generator trains on besides each video as recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct FlowAugment {
    /// Dihedral views of each video (1: as recorded).
    pub views: usize,
    /// How the loss weighs the moving points.
    pub balance: MotionBalance,
    /// Grid shifts of up to this many cells on each axis (0: none).
    pub shift: usize,
}

impl FlowAugment {
    /// The recorded videos alone, every point alike (the defaults and the benchmark's).
    pub const NONE: FlowAugment = FlowAugment {
        views: 1,
        balance: MotionBalance::None,
        shift: 0,
    };
}

/// Weight of the group head's membership cross-entropy against the flow loss (`--group-head`).
const GROUP_MEMBERSHIP_WEIGHT: f32 = 0.1;

/// The power of the membership in the group head's centroid, mean and place choice
/// (`FlowGeneratorConfig::group_sharpness`). At 1 the ~380 still points of a scene, each
/// at a membership of a few per cent, can outweigh the 16 points of a plate (380 × 0.05 =
/// 19) and pull the centroid toward the image centre; at 4 such a point weighs 6e-6. At 4,
/// carrot_bowl on 40 videos of another seed: end within 2 cm 0.65 → 0.675, median 1.60 →
/// 1.31 cm, flow MSE 0.76 → 0.60 px² (README).
pub(crate) const GROUP_SHARPNESS: f32 = 4.0;

/// The flow generator's group head (`train flow --group-head`, `--group-places`; see
/// `reset_models::flow_generator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum GroupHead {
    /// No group head.
    Off,
    /// One learned place per instruction.
    PerInstruction,
    /// This many learned places, chosen by the moving object.
    Chosen(usize),
}

/// The largest `--shift`: a quarter of the 20-cell grid each way.
const MAX_FLOW_SHIFT: usize = 5;

pub(crate) fn train_flow(
    job: &Job,
    task: &TaskName,
    viz: bool,
    augment: FlowAugment,
    group: GroupHead,
    eval_data: Option<&Path>,
) -> Result<serde_json::Value> {
    let FlowAugment {
        views,
        balance,
        shift,
    } = augment;
    let all = Dihedral::all();
    if !(1..=all.len()).contains(&views) {
        bail!(
            "--views {views}: a video has 1 to {} dihedral views (1: as recorded)",
            all.len()
        );
    }
    if shift > MAX_FLOW_SHIFT {
        bail!("--shift {shift}: at most {MAX_FLOW_SHIFT} cells (a quarter of the grid)");
    }
    let t0 = Instant::now();
    let (human_dir, human) = open_human(job, task)?;
    let reset_dataset::EpisodeInstructions {
        texts: instructions,
        ids: episode_instruction,
        lens,
    } = human.episode_instructions()?;
    let samples = track_human(&human, &lens, job.tracks)?;
    if samples.len() < 2 {
        bail!(
            "{}: only {} action(s) found in the videos",
            human_dir.display(),
            samples.len()
        );
    }
    let (_, val_eps) = train_val_split(human.num_episodes(), 0.2, job.seed);
    let device = Device::flex();
    let encoder = crate::encoder::default_encoder(job.encoder, &device)?;
    let cache = FeatureCache::new(job.cache);
    let wanted: Vec<(usize, usize)> = samples
        .iter()
        .map(|s| (s.episode, s.frames.start))
        .collect();
    // Flips and quarter turns of frame and flow together multiply the 20 videos by eight, but
    // they also move where the person puts things: the goal is a place on the table, and in a
    // mirrored view it is somewhere else, told apart only by the other objects' layout. So
    // the default is the video as recorded (`--views 8` for tasks that are symmetric).
    let views = &all[..views];
    let mut images = encode_views(&human, &wanted, views, &encoder, &cache)?;
    let mut view_flows: Vec<reset_tracks::Flow> = samples
        .iter()
        .flat_map(|s| {
            views
                .iter()
                .map(|v| v.apply_flow(&s.flow, 20).unwrap_or_else(|| s.flow.clone()))
        })
        .collect();
    // Each view moved by every shift, the unshifted copy first: item (view item k, shift m)
    // becomes k · shifts + m.
    let shifts = GridShift::within(shift);
    if shifts.len() > 1 {
        let [side, _, channels] = images.shape;
        let (mut grids, mut flows) = (Vec::new(), Vec::new());
        for (grid, flow) in images.grids.iter().zip(&view_flows) {
            for sh in &shifts {
                let (Some(g), Some(f)) = (
                    sh.apply_cells(grid, side, channels),
                    sh.apply_flow(flow, side),
                ) else {
                    bail!(
                        "{}: a {side}×{side} patch grid does not match a flow of {} points",
                        human_dir.display(),
                        flow.points
                    );
                };
                grids.push(g);
                flows.push(f);
            }
        }
        images.grids = grids;
        view_flows = flows;
    }
    // Copies of each action: its views times its shifts.
    let copies = views.len() * shifts.len();
    let (train_idx, val_idx): (Vec<usize>, Vec<usize>) =
        (0..samples.len()).partition(|&i| !val_eps.contains(&samples[i].episode));
    if train_idx.is_empty() || val_idx.is_empty() {
        bail!("{}: too few actions to hold some out", human_dir.display());
    }
    let train_dev = device.clone().autodiff();
    let conditioned = instructions.len() > 1;
    let n_instructions = if conditioned { instructions.len() } else { 0 };
    let config = flow_config(job, images.shape[2], n_instructions, group)?;
    let net = config.init(&mut Init::new(&train_dev, job.seed));
    // Items: copy j of action i is item i · copies + j; held-out actions are scored on copy 0
    // (the unshifted video as recorded).
    let train_items: Vec<usize> = train_idx
        .iter()
        .flat_map(|&i| (0..copies).map(move |j| i * copies + j))
        .collect();
    let val_items: Vec<usize> = val_idx.iter().map(|&i| i * copies).collect();
    let flows = |idx: &[usize], dev: &Device| {
        let f = &view_flows[idx[0]];
        let v: Vec<f32> = idx
            .iter()
            .flat_map(|&i| view_flows[i].dxy.iter().flat_map(|d| *d))
            .collect();
        Tensor::<4>::from_data(TensorData::new(v, [idx.len(), f.steps, f.points, 2]), dev)
    };
    // Non-zero where the tracker has followed the point so far (see `FlowGenerator::loss`),
    // weighted so that the moving points count (see `motion_balanced_mask`); fixed per item,
    // so computed once.
    let item_masks: Vec<Vec<f32>> = view_flows
        .iter()
        .map(|f| motion_balanced_mask(f, balance))
        .collect();
    let masks = |idx: &[usize], dev: &Device| {
        let f = &view_flows[idx[0]];
        let v: Vec<f32> = idx
            .iter()
            .flat_map(|&i| item_masks[i].iter().copied())
            .collect();
        Tensor::<3>::from_data(TensorData::new(v, [idx.len(), f.steps, f.points]), dev)
    };
    let ids = |idx: &[usize], dev: &Device| {
        conditioned.then(|| {
            let v: Vec<i64> = idx
                .iter()
                .map(|&i| episode_instruction[samples[i / copies].episode])
                .collect();
            Tensor::<1, Int>::from_data(TensorData::new(v, [idx.len()]), dev)
        })
    };
    let (net, optim) = fit(
        job,
        net,
        &train_items,
        100,
        "training flow generator",
        |net, idx| {
            net.loss(
                batch_tensor(&images, idx, &train_dev),
                ids(idx, &train_dev),
                flows(idx, &train_dev),
                masks(idx, &train_dev),
            )
        },
    )?;
    let model = net.valid();
    let mut held_out = score_flow_items(
        &model,
        &images,
        &view_flows,
        &val_items,
        &ids,
        &device,
        |i, j, pred| {
            if !viz {
                return Ok(());
            }
            let truth = &view_flows[i];
            let (t, n) = (truth.steps, truth.points);
            let s = &samples[i / copies];
            let frames = human.frames(s.episode, CAMERA)?;
            let frame = reset_render::Frame {
                width: 224,
                height: 224,
                rgb: frames[s.frames.start].clone(),
            };
            let steps = |f: &dyn Fn(usize, usize) -> [f32; 2]| -> Vec<Vec<[f32; 2]>> {
                (0..t)
                    .map(|st| (0..n).map(|p| f(st, p)).collect())
                    .collect()
            };
            let truth_dxy = steps(&|st, p| truth.dxy[st * n + p]);
            let pred_dxy = steps(&|st, p| {
                let o = ((j * t + st) * n + p) * 2;
                [pred[o], pred[o + 1]]
            });
            let min = 2.0 * PX_PER_CM as f32;
            let pair = [
                reset_render::draw_flow(&frame, &truth_dxy, 20, min),
                reset_render::draw_flow(&frame, &pred_dxy, 20, min),
            ];
            if let Some(sheet) = reset_render::contact_sheet(&pair, 2) {
                let dir = job.out.join("viz");
                std::fs::create_dir_all(&dir)?;
                reset_render::save_png(&dir.join(format!("action-{}.png", i / copies)), &sheet)?;
            }
            Ok(())
        },
    )?;
    held_out.name_actions(|i| {
        (
            samples[i / copies].episode,
            samples[i / copies].frames.start,
        )
    });
    // Optionally, every action of another dataset's human videos (generated with another
    // seed), so that the figures rest on more than the few held-out actions of 20 videos.
    let external = match eval_data {
        None => None,
        Some(dir) => Some(score_flow_dataset(
            &model,
            dir,
            task,
            &instructions,
            conditioned,
            job.tracks,
            &encoder,
            &cache,
            &device,
        )?),
    };
    let train_seconds = t0.elapsed().as_secs_f64();
    let config_json = serde_json::to_value(&config)?;
    let state = json!({"task": task.name(), "instructions": instructions,
                       "encoder": encoder.name(), "encoder_weights": encoder.weight_hash()});
    let mut report = json!({
        "task": task.name(),
        "end_within_2cm": held_out.within_2cm(),
        "median_end_err_cm": held_out.median_end_err_cm(),
        "right_object": held_out.right_object(),
        "train_actions": train_idx.len(),
        "views": views.len(),
        "shift": shift,
        "balance": balance,
        "group_head": group != GroupHead::Off,
        "group_places": match group {
            GroupHead::Chosen(k) => json!(k),
            _ => json!(null),
        },
        "group_sharpness": config.group_sharpness,
        "held_out_mse_px2": held_out.mse(),
        "held_out_zero_flow_mse_px2": held_out.zero_flow_mse(),
        "held_out_actions": held_out.actions,
        "held_out_per_action": held_out.per_action,
        "instructions": instructions.len(),
        "steps": job.steps,
        "lr": job.lr,
        "tracks": job.tracks.name(),
        "train_seconds": train_seconds,
    });
    if let (Some(e), Some(dir)) = (&external, eval_data) {
        report["eval_data"] = json!(dir.display().to_string());
        report["eval_end_within_2cm"] = json!(e.within_2cm());
        report["eval_median_end_err_cm"] = json!(e.median_end_err_cm());
        report["eval_right_object"] = json!(e.right_object());
        report["eval_mse_px2"] = json!(e.mse());
        report["eval_zero_flow_mse_px2"] = json!(e.zero_flow_mse());
        report["eval_actions"] = json!(e.actions);
        report["eval_per_action"] = json!(e.per_action);
    }
    finish_run(job, &model, &optim, (&config_json, &state), &report)?;
    Ok(report)
}

/// A flow generator's figures on some actions: on the points the human moved (by more than
/// 2 cm, tracked throughout), is the median predicted end within 2 cm of the true one, and is
/// the point the model moves most one of them; and the mean squared error per coordinate
/// (px²) of the prediction and of predicting no motion, on tracked steps.
#[derive(Debug, Default)]
struct FlowScores {
    /// Each scored action's median end error over its moved points, in cm.
    end_err_cm: Vec<f64>,
    within: usize,
    right: usize,
    sq: f64,
    sq_zero: f64,
    count: usize,
    actions: usize,
    /// One entry per scored action: `item`, `moved_points`, the moved points' mean
    /// `start_px`, `true_end_px` and `pred_end_px`, and `end_err_cm`.
    per_action: Vec<serde_json::Value>,
}

impl FlowScores {
    fn within_2cm(&self) -> f64 {
        self.within as f64 / self.actions.max(1) as f64
    }
    /// The median over actions of their median end error (cm); NaN when none moved > 2 cm.
    fn median_end_err_cm(&self) -> f64 {
        if self.end_err_cm.is_empty() {
            f64::NAN
        } else {
            median(self.end_err_cm.clone())
        }
    }
    fn right_object(&self) -> f64 {
        self.right as f64 / self.actions.max(1) as f64
    }
    fn mse(&self) -> f64 {
        self.sq / self.count.max(1) as f64
    }
    fn zero_flow_mse(&self) -> f64 {
        self.sq_zero / self.count.max(1) as f64
    }
    /// Name each per-action entry's item by its (episode, first frame) in the videos.
    fn name_actions(&mut self, source: impl Fn(usize) -> (usize, usize)) {
        for entry in &mut self.per_action {
            if let Some(item) = entry["item"].as_u64() {
                let (episode, frame) = source(item as usize);
                entry["episode"] = json!(episode);
                entry["first_frame"] = json!(frame);
            }
        }
    }
}

/// The instruction ids of a batch of items (`None`: an unconditioned generator).
type InstructionIds<'a> = dyn Fn(&[usize], &Device) -> Option<Tensor<1, Int>> + 'a;

/// Score `model` on `items` (indices into `enc` and `flows`); `each(item, j, pred)` sees each
/// item's prediction (`pred`: the chunk's [B, T, N, 2] flows, the item at row `j`).
#[allow(clippy::too_many_arguments)]
fn score_flow_items(
    model: &reset_models::flow_generator::FlowGenerator,
    enc: &Encoded,
    flows: &[reset_tracks::Flow],
    items: &[usize],
    ids: &InstructionIds<'_>,
    device: &Device,
    mut each: impl FnMut(usize, usize, &[f32]) -> Result<()>,
) -> Result<FlowScores> {
    let mut sc = FlowScores {
        actions: items.len(),
        ..FlowScores::default()
    };
    for chunk in items.chunks(16) {
        let pred = model
            .forward(batch_tensor(enc, chunk, device), ids(chunk, device))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap_or_default();
        for (j, &i) in chunk.iter().enumerate() {
            let truth = &flows[i];
            let (t, n) = (truth.steps, truth.points);
            let tracked = truth.tracked_prefix();
            for (k, d) in truth.dxy.iter().enumerate() {
                if tracked[k] == 0.0 {
                    continue;
                }
                let o = (j * t * n + k) * 2;
                sc.sq += (pred[o] as f64 - d[0] as f64).powi(2)
                    + (pred[o + 1] as f64 - d[1] as f64).powi(2);
                sc.sq_zero += (d[0] as f64).powi(2) + (d[1] as f64).powi(2);
                sc.count += 2;
            }
            let total = |p: usize| {
                (0..t).fold([0.0f64; 2], |a, st| {
                    let o = ((j * t + st) * n + p) * 2;
                    [a[0] + pred[o] as f64, a[1] + pred[o + 1] as f64]
                })
            };
            // Points tracked throughout (a lost point's end is unknown) that moved > 2 cm.
            let moved: Vec<usize> = (0..n)
                .filter(|&p| {
                    let d = truth.total(p);
                    truth.always_visible(p) && (d[0] as f64).hypot(d[1] as f64) > 2.0 * PX_PER_CM
                })
                .collect();
            let lengths: Vec<f64> = (0..n)
                .map(|p| {
                    let d = total(p);
                    d[0].hypot(d[1])
                })
                .collect();
            let right = moves_the_right_object(&lengths, &moved);
            let err: Vec<f64> = moved
                .iter()
                .map(|&p| {
                    let (a, b) = (total(p), truth.total(p));
                    (a[0] - b[0] as f64).hypot(a[1] - b[1] as f64)
                })
                .collect();
            if !err.is_empty() {
                let m = median(err);
                sc.end_err_cm.push(m / PX_PER_CM);
                sc.within += usize::from(m <= 2.0 * PX_PER_CM);
                // The points lie on a square grid over the 224-px frame (`grid_queries`).
                let side = (n as f64).sqrt().round() as usize;
                if side * side == n {
                    let queries = reset_tracks::grid_queries(224, 224, side);
                    // Where the moved points start and end, on average (pixels): what a
                    // reader checks first when an action misses.
                    let mean = |f: &dyn Fn(usize) -> [f64; 2]| {
                        let sum = moved.iter().fold([0.0f64; 2], |a, &p| {
                            let v = f(p);
                            [a[0] + v[0], a[1] + v[1]]
                        });
                        let k = moved.len() as f64;
                        [sum[0] / k, sum[1] / k]
                    };
                    let start = mean(&|p| [queries[p][0] as f64, queries[p][1] as f64]);
                    let moved_by = |d: [f64; 2]| [start[0] + d[0], start[1] + d[1]];
                    let true_end = moved_by(mean(&|p| {
                        let d = truth.total(p);
                        [d[0] as f64, d[1] as f64]
                    }));
                    let pred_end = moved_by(mean(&total));
                    let round =
                        |v: [f64; 2]| [(v[0] * 10.0).round() / 10.0, (v[1] * 10.0).round() / 10.0];
                    let top = top_points(&lengths);
                    sc.per_action.push(json!({
                        "item": i,
                        "right_object": right,
                        "top_true_moved_cm": top
                            .iter()
                            .map(|&p| {
                                let d = truth.total(p);
                                ((d[0] as f64).hypot(d[1] as f64) / PX_PER_CM * 100.0).round() / 100.0
                            })
                            .collect::<Vec<_>>(),
                        "top_to_moved_px": top
                            .iter()
                            .map(|&p| {
                                moved.iter().fold(f64::INFINITY, |a, &q| {
                                    let (u, v) = (queries[p], queries[q]);
                                    a.min(((u[0] - v[0]) as f64).hypot((u[1] - v[1]) as f64))
                                })
                            })
                            .collect::<Vec<_>>(),
                        "moved_points": moved.len(),
                        "start_px": round(start),
                        "true_end_px": round(true_end),
                        "pred_end_px": round(pred_end),
                        "end_err_cm": m / PX_PER_CM,
                    }));
                }
            }
            sc.right += usize::from(right);
            each(i, j, &pred)?;
        }
    }
    Ok(sc)
}

/// The points a flow moves most: every point within 0.01 px of the largest displacement.
fn top_points(lengths: &[f64]) -> Vec<usize> {
    let most = lengths.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (0..lengths.len())
        .filter(|&p| lengths[p] >= most - 0.01)
        .collect()
}

/// Whether the points a flow moves most (`lengths`: each point's predicted displacement, px)
/// lie mostly among `moved`, the points the person moved. "Most" is every point within
/// 0.01 px of the largest displacement: a group head moves its members as one, and a single
/// most-moved point would then be whichever member comes last, which need not be one the
/// person moved by 2 cm (retrained with the members moving as one, the benchmark's
/// carrot_bowl generator, the same weights, had fallen from 4 of 4 held-out actions to 1 of
/// 4 that way, its end errors unchanged).
fn moves_the_right_object(lengths: &[f64], moved: &[usize]) -> bool {
    let top = top_points(lengths);
    let right = top.iter().filter(|p| moved.contains(p)).count();
    !top.is_empty() && 2 * right > top.len()
}

/// The network of the saved run `run` (a `what`, rebuilt from its stored config by `build`),
/// its checkpoint, and the encoder it is used with, after checking that the run is `task`'s
/// and was trained on the weights at `encoder_path`: each a clear error naming the run
/// otherwise.
fn load_checked_run<C, M>(
    run: &Path,
    what: &str,
    task: &TaskName,
    encoder_path: &Path,
    device: &Device,
    build: impl FnOnce(&C) -> M,
) -> Result<(
    M,
    reset_nn::train::LoadedCheckpoint,
    reset_encoders::SimCnnEncoder,
)>
where
    C: serde::de::DeserializeOwned,
    M: Module,
{
    let (model, _, info) = reset_policy::checkpoint::load_model(run, what, build)?;
    let state = &info.state;
    if state["task"].as_str() != Some(task.name()) {
        bail!(
            "{}: a {what} for `{}`, not `{}`",
            run.display(),
            state["task"].as_str().unwrap_or("?"),
            task.name()
        );
    }
    let encoder = crate::encoder::default_encoder(encoder_path, device)?;
    if state["encoder_weights"].as_str() != Some(encoder.weight_hash()) {
        bail!(
            "{}: trained on other encoder weights than {}",
            run.display(),
            encoder_path.display()
        );
    }
    Ok((model, info, encoder))
}

/// `reset-il train flow-eval`: load the flow generator of `run` and score it on `data`.
fn eval_flow_run(
    task: &TaskName,
    run: &Path,
    data: &Path,
    encoder_path: &Path,
    cache: &Path,
    tracks: FlowTracks,
) -> Result<serde_json::Value> {
    let device = Device::flex();
    let (model, info, encoder) = load_checked_run(
        run,
        "flow generator",
        task,
        encoder_path,
        &device,
        |c: &FlowGeneratorConfig| c.init(&mut Init::new(&device, 0)),
    )?;
    let instructions = reset_policy::checkpoint::stored_instructions(&info.state);
    let conditioned = instructions.len() > 1;
    let sc = score_flow_dataset(
        &model,
        data,
        task,
        &instructions,
        conditioned,
        tracks,
        &encoder,
        &FeatureCache::new(cache),
        &device,
    )?;
    Ok(json!({
        "task": task.name(),
        "run": run.display().to_string(),
        "eval_data": data.display().to_string(),
        "eval_end_within_2cm": sc.within_2cm(),
        "eval_median_end_err_cm": sc.median_end_err_cm(),
        "eval_right_object": sc.right_object(),
        "eval_mse_px2": sc.mse(),
        "eval_zero_flow_mse_px2": sc.zero_flow_mse(),
        "eval_actions": sc.actions,
        "eval_per_action": sc.per_action,
    }))
}

/// One human video's score figures: the rank correlation of its frames' predicted scores with
/// their labels (time), and the scores of its first and last frames.
struct VideoScores {
    spearman: f64,
    first: f32,
    last: f32,
    /// Every frame's score, in order: where a low correlation comes from.
    frames: Vec<f32>,
}

/// [`VideoScores`] of each of `episodes` that has frames among `labels`, whose predicted
/// scores are `pred` (one per label): what `train score` reports on its held-out videos and
/// `train score-eval` on another data root's.
fn video_scores(labels: &[ScoreSample], pred: &[f32], episodes: &[usize]) -> Vec<VideoScores> {
    episodes
        .iter()
        .filter_map(|&k| {
            let idx: Vec<usize> = (0..labels.len())
                .filter(|&i| labels[i].episode == k)
                .collect();
            let p: Vec<f32> = idx.iter().map(|&i| pred[i]).collect();
            let l: Vec<f32> = idx.iter().map(|&i| labels[i].label).collect();
            Some(VideoScores {
                spearman: spearman(&p, &l),
                first: *p.first()?,
                last: *p.last()?,
                frames: p,
            })
        })
        .collect()
}

/// `reset-il train score-eval`: load the score network of `run` and score it on the human
/// videos and ID demos under `data`.
fn eval_score_run(
    task: &TaskName,
    run: &Path,
    data: &Path,
    encoder_path: &Path,
    cache: &Path,
) -> Result<serde_json::Value> {
    let device = Device::flex();
    let (model, info, encoder) = load_checked_run(
        run,
        "score network",
        task,
        encoder_path,
        &device,
        |c: &ScoreConfig| c.init(&mut Init::new(&device, 0)),
    )?;
    let threshold = info.state["threshold"]
        .as_f64()
        .ok_or_else(|| anyhow::anyhow!("{}: the checkpoint stores no threshold Ĉ", run.display()))?
        as f32;
    let instructions = reset_policy::checkpoint::stored_instructions(&info.state);
    let conditioned = instructions.len() > 1;
    let human_dir = data.join(task.name()).join("human");
    let human = LeRobotDataset::open(&human_dir)
        .with_context(|| format!("{}: no human videos", human_dir.display()))?;
    let demos_dir = data.join(task.name()).join("demos_id");
    let demos = LeRobotDataset::open(&demos_dir)
        .with_context(|| format!("{}: no ID demos (anchor states)", demos_dir.display()))?;
    if human.num_episodes() == 0 || demos.num_episodes() == 0 {
        bail!(
            "{}: needs at least one human video and one ID demo of {}",
            data.display(),
            task.name()
        );
    }
    let why = format!("the score network {} was not trained on", run.display());
    let (human_ids, demo_ids) = if conditioned {
        let (h, _) = known_instruction_ids(&human, &human_dir, &instructions, &why)?;
        let (d, _) = known_instruction_ids(&demos, &demos_dir, &instructions, &why)?;
        (h, d)
    } else {
        (Vec::new(), Vec::new())
    };
    let labels = score_samples(&human)?;
    let item_ids: Vec<i64> = if conditioned {
        labels.iter().map(|s| human_ids[s.episode]).collect()
    } else {
        Vec::new()
    };
    let feature_cache = FeatureCache::new(cache);
    let wanted: Vec<(usize, usize)> = labels.iter().map(|s| (s.episode, s.frame)).collect();
    let frames = encode_frames(&human, &wanted, &encoder, &feature_cache)?;
    let anchors_wanted: Vec<(usize, usize)> = (0..demos.num_episodes()).map(|k| (k, 0)).collect();
    let anchors = encode_frames(&demos, &anchors_wanted, &encoder, &feature_cache)?;
    let pred = predict(&model, &frames, &item_ids, &device);
    let anchor_pred = predict(&model, &anchors, &demo_ids, &device);
    if pred.iter().chain(&anchor_pred).any(|v| !v.is_finite()) {
        bail!(
            "{}: the score network gave a non-finite score",
            run.display()
        );
    }
    let episodes: Vec<usize> = (0..human.num_episodes()).collect();
    let videos = video_scores(&labels, &pred, &episodes);
    let rhos: Vec<f64> = videos.iter().map(|v| v.spearman).collect();
    let starts: Vec<f32> = videos.iter().map(|v| v.first).collect();
    let rate = |v: &[f32], above: bool| {
        v.iter().filter(|&&s| (s > threshold) == above).count() as f64 / v.len().max(1) as f64
    };
    Ok(json!({
        "task": task.name(),
        "run": run.display().to_string(),
        "eval_data": data.display().to_string(),
        "eval_spearman": rhos.iter().sum::<f64>() / rhos.len().max(1) as f64,
        "eval_spearman_median": median(rhos.clone()),
        "eval_spearman_per_video": rhos,
        "eval_frame_scores": videos.iter().map(|v| &v.frames).collect::<Vec<_>>(),
        "eval_auroc": auroc(&starts, &anchor_pred),
        "threshold": threshold,
        // The videos' first frames are scenes to rearrange, the demos' anchor states.
        "eval_starts_above_threshold": rate(&starts, true),
        "eval_anchors_at_or_below_threshold": rate(&anchor_pred, false),
        "eval_videos": starts.len(),
        "eval_anchor_states": anchor_pred.len(),
        "eval_start_scores": starts,
        "eval_anchor_scores": anchor_pred,
    }))
}

/// Score `model` on every action of the human videos under `data` (`TASK/human`), tracked and
/// encoded as for training; instructions must be ones the model was trained with.
#[allow(clippy::too_many_arguments)]
fn score_flow_dataset(
    model: &reset_models::flow_generator::FlowGenerator,
    data: &Path,
    task: &TaskName,
    instructions: &[String],
    conditioned: bool,
    tracks: FlowTracks,
    encoder: &dyn Encoder,
    cache: &FeatureCache,
    device: &Device,
) -> Result<FlowScores> {
    let dir = data.join(task.name()).join("human");
    let human = LeRobotDataset::open(&dir)
        .with_context(|| format!("{}: no human videos to evaluate on", dir.display()))?;
    let (instruction_of, lens) = known_instruction_ids(
        &human,
        &dir,
        instructions,
        "the flow generator was not trained with",
    )?;
    let samples = track_human(&human, &lens, tracks)?;
    if samples.is_empty() {
        bail!("{}: no action found in the videos", dir.display());
    }
    let wanted: Vec<(usize, usize)> = samples
        .iter()
        .map(|s| (s.episode, s.frames.start))
        .collect();
    let enc = encode_views(&human, &wanted, &Dihedral::all()[..1], encoder, cache)?;
    let flows: Vec<reset_tracks::Flow> = samples.iter().map(|s| s.flow.clone()).collect();
    let items: Vec<usize> = (0..samples.len()).collect();
    let ids = |idx: &[usize], dev: &Device| {
        conditioned.then(|| {
            let v: Vec<i64> = idx
                .iter()
                .map(|&i| instruction_of[samples[i].episode])
                .collect();
            Tensor::<1, Int>::from_data(TensorData::new(v, [idx.len()]), dev)
        })
    };
    let mut sc = score_flow_items(model, &enc, &flows, &items, &ids, device, |_, _, _| Ok(()))?;
    sc.name_actions(|i| (samples[i].episode, samples[i].frames.start));
    Ok(sc)
}

/// Which tracker makes the flows the networks learn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum FlowTracks {
    /// The dataset's recorded object poses (`sim.objects`): exact object flows, no
    /// manipulator (`reset_datagen::state_tracks`); simulated data only.
    State,
    /// Lucas–Kanade on the video frames: for video without object states.
    Klt,
}

impl FlowTracks {
    pub(crate) fn name(self) -> &'static str {
        match self {
            Self::State => "state",
            Self::Klt => "klt",
        }
    }
}

/// What one episode's tracking needs, loaded once.
enum EpisodeSource {
    Frames(Vec<Vec<u8>>),
    /// Every frame's object states and, where the dataset records it, drawing order.
    States(
        Vec<reset_datagen::dynamics_data::ObjectState>,
        Option<reset_datagen::state_tracks::DrawRanks>,
    ),
}

/// Tracks clips of one dataset's episodes, loading each episode once (clips come in episode
/// order) and showing progress per episode.
struct ClipTracker<'a> {
    ds: &'a LeRobotDataset,
    tracks: FlowTracks,
    /// Query points held still by the object-state tracker (those on the robot parked in
    /// human videos), per grid size.
    still: Option<(usize, Vec<bool>)>,
    parked_robot: bool,
    loaded: Option<(usize, EpisodeSource)>,
    klt: KltTracker,
    pb: indicatif::ProgressBar,
}

impl<'a> ClipTracker<'a> {
    /// `parked_robot`: the videos show the robot parked at home (human videos).
    fn new(ds: &'a LeRobotDataset, tracks: FlowTracks, what: &str, parked_robot: bool) -> Self {
        Self {
            ds,
            tracks,
            still: None,
            parked_robot,
            loaded: None,
            klt: KltTracker::default(),
            pb: crate::progress_bar(
                ds.num_episodes() as u64,
                format!("tracking {what} ({})", tracks.name()),
            ),
        }
    }

    /// The actions of episode `k` read from its frames
    /// ([`reset_tracks::frame_split::split_by_frames`]) when this tracker works on video: a
    /// Lucas–Kanade track loses the objects the hand covers, the frames keep their before and
    /// after. `None` for object-state tracks, which are exact and split by re-tracking.
    fn actions(&mut self, k: usize) -> Result<Option<Vec<Range<usize>>>, TrackError> {
        self.load(k)?;
        match &self.loaded.as_ref().expect("loaded above").1 {
            EpisodeSource::Frames(frames) => {
                let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
                reset_tracks::frame_split::split_by_frames(
                    &refs,
                    224,
                    224,
                    &reset_tracks::frame_split::FrameSplitConfig::default(),
                )
                .map(Some)
            }
            EpisodeSource::States(..) => Ok(None),
        }
    }

    /// Tracks of `range` of episode `k`, a `grid`×`grid` query grid on its first frame.
    fn track(&mut self, k: usize, range: Range<usize>, grid: usize) -> Result<Tracks, TrackError> {
        let bad = |message: String| TrackError::Format {
            path: self.ds.root().to_path_buf(),
            message,
        };
        self.load(k)?;
        let queries = grid_queries(224, 224, grid);
        match &self.loaded.as_ref().expect("loaded above").1 {
            EpisodeSource::Frames(frames) => {
                let clip = frames.get(range.clone()).ok_or_else(|| {
                    bad(format!(
                        "episode {k}: frames {range:?} are outside the video"
                    ))
                })?;
                let refs: Vec<&[u8]> = clip.iter().map(Vec::as_slice).collect();
                self.klt.track(&refs, 224, 224, &queries)
            }
            EpisodeSource::States(states, ranks) => {
                if self.parked_robot && self.still.as_ref().map(|s| s.0) != Some(grid) {
                    let mask = reset_datagen::state_tracks::on_parked_robot(224, &queries);
                    self.still = Some((grid, mask));
                }
                let still = self.still.as_ref().map_or(&[][..], |s| &s.1[..]);
                reset_datagen::state_tracks::clip_tracks(
                    states,
                    ranks.as_deref(),
                    range,
                    224,
                    &queries,
                    still,
                )
            }
        }
    }

    /// Load episode `k` (once: clips come in episode order).
    fn load(&mut self, k: usize) -> Result<(), TrackError> {
        if self.loaded.as_ref().map(|l| l.0) == Some(k) {
            return Ok(());
        }
        let bad = |message: String| TrackError::Format {
            path: self.ds.root().to_path_buf(),
            message,
        };
        let source = match self.tracks {
            FlowTracks::Klt => {
                EpisodeSource::Frames(self.ds.frames(k, CAMERA).map_err(|e| bad(e.to_string()))?)
            }
            FlowTracks::State => {
                let (states, ranks) =
                    reset_datagen::state_tracks::episode_states_and_draw_ranks(self.ds, k)
                        .map_err(|e| bad(e.to_string()))?;
                EpisodeSource::States(states, ranks)
            }
        };
        self.loaded = Some((k, source));
        self.pb.set_position(k as u64);
        Ok(())
    }
}

impl Drop for ClipTracker<'_> {
    fn drop(&mut self) {
        self.pb.finish_and_clear();
    }
}

/// Flows of every primitive of a robot-play dataset, labelled by its end-effector log.
fn track_play(play: &LeRobotDataset, tracks: FlowTracks) -> Result<Vec<PlaySample>> {
    let mut tracker = ClipTracker::new(play, tracks, "play clips", false);
    Ok(play_samples(play, Sampling::Even, |k, range| {
        tracker.track(k, range, 20)
    })?)
}

/// Flows of every primitive of a robot-play dataset, cut and labelled by reading the gripper
/// in its video.
fn track_play_video(
    play: &LeRobotDataset,
    tracks: FlowTracks,
    look: &reset_tracks::gripper::GripperLook,
) -> Result<Vec<PlaySample>> {
    let tracker = std::cell::RefCell::new(ClipTracker::new(play, tracks, "play clips", false));
    Ok(reset_datagen::samples::play_samples_from_video(
        play,
        Sampling::Even,
        look,
        |k| Ok(play.frames(k, CAMERA)?),
        |k, range| tracker.borrow_mut().track(k, range, 20),
    )?)
}

/// Per-action flows of a human-video dataset (`lens`: frames per episode): the videos are
/// split into actions by their motion (from the frames for Lucas–Kanade, by re-tracking for
/// object-state tracks), each action re-tracked from where the scene was left.
fn track_human(
    human: &LeRobotDataset,
    lens: &[usize],
    tracks: FlowTracks,
) -> Result<Vec<FlowSample>> {
    let tracker = std::cell::RefCell::new(ClipTracker::new(human, tracks, "human videos", true));
    Ok(human_flow_samples_split(
        lens,
        Sampling::Even,
        |k| tracker.borrow_mut().actions(k),
        |k, range, grid| tracker.borrow_mut().track(k, range, grid),
    )?)
}

/// Encoded frames of some episodes: one `[20, 20, C]` grid per frame.
struct Encoded {
    grids: Vec<Vec<f32>>,
    shape: [usize; 3],
}

/// Encode the given `(episode, frame)` pairs of `ds` through the cache.
fn encode_frames(
    ds: &LeRobotDataset,
    wanted: &[(usize, usize)],
    encoder: &dyn Encoder,
    cache: &FeatureCache,
) -> Result<Encoded> {
    encode_views(ds, wanted, &[Dihedral::IDENTITY], encoder, cache)
}

/// Encode every view (`views`, dihedral transforms of the frame) of the given `(episode,
/// frame)` pairs through the cache: grid `i · views.len() + j` is view `j` of pair `i`.
fn encode_views(
    ds: &LeRobotDataset,
    wanted: &[(usize, usize)],
    views: &[Dihedral],
    encoder: &dyn Encoder,
    cache: &FeatureCache,
) -> Result<Encoded> {
    let mut grids = Vec::with_capacity(wanted.len() * views.len());
    let mut shape = [0; 3];
    let pb = crate::progress_bar((wanted.len() * views.len()) as u64, "encoding frames");
    let mut episodes: Vec<usize> = wanted.iter().map(|w| w.0).collect();
    episodes.dedup();
    for k in episodes {
        let frames = ds.frames(k, CAMERA)?;
        let picks: Vec<usize> = wanted.iter().filter(|w| w.0 == k).map(|w| w.1).collect();
        let mut rgb = Vec::new();
        for &f in &picks {
            let Some(frame) = frames.get(f) else {
                bail!("{}: episode {k} has no frame {f}", ds.root().display());
            };
            for view in views {
                if *view == Dihedral::IDENTITY {
                    rgb.extend_from_slice(frame);
                } else {
                    rgb.extend(view.apply_rgb(frame, 224));
                }
            }
        }
        let n = picks.len() * views.len();
        // Keyed by the pixels themselves: a dataset regenerated at the same path (new
        // renderer, new seed) must miss the old entries, and hashing a frame costs far less
        // than encoding it.
        let (feats, _) = cache.encode(encoder, &rgb, [n, 224, 224], None, 16)?;
        for f in feats {
            shape = [f.shape[0], f.shape[1], f.shape[2]];
            grids.push(f.data);
        }
        pb.inc(n as u64);
    }
    pb.finish_and_clear();
    Ok(Encoded { grids, shape })
}

fn batch_tensor(enc: &Encoded, idx: &[usize], device: &Device) -> Tensor<4> {
    let [h, w, c] = enc.shape;
    let data: Vec<f32> = idx
        .iter()
        .flat_map(|&i| enc.grids[i].iter().copied())
        .collect();
    Tensor::from_data(TensorData::new(data, [idx.len(), h, w, c]), device)
}

/// Scores of every grid of `enc` (`ids`: each grid's instruction id, empty if unconditioned).
fn predict(net: &ScoreNet, enc: &Encoded, ids: &[i64], device: &Device) -> Vec<f32> {
    let all: Vec<usize> = (0..enc.grids.len()).collect();
    all.chunks(64)
        .flat_map(|c| {
            net.forward(batch_tensor(enc, c, device), ids_tensor(ids, c, device))
                .into_data()
                .try_to_vec::<f32>()
                .unwrap_or_default()
        })
        .collect()
}

/// Spearman rank correlation (average ranks for ties).
pub fn spearman(a: &[f32], b: &[f32]) -> f64 {
    fn ranks(v: &[f32]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            for &k in &idx[i..=j] {
                r[k] = (i + j) as f64 / 2.0;
            }
            i = j + 1;
        }
        r
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let (mut num, mut da, mut db) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        num += (x - ma) * (y - mb);
        da += (x - ma).powi(2);
        db += (y - mb).powi(2);
    }
    if da == 0.0 || db == 0.0 {
        0.0
    } else {
        num / (da * db).sqrt()
    }
}

/// Area under the ROC curve of `pos` scoring above `neg` (ties count half).
pub fn auroc(pos: &[f32], neg: &[f32]) -> f64 {
    let mut wins = 0.0;
    for p in pos {
        for n in neg {
            wins += if p > n {
                1.0
            } else if p == n {
                0.5
            } else {
                0.0
            };
        }
    }
    wins / (pos.len() * neg.len()).max(1) as f64
}

/// The mean of the rates at which `pos` scores above `t` and `neg` at or below it.
fn balanced_accuracy(pos: &[f32], neg: &[f32], t: f32) -> f64 {
    let tpr = pos.iter().filter(|&&p| p > t).count() as f64 / pos.len().max(1) as f64;
    let tnr = neg.iter().filter(|&&n| n <= t).count() as f64 / neg.len().max(1) as f64;
    0.5 * (tpr + tnr)
}

/// The threshold between `pos` (above) and `neg` (below) with the best balanced accuracy:
/// the midpoint between two adjacent sorted scores.
pub fn best_threshold(pos: &[f32], neg: &[f32]) -> (f32, f64) {
    let mut all: Vec<f32> = pos.iter().chain(neg).copied().collect();
    all.sort_by(f32::total_cmp);
    let mut best = (all.first().copied().unwrap_or(0.0), 0.0);
    for w in all.windows(2) {
        let t = 0.5 * (w[0] + w[1]);
        let acc = balanced_accuracy(pos, neg, t);
        if acc > best.1 {
            best = (t, acc);
        }
    }
    best
}

/// Each episode's id among the `known` instructions, and its length in frames; an episode
/// with another instruction is an error naming `dir` (`why`: who lacks the instruction).
fn known_instruction_ids(
    ds: &LeRobotDataset,
    dir: &Path,
    known: &[String],
    why: &str,
) -> Result<(Vec<i64>, Vec<usize>)> {
    let found = ds.episode_instructions()?;
    let ids = found
        .ids
        .iter()
        .enumerate()
        .map(|(k, &id)| {
            let text = &found.texts[id as usize];
            match known.iter().position(|t| t == text) {
                Some(i) => Ok(i as i64),
                None => bail!(
                    "{}: episode {k} has the instruction `{text}`, which {why}",
                    dir.display()
                ),
            }
        })
        .collect::<Result<_>>()?;
    Ok((ids, found.lens))
}

/// The ids of items `idx` (`None` when the network is unconditioned: fewer than two
/// instructions).
fn ids_tensor(ids: &[i64], idx: &[usize], device: &Device) -> Option<Tensor<1, Int>> {
    (!ids.is_empty()).then(|| {
        let v: Vec<i64> = idx.iter().map(|&i| ids[i]).collect();
        Tensor::from_data(TensorData::new(v, [idx.len()]), device)
    })
}

/// What the score network does with the ID demos' first frames (anchor states).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ScoreAnchors {
    /// Only judge the held-out figures and the threshold against them (the default and the
    /// benchmark's, as the paper: the score is learned from human videos alone).
    HeldOutOnly,
    /// Also learn four fifths of them, labelled 0 (`--learn-anchors`). Why one would: the
    /// human videos end in the anchor states people make, which can be narrower than the
    /// demos' starts (serve's people always leave both plates on their spots, while half its
    /// demos start with the other plate elsewhere); the full benchmark's serve network, which
    /// never saw those starts, scored 11 of its 20 anchors above 4.6, which put its threshold
    /// at 8.0, above some OOD starts. Learned, they score −1.1 to 3.6 and Ĉ is 5.0. It is not
    /// `train score`'s default (ReSET's OOD success did not rise then: serve 46% → 42.5%,
    /// carrot_bowl 34% → 34%), but the benchmark's serve network has used it since
    /// 2026-12-24, when over four splits it raised serve's anchor rate by 5 points
    /// (`recipes::score_anchors`).
    Learned,
}

pub(crate) fn train_score(
    job: &Job,
    task: &TaskName,
    anchor_use: ScoreAnchors,
) -> Result<serde_json::Value> {
    let t0 = Instant::now();
    let task_dir = job.data.join(task.name());
    let (_, human) = open_human(job, task)?;
    let demos_dir = task_dir.join("demos_id");
    let demos = LeRobotDataset::open(&demos_dir)
        .with_context(|| format!("{}: no ID demos (anchor states)", demos_dir.display()))?;
    let device = Device::flex();
    let encoder = crate::encoder::default_encoder(job.encoder, &device)?;
    let cache = FeatureCache::new(job.cache);
    let labels = score_samples(&human)?;
    // Multi-task: readiness depends on the instruction, so the network is conditioned on it
    // (the anchors are the ID demos, each with its own instruction).
    let reset_dataset::EpisodeInstructions {
        texts: instructions,
        ids: episode_instruction,
        ..
    } = human.episode_instructions()?;
    let conditioned = instructions.len() > 1;
    let (mut item_ids, anchor_ids) = if conditioned {
        let items: Vec<i64> = labels
            .iter()
            .map(|s| episode_instruction[s.episode])
            .collect();
        let why = format!("no human video of {} has", task.name());
        let (anchors, _) = known_instruction_ids(&demos, &demos_dir, &instructions, &why)?;
        (items, anchors)
    } else {
        (Vec::new(), Vec::new())
    };
    let wanted: Vec<(usize, usize)> = labels.iter().map(|s| (s.episode, s.frame)).collect();
    let mut frames = encode_frames(&human, &wanted, &encoder, &cache)?;
    let anchors_wanted: Vec<(usize, usize)> = (0..demos.num_episodes()).map(|k| (k, 0)).collect();
    let anchors = encode_frames(&demos, &anchors_wanted, &encoder, &cache)?;

    // Hold out a fifth of the videos (and, when they are learned, of the anchors).
    let (train_eps, val_eps) = train_val_split(human.num_episodes(), 0.2, job.seed);
    let (train_anchors, val_anchors) = match anchor_use {
        ScoreAnchors::Learned => train_val_split(demos.num_episodes(), 0.2, job.seed ^ 0xA7C4),
        ScoreAnchors::HeldOutOnly => (Vec::new(), (0..demos.num_episodes()).collect()),
    };
    // The items: every human frame with its parabolic label, then the learned anchors with
    // label 0 appended (items past `labels.len()` index `train_anchors`; the indices of the
    // human frames are unchanged).
    let mut train_idx: Vec<usize> = (0..labels.len())
        .filter(|&i| train_eps.contains(&labels[i].episode))
        .collect();
    train_idx.extend(labels.len()..labels.len() + train_anchors.len());
    let mut item_label: Vec<f32> = labels.iter().map(|s| s.label).collect();
    for &k in &train_anchors {
        frames.grids.push(anchors.grids[k].clone());
        item_label.push(0.0);
        if conditioned {
            item_ids.push(anchor_ids[k]);
        }
    }
    let train_dev = device.clone().autodiff();
    let n_instructions = if conditioned { instructions.len() } else { 0 };
    let config = score_config(job, frames.shape[2], n_instructions)?;
    let net = config.init(&mut Init::new(&train_dev, job.seed));
    let (net, optim) = fit(
        job,
        net,
        &train_idx,
        50,
        "training score network",
        |net, idx| {
            let x = batch_tensor(&frames, idx, &train_dev);
            let y: Vec<f32> = idx.iter().map(|&i| item_label[i]).collect();
            let y = Tensor::<1>::from_data(TensorData::new(y, [idx.len()]), &train_dev);
            net.loss(x, ids_tensor(&item_ids, idx, &train_dev), y)
        },
    )?;
    let model = net.valid();
    let pred = predict(&model, &frames, &item_ids, &device);
    let all_anchor_pred = predict(&model, &anchors, &anchor_ids, &device);
    let mut anchor_pred: Vec<f32> = val_anchors.iter().map(|&k| all_anchor_pred[k]).collect();
    // Held-out: Spearman per video, OOD first frames against the held-out anchors.
    let videos = video_scores(&labels, &pred, &val_eps);
    let rhos: Vec<f64> = videos.iter().map(|v| v.spearman).collect();
    let starts: Vec<f32> = videos.iter().map(|v| v.first).collect();
    // With only a fifth of the demos held out, the held-out videos' last frames (where
    // people stopped: anchor states) are judged as anchors too.
    if anchor_use == ScoreAnchors::Learned {
        anchor_pred.extend(videos.iter().map(|v| v.last));
    }
    let spearman_mean = rhos.iter().sum::<f64>() / rhos.len().max(1) as f64;
    let auc = auroc(&starts, &anchor_pred);
    let (threshold, balanced) = best_threshold(&starts, &anchor_pred);
    let train_seconds = t0.elapsed().as_secs_f64();
    let config_json = serde_json::to_value(&config)?;
    // `instructions`: those the network is conditioned on (none for one instruction);
    // `task_instructions`: every instruction of the task's videos, which is where the
    // controller of a task of one's own takes the list an observation indexes from.
    let state = json!({"task": task.name(), "threshold": threshold, "encoder": encoder.name(),
                       "encoder_weights": encoder.weight_hash(),
                       "instructions": if conditioned { instructions.clone() } else { Vec::new() },
                       "task_instructions": instructions});
    let report = json!({
        "task": task.name(),
        "auroc": auc,
        "spearman": spearman_mean,
        // Each held-out video's own rank correlation (their mean is `spearman`): with a
        // handful of videos one bad video is most of a miss.
        "spearman_per_video": rhos,
        "threshold": threshold,
        "threshold_balanced_accuracy": balanced,
        "instructions": if conditioned { instructions.len() } else { 0 },
        "held_out_videos": val_eps.len(),
        "anchor_states": anchor_pred.len(),
        "anchors_learned": train_anchors.len(),
        // What the threshold was chosen on: the held-out videos' first frames (to be
        // rearranged) and the demos' first frames (anchor states).
        "held_out_start_scores": starts,
        "anchor_scores": anchor_pred,
        "train_frames": train_idx.len(),
        "steps": job.steps,
        "train_seconds": train_seconds,
    });
    finish_run(job, &model, &optim, (&config_json, &state), &report)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_object_is_where_most_of_the_most_moved_points_are() {
        // One point moved most: right when the person moved it.
        assert!(moves_the_right_object(&[0.0, 9.0, 2.0], &[1]));
        assert!(!moves_the_right_object(&[0.0, 9.0, 2.0], &[2]));
        // A group of four moved as one, one of them (the last) off the person's object: the
        // majority decides, not which tied point comes last.
        let group = [9.0, 9.0, 0.5, 9.0, 9.0];
        assert!(moves_the_right_object(&group, &[0, 1, 3]));
        // Half is not a majority.
        assert!(!moves_the_right_object(&group, &[0, 1]));
        assert!(!moves_the_right_object(&[], &[]));
    }

    #[test]
    fn moving_points_weigh_as_much_as_the_still_ones() {
        // Four points over two steps: point 1 moves 3 px in total, point 2 only 1 px (still);
        // point 3 is lost at step 1. Weight of a moving point: 3 still / 1 moving = 3.
        let mut dxy = vec![[0.0f32; 2]; 8];
        dxy[1] = [1.5, 0.0];
        dxy[4 + 1] = [1.5, 0.0];
        dxy[2] = [1.0, 0.0];
        let mut visible = vec![true; 8];
        visible[4 + 3] = false;
        let flow = reset_tracks::Flow {
            steps: 2,
            points: 4,
            dxy,
            visible,
        };
        assert_eq!(
            motion_balanced_mask(&flow, MotionBalance::Full),
            vec![1.0, 3.0, 1.0, 1.0, 1.0, 3.0, 1.0, 0.0]
        );
        let r = 3.0f32.sqrt();
        assert_eq!(
            motion_balanced_mask(&flow, MotionBalance::Sqrt),
            vec![1.0, r, 1.0, 1.0, 1.0, r, 1.0, 0.0]
        );
        assert_eq!(
            motion_balanced_mask(&flow, MotionBalance::None),
            flow.tracked_prefix()
        );
        // Nothing moves: the plain mask.
        let still = reset_tracks::Flow {
            steps: 1,
            points: 2,
            dxy: vec![[0.0; 2]; 2],
            visible: vec![],
        };
        assert_eq!(
            motion_balanced_mask(&still, MotionBalance::Full),
            vec![1.0, 1.0]
        );
    }

    #[test]
    fn dihedral_labels_follow_the_camera() {
        let label = WorldLabel {
            class: reset_sim::PrimitiveClass::PickPlace,
            params: [0.1, 0.05, -0.1, 0.0, 0.3],
        };
        let fx = Dihedral {
            flip_x: true,
            ..Dihedral::IDENTITY
        };
        let m = dihedral_label(label, fx);
        // The table is centred on the image: mirroring the columns negates x; the object's
        // turn over the carry (0.3 rad counter-clockwise) is clockwise in the mirror.
        for (a, b) in [(m.params[0], -0.1), (m.params[1], 0.05), (m.params[2], 0.1)] {
            assert!((a - b).abs() < 1e-4, "{:?}", m.params);
        }
        assert_eq!(m.params[4], -0.3, "{:?}", m.params);
        // A quarter turn of the frame (transpose, then mirror the columns) turns the carry's
        // path but not how far the object turns on it.
        let quarter = Dihedral {
            transpose: true,
            flip_x: true,
            ..Dihedral::IDENTITY
        };
        assert_eq!(dihedral_label(label, quarter).params[4], 0.3);
        let rot = WorldLabel {
            class: reset_sim::PrimitiveClass::Rotate,
            params: [0.0, 0.0, 0.0, 0.0, 0.5],
        };
        assert_eq!(dihedral_label(rot, fx).params[4], -0.5);
        let both = Dihedral {
            flip_x: true,
            flip_y: true,
            ..Dihedral::IDENTITY
        };
        assert_eq!(
            dihedral_label(rot, both).params[4],
            0.5,
            "a half turn is no mirror"
        );
        for v in Dihedral::all() {
            let back = dihedral_label(dihedral_label(label, v), v);
            if !v.transpose || (v.flip_x == v.flip_y) {
                // Involutions: applying twice is the identity.
                for k in 0..4 {
                    assert!((back.params[k] - label.params[k]).abs() < 1e-4, "{v:?}");
                }
            }
        }
    }

    #[test]
    fn rank_statistics_match_hand_values() {
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[10.0, 20.0, 30.0, 40.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        // Ranks (0, 1, 2, 3) vs (1, 0, 3, 2): 1 − 6·4/(4·15) = 0.6.
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[2.0, 1.0, 4.0, 3.0]) - 0.6).abs() < 1e-12);
        assert_eq!(auroc(&[3.0, 4.0], &[1.0, 2.0]), 1.0);
        assert_eq!(auroc(&[1.0], &[1.0]), 0.5);
        assert_eq!(auroc(&[1.0, 3.0], &[2.0]), 0.5);
        let (t, acc) = best_threshold(&[5.0, 6.0], &[1.0, 2.0]);
        assert_eq!((t, acc), (3.5, 1.0));
    }
}
