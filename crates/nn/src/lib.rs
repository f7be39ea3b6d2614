//! `reset-nn`: the neural-network foundation shared by the ReSET networks and the Diffusion
//! Policy: run-time device selection, tested building blocks, training
//! utilities and checkpoints. Knows nothing of the simulator or the data formats.
//!
//! - [`device`]: `cpu` / `cuda:N` chosen at run time.
//! - [`blocks`]: attention, transformer, spatio-temporal, position encodings, FiLM, 1-D
//!   conditional residual block, keypoint CNN.
//! - [`fused`]: LayerNorm, bias + GELU and packed-QKV attention as single autodiff nodes with
//!   hand-written backward passes (Flex CPU backend; composed ops elsewhere).
//! - [`rng`], [`init`]: seeded generator and deterministic parameter construction.
//! - [`bench`]: our transformer vs burn's stock encoder, training-step timing.
//! - [`demo`]: `fit-demo`, a tiny model trained with all of the above (crash/resume fixture).
//! - [`train`]: batching, LR schedule, clipping, EMA, NaN guard, metrics, plots, checkpoints.

pub mod bench;
pub mod blocks;
pub mod demo;
pub mod device;
pub mod fused;
pub mod init;
pub mod rng;
pub mod train;

pub use device::{parse_device, parse_train_device, DeviceError, DeviceSpec};
pub use init::Init;
pub use rng::NnRng;
