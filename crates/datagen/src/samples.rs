//! Training samples for the three ReSET networks, from the generated datasets (paper §4.1–4.3,
//! DESIGN §1):
//!
//! - scene-score labels for every frame of every human video: the parabolic prior
//!   `C = α·(1 − (t/N)²)` with `N` the longest video, right-aligned so that every video ends at
//!   `t = N` (score 0: the scene is ready) and a short video starts with a lower score than a
//!   long one, as it needed less rearranging;
//! - flow samples from human videos: each video split into its actions by motion (re-tracking
//!   after each one), each action's 18-frame relative flow with its first frame;
//! - reduction samples from robot play: each primitive's clip (from the `play.primitive_index`
//!   column), its flow and the label read from the end-effector log (`observation.state`).
//!
//! Tracking is the caller's (`track_from(episode, start)`: tracks of frames `start..` queried on
//! frame `start`), so any tracker works: KLT on the frames, imported CoTracker files, or the
//! simulator's ground truth.

use std::ops::Range;

use reset_dataset::{Column, LeRobotDataset};
use reset_sim::PrimitiveClass;
use reset_tracks::split::{early_movers, split_retracking, SplitConfig};
use reset_tracks::{Flow, Sampling, TrackError, Tracks};
use serde::Serialize;

use crate::play_labels::{label_from_log, WorldLabel, SPLIT_GRID};
use crate::track_eval::GRID;
use crate::GenError;

/// The authors' score scale α.
pub const SCORE_ALPHA: f32 = 10.0;

/// Score labels of a video of `len` frames when the longest is `longest` frames:
/// `α·(1 − (t/N)²)` with `N = longest − 1` and `t = (N − (len − 1)) + i` for frame `i`
/// (right-aligned: the last frame is at `t = N`, score 0).
pub fn score_labels(len: usize, longest: usize, alpha: f32) -> Vec<f32> {
    let n = longest.max(len).saturating_sub(1).max(1) as f32;
    let offset = longest.max(len) - len;
    (0..len)
        .map(|i| {
            let t = (offset + i) as f32;
            alpha * (1.0 - (t / n) * (t / n))
        })
        .collect()
}

/// One frame's score label.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScoreSample {
    pub episode: usize,
    pub frame: usize,
    pub label: f32,
}

/// Score labels for every frame of every episode of a human-video dataset.
pub fn score_samples(ds: &LeRobotDataset) -> Result<Vec<ScoreSample>, GenError> {
    let lens: Vec<usize> = (0..ds.num_episodes())
        .map(|k| ds.episode(k).map(|e| e.len()))
        .collect::<Result<_, _>>()?;
    let longest = lens.iter().copied().max().unwrap_or(0);
    Ok(lens
        .iter()
        .enumerate()
        .flat_map(|(episode, &len)| {
            score_labels(len, longest, SCORE_ALPHA)
                .into_iter()
                .enumerate()
                .map(move |(frame, label)| ScoreSample {
                    episode,
                    frame,
                    label,
                })
        })
        .collect())
}

/// One action's flow and where it came from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlowSample {
    pub episode: usize,
    /// Frames of the sample in its episode: from where the previous action left the scene (or
    /// the video's start) to the end of this action; the first is the network's input image.
    pub frames: Range<usize>,
    /// 18-frame relative flow of the 20×20 grid queried on the first frame.
    pub flow: Flow,
}

/// Flow samples from human videos: `lens[k]` frames in episode `k`; `track(k, frames, grid)`
/// tracks `frames` of episode `k` with a `grid`×`grid` query grid laid on the first of them.
/// Videos are split on the dense [`SPLIT_GRID`] (thin objects show), flows are of the
/// networks' [`GRID`].
pub fn human_flow_samples(
    lens: &[usize],
    sampling: Sampling,
    track: impl FnMut(usize, Range<usize>, usize) -> Result<Tracks, TrackError>,
) -> Result<Vec<FlowSample>, TrackError> {
    human_flow_samples_split(lens, sampling, |_| Ok(None), track)
}

/// [`human_flow_samples`] with the actions of episode `k` given by `split(k)` where it returns
/// `Some` (e.g. [`reset_tracks::frame_split::split_by_frames`] on the decoded video, for a
/// tracker that loses what the hand covers), and split by re-tracking where it returns `None`.
pub fn human_flow_samples_split(
    lens: &[usize],
    sampling: Sampling,
    mut split: impl FnMut(usize) -> Result<Option<Vec<Range<usize>>>, TrackError>,
    mut track: impl FnMut(usize, Range<usize>, usize) -> Result<Tracks, TrackError>,
) -> Result<Vec<FlowSample>, TrackError> {
    let mut out = Vec::new();
    for (episode, &len) in lens.iter().enumerate() {
        let actions = match split(episode)? {
            Some(actions) => {
                if let Some(r) = actions.iter().find(|r| r.is_empty() || r.end > len) {
                    return Err(TrackError::Shape(format!(
                        "episode {episode}: action frames {r:?} do not fit its {len} frames"
                    )));
                }
                actions
            }
            None => split_retracking(len, &SplitConfig::default(), |s| {
                track(episode, s..len, SPLIT_GRID)
            })?,
        };
        // Each sample runs from where the scene was left (the video's first frame, or the
        // previous action's last) to the end of its action: the network's input is then a
        // scene as the robot will see it, before any hand reaches for the object, and the
        // flow is everything that happens to the scene in between. The hand's own points
        // (what moves first) are made still: the flow is the objects' motion.
        let mut lead_in = 0;
        for action in actions {
            let frames = lead_in.min(action.start)..action.end;
            lead_in = action.end.saturating_sub(1);
            out.push(flow_sample(episode, frames, sampling, |f| {
                track(episode, f, GRID)
            })?);
        }
    }
    Ok(out)
}

/// The flow sample of `frames` of `episode`, tracked by `track` (a [`GRID`] query grid on the
/// first frame), with the manipulator's points (what moves first) made still.
pub fn flow_sample(
    episode: usize,
    frames: Range<usize>,
    sampling: Sampling,
    track: impl FnOnce(Range<usize>) -> Result<Tracks, TrackError>,
) -> Result<FlowSample, TrackError> {
    let clip = track(frames.clone())?;
    Ok(FlowSample {
        episode,
        flow: object_flow(&clip, sampling)?,
        frames,
    })
}

/// The flow of a clip with the manipulator's points (what moves first: the hand, the arm)
/// made still, so that it is the objects' motion, which the flow generator predicts and the
/// reduction policy reads.
fn object_flow(clip: &Tracks, sampling: Sampling) -> Result<Flow, TrackError> {
    let manipulator = early_movers(clip, 2, SplitConfig::default().move_px);
    Ok(Flow::of_clip(clip, sampling)?.with_still(&manipulator))
}

/// One robot-play primitive: its flow and its label from the end-effector log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlaySample {
    pub episode: usize,
    pub frames: Range<usize>,
    pub flow: Flow,
    /// Class and `[start x, start y, end x, end y, angle]` in metres/radians.
    pub label: WorldLabel,
    /// The class the play agent executed (`play.primitive_class`), for checking.
    pub executed: Option<PrimitiveClass>,
}

/// The primitive clips of one play episode: maximal runs of equal `play.primitive_index`
/// (−1 = between primitives, skipped), each extended by the frame before it.
pub fn primitive_ranges(primitive_index: &[i64]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < primitive_index.len() {
        let p = primitive_index[i];
        let start = i;
        while i < primitive_index.len() && primitive_index[i] == p {
            i += 1;
        }
        if p >= 0 {
            out.push(start.saturating_sub(1)..i);
        }
    }
    out
}

/// Reduction-policy samples from a robot-play dataset; `track(k, frames)` tracks the given
/// frames of episode `k`, queried on the first. Clips shorter than 3 frames or without
/// gripper contact are skipped.
pub fn play_samples(
    ds: &LeRobotDataset,
    sampling: Sampling,
    mut track: impl FnMut(usize, Range<usize>) -> Result<Tracks, TrackError>,
) -> Result<Vec<PlaySample>, GenError> {
    let mut out = Vec::new();
    for episode in 0..ds.num_episodes() {
        let Some(PlayLog {
            state,
            primitive_index,
            classes,
        }) = play_log(ds, episode)?
        else {
            return Err(missing_column(ds, episode, "observation.state"));
        };
        for frames in primitive_ranges(&primitive_index) {
            if frames.len() < 3 {
                continue;
            }
            let Some(label) = label_from_log(&state[frames.clone()]) else {
                continue;
            };
            let tracks = track(episode, frames.clone())?;
            let clip = truncate(&tracks, frames.len())?;
            let executed = executed_at(classes.as_deref(), frames.end - 1);
            out.push(PlaySample {
                episode,
                flow: object_flow(&clip, sampling)?,
                frames,
                label,
                executed,
            });
        }
    }
    Ok(out)
}

/// One robot-play episode's end-effector log as the dataset records it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlayLog {
    /// Per frame `[x, y, θ, closed, pressed]` (`observation.state`).
    pub state: Vec<[f32; 5]>,
    /// Per frame the running primitive, −1 between primitives (`play.primitive_index`).
    pub primitive_index: Vec<i64>,
    /// Per frame the class the play agent ran (`play.primitive_class`), where recorded.
    pub classes: Option<Vec<i64>>,
}

fn missing_column(ds: &LeRobotDataset, episode: usize, key: &str) -> GenError {
    GenError::Invalid(format!(
        "{}: episode {episode} has no `{key}` column (is this a robot-play dataset?)",
        ds.root().display()
    ))
}

/// The end-effector log of `episode`: `None` when the dataset records none (neither
/// `observation.state` nor `play.primitive_index`, as in human videos); an error when only one
/// of them is there or their types are wrong.
pub fn play_log(ds: &LeRobotDataset, episode: usize) -> Result<Option<PlayLog>, GenError> {
    let rows = ds.episode(episode)?;
    let (state, index) = match (
        rows.get("observation.state"),
        rows.get("play.primitive_index"),
    ) {
        (None, None) => return Ok(None),
        (None, Some(_)) => return Err(missing_column(ds, episode, "observation.state")),
        (Some(_), None) => return Err(missing_column(ds, episode, "play.primitive_index")),
        (Some(s), Some(i)) => (s, i),
    };
    let (
        Column::F32 {
            width: 5,
            data: state,
        },
        Column::I64 { data: index, .. },
    ) = (state, index)
    else {
        return Err(GenError::Invalid(format!(
            "{}: `observation.state` must be float32 × 5 and `play.primitive_index` int64",
            ds.root().display()
        )));
    };
    Ok(Some(PlayLog {
        state: state
            .chunks_exact(5)
            .map(|c| [c[0], c[1], c[2], c[3], c[4]])
            .collect(),
        primitive_index: index.clone(),
        classes: classes_column(&rows),
    }))
}

/// `play.primitive_class`, where the episode records it.
fn classes_column(rows: &reset_dataset::EpisodeRows) -> Option<Vec<i64>> {
    match rows.get("play.primitive_class") {
        Some(Column::I64 { data, .. }) => Some(data.clone()),
        _ => None,
    }
}

/// The executed class at `frame` of a `play.primitive_class` column.
fn executed_at(classes: Option<&[i64]>, frame: usize) -> Option<PrimitiveClass> {
    classes
        .and_then(|c| c.get(frame))
        .and_then(|&c| PrimitiveClass::ALL.get(c as usize).copied())
}

/// [`play_samples`] for play recorded without an end-effector log: each episode's video
/// (`frames(k)`, RGB at the camera's size) is cut into primitives and labelled by reading the
/// gripper as `look` describes it ([`crate::play_labels::label_play_video`]; the simulated
/// one: [`crate::play_labels::sim_gripper_look`]); `track(k, frames)` gives the flows as
/// before. `executed` comes from `play.primitive_class` where the dataset has it.
pub fn play_samples_from_video(
    ds: &LeRobotDataset,
    sampling: Sampling,
    look: &reset_tracks::gripper::GripperLook,
    mut frames_of: impl FnMut(usize) -> Result<Vec<Vec<u8>>, GenError>,
    mut track: impl FnMut(usize, Range<usize>) -> Result<Tracks, TrackError>,
) -> Result<Vec<PlaySample>, GenError> {
    let camera = reset_render::Camera::new(crate::IMAGE_SIZE, crate::IMAGE_SIZE);
    let mut out = Vec::new();
    for episode in 0..ds.num_episodes() {
        let frames = frames_of(episode)?;
        let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let classes = classes_column(&ds.episode(episode)?);
        let found = crate::play_labels::label_play_video(&refs, &camera, look).map_err(|e| {
            GenError::Invalid(format!("{}: episode {episode}: {e}", ds.root().display()))
        })?;
        for p in found {
            if p.frames.len() < 3 {
                continue;
            }
            let tracks = track(episode, p.frames.clone())?;
            let clip = truncate(&tracks, p.frames.len())?;
            // The class the agent ran when it let go (the clip's second-to-last frame: its
            // last is the one after).
            let executed = executed_at(classes.as_deref(), p.frames.end.saturating_sub(2));
            out.push(PlaySample {
                episode,
                flow: object_flow(&clip, sampling)?,
                frames: p.frames,
                label: p.label,
                executed,
            });
        }
    }
    Ok(out)
}

/// The first `frames` frames of `tracks`.
fn truncate(tracks: &Tracks, frames: usize) -> Result<Tracks, TrackError> {
    if tracks.frames() < frames {
        return Err(TrackError::Shape(format!(
            "tracks have {} frames, the clip needs {frames}",
            tracks.frames()
        )));
    }
    let n = tracks.points();
    Tracks::new(
        frames,
        n,
        tracks.xy()[..frames * n].to_vec(),
        tracks.visible()[..frames * n].to_vec(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn score_labels_are_the_right_aligned_parabola() {
        // Longest video: 11 frames, N = 10: 10·(1 − (i/10)²).
        let long = score_labels(11, 11, 10.0);
        assert_eq!(long[0], 10.0);
        assert!((long[5] - 7.5).abs() < 1e-6);
        assert_eq!(long[10], 0.0);
        // A 6-frame video ends at t = 10 too: it starts at t = 5.
        let short = score_labels(6, 11, 10.0);
        assert_eq!(short.len(), 6);
        assert!((short[0] - 7.5).abs() < 1e-6);
        assert_eq!(short[5], 0.0);
        assert!(short.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn primitive_ranges_follow_the_index_column() {
        let idx = [-1, -1, 0, 0, 0, 1, 1, -1, 2];
        assert_eq!(primitive_ranges(&idx), vec![1..5, 4..7, 7..9]);
        assert!(primitive_ranges(&[-1, -1]).is_empty());
    }

    #[test]
    fn human_flow_samples_cut_one_flow_per_action() {
        // Two points; point 0 moves 3 px/frame during frames 4..10, point 1 during 16..22.
        let len = 26;
        let make = |start: usize| {
            let mut xy = Vec::new();
            let mut pos = [[50.0f32, 50.0], [150.0, 150.0]];
            for f in 0..len {
                if (4..10).contains(&f) {
                    pos[0][0] += 3.0;
                }
                if (16..22).contains(&f) {
                    pos[1][1] += 3.0;
                }
                if f >= start {
                    xy.extend_from_slice(&pos);
                }
            }
            Tracks::new(len - start, 2, xy, vec![true; (len - start) * 2])
        };
        let s = human_flow_samples(&[len], Sampling::Even, |_, frames, _| {
            let t = make(frames.start)?;
            truncate(&t, frames.len())
        })
        .unwrap();
        assert_eq!(s.len(), 2, "{s:?}");
        // Each sample starts where the scene was left: the video's start, then the first
        // action's last frame.
        assert_eq!(s[0].frames.start, 0);
        assert_eq!(s[1].frames.start, s[0].frames.end - 1);
        // 18 px each (less the interpolated deltas under a pixel, which are zeroed as jitter).
        let near = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) < 1.0;
        assert!(
            near(s[0].flow.total(0), [18.0, 0.0]),
            "{:?}",
            s[0].flow.total(0)
        );
        assert_eq!(s[0].flow.total(1), [0.0, 0.0]);
        assert!(
            near(s[1].flow.total(1), [0.0, 18.0]),
            "{:?}",
            s[1].flow.total(1)
        );
        assert_eq!((s[0].flow.steps, s[0].flow.points), (17, 2));
    }

    #[test]
    fn the_play_log_is_read_whole_or_refused_clearly() {
        use reset_dataset::{DatasetSpec, Dtype, EpisodeRecord, FeatureInfo, LeRobotWriter};
        // A two-frame dataset with the given columns.
        let write = |name: &str, columns: Vec<(&str, Column)>| {
            let dir =
                std::env::temp_dir().join(format!("reset-play-log-{}-{name}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            let features = columns
                .iter()
                .map(|(k, c)| {
                    let dtype = match c {
                        Column::I64 { .. } => Dtype::Int64,
                        _ => Dtype::Float32,
                    };
                    (k.to_string(), FeatureInfo::vector(dtype, c.width(), None))
                })
                .collect();
            let spec = DatasetSpec {
                fps: 10.0,
                robot_type: None,
                features,
            };
            let mut w = LeRobotWriter::create(&dir, spec).unwrap();
            w.add_episode(&EpisodeRecord {
                task: "t".into(),
                length: 2,
                columns: columns.into_iter().map(|(k, c)| (k.into(), c)).collect(),
                videos: vec![],
            })
            .unwrap();
            w.finish().unwrap();
            (LeRobotDataset::open(&dir).unwrap(), dir)
        };
        let state = || Column::F32 {
            width: 5,
            data: (0..10).map(|v| v as f32).collect(),
        };
        let index = || Column::I64 {
            width: 1,
            data: vec![-1, 0],
        };
        let (ds, dir) = write(
            "whole",
            vec![
                ("observation.state", state()),
                ("play.primitive_index", index()),
            ],
        );
        let log = play_log(&ds, 0).unwrap().expect("a log");
        assert_eq!(log.state[1], [5.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!((log.primitive_index, log.classes), (vec![-1, 0], None));
        std::fs::remove_dir_all(dir).unwrap();
        // No log columns at all (human videos): no log.
        let other = Column::F32 {
            width: 1,
            data: vec![0.0; 2],
        };
        let (ds, dir) = write("none", vec![("x", other)]);
        assert_eq!(play_log(&ds, 0).unwrap(), None);
        std::fs::remove_dir_all(dir).unwrap();
        // Half a log names the missing column; a wrong type says what is expected.
        let (ds, dir) = write("half", vec![("observation.state", state())]);
        let err = play_log(&ds, 0).unwrap_err().to_string();
        assert!(
            err.contains("play.primitive_index") && err.contains("reset-play-log"),
            "{err}"
        );
        std::fs::remove_dir_all(dir).unwrap();
        let narrow = Column::F32 {
            width: 4,
            data: vec![0.0; 8],
        };
        let (ds, dir) = write(
            "narrow",
            vec![
                ("observation.state", narrow),
                ("play.primitive_index", index()),
            ],
        );
        let err = play_log(&ds, 0).unwrap_err().to_string();
        assert!(err.contains("float32 × 5"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    #[allow(clippy::single_range_in_vec_init)] // a list of one action, not a range's items
    fn given_actions_replace_the_retracking_split() {
        // Point 0 moves 3 px/frame during frames 4..10; the caller says the video holds one
        // action, frames 3..11, so no re-tracking search runs: every track call is a flow.
        let len = 16;
        let make = |frames: Range<usize>| {
            let mut xy = Vec::new();
            let mut x = 50.0f32;
            for f in 0..len {
                if (4..10).contains(&f) {
                    x += 3.0;
                }
                if frames.contains(&f) {
                    xy.extend_from_slice(&[[x, 50.0], [150.0, 150.0]]);
                }
            }
            Tracks::new(frames.len(), 2, xy, vec![true; frames.len() * 2])
        };
        let mut calls = Vec::new();
        let s = human_flow_samples_split(
            &[len],
            Sampling::Even,
            |_| Ok(Some(vec![3..11])),
            |_, frames, grid| {
                calls.push((frames.clone(), grid));
                make(frames)
            },
        )
        .unwrap();
        assert_eq!(s.len(), 1);
        assert_eq!(
            s[0].frames,
            0..11,
            "from the video's start to the action's end"
        );
        assert_eq!(calls, vec![(0..11, GRID)]);
        // Actions outside the video are one clear error.
        let e = human_flow_samples_split(
            &[len],
            Sampling::Even,
            |_| Ok(Some(vec![3..40])),
            |_, frames, _| make(frames),
        )
        .unwrap_err();
        assert!(e.to_string().contains("3..40"), "{e}");
    }
}
