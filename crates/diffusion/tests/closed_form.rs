//! Hand-checked properties: closed forms of the schedules, exact recovery by DDIM with a
//! perfect predictor, DDPM/DDIM identities, flow-matching Euler integration, typed errors.

use reset_diffusion::flow::PI0_BETA_ALPHA;
use reset_diffusion::schedule::{squaredcos_alpha_bar, SQUAREDCOS_MAX_BETA};
use reset_diffusion::{
    inference_timesteps, uniform_timestep, BetaSchedule, DdimConfig, DdimScheduler, DdpmConfig,
    DdpmScheduler, DiffusionError, FlowMatching, FlowMatchingConfig, NoiseSchedule, PredictionType,
    SplitMix64, TimeSampling, TimestepSpacing, VarianceType,
};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn squaredcos_alphas_cumprod_closed_form() {
    let n = 100;
    let s = NoiseSchedule::new(BetaSchedule::SquaredCosCapV2, n, 0.0, 0.0).unwrap();
    let ac = s.alphas_cumprod();
    let f0 = squaredcos_alpha_bar(0.0);
    // The product telescopes while no beta is capped: ᾱ_t = f((t+1)/T) / f(0).
    // ᾱ_0 = cos²((1/T + s)/(1 + s)·π/2) / cos²(s/(1 + s)·π/2), s = 0.008.
    let half_pi = std::f64::consts::FRAC_PI_2;
    let num = ((0.01 + 0.008) / 1.008 * half_pi).cos();
    let den = (0.008 / 1.008 * half_pi).cos();
    assert!(close(ac[0], (num / den).powi(2), 1e-15));
    assert!(close(ac[0], 0.999_368_718_401_658_3, 1e-15));
    for (t, &a) in ac.iter().enumerate().take(n - 1) {
        let want = squaredcos_alpha_bar((t + 1) as f64 / n as f64) / f0;
        assert!(close(a, want, 1e-12), "t={t}: {a} vs {want}");
    }
    // At the end f(1) = cos²(π/2) ≈ 0, so the last beta is capped at 0.999.
    assert_eq!(s.betas()[n - 1], SQUAREDCOS_MAX_BETA);
    assert!(close(
        ac[n - 1],
        ac[n - 2] * (1.0 - SQUAREDCOS_MAX_BETA),
        1e-18
    ));
    assert!(ac[n - 1] < 3e-7 && ac[n - 1] > 2e-7);
    // ᾱ is strictly decreasing.
    assert!(ac.windows(2).all(|w| w[1] < w[0]));
}

#[test]
fn linear_schedules_closed_form() {
    let s = NoiseSchedule::new(BetaSchedule::Linear, 5, 0.1, 0.5).unwrap();
    let want = [0.1, 0.2, 0.3, 0.4, 0.5];
    for (b, w) in s.betas().iter().zip(want) {
        assert!(close(*b, w, 1e-15));
    }
    let prod: f64 = want.iter().map(|b| 1.0 - b).product();
    assert!(close(s.alphas_cumprod()[4], prod, 1e-15));
    let s = NoiseSchedule::new(BetaSchedule::ScaledLinear, 3, 0.01, 0.09).unwrap();
    for (b, w) in s.betas().iter().zip([0.01, 0.04, 0.09]) {
        assert!(close(*b, w, 1e-15));
    }
    // from_alphas_cumprod inverts the cumulative product.
    let back = NoiseSchedule::from_alphas_cumprod(s.alphas_cumprod().to_vec()).unwrap();
    for (a, b) in back.betas().iter().zip(s.betas()) {
        assert!(close(*a, *b, 1e-15));
    }
}

#[test]
fn add_noise_is_the_forward_process() {
    let s = NoiseSchedule::new(BetaSchedule::SquaredCosCapV2, 100, 0.0, 0.0).unwrap();
    let x0 = [0.3f64, -0.7];
    let e = [1.1f64, 0.2];
    let (a, b) = s.add_noise_coefficients(40).unwrap();
    assert!(close(a * a + b * b, 1.0, 1e-15));
    let xt = s.add_noise(&x0, &e, 40).unwrap();
    assert!(close(xt[0], a * 0.3 + b * 1.1, 1e-15));
    // predicted_noise inverts add_noise; velocity is √ᾱ·ε − √(1−ᾱ)·x₀.
    let e_back = s.predicted_noise(&x0, &xt, 40).unwrap();
    assert!(close(e_back[0], 1.1, 1e-12) && close(e_back[1], 0.2, 1e-12));
    let v = s.velocity(&x0, &e, 40).unwrap();
    assert!(close(v[1], a * 0.2 - b * -0.7, 1e-15));
}

fn ddim(
    prediction_type: PredictionType,
    clip: bool,
    steps: usize,
    offset: usize,
    one: bool,
) -> DdimScheduler {
    let mut s = DdimScheduler::new(DdimConfig {
        prediction_type,
        clip_sample: clip,
        steps_offset: offset,
        set_alpha_to_one: one,
        ..DdimConfig::diffusion_policy()
    })
    .unwrap();
    s.set_timesteps(steps).unwrap();
    s
}

#[test]
fn ddim_eta0_with_perfect_predictor_recovers_x0() {
    let mut rng = SplitMix64::new(3);
    let x0: Vec<f64> = (0..32).map(|_| 2.0 * rng.next_f64() - 1.0).collect();
    let eps: Vec<f64> = rng.gaussian_vec(32);
    for (pred, clip, steps) in [
        (PredictionType::Epsilon, true, 20),
        (PredictionType::Epsilon, false, 10),
        (PredictionType::Sample, true, 16),
        (PredictionType::VPrediction, false, 7),
    ] {
        let s = ddim(pred, clip, steps, 0, true);
        let sched = s.schedule().clone();
        let mut x = sched.add_noise(&x0, &eps, s.timesteps()[0]).unwrap();
        for &t in s.timesteps() {
            let out = match pred {
                PredictionType::Epsilon => sched.predicted_noise(&x0, &x, t).unwrap(),
                PredictionType::Sample => x0.clone(),
                PredictionType::VPrediction => {
                    let e = sched.predicted_noise(&x0, &x, t).unwrap();
                    sched.velocity(&x0, &e, t).unwrap()
                }
            };
            let r = s.step(&out, t, &x, 0.0, None).unwrap();
            for (p, w) in r.pred_original_sample.iter().zip(&x0) {
                assert!(close(*p, *w, 1e-9), "{pred} t={t}: x̂₀ {p} vs {w}");
            }
            // Each intermediate sample is exactly on the forward path with the same ε.
            if let Some(prev) = s.previous_timestep(t).unwrap() {
                let on_path = sched.add_noise(&x0, &eps, prev).unwrap();
                for (a, b) in r.prev_sample.iter().zip(&on_path) {
                    assert!(close(*a, *b, 1e-9), "{pred} t={t}: {a} vs {b}");
                }
            }
            x = r.prev_sample;
        }
        for (a, b) in x.iter().zip(&x0) {
            assert!(close(*a, *b, 1e-9), "{pred}: final {a} vs {b}");
        }
    }
}

#[test]
fn ddim_eta1_variance_is_the_ddpm_posterior_variance() {
    let ddpm = DdpmScheduler::new(DdpmConfig::diffusion_policy()).unwrap();
    let mut d = DdimScheduler::new(DdimConfig::diffusion_policy()).unwrap();
    d.set_timesteps(100).unwrap();
    for t in [1usize, 10, 50, 99] {
        let a = ddpm.step_coefficients(t).unwrap();
        let b = d.step_coefficients(t, 1.0).unwrap();
        assert!(close(a.noise_std, b.noise_std, 1e-12), "t={t}");
        assert_eq!(a.prev_timestep, Some(t - 1));
        assert_eq!(b.prev_timestep, Some(t - 1));
    }
    // η = 0 adds no noise and needs none.
    let c = d.step_coefficients(50, 0.0).unwrap();
    assert_eq!(c.noise_std, 0.0);
    assert!(close(
        c.prev_from_eps,
        (1.0 - c.alpha_prod_t_prev).sqrt(),
        1e-15
    ));
}

#[test]
fn ddpm_last_step_returns_the_clipped_prediction() {
    let s = DdpmScheduler::new(DdpmConfig::diffusion_policy()).unwrap();
    let c = s.step_coefficients(0).unwrap();
    assert_eq!(c.prev_timestep, None);
    assert_eq!(
        (c.prev_from_x0, c.prev_from_sample, c.noise_std),
        (1.0, 0.0, 0.0)
    );
    let r = s.step(&[5.0f32, -0.5], 0, &[0.1, 0.2], None).unwrap();
    assert_eq!(r.prev_sample, r.pred_original_sample);
    assert!(r.prev_sample.iter().all(|v| v.abs() <= 1.0));
    // fixed_small_log gives the same standard deviation.
    let log = DdpmScheduler::new(DdpmConfig {
        variance_type: VarianceType::FixedSmallLog,
        ..DdpmConfig::diffusion_policy()
    })
    .unwrap();
    for t in [1, 42, 99] {
        let (a, b) = (
            s.step_coefficients(t).unwrap().noise_std,
            log.step_coefficients(t).unwrap().noise_std,
        );
        assert!(close(a, b, 1e-15 * a.max(1.0)));
    }
}

#[test]
fn ddpm_full_chain_with_perfect_predictor_converges() {
    // Ancestral sampling with the true ε for x0 ends at x0 (clipped and unclipped alike: x0 is
    // in [−1, 1]).
    let mut rng = SplitMix64::new(11);
    let x0: Vec<f64> = (0..8).map(|_| 1.8 * rng.next_f64() - 0.9).collect();
    for steps in [None, Some(20)] {
        let mut s = DdpmScheduler::new(DdpmConfig::diffusion_policy()).unwrap();
        if let Some(n) = steps {
            s.set_timesteps(n).unwrap();
        }
        let mut x: Vec<f64> = rng.gaussian_vec(8);
        for &t in &s.timesteps().to_vec() {
            let e = s.schedule().predicted_noise(&x0, &x, t).unwrap();
            let z: Vec<f64> = rng.gaussian_vec(8);
            x = s.step(&e, t, &x, Some(&z)).unwrap().prev_sample;
        }
        for (a, b) in x.iter().zip(&x0) {
            assert!(close(*a, *b, 1e-9), "{steps:?}: {a} vs {b}");
        }
    }
}

#[test]
fn timestep_spacings_by_hand() {
    use TimestepSpacing::*;
    assert_eq!(
        inference_timesteps(Leading, 100, 20, 0).unwrap(),
        (0..20).rev().map(|i| i * 5).collect::<Vec<_>>()
    );
    assert_eq!(
        inference_timesteps(Leading, 10, 3, 1).unwrap(),
        vec![7, 4, 1]
    );
    assert_eq!(inference_timesteps(Linspace, 10, 1, 0).unwrap(), vec![0]);
    assert_eq!(
        inference_timesteps(Linspace, 100, 3, 0).unwrap(),
        vec![99, 50, 0]
    );
    assert_eq!(
        inference_timesteps(Trailing, 100, 4, 0).unwrap(),
        vec![99, 74, 49, 24]
    );
}

#[test]
fn flow_matching_path_and_euler() {
    let x0 = [0.5f64, -1.0, 2.0];
    let e = [1.0f64, 0.25, -0.5];
    assert_eq!(
        FlowMatching::interpolate(&x0, &e, 0.0).unwrap(),
        x0.to_vec()
    );
    assert_eq!(FlowMatching::interpolate(&x0, &e, 1.0).unwrap(), e.to_vec());
    let mid = FlowMatching::interpolate(&x0, &e, 0.25).unwrap();
    assert!(close(mid[0], 0.75 * 0.5 + 0.25 * 1.0, 1e-15));
    let u = FlowMatching::velocity_target(&x0, &e).unwrap();
    assert_eq!(u, vec![0.5, 1.25, -2.5]);
    let back = FlowMatching::x0_from_velocity(&mid, &u, 0.25).unwrap();
    for (a, b) in back.iter().zip(x0) {
        assert!(close(*a, b, 1e-15));
    }
    // The exact velocity field of the linear path pointing at x0 integrates to x0 in any number
    // of Euler steps (the path is straight).
    for n in [1usize, 3, 10] {
        let fm = FlowMatching::new(FlowMatchingConfig {
            num_inference_steps: n,
            ..FlowMatchingConfig::default()
        })
        .unwrap();
        let ts = fm.timesteps();
        assert_eq!(ts.len(), n);
        assert_eq!(ts[0], 1.0);
        assert!(close(*ts.last().unwrap(), 1.0 / n as f64, 1e-15));
        let mut calls = 0;
        let out = fm
            .sample(&e, |x: &[f64], t| {
                calls += 1;
                // v = (x_t − x0)/t, which equals ε − x0 on the path.
                x.iter().zip(x0).map(|(xi, a)| (xi - a) / t).collect()
            })
            .unwrap();
        assert_eq!(calls, n);
        for (a, b) in out.iter().zip(x0) {
            assert!(close(*a, b, 1e-12), "n={n}: {a} vs {b}");
        }
    }
}

#[test]
fn flow_matching_time_sampling() {
    let pi0 = FlowMatching::new(FlowMatchingConfig::default()).unwrap();
    let uni = FlowMatching::new(FlowMatchingConfig {
        time_sampling: TimeSampling::Uniform,
        time_min: 0.0,
        ..FlowMatchingConfig::default()
    })
    .unwrap();
    // Inversion of the Beta(1.5, 1) CDF s^1.5.
    assert!(close(pi0.time_from_uniform(0.0), 0.001, 1e-15));
    assert!(close(
        pi0.time_from_uniform(0.125),
        0.001 + 0.999 * 0.25,
        1e-12
    ));
    assert!(close(uni.time_from_uniform(0.3), 0.3, 1e-15));
    let n = 200_000;
    let ts = pi0.sample_times(&mut SplitMix64::new(5), n);
    assert!(ts.iter().all(|&t| (0.001..1.0).contains(&t)));
    let mean = ts.iter().sum::<f64>() / n as f64;
    let beta_mean = PI0_BETA_ALPHA / (PI0_BETA_ALPHA + 1.0);
    assert!(close(mean, 0.001 + 0.999 * beta_mean, 3e-3), "mean {mean}");
    // The same seed gives the same times; a closure is a uniform source too.
    assert_eq!(ts[..4], pi0.sample_times(&mut SplitMix64::new(5), 4)[..]);
    let mut k = 0.0;
    let fixed = uni.sample_times(
        &mut || {
            k += 0.25;
            k - 0.25
        },
        3,
    );
    assert_eq!(fixed, vec![0.0, 0.25, 0.5]);
}

#[test]
fn rng_is_deterministic_and_roughly_normal() {
    let mut a = SplitMix64::new(42);
    let mut b = SplitMix64::new(42);
    assert_eq!(a.next_u64(), b.next_u64());
    // SplitMix64 reference output for seed 0 (Vigna's splitmix64.c).
    assert_eq!(SplitMix64::new(0).next_u64(), 0xE220_A839_7B1D_CDAF);
    let g: Vec<f64> = a.gaussian_vec(100_000);
    let mean = g.iter().sum::<f64>() / g.len() as f64;
    let var = g.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / g.len() as f64;
    assert!(
        mean.abs() < 0.02 && (var - 1.0).abs() < 0.02,
        "{mean} {var}"
    );
    assert!((0..1000).all(|_| a.below(7) < 7));
    assert_eq!(uniform_timestep(0.0, 100), 0);
    assert_eq!(uniform_timestep(0.999_999, 100), 99);
    let s = NoiseSchedule::new(BetaSchedule::SquaredCosCapV2, 100, 0.0, 0.0).unwrap();
    let ts = s.sample_timesteps(&mut SplitMix64::new(9), 10_000);
    assert!(ts.iter().all(|&t| t < 100));
    assert!(ts.contains(&0) && ts.contains(&99));
}

#[test]
fn config_errors_are_typed() {
    let e = "cosine".parse::<BetaSchedule>().unwrap_err();
    assert_eq!(
        e.to_string(),
        "unknown beta schedule \"cosine\"; valid: linear, scaled_linear, squaredcos_cap_v2"
    );
    let e = "eps".parse::<PredictionType>().unwrap_err();
    assert!(e.to_string().contains("epsilon, sample, v_prediction"));
    assert!("fixed_large".parse::<VarianceType>().is_err());
    assert!("middle".parse::<TimestepSpacing>().is_err());
    assert!("beta".parse::<TimeSampling>().is_err());

    let mut s = DdimScheduler::new(DdimConfig::diffusion_policy()).unwrap();
    let x = [0.0f32; 4];
    assert_eq!(
        s.step(&x, 10, &x, 0.0, None).unwrap_err(),
        DiffusionError::TimestepsNotSet
    );
    assert!(matches!(
        s.set_timesteps(0),
        Err(DiffusionError::InvalidInferenceSteps { .. })
    ));
    assert!(matches!(
        s.set_timesteps(101),
        Err(DiffusionError::InvalidInferenceSteps { .. })
    ));
    s.set_timesteps(10).unwrap();
    let e = s.step(&x, 100, &x, 0.0, None).unwrap_err();
    assert_eq!(
        e,
        DiffusionError::TimestepOutOfRange {
            timestep: 100,
            num_train_timesteps: 100
        }
    );
    assert!(e.to_string().contains("0..=99"));
    assert!(matches!(
        s.step(&x, 90, &x, 1.0, None),
        Err(DiffusionError::MissingNoise { timestep: 90, .. })
    ));
    assert!(matches!(
        s.step(&x, 90, &x, -0.5, None),
        Err(DiffusionError::InvalidParameter { name: "eta", .. })
    ));
    assert!(matches!(
        s.step(&x[..3], 90, &x, 0.0, None),
        Err(DiffusionError::LengthMismatch {
            what: "model_output",
            expected: 4,
            got: 3
        })
    ));

    let mut p = DdpmScheduler::new(DdpmConfig::diffusion_policy()).unwrap();
    assert!(matches!(
        p.step(&x, 5, &x, None),
        Err(DiffusionError::MissingNoise { timestep: 5, .. })
    ));
    p.set_timesteps(10).unwrap();
    assert!(matches!(
        p.step(&x, 5, &x, Some(&x)),
        Err(DiffusionError::TimestepNotInSchedule { timestep: 5, .. })
    ));
    // steps_offset pushing the first timestep past T.
    let mut q = DdpmScheduler::new(DdpmConfig {
        steps_offset: 1,
        ..DdpmConfig::diffusion_policy()
    })
    .unwrap();
    assert!(matches!(
        q.set_timesteps(100),
        Err(DiffusionError::TimestepOutOfRange { timestep: 100, .. })
    ));
    assert!(matches!(
        DdpmScheduler::new(DdpmConfig {
            beta_end: 1.5,
            ..DdpmConfig::default()
        }),
        Err(DiffusionError::InvalidBeta { value, .. }) if value >= 1.0
    ));
    assert!(matches!(
        DdpmScheduler::new(DdpmConfig {
            num_train_timesteps: 0,
            ..DdpmConfig::default()
        }),
        Err(DiffusionError::NoTrainTimesteps)
    ));
    assert!(matches!(
        DdpmScheduler::new(DdpmConfig {
            clip_sample_range: 0.0,
            ..DdpmConfig::default()
        }),
        Err(DiffusionError::InvalidParameter { .. })
    ));
    assert!(FlowMatching::new(FlowMatchingConfig {
        num_inference_steps: 0,
        ..FlowMatchingConfig::default()
    })
    .is_err());
    assert!(FlowMatching::interpolate(&[0.0f32], &[0.0], 1.5).is_err());
}

#[test]
fn diffusers_scheduler_config_json_deserializes() {
    // Diffusion Policy's noise scheduler as diffusers saves it (extra keys are ignored).
    let json = r#"{
        "_class_name": "DDPMScheduler", "_diffusers_version": "0.35.2",
        "num_train_timesteps": 100, "beta_start": 0.0001, "beta_end": 0.02,
        "beta_schedule": "squaredcos_cap_v2", "variance_type": "fixed_small",
        "clip_sample": true, "prediction_type": "epsilon", "thresholding": false
    }"#;
    let c: DdpmConfig = serde_json::from_str(json).unwrap();
    assert_eq!(c, DdpmConfig::diffusion_policy());
    let back: DdpmConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
    assert_eq!(back, c);
    let d: DdimConfig = serde_json::from_str(json).unwrap();
    assert_eq!(d, DdimConfig::diffusion_policy());
    assert_eq!(DdimConfig::from(&c), d);
    let bad = json.replace("squaredcos_cap_v2", "cosine");
    let e = serde_json::from_str::<DdpmConfig>(&bad).unwrap_err();
    assert!(e
        .to_string()
        .contains("valid: linear, scaled_linear, squaredcos_cap_v2"));
}
