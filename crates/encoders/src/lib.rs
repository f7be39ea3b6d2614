//! `reset-encoders`: frozen image encoders behind one [`Encoder`] trait and an on-disk feature
//! cache.
//!
//! - [`dinov2`]: DINOv2 ViT-S/B/L/G/14 with and without registers, from Hugging Face
//!   safetensors checkpoints (`facebook/dinov2-*`, `facebook/dinov2-with-registers-*`).
//! - [`cnn`]: the default encoder, a small CNN trained on simulator frames with a supervised
//!   pretext task; needs no downloaded weights.
//! - [`cache`]: frozen features on disk keyed by encoder, weight hash and frame identity.
//!
//! Every encoder takes `[B, 3, H, W]` RGB in `[0, 1]` and returns a normalised patch grid
//! `[B, H_p, W_p, C]`; [`resize_grid`] brings grids to a common size (the authors resize
//! DINOv2's 16×16 to 20×20). Knows nothing of the simulator.

pub mod cache;
pub mod cnn;
pub mod dinov2;
pub mod encoder;
pub mod error;
mod hash;
mod interp;

/// burn, re-exported so that users name the same version (`reset_encoders::burn::prelude::Device`).
pub use burn;
pub use cache::{
    file_frame_key, CacheKey, CacheOutcome, CacheStats, FeatureCache, Features, FrameKey,
};
pub use cnn::{
    ensure_default_encoder, pretext_fingerprint, train_sim_cnn, OnStale, PretextData,
    PretextScores, SimCnn, SimCnnConfig, SimCnnEncoder, TrainOptions, TrainProgress, TrainReport,
    DEFAULT_ENCODER_PATH,
};
pub use dinov2::{Dinov2, Dinov2Config};
pub use encoder::{frames_from_rgb8, resize_grid, to_host, Encoder};
pub use error::{EncoderError, Result};
