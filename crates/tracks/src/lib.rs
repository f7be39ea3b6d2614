//! Point tracking for ReSET: the [`Tracks`] type every tracker produces, the [`Tracker`]
//! interface, query grids ([`grid_queries`]), a fast pyramidal Lucas–Kanade tracker
//! ([`klt::KltTracker`], Bouguet / OpenCV `calcOpticalFlowPyrLK` with forward–backward
//! checking), import of CoTracker3 output saved from Python ([`cotracker`]), and synthetic
//! sequences with known motion ([`synth`]); and what ReSET does with tracks: resampling to
//! 18-frame relative flow ([`flow`]), splitting a video into actions by motion ([`split`] from tracks, [`frame_split`] from the
//! frames alone),
//! video-only labelling of robot-play clips ([`label`] from tracks, [`gripper`] from the
//! gripper seen in the frames) and nearest-flow pairing ([`pairing`]).
//!
//! ```
//! use reset_tracks::{grid_queries, klt::KltTracker, synth, Tracker};
//! let tex = synth::Texture::new(1, 32);
//! let q = grid_queries(64, 64, 4);
//! let (frames, truth) = synth::translating(&tex, 64, 64, 3, [1.3, -0.7], &q);
//! let frames: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
//! let tracks = KltTracker::default().track(&frames, 64, 64, &q).unwrap();
//! assert_eq!((tracks.frames(), tracks.points()), (3, 16));
//! let (p, visible) = tracks.at(2, 5);
//! assert!(visible && (p[0] - truth[2][5][0]).abs() < 0.2);
//! ```

#![warn(missing_docs)]

pub mod augment;
pub mod cotracker;
mod error;
pub mod flow;
pub mod frame_split;
pub mod gripper;
pub mod klt;
pub mod label;
pub mod npy_write;
pub mod pairing;
pub mod rigid;
pub mod split;
pub mod synth;
mod tracks;

pub use cotracker::{load_cotracker_npy, load_cotracker_npz, CoTrackerImport};
pub use error::TrackError;
pub use flow::{Flow, Sampling, FLOW_FRAMES};
pub use klt::{bench, BenchReport, KltConfig, KltTracker};
pub use tracks::{check_input, grid_queries, Tracker, Tracks};
