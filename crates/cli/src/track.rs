//! `reset-il track …`: point trackers against simulator ground truth, and their speed.

use anyhow::{bail, Result};
use clap::{Args, Subcommand, ValueEnum};
use reset_datagen::play_labels::{
    evaluate_labels, evaluate_split, human_videos, play_clips, SPLIT_GRID,
};
use reset_datagen::track_eval::{eval_clips, score, track_clips, Clip};
use reset_dataset::fsutil::atomic_bytes;
use reset_dataset::LeRobotDataset;
use reset_tracks::frame_split::{self, FrameSplitConfig};
use reset_tracks::npy_write::cotracker_npy;
use reset_tracks::{grid_queries, load_cotracker_npy, Tracker, Tracks};
use reset_tracks::{KltConfig, KltTracker};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `reset-il track DIR --method klt|cotracker` adds tracks to a dataset; the subcommands
/// evaluate and benchmark trackers.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct TrackArgs {
    #[command(subcommand)]
    command: Option<TrackCommand>,
    /// A LeRobot dataset directory: track every episode's camera frames.
    dir: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = DatasetMethod::Klt)]
    method: DatasetMethod,
    /// Where the per-episode `.npy` files go (default DIR/tracks/METHOD).
    #[arg(long)]
    out: Option<PathBuf>,
    /// For `--method cotracker`: the directory holding CoTracker3 output saved from Python,
    /// `episode_NNNNNN.pred_tracks.npy` and `episode_NNNNNN.pred_visibility.npy` per episode.
    #[arg(long)]
    import: Option<PathBuf>,
    /// Query grid side (20 → 400 points, the paper's).
    #[arg(long, default_value_t = 20)]
    grid: usize,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum DatasetMethod {
    /// Pyramidal Lucas–Kanade (runs here, no GPU).
    Klt,
    /// Import CoTracker3 output computed elsewhere.
    Cotracker,
    /// Ground truth needs the simulator's scenes, which a dataset does not carry.
    Gt,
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
        /// Human videos and play clips, each, for the tracking error.
        #[arg(long, default_value_t = 8)]
        clips: usize,
        /// Play scenes for the labellers (3 one-primitive clips each).
        #[arg(long, default_value_t = 20)]
        play_scenes: usize,
        /// Human videos for the motion splitter.
        #[arg(long, default_value_t = 24)]
        human_videos: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Lucas–Kanade pyramid levels, window, forward–backward threshold (px).
        #[arg(long, default_value_t = 3)]
        levels: usize,
        #[arg(long, default_value_t = 15)]
        window: usize,
        #[arg(long, default_value_t = 1.0)]
        fb_threshold: f32,
        /// Do not look for lost points again (see `KltConfig::revive`; on by default).
        #[arg(long)]
        no_revive: bool,
        /// Plain Lucas–Kanade carrying: no rigid carry, turned revival, drag rule or group
        /// search (see `KltConfig::rigid`; on by default).
        #[arg(long)]
        no_rigid: bool,
        #[arg(long)]
        json: bool,
    },
    /// Draw a dataset episode's tracks (from `reset-il track DIR`) over its frames: a .gif
    /// animation or a .png contact sheet; each point a dot with a trail of its last positions.
    Viz {
        dir: PathBuf,
        #[arg(long, default_value_t = 0)]
        episode: usize,
        /// Which tracks: a directory under DIR/tracks (klt, cotracker) or a path.
        #[arg(long, default_value = "klt")]
        tracks: String,
        /// Frames of trail behind each point.
        #[arg(long, default_value_t = 6)]
        trail: usize,
        #[arg(long)]
        out: PathBuf,
    },
    /// Split every video of a dataset into its actions from the frames alone (the splitter
    /// `train … --tracks klt` uses on human videos): per episode, the action frame ranges and
    /// every stroke between the hand's still moments with the pixels it changed for good.
    Split {
        dir: PathBuf,
        /// A pixel differs between frames when a channel differs by more than this (0–255).
        #[arg(long, default_value_t = FrameSplitConfig::default().change_levels)]
        change_levels: u8,
        /// A frame pair is still when at most this many pixels differ (raise for noisy cameras).
        #[arg(long, default_value_t = FrameSplitConfig::default().still_pixels)]
        still_pixels: usize,
        /// A stroke is an action when it alone changed at least this many pixels for good.
        #[arg(long, default_value_t = FrameSplitConfig::default().min_changed_pixels)]
        min_changed: usize,
        #[arg(long)]
        json: bool,
    },
    /// Label robot play from its video alone by reading the gripper in every frame: each
    /// episode cut into its primitives (where the gripper holds or presses), each with its
    /// class and positions; where the dataset also has the end-effector log, how often the two
    /// labellers agree.
    Label {
        dir: PathBuf,
        /// How your gripper looks: a JSON object with the fields of `GripperLook` (finger
        /// colour and tolerance, finger area and separations in pixels); the simulated
        /// gripper's by default (`--json` prints the one used).
        #[arg(long)]
        gripper: Option<PathBuf>,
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
    let Some(command) = args.command else {
        let Some(dir) = args.dir else {
            bail!("give a dataset directory (`reset-il track DIR --method klt`) or a subcommand (eval, split, viz, bench)");
        };
        return track_dataset(&dir, args.method, args.out, args.import, args.grid);
    };
    match command {
        TrackCommand::Eval {
            method,
            clips,
            play_scenes,
            human_videos: n_human,
            seed,
            levels,
            window,
            fb_threshold,
            no_revive,
            no_rigid,
            json,
        } => {
            if clips == 0 {
                bail!("--clips must be at least 1");
            }
            let t0 = Instant::now();
            let pb = crate::progress_bar(3, "rendering clips");
            let data = eval_clips(clips, seed)?;
            pb.inc(1);
            let play = play_clips(play_scenes, seed)?;
            pb.inc(1);
            let human = human_videos(n_human, seed)?;
            pb.finish_and_clear();
            // Ground truth "tracks" by handing back the truth (this checks the scoring).
            let mut klt = match method {
                Method::Gt => None,
                Method::Klt => Some(KltTracker::new(KltConfig {
                    levels,
                    window,
                    fb_threshold,
                    revive: !no_revive,
                    rigid: !no_rigid,
                    ..KltConfig::default()
                })?),
            };
            let name = klt.as_ref().map_or("gt", |k| k.name()).to_string();
            let mut run = |clips: Vec<&Clip>, what: &str| -> Result<Vec<Tracks>> {
                let Some(klt) = klt.as_mut() else {
                    return Ok(clips.iter().map(|c| c.truth.clone()).collect());
                };
                let pb = crate::progress_bar(clips.len() as u64, format!("tracking {what}"));
                let t = track_clips(klt, &clips, |i| pb.set_position(i as u64))?;
                pb.finish_and_clear();
                Ok(t)
            };
            let preds = run(data.iter().collect(), "eval clips")?;
            let report = score(&name, &preds, &data)?;
            let play_tracks = run(play.iter().map(|p| &p.clip).collect(), "play clips")?;
            let labels = evaluate_labels(&play, &play_tracks)?;
            let pb = crate::progress_bar(human.len() as u64, "splitting human videos");
            let queries = grid_queries(224, 224, SPLIT_GRID);
            let split = evaluate_split(&human, |h, start| {
                pb.inc(0);
                match klt.as_mut() {
                    None => h.truth_from(start, SPLIT_GRID),
                    Some(k) => {
                        let frames: Vec<&[u8]> =
                            h.clip.frames[start..].iter().map(Vec::as_slice).collect();
                        k.track(&frames, 224, 224, &queries)
                    }
                }
            })?;
            pb.finish_and_clear();
            if json {
                let mut v = serde_json::to_value(&report)?;
                for extra in [
                    serde_json::to_value(&labels)?,
                    serde_json::to_value(&split)?,
                ] {
                    if let (Some(v), Some(extra)) = (v.as_object_mut(), extra.as_object()) {
                        v.extend(extra.clone());
                    }
                }
                v["wall_seconds"] = json!(t0.elapsed().as_secs_f64());
                println!("{v}");
            } else {
                println!(
                    "{}: median EPE {:.3} px (mean {:.3}, {:.1}% within 1 px), visibility F1 {:.3} (precision {:.3}, recall {:.3}), on {} point-frames of moving objects in {} clips",
                    report.tracker,
                    report.median_epe_px,
                    report.mean_epe_px,
                    100.0 * report.within_1px,
                    report.visibility_f1,
                    report.visibility_precision,
                    report.visibility_recall,
                    report.counted,
                    report.clips
                );
                println!(
                    "play labels ({} clips): video-only (gripper) class {:.1}%, positions {:.2} cm, turn {:.1}°; from {} tracks {:.1}%, {:.2} cm, {:.1}°; log class {:.1}%, positions {:.2} cm; log/video agreement {:.1}%",
                    labels.play_clips,
                    100.0 * labels.play_class_acc,
                    labels.play_pos_err_cm,
                    labels.play_rot_err_deg,
                    name,
                    100.0 * labels.track_play_class_acc,
                    labels.track_play_pos_err_cm,
                    labels.track_play_rot_err_deg,
                    100.0 * labels.log_class_acc,
                    labels.log_pos_err_cm,
                    100.0 * labels.log_video_agreement
                );
                println!(
                    "frame splitter: right number of actions in {:.1}% of {} human videos \
                     ({} split into too many, {} into too few); track splitter on {} tracks: \
                     {:.1}% ({} too many, {} too few)",
                    100.0 * split.split_count_acc,
                    split.human_videos,
                    split.split_over,
                    split.split_under,
                    name,
                    100.0 * split.track_split_count_acc,
                    split.track_split_over,
                    split.track_split_under
                );
            }
        }
        TrackCommand::Viz {
            dir,
            episode,
            tracks,
            trail,
            out,
        } => viz(&dir, episode, &tracks, trail, &out)?,
        TrackCommand::Split {
            dir,
            change_levels,
            still_pixels,
            min_changed,
            json,
        } => split_dataset(
            &dir,
            &FrameSplitConfig {
                change_levels,
                still_pixels,
                min_changed_pixels: min_changed,
                ..FrameSplitConfig::default()
            },
            json,
        )?,
        TrackCommand::Label { dir, gripper, json } => {
            label_dataset(&dir, gripper.as_deref(), json)?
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

/// A dataset, its (first) video feature and that video's width and height; `what` says in
/// the error what the video was wanted for.
fn open_video_dataset(dir: &Path, what: &str) -> Result<(LeRobotDataset, String, usize, usize)> {
    let ds = LeRobotDataset::open(dir)?;
    let Some(key) = ds.info.video_keys().into_iter().next() else {
        bail!(
            "{}: the dataset has no video feature to {what}",
            dir.display()
        )
    };
    let f = ds.info.feature(&dir.join("meta/info.json"), &key)?;
    let (h, w) = (f.shape[0], f.shape[1]);
    Ok((ds, key, w, h))
}

/// The gripper look in `path` (a JSON `GripperLook`), or the simulated gripper's through
/// `camera`.
pub(crate) fn gripper_look(
    path: Option<&Path>,
    camera: &reset_render::Camera,
) -> Result<reset_tracks::gripper::GripperLook> {
    let Some(path) = path else {
        return Ok(reset_datagen::play_labels::sim_gripper_look(camera));
    };
    let text =
        std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let look: reset_tracks::gripper::GripperLook = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: not a gripper look: {e}", path.display()))?;
    look.validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(look)
}

/// `reset-il track label DIR`: every episode's primitives read from the gripper in its video,
/// compared with the end-effector log where the dataset has one.
fn label_dataset(dir: &Path, gripper: Option<&Path>, json_out: bool) -> Result<()> {
    use reset_datagen::play_labels::{label_from_log, label_play_video};
    use reset_datagen::samples::{play_log, PlayLog};
    let (ds, key, w, h) = open_video_dataset(dir, "label")?;
    let camera = reset_render::Camera::new(w as u32, h as u32);
    let look = gripper_look(gripper, &camera)?;
    let pb = crate::progress_bar(ds.num_episodes() as u64, "reading the gripper");
    let (mut episodes, mut compared, mut agree, mut diffs) = (Vec::new(), 0usize, 0usize, vec![]);
    for k in 0..ds.num_episodes() {
        let frames = ds.frames(k, &key)?;
        let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let found = label_play_video(&refs, &camera, &look)
            .map_err(|e| anyhow::anyhow!("{}: episode {k}: {e}", dir.display()))?;
        // The log's primitives, where the dataset records them (robot play from `data gen`).
        if let Some(PlayLog {
            state,
            primitive_index,
            ..
        }) = play_log(&ds, k)?
        {
            for r in reset_datagen::samples::primitive_ranges(&primitive_index) {
                let Some(log) = state.get(r.clone()).and_then(label_from_log) else {
                    continue;
                };
                compared += 1;
                let overlap = |v: &std::ops::Range<usize>| {
                    v.end.min(r.end).saturating_sub(v.start.max(r.start))
                };
                let best = found.iter().max_by_key(|v| overlap(&v.frames));
                if let Some(v) = best.filter(|v| overlap(&v.frames) > 0) {
                    if v.label.class == log.class {
                        agree += 1;
                        let d = |i: usize| {
                            f64::from(v.label.params[i] - log.params[i])
                                .hypot(f64::from(v.label.params[i + 1] - log.params[i + 1]))
                        };
                        diffs.push(50.0 * (d(0) + d(2)));
                    }
                }
            }
        }
        episodes.push(json!({
            "episode": k,
            "primitives": found
                .iter()
                .map(|v| json!({
                    "frames": [v.frames.start, v.frames.end],
                    "class": v.label.class.name(),
                    "params": v.label.params,
                }))
                .collect::<Vec<_>>(),
        }));
        pb.inc(1);
    }
    pb.finish_and_clear();
    diffs.sort_by(f64::total_cmp);
    let total: usize = episodes
        .iter()
        .map(|e| e["primitives"].as_array().map_or(0, Vec::len))
        .sum();
    let agreement = (compared > 0).then(|| agree as f64 / compared as f64);
    let median_diff = diffs.get(diffs.len() / 2).copied();
    if json_out {
        println!(
            "{}",
            json!({
                "dataset": dir.display().to_string(),
                "episodes": episodes,
                "primitives_total": total,
                "log_primitives": compared,
                "log_class_agreement": agreement,
                "log_median_pos_diff_cm": median_diff,
                "gripper_look": look,
            })
        );
    } else {
        println!(
            "{}: {} primitives read from the gripper in {} episodes",
            dir.display(),
            total,
            episodes.len()
        );
        if let Some(a) = agreement {
            println!(
                "against the end-effector log's {compared} primitives: class agrees on {:.1}%, positions a median {:.2} cm apart",
                100.0 * a,
                median_diff.unwrap_or(f64::NAN)
            );
        }
    }
    Ok(())
}

/// `reset-il track split DIR`: the actions of every episode of a dataset, from its frames.
fn split_dataset(dir: &Path, cfg: &FrameSplitConfig, json_out: bool) -> Result<()> {
    let (ds, key, w, h) = open_video_dataset(dir, "split")?;
    let pb = crate::progress_bar(ds.num_episodes() as u64, "splitting videos");
    let mut episodes = Vec::with_capacity(ds.num_episodes());
    for k in 0..ds.num_episodes() {
        let frames = ds.frames(k, &key)?;
        let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let strokes = frame_split::strokes(&refs, w, h, cfg)
            .map_err(|e| anyhow::anyhow!("{}: episode {k}: {e}", dir.display()))?;
        let actions = frame_split::actions_of(&strokes, frames.len(), cfg);
        let range = |r: &std::ops::Range<usize>| json!([r.start, r.end]);
        episodes.push(json!({
            "episode": k,
            "frames": frames.len(),
            "actions": actions.iter().map(range).collect::<Vec<_>>(),
            "strokes": strokes
                .iter()
                .map(|s| json!({
                    "frames": range(&s.frames),
                    "changed_pixels": s.changed_pixels,
                    "leaves_the_scene": s.leaves_the_scene,
                }))
                .collect::<Vec<_>>(),
        }));
        pb.inc(1);
    }
    pb.finish_and_clear();
    let counts: Vec<usize> = episodes
        .iter()
        .map(|e| e["actions"].as_array().map_or(0, Vec::len))
        .collect();
    if json_out {
        println!(
            "{}",
            json!({
                "dataset": dir.display().to_string(),
                "episodes": episodes,
                "actions_total": counts.iter().sum::<usize>(),
            })
        );
    } else {
        for e in &episodes {
            println!(
                "episode {}: {} frames, actions {}",
                e["episode"], e["frames"], e["actions"]
            );
        }
        println!(
            "{} episodes, {} actions (frame ranges: first..end, end exclusive)",
            episodes.len(),
            counts.iter().sum::<usize>()
        );
    }
    Ok(())
}

/// Track (or import tracks for) every episode of a dataset and write them as CoTracker-style
/// `.npy` pairs, `episode_NNNNNN.pred_tracks.npy` [1, T, N, 2] and `….pred_visibility.npy`
/// [1, T, N] (pixel centres at integers, as CoTracker writes them).
fn track_dataset(
    dir: &Path,
    method: DatasetMethod,
    out: Option<PathBuf>,
    import: Option<PathBuf>,
    grid: usize,
) -> Result<()> {
    if grid == 0 {
        bail!("--grid must be at least 1");
    }
    let (ds, key, w, h) = open_video_dataset(dir, "track")?;
    let name = match method {
        DatasetMethod::Klt => "klt",
        DatasetMethod::Cotracker => "cotracker",
        DatasetMethod::Gt => bail!(
            "ground-truth tracks need the simulator's scenes, which {} does not carry; use `reset-il track eval --method gt`",
            dir.display()
        ),
    };
    if method == DatasetMethod::Cotracker && import.is_none() {
        bail!("--method cotracker needs --import DIR with CoTracker3's saved .npy files");
    }
    let out = out.unwrap_or_else(|| dir.join("tracks").join(name));
    let queries = grid_queries(w, h, grid);
    let mut klt = KltTracker::new(KltConfig::default())?;
    let pb = crate::progress_bar(ds.num_episodes() as u64, format!("{name} tracks"));
    let t0 = Instant::now();
    let mut visible = 0.0;
    for k in 0..ds.num_episodes() {
        let frames = ds.frames(k, &key)?;
        let tracks = match method {
            DatasetMethod::Klt => {
                let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
                klt.track(&refs, w, h, &queries)?
            }
            _ => {
                let src = import.as_deref().expect("checked above");
                let t = load_cotracker_npy(
                    src.join(format!("episode_{k:06}.pred_tracks.npy")),
                    src.join(format!("episode_{k:06}.pred_visibility.npy")),
                )?;
                if t.frames() != frames.len() {
                    bail!(
                        "{}: episode {k} has {} tracked frames but the video has {}",
                        src.display(),
                        t.frames(),
                        frames.len()
                    );
                }
                t
            }
        };
        visible += tracks.visible_fraction();
        let (xy, vis) = cotracker_npy(&tracks);
        atomic_bytes(&out.join(format!("episode_{k:06}.pred_tracks.npy")), &xy)?;
        atomic_bytes(
            &out.join(format!("episode_{k:06}.pred_visibility.npy")),
            &vis,
        )?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    println!(
        "{}: {} episodes tracked with {name} ({} points), mean visible fraction {:.3}, in {:.1} s",
        out.display(),
        ds.num_episodes(),
        queries.len(),
        visible / ds.num_episodes().max(1) as f64,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn viz(dir: &Path, episode: usize, tracks: &str, trail: usize, out: &Path) -> Result<()> {
    use reset_render::{draw_tracks, Frame};
    let (ds, key, w, h) = open_video_dataset(dir, "draw")?;
    let (w, h) = (w as u32, h as u32);
    let frames = ds.frames(episode, &key)?;
    let src = if Path::new(tracks).is_dir() {
        PathBuf::from(tracks)
    } else {
        dir.join("tracks").join(tracks)
    };
    let t = load_cotracker_npy(
        src.join(format!("episode_{episode:06}.pred_tracks.npy")),
        src.join(format!("episode_{episode:06}.pred_visibility.npy")),
    )
    .map_err(|e| anyhow::anyhow!("{e} (run `reset-il track {}` first?)", dir.display()))?;
    if t.frames() != frames.len() {
        bail!(
            "{}: {} tracked frames but episode {episode} has {}",
            src.display(),
            t.frames(),
            frames.len()
        );
    }
    let xy: Vec<Vec<[f32; 2]>> = (0..t.frames()).map(|k| t.frame_xy(k).to_vec()).collect();
    let vis: Vec<Vec<bool>> = (0..t.frames())
        .map(|k| t.frame_visible(k).to_vec())
        .collect();
    let drawn: Vec<Frame> = frames
        .into_iter()
        .enumerate()
        .map(|(k, rgb)| {
            draw_tracks(
                &Frame {
                    width: w,
                    height: h,
                    rgb,
                },
                &xy,
                &vis,
                k,
                trail,
            )
        })
        .collect();
    crate::save_animation_or_sheet(out, &drawn, ds.fps() as f32)?;
    eprintln!(
        "wrote {} ({} frames, {} points)",
        out.display(),
        drawn.len(),
        t.points()
    );
    Ok(())
}
