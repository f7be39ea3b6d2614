//! `reset-il bench`: the paper's experiments in one command. Generates the data if missing,
//! trains every model (ReSET's three networks, the Diffusion Policy, every baseline) for every
//! task, evaluates every method on every task, runs the data-efficiency sweep, and writes a
//! report (`report.md`, `results.json`, PNG plots, GIF rollouts).
//!
//! Every stage is reused on a second run: datasets are reused by the generator, a trained run
//! is reused when its directory holds `bench-key.json` equal to the settings it would be
//! trained with, and every evaluated scenario is one JSON file. A DP-type run (`dp`,
//! `flow-matching`, `dynamics-dp`, the sweep) then chooses its sampling-noise scale on
//! validation ID starts (`bench-noise-scale.json` beside its key), as `reset-il train dp`
//! does, and before the evaluation ReSET chooses each task's turn gain on the validation
//! set's OOD starts without the base policy (`bench-turn-gain.json` beside the flow
//! generator's key; [`choose_turn_gain`]).
//!
//! On a cluster, `--stage data|train|eval` runs one stage and `--shard i/n` splits it: every
//! stage is a fixed list of work units (datasets; trained runs; evaluated scenarios), and
//! shard `i` does the units whose index is `i` modulo `n`. Run the stages in order over a
//! shared output directory (a job array per stage, each depending on the previous), then
//! `bench merge`. Units are seeded by what they are, not by who runs them, so the merged
//! report is the one an unsharded run writes. Without `--stage` a shard generates and trains
//! whatever it lacks itself and splits only the evaluation. `bench merge` fails, listing
//! them, if some scenario files are missing.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use reset_datagen::{generate_play, generate_task_source, Source};
use reset_encoders::burn::tensor::Device;
use reset_nn::train::{plot_bars, plot_lines, Bars, Curve};
use reset_policy::eval::{
    evaluate, scene_levers, summarize, trace_covariance, trace_covariance_with_heading, wilson,
};
use reset_policy::harness::{run_policy, RolloutOptions};
use reset_policy::Rollout;
use reset_sim::protocol::scenarios;
use reset_sim::{Embodiment, Episode, EpisodeSpec, ScenarioSet, TaskId};
use serde::Serialize;
use serde_json::{json, Value};

use crate::methods::{build, check_method, diffusion_runner, BuildOptions, Layout, METHODS};
use crate::recipes::{flow_recipe, score_anchors, FlowRecipe};
use crate::train::{GroupHead, Job};

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    command: Option<BenchCommand>,
    /// The full size (the paper's data budget, the extended scenario set); default: quick.
    #[arg(long)]
    full: bool,
    /// Output directory (default: out/bench/quick or out/bench/full).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Comma-separated tasks (default: quick carrot_bowl, full all four).
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<String>,
    /// Comma-separated methods (default: all five).
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// Do only shard `i` of `n` (`i/n`, 0-based) of the stage's work; combine with `bench
    /// merge`.
    #[arg(long)]
    shard: Option<String>,
    /// Run one stage only (`data`, `train`, `eval`), each after the previous one has finished
    /// in every shard; default `all`.
    #[arg(long, value_enum, default_value = "all")]
    stage: Stage,
    /// A tiny scale for the command's own tests (seconds, meaningless numbers).
    #[arg(long, hide = true, conflicts_with = "full")]
    tiny: bool,
    /// The default encoder's weights (trained there first if missing).
    #[arg(long, default_value = "out/cache/encoders/sim-cnn-v1.safetensors")]
    encoder: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Trainings and evaluation episodes run at once (0: one per CPU core). The results do
    /// not depend on it.
    #[arg(long, default_value_t = 0)]
    jobs: usize,
    /// Print results.json on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Build the report from the scenario files of all shards in OUT.
    Merge {
        #[arg(long)]
        full: bool,
        #[arg(long, hide = true, conflicts_with = "full")]
        tiny: bool,
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        #[arg(long, value_delimiter = ',')]
        methods: Vec<String>,
        #[arg(long, default_value = "out/cache/encoders/sim-cnn-v1.safetensors")]
        encoder: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        json: bool,
    },
}

/// The stages of a benchmark run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Stage {
    /// Every stage (a shard generates and trains what it lacks, and evaluates its share).
    All,
    /// Generate the datasets.
    Data,
    /// Train every model (the datasets must be there).
    Train,
    /// Evaluate every method (the trained runs must be there).
    Eval,
}

/// Which of a stage's work units this process does: unit `k` (in the stage's fixed order)
/// belongs to shard `k mod n`.
struct Units {
    shard: usize,
    shards: usize,
    next: usize,
}

impl Units {
    /// Every unit.
    fn all() -> Self {
        Self::of((0, 1))
    }
    fn of((shard, shards): (usize, usize)) -> Self {
        Self {
            shard,
            shards,
            next: 0,
        }
    }
    /// Whether this process does the next unit.
    fn take(&mut self) -> bool {
        let k = self.next;
        self.next += 1;
        k % self.shards == self.shard
    }
}

/// Everything that sets the size of a benchmark run.
#[derive(Debug, Clone, Serialize)]
struct Scale {
    name: &'static str,
    demos: usize,
    human: usize,
    play_minutes: f32,
    /// Demos from the test mix for the sweep (the largest sweep size).
    mix: usize,
    sweep: Vec<usize>,
    score_steps: u64,
    flow_steps: u64,
    reduction_steps: u64,
    naive_steps: u64,
    dp_steps: u64,
    dynamics_steps: u64,
    /// Scenario set and how many of its OOD / ID scenarios are evaluated.
    set: ScenarioSet,
    ood_limit: Option<usize>,
    id_limit: Option<usize>,
    /// Sweep evaluation: OOD scenarios per size.
    sweep_limit: Option<usize>,
    /// Control-step limit per episode (None: the task's).
    max_steps: Option<u64>,
    /// Sampling-noise scales every DP-type run tries after training, largest first, the
    /// validation ID starts per scale and their step limit (`reset_policy::noise_scale`).
    /// Capped: a failing start runs to the limit, and 28 runs × 3 scales × 20 starts at the
    /// task's 300 steps would cost the full benchmark about 15 minutes; the DPs' ID successes
    /// come within about 110 steps.
    dp_noise_scales: Vec<f32>,
    dp_select_episodes: usize,
    dp_select_steps: Option<u64>,
    /// Turn gains ReSET tries per task on the validation set's OOD starts without the base
    /// policy before the evaluation, nearest 1 first (ties go to it), and how many starts
    /// (`None`: all). See [`choose_turn_gain`].
    turn_gains: Vec<f64>,
    turn_select_episodes: Option<usize>,
}

impl Scale {
    fn quick() -> Self {
        Self {
            name: "quick",
            demos: 20,
            human: 20,
            play_minutes: 3.0,
            mix: 40,
            sweep: vec![20, 40],
            score_steps: 150,
            flow_steps: 60,
            reduction_steps: 200,
            naive_steps: 100,
            dp_steps: 60,
            dynamics_steps: 600,
            set: ScenarioSet::Test,
            ood_limit: Some(4),
            id_limit: Some(2),
            sweep_limit: Some(4),
            max_steps: Some(150),
            dp_noise_scales: vec![1.0, 0.5],
            dp_select_episodes: 2,
            dp_select_steps: Some(150),
            turn_gains: vec![1.0, 0.95],
            turn_select_episodes: Some(4),
        }
    }

    fn pick(full: bool, tiny: bool) -> Self {
        match (full, tiny) {
            (true, _) => Self::full(),
            (_, true) => Self::tiny(),
            _ => Self::quick(),
        }
    }

    /// For the command's own end-to-end tests: every stage, in seconds.
    fn tiny() -> Self {
        Self {
            name: "tiny",
            demos: 3,
            human: 3,
            play_minutes: 1.0,
            mix: 4,
            sweep: vec![2, 4],
            score_steps: 2,
            flow_steps: 2,
            reduction_steps: 2,
            naive_steps: 2,
            dp_steps: 2,
            dynamics_steps: 2,
            set: ScenarioSet::Test,
            ood_limit: Some(1),
            id_limit: Some(1),
            sweep_limit: Some(1),
            max_steps: Some(12),
            dp_noise_scales: vec![1.0, 0.5],
            dp_select_episodes: 1,
            dp_select_steps: Some(12),
            turn_gains: vec![1.0, 0.95],
            turn_select_episodes: Some(1),
        }
    }

    fn full() -> Self {
        Self {
            name: "full",
            demos: 20,
            human: 20,
            play_minutes: 20.0,
            mix: 100,
            sweep: vec![20, 40, 60, 100],
            score_steps: 600,
            flow_steps: 800,
            reduction_steps: 1500,
            naive_steps: 800,
            dp_steps: 1500,
            dynamics_steps: 1500,
            set: ScenarioSet::Extended,
            ood_limit: None,
            id_limit: None,
            sweep_limit: Some(40),
            max_steps: None,
            dp_noise_scales: vec![1.0, 0.5, 0.25],
            dp_select_episodes: 20,
            dp_select_steps: Some(150),
            turn_gains: vec![1.0, 0.975, 0.95, 0.925, 0.9],
            turn_select_episodes: None,
        }
    }
}

/// The shard of this process: `(i, n)`.
fn parse_shard(s: Option<&str>) -> Result<(usize, usize)> {
    let Some(s) = s else { return Ok((0, 1)) };
    let (i, n) = s
        .split_once('/')
        .with_context(|| format!("--shard `{s}`: expected i/n, e.g. 0/4"))?;
    let (i, n): (usize, usize) = (
        i.trim()
            .parse()
            .with_context(|| format!("--shard `{s}`: i is not a number"))?,
        n.trim()
            .parse()
            .with_context(|| format!("--shard `{s}`: n is not a number"))?,
    );
    if n == 0 || i >= n {
        bail!("--shard `{s}`: need 0 ≤ i < n");
    }
    Ok((i, n))
}

struct Plan {
    scale: Scale,
    out: PathBuf,
    tasks: Vec<TaskId>,
    methods: Vec<&'static str>,
    encoder: PathBuf,
    seed: u64,
}

impl Plan {
    fn new(
        scale: Scale,
        out: Option<PathBuf>,
        tasks: &[String],
        methods: &[String],
        encoder: PathBuf,
        seed: u64,
    ) -> Result<Self> {
        let full = scale.name == "full";
        let out = out.unwrap_or_else(|| PathBuf::from("out/bench").join(scale.name));
        let tasks: Vec<TaskId> = if tasks.is_empty() {
            if full {
                TaskId::ALL.to_vec()
            } else {
                vec![TaskId::ALL[0]]
            }
        } else {
            tasks.iter().map(|t| t.parse()).collect::<Result<_, _>>()?
        };
        let methods: Vec<&'static str> = if methods.is_empty() {
            METHODS.to_vec()
        } else {
            methods
                .iter()
                .map(|m| check_method(m))
                .collect::<Result<_>>()?
        };
        Ok(Self {
            scale,
            out,
            tasks,
            methods,
            encoder,
            seed,
        })
    }
    fn data(&self) -> PathBuf {
        self.out.join("data")
    }
    fn layout(&self) -> Layout {
        Layout {
            runs: self.out.join("runs"),
            encoder: self.encoder.clone(),
        }
    }
    fn cache(&self) -> PathBuf {
        PathBuf::from("out/cache/features")
    }
}

pub fn run(args: BenchArgs) -> Result<()> {
    match args.command {
        Some(BenchCommand::Merge {
            full,
            tiny,
            out,
            tasks,
            methods,
            encoder,
            seed,
            json,
        }) => {
            let plan = Plan::new(
                Scale::pick(full, tiny),
                out,
                &tasks,
                &methods,
                encoder,
                seed,
            )?;
            let results = report(&plan, 0.0, json!({}))?;
            finish(&plan, &results, json)
        }
        None => {
            let t0 = Instant::now();
            let plan = Plan::new(
                Scale::pick(args.full, args.tiny),
                args.out,
                &args.tasks,
                &args.methods,
                args.encoder,
                args.seed,
            )?;
            let shard = parse_shard(args.shard.as_deref())?;
            eprintln!(
                "bench ({}): {} task(s), methods {}, into {}",
                plan.scale.name,
                plan.tasks.len(),
                plan.methods.join(", "),
                plan.out.display()
            );
            let stage = args.stage;
            let jobs = match args.jobs {
                0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
                n => n,
            };
            let units = |this: Stage| {
                if stage == this {
                    Units::of(shard)
                } else {
                    Units::all()
                }
            };
            // Each stage's wall time in this process (what a planner needs to see where a
            // run's time goes; the data stage includes the default encoder).
            let mut stage_seconds = serde_json::Map::new();
            let mut timed = |name: &str, f: &mut dyn FnMut() -> Result<()>| -> Result<()> {
                let t = Instant::now();
                f()?;
                stage_seconds.insert(name.into(), json!(t.elapsed().as_secs_f64()));
                Ok(())
            };
            if matches!(stage, Stage::All | Stage::Data) {
                timed("data", &mut || generate(&plan, units(Stage::Data), jobs))?;
            }
            if stage == Stage::Train {
                check_data(&plan)?;
            }
            if matches!(stage, Stage::All | Stage::Train) {
                timed("train", &mut || train_all(&plan, units(Stage::Train), jobs))?;
            }
            if matches!(stage, Stage::All | Stage::Eval) {
                timed("eval", &mut || evaluate_all(&plan, shard, jobs))?;
            }
            let next = match stage {
                Stage::Data => Some("--stage train"),
                Stage::Train => Some("--stage eval"),
                Stage::Eval | Stage::All if shard.1 > 1 => Some("`bench merge`"),
                Stage::Eval | Stage::All => None,
            };
            if let Some(next) = next {
                eprintln!(
                    "stage {:?}, shard {}/{} done; once every shard is, go on with {next} and the same options",
                    stage, shard.0, shard.1
                );
                return Ok(());
            }
            let results = report(&plan, t0.elapsed().as_secs_f64(), stage_seconds.into())?;
            finish(&plan, &results, args.json)
        }
    }
}

fn finish(plan: &Plan, results: &Value, json: bool) -> Result<()> {
    if json {
        println!("{results}");
    } else {
        println!(
            "wrote {} and {}",
            plan.out.join("report.md").display(),
            plan.out.join("results.json").display()
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Stage 1: data

/// The task datasets of a run, in the data stage's unit order (the shared play data is the
/// last unit).
fn task_datasets(plan: &Plan) -> Vec<(TaskId, Source, usize)> {
    let s = &plan.scale;
    plan.tasks
        .iter()
        .flat_map(|&task| {
            [
                (task, Source::DemosId, s.demos),
                (task, Source::DemosMix, s.mix),
                (task, Source::Human, s.human),
            ]
        })
        .collect()
}

fn generate(plan: &Plan, mut units: Units, jobs: usize) -> Result<()> {
    let s = &plan.scale;
    let data = &plan.data();
    // Every dataset is its own unit (its own directory); `jobs` workers take them in order.
    let mut todo: Vec<TrainUnit> = Vec::new();
    // The default encoder first: it learns from frames of its own (not from these datasets),
    // and every network of the next stage needs it, so one worker trains it while the others
    // generate (the train stage loads it, or trains it there if this stage did not run).
    if units.take() {
        todo.push(Box::new(move || {
            crate::encoder::default_encoder(&plan.encoder, &Device::flex())?;
            Ok(())
        }));
    }
    for (task, source, n) in task_datasets(plan) {
        if !units.take() {
            continue;
        }
        todo.push(Box::new(move || {
            let pb = crate::progress_bar(n as u64, format!("data {} {:?}", task.name(), source));
            generate_task_source(data, source, task, n, plan.seed, || pb.inc(1))?;
            pb.finish_and_clear();
            Ok(())
        }));
    }
    if units.take() {
        todo.push(Box::new(move || {
            let steps = (s.play_minutes * 600.0).round() as u64;
            let pb = crate::progress_bar(
                steps.div_ceil(reset_datagen::PLAY_EPISODE_STEPS as u64),
                "data robot play",
            );
            generate_play(data, s.play_minutes, plan.seed, || pb.inc(1))?;
            pb.finish_and_clear();
            Ok(())
        }));
    }
    run_units(todo, jobs)
}

/// Before a training stage run on its own: every dataset is there, as this run would
/// generate it (one error listing what is missing).
fn check_data(plan: &Plan) -> Result<()> {
    let data = plan.data();
    let seed = plan.seed;
    let mut missing: Vec<String> = task_datasets(plan)
        .into_iter()
        .filter(|&(task, source, n)| {
            !reset_datagen::is_generated(&data, source, Some(task), n as f64, seed)
        })
        .map(|(task, source, _)| source.dir(&data, Some(task)).display().to_string())
        .collect();
    let play_minutes = plan.scale.play_minutes as f64;
    if !reset_datagen::is_generated(&data, Source::Play, None, play_minutes, seed) {
        missing.push(Source::Play.dir(&data, None).display().to_string());
    }
    if !missing.is_empty() {
        bail!(
            "missing or incomplete dataset(s), generated for other settings or not yet: {}; run `reset-il bench --stage data` with the same options (every shard) first",
            missing.join(", ")
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Stage 2: training

/// The version of how the benchmark trains its models: bumped whenever a change to the
/// training code (data, features, losses) makes runs trained before it stale, so that a second
/// `bench` in an old output directory retrains them instead of reusing them.
const TRAINING_RECIPE: u32 = 4;

/// The version of the score network's training alone (2: conditioned on the instruction in
/// the multi-task case; 3: patch tokens carry their 2-D grid position; 4: the instruction
/// embedding starts at unit scale): bumping it retrains only the score networks, not every
/// model as [`TRAINING_RECIPE`] does. (The single-task networks draw no instruction
/// embedding, so version 4 retrains them to the same weights.)
const SCORE_RECIPE: u32 = 4;

/// The version of the reduction policy's training alone (2: a pick-and-place's turn seen
/// through a mirrored or turned view of the frame is mapped as a turn, not as a heading, and
/// the `cpu` preset predicts image-unit parameters, `ReductionConfig::image_params`; 3: a
/// batch of 128 clips, `crate::train::REDUCTION_BATCH`): bumping it retrains the reduction
/// policy and what is evaluated with it.
const REDUCTION_RECIPE: u32 = 3;

/// Train into `dir` unless it already holds a run made with `key` (and this
/// [`TRAINING_RECIPE`]).
fn reuse_or_train(dir: &Path, key: &Value, train: impl FnOnce() -> Result<Value>) -> Result<()> {
    let mut key = key.clone();
    key["recipe"] = json!(TRAINING_RECIPE);
    let key = &key;
    let key_path = dir.join("bench-key.json");
    if read_json(&key_path) == *key && dir.join("metrics.json").exists() {
        eprintln!("reusing {}", dir.display());
        return Ok(());
    }
    let t0 = Instant::now();
    train().with_context(|| format!("training {}", dir.display()))?;
    eprintln!(
        "trained {} in {:.0} s",
        dir.display(),
        t0.elapsed().as_secs_f64()
    );
    write_json(&key_path, key)?;
    Ok(())
}

fn job<'a>(
    plan: &'a Plan,
    out: &'a Path,
    cache: &'a Path,
    data: &'a Path,
    steps: u64,
    batch: usize,
) -> Job<'a> {
    Job {
        data,
        out,
        encoder: &plan.encoder,
        cache,
        steps,
        batch,
        lr: crate::train::DEFAULT_LR,
        seed: plan.seed,
        tracks: crate::train::FlowTracks::State,
        // The benchmark trains the cpu presets.
        net: crate::net_config::NetChoice::default(),
    }
}

fn needs(plan: &Plan, m: &str) -> bool {
    plan.methods.contains(&m)
}

/// A unit of work (a dataset to generate, a model to train) waiting for a worker.
pub(crate) type TrainUnit<'a> = Box<dyn FnOnce() -> Result<()> + Send + 'a>;

fn train_all(plan: &Plan, mut units: Units, jobs: usize) -> Result<()> {
    let s = &plan.scale;
    let layout = plan.layout();
    let (data, cache) = (plan.data(), plan.cache());
    // The encoder first (trained once per machine, cached; normally by the data stage).
    crate::encoder::default_encoder(&plan.encoder, &Device::flex())?;
    let key = |what: &str, steps: u64, extra: Value| json!({"what": what, "steps": steps, "seed": plan.seed, "scale": s.name, "extra": extra});
    // The runs that learn from robot play carry its generator version, so that play data
    // regenerated by a newer simulator retrains them (and only them).
    let play = Source::Play.generator_version();
    // Likewise the runs that learn from human videos carry theirs.
    let human = Source::Human.generator_version();
    let (layout, data, cache, key) = (&layout, &data, &cache, &key);
    let dynamics_buf = layout.runs.join("dynamics");
    let dynamics_dir = &dynamics_buf;

    let dynamics_lock = std::sync::Mutex::new(());
    // The dynamics model is one unit; a shard that trains a task's Dynamics-DP without it
    // trains it too (deterministic, so every shard gets the same model).
    let train_dynamics = || {
        let _only_one = dynamics_lock.lock().unwrap_or_else(|e| e.into_inner());
        reuse_or_train(
            dynamics_dir,
            &key("dynamics", s.dynamics_steps, json!({"play": play})),
            || {
                let settings = reset_policy::dynamics_dp::DynamicsSettings {
                    steps: s.dynamics_steps,
                    seed: plan.seed,
                    ..Default::default()
                };
                let pb = crate::progress_bar(s.dynamics_steps, "training dynamics model");
                let r = reset_policy::dynamics_dp::train_dynamics(
                    &Source::Play.dir(data, None),
                    &settings,
                    dynamics_dir,
                    |_, loss| {
                        pb.set_message(format!("loss {loss:.4}"));
                        pb.inc(1);
                    },
                )?;
                pb.finish_and_clear();
                let v = serde_json::to_value(&r)?;
                write_json(&dynamics_dir.join("metrics.json"), &v)?;
                Ok(v)
            },
        )
    };
    // This process's units, in the stage's fixed order; run below by `jobs` workers. Units are
    // independent (each writes its own run directory) except for the dynamics model, which the
    // Dynamics-DP units train under a lock if it is not there yet.
    let mut todo: Vec<(f64, TrainUnit)> = Vec::new();
    let dp_needed = ["reset", "reset-naive", "dp"]
        .iter()
        .any(|m| needs(plan, m));
    if needs(plan, "reset") && units.take() {
        todo.push((
            cost("reduction", s.reduction_steps),
            Box::new(move || {
                let dir = layout.reduction();
                reuse_or_train(
                    &dir,
                    &key(
                        "reduction",
                        s.reduction_steps,
                        json!({"play": play, "reduction_recipe": REDUCTION_RECIPE}),
                    ),
                    || {
                        crate::train::train_reduction(
                            &job(
                                plan,
                                &dir,
                                cache,
                                data,
                                s.reduction_steps,
                                crate::train::REDUCTION_BATCH,
                            ),
                            &crate::train::Labels::Log,
                        )
                    },
                )
            }),
        ));
    }
    let train_dynamics = &train_dynamics;
    if needs(plan, "dynamics-dp") && units.take() {
        todo.push((cost("dynamics", s.dynamics_steps), Box::new(train_dynamics)));
    }
    for &task in &plan.tasks {
        let t = task.name();
        if (needs(plan, "reset") || needs(plan, "reset-naive")) && units.take() {
            todo.push((
                cost("score", s.score_steps),
                Box::new(move || {
                    let dir = layout.task_run(task.name(), "score");
                    let anchors = score_anchors(task);
                    let mut extra =
                        json!({"task": t, "score_recipe": SCORE_RECIPE, "human": human});
                    // Only a run that learns the anchors names them (the others keep their
                    // keys).
                    if anchors == crate::train::ScoreAnchors::Learned {
                        extra["anchors"] = json!("learned");
                    }
                    reuse_or_train(&dir, &key("score", s.score_steps, extra), || {
                        crate::train::train_score(
                            &job(plan, &dir, cache, data, s.score_steps, 32),
                            &task.into(),
                            anchors,
                        )
                    })
                }),
            ));
        }
        let FlowRecipe {
            augment,
            group,
            steps,
            members,
        } = flow_recipe(task, s.flow_steps);
        // The generator (`flow`, the plan's seed) and its turn members (`flow-k`, seed + k −
        // 1, at the plan's flow steps).
        let generators = std::iter::once((layout.task_run(t, "flow"), steps, plan.seed, None))
            .chain((2..members + 2).map(|k| {
                let seed = plan.seed + k as u64 - 1;
                (layout.flow_member(t, k), s.flow_steps, seed, Some(k))
            }));
        for (dir, steps, seed, member) in generators {
            if !(needs(plan, "reset") && units.take()) {
                continue;
            }
            todo.push((
                cost("flow", steps),
                Box::new(move || {
                    // The key names the learning rate (runs from before it was raised have
                    // none, and are retrained) and, where it is not the default, the
                    // augmentation (so the other tasks' runs keep their keys).
                    let lr = crate::train::FLOW_LR;
                    let mut extra = json!({"task": t, "lr": lr, "human": human});
                    if augment != crate::train::FlowAugment::NONE {
                        extra["balance"] = json!(augment.balance);
                        extra["shift"] = json!(augment.shift);
                    }
                    // The group head's runs name it and its sharpness (runs from before the
                    // sharpness have none, and are retrained).
                    match group {
                        GroupHead::Off => {}
                        GroupHead::PerInstruction => extra["group_head"] = json!(true),
                        GroupHead::Chosen(k) => extra["group_places"] = json!(k),
                    }
                    if group != GroupHead::Off {
                        extra["group_sharpness"] = json!(crate::train::GROUP_SHARPNESS);
                        // Places whose gate starts at "placed" (runs from before start at
                        // 0.5), and chosen places chosen by appearance, one of them.
                        extra["placed_gate"] = json!(true);
                        // Its held-out figures are computed with the members moving as one
                        // (runs from before have the soft blend's in their metrics; the
                        // weights are the same).
                        extra["hard_members"] = json!(true);
                    }
                    if matches!(group, GroupHead::Chosen(_)) {
                        extra["choice"] = json!("appearance, hard");
                    }
                    let mut run_key = key("flow", steps, extra);
                    if let Some(k) = member {
                        run_key["extra"]["member"] = json!(k);
                        run_key["seed"] = json!(seed);
                    }
                    reuse_or_train(&dir, &run_key, || {
                        crate::train::train_flow(
                            &Job {
                                lr,
                                seed,
                                ..job(plan, &dir, cache, data, steps, 16)
                            },
                            &task.into(),
                            false,
                            augment,
                            group,
                            None,
                        )
                    })
                }),
            ));
        }
        if needs(plan, "reset-naive") && units.take() {
            todo.push((
                cost("naive", s.naive_steps),
                Box::new(move || {
                    let dir = layout.task_run(task.name(), "naive");
                    let naive_key = key(
                        "naive",
                        s.naive_steps,
                        json!({"task": t, "play": play, "human": human}),
                    );
                    reuse_or_train(&dir, &naive_key, || {
                        crate::train::train_naive(
                            &job(plan, &dir, cache, data, s.naive_steps, 32),
                            &task.into(),
                        )
                    })
                }),
            ));
        }
        use reset_models::diffusion_policy::Objective;
        // A DP-type unit's cost at the task's own steps; the wider UNet costs 1.6× the step time.
        let dp_cost = |kind: &str, objective| {
            let width = if dp_unet_widths(task, objective).is_some() {
                1.6
            } else {
                1.0
            };
            width * cost(kind, dp_steps(task, objective, s.dp_steps))
        };
        // A DP-like training on one dataset (the first `max_demos` episodes of it, if set).
        let dp_unit = |name: String, set: PathBuf, max_demos: Option<usize>, objective| {
            let unit: TrainUnit = Box::new(move || {
                train_dp_run(
                    plan,
                    task,
                    &name,
                    std::slice::from_ref(&set),
                    max_demos,
                    objective,
                    &Value::Null,
                )
            });
            (dp_cost("dp", objective), unit)
        };
        let demos_id = Source::DemosId.dir(data, Some(task));
        if dp_needed && units.take() {
            todo.push(dp_unit(
                "dp".into(),
                demos_id.clone(),
                None,
                Objective::Ddpm,
            ));
        }
        if needs(plan, "flow-matching") && units.take() {
            todo.push(dp_unit(
                "flow-matching".into(),
                demos_id.clone(),
                None,
                Objective::FlowMatching,
            ));
        }
        if needs(plan, "dynamics-dp") && units.take() {
            let demos_id = demos_id.clone();
            todo.push((
                dp_cost("dynamics-dp", Objective::Ddpm),
                Box::new(move || {
                    train_dynamics()?;
                    let rec_dir = reset_policy::dynamics_dp::recoveries_dir(data, task);
                    // Recoveries planned with another dynamics model (one trained on older
                    // play) are stale: planned again, and the Dynamics-DP retrained on them.
                    let model_key = read_json(&dynamics_dir.join("bench-key.json"));
                    let made_with = rec_dir.join("made-with.json");
                    let info = rec_dir.join("meta").join("info.json");
                    // (The stamp is written even when no recovery was kept, so that an
                    // empty result is not planned again on every run.)
                    if read_json(&made_with) != model_key {
                        if rec_dir.exists() {
                            std::fs::remove_dir_all(&rec_dir).with_context(|| {
                                format!("removing stale recoveries {}", rec_dir.display())
                            })?;
                        }
                        recoveries(plan, task, dynamics_dir, &rec_dir)?;
                        std::fs::create_dir_all(&rec_dir)?;
                        write_json(&made_with, &model_key)?;
                    }
                    let mut sets = vec![demos_id.clone()];
                    if info.exists() {
                        sets.push(rec_dir);
                    }
                    train_dp_run(
                        plan,
                        task,
                        "dynamics-dp",
                        &sets,
                        None,
                        Objective::Ddpm,
                        &json!({"dynamics": model_key}),
                    )
                }),
            ));
        }
        if needs(plan, "dp") {
            let mix = Source::DemosMix.dir(data, Some(task));
            for &n in &s.sweep {
                if !units.take() {
                    continue;
                }
                todo.push(dp_unit(
                    format!("sweep-{n}"),
                    mix.clone(),
                    Some(n),
                    Objective::Ddpm,
                ));
            }
        }
    }
    // Longest first, so that the last units to finish are short ones and no worker idles
    // long at the end (the order changes no result: units are independent and seeded).
    todo.sort_by(|a, b| b.0.total_cmp(&a.0));
    run_units(todo.into_iter().map(|(_, unit)| unit).collect(), jobs)
}

/// A training unit's rough cost in seconds at one thread: steps × the seconds per step each
/// kind took in the full benchmark on this 2-core VM (2026-12-19, two jobs at a time). Only
/// the order matters.
pub(crate) fn cost(kind: &str, steps: u64) -> f64 {
    let per_step = match kind {
        "flow" => 0.32,
        "naive" => 0.15,
        // Dynamics-DP trains on the demos and the recoveries, and makes the recoveries first.
        "dynamics-dp" => 0.12,
        "dp" => 0.095,
        "score" => 0.083,
        "reduction" => 0.065,
        _ => 0.02,
    };
    steps as f64 * per_step
}

/// Run the units on `jobs` workers, which take them in order; each unit's result does not
/// depend on which worker ran it or on what ran beside it (every generator and training is
/// seeded and thread-count independent). The first error is returned.
pub(crate) fn run_units(todo: Vec<TrainUnit>, jobs: usize) -> Result<()> {
    let queue = std::sync::Mutex::new(std::collections::VecDeque::from(todo));
    let failed = AtomicBool::new(false);
    run_workers(jobs, &failed, || loop {
        if failed.load(Ordering::SeqCst) {
            return Ok(());
        }
        let unit = queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front();
        match unit {
            Some(unit) => unit()?,
            None => return Ok(()),
        }
    })
}

/// The Diffusion Policy variant the benchmark trains for `dp`, `flow-matching`, `dynamics-dp`
/// and the sweep (1: pixels, Chi's end-to-end CNN; 2: the frozen encoder's patch grid,
/// `DiffusionPolicyConfig::cpu_features`). Part of every DP-type run's key.
const DP_RECIPE: u32 = 2;

/// The noise UNet's widths the benchmark gives `task`'s runs of `objective` (`dp`,
/// `dynamics-dp` and the sweep are DDPM, `flow-matching` is flow matching): the preset's 32/64,
/// but 64/128 for screwdriver_rack's DDPM runs.
///
/// screwdriver_rack's base policy must grasp a 2.4 cm shaft within about 2 cm and set it within
/// 1.5 cm of the rack's slot line; with 32/64 most of its failures (21 of 31 on 60 fresh ID
/// starts) closed the gripper beside the shaft. At 64/128 (1,500 steps, the same data) it
/// finishes 67% of 60 fresh ID starts against 48%, and 80% of the extended set's 20 ID
/// starts against 55%, for 1.6× the training time (144 s against 91 s); the other tasks gain
/// less (carrot_bowl 80% against 75%, serve 82% against 78%) than the time would cost the
/// benchmark (README, Diffusion Policy). The flow-matching policy keeps 32/64: widened, it
/// finished 25% of the extended set's 20 ID starts against 75%.
fn dp_unet_widths(
    task: TaskId,
    objective: reset_models::diffusion_policy::Objective,
) -> Option<Vec<usize>> {
    use reset_models::diffusion_policy::Objective;
    match (task, objective) {
        (TaskId::ScrewdriverRack, Objective::Ddpm) => Some(vec![64, 128]),
        _ => None,
    }
}

/// The training steps the benchmark gives `task`'s runs of `objective`: the scale's
/// `dp_steps`, but twice as many for carrot_bowl's DDPM runs (`dp`, `dynamics-dp`, the sweep).
///
/// On the encoder a fresh checkout trains (weight hash `8be81a60…`), carrot_bowl's 1,500-step
/// DDPM policy finished 67% of 60 fresh ID starts (`dp_eval --val`, a seed stream disjoint from
/// the protocol's) and half of the extended set's 20 ID starts, which capped ReSET: 82% of its
/// OOD rollouts reached an anchor state and only 48% finished. Trained 3,000 steps on the same
/// demos it finished 85% of the 60 (2,500 steps: 82%; 2,000: 63%, so the gain is noisy; widths
/// 64/128 at 1,500: 70%), for about 85 s more per run. The other tasks keep the scale's steps:
/// for all 28 DP-type runs the doubling would add about half an hour to the full benchmark.
/// The flow-matching policy keeps them too (90% of the 20 ID starts at 1,500).
fn dp_steps(
    task: TaskId,
    objective: reset_models::diffusion_policy::Objective,
    scale_steps: u64,
) -> u64 {
    use reset_models::diffusion_policy::Objective;
    match (task, objective) {
        (TaskId::CarrotBowl, Objective::Ddpm) => 2 * scale_steps,
        _ => scale_steps,
    }
}

fn train_dp_run(
    plan: &Plan,
    task: TaskId,
    name: &str,
    datasets: &[PathBuf],
    max_demos: Option<usize>,
    objective: reset_models::diffusion_policy::Objective,
    made_with: &Value,
) -> Result<()> {
    let s = &plan.scale;
    let dir = plan.layout().task_run(task.name(), name);
    // Named relative to the data root, so that a copied or moved benchmark directory still
    // finds its trained runs.
    let data = plan.data();
    let sets: Vec<String> = datasets
        .iter()
        .map(|p| p.strip_prefix(&data).unwrap_or(p).display().to_string())
        .collect();
    // The features it reads depend on the encoder's weights.
    let encoder = reset_encoders::cnn::SimCnnEncoder::load(&plan.encoder, &Device::flex())
        .with_context(|| format!("encoder {}", plan.encoder.display()))?;
    let steps = dp_steps(task, objective, s.dp_steps);
    let mut key = json!({"what": name, "steps": steps, "seed": plan.seed, "scale": s.name,
                     "extra": {"task": task.name(), "datasets": sets, "max_demos": max_demos,
                               "dp_recipe": DP_RECIPE, "encoder": reset_encoders::Encoder::weight_hash(&encoder)}});
    // What a derived dataset was made with (Dynamics-DP: the dynamics model that planned its
    // recoveries); absent for the plain demo sets, whose keys stay as they were.
    if !made_with.is_null() {
        key["extra"]["made_with"] = made_with.clone();
    }
    // Only where they differ from the preset's, so that the other tasks' runs stay reusable.
    let widths = dp_unet_widths(task, objective);
    if let Some(w) = &widths {
        key["extra"]["unet_widths"] = json!(w);
    }
    let mut config = reset_models::diffusion_policy::DiffusionPolicyConfig::cpu_features();
    if let Some(w) = widths {
        config.down_dims = w;
    }
    reuse_or_train(&dir, &key, || {
        let settings = reset_policy::dp::DpTrainSettings {
            task: Some(task.into()),
            steps,
            batch: 32,
            seed: plan.seed,
            max_demos,
            objective,
            config: config.clone(),
            encoder: Some(plan.encoder.clone()),
            ..Default::default()
        };
        let refs: Vec<&Path> = datasets.iter().map(PathBuf::as_path).collect();
        let pb = crate::progress_bar(steps, format!("training {name} ({})", task.name()));
        let r = reset_policy::dp::train_dp(&refs, &settings, &dir, |_, loss| {
            pb.set_message(format!("loss {loss:.4}"));
            pb.inc(1);
        })?;
        pb.finish_and_clear();
        let v = serde_json::to_value(&r)?;
        write_json(&dir.join("metrics.json"), &v)?;
        Ok(v)
    })?;
    select_dp_noise_scale(plan, task, &dir)
}

/// Choose the sampling-noise scale of the DP-type run in `dir` on validation ID starts, as
/// `reset-il train dp` does, unless its `bench-noise-scale.json` says it was chosen for this
/// very run (its `bench-key.json`) with these settings. The choice goes into the checkpoint
/// (where the runner reads it) and the run's `metrics.json` (so `results.json` shows it), and
/// the stamp into every evaluation fingerprint of the task.
fn select_dp_noise_scale(plan: &Plan, task: TaskId, dir: &Path) -> Result<()> {
    let s = &plan.scale;
    let stamp = dir.join("bench-noise-scale.json");
    let key = json!({"run": read_json(&dir.join("bench-key.json")), "scales": s.dp_noise_scales,
                     "episodes": s.dp_select_episodes, "seed": plan.seed, "max_steps": s.dp_select_steps});
    if read_json(&stamp)["key"] == key {
        return Ok(());
    }
    let sel = crate::train_dp::choose_noise_scale(
        dir,
        &plan.encoder,
        task,
        &s.dp_noise_scales,
        s.dp_select_episodes,
        plan.seed,
        s.dp_select_steps,
    )?;
    let metrics = dir.join("metrics.json");
    let mut m = read_json(&metrics);
    sel.add_to_report(&mut m);
    write_json(&metrics, &m)?;
    eprintln!(
        "{}: sampling noise scale {} ({:.0} s)",
        dir.display(),
        sel.chosen,
        sel.seconds
    );
    write_json(&stamp, &json!({"key": key, "chosen": sel.chosen}))?;
    Ok(())
}

fn recoveries(plan: &Plan, task: TaskId, model_dir: &Path, out: &Path) -> Result<()> {
    use reset_datagen::dynamics_data::DemoRegion;
    use reset_policy::dynamics_dp::{generate_recoveries, DynamicsModel, RecoverySettings};
    let data = plan.data();
    let model = DynamicsModel::load(model_dir)?;
    let region = DemoRegion::open(&Source::DemosId.dir(&data, Some(task)))?;
    let settings = RecoverySettings {
        n: plan.scale.human,
        seed: plan.seed,
        ..Default::default()
    };
    let pb = crate::progress_bar(
        (3 * settings.n) as u64,
        format!("{} recoveries (MPPI)", task.name()),
    );
    let report = generate_recoveries(task, &model, &region, &settings, out, |_, kept| {
        pb.set_message(format!("{kept} kept"));
        pb.inc(1);
    })?;
    pb.finish_and_clear();
    std::fs::create_dir_all(plan.out.join("recoveries"))?;
    write_json(
        &plan
            .out
            .join("recoveries")
            .join(format!("{}.json", task.name())),
        &report,
    )?;
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Stage 3: evaluation

/// One evaluation cell: a method (or sweep size) on a task's starts.
#[derive(Debug, Clone)]
struct Cell {
    task: TaskId,
    /// Method name, or `sweep-N`.
    method: String,
    ood: bool,
}

fn cells(plan: &Plan) -> Vec<Cell> {
    let mut out = Vec::new();
    for &task in &plan.tasks {
        for m in &plan.methods {
            for ood in [true, false] {
                out.push(Cell {
                    task,
                    method: m.to_string(),
                    ood,
                });
            }
        }
        if needs(plan, "dp") {
            for n in &plan.scale.sweep {
                out.push(Cell {
                    task,
                    method: format!("sweep-{n}"),
                    ood: true,
                });
            }
        }
    }
    out
}

/// The scenarios of a cell, in protocol order.
fn cell_specs(plan: &Plan, cell: &Cell) -> Vec<EpisodeSpec> {
    let s = &plan.scale;
    let all = scenarios(cell.task, s.set);
    let limit = if cell.method.starts_with("sweep-") {
        s.sweep_limit.or(s.ood_limit)
    } else if cell.ood {
        s.ood_limit
    } else {
        s.id_limit
    };
    let mut v: Vec<EpisodeSpec> = all
        .into_iter()
        .filter(|x| x.start.is_ood() == cell.ood)
        .collect();
    if let Some(n) = limit {
        v.truncate(n);
    }
    v
}

fn cell_dir(plan: &Plan, cell: &Cell) -> PathBuf {
    plan.out
        .join("eval")
        .join(cell.task.name())
        .join(&cell.method)
        .join(if cell.ood { "ood" } else { "id" })
}

/// The version of how the benchmark evaluates (the controller, the harness): bumped when a
/// change makes stored scenario results stale without any retraining.
// 10: a drag presses at the rim cell of median distance from the moved group's centre.
// 11: a turn's angle is read from the flow's directions (`chord_rotation`), and turns are
// not refined below Ĉ.
// 12: a rotation's turn is the median of its readings over the 9 shifted patch grids.
// 13: a refining drag presses where the last drag let go (`continue_drag`).
// 14: the grasp snap masks out the robot's own arm and gripper, and a turn presses at the
// object's middle (`TableModel::snap_to_middle`).
// 15: the paper's loop (no refining below Ĉ), and the flow generator's group moves as one at
// inference (a point is a member or not).
// 16: a drag lands the object's middle (from the image) where the points moving with the
// flow's group end (`GroupMotion::lands`).
// 17: a drag presses just inside the object's outline nearest the group's centre, as the
// image shows it (`TableModel::press_inside_outline`).
// 18: the primitive's class is the soft vote of the reduction policy's readings of the nine
// shifted grids' flows (`voted_class`), read in one batch.
// 19: screwdriver_rack's turn members (`flow-2`, `flow-3`) add turn readings.
const EVAL_RECIPE: u32 = 19;

/// Where the turn gain chosen for a task's ReSET runs is kept: beside its flow generator's
/// key (the generator is what turns long or short).
const TURN_GAIN_STAMP: &str = "bench-turn-gain.json";

/// The turn gain stamp of `task`'s ReSET runs ([`TURN_GAIN_STAMP`] in its flow run).
fn turn_gain_stamp(layout: &Layout, task: TaskId) -> PathBuf {
    layout.task_run(task.name(), "flow").join(TURN_GAIN_STAMP)
}

/// How the benchmark builds a cell's method: the defaults, and for ReSET the turn gain
/// chosen for the task ([`choose_turn_gain`]; 1 where none was).
fn cell_options(layout: &Layout, task: TaskId, method: &str) -> BuildOptions {
    let gain = read_json(&turn_gain_stamp(layout, task))["chosen"].as_f64();
    BuildOptions {
        turn_gain: match (method, gain) {
            ("reset", Some(g)) => g as f32,
            _ => 1.0,
        },
        ..BuildOptions::default()
    }
}

/// Choose ReSET's turn gain for `task` (`reset-il eval --turn-gain`) unless its stamp says it
/// was chosen for these very runs (the score network's, the flow generator's and the
/// reduction policy's keys) with these settings: each candidate of the scale's
/// `turn_gains` runs the validation set's OOD starts without the base policy, and the one
/// that leaves the most in an anchor state at hand-over wins, ties to the one nearer 1 (the
/// list's order). The validation starts are not the extended set's that the report counts,
/// as the DP's noise scale is chosen on validation starts too.
///
/// Why: a generator trained by squared error reads turns a little long or short, and a
/// turn is made once. On `out/bench/v18`'s screwdriver_rack runs the first turns came to a
/// median 1.034 of the needed one, and 9 of the 10 that missed the anchor region overshot
/// it by 18–23° (tolerance 17°); 0.95, chosen this way, took the extended set's anchors
/// without the base policy from 83.75% to 91.25% (README).
fn choose_turn_gain(plan: &Plan, task: TaskId) -> Result<()> {
    let layout = plan.layout();
    let s = &plan.scale;
    let stamp = turn_gain_stamp(&layout, task);
    // The turn members too (after the others, so that a task without them keeps its key):
    // their flows are turn readings, and retrained members must choose the gain again.
    let runs: Vec<Value> = [
        layout.task_run(task.name(), "score"),
        layout.task_run(task.name(), "flow"),
        layout.reduction(),
    ]
    .into_iter()
    .chain(layout.flow_members(task.name()))
    .map(|d| read_json(&d.join("bench-key.json")))
    .collect();
    let key = json!({"runs": runs, "gains": s.turn_gains, "episodes": s.turn_select_episodes,
                     "max_steps": s.max_steps, "eval_recipe": EVAL_RECIPE});
    if read_json(&stamp)["key"] == key {
        return Ok(());
    }
    let t0 = Instant::now();
    let mut specs = crate::policy::select_scenarios(task, "validation", "ood")?;
    if let Some(n) = s.turn_select_episodes {
        specs.truncate(n);
    }
    let device = Device::flex();
    let opts = RolloutOptions {
        max_steps: s.max_steps,
        ..RolloutOptions::default()
    };
    let mut tried = serde_json::Map::new();
    let mut best: Option<(f64, usize)> = None;
    for &gain in &s.turn_gains {
        let build_opts = BuildOptions {
            no_base: true,
            turn_gain: gain as f32,
            ..BuildOptions::default()
        };
        let mut policy = build("reset", &task.into(), &layout, build_opts, &device)?;
        let anchors = evaluate(policy.as_mut(), &specs, opts, |_| {})?
            .iter()
            .filter(|r| r.anchor_at_handover)
            .count();
        tried.insert(format!("{gain}"), json!(anchors));
        if best.is_none_or(|(_, b)| anchors > b) {
            best = Some((gain, anchors));
        }
    }
    let chosen = best.map_or(1.0, |(g, _)| g);
    eprintln!(
        "{}: turn gain {chosen} (anchors at hand-over of {} validation starts: {}; {:.0} s)",
        task.name(),
        specs.len(),
        serde_json::Value::Object(tried.clone()),
        t0.elapsed().as_secs_f64()
    );
    write_json(
        &stamp,
        &json!({"key": key, "chosen": chosen, "anchors": tried, "starts": specs.len()}),
    )?;
    Ok(())
}

/// What a task's scenario results were computed with: the evaluation recipe and the
/// `bench-key.json` of every trained run they can depend on (the task's runs and the shared
/// reduction policy and dynamics model). Shards compute the same value from the same runs.
fn eval_fingerprint(plan: &Plan, task: TaskId) -> Value {
    let layout = plan.layout();
    let mut runs = serde_json::Map::new();
    let mut dirs = vec![layout.reduction(), layout.runs.join("dynamics")];
    if let Ok(entries) = std::fs::read_dir(layout.runs.join(task.name())) {
        let mut task_dirs: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        task_dirs.sort();
        dirs.extend(task_dirs);
    }
    for dir in dirs {
        let key = read_json(&dir.join("bench-key.json"));
        if !key.is_null() {
            // Relative to the runs root: a copied benchmark directory keeps its results.
            let name = dir.strip_prefix(&layout.runs).unwrap_or(&dir);
            runs.insert(name.display().to_string(), key);
            // A DP-type run samples with the noise scale chosen after its training.
            let scale = read_json(&dir.join("bench-noise-scale.json"));
            if !scale.is_null() {
                runs.insert(format!("{}#noise_scale", name.display()), scale);
            }
            let gain = read_json(&dir.join(TURN_GAIN_STAMP));
            if !gain.is_null() {
                runs.insert(format!("{}#turn_gain", name.display()), gain);
            }
        }
    }
    json!({"eval_recipe": EVAL_RECIPE, "runs": runs})
}

/// Remove a cell's stored results unless they were computed with `fingerprint`, and record it:
/// a retrained network (or a changed controller) must not be reported with old rollouts.
fn refresh_cell(dir: &Path, fingerprint: &Value) -> Result<()> {
    let path = dir.join("computed-with.json");
    if read_json(&path) == *fingerprint {
        return Ok(());
    }
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "json") {
                std::fs::remove_file(&p)?;
            }
        }
    }
    std::fs::create_dir_all(dir)?;
    write_json(&path, fingerprint)?;
    Ok(())
}

/// One episode of the evaluation: scenario `k` of cell `cell`, written to `file`.
struct EvalItem {
    cell: usize,
    spec: EpisodeSpec,
    file: PathBuf,
}

fn evaluate_all(plan: &Plan, (shard, shards): (usize, usize), jobs: usize) -> Result<()> {
    if needs(plan, "reset") {
        for &task in &plan.tasks {
            choose_turn_gain(plan, task)?;
        }
    }
    let all = cells(plan);
    // Training is over: each task's fingerprint is read once, and every cell's stale results
    // are cleared before any episode runs.
    let fingerprints: Vec<(TaskId, Value)> = plan
        .tasks
        .iter()
        .map(|&t| (t, eval_fingerprint(plan, t)))
        .collect();
    let mut items = Vec::new();
    let mut index = 0usize;
    for (c, cell) in all.iter().enumerate() {
        let dir = cell_dir(plan, cell);
        if let Some((_, fingerprint)) = fingerprints.iter().find(|(t, _)| *t == cell.task) {
            refresh_cell(&dir, fingerprint)?;
        }
        for (k, spec) in cell_specs(plan, cell).into_iter().enumerate() {
            let mine = index % shards == shard;
            index += 1;
            let file = dir.join(format!("{k:03}.json"));
            if mine && !file.exists() {
                items.push(EvalItem {
                    cell: c,
                    spec,
                    file,
                });
            }
        }
    }
    let pb = crate::progress_bar(items.len() as u64, "evaluating");
    // Workers take the episodes in order from a shared counter. Each episode's result depends
    // only on its scenario and the trained runs (stochastic policies are seeded per episode),
    // so the files are the same whichever worker writes them.
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let worker = || -> Result<()> {
        let device = Device::flex();
        let opts = RolloutOptions {
            max_steps: plan.scale.max_steps,
            ..RolloutOptions::default()
        };
        let layout = plan.layout();
        // The policy of the cell this worker last ran.
        let mut policy: Option<(usize, Box<dyn reset_policy::Policy>)> = None;
        loop {
            let i = next.fetch_add(1, Ordering::SeqCst);
            if i >= items.len() || failed.load(Ordering::SeqCst) {
                return Ok(());
            }
            let item = &items[i];
            let cell = &all[item.cell];
            if policy.as_ref().map(|(c, _)| *c) != Some(item.cell) {
                let p = if cell.method.starts_with("sweep-") {
                    diffusion_runner(&layout, &cell.task.into(), &cell.method, &device)?
                } else {
                    build(
                        &cell.method,
                        &cell.task.into(),
                        &layout,
                        cell_options(&layout, cell.task, &cell.method),
                        &device,
                    )?
                };
                policy = Some((item.cell, p));
            }
            let Some((_, p)) = policy.as_mut() else {
                continue;
            };
            pb.set_message(format!("{} {}", cell.task.name(), cell.method));
            let mut ep = Episode::build(&item.spec, Embodiment::Robot)?;
            let r = run_policy(&mut ep, p.as_mut(), opts, |_, _| {})?;
            if let Some(dir) = item.file.parent() {
                std::fs::create_dir_all(dir)?;
            }
            reset_dataset::fsutil::atomic_bytes(&item.file, serde_json::to_string(&r)?.as_bytes())?;
            pb.inc(1);
        }
    };
    run_workers(jobs, &failed, worker)?;
    pb.finish_and_clear();
    Ok(())
}

/// Run `worker` on `jobs` threads (in this one when `jobs` is 1) and return the first error;
/// a worker that fails sets `failed`, which the others check before taking more work.
fn run_workers(
    jobs: usize,
    failed: &AtomicBool,
    worker: impl Fn() -> Result<()> + Sync,
) -> Result<()> {
    let guarded = || {
        let r = worker();
        if r.is_err() {
            failed.store(true, Ordering::SeqCst);
        }
        r
    };
    if jobs <= 1 {
        return guarded();
    }
    // Each worker gets its own rayon pool with its share of the cores and runs inside it: a
    // thread spawned here would otherwise hand every parallel operation to the one global
    // pool and sleep until it is done (a futex hand-over per op, thousands per training
    // step), and the workers' operations would queue behind each other there.
    let per_worker = (rayon::current_num_threads() / jobs).max(1);
    let in_own_pool = || match rayon::ThreadPoolBuilder::new()
        .num_threads(per_worker)
        .stack_size(8 << 20)
        .build()
    {
        Ok(pool) => pool.install(guarded),
        Err(_) => guarded(),
    };
    let results: Vec<Result<()>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..jobs).map(|_| scope.spawn(in_own_pool)).collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a benchmark worker panicked")))
            })
            .collect()
    });
    results.into_iter().collect()
}

/// Every rollout of a cell; an error listing the missing scenario files if some are absent.
fn load_cell(plan: &Plan, cell: &Cell) -> Result<Vec<Rollout>> {
    let dir = cell_dir(plan, cell);
    let stored = read_json(&dir.join("computed-with.json"));
    if !stored.is_null() && stored != eval_fingerprint(plan, cell.task) {
        bail!(
            "{}: these results were computed with other trained runs or another evaluation \
             recipe than those under {}; rerun the shards",
            dir.display(),
            plan.layout().runs.display()
        );
    }
    let n = cell_specs(plan, cell).len();
    let mut out = Vec::with_capacity(n);
    let mut missing = Vec::new();
    for k in 0..n {
        let file = dir.join(format!("{k:03}.json"));
        match std::fs::read_to_string(&file) {
            Ok(text) => out.push(
                serde_json::from_str::<RolloutRecord>(&text)
                    .with_context(|| format!("{}: not a rollout record", file.display()))?
                    .into(),
            ),
            Err(_) => missing.push(file.display().to_string()),
        }
    }
    if !missing.is_empty() {
        bail!(
            "{} scenario result(s) missing (run the shards that own them): {}",
            missing.len(),
            missing.join(", ")
        );
    }
    Ok(out)
}

/// The fields of a stored [`Rollout`] the report reads.
#[derive(serde::Deserialize)]
struct RolloutRecord {
    method: String,
    task: String,
    start: String,
    seed: u64,
    success: bool,
    anchor_at_handover: bool,
    in_distribution_at_end: bool,
    steps: u64,
    start_poses: Vec<[f32; 3]>,
    handover_poses: Vec<[f32; 3]>,
    handover_step: u64,
}

impl From<RolloutRecord> for Rollout {
    fn from(r: RolloutRecord) -> Self {
        Rollout {
            method: r.method,
            task: r.task,
            start: r.start,
            seed: r.seed,
            success: r.success,
            anchor_at_handover: r.anchor_at_handover,
            in_distribution_at_end: r.in_distribution_at_end,
            steps: r.steps,
            primitives: Vec::new(),
            events: Vec::new(),
            start_poses: r.start_poses,
            handover_poses: r.handover_poses,
            handover_step: r.handover_step,
        }
    }
}

// ---------------------------------------------------------------------------------------
// Stage 4: report

/// The JSON value stored at `path` (`null` when it is missing or does not parse).
pub(crate) fn read_json(path: &Path) -> Value {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null)
}

/// Write `value` as pretty JSON to `path`, atomically.
fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    reset_dataset::fsutil::atomic_bytes(path, serde_json::to_string_pretty(value)?.as_bytes())?;
    Ok(())
}

/// `stage_seconds`: `{data, train, eval}` wall seconds of the stages this process ran.
fn report(plan: &Plan, wall_seconds: f64, stage_seconds: Value) -> Result<Value> {
    let layout = plan.layout();
    let mut tasks_json = serde_json::Map::new();
    let mut sweep_json = serde_json::Map::new();
    for &task in &plan.tasks {
        let mut methods_json = serde_json::Map::new();
        for m in &plan.methods {
            let mut entry = serde_json::Map::new();
            for ood in [true, false] {
                let cell = Cell {
                    task,
                    method: m.to_string(),
                    ood,
                };
                let rs = load_cell(plan, &cell)?;
                let sm = summarize(m, task.name(), &rs);
                let key = if ood { "ood" } else { "id" };
                entry.insert(format!("{key}_success"), json!(sm.success));
                entry.insert(format!("{key}_n"), json!(sm.n));
                entry.insert(format!("{key}_ci95"), json!(sm.ci95));
                entry.insert(format!("{key}_anchor_rate"), json!(sm.anchor_rate));
            }
            methods_json.insert(m.to_string(), Value::Object(entry));
        }
        let mut t = serde_json::Map::new();
        t.insert("methods".into(), Value::Object(methods_json));
        // Anchor-state spread from ReSET's OOD rollouts (true object states).
        if needs(plan, "reset") {
            let rs = load_cell(
                plan,
                &Cell {
                    task,
                    method: "reset".into(),
                    ood: true,
                },
            )?;
            let s0: Vec<_> = rs.iter().map(|r| r.start_poses.clone()).collect();
            let sa: Vec<_> = rs.iter().map(|r| r.handover_poses.clone()).collect();
            // The whole pose (centres and headings, see `trace_covariance_with_heading`): the
            // paper's Σ is over the state, and screwdriver_rack's OOD starts differ in heading.
            let levers = match cell_specs(
                plan,
                &Cell {
                    task,
                    method: "reset".into(),
                    ood: true,
                },
            )
            .first()
            {
                Some(spec) => scene_levers(&Episode::build(spec, Embodiment::Robot)?.scene),
                None => Vec::new(),
            };
            let (t0, ta) = (
                trace_covariance_with_heading(&s0, &levers),
                trace_covariance_with_heading(&sa, &levers),
            );
            t.insert("trace_sigma0".into(), json!(t0));
            t.insert("trace_sigma_a".into(), json!(ta));
            // Centres only, as reported before headings were counted.
            t.insert("trace_sigma0_xy".into(), json!(trace_covariance(&s0)));
            t.insert("trace_sigma_a_xy".into(), json!(trace_covariance(&sa)));
            t.insert(
                "bound_ratio".into(),
                json!(if t0 > 0.0 { (ta / t0).sqrt() } else { f64::NAN }),
            );
        }
        let mut training = serde_json::Map::new();
        for what in [
            "score",
            "flow",
            "naive",
            "dp",
            "flow-matching",
            "dynamics-dp",
        ] {
            let v = read_json(&layout.task_run(task.name(), what).join("metrics.json"));
            if !v.is_null() {
                training.insert(what.into(), v);
            }
        }
        t.insert("training".into(), Value::Object(training));
        let gain = read_json(&turn_gain_stamp(&layout, task));
        if !gain.is_null() {
            t.insert(
                "reset_turn_gain".into(),
                json!({"chosen": gain["chosen"], "validation_anchors": gain["anchors"],
                       "validation_starts": gain["starts"]}),
            );
        }
        tasks_json.insert(task.name().into(), Value::Object(t));
        if needs(plan, "dp") {
            let mut sw = serde_json::Map::new();
            for n in &plan.scale.sweep {
                let rs = load_cell(
                    plan,
                    &Cell {
                        task,
                        method: format!("sweep-{n}"),
                        ood: true,
                    },
                )?;
                sw.insert(
                    n.to_string(),
                    json!(summarize("dp", task.name(), &rs).success),
                );
            }
            sweep_json.insert(task.name().into(), Value::Object(sw));
        }
    }
    // The reduction policy's `anchor_rate_ood` (issue: fed with flows from g on OOD starts, do
    // its primitives leave an anchor state?) is what ReSET's OOD rollouts measured at hand-over,
    // over every task; `train reduction` alone has no flow generators to measure it with.
    let mut reduction = read_json(&layout.reduction().join("metrics.json"));
    if needs(plan, "reset") {
        let (mut anchored, mut n, mut by_task) = (0.0, 0usize, serde_json::Map::new());
        for (name, t) in &tasks_json {
            let e = &t["methods"]["reset"];
            if let (Some(rate), Some(k)) = (e["ood_anchor_rate"].as_f64(), e["ood_n"].as_u64()) {
                anchored += rate * k as f64;
                n += k as usize;
                by_task.insert(name.clone(), json!(rate));
            }
        }
        if let (Some(r), true) = (reduction.as_object_mut(), n > 0) {
            r.insert("anchor_rate_ood".into(), json!(anchored / n as f64));
            r.insert("anchor_rate_ood_by_task".into(), Value::Object(by_task));
        }
    }
    let results = json!({
        "schema": "reset-bench-1",
        "scale": plan.scale,
        "tasks": tasks_json,
        "sweep": sweep_json,
        "shared_training": {
            "reduction": reduction,
            "dynamics": read_json(&layout.runs.join("dynamics").join("metrics.json")),
        },
        "seed": plan.seed,
        "version": env!("CARGO_PKG_VERSION"),
        "encoder": encoder_record(&plan.encoder),
        "host": host_record(),
        "wall_seconds": wall_seconds,
        "stage_seconds": stage_seconds,
    });
    std::fs::create_dir_all(&plan.out)?;
    write_json(&plan.out.join("results.json"), &results)?;
    plots(plan, &results)?;
    gifs(plan)?;
    let md = markdown(plan, &results);
    reset_dataset::fsutil::atomic_bytes(&plan.out.join("report.md"), md.as_bytes())?;
    Ok(results)
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn plots(plan: &Plan, results: &Value) -> Result<()> {
    let groups: Vec<String> = plan.tasks.iter().map(|t| t.name().to_string()).collect();
    let series: Vec<Bars> = plan
        .methods
        .iter()
        .map(|m| {
            let get = |t: &String, k: &str| &results["tasks"][t]["methods"][*m][k];
            Bars {
                label: m.to_string(),
                values: groups.iter().map(|t| f(get(t, "ood_success"))).collect(),
                intervals: groups
                    .iter()
                    .map(|t| {
                        let ci = get(t, "ood_ci95");
                        Some([f(&ci[0]), f(&ci[1])])
                    })
                    .collect(),
            }
        })
        .collect();
    plot_bars(
        &plan.out.join("success.png"),
        "OOD success per task and method (95% Wilson intervals)",
        "success rate",
        &groups,
        &series,
        (960, 480),
    )?;
    if needs(plan, "dp") {
        let mut curves: Vec<Curve> = plan
            .tasks
            .iter()
            .map(|t| Curve {
                label: format!("DP, {}", t.name()),
                points: plan
                    .scale
                    .sweep
                    .iter()
                    .map(|n| (*n as f64, f(&results["sweep"][t.name()][n.to_string()])))
                    .collect(),
            })
            .collect();
        if needs(plan, "reset") {
            let first = *plan.scale.sweep.first().unwrap_or(&20) as f64;
            let last = *plan.scale.sweep.last().unwrap_or(&100) as f64;
            let mean = plan
                .tasks
                .iter()
                .map(|t| f(&results["tasks"][t.name()]["methods"]["reset"]["ood_success"]))
                .sum::<f64>()
                / plan.tasks.len().max(1) as f64;
            curves.push(Curve {
                label: "ReSET (20 demos), mean over tasks".into(),
                points: vec![(first, mean), (last, mean)],
            });
        }
        plot_lines(
            &plan.out.join("sweep.png"),
            "OOD success against demos (DP on the test mix)",
            ("demos", "success rate"),
            &curves,
            (960, 480),
        )?;
    }
    Ok(())
}

fn gifs(plan: &Plan) -> Result<()> {
    if !needs(plan, "reset") {
        return Ok(());
    }
    let layout = plan.layout();
    let device = Device::flex();
    let dir = plan.out.join("rollouts");
    std::fs::create_dir_all(&dir)?;
    for &task in &plan.tasks {
        let gif = dir.join(format!("{}-reset.gif", task.name()));
        // Redrawn when the runs (or the controller) changed since it was drawn.
        let stamp = dir.join(format!("{}-reset.computed-with.json", task.name()));
        let fingerprint = eval_fingerprint(plan, task);
        if gif.exists() && read_json(&stamp) == fingerprint {
            continue;
        }
        let Some(spec) = scenarios(task, plan.scale.set)
            .into_iter()
            .find(|s| s.start.is_ood())
        else {
            continue;
        };
        let opts = BuildOptions {
            score_every_step: true,
            ..cell_options(&layout, task, "reset")
        };
        let mut policy = build("reset", &task.into(), &layout, opts, &device)?;
        let rollout = crate::policy::animate(
            policy.as_mut(),
            &spec,
            &gif,
            Some(&dir.join(format!("{}-reset.png", task.name()))),
        )?;
        write_json(
            &rollout_outcome_path(&dir, task),
            &rollout_outcome(&rollout),
        )?;
        write_json(&stamp, &fingerprint)?;
    }
    Ok(())
}

/// Where [`gifs`] leaves what happened in the episode it drew for `task`.
fn rollout_outcome_path(dir: &Path, task: TaskId) -> PathBuf {
    dir.join(format!("{}-reset.outcome.json", task.name()))
}

/// What the report says about a drawn rollout: its start, whether it succeeded and handed
/// over in an anchor state, and each primitive's class with what it moved. The drawn episode
/// is the set's first OOD start, not one chosen for its outcome, so the report must say how
/// it went.
fn rollout_outcome(rollout: &reset_policy::Rollout) -> Value {
    let primitives: Vec<Value> = rollout
        .primitives
        .iter()
        .map(|p| {
            json!({
                "class": p.primitive.class().name(),
                "moved": p.moved.iter().map(|m| m.kind.name()).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!({
        "start": rollout.start,
        "success": rollout.success,
        "anchor_at_handover": rollout.anchor_at_handover,
        "primitives": primitives,
    })
}

/// One sentence about a drawn rollout's outcome (see [`rollout_outcome`]), or "" when none
/// was recorded (a report directory drawn before outcomes were).
fn describe_outcome(outcome: &Value) -> String {
    let Some(success) = outcome["success"].as_bool() else {
        return String::new();
    };
    let anchor = outcome["anchor_at_handover"].as_bool().unwrap_or(false);
    let steps: Vec<String> = outcome["primitives"]
        .as_array()
        .map(|ps| {
            ps.iter()
                .map(|p| {
                    let moved: Vec<&str> = p["moved"]
                        .as_array()
                        .map(|m| m.iter().filter_map(Value::as_str).collect())
                        .unwrap_or_default();
                    let moved = if moved.is_empty() {
                        "nothing".to_string()
                    } else {
                        moved.join(", ")
                    };
                    format!("{} (moved {moved})", p["class"].as_str().unwrap_or("?"))
                })
                .collect()
        })
        .unwrap_or_default();
    format!(
        " — the set's first OOD start ({}), not chosen for its outcome: {}, {} at hand-over; primitives: {}",
        outcome["start"].as_str().unwrap_or("?"),
        if success { "succeeded" } else { "failed" },
        if anchor { "in an anchor state" } else { "not in an anchor state" },
        if steps.is_empty() { "none".to_string() } else { steps.join(", ") }
    )
}

/// The encoder every network of the run reads: its path, name and weight hash, as loading
/// it checks them (`null`s when it cannot be loaded there). Seeded training repeats exactly
/// on one machine, but another machine's floating point can train other encoder weights from
/// the same seed, and every network after it with them; the hash says which a report's
/// figures rest on.
fn encoder_record(path: &Path) -> Value {
    use reset_encoders::Encoder;
    let loaded = reset_encoders::cnn::SimCnnEncoder::load(
        path,
        &reset_encoders::burn::tensor::Device::flex(),
    )
    .ok();
    json!({
        "path": path.display().to_string(),
        "name": loaded.as_ref().map(|e| e.name().to_string()),
        "weight_hash": loaded.as_ref().map(|e| e.weight_hash().to_string()),
    })
}

/// The machine that wrote the report: its CPU model (Linux's `/proc/cpuinfo`; the
/// architecture elsewhere) and the threads available, for reading its timings.
fn host_record() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    json!({"cpu": cpu, "threads": threads})
}

/// " (data 300 s, training 2,000 s, evaluation 700 s)" for the stages that ran, or "".
fn stage_times(stages: &Value) -> String {
    let parts: Vec<String> = [
        ("data", "data"),
        ("train", "training"),
        ("eval", "evaluation"),
    ]
    .iter()
    .filter_map(|(key, name)| stages[key].as_f64().map(|t| format!("{name} {t:.0} s")))
    .collect();
    if parts.is_empty() {
        String::new()
    } else {
        format!(" ({})", parts.join(", "))
    }
}

fn pct(v: &Value) -> String {
    match v.as_f64() {
        Some(x) => format!("{:.0}%", 100.0 * x),
        None => "–".into(),
    }
}

fn markdown(plan: &Plan, results: &Value) -> String {
    let s = &plan.scale;
    let mut md = String::new();
    md.push_str("# ReSET benchmark report\n\n");
    md.push_str(&format!(
        "Scale **{}** ({} set; {} OOD and {} ID scenarios per task and method), seed {}, reset-il {}, wall time {:.0} s{}.\n\n",
        s.name,
        s.set.name(),
        s.ood_limit.map_or("all".into(), |n| n.to_string()),
        s.id_limit.map_or("all".into(), |n| n.to_string()),
        plan.seed,
        env!("CARGO_PKG_VERSION"),
        f(&results["wall_seconds"]),
        stage_times(&results["stage_seconds"]),
    ));
    let text = |v: &Value| v.as_str().unwrap_or("unknown").to_string();
    let encoder = &results["encoder"];
    md.push_str(&format!(
        "Encoder `{}` at `{}`, weights `{}`; report written on {} ({} threads).\n\n",
        text(&encoder["name"]),
        text(&encoder["path"]),
        text(&encoder["weight_hash"]),
        text(&results["host"]["cpu"]),
        results["host"]["threads"].as_u64().unwrap_or(0),
    ));
    if s.name == "quick" {
        md.push_str("> **Quick scale**: a smoke run of the whole pipeline with tiny training budgets and a handful of scenarios. Its numbers say that every stage runs, not how well the methods work; use `--full` for the paper's experiments.\n\n");
    }
    md.push_str(
        "How ReSET runs here: its flow generator and reduction policy learn from object-state \
         flows (points follow the datasets' recorded object poses, standing in for CoTracker3 \
         on real video; `reset-il train … --tracks klt` uses Lucas–Kanade instead); human videos \
         show the robot parked at home; primitive classes are the reduction policy's, \
         positions and rotations are grounded in the predicted flow through the camera model; \
         the arm is homed after every primitive, before the next observation and before \
         hand-over to the Diffusion Policy; as in the paper, the score alone decides whether \
         another primitive is made (at most K).\n\n",
    );
    md.push_str(
        "## Data budget per method\n\n| method | episodes | simulated minutes |\n|---|---|---|\n",
    );
    let demo_min = s.demos as f64 * 25.0 / 60.0;
    md.push_str(&format!(
        "| reset | {} ID demos + {} human videos per task + shared play | demos ≤ {:.0}, play {:.0} (shared by all tasks) |\n",
        s.demos, s.human, demo_min, s.play_minutes
    ));
    md.push_str(&format!("| reset-naive | as reset | as reset |\n| dp | {} ID demos | ≤ {:.0} |\n| flow-matching | {} ID demos | ≤ {:.0} |\n", s.demos, demo_min, s.demos, demo_min));
    md.push_str(&format!(
        "| dynamics-dp | {} ID demos + up to {} MPPI recoveries + shared play (dynamics) | ≤ {:.0} + play {:.0} |\n\n",
        s.demos, s.human, 2.0 * demo_min, s.play_minutes
    ));
    md.push_str("(Episode time is bounded by the task's time limit, 25 s; the report gives upper bounds.)\n\n");
    md.push_str("## Success rates (95% Wilson intervals)\n\n| task | method | OOD success | OOD 95% CI | ID success | ID 95% CI | anchor at hand-over (OOD) |\n|---|---|---|---|---|---|---|\n");
    for t in &plan.tasks {
        for m in &plan.methods {
            let e = &results["tasks"][t.name()]["methods"][*m];
            let ci = |k: &str| format!("[{}, {}]", pct(&e[k][0]), pct(&e[k][1]));
            md.push_str(&format!(
                "| {} | {} | {} (n={}) | {} | {} (n={}) | {} | {} |\n",
                t.name(),
                m,
                pct(&e["ood_success"]),
                e["ood_n"],
                ci("ood_ci95"),
                pct(&e["id_success"]),
                e["id_n"],
                ci("id_ci95"),
                pct(&e["ood_anchor_rate"]),
            ));
        }
    }
    md.push_str("\n![success](success.png)\n\n");
    let dp_runs: Vec<&str> = ["dp", "flow-matching", "dynamics-dp"]
        .into_iter()
        .filter(|m| needs(plan, m))
        .collect();
    if !dp_runs.is_empty() {
        md.push_str(&format!(
            "## Diffusion Policy sampling noise\n\nEvery DP-type run (the sweep's too) samples its chunks from initial noise of the standard deviation that succeeded most often on {} validation ID starts per scale ({} steps at most), of {:?}, tried after its training (ties to the larger; `reset_policy::noise_scale`).\n\n| task |",
            s.dp_select_episodes,
            s.dp_select_steps.map_or("the task's".to_string(), |n| n.to_string()),
            s.dp_noise_scales
        ));
        for m in &dp_runs {
            md.push_str(&format!(" {m} |"));
        }
        md.push_str("\n|---|");
        for _ in &dp_runs {
            md.push_str("---|");
        }
        md.push('\n');
        for t in &plan.tasks {
            md.push_str(&format!("| {} |", t.name()));
            for m in &dp_runs {
                let v = &results["tasks"][t.name()]["training"][*m]["noise_scale"];
                md.push_str(&format!(
                    " {} |",
                    v.as_f64().map_or("–".to_string(), |x| format!("{x}"))
                ));
            }
            md.push('\n');
        }
        md.push('\n');
    }
    if needs(plan, "reset") {
        md.push_str(&format!(
            "## ReSET's turn gain\n\nEvery turn ReSET reads from its predicted flow is scaled by a gain chosen per task before the evaluation, among {:?} (nearest 1 first, ties to it): the one that left the most of {} validation OOD starts in an anchor state at hand-over without the base policy (`reset-il eval --turn-gain`).\n\n| task | chosen | anchors per gain |\n|---|---|---|\n",
            s.turn_gains,
            s.turn_select_episodes
                .map_or("the".to_string(), |n| format!("the first {n}"))
        ));
        for t in &plan.tasks {
            let g = &results["tasks"][t.name()]["reset_turn_gain"];
            md.push_str(&format!(
                "| {} | {} | {} |\n",
                t.name(),
                g["chosen"]
                    .as_f64()
                    .map_or("–".to_string(), |x| format!("{x}")),
                g["validation_anchors"]
                    .as_object()
                    .map(|m| m
                        .iter()
                        .map(|(k, v)| format!("{k}: {v}"))
                        .collect::<Vec<_>>()
                        .join(", "))
                    .unwrap_or_default()
            ));
        }
        md.push('\n');
    }
    if needs(plan, "dp") {
        md.push_str("## Data efficiency: DP on demos from the test mix (OOD success)\n\n| task |");
        for n in &s.sweep {
            md.push_str(&format!(" {n} |"));
        }
        md.push_str(" ReSET (20 ID demos) |\n|---|");
        for _ in &s.sweep {
            md.push_str("---|");
        }
        md.push_str("---|\n");
        for t in &plan.tasks {
            md.push_str(&format!("| {} |", t.name()));
            for n in &s.sweep {
                md.push_str(&format!(
                    " {} |",
                    pct(&results["sweep"][t.name()][n.to_string()])
                ));
            }
            md.push_str(&format!(
                " {} |\n",
                pct(&results["tasks"][t.name()]["methods"]["reset"]["ood_success"])
            ));
        }
        md.push_str("\n![sweep](sweep.png)\n\n");
    }
    if needs(plan, "reset") {
        md.push_str("## Anchor states (true object poses, ReSET's OOD rollouts)\n\nEach movable object's state is its centre and its heading as a point on a circle whose radius is the distance to the object's farthest point (a turn by δ moves that point by radius·δ), so both add up in m²; round objects count by their centre. The centres alone are in the last two columns.\n\n| task | tr(Σ₀) m² | tr(Σ_a) m² | √(tr Σ_a / tr Σ₀) | tr(Σ_a) < tr(Σ₀) | centres: tr(Σ₀) | centres: tr(Σ_a) |\n|---|---|---|---|---|---|---|\n");
        for t in &plan.tasks {
            let e = &results["tasks"][t.name()];
            let (a, b) = (f(&e["trace_sigma0"]), f(&e["trace_sigma_a"]));
            md.push_str(&format!(
                "| {} | {:.5} | {:.5} | {:.3} | {} | {:.5} | {:.5} |\n",
                t.name(),
                a,
                b,
                f(&e["bound_ratio"]),
                if b < a { "yes" } else { "**no (missed)**" },
                f(&e["trace_sigma0_xy"]),
                f(&e["trace_sigma_a_xy"]),
            ));
        }
        md.push('\n');
    }
    md.push_str("## Claims checked\n\n");
    let mean = |m: &str| {
        plan.tasks
            .iter()
            .map(|t| f(&results["tasks"][t.name()]["methods"][m]["ood_success"]))
            .sum::<f64>()
            / plan.tasks.len().max(1) as f64
    };
    if needs(plan, "reset") && needs(plan, "dp") {
        let gap = 100.0 * (mean("reset") - mean("dp"));
        md.push_str(&format!(
            "- ReSET beats DP (same 20 demos) on OOD starts by ≥ 30 points on average: {:+.0} points — **{}**.\n",
            gap,
            if gap >= 30.0 { "met" } else { "missed" }
        ));
    }
    if needs(plan, "reset") && needs(plan, "reset-naive") {
        let (a, b) = (mean("reset"), mean("reset-naive"));
        md.push_str(&format!(
            "- ReSET beats ReSET-Naive: {:.0}% vs {:.0}% — **{}**.\n",
            100.0 * a,
            100.0 * b,
            if a > b { "met" } else { "missed" }
        ));
    }
    if needs(plan, "reset") && needs(plan, "dp") && s.sweep.contains(&60) {
        let ok = plan.tasks.iter().all(|t| {
            f(&results["tasks"][t.name()]["methods"]["reset"]["ood_success"])
                >= f(&results["sweep"][t.name()]["60"])
        });
        md.push_str(&format!(
            "- ReSET matches or beats DP with 60 demos in every task — **{}**.\n",
            if ok { "met" } else { "missed" }
        ));
    }
    if needs(plan, "reset") {
        let missed: Vec<&str> = plan
            .tasks
            .iter()
            .filter(|t| {
                let e = &results["tasks"][t.name()];
                f(&e["trace_sigma_a"]) >= f(&e["trace_sigma0"])
            })
            .map(|t| t.name())
            .collect();
        md.push_str(&format!(
            "- tr(Σ_a) < tr(Σ₀) in every task (whole poses) — **{}**.\n",
            if missed.is_empty() {
                "met".to_string()
            } else {
                format!("missed on {}", missed.join(", "))
            }
        ));
    }
    md.push_str("\n## Rollouts\n\n");
    let rollouts = plan.out.join("rollouts");
    for t in &plan.tasks {
        let outcome = read_json(&rollout_outcome_path(&rollouts, *t));
        md.push_str(&format!(
            "- {0}: `rollouts/{0}-reset.gif` (start → each predicted flow with the primitive made of it → hand-over → base policy), key frames `rollouts/{0}-reset.png`{1}\n",
            t.name(),
            describe_outcome(&outcome)
        ));
    }
    md.push_str(&format!(
        "\nEvery number above is in `results.json`; wilson(k, n) intervals; training reports per run under `runs/`. One-sided Wilson check: wilson(0, 20) = [{:.2}, {:.2}].\n",
        wilson(0, 20)[0],
        wilson(0, 20)[1]
    ));
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drawn_rollout_is_told_as_it_went() {
        let outcome = json!({
            "start": "plate_far",
            "success": false,
            "anchor_at_handover": false,
            "primitives": [
                {"class": "pick_place", "moved": ["burger"]},
                {"class": "push_pull", "moved": []},
            ],
        });
        assert_eq!(
            describe_outcome(&outcome),
            " — the set's first OOD start (plate_far), not chosen for its outcome: failed, not in \
             an anchor state at hand-over; primitives: pick_place (moved burger), push_pull \
             (moved nothing)"
        );
        // A directory drawn before outcomes were recorded: nothing to tell.
        assert_eq!(describe_outcome(&Value::Null), "");
    }

    /// Per-task recipes must leave every other task's runs as they were (their keys, hence
    /// their reuse): only screwdriver_rack's flow generator and DDPM widths, the other tasks'
    /// group heads and carrot_bowl's DDPM steps differ.
    #[test]
    fn per_task_recipes_change_only_their_tasks() {
        use crate::train::FlowAugment;
        use reset_models::diffusion_policy::Objective;
        for task in TaskId::ALL {
            let special = task == TaskId::ScrewdriverRack;
            let recipe = flow_recipe(task, 800);
            assert_eq!(recipe.augment == FlowAugment::NONE, !special);
            assert_eq!(
                recipe.group,
                match task {
                    TaskId::CarrotBowl => GroupHead::PerInstruction,
                    TaskId::Serve | TaskId::RevealBlock => GroupHead::Chosen(2),
                    _ => GroupHead::Off,
                }
            );
            assert_eq!(recipe.steps, if special { 1600 } else { 800 });
            assert_eq!(
                dp_unet_widths(task, Objective::Ddpm),
                special.then(|| vec![64, 128])
            );
            assert_eq!(dp_unet_widths(task, Objective::FlowMatching), None);
            let longer = task == TaskId::CarrotBowl;
            assert_eq!(
                dp_steps(task, Objective::Ddpm, 1500),
                if longer { 3000 } else { 1500 }
            );
            assert_eq!(dp_steps(task, Objective::FlowMatching, 1500), 1500);
        }
    }

    #[test]
    fn stale_scenario_results_are_removed_and_current_ones_kept() {
        let dir = std::env::temp_dir().join(format!("reset-bench-cell-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let old = dir.join("000.json");
        std::fs::write(&old, "{}").unwrap();
        // No stamp: results of unknown provenance are stale.
        let a = json!({"eval_recipe": 1, "runs": {}});
        refresh_cell(&dir, &a).unwrap();
        assert!(!old.exists());
        // Same fingerprint: kept.
        std::fs::write(&old, "{}").unwrap();
        refresh_cell(&dir, &a).unwrap();
        assert!(old.exists());
        // A retrained run changes the fingerprint: removed, new stamp written.
        let b = json!({"eval_recipe": 1, "runs": {"runs/x/flow": {"steps": 2}}});
        refresh_cell(&dir, &b).unwrap();
        assert!(!old.exists());
        let stamp: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("computed-with.json")).unwrap())
                .unwrap();
        assert_eq!(stamp, b);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
