//! # reset-dataset
//!
//! Episode datasets in the formats the robot-learning world already uses, independent of any
//! simulator or neural network:
//! - the **LeRobotDataset v3.0** layout (`meta/info.json`, `meta/stats.json`,
//!   `meta/tasks.parquet`, `meta/episodes/…parquet`, shared `data/chunk-XXX/file-XXX.parquet`
//!   and `videos/<camera>/chunk-XXX/file-XXX.mp4`), written by [`LeRobotWriter`] and read by
//!   [`LeRobotDataset`] — including datasets written by the `lerobot` package itself;
//! - H.264 MP4 video through `reset-video` (no system library);
//! - training windows over episodes with edge padding and min-max normalisation, as
//!   Diffusion Policy samples them ([`windows`]).
//!
//! Writes are atomic: a dataset appears at its root only once it is complete.

pub mod error;
pub mod fsutil;
pub mod meta;
pub mod reader;
pub mod table;
pub mod windows;
pub mod writer;
pub mod zarr;

pub use error::{DatasetError, Result};
pub use meta::{Dtype, FeatureInfo, FeatureStats, Info};
pub use reader::{validate, EpisodeIndex, EpisodeInstructions, EpisodeRows, LeRobotDataset};
pub use table::Column;
pub use windows::{gather, windows, MinMax, Window, WindowSpec};
pub use writer::{DatasetSpec, EpisodeRecord, LeRobotWriter, WriteSummary};
pub use zarr::ReplayBuffer;
