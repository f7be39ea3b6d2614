//! Compares the schedulers with Hugging Face diffusers 0.35.2 (`DDPMScheduler`,
//! `DDIMScheduler`) on the values written by `fixtures/make_diffusers_fixture.py`: diffusers'
//! own float32 results at 1e-5, and its float64 results (same code, f64 tables) at 1e-6.
//!
//! The float32 step cases are run with diffusers' own float32 ᾱ table
//! ([`NoiseSchedule::from_alphas_cumprod`]): float32 rounding of ᾱ near 1 moves coefficients
//! such as (1 − ᾱ_prev)/(1 − ᾱ_t) by up to 1e-4 relative (`scaled_linear`, t = 10), which says
//! nothing about the step. The f64 cases use this crate's own tables.
//!
//! Tolerances are relative for values above 1: without clipping, x̂₀ at the noisiest
//! `squaredcos_cap_v2` step is (x_t − √(1−ᾱ)·ε̂)/√ᾱ with ᾱ ≈ 2.4e-7, which reaches ±30, and
//! float32 carries only about 7 significant digits.

use std::collections::BTreeMap;

use reset_diffusion::{
    BetaSchedule, DdimConfig, DdimScheduler, DdpmConfig, DdpmScheduler, NoiseSchedule,
    PredictionType, TimestepSpacing, VarianceType,
};
use serde::Deserialize;

const TOL_F32: f64 = 1e-5;
const TOL_F64: f64 = 1e-6;

#[derive(Deserialize)]
struct Fixture {
    meta: Meta,
    inputs: BTreeMap<String, Vec<f64>>,
    alphas_cumprod: BTreeMap<String, Precisions<Vec<f64>>>,
    add_noise: Vec<AddNoiseCase>,
    ddpm_timesteps: Vec<TimestepsCase>,
    ddim_timesteps: Vec<TimestepsCase>,
    ddpm_step: Vec<DdpmCase>,
    ddim_step: Vec<DdimCase>,
}

#[derive(Deserialize)]
struct Meta {
    num_train_timesteps: usize,
    beta_start: f64,
    beta_end: f64,
}

#[derive(Deserialize)]
struct Precisions<T> {
    f32: T,
    f64: T,
}

#[derive(Deserialize)]
struct AddNoiseCase {
    beta_schedule: BetaSchedule,
    t: usize,
    #[serde(flatten)]
    out: Precisions<Vec<f64>>,
}

#[derive(Deserialize)]
struct TimestepsCase {
    timestep_spacing: TimestepSpacing,
    num_inference_steps: usize,
    steps_offset: usize,
    timesteps: Vec<usize>,
}

#[derive(Deserialize)]
struct StepResult {
    prev_sample: Vec<f64>,
    pred_original_sample: Vec<f64>,
}

#[derive(Deserialize)]
struct DdpmCase {
    beta_schedule: BetaSchedule,
    prediction_type: PredictionType,
    variance_type: VarianceType,
    clip_sample: bool,
    num_inference_steps: Option<usize>,
    steps_offset: usize,
    t: usize,
    #[serde(flatten)]
    out: Precisions<StepResult>,
}

#[derive(Deserialize)]
struct DdimCase {
    beta_schedule: BetaSchedule,
    prediction_type: PredictionType,
    clip_sample: bool,
    set_alpha_to_one: bool,
    num_inference_steps: usize,
    steps_offset: usize,
    t: usize,
    eta: f64,
    #[serde(flatten)]
    out: Precisions<StepResult>,
}

fn fixture() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/diffusers_fixture.json"
    );
    let text = std::fs::read_to_string(path).expect("read the diffusers fixture");
    serde_json::from_str(&text).expect("parse the diffusers fixture")
}

impl Fixture {
    fn input32(&self, name: &str) -> Vec<f32> {
        self.inputs[name].iter().map(|&v| v as f32).collect()
    }
    fn input64(&self, name: &str) -> Vec<f64> {
        self.inputs[name].clone()
    }
}

fn assert_close<T: Copy + Into<f64>>(got: &[T], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let g: f64 = g.into();
        assert!(
            (g - w).abs() <= tol * w.abs().max(1.0),
            "{what}[{i}]: got {g}, diffusers {w} (|diff| {:e} > {tol:e}·max(1, |want|))",
            (g - w).abs()
        );
    }
}

#[test]
fn alphas_cumprod_match_diffusers() {
    let f = fixture();
    assert_eq!(f.alphas_cumprod.len(), 3);
    for (name, want) in &f.alphas_cumprod {
        let s = NoiseSchedule::new(
            name.parse().unwrap(),
            f.meta.num_train_timesteps,
            f.meta.beta_start,
            f.meta.beta_end,
        )
        .unwrap();
        assert_close(s.alphas_cumprod(), &want.f32, TOL_F32, name);
        assert_close(s.alphas_cumprod(), &want.f64, 1e-12, name);
    }
}

#[test]
fn add_noise_matches_diffusers() {
    let f = fixture();
    for c in &f.add_noise {
        let s = NoiseSchedule::new(
            c.beta_schedule,
            f.meta.num_train_timesteps,
            f.meta.beta_start,
            f.meta.beta_end,
        )
        .unwrap();
        let what = format!("add_noise {} t={}", c.beta_schedule, c.t);
        let got32 = s
            .add_noise(&f.input32("x0"), &f.input32("noise"), c.t)
            .unwrap();
        assert_close(&got32, &c.out.f32, TOL_F32, &what);
        let got64 = s
            .add_noise(&f.input64("x0"), &f.input64("noise"), c.t)
            .unwrap();
        assert_close(&got64, &c.out.f64, TOL_F64, &what);
    }
}

#[test]
fn inference_timesteps_match_diffusers() {
    let f = fixture();
    assert!(f.ddim_timesteps.len() >= 4);
    for c in &f.ddpm_timesteps {
        let mut s = DdpmScheduler::new(DdpmConfig {
            num_train_timesteps: f.meta.num_train_timesteps,
            timestep_spacing: c.timestep_spacing,
            steps_offset: c.steps_offset,
            ..DdpmConfig::default()
        })
        .unwrap();
        s.set_timesteps(c.num_inference_steps).unwrap();
        assert_eq!(
            s.timesteps(),
            &c.timesteps[..],
            "DDPM {} n={} offset={}",
            c.timestep_spacing,
            c.num_inference_steps,
            c.steps_offset
        );
    }
    for c in &f.ddim_timesteps {
        let mut s = DdimScheduler::new(DdimConfig {
            num_train_timesteps: f.meta.num_train_timesteps,
            timestep_spacing: c.timestep_spacing,
            steps_offset: c.steps_offset,
            ..DdimConfig::default()
        })
        .unwrap();
        s.set_timesteps(c.num_inference_steps).unwrap();
        assert_eq!(
            s.timesteps(),
            &c.timesteps[..],
            "DDIM {} n={} offset={}",
            c.timestep_spacing,
            c.num_inference_steps,
            c.steps_offset
        );
    }
}

#[test]
fn ddpm_step_matches_diffusers() {
    let f = fixture();
    assert!(f.ddpm_step.len() >= 20);
    for c in &f.ddpm_step {
        let config = DdpmConfig {
            num_train_timesteps: f.meta.num_train_timesteps,
            beta_start: f.meta.beta_start,
            beta_end: f.meta.beta_end,
            beta_schedule: c.beta_schedule,
            variance_type: c.variance_type,
            clip_sample: c.clip_sample,
            prediction_type: c.prediction_type,
            steps_offset: c.steps_offset,
            ..DdpmConfig::default()
        };
        let table32 = f.alphas_cumprod[c.beta_schedule.as_str()].f32.clone();
        let mut s = DdpmScheduler::new(config.clone()).unwrap();
        let mut s32 = DdpmScheduler::with_schedule(
            config,
            NoiseSchedule::from_alphas_cumprod(table32).unwrap(),
        )
        .unwrap();
        if let Some(n) = c.num_inference_steps {
            s.set_timesteps(n).unwrap();
            s32.set_timesteps(n).unwrap();
        }
        let what = format!(
            "DDPM {} {} {} clip={} n={:?} offset={} t={}",
            c.beta_schedule,
            c.prediction_type,
            c.variance_type,
            c.clip_sample,
            c.num_inference_steps,
            c.steps_offset,
            c.t
        );
        let (m, x, z) = (
            f.input32("model_output"),
            f.input32("sample"),
            f.input32("variance_noise"),
        );
        let r = s32.step(&m, c.t, &x, Some(&z)).unwrap();
        assert_close(&r.prev_sample, &c.out.f32.prev_sample, TOL_F32, &what);
        assert_close(
            &r.pred_original_sample,
            &c.out.f32.pred_original_sample,
            TOL_F32,
            &what,
        );
        let (m, x, z) = (
            f.input64("model_output"),
            f.input64("sample"),
            f.input64("variance_noise"),
        );
        let r = s.step(&m, c.t, &x, Some(&z)).unwrap();
        assert_close(&r.prev_sample, &c.out.f64.prev_sample, TOL_F64, &what);
        assert_close(
            &r.pred_original_sample,
            &c.out.f64.pred_original_sample,
            TOL_F64,
            &what,
        );
    }
}

#[test]
fn ddim_step_matches_diffusers() {
    let f = fixture();
    assert!(f.ddim_step.len() >= 20);
    for c in &f.ddim_step {
        let config = DdimConfig {
            num_train_timesteps: f.meta.num_train_timesteps,
            beta_start: f.meta.beta_start,
            beta_end: f.meta.beta_end,
            beta_schedule: c.beta_schedule,
            clip_sample: c.clip_sample,
            set_alpha_to_one: c.set_alpha_to_one,
            prediction_type: c.prediction_type,
            steps_offset: c.steps_offset,
            ..DdimConfig::default()
        };
        let table32 = f.alphas_cumprod[c.beta_schedule.as_str()].f32.clone();
        let mut s = DdimScheduler::new(config.clone()).unwrap();
        let mut s32 = DdimScheduler::with_schedule(
            config,
            NoiseSchedule::from_alphas_cumprod(table32).unwrap(),
        )
        .unwrap();
        s.set_timesteps(c.num_inference_steps).unwrap();
        s32.set_timesteps(c.num_inference_steps).unwrap();
        let what = format!(
            "DDIM {} {} clip={} one={} n={} offset={} t={} eta={}",
            c.beta_schedule,
            c.prediction_type,
            c.clip_sample,
            c.set_alpha_to_one,
            c.num_inference_steps,
            c.steps_offset,
            c.t,
            c.eta
        );
        let (m, x, z) = (
            f.input32("model_output"),
            f.input32("sample"),
            f.input32("variance_noise"),
        );
        let noise = (c.eta > 0.0).then_some(&z[..]);
        let r = s32.step(&m, c.t, &x, c.eta, noise).unwrap();
        assert_close(&r.prev_sample, &c.out.f32.prev_sample, TOL_F32, &what);
        assert_close(
            &r.pred_original_sample,
            &c.out.f32.pred_original_sample,
            TOL_F32,
            &what,
        );
        let (m, x, z) = (
            f.input64("model_output"),
            f.input64("sample"),
            f.input64("variance_noise"),
        );
        let noise = (c.eta > 0.0).then_some(&z[..]);
        let r = s.step(&m, c.t, &x, c.eta, noise).unwrap();
        assert_close(&r.prev_sample, &c.out.f64.prev_sample, TOL_F64, &what);
        assert_close(
            &r.pred_original_sample,
            &c.out.f64.pred_original_sample,
            TOL_F64,
            &what,
        );
    }
}
