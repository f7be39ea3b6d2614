//! The methods of the benchmark by name, where their trained runs live, and how each is
//! built into a [`Policy`]: `reset`, `reset-naive`, `dp`, `dynamics-dp`, `flow-matching`.
//!
//! Run layout under `--runs DIR` (default `out/runs`), written by `reset-il bench` or by the
//! `train` commands with these `--out` paths:
//! ```text
//! DIR/reduction/            reduction policy (shared by all tasks)
//! DIR/TASK/score/           scene-score network (+ threshold Ĉ)
//! DIR/TASK/flow/            flow generator
//! DIR/TASK/flow-2/, flow-3/, …  more flow generators from other seeds, whose flows add turn
//!                           readings (the benchmark trains two for screwdriver_rack)
//! DIR/TASK/naive/           ReSET-Naive
//! DIR/TASK/dp/              Diffusion Policy on the task's ID demos (the base policy)
//! DIR/TASK/dynamics-dp/     Diffusion Policy on ID demos + MPPI recoveries
//! DIR/TASK/flow-matching/   flow-matching policy on ID demos
//! ```

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use reset_encoders::burn::tensor::Device;
use reset_policy::reset::{Grounding, ProposerPaths, ResetController, ResetNetworks};
use reset_policy::Policy;
use reset_policy::TaskName;

/// Every method name, in the order reports list them.
pub const METHODS: [&str; 5] = ["reset", "reset-naive", "dp", "dynamics-dp", "flow-matching"];

/// Check a method name, listing the valid ones when it is unknown.
pub fn check_method(name: &str) -> Result<&'static str> {
    METHODS
        .iter()
        .find(|m| **m == name)
        .copied()
        .with_context(|| format!("unknown method `{name}` (valid: {})", METHODS.join(", ")))
}

/// Where a benchmark's trained runs live.
#[derive(Debug, Clone)]
pub struct Layout {
    pub runs: PathBuf,
    pub encoder: PathBuf,
}

impl Layout {
    pub fn reduction(&self) -> PathBuf {
        self.runs.join("reduction")
    }
    /// The run directory of a per-task network (`score`, `flow`, `naive`) or policy.
    pub fn task_run(&self, task: &str, what: &str) -> PathBuf {
        self.runs.join(task).join(what)
    }

    /// The `k`-th flow generator of a task (`k` ≥ 2: `flow-k`, a turn member).
    pub fn flow_member(&self, task: &str, k: usize) -> PathBuf {
        self.task_run(task, &format!("flow-{k}"))
    }

    /// The task's turn members present: `flow-2`, `flow-3`, … up to the first missing one.
    pub fn flow_members(&self, task: &str) -> Vec<PathBuf> {
        (2..)
            .map(|k| self.flow_member(task, k))
            .take_while(|dir| dir.is_dir())
            .collect()
    }
}

/// How a method is put together for one evaluation.
#[derive(Debug, Clone, Copy)]
pub struct BuildOptions {
    /// Run the ReSET controllers without a base policy (measures the rearrangement alone).
    pub no_base: bool,
    /// Primitive positions of the ReSET proposer.
    pub grounding: Grounding,
    /// At most this many primitives (K).
    pub max_primitives: usize,
    /// Score every step after hand-over too (for rollout plots).
    pub score_every_step: bool,
    /// ReSET only: refine below Ĉ (see `ResetController::refine`).
    pub refine: bool,
    /// ReSET only: this Ĉ instead of the one stored with the score network (for sweeps).
    pub threshold: Option<f32>,
    /// ReSET only: scale the turns read from the flow by this (1: as read).
    pub turn_gain: f32,
}

impl Default for BuildOptions {
    fn default() -> Self {
        Self {
            no_base: false,
            // Measured on carrot_bowl (README): anchor rate 0.90 grounded in the flow, 0.05
            // from the reduction policy's positions; snapped onto what the image shows, the
            // full benchmark's screwdriver_rack networks anchor 22.5% of OOD starts instead of 4%
            // (the other tasks the same or better).
            grounding: Grounding::FlowSnap,
            max_primitives: 3,
            score_every_step: false,
            // The paper's loop (since 2026-12-24, thirty-fourth session): with the flow
            // generator's group moving as one at inference, refining no longer gained anything
            // on any task and cost serve (README, the networks).
            refine: false,
            threshold: None,
            turn_gain: 1.0,
        }
    }
}

/// A Diffusion-Policy-type runner (`dp`, `dynamics-dp`, `flow-matching`, the benchmark's
/// `sweep-N`) from its run.
pub fn diffusion_runner(
    layout: &Layout,
    task: &TaskName,
    method: &str,
    device: &Device,
) -> Result<Box<dyn Policy>> {
    let dir = layout.task_run(task.name(), method);
    // A policy that reads encoder features takes the encoder given (checked against the one it
    // was trained with); where that file does not exist, the one it was trained with.
    let encoder = Some(layout.encoder.as_path()).filter(|p| p.exists());
    let runner = reset_policy::dp::DiffusionPolicyRunner::load_with_encoder(&dir, encoder, device)
        .with_context(|| format!("loading the {method} policy of {}", task.name()))?;
    Ok(Box::new(runner))
}

/// The ReSET controller's networks of `task`.
pub fn reset_networks(
    layout: &Layout,
    task: &TaskName,
    naive: bool,
    grounding: Grounding,
    device: &Device,
) -> Result<ResetNetworks> {
    let (score, flow, naive_dir, reduction) = (
        layout.task_run(task.name(), "score"),
        layout.task_run(task.name(), "flow"),
        layout.task_run(task.name(), "naive"),
        layout.reduction(),
    );
    let members = layout.flow_members(task.name());
    let proposer = if naive {
        ProposerPaths::Naive {
            naive_dir: &naive_dir,
        }
    } else {
        ProposerPaths::Flow {
            flow_dir: &flow,
            member_dirs: &members,
            reduction_dir: &reduction,
            grounding,
        }
    };
    Ok(ResetNetworks::load(
        task,
        &layout.encoder,
        &score,
        proposer,
        device,
    )?)
}

/// Build method `name` for `task` from the runs in `layout`.
pub fn build(
    name: &str,
    task: &TaskName,
    layout: &Layout,
    opts: BuildOptions,
    device: &Device,
) -> Result<Box<dyn Policy>> {
    let name = check_method(name)?;
    if let Some(t) = opts.threshold {
        if !matches!(name, "reset" | "reset-naive") {
            bail!("--threshold {t}: only the ReSET controllers (reset, reset-naive) have a score threshold, not {name}");
        }
        if !t.is_finite() {
            bail!("--threshold {t}: not a finite score");
        }
    }
    if !(opts.turn_gain.is_finite() && opts.turn_gain > 0.0) {
        bail!(
            "--turn-gain {}: not a positive finite factor",
            opts.turn_gain
        );
    }
    if opts.turn_gain != 1.0 && name != "reset" {
        bail!(
            "--turn-gain {}: only ReSET reads turns from a flow, not {name}",
            opts.turn_gain
        );
    }
    if opts.turn_gain != 1.0 && opts.grounding == Grounding::Network {
        bail!(
            "--turn-gain {}: with --grounding network the turns are the reduction policy's, not read from the flow",
            opts.turn_gain
        );
    }
    match name {
        "reset" | "reset-naive" => {
            let mut nets =
                reset_networks(layout, task, name == "reset-naive", opts.grounding, device)?;
            if let Some(t) = opts.threshold {
                nets.threshold = t;
            }
            nets.turn_gain = opts.turn_gain;
            let base = if opts.no_base {
                None
            } else {
                Some(diffusion_runner(layout, task, "dp", device)?)
            };
            let mut c = ResetController::new(name, nets, base);
            c.max_primitives = opts.max_primitives;
            c.score_every_step = opts.score_every_step;
            c.refine = opts.refine;
            Ok(Box::new(c))
        }
        other => diffusion_runner(layout, task, other, device),
    }
}
