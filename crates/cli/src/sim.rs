//! `reset-il sim …`: the simulator's commands.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use reset_agents::eval::{agent_rates, AgentRates};
use reset_agents::{run_episode, Agent, RunOptions, ScriptedAgent};
use reset_render::{
    contact_sheet, save_gif, save_png, spread_indices, GifFrames, Jitter, Renderer,
};
use reset_sim::protocol::{scenarios, ScenarioSet};
use reset_sim::{Action, Embodiment, Episode, EpisodeSpec, SimRng, Start, TaskId};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args)]
pub struct SimArgs {
    #[command(subcommand)]
    command: Option<SimCommand>,
    /// Output directory of the demo (when no subcommand is given).
    #[arg(long, default_value = "out/sim-demo")]
    out: PathBuf,
}

#[derive(Subcommand)]
enum SimCommand {
    /// List the tasks with their variants, instructions and time limits.
    Tasks {
        #[arg(long)]
        json: bool,
    },
    /// Render the start of an episode to a PNG.
    Render {
        #[command(flatten)]
        episode: EpisodeArgs,
        /// Image side in pixels.
        #[arg(long, default_value_t = 224)]
        size: u32,
        /// Colour/lighting jitter strength (0 = none), seeded by --seed.
        #[arg(long, default_value_t = 0.0)]
        jitter: f32,
        /// Draw the scene as the camera of this calibration (the JSON of `policy serve
        /// --camera`) would see it: its frame size, the table where its corners say, dark
        /// beyond. For trying a lab's calibration on simulated scenes.
        #[arg(long)]
        camera: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a scripted agent on an episode and write a GIF.
    Rollout {
        #[command(flatten)]
        episode: EpisodeArgs,
        #[arg(long, value_enum, default_value_t = AgentKind::Expert)]
        agent: AgentKind,
        #[arg(long, default_value_t = 224)]
        size: u32,
        #[arg(long)]
        gif: PathBuf,
        /// Also write a contact sheet PNG of 8 frames spread over the rollout.
        #[arg(long)]
        sheet: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Rates of the scripted agents (expert, human rearranger, demo replay) per task.
    Agents {
        #[arg(long, default_value = "extended")]
        set: String,
        /// Comma-separated task names (default: all).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        /// ID expert demos the replay agent may choose from.
        #[arg(long, default_value_t = 20)]
        demos: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        json: bool,
    },
    /// Simulation speed: control steps/s (state only, and with a 96×96 image per step) and
    /// 224×224 frames/s, per task, on one thread.
    Bench {
        /// Timed repetitions; the median is reported.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        #[arg(long)]
        json: bool,
    },
    /// Random low-level actions across tasks and play scenes, checking physics invariants.
    Soak {
        #[arg(long, default_value_t = 1_000_000)]
        actions: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args, Clone)]
struct EpisodeArgs {
    /// Task name (see `reset-il sim tasks`).
    #[arg(long)]
    task: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// `id` or an OOD variant name of the task (default: the task's first OOD variant).
    #[arg(long)]
    variant: Option<String>,
}

impl EpisodeArgs {
    fn spec(&self) -> Result<EpisodeSpec> {
        let task: TaskId = self.task.parse()?;
        let start = match &self.variant {
            Some(v) => Start::parse(task, v)?,
            None => Start::Ood(task.task().variants()[0].to_string()),
        };
        Ok(EpisodeSpec {
            task,
            start,
            seed: self.seed,
        })
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum AgentKind {
    Expert,
    Human,
}

pub fn run(args: SimArgs) -> Result<()> {
    match args.command {
        None => demo(&args.out),
        Some(SimCommand::Tasks { json }) => tasks(json),
        Some(SimCommand::Render {
            episode,
            size,
            jitter,
            camera,
            out,
        }) => render(&episode.spec()?, size, jitter, camera.as_deref(), &out),
        Some(SimCommand::Rollout {
            episode,
            agent,
            size,
            gif,
            sheet,
            json,
        }) => {
            let r = rollout(&episode.spec()?, agent, size, &gif, sheet.as_deref())?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                eprintln!("wrote {}", gif.display());
                println!(
                    "success: {}  in_distribution: {}  steps: {}",
                    r["success"], r["in_distribution"], r["steps"]
                );
            }
            Ok(())
        }
        Some(SimCommand::Agents {
            set,
            tasks,
            demos,
            seed,
            json,
        }) => agents(&set, &tasks, demos, seed, json),
        Some(SimCommand::Bench { repeats, json }) => bench(repeats.max(1), json),
        Some(SimCommand::Soak {
            actions,
            seed,
            json,
        }) => soak(actions, seed, json),
    }
}

fn check_size(size: u32) -> Result<()> {
    if !(16..=2048).contains(&size) {
        bail!("--size {size} is out of range (16..=2048 pixels)");
    }
    Ok(())
}

fn tasks(json: bool) -> Result<()> {
    let list: Vec<_> = TaskId::ALL
        .iter()
        .map(|t| {
            let task = t.task();
            json!({
                "name": t.name(),
                "description": task.description(),
                "variants": task.variants(),
                "instructions": task.instructions(),
                "time_limit_s": task.time_limit(),
            })
        })
        .collect();
    if json {
        println!("{}", json!({ "tasks": list }));
    } else {
        for t in TaskId::ALL {
            let task = t.task();
            println!("{:<18} {}", t.name(), task.description());
            println!(
                "{:<18} variants: id, {}; time limit {} s",
                "",
                task.variants().join(", "),
                task.time_limit()
            );
        }
    }
    Ok(())
}

fn render(
    spec: &EpisodeSpec,
    size: u32,
    jitter: f32,
    camera: Option<&Path>,
    out: &Path,
) -> Result<()> {
    check_size(size)?;
    let camera = camera
        .map(crate::serve::CameraCalibration::load)
        .transpose()?;
    let ep = Episode::build(spec, Embodiment::Robot)?;
    let j = if jitter > 0.0 {
        Jitter::sample(&mut SimRng::new(spec.seed ^ 0x11), jitter)
    } else {
        Jitter::NONE
    };
    let mut r = Renderer::with_jitter(size, size, j);
    let view = r.render(&ep.scene);
    let frame = match camera {
        None => view,
        Some(c) => reset_render::Frame {
            rgb: c.project(&view.rgb, size)?,
            width: c.image_width,
            height: c.image_height,
        },
    };
    save_png(out, &frame)?;
    eprintln!(
        "wrote {} ({} {} seed {}: \"{}\")",
        out.display(),
        spec.task,
        spec.start.label(),
        spec.seed,
        ep.instruction_text()
    );
    Ok(())
}

/// Run an agent and write the GIF; returns the result as JSON.
fn rollout(
    spec: &EpisodeSpec,
    kind: AgentKind,
    size: u32,
    gif: &Path,
    sheet: Option<&Path>,
) -> Result<serde_json::Value> {
    check_size(size)?;
    let embodiment = if kind == AgentKind::Human {
        Embodiment::Human
    } else {
        Embodiment::Robot
    };
    let mut ep = Episode::build(spec, embodiment)?;
    let mut agent: Box<dyn Agent> = match kind {
        AgentKind::Expert => Box::new(ScriptedAgent::expert()),
        AgentKind::Human => Box::new(ScriptedAgent::human_for(spec)),
    };
    let mut r = Renderer::new(size, size);
    let mut frames = vec![r.render(&ep.scene)];
    let opts = RunOptions {
        stop_on_success: kind == AgentKind::Expert,
        max_steps: None,
    };
    let res = run_episode(&mut ep, agent.as_mut(), opts, |e, _| {
        frames.push(r.render(&e.scene))
    })?;
    if let Some(path) = sheet {
        let picks: Vec<_> = spread_indices(frames.len(), 8)
            .into_iter()
            .map(|k| frames[k].clone())
            .collect();
        save_png(
            path,
            &contact_sheet(&picks, 4).expect("frames share one size"),
        )?;
    }
    // Hold the last frame for a second so the end state is visible.
    let last = frames.last().cloned().expect("at least the start frame");
    frames.extend(std::iter::repeat_n(last, 10));
    save_gif(
        gif,
        &GifFrames {
            frames: &frames,
            fps: 10.0,
        },
    )?;
    Ok(json!({
        "task": spec.task.name(),
        "start": spec.start.label(),
        "seed": spec.seed,
        "agent": agent.name(),
        "instruction": ep.instruction_text(),
        "success": res.success,
        "in_distribution": res.in_distribution,
        "steps": res.steps,
        "primitives": res.primitives,
        "gif": gif.display().to_string(),
    }))
}

fn parse_tasks(names: &[String]) -> Result<Vec<TaskId>> {
    if names.is_empty() {
        return Ok(TaskId::ALL.to_vec());
    }
    names
        .iter()
        .map(|n| n.parse::<TaskId>().map_err(Into::into))
        .collect()
}

fn agents(set: &str, names: &[String], demos: usize, seed: u64, json: bool) -> Result<()> {
    let set: ScenarioSet = set.parse()?;
    if demos == 0 {
        bail!("--demos must be at least 1");
    }
    let tasks = parse_tasks(names)?;
    let t0 = Instant::now();
    let mut out: BTreeMap<&str, AgentRates> = BTreeMap::new();
    for task in tasks {
        let pb = crate::progress_bar(scenarios(task, set).len() as u64, task.name());
        let rates = agent_rates(task, set, demos, seed, || pb.inc(1))?;
        pb.finish_and_clear();
        out.insert(task.name(), rates);
    }
    if json {
        println!(
            "{}",
            json!({ "set": set.name(), "tasks": out, "wall_seconds": t0.elapsed().as_secs_f64() })
        );
    } else {
        println!(
            "{:<18} {:>9} {:>10} {:>12} {:>9} {:>10} {:>5} {:>5}",
            "task",
            "expert_id",
            "expert_ood",
            "human_anchor",
            "replay_id",
            "replay_ood",
            "n_id",
            "n_ood"
        );
        for (name, r) in &out {
            println!(
                "{:<18} {:>9.3} {:>10.3} {:>12.3} {:>9.3} {:>10.3} {:>5} {:>5}",
                name,
                r.expert_id,
                r.expert_ood,
                r.human_anchor_ood,
                r.replay_id,
                r.replay_ood,
                r.n_id,
                r.n_ood
            );
        }
    }
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Step a copy of every start scene through its actions, calling `after` after each step.
fn replay<'a>(
    runs: impl Iterator<Item = (&'a reset_sim::Scene, &'a [Action])>,
    mut after: impl FnMut(&reset_sim::Scene),
) -> Result<()> {
    for (start, actions) in runs {
        let mut s = start.clone();
        for a in actions {
            s.step(a)?;
            after(&s);
        }
        std::hint::black_box(&s);
    }
    Ok(())
}

fn bench(repeats: usize, json: bool) -> Result<()> {
    let mut per_task = BTreeMap::new();
    for task in TaskId::ALL {
        // Workload: the expert's actions on the 15 test scenarios, recorded once and replayed
        // open-loop (so only simulation is timed). Replaying from the same start reproduces
        // the same trajectory bit for bit.
        let mut episodes: Vec<(Episode, Vec<Action>)> = Vec::new();
        for spec in scenarios(task, ScenarioSet::Test) {
            let start = Episode::build(&spec, Embodiment::Robot)?;
            let mut ep = start.clone();
            let mut actions = Vec::new();
            run_episode(
                &mut ep,
                &mut ScriptedAgent::expert(),
                RunOptions::default(),
                |_, a| actions.push(*a),
            )?;
            episodes.push((start, actions));
        }
        let steps: usize = episodes.iter().map(|(_, a)| a.len()).sum();
        let time = |f: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
            let mut samples = Vec::new();
            for _ in 0..repeats {
                let t = Instant::now();
                f()?;
                samples.push(t.elapsed().as_secs_f64());
            }
            Ok(median(samples))
        };
        let expert_runs = || episodes.iter().map(|(e, a)| (&e.scene, a.as_slice()));
        let state = time(&mut || replay(expert_runs(), |_| {}))?;
        let mut r96 = Renderer::new(96, 96);
        let mut buf = Vec::new();
        let image = time(&mut || replay(expert_runs(), |s| r96.render_into(s, &mut buf)))?;
        // Contact-heavy workload: random actions (grasps, pushes, drags) from the same starts.
        let mut rng = SimRng::new(7);
        let random: Vec<Vec<Action>> = episodes
            .iter()
            .map(|_| reset_sim::soak::random_actions(&mut rng, 200))
            .collect();
        let random_steps: usize = random.iter().map(Vec::len).sum();
        let random_runs = || {
            episodes
                .iter()
                .zip(&random)
                .map(|((e, _), a)| (&e.scene, a.as_slice()))
        };
        let random_state = time(&mut || replay(random_runs(), |_| {}))?;
        // 224×224 frames of the same trajectories (rendering only).
        let mut scenes = Vec::new();
        for (start, actions) in &episodes {
            let mut s = start.scene.clone();
            for a in actions.iter().step_by(4) {
                s.step(a)?;
                scenes.push(s.clone());
            }
        }
        let mut r224 = Renderer::new(224, 224);
        let render = time(&mut || {
            for s in &scenes {
                r224.render_into(s, &mut buf);
            }
            std::hint::black_box(&buf);
            Ok(())
        })?;
        per_task.insert(
            task.name(),
            json!({
                "state_steps_per_s": steps as f64 / state,
                "image96_steps_per_s": steps as f64 / image,
                "render224_fps": scenes.len() as f64 / render,
                "random_state_steps_per_s": random_steps as f64 / random_state,
                "steps": steps,
            }),
        );
    }
    let report =
        json!({ "tasks": per_task, "threads": 1, "repeats": repeats, "statistic": "median" });
    if json {
        println!("{report}");
    } else {
        println!(
            "{:<18} {:>14} {:>16} {:>12} {:>16}",
            "task", "state steps/s", "96x96 img steps/s", "224x224 fps", "random steps/s"
        );
        for (name, v) in &per_task {
            let f = |k: &str| v[k].as_f64().unwrap_or(0.0);
            println!(
                "{:<18} {:>14.0} {:>16.0} {:>12.0} {:>16.0}",
                name,
                f("state_steps_per_s"),
                f("image96_steps_per_s"),
                f("render224_fps"),
                f("random_state_steps_per_s")
            );
        }
    }
    Ok(())
}

fn soak(actions: u64, seed: u64, json: bool) -> Result<()> {
    let t0 = Instant::now();
    let pb = crate::progress_bar(actions, "soak");
    let chunk = 50_000;
    let mut total = reset_sim::soak::SoakReport::default();
    let mut done = 0;
    while done < actions {
        let n = chunk.min(actions - done);
        let r = reset_sim::soak::soak(n, 400, seed.wrapping_add(done))?;
        total.steps += r.steps;
        total.scenes += r.scenes;
        total.non_finite += r.non_finite;
        total.outside_table += r.outside_table;
        total.safety_escapes += r.safety_escapes;
        total.safety_non_finite += r.safety_non_finite;
        total.rejected_actions += r.rejected_actions;
        done += n;
        pb.set_position(done);
    }
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    if json {
        let mut v = serde_json::to_value(&total)?;
        v["clean"] = json!(total.clean());
        v["steps_per_s"] = json!(total.steps as f64 / secs);
        println!("{v}");
    } else {
        println!("{total:?} in {secs:.1} s");
    }
    if !total.clean() {
        bail!("soak found physics failures: {total:?}");
    }
    Ok(())
}

/// `reset-il sim`: renders of every task's starts and rollouts of both scripted agents.
fn demo(out: &Path) -> Result<()> {
    let t0 = Instant::now();
    let mut summary = Vec::new();
    for task in TaskId::ALL {
        let dir = out.join(task.name());
        let mut starts = vec![Start::Id];
        starts.extend(
            task.task()
                .variants()
                .iter()
                .map(|v| Start::Ood(v.to_string())),
        );
        for start in &starts {
            let spec = EpisodeSpec {
                task,
                start: start.clone(),
                seed: 1,
            };
            render(
                &spec,
                224,
                0.0,
                None,
                &dir.join(format!("start_{}.png", start.label())),
            )?;
        }
        let ood = EpisodeSpec {
            task,
            start: starts[1].clone(),
            seed: 1,
        };
        let expert = rollout(
            &ood,
            AgentKind::Expert,
            224,
            &dir.join("expert.gif"),
            Some(&dir.join("expert_sheet.png")),
        )
        .context("expert rollout")?;
        let human = rollout(
            &ood,
            AgentKind::Human,
            224,
            &dir.join("human.gif"),
            Some(&dir.join("human_sheet.png")),
        )
        .context("human rollout")?;
        summary.push(format!(
            "{:<18} expert success {}  human left an anchor state {}",
            task.name(),
            expert["success"],
            human["in_distribution"]
        ));
    }
    for line in summary {
        println!("{line}");
    }
    println!(
        "wrote renders and rollout GIFs under {} in {:.1} s",
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
