//! The Dynamics-DP baseline's data commands (`reset_policy::dynamics_dp`):
//!
//! - `reset-il train dynamics`: learn the object-state dynamics model from robot play
//!   (`DATA/play`), report the held-out one-step error;
//! - `reset-il data recoveries`: plan MPPI recoveries from OOD starts with that model, execute
//!   them, let the expert finish, and write the successful ones to `DATA/TASK/recoveries` as
//!   extra demos for `reset-il train dp --extra DIR`.
//!
//! Both read the simulator's object states (`sim.objects`): this is the state-based variant
//! of the baseline (a real lab would have to estimate them).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use reset_datagen::dynamics_data::DemoRegion;
use reset_datagen::Source;
use reset_dataset::LeRobotDataset;
use reset_nn::DeviceSpec;
use reset_policy::dynamics_dp::{
    generate_recoveries, recoveries_dir, train_dynamics, DynamicsModel, DynamicsSettings,
    MppiSettings, RecoverySettings,
};
use reset_sim::TaskId;
use serde_json::json;

/// `reset-il train dynamics`.
#[derive(Args, Debug, Clone)]
pub struct TrainDynamicsArgs {
    /// Data root written by `reset-il data gen` (its `play/` is used).
    #[arg(long, default_value = "out/data")]
    pub data: PathBuf,
    /// A play dataset other than `DATA/play`.
    #[arg(long)]
    pub play: Option<PathBuf>,
    /// Run directory: checkpoint (config + normalisation), metrics.jsonl, metrics.json.
    #[arg(long, default_value = "out/runs/dynamics")]
    pub out: PathBuf,
    /// Optimiser steps.
    #[arg(long, default_value_t = 1500)]
    pub steps: u64,
    /// Transitions per batch.
    #[arg(long, default_value_t = 128)]
    pub batch: usize,
    /// Peak learning rate (warm-up, then cosine decay).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Train without the workspace-symmetry augmentation.
    #[arg(long)]
    pub no_augment: bool,
    /// The larger `paper` network.
    #[arg(long)]
    pub paper: bool,
    /// `cpu` or `cuda[:N]`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Train the dynamics model; prints the report (JSON with `--json`) and returns it.
pub fn run_train_dynamics(args: TrainDynamicsArgs) -> Result<serde_json::Value> {
    let play = args
        .play
        .clone()
        .unwrap_or_else(|| Source::Play.dir(&args.data, None));
    let device: DeviceSpec = args.device.parse()?;
    let settings = DynamicsSettings {
        steps: args.steps,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        augment: !args.no_augment,
        paper: args.paper,
        device,
        ..DynamicsSettings::default()
    };
    let pb = crate::progress_bar(args.steps, "training dynamics model");
    let report = train_dynamics(&play, &settings, &args.out, |_, loss| {
        pb.set_message(format!("loss {loss:.4}"));
        pb.inc(1);
    })
    .with_context(|| format!("training the dynamics model on {}", play.display()))?;
    pb.finish_and_clear();
    let value = serde_json::to_value(&report)?;
    if args.json {
        println!("{value}");
    } else {
        println!(
            "dynamics model → {}: {} play transitions ({} train ×{} symmetries, {} held out), {} steps in {:.1} s",
            args.out.display(),
            report.transitions,
            report.train_transitions,
            if settings.augment { 8 } else { 1 },
            report.held_out_transitions,
            report.steps,
            report.train_seconds
        );
        println!(
            "held-out one-step error: {:.2} cm over all objects, {:.2} cm over moved ones (nothing-moves: {:.2} cm), heading {:.1}° median, hidden flag {:.1}% right",
            report.one_step_err_cm,
            report.one_step_err_moved_cm,
            report.no_change_err_moved_cm,
            report.heading_err_moved_deg,
            100.0 * report.hidden_acc
        );
    }
    Ok(value)
}

/// `reset-il data recoveries`.
#[derive(Args, Debug, Clone)]
pub struct RecoveriesArgs {
    /// Data root written by `reset-il data gen` (its `TASK/demos_id` gives the demos' region,
    /// `TASK/human` the default count).
    #[arg(long, default_value = "out/data")]
    pub data: PathBuf,
    /// The dynamics model's run directory (`reset-il train dynamics --out`).
    #[arg(long, default_value = "out/runs/dynamics")]
    pub model: PathBuf,
    /// Task; all four when omitted.
    #[arg(long)]
    pub task: Option<String>,
    /// Output dataset (default `DATA/TASK/recoveries`; only with `--task`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Recovery demos wanted (default: as many as the task's human videos, as in the paper).
    #[arg(long)]
    pub n: Option<usize>,
    /// OOD starts tried at most (default 3n).
    #[arg(long)]
    pub max_attempts: Option<usize>,
    /// MPPI samples per iteration.
    #[arg(long, default_value_t = 256)]
    pub samples: usize,
    /// MPPI iterations.
    #[arg(long, default_value_t = 8)]
    pub iterations: usize,
    /// Base of the training seeds (stream "recovery"; never the test seeds).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Replace existing recovery datasets.
    #[arg(long)]
    pub force: bool,
    /// Print the reports as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Generate recovery demos; prints a summary per task (JSON with `--json`) and returns the
/// reports.
pub fn run_recoveries(args: RecoveriesArgs) -> Result<serde_json::Value> {
    let tasks: Vec<TaskId> = match &args.task {
        Some(t) => vec![t.parse()?],
        None => TaskId::ALL.to_vec(),
    };
    if args.out.is_some() && tasks.len() != 1 {
        bail!("--out names one dataset: give --task too");
    }
    let model = DynamicsModel::load(&args.model)
        .with_context(|| format!("loading the dynamics model from {}", args.model.display()))?;
    let t0 = Instant::now();
    let mut reports = Vec::new();
    for task in tasks {
        let demos = Source::DemosId.dir(&args.data, Some(task));
        let region = DemoRegion::open(&demos)
            .with_context(|| format!("reading the demos' start region from {}", demos.display()))?;
        let n = match args.n {
            Some(n) => n,
            None => {
                let human = Source::Human.dir(&args.data, Some(task));
                LeRobotDataset::open(&human)
                    .with_context(|| {
                        format!(
                            "counting the human videos in {} (or give --n)",
                            human.display()
                        )
                    })?
                    .num_episodes()
            }
        };
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| recoveries_dir(&args.data, task));
        let settings = RecoverySettings {
            n,
            max_attempts: args.max_attempts,
            mppi: MppiSettings {
                samples: args.samples,
                iterations: args.iterations,
                ..MppiSettings::default()
            },
            seed: args.seed,
            overwrite: args.force,
            ..RecoverySettings::default()
        };
        let attempts = args.max_attempts.unwrap_or(3 * n) as u64;
        let pb = crate::progress_bar(attempts, format!("{task} recoveries"));
        let report = generate_recoveries(task, &model, &region, &settings, &out, |_, kept| {
            pb.set_message(format!("{task}: {kept}/{n} kept"));
            pb.inc(1);
        })
        .with_context(|| format!("{task}: generating recoveries into {}", out.display()))?;
        pb.finish_and_clear();
        if !args.json && report.kept == 0 {
            eprintln!(
                "{task}: no recovery reached an anchor state with the expert then succeeding ({} attempts); nothing written",
                report.attempts
            );
        } else if !args.json {
            println!(
                "{task}: {}/{} recoveries kept from {} OOD starts → {}; executed MPPI plans reached an anchor in {:.0}% (planner believed so in {:.0}%), expert then succeeded in {:.0}%; {:.1} primitives on average; {:.1} s ({:.1} s planning)",
                report.kept,
                report.requested,
                report.attempts,
                report.path.display(),
                100.0 * report.anchor_rate,
                100.0 * report.model_reached_rate,
                100.0 * report.expert_success_rate,
                report.mean_primitives,
                report.seconds,
                report.plan_seconds
            );
        }
        let mut v = serde_json::to_value(&report)?;
        // The per-attempt list stays in DIR/meta/recoveries.json; the summary is enough here.
        if let Some(o) = v.as_object_mut() {
            o.remove("attempts_detail");
        }
        reports.push(v);
    }
    let value = json!({"recoveries": reports, "wall_seconds": t0.elapsed().as_secs_f64()});
    if args.json {
        println!("{value}");
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Train {
        #[command(flatten)]
        args: TrainDynamicsArgs,
    }

    #[derive(Parser)]
    struct Recover {
        #[command(flatten)]
        args: RecoveriesArgs,
    }

    #[test]
    fn commands_train_and_recover_on_tiny_data() {
        let root = std::env::temp_dir().join(format!("reset-cli-dyn-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let data = root.join("data");
        let task = TaskId::CarrotBowl;
        reset_datagen::generate_play(&data, 1.0, 1, || {}).unwrap();
        for (source, n) in [(Source::DemosId, 3), (Source::Human, 2)] {
            reset_datagen::generate_task_source(&data, source, task, n, 1, || {}).unwrap();
        }
        let (d, run) = (
            data.display().to_string(),
            root.join("dyn").display().to_string(),
        );
        let t = Train::parse_from(["t", "--data", &d, "--out", &run, "--steps", "4", "--json"]);
        assert_eq!(t.args.batch, 128);
        let report = run_train_dynamics(t.args).unwrap();
        assert!(report["one_step_err_cm"]
            .as_f64()
            .is_some_and(f64::is_finite));
        let r = Recover::parse_from([
            "r",
            "--data",
            &d,
            "--model",
            &run,
            "--task",
            "carrot_bowl",
            "--max-attempts",
            "2",
            "--samples",
            "16",
            "--iterations",
            "1",
            "--json",
        ]);
        let v = run_recoveries(r.args).unwrap();
        let rep = &v["recoveries"][0];
        // The default count is the number of human videos.
        assert_eq!(rep["requested"], 2);
        assert_eq!(rep["attempts"], 2);
        assert!(rep["anchor_rate"].as_f64().is_some());
        assert!(rep.get("attempts_detail").is_none());
        let bad = Recover::parse_from(["r", "--data", &d, "--model", &run, "--out", "x"]);
        assert!(run_recoveries(bad.args).is_err(), "--out without --task");
        let _ = std::fs::remove_dir_all(&root);
    }
}
