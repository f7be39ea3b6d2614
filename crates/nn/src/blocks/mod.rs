//! Building blocks, one per file, each tested against a plain-loop reference.
//!
//! | block | input → output |
//! |---|---|
//! | [`attention::MultiHeadAttention`] | `[B, L, D] → [B, L, D]` (causal and RoPE optional) |
//! | [`transformer::TransformerLayer`] / [`transformer::TransformerStack`] | `[B, L, D] → [B, L, D]` (pre-LN) |
//! | [`spatio_temporal::SpatioTemporalBlock`] | `[B, T, S, D] → [B, T, S, D]` (Genie-style) |
//! | [`pos_encoding`] | sinusoidal table `[L, D]` (and 2-D, `[H·W, D]`), learnable `[L, D]` |
//! | [`film::Film`] | `x [B, C, L]`, `cond [B, K]` → `[B, C, L]` |
//! | [`cond_res1d::ConditionalResidualBlock1d`] | `x [B, Cin, L]`, `cond [B, K]` → `[B, Cout, L]` |
//! | [`keypoint_cnn::KeypointCnn`] | image `[B, C, H, W]` → keypoints `[B, K, 2]` |

pub mod attention;
pub mod cond_res1d;
pub mod film;
pub mod keypoint_cnn;
pub mod pos_encoding;
pub mod rope;
pub mod spatio_temporal;
pub mod transformer;

#[cfg(test)]
pub(crate) mod naive;

pub use attention::{AttentionConfig, MultiHeadAttention};
pub use cond_res1d::{CondRes1dConfig, ConditionalResidualBlock1d};
pub use film::{Film, FilmConfig};
pub use keypoint_cnn::{spatial_softmax, KeypointCnn, KeypointCnnConfig};
pub use pos_encoding::{
    add_sinusoidal, sinusoidal_table, sinusoidal_table_2d, LearnedPositionConfig,
    LearnedPositionEncoding,
};
pub use spatio_temporal::{SpatioTemporalBlock, SpatioTemporalConfig};
pub use transformer::{TransformerConfig, TransformerLayer, TransformerStack};
