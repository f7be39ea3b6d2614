//! `fit-demo`: a tiny regression model trained on synthetic data with every training utility
//! of [`crate::train`] wired together — seeded batching, validation split, AdamW, warm-up +
//! cosine schedule, global-norm clipping, EMA, NaN guard, JSON-lines metrics, a loss-curve PNG
//! and periodic atomic checkpoints with exact resume. It is the fixture of the crash and
//! resume tests (`reset-il nn fit-demo`) and the template the real models follow.
//!
//! Output directory:
//!
//! ```text
//! OUT/metrics.jsonl       {"step", "loss", "lr", "grad_norm"} per step, {"step", "val_loss"} per checkpoint
//! OUT/ckpt-N/, OUT/latest checkpoints (see crate::train::checkpoint)
//! OUT/final.safetensors   final weights;  OUT/final_ema.safetensors  their EMA
//! OUT/loss.png            loss curves
//! ```

use std::path::{Path, PathBuf};
use std::time::Duration;

use burn::config::Config;
use burn::module::Module;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::activation::gelu;
use burn::tensor::{Device, Tensor, TensorData};
use serde_json::{json, Value};

use crate::rng::NnRng;
use crate::train::{
    self, read_jsonl, train_step, train_val_split, BatchSampler, Checkpointer, Curve, Ema,
    MetricsWriter, TrainError, WarmupCosine,
};
use crate::Init;

/// Configuration of the demo run (saved with every checkpoint; a resume must match it).
#[derive(Config, Debug, PartialEq)]
pub struct FitDemoConfig {
    /// Optimisation steps in total.
    pub steps: u64,
    /// Checkpoint every this many steps (and at the end).
    #[config(default = 5)]
    pub ckpt_every: u64,
    /// Seed of data, initialisation and batching.
    #[config(default = 0)]
    pub seed: u64,
    /// Synthetic examples.
    #[config(default = 256)]
    pub n_data: usize,
    /// Validation fraction.
    #[config(default = 0.2)]
    pub val_fraction: f64,
    /// Input features.
    #[config(default = 8)]
    pub d_in: usize,
    /// Hidden width.
    #[config(default = 32)]
    pub d_hidden: usize,
    /// Batch size.
    #[config(default = 32)]
    pub batch: usize,
    /// Peak learning rate.
    #[config(default = 3e-3)]
    pub lr: f64,
    /// Warm-up steps.
    #[config(default = 5)]
    pub warmup: u64,
    /// AdamW weight decay.
    #[config(default = 1e-2)]
    pub weight_decay: f32,
    /// Global gradient-norm clip.
    #[config(default = 1.0)]
    pub max_grad_norm: f64,
    /// EMA decay.
    #[config(default = 0.9)]
    pub ema_decay: f64,
}

/// The demo network: `Linear → LayerNorm → GELU → Linear`.
#[derive(Module, Debug)]
pub struct DemoNet {
    /// Input layer.
    pub l1: Linear,
    /// Norm.
    pub ln: LayerNorm,
    /// Output layer.
    pub l2: Linear,
}

impl DemoNet {
    /// Build with seeded parameters.
    pub fn new(cfg: &FitDemoConfig, device: &Device) -> Self {
        let mut init = Init::new(device, cfg.seed);
        DemoNet {
            l1: init.linear(cfg.d_in, cfg.d_hidden, true),
            ln: init.layer_norm(cfg.d_hidden),
            l2: init.linear(cfg.d_hidden, 1, true),
        }
    }

    /// Shapes: `x [B, d_in]` → `[B, 1]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.l2.forward(gelu(self.ln.forward(self.l1.forward(x))))
    }
}

/// Synthetic data: `x ~ N(0, I)`, `y = sin(w·x) + 0.1·x₀²` with a seeded `w`.
fn synthetic(cfg: &FitDemoConfig) -> (Vec<f32>, Vec<f32>) {
    let mut r = NnRng::derive(cfg.seed, 0xDA7A);
    let w: Vec<f64> = (0..cfg.d_in)
        .map(|_| r.normal() / (cfg.d_in as f64).sqrt())
        .collect();
    let mut xs = Vec::with_capacity(cfg.n_data * cfg.d_in);
    let mut ys = Vec::with_capacity(cfg.n_data);
    for _ in 0..cfg.n_data {
        let x: Vec<f64> = (0..cfg.d_in).map(|_| r.normal()).collect();
        let dot: f64 = x.iter().zip(&w).map(|(a, b)| a * b).sum();
        ys.push((dot.sin() + 0.1 * x[0] * x[0]) as f32);
        xs.extend(x.into_iter().map(|v| v as f32));
    }
    (xs, ys)
}

fn gather(
    cfg: &FitDemoConfig,
    xs: &[f32],
    ys: &[f32],
    idx: &[usize],
    dev: &Device,
) -> (Tensor<2>, Tensor<2>) {
    let d = cfg.d_in;
    let mut xb = Vec::with_capacity(idx.len() * d);
    let mut yb = Vec::with_capacity(idx.len());
    for &i in idx {
        xb.extend_from_slice(&xs[i * d..(i + 1) * d]);
        yb.push(ys[i]);
    }
    (
        Tensor::from_data(TensorData::new(xb, [idx.len(), d]), dev),
        Tensor::from_data(TensorData::new(yb, [idx.len(), 1]), dev),
    )
}

/// Options of one invocation that are not part of the model's config.
#[derive(Debug, Clone, Default)]
pub struct FitDemoRun {
    /// Continue from `OUT/latest` if it exists.
    pub resume: bool,
    /// Sleep after every step (lets a test kill the process mid-run).
    pub sleep_per_step: Duration,
}

/// What a run did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FitDemoReport {
    /// Step the run started at (0, or the resumed checkpoint's).
    pub start_step: u64,
    /// Steps done in total.
    pub steps: u64,
    /// Loss of the last step.
    pub final_loss: f64,
    /// Validation loss of the final model.
    pub final_val_loss: f64,
    /// Validation loss of the final EMA model.
    pub final_ema_val_loss: f64,
    /// Final weights.
    pub weights: PathBuf,
    /// Loss-curve image.
    pub plot: PathBuf,
}

fn mse(pred: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    (pred - y).powf_scalar(2.0).mean()
}

/// Train (or resume) the demo in `out` on `device` (an autodiff device).
pub fn fit_demo(
    cfg: &FitDemoConfig,
    out: &Path,
    run: &FitDemoRun,
    device: &Device,
) -> Result<FitDemoReport, TrainError> {
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    let config = serde_json::to_value(cfg).map_err(|e| TrainError::Json {
        path: out.to_path_buf(),
        source: e,
    })?;
    let (xs, ys) = synthetic(cfg);
    let (train_idx, val_idx) = train_val_split(cfg.n_data, cfg.val_fraction, cfg.seed);
    let sampler = BatchSampler::new(train_idx.len(), cfg.batch, cfg.seed);
    let schedule = WarmupCosine::new(cfg.lr, cfg.warmup, cfg.steps);
    let ckpt = Checkpointer::new(out);

    let mut model = DemoNet::new(cfg, device);
    let mut optim = train::adamw(cfg.weight_decay);
    let mut ema = Ema::new(&model);
    let mut start = 0u64;
    let mut rng = NnRng::derive(cfg.seed, 0x100);
    if run.resume {
        match ckpt.latest()? {
            Some(dir) => {
                let (info, o) = Checkpointer::load(
                    &dir,
                    &mut model,
                    optim,
                    Some(&mut ema.model),
                    Some(&config),
                )?;
                optim = o;
                start = info.step;
                ema.updates = info
                    .state
                    .get("ema_updates")
                    .and_then(Value::as_u64)
                    .unwrap_or(start);
                if let Some(s) = info.state.get("rng").and_then(Value::as_u64) {
                    rng = NnRng::from_state(s);
                }
                eprintln!("resuming from {} (step {start})", dir.display());
            }
            None => eprintln!("no checkpoint in {}: starting from step 0", out.display()),
        }
    }
    let metrics_path = out.join("metrics.jsonl");
    let mut metrics = if start > 0 {
        MetricsWriter::resume(&metrics_path, start)?
    } else {
        MetricsWriter::create(&metrics_path)?
    };
    let (xv, yv) = gather(cfg, &xs, &ys, &val_idx, device);
    let val_loss = |m: &DemoNet| -> f64 {
        let m = m.valid();
        let v: f32 = mse(m.forward(xv.clone().detach()), yv.clone().detach()).into_scalar();
        v as f64
    };

    let mut last_loss = f64::NAN;
    for t in start..cfg.steps {
        let idx: Vec<usize> = sampler.batch(t).into_iter().map(|k| train_idx[k]).collect();
        // One random draw per step (input jitter), so the RNG state matters for resume.
        let jitter = (rng.normal() * 1e-3) as f32;
        let (x, y) = gather(cfg, &xs, &ys, &idx, device);
        let loss = mse(model.forward(x.add_scalar(jitter)), y);
        let (m, stats) = train_step(
            model,
            &mut optim,
            loss,
            schedule.lr(t),
            Some(cfg.max_grad_norm),
            t,
        )?;
        model = m;
        last_loss = stats.loss;
        ema.update(&model, cfg.ema_decay);
        metrics.write(
            &json!({"step": t, "loss": stats.loss, "lr": stats.lr, "grad_norm": stats.grad_norm}),
        )?;

        let done = t + 1;
        if done % cfg.ckpt_every.max(1) == 0 || done == cfg.steps {
            metrics.write(&json!({"step": t, "val_loss": val_loss(&model)}))?;
            let state = json!({"rng": rng.state(), "ema_updates": ema.updates});
            ckpt.save(done, &model, &optim, Some(&ema.model), &config, &state)?;
        }
        if !run.sleep_per_step.is_zero() {
            std::thread::sleep(run.sleep_per_step);
        }
    }

    let weights = out.join("final.safetensors");
    train::save_weights(&weights, &model, &config)?;
    train::save_weights(&out.join("final_ema.safetensors"), &ema.model, &config)?;
    let rows = read_jsonl(&metrics_path)?;
    let series = |key: &str| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|r| Some((r.get("step")?.as_f64()?, r.get(key)?.as_f64()?)))
            .collect()
    };
    let plot = out.join("loss.png");
    train::plot_curves(
        &plot,
        "fit-demo: MSE",
        &[
            Curve {
                label: "train loss".into(),
                points: series("loss"),
            },
            Curve {
                label: "validation loss".into(),
                points: series("val_loss"),
            },
        ],
        true,
        (720, 420),
    )?;
    Ok(FitDemoReport {
        start_step: start,
        steps: cfg.steps,
        final_loss: last_loss,
        final_val_loss: val_loss(&model),
        final_ema_val_loss: val_loss(&ema.model),
        weights,
        plot,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::checkpoint::read_f32_tensors;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("reset-nn-demo-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn losses(dir: &Path) -> Vec<u32> {
        read_jsonl(&dir.join("metrics.jsonl"))
            .unwrap()
            .iter()
            .filter_map(|r| r.get("loss").and_then(Value::as_f64))
            .map(|l| (l as f32).to_bits())
            .collect()
    }

    #[test]
    fn same_seed_gives_bit_identical_loss_curve() {
        let dev = Device::flex().autodiff();
        let cfg = FitDemoConfig::new(12).with_ckpt_every(6);
        let (a, b) = (tmp("seed-a"), tmp("seed-b"));
        let ra = fit_demo(&cfg, &a, &FitDemoRun::default(), &dev).unwrap();
        fit_demo(&cfg, &b, &FitDemoRun::default(), &dev).unwrap();
        let la = losses(&a);
        assert_eq!(la.len(), 12);
        assert_eq!(la, losses(&b));
        assert!(ra.final_val_loss.is_finite());
        let c = tmp("seed-c");
        fit_demo(&cfg.clone().with_seed(1), &c, &FitDemoRun::default(), &dev).unwrap();
        assert_ne!(la, losses(&c), "another seed gives another curve");
        for d in [a, b, c] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }

    #[test]
    fn resume_reaches_the_same_final_weights() {
        let dev = Device::flex().autodiff();
        let full = tmp("full");
        let cfg = FitDemoConfig::new(12).with_ckpt_every(4);
        fit_demo(&cfg, &full, &FitDemoRun::default(), &dev).unwrap();

        // "Interrupted" run: train 12 steps, then roll the run directory back to the step-8
        // checkpoint as if the process had died right after writing it.
        let part = tmp("part");
        fit_demo(&cfg, &part, &FitDemoRun::default(), &dev).unwrap();
        std::fs::write(part.join("latest"), "ckpt-00000008").unwrap();
        std::fs::remove_file(part.join("final.safetensors")).unwrap();
        let rep = fit_demo(
            &cfg,
            &part,
            &FitDemoRun {
                resume: true,
                ..Default::default()
            },
            &dev,
        )
        .unwrap();
        assert_eq!(rep.start_step, 8);
        for f in ["final.safetensors", "final_ema.safetensors"] {
            let a = read_f32_tensors(&full.join(f)).unwrap();
            assert!(!a.is_empty());
            assert_eq!(a, read_f32_tensors(&part.join(f)).unwrap(), "{f}");
        }
        assert_eq!(losses(&full), losses(&part));
        for d in [full, part] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }
}
