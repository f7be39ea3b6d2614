//! `reset-models`: the three networks of ReSET (Dai, Keyser & Losey, "Prepare Before You Act",
//! §4), one file per model, each with a serde config that has a `cpu` preset (the default,
//! sized to train in minutes on two cores) and a `paper` preset (the authors' sizes):
//!
//! - [`score`]: scene-score network `f`, patch grid → scalar score;
//! - [`flow_generator`]: flow generator `g`, patch grid (+ instruction) → the 20×20 grid's
//!   relative flow over 17 steps, a Genie-style spatio-temporal transformer;
//! - [`reduction`]: reduction policy `π′`, flow + image → primitive class and parameters;
//! - [`naive`]: the ReSET-Naive baseline, image → primitive directly;
//! - [`diffusion_policy`]: the base policy (Chi et al.'s CNN Diffusion Policy, DDPM or flow
//!   matching), images + state (+ instruction) → an action chunk;
//! - [`dynamics`]: the Dynamics-DP baseline's dynamics model, object state + primitive →
//!   per-object change (state-based: it reads `sim.objects`, not images).
//!
//! Every network but [`dynamics`] takes the frozen encoder's normalised patch grid
//! `[B, H_p, W_p, C]` (`reset-encoders`), so any encoder works with any network. Training loops live with the
//! command-line program; these files own the architectures and their losses.

pub mod diffusion_policy;
pub mod dynamics;
pub mod flow_generator;
pub mod naive;
pub mod reduction;
pub mod score;
