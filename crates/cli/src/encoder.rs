//! `reset-il encoder …`: train the default image encoder (a small CNN) on simulator frames,
//! and time the encoders.
//!
//! The pretext data come from the simulator's truth: varied scenes (robot play, every task's
//! ID and OOD starts with the expert's robot and the human's hand mid-motion), rendered at
//! 224×224, with per-cell class fractions (table, manipulator, each object kind) from the
//! renderer's object-id buffer over a 20×20 grid.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use reset_agents::{Agent, PlayAgent, ScriptedAgent};
use reset_encoders::burn::prelude::Device;
use reset_encoders::{
    ensure_default_encoder, frames_from_rgb8, pretext_fingerprint, Dinov2, Encoder, FeatureCache,
    OnStale, PretextData, SimCnn, SimCnnConfig, SimCnnEncoder, TrainOptions, TrainReport,
    DEFAULT_ENCODER_PATH,
};
use reset_render::{Jitter, PixelOwner, Renderer};
use reset_sim::object::ObjectKind;
use reset_sim::{play, Embodiment, Episode, EpisodeSpec, Scene, Shape, SimRng, Start, TaskId};
use serde_json::json;

/// Image side and grid of the default encoder.
const SIZE: usize = 224;
const GRID: usize = 20;
/// Pretext classes: table, manipulator, then every object kind.
const CLASSES: usize = 2 + ObjectKind::ALL.len();
/// Default training frames (a fifth as many more are held out) and optimiser steps: about
/// two minutes on 2 cores.
const DEFAULT_FRAMES: usize = 3200;
const DEFAULT_STEPS: usize = 260;
/// Training frames fingerprinted to tell whether a cached encoder's frames are still the ones
/// the simulator makes (the first three episodes: play, an expert's and a person's).
const FINGERPRINT_FRAMES: usize = 12;

#[derive(Args)]
pub struct EncoderArgs {
    #[command(subcommand)]
    command: EncoderCommand,
}

#[derive(Subcommand)]
enum EncoderCommand {
    /// Train the default encoder (sim CNN) on simulator frames and cache it.
    Train {
        /// Weights path (a JSON description is written beside it).
        #[arg(long, default_value = DEFAULT_ENCODER_PATH)]
        out: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Training frames (a fifth as many more are held out).
        #[arg(long, default_value_t = DEFAULT_FRAMES)]
        frames: usize,
        /// Optimiser steps (batch 24).
        #[arg(long, default_value_t = DEFAULT_STEPS)]
        steps: usize,
        /// Retrain even if the weights exist.
        #[arg(long)]
        force: bool,
        /// Also regress each cell's object orientation (cos 2θ, sin 2θ of movable elongated
        /// objects). Off by default: measured, it costs cell accuracy (see the README).
        #[arg(long)]
        orientation: bool,
        #[arg(long)]
        json: bool,
    },
    /// Time the default encoder (and DINOv2 when given a Hugging Face model directory) on
    /// simulator frames, and the feature cache.
    Bench {
        /// The default encoder's weights (random initial weights when absent: same speed).
        #[arg(long, default_value = DEFAULT_ENCODER_PATH)]
        weights: PathBuf,
        /// A DINOv2 model directory (`config.json` + `model.safetensors`) or `.safetensors`.
        #[arg(long)]
        dinov2: Option<PathBuf>,
        #[arg(long, default_value_t = 8)]
        batch: usize,
        #[arg(long, default_value_t = 5)]
        iters: usize,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: EncoderArgs) -> Result<()> {
    match args.command {
        EncoderCommand::Train {
            out,
            seed,
            frames,
            steps,
            force,
            orientation,
            json,
        } => train(&out, seed, frames, steps, force, orientation, json),
        EncoderCommand::Bench {
            weights,
            dinov2,
            batch,
            iters,
            json,
        } => bench(&weights, dinov2.as_deref(), batch, iters, json),
    }
}

/// The pretext class of a pixel owner.
fn class_of(scene: &Scene, owner: PixelOwner) -> usize {
    match owner {
        PixelOwner::Table => 0,
        PixelOwner::Manipulator => 1,
        PixelOwner::Object(id) => {
            let kind = scene.object(id).kind;
            2 + ObjectKind::ALL.iter().position(|k| *k == kind).unwrap_or(0)
        }
    }
}

/// Whether an object's orientation is worth learning: movable, and not a disc or a square
/// (the fixed rack always lies the same way).
fn elongated(scene: &Scene, id: reset_sim::ObjectId) -> bool {
    let spec = &scene.object(id).spec;
    if spec.fixed {
        return false;
    }
    match spec.shape {
        Shape::Disc { .. } => false,
        Shape::Rect { hx, hy } => hx.max(hy) > 1.25 * hx.min(hy),
        Shape::Capsule { .. } => true,
    }
}

/// Per-cell targets of one scene: class fractions (`GRID × GRID × CLASSES`, appended to
/// `classes`) and the orientation of the elongated object covering most of the cell
/// (`GRID × GRID × 3`: cos 2θ, sin 2θ of its world angle, and the fraction it covers).
fn cell_targets(
    renderer: &mut Renderer,
    scene: &Scene,
    classes: &mut Vec<f32>,
    orientation: &mut Vec<f32>,
) {
    let ids = renderer.render_ids(scene);
    let start = classes.len();
    classes.resize(start + GRID * GRID * CLASSES, 0.0);
    let cells = &mut classes[start..];
    let mut counts = [0u32; GRID * GRID];
    // Pixels of each elongated object per cell.
    let mut per_object: Vec<Vec<(reset_sim::ObjectId, u32)>> = vec![Vec::new(); GRID * GRID];
    for (p, owner) in ids.iter().enumerate() {
        let (v, u) = (p / SIZE, p % SIZE);
        let cell = (v * GRID / SIZE) * GRID + u * GRID / SIZE;
        cells[cell * CLASSES + class_of(scene, *owner)] += 1.0;
        counts[cell] += 1;
        if let PixelOwner::Object(id) = owner {
            if elongated(scene, *id) {
                match per_object[cell].iter_mut().find(|e| e.0 == *id) {
                    Some(e) => e.1 += 1,
                    None => per_object[cell].push((*id, 1)),
                }
            }
        }
    }
    for (cell, n) in cells.chunks_exact_mut(CLASSES).zip(counts) {
        cell.iter_mut().for_each(|v| *v /= n.max(1) as f32);
    }
    for (objects, n) in per_object.iter().zip(counts) {
        match objects.iter().max_by_key(|e| e.1) {
            Some(&(id, k)) => {
                let theta = scene.object(id).pose.theta;
                let w = k as f32 / n.max(1) as f32;
                orientation.extend([(2.0 * theta).cos(), (2.0 * theta).sin(), w]);
            }
            None => orientation.extend([0.0, 0.0, 0.0]),
        }
    }
}

/// What drives a scene between snapshots.
enum Driver {
    Play(PlayAgent),
    Task(Box<dyn Agent>),
}

/// `n` simulator frames and their targets; `seed` fixes everything.
fn sim_frames(n: usize, seed: u64) -> Result<PretextData> {
    let mut rng = SimRng::new(seed);
    let mut renderers: Vec<Renderer> = vec![Renderer::new(SIZE as u32, SIZE as u32)];
    for _ in 0..3 {
        let j = Jitter::sample(&mut rng, 0.7);
        renderers.push(Renderer::with_jitter(SIZE as u32, SIZE as u32, j));
    }
    let mut rgb = Vec::with_capacity(n * SIZE * SIZE * 3);
    let mut targets = Vec::with_capacity(n * GRID * GRID * CLASSES);
    let mut orientation = Vec::with_capacity(n * GRID * GRID * 3);
    let mut made = 0;
    let mut episode = 0u64;
    while made < n {
        let source = episode % 3;
        episode += 1;
        let ep_seed = rng.next_u64();
        let (mut ep, mut driver) = if source == 0 {
            let mut srng = SimRng::new(ep_seed);
            let scene = play::play_scene(&mut srng);
            let spec = EpisodeSpec {
                task: TaskId::ALL[0],
                start: Start::Id,
                seed: ep_seed,
            };
            let mut ep = Episode::build(&spec, Embodiment::Robot)?;
            ep.scene = scene;
            (ep, Driver::Play(PlayAgent::new(ep_seed)))
        } else {
            let task = *rng.pick(&TaskId::ALL);
            let variants = task.task().variants();
            let k = rng.below(variants.len() + 1);
            let start = if k == 0 {
                Start::Id
            } else {
                Start::Ood(variants[k - 1].to_string())
            };
            let spec = EpisodeSpec {
                task,
                start,
                seed: ep_seed,
            };
            let (embodiment, agent): (Embodiment, Box<dyn Agent>) = if source == 1 {
                (Embodiment::Robot, Box::new(ScriptedAgent::expert()))
            } else {
                (Embodiment::Human, Box::new(ScriptedAgent::human_for(&spec)))
            };
            let ep = Episode::build(&spec, embodiment)?;
            (ep, Driver::Task(agent))
        };
        if let Driver::Task(a) = &mut driver {
            a.reset(&ep);
        }
        let r = rng.below(renderers.len());
        // Up to 4 snapshots per episode, 5–30 control steps apart.
        let mut wait = rng.below(10);
        for _ in 0..4 {
            for _ in 0..wait {
                let action = match &mut driver {
                    Driver::Play(p) => p.act_on(&ep.scene),
                    Driver::Task(a) => a.act(&ep),
                };
                let Some(action) = action else { break };
                ep.scene.step(&action)?;
            }
            if made == n {
                break;
            }
            rgb.extend_from_slice(&renderers[r].render(&ep.scene).rgb);
            cell_targets(&mut renderers[r], &ep.scene, &mut targets, &mut orientation);
            made += 1;
            wait = 5 + rng.below(26);
        }
    }
    Ok(PretextData::new(rgb, targets, [n, SIZE, GRID, CLASSES])?.with_orientation(orientation)?)
}

/// Training and held-out sets from disjoint seeds, with orientation targets or without.
pub fn sim_pretext_data(
    frames: usize,
    seed: u64,
    orientation: bool,
) -> Result<(PretextData, PretextData)> {
    let mut train = sim_frames(
        frames,
        reset_sim::rng::derive_seed(seed, "encoder-train", 0),
    )?;
    let mut held = sim_frames(
        (frames / 5).max(1),
        reset_sim::rng::derive_seed(seed, "encoder-held-out", 0),
    )?;
    if !orientation {
        train.orientation = None;
        held.orientation = None;
    }
    Ok((train, held))
}

/// The default encoder from `path`, trained (seed 0, default settings, ≈ 2 minutes) first if
/// it is missing. Other commands call this.
///
/// A cache's encoder (named like the default, `sim-cnn-v1.safetensors`) trained on frames
/// the current simulator no longer makes is kept beside under its weight hash and retrained;
/// any other file is what a user named, and is used with a warning.
pub fn default_encoder(path: &Path, device: &Device) -> Result<SimCnnEncoder> {
    let cached = path.file_name() == Path::new(DEFAULT_ENCODER_PATH).file_name();
    let on_stale = if cached {
        OnStale::Retrain
    } else {
        OnStale::Use
    };
    let recipe = Recipe {
        seed: 0,
        frames: DEFAULT_FRAMES,
        steps: DEFAULT_STEPS,
        orientation: false,
    };
    let (enc, report) = train_or_load(path, &recipe, on_stale, device, false)?;
    if let Some(r) = report {
        eprintln!(
            "trained the default encoder {} (held-out cell accuracy {:.3}) in {:.0} s",
            path.display(),
            r.held_out.accuracy,
            r.seconds
        );
    }
    Ok(enc)
}

/// How an encoder is trained: the seed, the simulator frames, the steps and whether the
/// frames carry orientation targets.
struct Recipe {
    seed: u64,
    frames: usize,
    steps: usize,
    orientation: bool,
}

fn train_or_load(
    path: &Path,
    recipe: &Recipe,
    on_stale: OnStale,
    device: &Device,
    quiet: bool,
) -> Result<(SimCnnEncoder, Option<TrainReport>)> {
    let &Recipe {
        seed,
        frames,
        steps,
        orientation,
    } = recipe;
    let options = TrainOptions {
        seed,
        steps,
        ..TrainOptions::default()
    };
    let pb = crate::progress_bar(steps as u64, "training encoder");
    if quiet {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let data_time = std::cell::Cell::new(0.0f64);
    let make = || {
        let t = Instant::now();
        let d = sim_pretext_data(frames, seed, orientation).map_err(|e| {
            reset_encoders::EncoderError::TrainingData(format!("simulator frames: {e:#}"))
        });
        data_time.set(t.elapsed().as_secs_f64());
        d
    };
    // The first frames of the training set (`sim_frames` makes them in order, so a shorter
    // run gives the same first frames), fingerprinted; rendering them takes well under a second.
    let fingerprint = |seed: u64| {
        let sample = sim_frames(
            FINGERPRINT_FRAMES,
            reset_sim::rng::derive_seed(seed, "encoder-train", 0),
        )
        .map_err(|e| {
            reset_encoders::EncoderError::TrainingData(format!("simulator frames: {e:#}"))
        })?;
        Ok(pretext_fingerprint(&sample))
    };
    let result = ensure_default_encoder(
        path,
        device,
        &options,
        on_stale,
        &fingerprint,
        make,
        &mut |p| {
            pb.set_position(p.step as u64);
            pb.set_message(format!("training encoder, loss {:.3}", p.loss));
        },
    )
    .with_context(|| format!("default encoder {}", path.display()))?;
    pb.finish_and_clear();
    if result.1.is_some() {
        eprintln!("simulator frames rendered in {:.1} s", data_time.get());
    }
    Ok(result)
}

fn train(
    out: &Path,
    seed: u64,
    frames: usize,
    steps: usize,
    force: bool,
    orientation: bool,
    json: bool,
) -> Result<()> {
    let device = Device::flex();
    if force && out.exists() {
        std::fs::remove_file(out).with_context(|| format!("removing {}", out.display()))?;
    }
    let t0 = Instant::now();
    // Asked to train: a stale file there is kept beside and trained again.
    let recipe = Recipe {
        seed,
        frames,
        steps,
        orientation,
    };
    let (enc, report) = train_or_load(out, &recipe, OnStale::Retrain, &device, json)?;
    let wall = t0.elapsed().as_secs_f64();
    let value = json!({
        "path": out,
        "encoder": enc.name(),
        "weight_hash": enc.weight_hash(),
        "pretext_fingerprint": enc.pretext_fingerprint(),
        "channels": enc.channels(),
        "grid": enc.grid(SIZE, SIZE)?,
        "trained": report.is_some(),
        "report": report,
        "wall_seconds": wall,
    });
    if json {
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else if let Some(r) = report {
        println!(
            "{}: trained {} steps on {} frames in {:.1} s (loss {:.3} → {:.3})",
            out.display(),
            r.options.steps,
            r.train_frames,
            r.seconds,
            r.first_loss,
            r.final_loss
        );
        println!(
            "held-out ({} frames): cell accuracy {:.3}, on object/manipulator cells {:.3}, loss {:.3}",
            r.held_out_frames, r.held_out.accuracy, r.held_out.object_accuracy, r.held_out.loss
        );
        println!("weight hash {}; total {:.1} s", enc.weight_hash(), wall);
    } else {
        println!(
            "{} exists ({} {}); use --force to retrain",
            out.display(),
            enc.name(),
            enc.weight_hash()
        );
    }
    Ok(())
}

/// Milliseconds per frame of `encoder` on `rgb` (`n` frames), median of `iters` batches.
fn time_encoder(encoder: &dyn Encoder, rgb: &[u8], n: usize, iters: usize) -> Result<f64> {
    let device = encoder.device().clone();
    let x = frames_from_rgb8(rgb, n, SIZE, SIZE, &device)?;
    let _ = encoder.encode(x.clone())?.into_data();
    let mut times = Vec::new();
    for _ in 0..iters.max(1) {
        let t = Instant::now();
        let _ = encoder.encode(x.clone())?.into_data();
        times.push(t.elapsed().as_secs_f64() * 1000.0 / n as f64);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    Ok(times[times.len() / 2])
}

fn bench(
    weights: &Path,
    dinov2: Option<&Path>,
    batch: usize,
    iters: usize,
    json: bool,
) -> Result<()> {
    let device = Device::flex();
    let batch = batch.max(1);
    let data = sim_frames(batch, 12345)?;
    let (cnn, source): (SimCnnEncoder, &str) = if weights.exists() {
        (SimCnnEncoder::load(weights, &device)?, "cached")
    } else {
        let config = SimCnnConfig::default();
        (
            SimCnnEncoder::new(SimCnn::new(&config, 0, &device), config, &device)?,
            "random-init",
        )
    };
    let mut rows = Vec::new();
    let cnn_b1 = time_encoder(&cnn, &data.rgb[..SIZE * SIZE * 3], 1, iters)?;
    let cnn_bn = time_encoder(&cnn, &data.rgb, batch, iters)?;
    rows.push(json!({
        "encoder": cnn.name(), "weights": source, "channels": cnn.channels(),
        "grid": cnn.grid(SIZE, SIZE)?, "ms_per_frame_batch1": cnn_b1,
        "ms_per_frame": cnn_bn, "batch": batch,
    }));
    if let Some(path) = dinov2 {
        let t = Instant::now();
        let enc = Dinov2::load(path, &device)?;
        let load_s = t.elapsed().as_secs_f64();
        let b1 = time_encoder(&enc, &data.rgb[..SIZE * SIZE * 3], 1, iters)?;
        let bn = time_encoder(&enc, &data.rgb, batch, iters)?;
        rows.push(json!({
            "encoder": enc.name(), "weights": path, "channels": enc.channels(),
            "grid": enc.grid(SIZE, SIZE)?, "load_seconds": load_s,
            "ms_per_frame_batch1": b1, "ms_per_frame": bn, "batch": batch,
        }));
    }
    // The feature cache: a cold pass (encode + write) and a warm one (read + verify).
    let root = std::env::temp_dir().join(format!("reset-il-cache-bench-{}", std::process::id()));
    let cache = FeatureCache::new(&root);
    let t = Instant::now();
    let (_, cold) = cache.encode(&cnn, &data.rgb, [batch, SIZE, SIZE], None, batch)?;
    let cold_ms = t.elapsed().as_secs_f64() * 1000.0 / batch as f64;
    let t = Instant::now();
    let (_, warm) = cache.encode(&cnn, &data.rgb, [batch, SIZE, SIZE], None, batch)?;
    let warm_ms = t.elapsed().as_secs_f64() * 1000.0 / batch as f64;
    let _ = std::fs::remove_dir_all(&root);
    let cache_row = json!({
        "cold_ms_per_frame": cold_ms, "cold_misses": cold.misses,
        "warm_ms_per_frame": warm_ms, "warm_hits": warm.hits,
    });
    if json {
        let v = json!({"encoders": rows, "cache": cache_row, "frames": [SIZE, SIZE],
                       "threads": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        for r in &rows {
            println!(
                "{:<24} {:>7.2} ms/frame (batch 1) {:>7.2} ms/frame (batch {batch})  grid {} × C {}",
                r["encoder"].as_str().unwrap_or("?"),
                r["ms_per_frame_batch1"].as_f64().unwrap_or(f64::NAN),
                r["ms_per_frame"].as_f64().unwrap_or(f64::NAN),
                r["grid"],
                r["channels"]
            );
        }
        println!(
            "feature cache: cold {cold_ms:.2} ms/frame ({} misses), warm {warm_ms:.2} ms/frame ({} hits)",
            cold.misses, warm.hits
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fewer_sim_frames_are_the_first_frames_of_more() {
        // The default encoder's fingerprint samples the first frames of its training set by
        // asking for fewer; that is only sound if the stream does not depend on its length.
        let few = sim_frames(FINGERPRINT_FRAMES, 11).unwrap();
        let more = sim_frames(FINGERPRINT_FRAMES + 5, 11).unwrap();
        let px = SIZE * SIZE * 3;
        assert_eq!(few.rgb[..], more.rgb[..FINGERPRINT_FRAMES * px]);
        let cells = GRID * GRID * CLASSES;
        assert_eq!(few.targets[..], more.targets[..FINGERPRINT_FRAMES * cells]);
        assert_eq!(
            pretext_fingerprint(&few),
            pretext_fingerprint(&sim_frames(FINGERPRINT_FRAMES, 11).unwrap())
        );
        assert_ne!(
            pretext_fingerprint(&few),
            pretext_fingerprint(&sim_frames(FINGERPRINT_FRAMES, 12).unwrap())
        );
    }

    #[test]
    fn sim_frames_are_deterministic_and_labelled() {
        let a = sim_frames(6, 3).unwrap();
        let b = sim_frames(6, 3).unwrap();
        assert_eq!(a.rgb, b.rgb);
        assert_eq!(a.targets, b.targets);
        assert_eq!(
            (a.n, a.image_size, a.grid, a.classes),
            (6, SIZE, GRID, CLASSES)
        );
        // Objects are seen, and cells whose majority is an object kind exist.
        let mut object_cells = 0;
        for cell in a.targets.chunks_exact(CLASSES) {
            let (arg, _) =
                cell.iter()
                    .enumerate()
                    .fold((0, -1.0), |m, (i, &v)| if v > m.1 { (i, v) } else { m });
            object_cells += (arg >= 2) as usize;
        }
        assert!(object_cells > 6 * 5, "{object_cells}");
        // Elongated objects give orientation targets on some cells, unit (cos, sin) there.
        let many = sim_frames(24, 5).unwrap();
        let o = many.orientation.as_ref().unwrap();
        let covered: Vec<&[f32]> = o.chunks_exact(3).filter(|c| c[2] > 0.25).collect();
        assert!(covered.len() > 10, "{}", covered.len());
        assert!(covered
            .iter()
            .all(|c| (c[0].hypot(c[1]) - 1.0).abs() < 1e-4));
        let c = sim_frames(6, 4).unwrap();
        assert_ne!(a.rgb, c.rgb);
    }
}
