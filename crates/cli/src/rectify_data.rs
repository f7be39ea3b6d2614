//! `reset-il data rectify`: a lab's LeRobot dataset, filmed by its own camera, turned into what
//! the networks are trained on — the table seen from above at 224×224, the simulator's view —
//! through the same four-corner calibration `policy serve --camera` takes. Every other feature
//! (state, action, other cameras, the episodes' instructions) is carried over unchanged.
//!
//! `--to-camera` goes the other way: a dataset in the simulator's view drawn as that camera
//! would film it (dark beyond the table), e.g. to rehearse a lab's pipeline on simulated data,
//! as `sim render --camera` does for one scene.
//!
//! The output is written by `LeRobotWriter`, which builds it beside `--out` and renames it into
//! place only when every episode is written: a bad frame leaves nothing behind.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use reset_dataset::{
    DatasetSpec, Dtype, EpisodeRecord, FeatureInfo, LeRobotDataset, LeRobotWriter,
};
use serde_json::json;

use crate::serve::{CameraCalibration, FRAME_SIZE};

/// The columns LeRobot's writer adds to every episode itself.
const WRITER_OWN: [&str; 5] = [
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
];

/// Arguments of `reset-il data rectify`.
#[derive(Args, Debug)]
pub struct RectifyArgs {
    /// The LeRobot v3.0 dataset to convert.
    pub dataset: PathBuf,
    /// Where the converted dataset is written (must not exist).
    #[arg(long)]
    pub out: PathBuf,
    /// The camera's calibration (`{"image_width", "image_height", "table_corners_px"}`, as
    /// `policy serve --camera`).
    #[arg(long)]
    pub camera: PathBuf,
    /// The video feature to convert (the others are copied).
    #[arg(long, default_value = reset_datagen::CAMERA)]
    pub key: String,
    /// Draw a dataset in the simulator's view as the camera films it, instead of rectifying
    /// the camera's frames onto that view.
    #[arg(long)]
    pub to_camera: bool,
    #[arg(long)]
    pub json: bool,
}

/// Convert as `args` says; prints a summary (one JSON object with `--json`).
pub fn run_rectify(args: &RectifyArgs) -> Result<()> {
    let camera = CameraCalibration::load(&args.camera)?;
    let ds = LeRobotDataset::open(&args.dataset)
        .with_context(|| format!("{}: not a LeRobot dataset", args.dataset.display()))?;
    let info_path = args.dataset.join("meta/info.json");
    let fps = ds.fps() as f32;
    // What the converted camera's frames are, and what they must be on the way in.
    let (from, to) = if args.to_camera {
        (
            (FRAME_SIZE, FRAME_SIZE),
            (camera.image_width, camera.image_height),
        )
    } else {
        (
            (camera.image_width, camera.image_height),
            (FRAME_SIZE, FRAME_SIZE),
        )
    };
    let mut features = Vec::new();
    let mut videos = Vec::new();
    let mut found = false;
    for key in ds.info.features.keys() {
        if WRITER_OWN.contains(&key.as_str()) {
            continue;
        }
        let f = ds.info.feature(&info_path, key)?;
        match f.dtype {
            Dtype::Video => {
                let [h, w, 3] = f.shape[..] else {
                    bail!(
                        "{}: video `{key}` has shape {:?}, expected [height, width, 3]",
                        info_path.display(),
                        f.shape
                    );
                };
                let size = if *key == args.key {
                    found = true;
                    if (w as u32, h as u32) != from {
                        bail!(
                            "{}: `{key}` frames are {w}×{h}, but {} {}×{} frames",
                            info_path.display(),
                            if args.to_camera {
                                "--to-camera draws from the simulator's"
                            } else {
                                "the camera calibration is for"
                            },
                            from.0,
                            from.1
                        );
                    }
                    to
                } else {
                    (w as u32, h as u32)
                };
                features.push((key.clone(), FeatureInfo::video(size.1, size.0, fps)));
                videos.push(key.clone());
            }
            Dtype::Image | Dtype::String => bail!(
                "{}: feature `{key}` is stored as {:?}, which this converter does not carry \
                 over (videos and numeric features only)",
                info_path.display(),
                f.dtype
            ),
            _ => features.push((key.clone(), f)),
        }
    }
    if !found {
        bail!(
            "{}: no video feature `{}` (give the camera's key with --key)",
            info_path.display(),
            args.key
        );
    }
    let spec = DatasetSpec {
        fps,
        robot_type: ds.info.robot_type.clone(),
        features,
    };
    let mut writer = LeRobotWriter::create(&args.out, spec)?;
    let pb = crate::progress_bar(ds.num_episodes() as u64, "rectifying episodes".to_string());
    let mut frames_done = 0;
    for k in 0..ds.num_episodes() {
        let rows = ds.episode(k)?;
        let columns = rows
            .columns
            .iter()
            .filter(|(key, _)| !WRITER_OWN.contains(&key.as_str()))
            .map(|(key, c)| (key.clone(), c.clone()))
            .collect();
        let mut record = EpisodeRecord {
            task: rows.task.clone(),
            length: rows.len(),
            columns,
            videos: Vec::new(),
        };
        for key in &videos {
            let mut frames = ds.frames(k, key)?;
            if *key == args.key {
                frames = frames
                    .iter()
                    .map(|rgb| convert(&camera, rgb, from, args.to_camera))
                    .collect::<Result<_>>()
                    .with_context(|| format!("{}: episode {k}, `{key}`", args.dataset.display()))?;
            }
            record.videos.push((key.clone(), frames));
        }
        frames_done += record.length;
        writer.add_episode(&record)?;
        pb.inc(1);
    }
    let summary = writer.finish()?;
    pb.finish_and_clear();
    let report = json!({
        "dataset": args.dataset.display().to_string(),
        "out": summary.root.display().to_string(),
        "key": args.key,
        "direction": if args.to_camera { "to_camera" } else { "rectify" },
        "frame_size": [to.0, to.1],
        "episodes": summary.episodes,
        "frames": frames_done,
        "bytes": summary.bytes,
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "{}: {} episodes, {} frames of `{}` {} at {}×{} → {}",
            args.dataset.display(),
            summary.episodes,
            frames_done,
            args.key,
            if args.to_camera {
                "drawn as the camera films them"
            } else {
                "rectified onto the table's view"
            },
            to.0,
            to.1,
            summary.root.display()
        );
    }
    Ok(())
}

/// One frame of size `from` through the calibration: rectified onto the view, or the view
/// drawn as the camera films it.
fn convert(
    camera: &CameraCalibration,
    rgb: &[u8],
    from: (u32, u32),
    to_camera: bool,
) -> Result<Vec<u8>> {
    if to_camera {
        camera.project(rgb, FRAME_SIZE)
    } else {
        camera.rectify(rgb, from.0, from.1)
    }
}
