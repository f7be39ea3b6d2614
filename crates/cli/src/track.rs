//! `reset-il track …`: point trackers against simulator ground truth, and their speed.

use anyhow::{bail, Result};
use clap::{Args, Subcommand, ValueEnum};
use reset_datagen::track_eval::{eval_clips, evaluate, Oracle};
use reset_tracks::{KltConfig, KltTracker};
use serde_json::json;
use std::time::Instant;

#[derive(Args)]
pub struct TrackArgs {
    #[command(subcommand)]
    command: TrackCommand,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Method {
    /// Ground truth from the simulator (scores perfectly: checks the scoring).
    Gt,
    /// Pyramidal Lucas–Kanade with forward–backward visibility.
    Klt,
}

#[derive(Subcommand)]
enum TrackCommand {
    /// Track simulated human videos and robot-play clips (20×20 grid, 224×224) and score the
    /// tracker against ground truth on the points of moving objects.
    Eval {
        #[arg(long, value_enum, default_value_t = Method::Klt)]
        method: Method,
        /// Human videos and play clips, each.
        #[arg(long, default_value_t = 8)]
        clips: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Lucas–Kanade pyramid levels, window, forward–backward threshold (px).
        #[arg(long, default_value_t = 3)]
        levels: usize,
        #[arg(long, default_value_t = 15)]
        window: usize,
        #[arg(long, default_value_t = 1.0)]
        fb_threshold: f32,
        #[arg(long)]
        json: bool,
    },
    /// Lucas–Kanade speed: 400 points, 224×224, 3 levels, 15×15 window, one thread.
    Bench {
        #[arg(long, default_value_t = 300)]
        pairs: usize,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: TrackArgs) -> Result<()> {
    match args.command {
        TrackCommand::Eval {
            method,
            clips,
            seed,
            levels,
            window,
            fb_threshold,
            json,
        } => {
            if clips == 0 {
                bail!("--clips must be at least 1");
            }
            let t0 = Instant::now();
            let pb = crate::progress_bar(1, "rendering clips");
            let data = eval_clips(clips, seed)?;
            pb.finish_and_clear();
            let report = match method {
                Method::Gt => evaluate(
                    &mut Oracle(data.iter().map(|c| c.truth.clone()).collect(), 0),
                    &data,
                )?,
                Method::Klt => {
                    let cfg = KltConfig {
                        levels,
                        window,
                        fb_threshold,
                        ..KltConfig::default()
                    };
                    evaluate(&mut KltTracker::new(cfg)?, &data)?
                }
            };
            if json {
                let mut v = serde_json::to_value(&report)?;
                v["wall_seconds"] = json!(t0.elapsed().as_secs_f64());
                println!("{v}");
            } else {
                println!(
                    "{}: median EPE {:.3} px (mean {:.3}, {:.1}% within 1 px), visibility F1 {:.3}, on {} point-frames of moving objects in {} clips",
                    report.tracker,
                    report.median_epe_px,
                    report.mean_epe_px,
                    100.0 * report.within_1px,
                    report.visibility_f1,
                    report.counted,
                    report.clips
                );
            }
        }
        TrackCommand::Bench { pairs, json } => {
            let r = reset_tracks::bench(pairs.max(1));
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{:.0} frame pairs/s ({:.2} ms per pair), one thread",
                    r.pairs_per_s, r.ms_per_pair
                );
            }
        }
    }
    Ok(())
}
