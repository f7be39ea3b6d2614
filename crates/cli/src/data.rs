//! `reset-il data …`: generate, inspect and look at datasets.

use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use reset_datagen::{generate_play, generate_task_source, DatasetReport, Source, CAMERA};
use reset_dataset::{fsutil::dir_size, LeRobotDataset};
use reset_render::Frame;
use reset_sim::TaskId;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args)]
pub struct DataArgs {
    #[command(subcommand)]
    command: DataCommand,
}

#[derive(Subcommand)]
enum DataCommand {
    /// Recovery demos for the Dynamics-DP baseline: MPPI with the dynamics model carries OOD
    /// starts back to the demos' region, then the expert finishes (`DATA/TASK/recoveries`).
    Recoveries(crate::dynamics::RecoveriesArgs),
    /// Generate expert demos (ID and test-mix starts) and human videos per task, and the shared
    /// robot play, as LeRobotDataset v3.0 directories. Finished datasets are reused (resume).
    Gen {
        #[arg(long, default_value = "out/data")]
        out: PathBuf,
        /// Comma-separated task names (default: all four).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        #[arg(long, default_value_t = 20)]
        demos: usize,
        #[arg(long, default_value_t = 100)]
        mix_demos: usize,
        #[arg(long, default_value_t = 20)]
        human: usize,
        #[arg(long, default_value_t = 20.0)]
        play_minutes: f32,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        json: bool,
    },
    /// Convert a Diffusion Policy zarr replay buffer into a LeRobotDataset (expert demos).
    Import {
        buffer: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Task (instruction) of every episode.
        #[arg(long, default_value = "demo")]
        task: String,
        #[arg(long, default_value_t = 10.0)]
        fps: f32,
    },
    /// A lab's dataset filmed by its own camera rectified onto the table's 224×224 view from
    /// above (what the networks train on), every other feature carried over; `--to-camera`
    /// draws a view dataset as that camera films it.
    Rectify(crate::rectify_data::RectifyArgs),
    /// Episodes, frames, duration, size and per-feature statistics of a dataset.
    Info {
        dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Draw an episode: a contact sheet (.png) or an animation (.gif).
    Viz {
        dir: PathBuf,
        #[arg(long, default_value_t = 0)]
        episode: usize,
        /// Only frames FIRST..=LAST of the episode (e.g. `--frames 36:60`), to look closely at
        /// part of it; the sheet spreads its 8 pictures over that range
        #[arg(long, value_parser = parse_frame_range)]
        frames: Option<(usize, usize)>,
        #[arg(long)]
        out: PathBuf,
    },
}

/// `FIRST:LAST` (inclusive) for `data viz --frames`.
fn parse_frame_range(s: &str) -> std::result::Result<(usize, usize), String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("{s:?}: expected FIRST:LAST, e.g. 36:60"))?;
    let parse = |x: &str| {
        x.trim()
            .parse::<usize>()
            .map_err(|_| format!("{s:?}: {x:?} is not a frame index"))
    };
    let (a, b) = (parse(a)?, parse(b)?);
    if a > b {
        return Err(format!("{s:?}: the first frame comes after the last"));
    }
    Ok((a, b))
}

pub fn run(args: DataArgs) -> Result<()> {
    match args.command {
        DataCommand::Gen {
            out,
            tasks,
            demos,
            mix_demos,
            human,
            play_minutes,
            seed,
            json,
        } => gen(
            &out,
            &tasks,
            demos,
            mix_demos,
            human,
            play_minutes,
            seed,
            json,
        ),
        DataCommand::Info { dir, json } => info(&dir, json),
        DataCommand::Rectify(args) => crate::rectify_data::run_rectify(&args),
        DataCommand::Import {
            buffer,
            out,
            task,
            fps,
        } => {
            let rb = reset_dataset::ReplayBuffer::open(&buffer)?;
            let s = reset_dataset::zarr::to_lerobot(&rb, &out, &task, fps)?;
            println!(
                "{}: {} episodes, {} frames, {:.1} MB",
                s.root.display(),
                s.episodes,
                s.frames,
                s.bytes as f64 / 1e6
            );
            Ok(())
        }
        DataCommand::Viz {
            dir,
            episode,
            frames,
            out,
        } => viz(&dir, episode, frames, &out),
        DataCommand::Recoveries(args) => crate::dynamics::run_recoveries(args).map(|_| ()),
    }
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn gen(
    out: &Path,
    tasks: &[String],
    demos: usize,
    mix: usize,
    human: usize,
    minutes: f32,
    seed: u64,
    json: bool,
) -> Result<()> {
    if !(minutes.is_finite() && minutes >= 0.0) {
        bail!("--play-minutes {minutes} must be a non-negative number");
    }
    let tasks: Vec<TaskId> = if tasks.is_empty() {
        TaskId::ALL.to_vec()
    } else {
        tasks
            .iter()
            .map(|t| t.parse::<TaskId>())
            .collect::<Result<_, _>>()?
    };
    let t0 = Instant::now();
    let mut reports: Vec<DatasetReport> = Vec::new();
    for &task in &tasks {
        for (source, n) in [
            (Source::DemosId, demos),
            (Source::DemosMix, mix),
            (Source::Human, human),
        ] {
            if n == 0 {
                continue;
            }
            let pb = crate::progress_bar(
                n as u64,
                format!("{} {}", task.name(), source_label(source)),
            );
            reports.push(generate_task_source(out, source, task, n, seed, || {
                pb.inc(1)
            })?);
            pb.finish_and_clear();
        }
    }
    if minutes > 0.0 {
        let steps = (minutes * 600.0).round() as u64;
        let pb = crate::progress_bar(
            steps.div_ceil(reset_datagen::PLAY_EPISODE_STEPS as u64),
            "robot play",
        );
        reports.push(generate_play(out, minutes, seed, || pb.inc(1))?);
        pb.finish_and_clear();
    }
    let secs = t0.elapsed().as_secs_f64();
    let episodes: usize = reports.iter().map(|r| r.episodes).sum();
    let frames: usize = reports.iter().map(|r| r.frames).sum();
    let bytes = dir_size(out);
    if json {
        println!(
            "{}",
            json!({ "datasets": reports, "episodes": episodes, "frames": frames, "bytes": bytes, "wall_seconds": secs })
        );
    } else {
        println!(
            "{:<34} {:>8} {:>8} {:>10} {:>7}",
            "dataset", "episodes", "frames", "MB", "agent"
        );
        for r in &reports {
            let name = r
                .path
                .strip_prefix(out)
                .unwrap_or(&r.path)
                .display()
                .to_string();
            let rate = r
                .agent_rate
                .map(|x| format!("{:.2}", x))
                .unwrap_or_else(|| {
                    if r.reused {
                        "reused".into()
                    } else {
                        "-".into()
                    }
                });
            println!(
                "{:<34} {:>8} {:>8} {:>10.1} {:>7}",
                name,
                r.episodes,
                r.frames,
                r.bytes as f64 / 1e6,
                rate
            );
        }
        println!("total: {episodes} episodes, {frames} frames ({:.0} simulated minutes), {:.1} MB in {:.1} s", frames as f64 / 600.0, bytes as f64 / 1e6, secs);
    }
    Ok(())
}

fn source_label(s: Source) -> &'static str {
    match s {
        Source::DemosId => "demos (ID)",
        Source::DemosMix => "demos (test mix)",
        Source::Human => "human videos",
        Source::Play => "play",
    }
}

fn info(dir: &Path, json: bool) -> Result<()> {
    if dir.join("meta/episode_ends/.zarray").exists() {
        return zarr_info(dir, json);
    }
    let ds = LeRobotDataset::open(dir)?;
    let stats_path = dir.join("meta/stats.json");
    let stats: serde_json::Value = match std::fs::read_to_string(&stats_path) {
        Ok(t) => serde_json::from_str(&t)
            .map_err(|e| anyhow::anyhow!("{}: invalid JSON: {e}", stats_path.display()))?,
        Err(_) => json!({}),
    };
    let frames = ds.num_frames();
    let seconds = frames as f64 / ds.fps();
    let bytes = dir_size(dir);
    if json {
        println!(
            "{}",
            json!({
                "episodes": ds.num_episodes(), "frames": frames, "seconds": seconds, "bytes": bytes,
                "fps": ds.fps(), "tasks": ds.tasks, "features": ds.info.features, "stats": stats,
            })
        );
    } else {
        println!(
            "{}: {} episodes, {frames} frames, {seconds:.1} s at {} fps, {:.1} MB",
            dir.display(),
            ds.num_episodes(),
            ds.fps(),
            bytes as f64 / 1e6
        );
        println!("tasks: {}", ds.tasks.join(" | "));
        for (k, v) in &ds.info.features {
            let dtype = v.get("dtype").and_then(|d| d.as_str()).unwrap_or("?");
            let shape = v.get("shape").map(|s| s.to_string()).unwrap_or_default();
            let mean = stats.get(k).and_then(|s| s.get("mean")).map(|m| {
                let t = m.to_string();
                if t.len() > 60 {
                    format!("{}…", &t[..60])
                } else {
                    t
                }
            });
            println!(
                "  {k:<28} {dtype:<8} {shape:<14} mean {}",
                mean.unwrap_or_else(|| "-".into())
            );
        }
    }
    Ok(())
}

/// A Diffusion Policy replay buffer (zarr): episodes, frames and arrays.
fn zarr_info(dir: &Path, json: bool) -> Result<()> {
    let rb = reset_dataset::ReplayBuffer::open(dir)?;
    let frames = *rb.episode_ends.last().unwrap_or(&0);
    let bytes = dir_size(dir);
    let arrays: serde_json::Map<String, serde_json::Value> = rb
        .data
        .iter()
        .map(|(k, a)| {
            (
                k.clone(),
                json!({ "shape": a.shape, "dtype": format!("{:?}", a.dtype).to_lowercase() }),
            )
        })
        .collect();
    if json {
        println!(
            "{}",
            json!({ "format": "diffusion_policy_zarr", "episodes": rb.num_episodes(), "frames": frames, "bytes": bytes, "arrays": arrays })
        );
    } else {
        println!(
            "{}: Diffusion Policy replay buffer, {} episodes, {frames} frames, {:.1} MB",
            dir.display(),
            rb.num_episodes(),
            bytes as f64 / 1e6
        );
        for (k, a) in &rb.data {
            println!("  data/{k:<24} {:?} {:?}", a.dtype, a.shape);
        }
    }
    Ok(())
}

fn viz(dir: &Path, episode: usize, range: Option<(usize, usize)>, out: &Path) -> Result<()> {
    let ds = LeRobotDataset::open(dir)?;
    let key = ds
        .info
        .video_keys()
        .into_iter()
        .find(|k| k == CAMERA)
        .or_else(|| ds.info.video_keys().into_iter().next());
    let Some(key) = key else {
        bail!(
            "{}: the dataset has no video feature to draw",
            dir.display()
        )
    };
    let f = ds.info.feature(&dir.join("meta/info.json"), &key)?;
    let (h, w) = (f.shape[0] as u32, f.shape[1] as u32);
    let mut all = ds.frames(episode, &key)?;
    let first = if let Some((a, b)) = range {
        if b >= all.len() {
            bail!(
                "{}: --frames {a}:{b}, but episode {episode} has {} frames (0..={})",
                dir.display(),
                all.len(),
                all.len().saturating_sub(1)
            );
        }
        all.truncate(b + 1);
        all.drain(..a);
        a
    } else {
        0
    };
    let frames: Vec<Frame> = all
        .into_iter()
        .map(|rgb| Frame {
            width: w,
            height: h,
            rgb,
        })
        .collect();
    crate::save_animation_or_sheet(out, &frames, ds.fps() as f32)?;
    eprintln!(
        "wrote {} ({} frames of episode {episode} from frame {first}, task \"{}\")",
        out.display(),
        frames.len(),
        ds.episode(episode)?.task
    );
    Ok(())
}
