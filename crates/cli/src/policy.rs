//! `reset-il eval`, `reset-il rollout`, `reset-il policy bench` and `policy serve` (in
//! [`crate::serve`]): every method through the
//! one [`reset_policy::Policy`] interface, built by name from its trained runs
//! ([`crate::methods`]).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use reset_encoders::burn::tensor::Device;
use reset_policy::eval::{evaluate, summarize};
use reset_policy::harness::{observe, run_policy, RolloutEvent, RolloutOptions};
use reset_policy::reset::Grounding;
use reset_policy::TaskName;
use reset_render::{draw_flow, draw_primitive, save_gif, score_strip, Frame, GifFrames, Renderer};
use reset_sim::protocol::scenarios;
use reset_sim::{Embodiment, Episode, EpisodeSpec, ScenarioSet, Start, TaskId};
use serde_json::json;

use crate::methods::{build, check_method, BuildOptions, Layout};

/// Where the trained runs are and how the ReSET controller is put together.
#[derive(Args, Clone)]
pub struct MethodArgs {
    /// Method: reset, reset-naive, dp, dynamics-dp, flow-matching.
    #[arg(long)]
    method: String,
    #[arg(long)]
    task: String,
    /// Trained runs (see `reset-il bench`; layout in the README).
    #[arg(long, default_value = "out/runs")]
    runs: PathBuf,
    /// The default encoder's weights.
    #[arg(long, default_value = "out/cache/encoders/sim-cnn-v1.safetensors")]
    encoder: PathBuf,
    /// ReSET controllers only: stop at hand-over (no base policy), to measure the
    /// rearrangement alone.
    #[arg(long)]
    no_base: bool,
    /// ReSET only: where primitive positions come from (flow-snap, the default: the predicted
    /// flow's moved points through the camera model, grasp and press points then snapped onto
    /// the object the image shows there; flow: without the snap; network: the reduction
    /// policy's parameters, as the paper). The class is the reduction policy's, voted over
    /// its readings of the patch grid shifted by a cell each way.
    #[arg(long, default_value = "flow-snap")]
    grounding: String,
    /// At most this many primitives before hand-over (K).
    #[arg(long, default_value_t = 3)]
    max_primitives: usize,
    /// ReSET only: once rearranging, also refine below Ĉ while the predicted flow still moves
    /// the last-moved group (by default the paper's loop: the score alone decides).
    #[arg(long)]
    refine: bool,
    /// ReSET only: rearrange while the score is above this Ĉ, instead of the threshold stored
    /// with the score network (chosen on held-out data): for sweeping it.
    #[arg(long)]
    threshold: Option<f32>,
    /// ReSET only: scale every turn read from the predicted flow by this factor before it is
    /// made (1: as read), for calibrating a generator whose turns run long or short; choose it
    /// on the validation set, report on the extended one.
    #[arg(long, default_value_t = 1.0)]
    turn_gain: f32,
}

impl MethodArgs {
    /// The method's task (the simulator's, or a task of one's own), runs and options.
    fn parse(&self) -> Result<(TaskName, Layout, BuildOptions)> {
        check_method(&self.method)?;
        let task = TaskName::parse(&self.task)?;
        let layout = Layout {
            runs: self.runs.clone(),
            encoder: self.encoder.clone(),
        };
        let opts = BuildOptions {
            no_base: self.no_base,
            grounding: self.grounding.parse::<Grounding>()?,
            max_primitives: self.max_primitives,
            score_every_step: false,
            refine: self.refine,
            threshold: self.threshold,
            turn_gain: self.turn_gain,
        };
        Ok((task, layout, opts))
    }

    /// [`MethodArgs::parse`] for commands that run simulated episodes (`what`): the task must
    /// be one of the simulator's.
    fn parse_sim(&self, what: &str) -> Result<(TaskId, Layout, BuildOptions)> {
        let (task, layout, opts) = self.parse()?;
        Ok((task.require_sim(what)?, layout, opts))
    }
}

#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    method: MethodArgs,
    /// Which starts of the scenario set: id, ood or all.
    #[arg(long, default_value = "ood")]
    starts: String,
    /// Scenario set: test (the paper's 15) or extended (100).
    #[arg(long, default_value = "extended")]
    set: String,
    /// Evaluate only the first N scenarios of the selection.
    #[arg(long)]
    limit: Option<usize>,
    /// Write every rollout (primitives, events, object poses) as JSON lines here.
    #[arg(long)]
    rollouts: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

/// The scenarios of `set` for `task` whose start is `starts` (id, ood, all).
pub fn select_scenarios(task: TaskId, set: &str, starts: &str) -> Result<Vec<EpisodeSpec>> {
    let set: ScenarioSet = set.parse()?;
    let all = scenarios(task, set);
    Ok(match starts {
        "id" => all.into_iter().filter(|s| !s.start.is_ood()).collect(),
        "ood" => all.into_iter().filter(|s| s.start.is_ood()).collect(),
        "all" => all,
        other => bail!("unknown --starts `{other}` (valid: id, ood, all)"),
    })
}

pub fn run_eval(args: EvalArgs) -> Result<()> {
    let (task, layout, opts) = args.method.parse_sim("evaluation")?;
    let mut specs = select_scenarios(task, &args.set, &args.starts)?;
    if let Some(n) = args.limit {
        specs.truncate(n);
    }
    let device = Device::flex();
    let mut policy = build(&args.method.method, &task.into(), &layout, opts, &device)?;
    let t0 = Instant::now();
    let pb = crate::progress_bar(
        specs.len() as u64,
        format!("{} on {}", args.method.method, task.name()),
    );
    let rollouts = evaluate(policy.as_mut(), &specs, RolloutOptions::default(), |r| {
        pb.set_message(format!(
            "last: {}",
            if r.success { "success" } else { "failure" }
        ));
        pb.inc(1);
    })?;
    pb.finish_and_clear();
    if let Some(path) = &args.rollouts {
        let mut text = String::new();
        for r in &rollouts {
            text.push_str(&serde_json::to_string(r)?);
            text.push('\n');
        }
        reset_dataset::fsutil::atomic_bytes(path, text.as_bytes())?;
    }
    let summary = summarize(&args.method.method, task.name(), &rollouts);
    let mut value = serde_json::to_value(&summary)?;
    value["set"] = json!(args.set);
    value["starts"] = json!(args.starts);
    value["seconds"] = json!(t0.elapsed().as_secs_f64());
    // What the DP (or ReSET's base DP) sampled with; null for policies that sample nothing.
    let noise_scale = policy.sampling_noise_scale();
    value["noise_scale"] = json!(noise_scale);
    if args.json {
        println!("{value}");
    } else {
        println!(
            "{} on {} ({} {} starts): success {:.2} [{:.2}, {:.2}] of {}, anchor at hand-over {:.2}, {:.1} primitives per episode",
            summary.method,
            summary.task,
            args.set,
            args.starts,
            summary.success,
            summary.ci95[0],
            summary.ci95[1],
            summary.n,
            summary.anchor_rate,
            summary.mean_primitives
        );
        if let Some(s) = noise_scale {
            println!("sampled with initial noise scale {s}");
        }
    }
    Ok(())
}

#[derive(Args)]
pub struct RolloutArgs {
    #[command(flatten)]
    method: MethodArgs,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start: `id` or one of the task's OOD variants (default: the first variant).
    #[arg(long)]
    start: Option<String>,
    /// The animation to write.
    #[arg(long)]
    gif: PathBuf,
    /// Also write a contact sheet (PNG) of the key frames: the start, each predicted flow, the
    /// hand-over and the end.
    #[arg(long)]
    sheet: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

/// Run one episode and write its animation: the predicted flow over the frame before each
/// primitive, the score over time in a strip below.
pub fn run_rollout(args: RolloutArgs) -> Result<()> {
    let (task, layout, mut opts) = args.method.parse_sim("a rollout")?;
    opts.score_every_step = true;
    let start = match &args.start {
        Some(s) => Start::parse(task, s)?,
        None => Start::Ood(task.task().variants()[0].to_string()),
    };
    let spec = EpisodeSpec {
        task,
        start,
        seed: args.seed,
    };
    let device = Device::flex();
    let mut policy = build(&args.method.method, &task.into(), &layout, opts, &device)?;
    let rollout = animate(policy.as_mut(), &spec, &args.gif, args.sheet.as_deref())?;
    let value = json!({
        "method": rollout.method,
        "task": rollout.task,
        "start": rollout.start,
        "seed": rollout.seed,
        "success": rollout.success,
        "anchor_at_handover": rollout.anchor_at_handover,
        "steps": rollout.steps,
        "primitives": rollout.primitives,
        "gif": args.gif.display().to_string(),
    });
    if args.json {
        println!("{value}");
    } else {
        eprintln!("wrote {}", args.gif.display());
        println!(
            "{} on {} ({}, seed {}): {}, anchor at hand-over {}, {} primitives, {} steps",
            rollout.method,
            rollout.task,
            rollout.start,
            rollout.seed,
            if rollout.success {
                "success"
            } else {
                "failure"
            },
            rollout.anchor_at_handover,
            rollout.primitives.len(),
            rollout.steps
        );
    }
    Ok(())
}

/// Run `policy` on `spec` and write the animation to `gif` (the predicted flow over the frame
/// before each primitive, held for a second; the score over time in a strip below when the
/// policy reports one) and, if asked, a contact sheet of the key frames to `sheet`.
pub fn animate(
    policy: &mut dyn reset_policy::Policy,
    spec: &EpisodeSpec,
    gif: &std::path::Path,
    sheet: Option<&std::path::Path>,
) -> Result<reset_policy::Rollout> {
    let mut ep = Episode::build(spec, Embodiment::Robot)?;
    let mut renderer = Renderer::new(224, 224);
    // Frames with the events of the step at which they were shown.
    let mut frames: Vec<(Frame, u64, Vec<RolloutEvent>)> = Vec::new();
    let rollout = run_policy(&mut ep, policy, RolloutOptions::default(), |e, ev| {
        frames.push((renderer.render(&e.scene), e.scene.steps(), ev.to_vec()))
    })?;
    let scores: Vec<(u64, f32)> = rollout
        .events
        .iter()
        .filter_map(|e| match e {
            RolloutEvent::Score { step, score, .. } => Some((*step, *score)),
            _ => None,
        })
        .collect();
    let threshold = rollout
        .events
        .iter()
        .find_map(|e| match e {
            RolloutEvent::Score { threshold, .. } => Some(*threshold),
            _ => None,
        })
        .unwrap_or(0.0);
    let t_max = rollout.steps.max(1);
    let camera = reset_render::Camera::new(224, 224);
    let mut out = Vec::with_capacity(frames.len() + 20);
    let mut key = Vec::new();
    for (frame, step, events) in &frames {
        let mut f = frame.clone();
        if let Some(RolloutEvent::Flow { dxy, grid, .. }) = events
            .iter()
            .find(|e| matches!(e, RolloutEvent::Flow { .. }))
        {
            // Hold the predicted flow, and the primitive made of it, for a second before the
            // primitive runs.
            let mut shown = draw_flow(&f, dxy, *grid, 2.0 * 224.0 / 60.0);
            if let Some(RolloutEvent::Primitive { primitive, .. }) = events
                .iter()
                .find(|e| matches!(e, RolloutEvent::Primitive { .. }))
            {
                shown = draw_primitive(&shown, primitive, &camera);
            }
            let shown = if scores.is_empty() {
                shown
            } else {
                score_strip(&shown, &scores, threshold, t_max, *step, 48)
            };
            key.push(shown.clone());
            out.extend(std::iter::repeat_n(shown, 10));
        }
        if !scores.is_empty() {
            f = score_strip(&f, &scores, threshold, t_max, *step, 48);
        }
        if out.is_empty()
            || events
                .iter()
                .any(|e| matches!(e, RolloutEvent::Handover { .. }))
        {
            key.push(f.clone());
        }
        out.push(f);
    }
    if let Some(last) = out.last().cloned() {
        key.push(last.clone());
        out.extend(std::iter::repeat_n(last, 10));
    }
    if let Some(path) = sheet {
        if let Some(sheet) = reset_render::contact_sheet(&key, key.len().min(4)) {
            reset_render::save_png(path, &sheet)?;
        }
    }
    save_gif(
        gif,
        &GifFrames {
            frames: &out,
            fps: 10.0,
        },
    )?;
    Ok(rollout)
}

#[derive(Args)]
pub struct PolicyArgs {
    #[command(subcommand)]
    command: PolicyCommand,
}

#[derive(Subcommand)]
enum PolicyCommand {
    /// Time one decision of a method: for reset, score + flow + primitive on OOD starts; for
    /// the Diffusion Policy types, one action chunk. Prints the median.
    Bench {
        #[command(flatten)]
        method: MethodArgs,
        /// Timed repetitions.
        #[arg(long, default_value_t = 30)]
        repeats: usize,
        #[arg(long)]
        json: bool,
    },
    /// How much a camera calibration moves a method's decisions: the first decision on the
    /// extended set's first OOD starts seen directly and through the camera (the view
    /// projected into its frame and rectified back, as `serve --camera` does), compared.
    CameraCheck {
        #[command(flatten)]
        method: MethodArgs,
        /// The calibration (as for `serve --camera`).
        #[arg(long)]
        camera: PathBuf,
        /// OOD starts compared.
        #[arg(long, default_value_t = 20)]
        starts: usize,
        #[arg(long)]
        json: bool,
    },
    /// Serve a method to a robot's control loop: one JSON request per line on stdin
    /// (`{"reset": {"instruction": 0, "seed": 7}}`, then `{"act": {"image": "frame.png",
    /// "state": [x, y, θ, close, press]}}` per control step; or the frame as `"png_base64"`,
    /// or as `"rgb_base64"` with `"width"` and `"height"`), one reply per line on stdout (`{"step", "command":
    /// {"kind": "action"|"primitive"|"pick_place_turn"|"done", ...}, "events"}`, or
    /// `{"error"}` for a bad request, after which it goes on). Frames are 224×224 from above,
    /// or any camera's with `--camera`; coordinates are the simulator's table frame (m,
    /// origin at the table's centre).
    Serve {
        #[command(flatten)]
        method: MethodArgs,
        /// A real camera's calibration (JSON: `image_width`, `image_height`,
        /// `table_corners_px`: where the table's far-left, far-right, near-right and near-left
        /// corners appear): its frames, of that size, are rectified onto the simulator's
        /// 224×224 top-down view before the policy sees them.
        #[arg(long)]
        camera: Option<PathBuf>,
        /// States in and commands out in the robot's base frame: the table frame's pose in it,
        /// `x,y,theta` (m, m, rad; the table's centre, and its x axis's heading). Turns stay
        /// turns; the events stay in the table frame and the image.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        table_in_robot: Vec<f32>,
    },
}

pub fn run_policy_command(args: PolicyArgs) -> Result<()> {
    match args.command {
        PolicyCommand::Bench {
            method,
            repeats,
            json,
        } => bench(&method, repeats.max(1), json),
        PolicyCommand::CameraCheck {
            method,
            camera,
            starts,
            json,
        } => {
            let (task, layout, opts) = method.parse_sim("the camera check")?;
            let camera = crate::serve::CameraCalibration::load(&camera)?;
            let specs: Vec<_> = select_scenarios(task, "extended", "ood")?
                .into_iter()
                .take(starts.max(1))
                .collect();
            let device = Device::flex();
            let mut policy = build(&method.method, &task.into(), &layout, opts, &device)?;
            let mut report = crate::serve::camera_check(policy.as_mut(), &specs, &camera)?;
            report["method"] = json!(method.method);
            report["task"] = json!(task.name());
            if json {
                println!("{report}");
            } else {
                println!(
                    "{} on {}: {} of {} first decisions the same kind through the camera; \
                     points a median {} cm apart (at most {}), displacements {} cm, angles \
                     {}°, scores moved {}",
                    method.method,
                    task.name(),
                    report["same_kind"],
                    report["starts"],
                    report["median_apart_cm"],
                    report["max_apart_cm"],
                    report["median_motion_apart_cm"],
                    report["median_angle_apart_deg"],
                    report["median_score_moved"]
                );
            }
            Ok(())
        }
        PolicyCommand::Serve {
            method,
            camera,
            table_in_robot,
        } => {
            let (task, layout, opts) = method.parse()?;
            let camera = camera
                .as_deref()
                .map(crate::serve::CameraCalibration::load)
                .transpose()?;
            let table_in_robot = match table_in_robot.as_slice() {
                [] => None,
                &[x, y, theta] if [x, y, theta].iter().all(|v| v.is_finite()) => {
                    Some(reset_sim::Pose::new(x, y, theta))
                }
                other => {
                    bail!("--table-in-robot {other:?}: three finite numbers x,y,theta (m, m, rad)")
                }
            };
            let device = Device::flex();
            let policy = build(&method.method, &task, &layout, opts, &device)?;
            crate::serve::serve_stdio(policy, task, &method.runs, camera, table_in_robot)
        }
    }
}

fn bench(args: &MethodArgs, repeats: usize, json: bool) -> Result<()> {
    let (task, layout, opts) = args.parse_sim("timing on the simulator's starts")?;
    let device = Device::flex();
    let specs = select_scenarios(task, "extended", "ood")?;
    let mut renderer = Renderer::new(224, 224);
    let observations: Vec<_> = specs
        .iter()
        .take(repeats)
        .map(|s| Episode::build(s, Embodiment::Robot).map(|e| observe(&mut renderer, &e, 224)))
        .collect::<std::result::Result<_, _>>()?;
    let mut times = Vec::with_capacity(repeats);
    let what = match args.method.as_str() {
        "reset" | "reset-naive" => {
            let nets = crate::methods::reset_networks(
                &layout,
                &task.into(),
                args.method == "reset-naive",
                opts.grounding,
                &device,
            )?;
            let controller = reset_policy::reset::ResetController::new(&args.method, nets, None);
            // One warm-up decision (allocations, caches).
            controller.decide(&observations[0])?;
            for i in 0..repeats {
                let obs = &observations[i % observations.len()];
                let t = Instant::now();
                let (_, proposal) = controller.decide(obs)?;
                times.push(t.elapsed().as_secs_f64() * 1e3);
                if proposal.is_none() {
                    eprintln!("note: an OOD start scored below the threshold (no primitive timed)");
                }
            }
            "score + flow + primitive"
        }
        _ => {
            let mut policy = build(&args.method, &task.into(), &layout, opts, &device)?;
            // Every `act` that samples a new chunk is timed: reset before each, so each call
            // samples one.
            for i in 0..=repeats {
                let obs = &observations[i % observations.len()];
                policy.reset(task.name(), obs.instruction);
                let t = Instant::now();
                policy.act(obs)?;
                if i > 0 {
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            "one action chunk"
        }
    };
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let reference = host_reference_ms();
    let value = json!({
        "method": args.method,
        "task": task.name(),
        "what": what,
        "median_ms": median,
        "min_ms": times[0],
        "max_ms": times[times.len() - 1],
        "repeats": times.len(),
        "threads": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        "host_reference_ms": reference,
        "median_per_reference": median / reference,
    });
    if json {
        println!("{value}");
    } else {
        println!(
            "{} on {}: {what} median {:.1} ms (min {:.1}, max {:.1}, {} runs)",
            args.method,
            task.name(),
            median,
            times[0],
            times[times.len() - 1],
            times.len()
        );
        println!(
            "host reference: {reference:.1} ms ({:.2} decisions' worth)",
            median / reference
        );
    }
    Ok(())
}

/// Side of the host reference's square matrices.
const REFERENCE_SIDE: usize = 256;

/// A fixed workload timed in the same run as a benchmark, so that figures from different
/// sittings can be compared as ratios: the same code's decision time moved 1.5× within one
/// session as the shared host slowed. The median of 5 single-threaded 256 × 256 × 256 f32
/// matrix products (plain loops, no library), in ms.
fn host_reference_ms() -> f64 {
    let n = REFERENCE_SIDE;
    // Fixed, non-trivial entries (a constant matrix would let the work be folded away).
    let a: Vec<f32> = (0..n * n)
        .map(|i| ((i * 7919) % 1000) as f32 * 1e-3)
        .collect();
    let b: Vec<f32> = (0..n * n)
        .map(|i| ((i * 104_729) % 1000) as f32 * 1e-3)
        .collect();
    let mut c = vec![0.0f32; n * n];
    let mut times: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            c.fill(0.0);
            for i in 0..n {
                for k in 0..n {
                    let aik = a[i * n + k];
                    let row = &b[k * n..(k + 1) * n];
                    for (cij, bkj) in c[i * n..(i + 1) * n].iter_mut().zip(row) {
                        *cij += aik * bkj;
                    }
                }
            }
            std::hint::black_box(&c);
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}
