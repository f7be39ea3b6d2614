//! `reset-il train all`: every network one task's ReSET needs, one after another, into the run
//! layout that `eval`, `rollout`, `policy bench` and `policy serve` read:
//!
//! ```text
//! RUNS/TASK/score     the scene-score network (Ĉ stored with it)
//! RUNS/TASK/flow      the flow generator
//! RUNS/TASK/flow-K    its turn members (K = 2, 3, …), if any
//! RUNS/reduction      the reduction policy, shared by every task (trained once, from play)
//! RUNS/TASK/dp        the base policy (`train dp`'s defaults), unless `--no-dp`
//! RUNS/TASK/train-all.json   what was trained, with each network's held-out figures
//! ```
//!
//! A simulator task trains with the benchmark's recipe (`crate::recipes`: the flow generator's
//! augmentation, group head, steps and members, the score's use of the anchors); a task of
//! one's own trains plain unless the flow options say otherwise, on Lucas–Kanade flows. Each
//! network is reused when its directory holds `train-all-key.json` equal to the settings it
//! would be trained with (the datasets it learns from fingerprinted) and its `metrics.json`,
//! so a command cut short goes on where it stopped; each network's own trainer writes its run
//! atomically.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser};
use reset_policy::TaskName;
use serde_json::{json, Value};

use crate::bench::read_json;
use crate::methods::Layout;
use crate::net_config::NetChoice;
use crate::recipes::{flow_recipe, score_anchors, FlowRecipe};
use crate::train::{
    train_flow, train_reduction, train_score, FlowAugment, FlowTracks, GroupHead, Job, Labels,
    MotionBalance, ScoreAnchors, DEFAULT_LR, FLOW_BATCH, FLOW_LR, FLOW_STEPS, REDUCTION_BATCH,
    REDUCTION_STEPS, SCORE_BATCH, SCORE_STEPS,
};

/// Arguments of `reset-il train all`.
#[derive(Args, Debug)]
pub struct TrainAllArgs {
    /// The task: one of the simulator's, or a task of one's own (any lowercase name, its data
    /// under DATA/NAME/{human,demos_id}).
    #[arg(long)]
    pub task: String,
    /// Data root (`reset-il data gen`, or a lab's: TASK/human, TASK/demos_id).
    #[arg(long, default_value = "out/data")]
    pub data: PathBuf,
    /// Data root whose `play/` trains the reduction policy, if RUNS has none yet (default:
    /// --data).
    #[arg(long)]
    pub play: Option<PathBuf>,
    /// Where the runs go (the `--runs` of `eval`, `rollout`, `policy serve`).
    #[arg(long, default_value = "out/runs")]
    pub runs: PathBuf,
    /// The default encoder's weights (trained there first if missing).
    #[arg(long, default_value = reset_encoders::cnn::DEFAULT_ENCODER_PATH)]
    pub encoder: PathBuf,
    /// Feature cache directory.
    #[arg(long, default_value = "out/cache/features")]
    pub cache: PathBuf,
    /// Seed of every network (batches, initialisation, the held-out split); the turn members
    /// take the next ones.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Optimiser steps of every network (default: each trainer's own, and the recipe's for
    /// the flow generator); for a quick trial of the whole chain.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Batch size of every network (default: each trainer's own).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Flows to learn from (default: `state` for a simulator task, `klt` for one's own, whose
    /// videos carry no object states).
    #[arg(long, value_enum)]
    pub tracks: Option<FlowTracks>,
    /// Flow generator: how the loss weighs the moving points (default: the recipe's; `none`
    /// for a task of one's own). See `train flow --balance`.
    #[arg(long, value_enum)]
    pub balance: Option<MotionBalance>,
    /// Flow generator: grid shifts of the videos (default: the recipe's; 0). See
    /// `train flow --shift`.
    #[arg(long)]
    pub shift: Option<usize>,
    /// Flow generator: one learned place per instruction. See `train flow --group-head`.
    #[arg(long)]
    pub group_head: bool,
    /// Flow generator: this many learned places chosen by the moving object. See `train flow
    /// --group-places`.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=16))]
    pub group_places: Option<u16>,
    /// Turn members: flow generators of the next seeds whose flows add turn readings
    /// (default: the recipe's, 2 for screwdriver_rack; 0 for a task of one's own).
    #[arg(long)]
    pub members: Option<usize>,
    /// The score network also learns four fifths of the ID demos' first frames as ready
    /// (default: the recipe's, serve's does). See `train score --learn-anchors`.
    #[arg(long)]
    pub learn_anchors: bool,
    /// Train the reduction policy even if RUNS/reduction holds one.
    #[arg(long)]
    pub retrain_reduction: bool,
    /// Do not train the base policy (a lab that brings its own).
    #[arg(long)]
    pub no_dp: bool,
    /// The base policy's validation episodes per sampling-noise scale (default: `train dp`'s,
    /// 4 for a simulator task, 0 for one's own). See `train dp --select-episodes`.
    #[arg(long)]
    pub dp_select_episodes: Option<usize>,
    /// A simulator task's closed-loop check after training: ReSET without the base policy on
    /// the first N of the validation set's OOD starts (default: all 80; 0: none), the share
    /// it leaves in an anchor state (the validation set, not the extended test set, so that
    /// the check does not tune on what the benchmark reports).
    #[arg(long)]
    pub check_starts: Option<usize>,
    /// Networks trained side by side, each on its share of the cores (longest first; the
    /// results do not depend on it: every training is seeded and thread-count independent).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// One network to train: where, with what settings (its reuse key; `None`: keep the run
/// that is there, the shared reduction policy), and how.
struct Unit<'a> {
    name: String,
    dir: PathBuf,
    key: Option<Value>,
    /// The report keys the summary shows.
    figures: &'static [&'static str],
    /// A rough cost, for the order the workers take the units in (longest first).
    cost: f64,
    train: Box<dyn FnOnce() -> Result<Value> + Send + 'a>,
}

/// What `train all` trains a task's flow generator with: the recipe of a simulator task, or
/// plain for one's own, either overridden by the command's flow options.
fn chosen_recipe(args: &TrainAllArgs, task: &TaskName, base_steps: u64) -> FlowRecipe {
    let mut recipe = match task.sim() {
        Some(id) => flow_recipe(id, base_steps),
        None => FlowRecipe {
            augment: FlowAugment::NONE,
            group: GroupHead::Off,
            steps: base_steps,
            members: 0,
        },
    };
    if let Some(b) = args.balance {
        recipe.augment.balance = b;
    }
    if let Some(s) = args.shift {
        recipe.augment.shift = s;
    }
    match (args.group_places, args.group_head) {
        (Some(k), _) => recipe.group = GroupHead::Chosen(k as usize),
        (None, true) => recipe.group = GroupHead::PerInstruction,
        (None, false) => {}
    }
    if let Some(m) = args.members {
        recipe.members = m;
    }
    recipe
}

pub fn run(args: TrainAllArgs) -> Result<()> {
    let t0 = Instant::now();
    let task = TaskName::parse(&args.task)?;
    let layout = Layout {
        runs: args.runs.clone(),
        encoder: args.encoder.clone(),
    };
    let tracks = args.tracks.unwrap_or(if task.sim().is_some() {
        FlowTracks::State
    } else {
        FlowTracks::Klt
    });
    let play = args.play.clone().unwrap_or_else(|| args.data.clone());
    let steps = |default: u64| args.steps.unwrap_or(default);
    let batch = |default: usize| args.batch.unwrap_or(default);
    let base_steps = steps(FLOW_STEPS);
    let recipe = chosen_recipe(&args, &task, base_steps);
    // Members beyond the recipe's, left by an earlier run, would join the controller's turn
    // readings unasked (it reads every `flow-K` there): refused before anything trains.
    let stale: Vec<String> = layout
        .flow_members(task.name())
        .into_iter()
        .skip(recipe.members)
        .map(|d| d.display().to_string())
        .collect();
    if !stale.is_empty() {
        bail!(
            "{}: turn members the controller would read, but this recipe trains {}: remove \
             them or give --members {}",
            stale.join(", "),
            recipe.members,
            recipe.members + stale.len()
        );
    }
    // The encoder first (trained once per machine, cached), so that every network's key can
    // name its weights.
    let encoder = crate::encoder::default_encoder(
        &args.encoder,
        &reset_encoders::burn::tensor::Device::flex(),
    )?;
    let encoder_hash = reset_encoders::Encoder::weight_hash(&encoder);
    let base = |data: &Path| {
        json!({
            "task": task.name(),
            "data": data.display().to_string(),
            "encoder": encoder_hash,
            "seed": args.seed,
            "tracks": format!("{tracks:?}"),
        })
    };
    // Each fingerprinted once: several networks learn from the same videos.
    let human_fp = dataset_fingerprint(&args.data.join(task.name()).join("human"));
    let demos_fp = dataset_fingerprint(&args.data.join(task.name()).join("demos_id"));
    let mut units: Vec<Unit> = Vec::new();

    // The score network.
    let anchors = match task.sim() {
        _ if args.learn_anchors => ScoreAnchors::Learned,
        Some(id) => score_anchors(id),
        None => ScoreAnchors::HeldOutOnly,
    };
    let score_dir = layout.task_run(task.name(), "score");
    let (score_steps, score_batch) = (steps(SCORE_STEPS), batch(SCORE_BATCH));
    let mut key = base(&args.data);
    key["network"] = json!("score");
    key["steps"] = json!(score_steps);
    key["batch"] = json!(score_batch);
    key["learn_anchors"] = json!(anchors == ScoreAnchors::Learned);
    key["human"] = json!(human_fp);
    key["demos"] = json!(demos_fp);
    units.push(Unit {
        name: "score".into(),
        dir: score_dir.clone(),
        key: Some(key),
        figures: &["auroc", "spearman", "threshold", "train_seconds"],
        cost: crate::bench::cost("score", score_steps),
        train: Box::new({
            let (task, args, dir) = (&task, &args, score_dir);
            move || {
                let job = job_for(
                    args,
                    &args.data,
                    &dir,
                    score_steps,
                    score_batch,
                    DEFAULT_LR,
                    args.seed,
                    tracks,
                );
                train_score(&job, task, anchors)
            }
        }),
    });

    // The flow generator and its turn members (seeds + 1, + 2, … at the base steps).
    let generators = std::iter::once(("flow".to_string(), recipe.steps, args.seed)).chain(
        (2..recipe.members + 2)
            .map(|k| (format!("flow-{k}"), base_steps, args.seed + k as u64 - 1)),
    );
    for (name, flow_steps, seed) in generators {
        let dir = layout.task_run(task.name(), &name);
        let mut key = base(&args.data);
        key["network"] = json!("flow");
        key["steps"] = json!(flow_steps);
        key["batch"] = json!(batch(FLOW_BATCH));
        key["seed"] = json!(seed);
        key["balance"] = json!(recipe.augment.balance);
        key["shift"] = json!(recipe.augment.shift);
        key["group"] = json!(format!("{:?}", recipe.group));
        key["human"] = json!(human_fp);
        let (task, args) = (&task, &args);
        units.push(Unit {
            name,
            dir: dir.clone(),
            key: Some(key),
            figures: &["end_within_2cm", "right_object", "train_seconds"],
            cost: crate::bench::cost("flow", flow_steps),
            train: Box::new(move || {
                let job = job_for(
                    args,
                    &args.data,
                    &dir,
                    flow_steps,
                    batch(FLOW_BATCH),
                    FLOW_LR,
                    seed,
                    tracks,
                );
                train_flow(&job, task, false, recipe.augment, recipe.group, None)
            }),
        });
    }

    // The reduction policy, shared by every task: trained only if RUNS has none (or asked);
    // otherwise kept as it is, its figures read from its run.
    let reduction_dir = layout.reduction();
    let have_reduction = reduction_dir.join("metrics.json").is_file()
        && matches!(
            reset_nn::train::checkpoint::Checkpointer::new(&reduction_dir).latest(),
            Ok(Some(_))
        );
    let (reduction_steps, reduction_batch) = (steps(REDUCTION_STEPS), batch(REDUCTION_BATCH));
    let mut key = base(&play);
    key["network"] = json!("reduction");
    key["task"] = Value::Null;
    key["steps"] = json!(reduction_steps);
    key["batch"] = json!(reduction_batch);
    key["play"] = json!(dataset_fingerprint(&play.join("play")));
    let dir = reduction_dir.clone();
    units.push(Unit {
        name: "reduction".into(),
        dir: reduction_dir,
        key: (args.retrain_reduction || !have_reduction).then_some(key),
        figures: &["class_acc", "pos_err_cm", "rot_err_deg", "train_seconds"],
        cost: crate::bench::cost("reduction", reduction_steps),
        train: Box::new({
            let args = &args;
            move || {
                let job = job_for(
                    args,
                    &play,
                    &dir,
                    reduction_steps,
                    reduction_batch,
                    DEFAULT_LR,
                    args.seed,
                    tracks,
                );
                train_reduction(&job, &Labels::Log)
            }
        }),
    });

    // The base policy, with `train dp`'s defaults.
    if !args.no_dp {
        let dir = layout.task_run(task.name(), "dp");
        let mut dp_args = dp_defaults(&task, &args.data, &dir)?;
        dp_args.steps = args.steps;
        dp_args.batch = args.batch;
        dp_args.seed = args.seed;
        if args.dp_select_episodes.is_some() {
            dp_args.select_episodes = args.dp_select_episodes;
        }
        dp_args.encoder = args.encoder.clone();
        let mut key = base(&args.data);
        key["network"] = json!("dp");
        key["demos"] = json!(demos_fp);
        // Its settings but not its own directory (a moved runs root keeps its policy).
        let settings = crate::train_dp::DpArgs {
            out: PathBuf::new(),
            ..dp_args.clone()
        };
        key["dp"] = json!(format!("{settings:?}"));
        units.push(Unit {
            name: "dp".into(),
            dir,
            key: Some(key),
            figures: &["final_loss", "noise_scale", "train_seconds"],
            cost: crate::bench::cost(
                "dp",
                dp_args
                    .steps
                    .unwrap_or(reset_policy::dp::DpTrainSettings::default().steps),
            ),
            train: Box::new(move || crate::train_dp::run_train_dp(&dp_args)),
        });
    }

    let count = units.len();
    let summary = train_units(units, args.jobs)?;
    eprintln!("{count} networks in {:.0} s", t0.elapsed().as_secs_f64());
    let check = match (task.sim(), args.check_starts) {
        (_, Some(0)) | (None, _) => Value::Null,
        (Some(id), limit) => closed_loop_check(&layout, id, limit)?,
    };
    let out = json!({
        "task": task.name(),
        "runs": args.runs.display().to_string(),
        "networks": summary,
        "check": check,
        "total_seconds": t0.elapsed().as_secs_f64(),
    });
    let path = layout.task_run(task.name(), "train-all.json");
    reset_dataset::fsutil::atomic_bytes(&path, serde_json::to_string_pretty(&out)?.as_bytes())?;
    if args.json {
        println!("{out}");
    } else {
        println!(
            "{}: trained into {} in {:.0} s",
            task.name(),
            args.runs.display(),
            t0.elapsed().as_secs_f64()
        );
        for (name, e) in summary_rows(&out) {
            println!("  {name:<10} {e}");
        }
        if !check.is_null() {
            println!(
                "  without the base policy, {:.1}% of {} validation OOD starts left in an anchor state",
                100.0 * check["anchor_rate"].as_f64().unwrap_or(f64::NAN),
                check["n"]
            );
        }
    }
    Ok(())
}

/// Train (or reuse) `units` on `jobs` workers, longest first; their summary entries in the
/// units' own order, whichever worker finished which. The first error stops the workers
/// taking more units and is returned.
fn train_units(units: Vec<Unit>, jobs: usize) -> Result<serde_json::Map<String, Value>> {
    let count = units.len();
    let mut queue: Vec<(usize, Unit)> = units.into_iter().enumerate().collect();
    queue.sort_by(|a, b| b.1.cost.total_cmp(&a.1.cost));
    let done = Mutex::new(Vec::with_capacity(count));
    let todo: Vec<crate::bench::TrainUnit> = queue
        .into_iter()
        .map(|(i, unit)| -> crate::bench::TrainUnit {
            let done = &done;
            Box::new(move || {
                eprintln!("[{}/{count}] {} → {}", i + 1, unit.name, unit.dir.display());
                let (name, entry) = train_unit(unit)?;
                done.lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push((i, name, entry));
                Ok(())
            })
        })
        .collect();
    crate::bench::run_units(todo, jobs.max(1))?;
    let mut done = done.into_inner().unwrap_or_else(|e| e.into_inner());
    done.sort_by_key(|(i, _, _)| *i);
    Ok(done
        .into_iter()
        .map(|(_, name, entry)| (name, entry))
        .collect())
}

/// Train one unit, or reuse its run when its key says it was trained with these settings: its
/// name and summary entry (the figures, the run, whether reused, the seconds it took).
fn train_unit(unit: Unit) -> Result<(String, Value)> {
    let key_path = unit.dir.join("train-all-key.json");
    let metrics_path = unit.dir.join("metrics.json");
    let reused = match &unit.key {
        None => true,
        Some(key) => read_json(&key_path) == *key && metrics_path.is_file(),
    };
    let started = Instant::now();
    let report = if reused {
        match unit.key {
            Some(_) => eprintln!("reusing {}", unit.dir.display()),
            None => eprintln!("keeping the shared {}", unit.dir.display()),
        }
        let r = read_json(&metrics_path);
        if r.is_null() {
            bail!("{}: missing or unreadable", metrics_path.display());
        }
        r
    } else {
        let r = (unit.train)().with_context(|| format!("training {}", unit.dir.display()))?;
        if let Some(key) = &unit.key {
            reset_dataset::fsutil::atomic_bytes(
                &key_path,
                serde_json::to_string_pretty(key)?.as_bytes(),
            )?;
        }
        r
    };
    let mut entry = serde_json::Map::new();
    for &k in unit.figures {
        entry.insert(k.into(), report.get(k).cloned().unwrap_or(Value::Null));
    }
    entry.insert("dir".into(), json!(unit.dir.display().to_string()));
    entry.insert("reused".into(), json!(reused));
    entry.insert("seconds".into(), json!(started.elapsed().as_secs_f64()));
    let entry = Value::Object(entry);
    eprintln!("{}: {}", unit.name, figures_line(&entry));
    Ok((unit.name, entry))
}

/// ReSET, as trained into `layout`, without the base policy on the first `limit` (all by
/// default) of `task`'s validation OOD starts: how many it leaves in an anchor state.
fn closed_loop_check(
    layout: &Layout,
    task: reset_sim::TaskId,
    limit: Option<usize>,
) -> Result<Value> {
    let t0 = Instant::now();
    let (set, starts) = ("validation", "ood");
    let mut specs = crate::policy::select_scenarios(task, set, starts)?;
    if let Some(n) = limit {
        specs.truncate(n);
    }
    let opts = crate::methods::BuildOptions {
        no_base: true,
        ..Default::default()
    };
    let device = reset_encoders::burn::tensor::Device::flex();
    let mut policy = crate::methods::build("reset", &task.into(), layout, opts, &device)
        .context("the closed-loop check loads the trained runs")?;
    let pb = crate::progress_bar(specs.len() as u64, format!("checking {}", task.name()));
    let rollouts = reset_policy::eval::evaluate(
        policy.as_mut(),
        &specs,
        reset_policy::harness::RolloutOptions::default(),
        |_| pb.inc(1),
    )?;
    pb.finish_and_clear();
    let summary = reset_policy::eval::summarize("reset", task.name(), &rollouts);
    Ok(json!({
        "method": "reset",
        "no_base": true,
        "set": set,
        "starts": starts,
        "n": summary.n,
        "anchor_rate": summary.anchor_rate,
        "mean_primitives": summary.mean_primitives,
        "seconds": t0.elapsed().as_secs_f64(),
    }))
}

/// One line per network of a summary: its figures, and whether it was reused.
fn summary_rows(summary: &Value) -> Vec<(String, String)> {
    let Some(nets) = summary["networks"].as_object() else {
        return Vec::new();
    };
    nets.iter()
        .map(|(name, e)| (name.clone(), figures_line(e)))
        .collect()
}

/// A network's summary entry as one line: `auroc 1.000, spearman 0.954 (reused)`.
fn figures_line(entry: &Value) -> String {
    let figures: Vec<String> = entry
        .as_object()
        .into_iter()
        .flatten()
        .filter(|(k, _)| !matches!(k.as_str(), "dir" | "reused" | "seconds"))
        .map(|(k, v)| match v.as_f64() {
            Some(x) => format!("{k} {x:.3}"),
            None => format!("{k} {v}"),
        })
        .collect();
    let reused = if entry["reused"] == json!(true) {
        " (reused)"
    } else {
        ""
    };
    format!("{}{reused}", figures.join(", "))
}

#[allow(clippy::too_many_arguments)]
fn job_for<'a>(
    args: &'a TrainAllArgs,
    data: &'a Path,
    out: &'a Path,
    steps: u64,
    batch: usize,
    lr: f64,
    seed: u64,
    tracks: FlowTracks,
) -> Job<'a> {
    Job {
        data,
        out,
        encoder: &args.encoder,
        cache: &args.cache,
        steps,
        batch,
        lr,
        seed,
        tracks,
        net: NetChoice::default(),
    }
}

/// `train dp`'s arguments at their defaults for `task`, `data` and `out` (parsed the way the
/// command line is, so that they are the command's own defaults).
fn dp_defaults(task: &TaskName, data: &Path, out: &Path) -> Result<crate::train_dp::DpArgs> {
    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        dp: crate::train_dp::DpArgs,
    }
    let argv = [
        "dp".to_string(),
        "--task".into(),
        task.name().into(),
        "--data".into(),
        data.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    Ok(Wrap::try_parse_from(argv)
        .map_err(|e| anyhow::anyhow!("the base policy's defaults: {e}"))?
        .dp)
}

/// A fingerprint of the LeRobot dataset at `dir`: the SHA-256 (first 16 hex digits) of its
/// `meta/` files (info, stats, task list, episode index), which change whenever its episodes
/// do, so that a network is retrained when the data it learnt from was made anew at the same
/// path; `"missing"` when there is none (its trainer then says what is missing).
fn dataset_fingerprint(dir: &Path) -> String {
    use sha2::{Digest, Sha256};
    fn files(dir: &Path, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                files(&p, out);
            } else {
                out.push(p);
            }
        }
    }
    let meta = dir.join("meta");
    let mut all = Vec::new();
    files(&meta, &mut all);
    if all.is_empty() {
        return "missing".into();
    }
    all.sort();
    let mut hash = Sha256::new();
    for p in &all {
        hash.update(
            p.strip_prefix(&meta)
                .unwrap_or(p)
                .to_string_lossy()
                .as_bytes(),
        );
        hash.update(std::fs::read(p).unwrap_or_default());
    }
    hash.finalize()
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(extra: &[&str]) -> TrainAllArgs {
        #[derive(Parser)]
        struct Wrap {
            #[command(flatten)]
            all: TrainAllArgs,
        }
        let argv = [&["all", "--task", "x"], extra].concat();
        Wrap::try_parse_from(argv).expect("valid arguments").all
    }

    #[test]
    fn a_simulator_task_takes_its_recipe_and_ones_own_trains_plain_unless_told() {
        let sd = TaskName::parse("screwdriver_rack").unwrap();
        let r = chosen_recipe(&args(&[]), &sd, 800);
        assert_eq!(r, flow_recipe(reset_sim::TaskId::ScrewdriverRack, 800));
        assert_eq!((r.steps, r.members, r.augment.shift), (1600, 2, 1));
        let own = TaskName::parse("lab_cups").unwrap();
        let plain = chosen_recipe(&args(&[]), &own, 800);
        assert_eq!(
            (plain.augment, plain.group, plain.steps, plain.members),
            (FlowAugment::NONE, GroupHead::Off, 800, 0)
        );
        // The flow options override either.
        let told = chosen_recipe(
            &args(&["--shift", "2", "--group-places", "3", "--members", "1"]),
            &own,
            800,
        );
        assert_eq!(
            (told.augment.shift, told.group, told.members),
            (2, GroupHead::Chosen(3), 1)
        );
        let fewer = chosen_recipe(&args(&["--members", "0", "--balance", "sqrt"]), &sd, 800);
        assert_eq!(
            (fewer.members, fewer.augment.balance),
            (0, MotionBalance::Sqrt)
        );
    }

    #[test]
    fn a_summary_line_shows_the_figures_and_whether_reused() {
        let e =
            json!({"auroc": 1.0, "spearman": 0.9543, "dir": "d", "reused": true, "seconds": 1.0});
        assert_eq!(figures_line(&e), "auroc 1.000, spearman 0.954 (reused)");
        let e = json!({"noise_scale": null, "reused": false});
        assert_eq!(figures_line(&e), "noise_scale null");
    }
}
