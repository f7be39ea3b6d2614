//! `reset-il train dp`: the Diffusion Policy (or its flow-matching twin) of one task, from its
//! in-distribution demos (`DATA/TASK/demos_id`, optionally only the first N) plus any extra
//! demo datasets (`--extra`, e.g. the Dynamics-DP recoveries). The loop, the data plumbing and
//! the checkpoint live in `reset_policy::dp`; this file parses the arguments, draws the
//! progress bar and writes `OUT/metrics.json` and `OUT/loss.png` like the other training
//! commands.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use reset_models::diffusion_policy::{DiffusionPolicyConfig, Objective};
use reset_policy::dp::{train_dp, DpTrainSettings};
use reset_policy::TaskName;
use reset_sim::TaskId;

/// The network sizes to train.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// Sized for two CPU cores (the default).
    Cpu,
    /// The CPU preset reading the frozen encoder's patch grid (`--encoder`) instead of pixels.
    CpuFeatures,
    /// Chi et al.'s horizons and UNet widths.
    Chi,
    /// The ReSET authors' horizons (To 4, Tp 12, Ta 8).
    ResetPaper,
}

impl Preset {
    fn config(self) -> DiffusionPolicyConfig {
        match self {
            Preset::Cpu => DiffusionPolicyConfig::cpu(),
            Preset::CpuFeatures => DiffusionPolicyConfig::cpu_features(),
            Preset::Chi => DiffusionPolicyConfig::chi(),
            Preset::ResetPaper => DiffusionPolicyConfig::reset_paper(),
        }
    }
}

/// Arguments of `reset-il train dp`.
#[derive(Args, Debug, Clone)]
pub struct DpArgs {
    /// The task (its instructions select and index the episodes): one of the simulator's, or
    /// a task of one's own (any lowercase name; its instructions are those of its demos).
    #[arg(long)]
    pub task: String,
    /// Data root written by `reset-il data gen` (TASK/demos_id).
    #[arg(long, default_value = "out/data")]
    pub data: PathBuf,
    /// Run directory: checkpoints, metrics.jsonl, metrics.json, loss.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Optimiser steps (default: the trainer's).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Windows per batch.
    #[arg(long)]
    pub batch: Option<usize>,
    /// Peak learning rate (warm-up, then cosine decay).
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Train on the first N episodes of TASK/demos_id only (the data-efficiency sweep).
    #[arg(long)]
    pub demos: Option<usize>,
    /// Extra demo datasets used whole (repeatable), e.g. recoveries for Dynamics-DP.
    #[arg(long)]
    pub extra: Vec<PathBuf>,
    /// `ddpm` (Diffusion Policy) or `flow-matching` (π0's objective).
    #[arg(long, default_value = "ddpm")]
    pub objective: Objective,
    /// Network sizes.
    #[arg(long, value_enum, default_value = "cpu")]
    pub preset: Preset,
    /// The noise UNet's widths, one per level (e.g. `64,128`; default: the preset's). On the
    /// encoder-feature preset 64,128 beat the preset's 32,64 on fresh ID starts (carrot_bowl
    /// 80% vs 75%, screwdriver_rack 67% vs 48%, serve 82% vs 78% at 1,500 steps) at 1.4×
    /// the step time (95.8 against 68.7 ms).
    #[arg(long, value_delimiter = ',')]
    pub unet_widths: Option<Vec<usize>>,
    /// The frozen encoder a feature-reading preset uses (ignored by the pixel presets).
    #[arg(long, default_value = reset_encoders::cnn::DEFAULT_ENCODER_PATH)]
    pub encoder: PathBuf,
    /// Sampling-noise scales tried after training on validation ID starts, largest first; the
    /// best is stored with the checkpoint (ties go to the larger).
    #[arg(long, value_delimiter = ',', default_values_t = reset_policy::noise_scale::DEFAULT_SCALES)]
    pub noise_scales: Vec<f32>,
    /// Validation episodes per scale (0: no selection, sample at scale 1). The rollouts run in
    /// the simulator, so the default is 0 for a task of one's own and
    /// `reset_policy::noise_scale::DEFAULT_EPISODES` (4) for the simulator's.
    #[arg(long)]
    pub select_episodes: Option<usize>,
    /// Do not train: choose the noise scale of the policy already trained in OUT (e.g. one
    /// trained before the selection existed) and add it to OUT/metrics.json.
    #[arg(long)]
    pub select_only: bool,
    /// Hold out the last N episodes for the action-error report.
    #[arg(long, default_value_t = 0)]
    pub held_out: usize,
    /// Training device: `cpu` or `cuda[:N]`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Train as `args` says; returns the report (also written to `OUT/metrics.json`).
pub fn run_train_dp(args: &DpArgs) -> Result<serde_json::Value> {
    let task = TaskName::parse(&args.task)?;
    let select_episodes = match (args.select_episodes, task.sim()) {
        (Some(n), Some(_)) => n,
        (None, Some(_)) => reset_policy::noise_scale::DEFAULT_EPISODES,
        (Some(0) | None, None) => 0,
        (Some(n), None) => bail!(
            "--select-episodes {n}: the sampling noise scale is chosen on validation rollouts in \
             the simulator, and `{task}` is not one of its tasks (give 0, or leave it out)"
        ),
    };
    // The network's sizes are checked before any file is read.
    let mut config = args.preset.config();
    if let Some(widths) = &args.unet_widths {
        config.down_dims = widths.clone();
    }
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("--preset / --unet-widths: {e}"))?;
    if let Some(s) = args
        .noise_scales
        .iter()
        .find(|s| !(s.is_finite() && **s >= 0.0))
    {
        bail!("--noise-scales: {s} is not a finite number ≥ 0");
    }
    if args.noise_scales.is_empty() && select_episodes > 0 {
        bail!("--noise-scales: give at least one scale (or --select-episodes 0)");
    }
    if args.select_only {
        return select_only(args, task.require_sim("--select-only")?, select_episodes);
    }
    let demos = args.data.join(task.name()).join("demos_id");
    if !demos.is_dir() {
        bail!(
            "{}: no demos (run `reset-il data gen --out {}` first)",
            demos.display(),
            args.data.display()
        );
    }
    let mut datasets = vec![demos.as_path()];
    datasets.extend(args.extra.iter().map(PathBuf::as_path));
    let defaults = DpTrainSettings::default();
    let settings = DpTrainSettings {
        task: Some(task.clone()),
        steps: args.steps.unwrap_or(defaults.steps),
        batch: args.batch.unwrap_or(defaults.batch),
        lr: args.lr.unwrap_or(defaults.lr),
        seed: args.seed,
        max_demos: args.demos,
        held_out: args.held_out,
        objective: args.objective,
        config,
        encoder: Some(args.encoder.clone()),
        device: args.device.parse()?,
        ..defaults
    };
    if settings.config.reads_features() {
        // Trained once per machine if it is the default and missing.
        crate::encoder::default_encoder(
            &args.encoder,
            &reset_encoders::burn::tensor::Device::flex(),
        )?;
    }
    let pb = crate::progress_bar(
        settings.steps,
        format!("training {}", args.objective.method_name()),
    );
    let report = train_dp(&datasets, &settings, &args.out, |_, loss| {
        pb.set_message(format!("loss {loss:.4}"));
        pb.inc(1);
    })
    .with_context(|| format!("training the Diffusion Policy of {}", task.name()))?;
    pb.finish_and_clear();
    let mut report = serde_json::to_value(&report)?;
    if let (Some(sim), true) = (task.sim(), select_episodes > 0) {
        select_noise_scale(args, sim, select_episodes)?.add_to_report(&mut report);
    }
    reset_dataset::fsutil::atomic_bytes(
        &args.out.join("metrics.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    plot_loss(&args.out)?;
    Ok(report)
}

/// `--select-only`: the selection for an existing run, merged into its `metrics.json`.
fn select_only(args: &DpArgs, task: TaskId, episodes: usize) -> Result<serde_json::Value> {
    if episodes == 0 {
        bail!("--select-only needs --select-episodes > 0");
    }
    let metrics = args.out.join("metrics.json");
    let mut report: serde_json::Value = match std::fs::read(&metrics) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: not a JSON report", metrics.display()))?,
        Err(_) => serde_json::json!({ "task": task.name() }),
    };
    select_noise_scale(args, task, episodes)?.add_to_report(&mut report);
    reset_dataset::fsutil::atomic_bytes(
        &metrics,
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    Ok(report)
}

/// Try `--noise-scales` on validation rollouts of the policy just trained in `OUT` and store
/// the best with its checkpoint.
fn select_noise_scale(
    args: &DpArgs,
    task: TaskId,
    episodes: usize,
) -> Result<reset_policy::noise_scale::NoiseScaleSelection> {
    choose_noise_scale(
        &args.out,
        &args.encoder,
        task,
        &args.noise_scales,
        episodes,
        args.seed,
        None,
    )
}

/// Load the Diffusion-Policy-type run in `run` (a feature-reading one with `encoder`), try
/// `scales` on `episodes` validation ID starts of `task` each (at most `max_steps` steps;
/// `None`: the task's limit) with a progress bar, and store the best in its checkpoint. Shared
/// by `reset-il train dp` and the benchmark.
pub fn choose_noise_scale(
    run: &std::path::Path,
    encoder: &std::path::Path,
    task: TaskId,
    scales: &[f32],
    episodes: usize,
    seed: u64,
    max_steps: Option<u64>,
) -> Result<reset_policy::noise_scale::NoiseScaleSelection> {
    use reset_policy::noise_scale;
    let device = reset_encoders::burn::tensor::Device::flex();
    let runner =
        reset_policy::dp::DiffusionPolicyRunner::load_with_encoder(run, Some(encoder), &device)?;
    let name = run.file_name().unwrap_or_default().to_string_lossy();
    let pb = crate::progress_bar(
        (scales.len() * episodes) as u64,
        format!("noise scale of {name} ({})", task.name()),
    );
    let selection = noise_scale::select_noise_scale(
        runner,
        task,
        scales,
        episodes,
        seed,
        max_steps,
        |done, _| pb.set_position(done as u64),
    )
    .with_context(|| format!("validation rollouts of {}", run.display()))?;
    pb.finish_and_clear();
    noise_scale::store_noise_scale(run, &selection)?;
    Ok(selection)
}

/// `OUT/loss.png` from `OUT/metrics.jsonl`.
fn plot_loss(out: &std::path::Path) -> Result<()> {
    let records = reset_nn::train::read_jsonl(&out.join("metrics.jsonl"))?;
    let points: Vec<(f64, f64)> = records
        .iter()
        .filter_map(|r| Some((r["step"].as_f64()?, r["loss"].as_f64()?)))
        .collect();
    let curve = reset_nn::train::Curve {
        label: "training loss".into(),
        points,
    };
    let title = format!("{} — training loss", out.display());
    reset_nn::train::plot_curves(&out.join("loss.png"), &title, &[curve], true, (800, 480))?;
    Ok(())
}

/// The one-line summary printed without `--json`.
pub fn summary_line(report: &serde_json::Value) -> String {
    let num = |k: &str| report[k].as_f64().unwrap_or(f64::NAN);
    let held = match report["held_out_action_mse"].as_f64() {
        Some(v) => format!(", held-out action MSE {v:.4}"),
        None => String::new(),
    };
    let scale = match report["noise_scale"].as_f64() {
        Some(s) => format!(", sampling noise scale {s}"),
        None => String::new(),
    };
    format!(
        "{}: {} on {} episodes, final loss {:.4}, train action MSE {:.4}{held}{scale} ({:.0} s)",
        report["task"].as_str().unwrap_or("?"),
        report["method"].as_str().unwrap_or("dp"),
        num("episodes"),
        num("final_loss"),
        num("train_action_mse"),
        num("train_seconds"),
    )
}
