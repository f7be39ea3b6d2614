//! The Dynamics-DP baseline's data side (Wu et al. 2025; paper §5, "Baselines"): learn a
//! dynamics model from robot play, plan with MPPI the primitives that carry an
//! out-of-distribution start back into the demos' region, execute them with the robot, let
//! the expert finish, and keep the whole trajectory as an extra demo for the Diffusion Policy
//! (`reset-il train dp --extra DIR`). The paper collects as many of these as there are human
//! videos.
//!
//! **State-based.** The model and the planner read the object-state vector `sim.objects`
//! (kind and pose of every object, hidden/held flags; see `reset_datagen::dynamics_data`),
//! which a real lab would have to estimate. The original baseline plans with a visual
//! dynamics model; with the true state this variant is, if anything, advantaged.
//!
//! - [`train_dynamics`]: play transitions (with the workspace's eight symmetries as
//!   augmentation) → [`reset_models::dynamics::DynamicsNet`], checkpointed with its config
//!   and the feature normalisation; reports the held-out one-step error in cm.
//! - [`DynamicsModel`]: a trained model loaded from its run directory; batched one-step
//!   prediction on object states.
//! - [`Mppi`]: model-predictive path integral planning over sequences of 1–3 primitives: per
//!   step a categorical over the three classes and one Gaussian per class over the five
//!   parameters, refitted each iteration from the samples weighted by `exp(−(c − c_min)/λ)`.
//!   The cost is a soft nearest-neighbour distance (the negative log of a kernel density)
//!   of the predicted state to the ID demo starts ([`RegionGroup::cost`]: per object, the
//!   objects the demos keep in place weigh most), plus penalties for infeasible primitives
//!   (which the simulator would reject: they are rolled out as "nothing happens"), for each
//!   primitive used and for the length of its motion.
//! - [`generate_recoveries`]: for OOD starts from the training stream `"recovery"` (never
//!   the protocol's test seeds), plan from the true state in a receding-horizon loop (plan,
//!   execute the first primitive, observe, replan; at most three primitives), then hand over
//!   to the scripted expert. **Kept:** only episodes whose executed primitives reached an
//!   anchor state (the task's predicate, the same check a person collecting demos would make
//!   by looking) *and* in which the expert then succeeded; the report gives the plan's
//!   anchor-reach rate over every attempt, so the filtering is visible.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use reset_agents::{RunOptions, ScriptedAgent};
use reset_datagen::dynamics_data::{
    self as dd, acted_on, DemoRegion, ObjectState, RegionGroup, Transition, PAIR_FEATURES,
    PRIM_FEATURES, SLOT_FEATURES, TARGETS,
};
use reset_datagen::{demo_spec, DemoRecorder};
use reset_dataset::{LeRobotDataset, LeRobotWriter};
use reset_models::dynamics::{DynamicsConfig, DynamicsNet, HIDDEN_LOGIT, OUTPUTS};
use reset_nn::train::{
    adamw, load_weights, train_step, train_val_split, BatchSampler, Checkpointer, MetricsWriter,
    WarmupCosine,
};
use reset_nn::{DeviceSpec, Init};
use reset_sim::geometry::wrap_angle;
use reset_sim::primitive::{MotionStyle, PrimitiveExecutor};
use reset_sim::protocol::training_seed;
use reset_sim::rng::derive_seed;
use reset_sim::scene::WORKSPACE;
use reset_sim::{
    Embodiment, Episode, EpisodeSpec, Primitive, PrimitiveClass, Scene, SimRng, Start, TaskId,
};
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::error::{PolicyError, Result};

/// The training-seed stream of recovery starts (disjoint from the protocol's test seeds).
pub const RECOVERY_STREAM: &str = "recovery";

fn file_err(path: &Path, e: impl std::fmt::Display) -> PolicyError {
    PolicyError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

// ---------------------------------------------------------------------------------------
// Normalisation and batching
// ---------------------------------------------------------------------------------------

/// Feature normalisation computed on the training transitions, saved in the checkpoint's
/// state JSON so that planning sees inputs on the scale the network was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    pub slot_mean: Vec<f32>,
    pub slot_std: Vec<f32>,
    pub pair_mean: Vec<f32>,
    pub pair_std: Vec<f32>,
    pub prim_mean: Vec<f32>,
    pub prim_std: Vec<f32>,
    /// Scale of the Δx, Δy targets (RMS displacement of moved objects), metres.
    pub delta_scale: f32,
    /// Object kinds (by id) seen in play. Others (the rack, the serving zone: fixed objects
    /// play never contains) are held still and excluded from the messages, since the model
    /// has no idea what they do.
    pub known_kinds: Vec<bool>,
}

/// Standard deviations below this are treated as constant features.
const STD_FLOOR: f32 = 1e-3;

fn mean_std(rows: &[&[f32]], width: usize) -> (Vec<f32>, Vec<f32>) {
    let n = rows.len().max(1) as f64;
    let mut mean = vec![0.0f64; width];
    for r in rows {
        for (m, v) in mean.iter_mut().zip(r.iter()) {
            *m += *v as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0.0f64; width];
    for r in rows {
        for ((s, v), m) in var.iter_mut().zip(r.iter()).zip(&mean) {
            *s += (*v as f64 - m).powi(2);
        }
    }
    (
        mean.iter().map(|&m| m as f32).collect(),
        var.iter()
            .map(|&v| ((v / n).sqrt() as f32).max(STD_FLOOR))
            .collect(),
    )
}

impl Normalisation {
    fn fit(transitions: &[Transition], slots: usize) -> Self {
        let feats: Vec<dd::Features> = transitions
            .iter()
            .map(|t| dd::features(&t.before, t.class, t.params, slots))
            .collect();
        let mut slot_rows: Vec<&[f32]> = Vec::new();
        let mut pair_rows: Vec<&[f32]> = Vec::new();
        let mut prim_rows: Vec<&[f32]> = Vec::new();
        for f in &feats {
            for i in 0..f.slots {
                if f.mask[i] == 0.0 {
                    continue;
                }
                slot_rows.push(&f.slot[i * SLOT_FEATURES..(i + 1) * SLOT_FEATURES]);
                for j in 0..f.slots {
                    if j != i && f.mask[j] > 0.0 {
                        let k = (i * f.slots + j) * PAIR_FEATURES;
                        pair_rows.push(&f.pair[k..k + PAIR_FEATURES]);
                    }
                }
            }
            prim_rows.push(&f.prim);
        }
        let (slot_mean, slot_std) = mean_std(&slot_rows, SLOT_FEATURES);
        let (pair_mean, pair_std) = mean_std(&pair_rows, PAIR_FEATURES);
        let (prim_mean, prim_std) = mean_std(&prim_rows, PRIM_FEATURES);
        let (mut sq, mut n) = (0.0f64, 0usize);
        let mut known_kinds = vec![false; dd::KINDS];
        for t in transitions {
            for (b, a) in t.before.slots.iter().zip(&t.after.slots).take(slots) {
                if b[0] < 0.0 {
                    continue;
                }
                known_kinds[b[0] as usize] = true;
                let d2 = (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
                if d2 > 0.005f32.powi(2) {
                    sq += d2 as f64 / 2.0;
                    n += 1;
                }
            }
        }
        let delta_scale = if n > 0 {
            ((sq / n as f64).sqrt() as f32).max(0.01)
        } else {
            0.05
        };
        Self {
            slot_mean,
            slot_std,
            pair_mean,
            pair_std,
            prim_mean,
            prim_std,
            delta_scale,
            known_kinds,
        }
    }

    fn known(&self, state: &ObjectState, i: usize) -> bool {
        state.slots.get(i).is_some_and(|s| {
            s[0] >= 0.0 && self.known_kinds.get(s[0] as usize).copied() == Some(true)
        })
    }
}

/// Network inputs (and optionally targets) of a batch, flat, over `s` slots.
#[derive(Debug, Clone, Default)]
struct Encoded {
    s: usize,
    n: usize,
    slot: Vec<f32>,
    pair: Vec<f32>,
    prim: Vec<f32>,
    mask: Vec<f32>,
    target: Vec<f32>,
}

fn normalise_into(out: &mut Vec<f32>, values: &[f32], mean: &[f32], std: &[f32], on: bool) {
    out.extend(
        values
            .iter()
            .zip(mean.iter().zip(std))
            .map(|(v, (m, s))| if on { (v - m) / s } else { 0.0 }),
    );
}

impl Encoded {
    fn with_slots(s: usize) -> Self {
        Self {
            s,
            ..Self::default()
        }
    }

    /// Append one (state, primitive) pair, and its target when `after` is given.
    fn push(
        &mut self,
        norm: &Normalisation,
        state: &ObjectState,
        class: PrimitiveClass,
        params: [f32; 5],
        after: Option<&ObjectState>,
    ) {
        let s = self.s;
        let f = dd::features(state, class, params, s);
        // Slots past the state's length (never the case for `sim.objects`) stay empty.
        let mask: Vec<f32> = (0..s)
            .map(|i| {
                if i < f.slots && f.mask[i] > 0.0 && norm.known(state, i) {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        for (i, &m) in mask.iter().enumerate() {
            let on = m > 0.0;
            let row = if i < f.slots {
                &f.slot[i * SLOT_FEATURES..(i + 1) * SLOT_FEATURES]
            } else {
                &[0.0; SLOT_FEATURES][..]
            };
            normalise_into(&mut self.slot, row, &norm.slot_mean, &norm.slot_std, on);
        }
        for i in 0..s {
            for j in 0..s {
                let on = mask[i] > 0.0 && mask[j] > 0.0 && i != j;
                let row = if i < f.slots && j < f.slots {
                    let k = (i * f.slots + j) * PAIR_FEATURES;
                    &f.pair[k..k + PAIR_FEATURES]
                } else {
                    &[0.0; PAIR_FEATURES][..]
                };
                normalise_into(&mut self.pair, row, &norm.pair_mean, &norm.pair_std, on);
            }
        }
        normalise_into(
            &mut self.prim,
            &f.prim,
            &norm.prim_mean,
            &norm.prim_std,
            true,
        );
        if let Some(after) = after {
            let t = dd::targets(state, after, s);
            for i in 0..s {
                let row = t
                    .get(i * TARGETS..(i + 1) * TARGETS)
                    .unwrap_or(&[0.0; TARGETS]);
                self.target.extend([
                    row[0] / norm.delta_scale,
                    row[1] / norm.delta_scale,
                    row[2],
                    row[3],
                    row[4],
                ]);
            }
        }
        self.mask.extend(mask);
        self.n += 1;
    }

    /// The rows `idx` as tensors `(slots, pairs, prim, mask, target)` on `device`.
    fn tensors(
        &self,
        idx: &[usize],
        device: &Device,
    ) -> (
        Tensor<3>,
        Tensor<4>,
        Tensor<2>,
        Tensor<2>,
        Option<Tensor<3>>,
    ) {
        let (s, b) = (self.s, idx.len());
        let gather = |v: &[f32], w: usize| -> Vec<f32> {
            idx.iter()
                .flat_map(|&i| v[i * w..(i + 1) * w].iter().copied())
                .collect()
        };
        let slot = Tensor::<3>::from_data(
            TensorData::new(gather(&self.slot, s * SLOT_FEATURES), [b, s, SLOT_FEATURES]),
            device,
        );
        let pair = Tensor::<4>::from_data(
            TensorData::new(
                gather(&self.pair, s * s * PAIR_FEATURES),
                [b, s, s, PAIR_FEATURES],
            ),
            device,
        );
        let prim = Tensor::<2>::from_data(
            TensorData::new(gather(&self.prim, PRIM_FEATURES), [b, PRIM_FEATURES]),
            device,
        );
        let mask = Tensor::<2>::from_data(TensorData::new(gather(&self.mask, s), [b, s]), device);
        let target = (!self.target.is_empty()).then(|| {
            Tensor::<3>::from_data(
                TensorData::new(gather(&self.target, s * TARGETS), [b, s, OUTPUTS]),
                device,
            )
        });
        (slot, pair, prim, mask, target)
    }
}

// ---------------------------------------------------------------------------------------
// Training
// ---------------------------------------------------------------------------------------

/// How to train the dynamics model.
#[derive(Debug, Clone, Serialize)]
pub struct DynamicsSettings {
    /// Optimiser steps.
    pub steps: u64,
    /// Transitions per batch.
    pub batch: usize,
    /// Peak learning rate (warm-up, then cosine decay).
    pub lr: f64,
    pub seed: u64,
    /// Fraction of play episodes held out for the one-step error (of transitions when there
    /// is a single episode).
    pub val_fraction: f64,
    /// Train on the eight symmetric copies of every transition.
    pub augment: bool,
    /// The larger `paper` network instead of `cpu`.
    pub paper: bool,
    #[serde(skip)]
    pub device: DeviceSpec,
}

impl Default for DynamicsSettings {
    fn default() -> Self {
        Self {
            steps: 1500,
            batch: 128,
            lr: 1e-3,
            seed: 0,
            val_fraction: 0.2,
            augment: true,
            paper: false,
            device: DeviceSpec::Cpu,
        }
    }
}

/// What [`train_dynamics`] measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DynamicsReport {
    pub play: PathBuf,
    /// Play transitions (completed primitives).
    pub transitions: usize,
    pub train_transitions: usize,
    pub held_out_transitions: usize,
    /// Training samples after augmentation.
    pub train_samples: usize,
    pub steps: u64,
    pub final_loss: f64,
    /// Mean position error over every object of the held-out transitions, cm.
    pub one_step_err_cm: f64,
    /// Mean position error over the objects that moved more than 1 cm, cm.
    pub one_step_err_moved_cm: f64,
    /// The same for "nothing moves" (how much of the motion the model explains).
    pub no_change_err_moved_cm: f64,
    /// Median heading error of the moved objects, degrees.
    pub heading_err_moved_deg: f64,
    /// Accuracy of the hidden flag after the primitive, all objects.
    pub hidden_acc: f64,
    pub train_seconds: f64,
}

fn open_play(play_dir: &Path) -> Result<Vec<Transition>> {
    let ds = LeRobotDataset::open(play_dir).map_err(|e| file_err(play_dir, e))?;
    dd::play_transitions(&ds).map_err(|e| file_err(play_dir, e))
}

/// Train the dynamics model on the robot play at `play_dir`, writing checkpoints,
/// `metrics.jsonl` and `metrics.json` to `out_dir`. `progress(step, loss)` is called after
/// every step.
pub fn train_dynamics(
    play_dir: &Path,
    settings: &DynamicsSettings,
    out_dir: &Path,
    mut progress: impl FnMut(u64, f64),
) -> Result<DynamicsReport> {
    let t0 = Instant::now();
    if settings.steps == 0 || settings.batch == 0 {
        return Err(PolicyError::Config(
            "dynamics training needs at least one step and a batch of at least one".into(),
        ));
    }
    let transitions = open_play(play_dir)?;
    if transitions.len() < 2 {
        return Err(file_err(
            play_dir,
            format!(
                "{} completed primitive(s) in the play data; the dynamics model needs at least 2",
                transitions.len()
            ),
        ));
    }
    // Hold out whole play episodes (their scenes are then unseen), or transitions if the
    // play data has a single episode.
    let episodes = transitions.iter().map(|t| t.episode).max().unwrap_or(0) + 1;
    let (train, val): (Vec<usize>, Vec<usize>) = if episodes >= 2 {
        let (_, val_eps) = train_val_split(episodes, settings.val_fraction, settings.seed);
        (0..transitions.len()).partition(|&i| !val_eps.contains(&transitions[i].episode))
    } else {
        train_val_split(transitions.len(), settings.val_fraction, settings.seed)
    };
    let (train, val) = if val.is_empty() {
        // Nothing to hold out: evaluate on the training transitions (said by the counts).
        (train.clone(), train)
    } else {
        (train, val)
    };
    let slots = transitions
        .iter()
        .map(|t| t.before.used_slots())
        .max()
        .unwrap_or(1)
        .max(1);
    let train_t: Vec<Transition> = train
        .iter()
        .flat_map(|&i| {
            let t = &transitions[i];
            let copies = if settings.augment { dd::SYMMETRIES } else { 1 };
            (0..copies).map(move |g| dd::transform_transition(g, t))
        })
        .collect();
    let norm = Normalisation::fit(&train_t, slots);
    let mut data = Encoded::with_slots(slots);
    for t in &train_t {
        data.push(&norm, &t.before, t.class, t.params, Some(&t.after));
    }

    let device = settings
        .device
        .device()
        .map_err(|e| PolicyError::Config(e.to_string()))?;
    let train_dev = device.clone().autodiff();
    let config = if settings.paper {
        DynamicsConfig::paper(SLOT_FEATURES, PAIR_FEATURES, PRIM_FEATURES)
    } else {
        DynamicsConfig::cpu(SLOT_FEATURES, PAIR_FEATURES, PRIM_FEATURES)
    };
    let mut net = config.init(&mut Init::new(&train_dev, settings.seed));
    let mut optim = adamw(1e-4);
    let schedule = WarmupCosine::new(settings.lr, 100.min(settings.steps / 10), settings.steps);
    let sampler = BatchSampler::new(data.n, settings.batch, settings.seed);
    std::fs::create_dir_all(out_dir).map_err(|e| file_err(out_dir, e))?;
    let mut metrics =
        MetricsWriter::create(&out_dir.join("metrics.jsonl")).map_err(|e| file_err(out_dir, e))?;
    let mut final_loss = f64::NAN;
    for step in 0..settings.steps {
        let idx = sampler.batch(step);
        let (slot, pair, prim, mask, target) = data.tensors(&idx, &train_dev);
        let target = target.ok_or_else(|| PolicyError::Config("no targets".into()))?;
        let out = net.forward(slot, pair, prim, mask.clone());
        let (loss, reg, hid) = net.loss(out, target, mask);
        let (reg, hid): (f32, f32) = (reg.into_scalar(), hid.into_scalar());
        let (next, stats) = train_step(net, &mut optim, loss, schedule.lr(step), Some(1.0), step)
            .map_err(|e| PolicyError::NonFinite(e.to_string()))?;
        net = next;
        final_loss = stats.loss;
        metrics
            .write(&json!({"step": step, "loss": stats.loss, "regression": reg, "hidden": hid, "lr": stats.lr}))
            .map_err(|e| file_err(out_dir, e))?;
        progress(step, stats.loss);
    }
    let model = DynamicsModel {
        net: net.valid(),
        config: config.clone(),
        norm: norm.clone(),
        slots,
        device: device.clone(),
    };
    let val_t: Vec<&Transition> = val.iter().map(|&i| &transitions[i]).collect();
    let eval = evaluate(&model, &val_t)?;
    let report = DynamicsReport {
        play: play_dir.to_path_buf(),
        transitions: transitions.len(),
        train_transitions: train.len(),
        held_out_transitions: val_t.len(),
        train_samples: data.n,
        steps: settings.steps,
        final_loss,
        one_step_err_cm: eval.0,
        one_step_err_moved_cm: eval.1,
        no_change_err_moved_cm: eval.2,
        heading_err_moved_deg: eval.3,
        hidden_acc: eval.4,
        train_seconds: t0.elapsed().as_secs_f64(),
    };
    let config_json = serde_json::to_value(&config).map_err(|e| file_err(out_dir, e))?;
    let state = json!({
        "model": "dynamics",
        "normalisation": norm,
        "slots": slots,
        "settings": settings,
        "report": report,
    });
    Checkpointer::new(out_dir)
        .save(
            settings.steps,
            &model.net,
            &optim,
            None::<&DynamicsNet>,
            &config_json,
            &state,
        )
        .map_err(|e| file_err(out_dir, e))?;
    let text = serde_json::to_string_pretty(&report).map_err(|e| file_err(out_dir, e))?;
    reset_dataset::fsutil::atomic_bytes(&out_dir.join("metrics.json"), text.as_bytes())
        .map_err(|e| file_err(out_dir, e))?;
    Ok(report)
}

/// (mean error cm all, mean error cm moved, no-change error cm moved, median heading error
/// deg moved, hidden accuracy) of one-step predictions.
fn evaluate(model: &DynamicsModel, ts: &[&Transition]) -> Result<(f64, f64, f64, f64, f64)> {
    let (mut all, mut moved, mut still, mut heading) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut hidden_ok, mut hidden_n) = (0usize, 0usize);
    for chunk in ts.chunks(256) {
        let states: Vec<ObjectState> = chunk.iter().map(|t| t.before.clone()).collect();
        let prims: Vec<(PrimitiveClass, [f32; 5])> =
            chunk.iter().map(|t| (t.class, t.params)).collect();
        let pred = model.predict(&states, &prims)?;
        for (t, p) in chunk.iter().zip(&pred) {
            for i in 0..t.before.used_slots() {
                if !model.norm.known(&t.before, i) {
                    continue;
                }
                let (b, a, q) = (&t.before.slots[i], &t.after.slots[i], &p.slots[i]);
                let err = ((q[1] - a[1]).powi(2) + (q[2] - a[2]).powi(2)).sqrt() as f64 * 100.0;
                all.push(err);
                let disp = ((a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt() as f64 * 100.0;
                if disp > 1.0 {
                    moved.push(err);
                    still.push(disp);
                    heading.push(wrap_angle(q[3] - a[3]).abs().to_degrees() as f64);
                }
                hidden_n += 1;
                hidden_ok += usize::from((q[4] > 0.5) == (a[4] > 0.5));
            }
        }
    }
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    heading.sort_by(f64::total_cmp);
    let med = heading.get(heading.len() / 2).copied().unwrap_or(f64::NAN);
    Ok((
        mean(&all),
        mean(&moved),
        mean(&still),
        med,
        hidden_ok as f64 / hidden_n.max(1) as f64,
    ))
}

// ---------------------------------------------------------------------------------------
// The trained model
// ---------------------------------------------------------------------------------------

/// A trained dynamics model: network, feature normalisation, device.
pub struct DynamicsModel {
    net: DynamicsNet,
    pub config: DynamicsConfig,
    pub norm: Normalisation,
    /// Slots it was trained on (any number works; this is informational).
    pub slots: usize,
    device: Device,
}

impl DynamicsModel {
    /// Load the latest checkpoint of a `train_dynamics` run directory on the CPU.
    pub fn load(run_dir: &Path) -> Result<Self> {
        Self::load_on(run_dir, &Device::flex())
    }

    /// [`DynamicsModel::load`] on `device`.
    pub fn load_on(run_dir: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpointer::new(run_dir)
            .latest()
            .map_err(|e| file_err(run_dir, e))?
            .ok_or_else(|| {
                file_err(
                    run_dir,
                    "no dynamics checkpoint here (train it first: `reset-il train dynamics`)",
                )
            })?;
        let info = Checkpointer::read_state(&ckpt).map_err(|e| file_err(&ckpt, e))?;
        let state_path = ckpt.join("state.json");
        if info.state.get("model").and_then(|v| v.as_str()) != Some("dynamics") {
            return Err(file_err(&state_path, "not a dynamics-model checkpoint"));
        }
        let config: DynamicsConfig = serde_json::from_value(info.config.clone())
            .map_err(|e| file_err(&state_path, format!("not a dynamics config: {e}")))?;
        if (
            config.slot_features,
            config.pair_features,
            config.prim_features,
        ) != (SLOT_FEATURES, PAIR_FEATURES, PRIM_FEATURES)
        {
            return Err(file_err(
                &state_path,
                format!(
                    "trained on features {}/{}/{}, this build makes {SLOT_FEATURES}/{PAIR_FEATURES}/{PRIM_FEATURES} (retrain)",
                    config.slot_features, config.pair_features, config.prim_features
                ),
            ));
        }
        let norm: Normalisation = serde_json::from_value(info.state["normalisation"].clone())
            .map_err(|e| file_err(&state_path, format!("normalisation: {e}")))?;
        let slots = info.state["slots"].as_u64().unwrap_or(dd::KINDS as u64) as usize;
        let mut net = config.init(&mut Init::new(device, 0));
        load_weights(
            &ckpt.join("model.safetensors"),
            &mut net,
            Some(&info.config),
        )
        .map_err(|e| file_err(&ckpt, e))?;
        Ok(Self {
            net,
            config,
            norm,
            slots,
            device: device.clone(),
        })
    }

    /// One-step prediction for each (state, primitive) pair: the object states after the
    /// primitives (nothing held; hidden as a probability). Objects of kinds the model never
    /// saw stay where they are.
    pub fn predict(
        &self,
        states: &[ObjectState],
        prims: &[(PrimitiveClass, [f32; 5])],
    ) -> Result<Vec<ObjectState>> {
        if states.len() != prims.len() {
            return Err(PolicyError::Config(format!(
                "{} states but {} primitives",
                states.len(),
                prims.len()
            )));
        }
        if states.is_empty() {
            return Ok(Vec::new());
        }
        let s = states
            .iter()
            .map(ObjectState::used_slots)
            .max()
            .unwrap_or(1)
            .max(1);
        let mut enc = Encoded::with_slots(s);
        for (st, (c, p)) in states.iter().zip(prims) {
            enc.push(&self.norm, st, *c, *p, None);
        }
        let idx: Vec<usize> = (0..enc.n).collect();
        let (slot, pair, prim, mask, _) = enc.tensors(&idx, &self.device);
        let out = self.net.forward(slot, pair, prim, mask);
        let [b, _, _] = out.dims();
        let reg = out.clone().narrow(2, 0, 4);
        let hid = sigmoid(out.narrow(2, HIDDEN_LOGIT, 1));
        let v = Tensor::cat(vec![reg, hid], 2)
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| PolicyError::NonFinite(format!("dynamics output: {e:?}")))?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(PolicyError::NonFinite(
                "the dynamics model predicted a non-finite change (diverged weights?)".into(),
            ));
        }
        let mut next = Vec::with_capacity(b);
        for (k, st) in states.iter().enumerate() {
            let mut pred = vec![0.0; s * TARGETS];
            for i in 0..s {
                let o = &v[(k * s + i) * OUTPUTS..(k * s + i + 1) * OUTPUTS];
                let row = &mut pred[i * TARGETS..(i + 1) * TARGETS];
                if enc.mask[k * s + i] > 0.0 {
                    row.copy_from_slice(&[
                        o[0] * self.norm.delta_scale,
                        o[1] * self.norm.delta_scale,
                        o[2],
                        o[3],
                        o[4],
                    ]);
                } else {
                    // Unknown or empty: unchanged.
                    let h = st.slots.get(i).map_or(0.0, |x| x[4]);
                    row.copy_from_slice(&[0.0, 0.0, 0.0, 1.0, h]);
                }
            }
            next.push(dd::apply_prediction(st, &pred, s));
        }
        Ok(next)
    }
}

// ---------------------------------------------------------------------------------------
// MPPI
// ---------------------------------------------------------------------------------------

/// Settings of the MPPI planner.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MppiSettings {
    /// Sampled sequences per iteration.
    pub samples: usize,
    /// Refits of the sampling distribution.
    pub iterations: usize,
    /// Longest plan (primitives); plans of every length up to this are tried.
    pub max_horizon: usize,
    /// λ is the gap between the best cost and this quantile of the costs, so that about
    /// this fraction of the samples carries the weight whatever the cost scale.
    pub elite_quantile: f32,
    /// Fraction of every iteration drawn from the broad prior (keeps exploring).
    pub prior_fraction: f32,
    /// Cost added for a primitive the simulator would reject (rolled out as a no-op).
    pub infeasible_penalty: f32,
    /// Cost added per primitive (shorter plans first) …
    pub step_penalty: f32,
    /// … and per metre of commanded motion (no detours).
    pub motion_penalty: f32,
}

impl Default for MppiSettings {
    fn default() -> Self {
        Self {
            samples: 256,
            iterations: 8,
            max_horizon: 3,
            elite_quantile: 0.1,
            prior_fraction: 0.25,
            infeasible_penalty: 5.0,
            step_penalty: 0.5,
            motion_penalty: 1.0,
        }
    }
}

/// A planned primitive sequence and what the model expects of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plan {
    pub primitives: Vec<Primitive>,
    /// Total cost (region distance + penalties).
    pub cost: f32,
    /// The region distance of the predicted final state.
    pub region_cost: f32,
    pub predicted: ObjectState,
}

#[derive(Debug, Clone, Copy)]
struct Gauss {
    mean: [f32; 5],
    std: [f32; 5],
}

/// Per plan step: class probabilities and one Gaussian per class.
#[derive(Debug, Clone)]
struct StepDist {
    class_p: [f32; 3],
    gauss: [Option<Gauss>; 3],
}

type Step = (PrimitiveClass, [f32; 5]);

/// Bounds of the sampling spreads: positions (m) and angles (rad).
const POS_STD: (f32, f32) = (0.004, 0.08);
const ANGLE_STD: (f32, f32) = (0.03, 1.0);

fn clamp_point(x: f32, y: f32) -> (f32, f32) {
    WORKSPACE.inset(0.005).clamp(x, y)
}

/// The broad prior: act on a random visible movable object of the (predicted) state.
fn prior_step(state: &ObjectState, norm: &Normalisation, rng: &mut SimRng) -> Option<Step> {
    let movable: Vec<usize> = (0..state.used_slots())
        .filter(|&i| {
            norm.known(state, i)
                && state.slots[i][4] < 0.5
                && state.kind(i).is_some_and(|k| !k.spec().fixed)
        })
        .collect();
    let &i = movable.get(rng.below(movable.len().max(1)))?;
    let s = state.slots[i];
    let kind = state.kind(i)?;
    let (hx, hy) = kind.spec().shape.half_extents();
    let (lx, ly) = (rng.sym(0.6 * hx), rng.sym(0.6 * hy));
    let (c, sn) = (s[3].cos(), s[3].sin());
    let (px, py) = clamp_point(s[1] + c * lx - sn * ly, s[2] + sn * lx + c * ly);
    let class = *rng.pick(&PrimitiveClass::ALL);
    let params = match class {
        PrimitiveClass::PickPlace => {
            let a = WORKSPACE.inset(0.04);
            [
                px,
                py,
                rng.range(a.x_min, a.x_max),
                rng.range(a.y_min, a.y_max),
                wrap_angle(s[3] + rng.sym(std::f32::consts::PI)),
            ]
        }
        PrimitiveClass::PushPull => {
            let len = rng.range(0.03, 0.3);
            let dir = rng.sym(std::f32::consts::PI);
            let (ex, ey) = clamp_point(px + len * dir.cos(), py + len * dir.sin());
            [px, py, ex, ey, 0.0]
        }
        PrimitiveClass::Rotate => {
            let mag = rng.range(0.2, std::f32::consts::PI);
            [px, py, px, py, if rng.chance(0.5) { mag } else { -mag }]
        }
    };
    Some((class, params))
}

fn gauss_step(dist: &StepDist, rng: &mut SimRng) -> Option<Step> {
    let u = rng.uniform();
    let mut acc = 0.0;
    let mut ci = 2;
    for (k, p) in dist.class_p.iter().enumerate() {
        acc += p;
        if u < acc {
            ci = k;
            break;
        }
    }
    let class = PrimitiveClass::ALL[ci];
    let g = dist.gauss[ci]?;
    let p: [f32; 5] = std::array::from_fn(|k| g.mean[k] + g.std[k] * rng.normal());
    let (sx, sy) = clamp_point(p[0], p[1]);
    let (ex, ey) = clamp_point(p[2], p[3]);
    Some(match class {
        PrimitiveClass::PickPlace => (class, [sx, sy, ex, ey, wrap_angle(p[4])]),
        PrimitiveClass::PushPull => (class, [sx, sy, ex, ey, 0.0]),
        PrimitiveClass::Rotate => (
            class,
            [
                sx,
                sy,
                sx,
                sy,
                p[4].clamp(-std::f32::consts::PI, std::f32::consts::PI),
            ],
        ),
    })
}

/// Whether the simulator would accept `step` on a predicted state (the first step is checked
/// on the true scene instead): points inside the workspace, a long enough motion, and for
/// pick-place / rotate a graspable / pressable movable object on top at the start point.
fn approx_feasible(state: &ObjectState, (class, p): Step) -> bool {
    let inside = |x: f32, y: f32| WORKSPACE.contains(x, y);
    if !inside(p[0], p[1]) || !inside(p[2], p[3]) {
        return false;
    }
    let target = acted_on(state, class, p[0], p[1], state.used_slots()).and_then(|i| state.kind(i));
    match class {
        PrimitiveClass::PickPlace => target.is_some_and(|k| k.spec().graspable),
        PrimitiveClass::PushPull => (p[2] - p[0]).hypot(p[3] - p[1]) >= 0.01,
        PrimitiveClass::Rotate => {
            p[4].abs() >= 2f32.to_radians()
                && target.is_some_and(|k| k.spec().pressable && !k.spec().fixed)
        }
    }
}

fn motion_length((class, p): Step) -> f32 {
    match class {
        PrimitiveClass::Rotate => 0.02 * p[4].abs(),
        _ => (p[2] - p[0]).hypot(p[3] - p[1]),
    }
}

/// Refit a step's distribution from the weighted samples.
fn refit(steps: &[Step], w: &[f32], old: &StepDist) -> StepDist {
    let total: f32 = w.iter().sum::<f32>().max(1e-12);
    let mut out = old.clone();
    for (ci, class) in PrimitiveClass::ALL.iter().enumerate() {
        let members: Vec<(usize, f32)> = steps
            .iter()
            .zip(w)
            .enumerate()
            .filter(|(_, (s, _))| s.0 == *class)
            .map(|(k, (_, &wk))| (k, wk))
            .collect();
        let wc: f32 = members.iter().map(|m| m.1).sum();
        // Keep a floor of probability on every class so the search never locks in early.
        out.class_p[ci] = 0.85 * wc / total + 0.05;
        if wc < 1e-9 {
            continue;
        }
        let mut mean = [0.0f32; 5];
        let mut std = [0.0f32; 5];
        for d in 0..4 {
            mean[d] = members
                .iter()
                .map(|&(k, wk)| wk * steps[k].1[d])
                .sum::<f32>()
                / wc;
            let var = members
                .iter()
                .map(|&(k, wk)| wk * (steps[k].1[d] - mean[d]).powi(2))
                .sum::<f32>()
                / wc;
            std[d] = var.sqrt().clamp(POS_STD.0, POS_STD.1);
        }
        // Pick-place's heading is an absolute angle: circular mean; a turn is linear.
        let angles: Vec<(f32, f32)> = members.iter().map(|&(k, wk)| (steps[k].1[4], wk)).collect();
        if *class == PrimitiveClass::PickPlace {
            let (c, s) = angles.iter().fold((0.0, 0.0), |(c, s), &(a, wk)| {
                (c + wk * a.cos(), s + wk * a.sin())
            });
            mean[4] = s.atan2(c);
            let var = angles
                .iter()
                .map(|&(a, wk)| wk * wrap_angle(a - mean[4]).powi(2))
                .sum::<f32>()
                / wc;
            std[4] = var.sqrt().clamp(ANGLE_STD.0, ANGLE_STD.1);
        } else {
            mean[4] = angles.iter().map(|&(a, wk)| wk * a).sum::<f32>() / wc;
            let var = angles
                .iter()
                .map(|&(a, wk)| wk * (a - mean[4]).powi(2))
                .sum::<f32>()
                / wc;
            std[4] = var.sqrt().clamp(ANGLE_STD.0, ANGLE_STD.1);
        }
        out.gauss[ci] = Some(Gauss { mean, std });
    }
    let sum: f32 = out.class_p.iter().sum();
    out.class_p.iter_mut().for_each(|p| *p /= sum);
    out
}

/// The MPPI planner: a dynamics model and settings; the target region is given per plan.
pub struct Mppi<'a> {
    pub model: &'a DynamicsModel,
    pub settings: MppiSettings,
}

impl Mppi<'_> {
    /// Plan from the true `scene` (its object state is the start; its first primitive is
    /// checked for feasibility exactly). Plans of 1..=`max_horizon` primitives are searched
    /// and the cheapest kept (a longer one only when the shorter did not reach the region).
    /// Same `rng` state ⇒ same plan.
    pub fn plan(
        &self,
        scene: &Scene,
        region: &RegionGroup,
        max_horizon: usize,
        rng: &mut SimRng,
    ) -> Result<Plan> {
        let start = ObjectState::of_scene(scene);
        let mut best: Option<Plan> = None;
        for h in 1..=max_horizon.max(1) {
            let p = self.plan_horizon(scene, region, &start, h, rng)?;
            let done = p.region_cost <= region.threshold;
            if best.as_ref().is_none_or(|b| p.cost < b.cost) {
                best = Some(p);
            }
            if done {
                break;
            }
        }
        best.ok_or_else(|| PolicyError::Config("MPPI found no plan".into()))
    }

    /// Roll out `seqs` from `start`: (total costs, region costs, final states).
    fn rollout(
        &self,
        scene: &Scene,
        region: &RegionGroup,
        start: &ObjectState,
        seqs: &[Vec<Step>],
    ) -> Result<(Vec<f32>, Vec<f32>, Vec<ObjectState>)> {
        let s = &self.settings;
        let style = MotionStyle::robot();
        let n = seqs.len();
        let h = seqs.first().map_or(0, Vec::len);
        let mut states = vec![start.clone(); n];
        let mut penalty = vec![0.0f32; n];
        for t in 0..h {
            let mut idx = Vec::new();
            let mut batch_states = Vec::new();
            let mut batch_steps = Vec::new();
            for (k, seq) in seqs.iter().enumerate() {
                let step = seq[t];
                let ok = if t == 0 {
                    PrimitiveExecutor::new(scene, Primitive::from_params(step.0, step.1), &style)
                        .is_ok()
                } else {
                    approx_feasible(&states[k], step)
                };
                penalty[k] += s.step_penalty + s.motion_penalty * motion_length(step);
                if ok {
                    idx.push(k);
                    batch_states.push(states[k].clone());
                    batch_steps.push(step);
                } else {
                    // The simulator rejects it without moving: nothing changes.
                    penalty[k] += s.infeasible_penalty;
                }
            }
            for (k, next) in idx
                .into_iter()
                .zip(self.model.predict(&batch_states, &batch_steps)?)
            {
                states[k] = next;
            }
        }
        let region: Vec<f32> = states.iter().map(|st| region.cost(st)).collect();
        let total = region.iter().zip(&penalty).map(|(r, p)| r + p).collect();
        Ok((total, region, states))
    }

    fn plan_horizon(
        &self,
        scene: &Scene,
        region: &RegionGroup,
        start: &ObjectState,
        h: usize,
        rng: &mut SimRng,
    ) -> Result<Plan> {
        let s = &self.settings;
        let k_total = s.samples.max(2);
        let mut dists: Vec<StepDist> = vec![
            StepDist {
                class_p: [1.0 / 3.0; 3],
                gauss: [None; 3],
            };
            h
        ];
        let mut elite: Option<(Vec<Step>, f32, f32, ObjectState)> = None;
        for it in 0..s.iterations.max(1) {
            // Sample sequences step by step: the prior acts on objects where the start state
            // has them (later steps: where the first steps left them, approximately — the
            // start state's positions, refined by the fitted Gaussians).
            let mut seqs: Vec<Vec<Step>> = Vec::with_capacity(k_total);
            if let Some((e, ..)) = &elite {
                seqs.push(e.clone());
            }
            let n_prior = if it == 0 {
                k_total
            } else {
                ((k_total as f32) * s.prior_fraction).round() as usize
            };
            while seqs.len() < k_total {
                let use_prior = seqs.len() < n_prior + usize::from(elite.is_some());
                let mut seq = Vec::with_capacity(h);
                for d in &dists {
                    let step = if use_prior { None } else { gauss_step(d, rng) }
                        .or_else(|| prior_step(start, &self.model.norm, rng));
                    match step {
                        Some(st) => seq.push(st),
                        None => break,
                    }
                }
                if seq.len() < h {
                    // No movable object at all: nothing to plan.
                    return Ok(Plan {
                        primitives: Vec::new(),
                        cost: region.cost(start),
                        region_cost: region.cost(start),
                        predicted: start.clone(),
                    });
                }
                seqs.push(seq);
            }
            let (cost, region_costs, states) = self.rollout(scene, region, start, &seqs)?;
            let (kmin, cmin) =
                cost.iter().enumerate().fold(
                    (0, f32::INFINITY),
                    |a, (k, &c)| if c < a.1 { (k, c) } else { a },
                );
            if elite.as_ref().is_none_or(|e| cmin < e.1) {
                elite = Some((
                    seqs[kmin].clone(),
                    cmin,
                    region_costs[kmin],
                    states[kmin].clone(),
                ));
            }
            let mut sorted = cost.clone();
            sorted.sort_by(f32::total_cmp);
            let q =
                sorted[((sorted.len() as f32 * s.elite_quantile) as usize).min(sorted.len() - 1)];
            let lambda = (q - cmin).max(1e-3);
            let w: Vec<f32> = cost.iter().map(|c| (-(c - cmin) / lambda).exp()).collect();
            for (t, d) in dists.iter_mut().enumerate() {
                let steps: Vec<Step> = seqs.iter().map(|q| q[t]).collect();
                *d = refit(&steps, &w, d);
            }
        }
        let (seq, cost, region_cost, predicted) =
            elite.ok_or_else(|| PolicyError::Config("MPPI ran no iteration".into()))?;
        Ok(Plan {
            primitives: seq
                .iter()
                .map(|&(c, p)| Primitive::from_params(c, p))
                .collect(),
            cost,
            region_cost,
            predicted,
        })
    }
}

/// What chooses the recovery primitives, one at a time from the true scene (receding
/// horizon): MPPI over the dynamics model ([`Mppi`]), or any other planner.
pub trait RecoveryPlanner {
    /// The next primitive to execute from `scene` toward `region` with at most `remaining`
    /// primitives left, and the region cost the planner expects at the end of its plan;
    /// `None` to stop.
    fn next_primitive(
        &mut self,
        scene: &Scene,
        region: &RegionGroup,
        remaining: usize,
        rng: &mut SimRng,
    ) -> Result<Option<(Primitive, f32)>>;
}

impl RecoveryPlanner for Mppi<'_> {
    fn next_primitive(
        &mut self,
        scene: &Scene,
        region: &RegionGroup,
        remaining: usize,
        rng: &mut SimRng,
    ) -> Result<Option<(Primitive, f32)>> {
        let now = region.cost(&ObjectState::of_scene(scene));
        let plan = self.plan(scene, region, remaining.min(self.settings.max_horizon), rng)?;
        // Executing only makes sense if the model expects a real improvement (every
        // primitive risks disturbing the scene). A plan may open with a step the simulator
        // rejects (rolled out as a no-op, only penalised): the next one was planned on the
        // same state, so it is the one to execute.
        if plan.region_cost >= 0.95 * now {
            return Ok(None);
        }
        let style = MotionStyle::robot();
        Ok(plan
            .primitives
            .iter()
            .find(|&&p| PrimitiveExecutor::new(scene, p, &style).is_ok())
            .map(|&p| (p, plan.region_cost)))
    }
}

// ---------------------------------------------------------------------------------------
// Recoveries
// ---------------------------------------------------------------------------------------

/// How many recoveries to make, and how.
#[derive(Debug, Clone, Serialize)]
pub struct RecoverySettings {
    /// Recovery demos wanted (the paper: as many as human videos).
    pub n: usize,
    /// OOD starts tried at most (default 3n): a start whose plan fails is not retried.
    pub max_attempts: Option<usize>,
    /// Primitives executed at most per start (receding horizon: replanned after each).
    pub max_primitives: usize,
    pub mppi: MppiSettings,
    /// Base of the training seeds (stream [`RECOVERY_STREAM`]).
    pub seed: u64,
    /// Replace an existing dataset at the output directory.
    pub overwrite: bool,
}

impl Default for RecoverySettings {
    fn default() -> Self {
        Self {
            n: 20,
            max_attempts: None,
            max_primitives: 3,
            mppi: MppiSettings::default(),
            seed: 0,
            overwrite: false,
        }
    }
}

/// One OOD start and what became of it.
#[derive(Debug, Clone, Serialize)]
pub struct RecoveryAttempt {
    pub seed: u64,
    pub variant: String,
    pub instruction: String,
    /// Region cost of the start, and after the executed primitives.
    pub start_cost: f32,
    pub end_cost: f32,
    /// The model's expectation for each executed primitive's plan (region cost).
    pub predicted_costs: Vec<f32>,
    pub primitives: Vec<Primitive>,
    /// The executed primitives reached an anchor state (the task's predicate).
    pub anchor: bool,
    /// The planner believed it had reached the region (`end_cost ≤ threshold`).
    pub model_reached: bool,
    /// The expert then solved the task (only tried from an anchor state).
    pub expert_success: bool,
    pub kept: bool,
    pub frames: usize,
    pub plan_seconds: f64,
}

/// What [`generate_recoveries`] did for one task.
#[derive(Debug, Clone, Serialize)]
pub struct RecoveryReport {
    pub task: TaskId,
    pub path: PathBuf,
    pub requested: usize,
    pub attempts: usize,
    /// Fraction of attempts whose executed MPPI plan reached an anchor state.
    pub anchor_rate: f64,
    /// Fraction of attempts where the planner believed it had reached the demos' region.
    pub model_reached_rate: f64,
    /// Of the attempts that reached an anchor, the fraction the expert then solved.
    pub expert_success_rate: f64,
    /// Recovery demos written (0: no dataset was written).
    pub kept: usize,
    pub frames: usize,
    pub mean_primitives: f64,
    /// Seconds spent planning (MPPI), of `seconds` in all (simulation, rendering, writing).
    pub plan_seconds: f64,
    pub seconds: f64,
    pub attempts_detail: Vec<RecoveryAttempt>,
}

fn execute_recorded(ep: &mut Episode, p: Primitive, rec: &mut DemoRecorder) -> Result<bool> {
    let mut ex = match PrimitiveExecutor::new(&ep.scene, p, &MotionStyle::robot()) {
        Ok(ex) => ex,
        Err(_) => return Ok(false),
    };
    while let Some(a) = ex.next_action(&ep.scene) {
        rec.observe(&ep.scene, &a);
        ep.scene.step(&a)?;
    }
    Ok(true)
}

/// Make recovery demos for `task` (see the module docs) and write them as a LeRobot dataset
/// at `out_dir` (atomically; e.g. `DATA/TASK/recoveries`) with the features of `demos_id`,
/// plus `meta/recoveries.json` (the report). `progress(attempts, kept)` after every attempt.
/// When no attempt is kept, no dataset is written and the report says so (`kept == 0`).
pub fn generate_recoveries(
    task: TaskId,
    model: &DynamicsModel,
    region: &DemoRegion,
    settings: &RecoverySettings,
    out_dir: &Path,
    progress: impl FnMut(usize, usize),
) -> Result<RecoveryReport> {
    let mut mppi = Mppi {
        model,
        settings: settings.mppi.clone(),
    };
    generate_recoveries_with(task, &mut mppi, region, settings, out_dir, progress)
}

/// [`generate_recoveries`] with any [`RecoveryPlanner`] (`settings.mppi` is then unused).
pub fn generate_recoveries_with(
    task: TaskId,
    planner: &mut dyn RecoveryPlanner,
    region: &DemoRegion,
    settings: &RecoverySettings,
    out_dir: &Path,
    mut progress: impl FnMut(usize, usize),
) -> Result<RecoveryReport> {
    let t0 = Instant::now();
    if settings.n == 0 {
        return Err(PolicyError::Config("asked for 0 recoveries".into()));
    }
    // An existing dataset is only replaced once the new one is complete.
    let replacing = out_dir.exists();
    if replacing && !settings.overwrite {
        return Err(file_err(
            out_dir,
            "already exists (delete it, or overwrite it with --force)",
        ));
    }
    let target = if replacing {
        let mut name = out_dir.file_name().unwrap_or_default().to_os_string();
        name.push(".replacing");
        out_dir.with_file_name(name)
    } else {
        out_dir.to_path_buf()
    };
    if target.exists() {
        std::fs::remove_dir_all(&target).map_err(|e| file_err(&target, e))?;
    }
    if let Some(parent) = out_dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| file_err(parent, e))?;
    }
    let mut writer =
        LeRobotWriter::create(&target, demo_spec()).map_err(|e| file_err(out_dir, e))?;
    let variants = task.task().variants();
    let max_attempts = settings.max_attempts.unwrap_or(3 * settings.n).max(1);
    let mut attempts = Vec::new();
    let (mut kept, mut frames, mut plan_seconds) = (0usize, 0usize, 0.0f64);
    for i in 0..max_attempts {
        if kept >= settings.n {
            break;
        }
        let spec = EpisodeSpec {
            task,
            start: Start::Ood(variants[i % variants.len()].to_string()),
            seed: training_seed(settings.seed, RECOVERY_STREAM, task, i as u64),
        };
        let mut ep = Episode::build(&spec, Embodiment::Robot)?;
        let group = region
            .group(ep.instruction_text())
            .map_err(|e| file_err(&region.dataset, e))?;
        let mut rng = SimRng::new(derive_seed(spec.seed, "mppi", 0));
        let mut rec = DemoRecorder::new();
        let start_cost = group.cost(&ObjectState::of_scene(&ep.scene));
        let (mut executed, mut predicted_costs) = (Vec::new(), Vec::new());
        let mut this_plan = 0.0;
        for done in 0..settings.max_primitives {
            if group.cost(&ObjectState::of_scene(&ep.scene)) <= group.threshold {
                break;
            }
            let remaining = settings.max_primitives - done;
            let tp = Instant::now();
            let next = planner.next_primitive(&ep.scene, group, remaining, &mut rng)?;
            this_plan += tp.elapsed().as_secs_f64();
            let Some((p, expected)) = next else {
                break;
            };
            predicted_costs.push(expected);
            if !execute_recorded(&mut ep, p, &mut rec)? {
                break;
            }
            executed.push(p);
        }
        plan_seconds += this_plan;
        let end_cost = group.cost(&ObjectState::of_scene(&ep.scene));
        let anchor = ep.in_distribution() && ep.scene.held().is_none();
        let mut expert_success = false;
        if anchor {
            let res = rec.run_agent(
                &mut ep,
                &mut ScriptedAgent::expert(),
                RunOptions {
                    stop_on_success: true,
                    max_steps: None,
                },
            )?;
            expert_success = res.success;
        }
        let keep = anchor && expert_success;
        let n_frames = rec.frames() + 1;
        if keep {
            writer
                .add_episode(&rec.finish(&ep))
                .map_err(|e| file_err(out_dir, e))?;
            kept += 1;
            frames += n_frames;
        }
        attempts.push(RecoveryAttempt {
            seed: spec.seed,
            variant: spec.start.label().to_string(),
            instruction: ep.instruction_text().to_string(),
            start_cost,
            end_cost,
            predicted_costs,
            primitives: executed,
            anchor,
            model_reached: end_cost <= group.threshold,
            expert_success,
            kept: keep,
            frames: if keep { n_frames } else { 0 },
            plan_seconds: this_plan,
        });
        progress(attempts.len(), kept);
    }
    let n_att = attempts.len().max(1) as f64;
    let anchors = attempts.iter().filter(|a| a.anchor).count();
    let report = RecoveryReport {
        task,
        path: out_dir.to_path_buf(),
        requested: settings.n,
        attempts: attempts.len(),
        anchor_rate: anchors as f64 / n_att,
        model_reached_rate: attempts.iter().filter(|a| a.model_reached).count() as f64 / n_att,
        expert_success_rate: attempts.iter().filter(|a| a.expert_success).count() as f64
            / anchors.max(1) as f64,
        kept,
        frames,
        mean_primitives: attempts.iter().map(|a| a.primitives.len()).sum::<usize>() as f64 / n_att,
        plan_seconds,
        seconds: 0.0,
        attempts_detail: attempts,
    };
    if kept == 0 {
        // Nothing to write: `finish` refuses an empty dataset and removes its temporary
        // directory; the report still says how the plans fared.
        let _ = writer.finish();
        return Ok(RecoveryReport {
            seconds: t0.elapsed().as_secs_f64(),
            ..report
        });
    }
    writer.finish().map_err(|e| file_err(out_dir, e))?;
    if replacing {
        std::fs::remove_dir_all(out_dir).map_err(|e| file_err(out_dir, e))?;
        std::fs::rename(&target, out_dir).map_err(|e| file_err(out_dir, e))?;
    }
    let report = RecoveryReport {
        seconds: t0.elapsed().as_secs_f64(),
        ..report
    };
    let text = serde_json::to_string_pretty(&report).map_err(|e| file_err(out_dir, e))?;
    reset_dataset::fsutil::atomic_bytes(&out_dir.join("meta/recoveries.json"), text.as_bytes())
        .map_err(|e| file_err(out_dir, e))?;
    Ok(report)
}

/// The default place of a task's recovery demos: `DATA/TASK/recoveries`.
pub fn recoveries_dir(data: &Path, task: TaskId) -> PathBuf {
    data.join(task.name()).join("recoveries")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn transitions() -> Vec<Transition> {
        // Synthetic play: push the carrot of a carrot-bowl scene by a random offset.
        let mut out = Vec::new();
        for seed in 0..24u64 {
            let ep = Episode::build(
                &EpisodeSpec {
                    task: TaskId::CarrotBowl,
                    start: Start::Id,
                    seed,
                },
                Embodiment::Robot,
            )
            .unwrap();
            let before = ObjectState::of_scene(&ep.scene);
            let c = before.slots[1];
            let d = 0.02 + 0.004 * (seed % 5) as f32;
            let mut after = before.clone();
            after.slots[1][1] += d;
            out.push(Transition {
                episode: seed as usize % 3,
                frames: 0..1,
                before,
                class: PrimitiveClass::PushPull,
                params: [c[1] - 0.03, c[2], c[1] - 0.03 + d + 0.02, c[2], 0.0],
                after,
            });
        }
        out
    }

    #[test]
    fn normalisation_marks_known_kinds_and_scales_deltas() {
        let t = transitions();
        let n = Normalisation::fit(&t, 2);
        assert!(n.known_kinds[0] && n.known_kinds[1] && !n.known_kinds[7]);
        assert!(
            n.delta_scale > 0.01 && n.delta_scale < 0.05,
            "{}",
            n.delta_scale
        );
        assert_eq!(n.slot_mean.len(), SLOT_FEATURES);
        let mut e = Encoded::with_slots(3);
        e.push(&n, &t[0].before, t[0].class, t[0].params, Some(&t[0].after));
        assert_eq!(e.slot.len(), 3 * SLOT_FEATURES);
        assert_eq!(e.pair.len(), 9 * PAIR_FEATURES);
        assert_eq!(e.target.len(), 3 * TARGETS);
        assert_eq!(e.mask, vec![1.0, 1.0, 0.0]);
        assert!(e.slot[2 * SLOT_FEATURES..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn refit_concentrates_on_the_weighted_samples() {
        let steps: Vec<Step> = (0..10)
            .map(|k| {
                (
                    if k < 5 {
                        PrimitiveClass::PushPull
                    } else {
                        PrimitiveClass::Rotate
                    },
                    [k as f32 * 0.01, 0.0, 0.1, 0.1, 0.3],
                )
            })
            .collect();
        let w: Vec<f32> = (0..10).map(|k| if k == 2 { 1.0 } else { 1e-6 }).collect();
        let d = refit(
            &steps,
            &w,
            &StepDist {
                class_p: [1.0 / 3.0; 3],
                gauss: [None; 3],
            },
        );
        assert!(
            d.class_p[PrimitiveClass::PushPull.index()] > 0.8,
            "{:?}",
            d.class_p
        );
        let g = d.gauss[PrimitiveClass::PushPull.index()].unwrap();
        assert!((g.mean[0] - 0.02).abs() < 1e-3);
        assert!(g.std[0] >= POS_STD.0 && g.std[0] <= POS_STD.1);
        assert!((d.class_p.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn approximate_feasibility_follows_the_simulator_on_the_start_state() {
        let ep = Episode::build(
            &EpisodeSpec {
                task: TaskId::RevealBlock,
                start: Start::Ood("both".into()),
                seed: 4,
            },
            Embodiment::Robot,
        )
        .unwrap();
        let s = ObjectState::of_scene(&ep.scene);
        let mut rng = SimRng::new(1);
        let norm = Normalisation::fit(&transitions(), 2);
        let (mut agree, mut n) = (0, 0);
        for _ in 0..300 {
            let Some(step) = prior_step(
                &s,
                &Normalisation {
                    known_kinds: vec![true; dd::KINDS],
                    ..norm.clone()
                },
                &mut rng,
            ) else {
                continue;
            };
            let truth = PrimitiveExecutor::new(
                &ep.scene,
                Primitive::from_params(step.0, step.1),
                &MotionStyle::robot(),
            )
            .is_ok();
            agree += usize::from(truth == approx_feasible(&s, step));
            n += 1;
        }
        assert!(n > 250);
        assert!(agree as f64 / n as f64 > 0.9, "{agree}/{n}");
    }
}
