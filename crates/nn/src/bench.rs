//! The training-step benchmark of DESIGN §3: a 4-layer pre-LN transformer (d 128, 4 heads,
//! FF 512, sequence 64, batch 32, AdamW, MSE to a random target), built once from this crate's
//! blocks and once from burn's stock `burn::nn::transformer::TransformerEncoder`
//! (`norm_first`, dropout 0), timed in the same process. Each step is split into forward
//! (to the loss value), backward, and optimizer (gradient collection + AdamW update);
//! medians over the measured steps are reported. The two models' steps are interleaved, so a
//! busy machine slows both alike.

use std::time::Instant;

use burn::module::Module;
use burn::nn::transformer::{
    TransformerEncoder, TransformerEncoderConfig, TransformerEncoderInput,
};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use serde::Serialize;

use crate::blocks::{TransformerConfig, TransformerLayer};
use crate::rng::NnRng;
use crate::Init;

/// Benchmark shape and repetition counts.
#[derive(Debug, Clone, Serialize)]
pub struct BenchConfig {
    /// Layers.
    pub n_layers: usize,
    /// Model width.
    pub d_model: usize,
    /// Heads.
    pub n_heads: usize,
    /// Feed-forward width.
    pub d_ff: usize,
    /// Sequence length.
    pub seq: usize,
    /// Batch size.
    pub batch: usize,
    /// Untimed warm-up steps.
    pub warmup: usize,
    /// Timed steps (median reported).
    pub steps: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            n_layers: 4,
            d_model: 128,
            n_heads: 4,
            d_ff: 512,
            seq: 64,
            batch: 32,
            warmup: 2,
            steps: 7,
        }
    }
}

/// Median milliseconds of one implementation.
#[derive(Debug, Clone, Serialize)]
pub struct PhaseTimes {
    /// Whole step.
    pub step_ms: f64,
    /// Forward pass to the loss value.
    pub forward_ms: f64,
    /// `loss.backward()`.
    pub backward_ms: f64,
    /// Gradient collection and the AdamW update.
    pub optimizer_ms: f64,
    /// Every step's total, in order.
    pub all_steps_ms: Vec<f64>,
}

/// The report `reset-il nn bench --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Median step of this crate's blocks.
    pub ours_ms: f64,
    /// Median step of burn's stock encoder.
    pub stock_ms: f64,
    /// `stock_ms / ours_ms`.
    pub speedup: f64,
    /// Phases of ours.
    pub ours: PhaseTimes,
    /// Phases of stock.
    pub stock: PhaseTimes,
    /// What was run.
    pub config: BenchConfig,
    /// Device name.
    pub device: String,
    /// Worker threads rayon uses.
    pub threads: usize,
}

/// The model built from this crate's blocks (no final norm, like the stock encoder).
#[derive(Module, Debug)]
pub struct OursNet {
    /// Layers.
    pub layers: Vec<TransformerLayer>,
}

impl OursNet {
    /// Shapes: `[B, L, D]` → `[B, L, D]`.
    pub fn forward(&self, mut x: Tensor<3>) -> Tensor<3> {
        for l in &self.layers {
            x = l.forward(x);
        }
        x
    }
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    if s.is_empty() {
        return f64::NAN;
    }
    s[s.len() / 2]
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// One model under training, stepped one step at a time so two models can be interleaved
/// (step A, step B, step A, …): both then see the same machine load.
struct Trainee<M: Module, F: Fn(&M, Tensor<3>) -> Tensor<3>> {
    model: Option<M>,
    forward: F,
    optim: ModuleOptimizer,
    label: &'static str,
    f: Vec<f64>,
    b: Vec<f64>,
    o: Vec<f64>,
    tot: Vec<f64>,
}

impl<M: Module, F: Fn(&M, Tensor<3>) -> Tensor<3>> Trainee<M, F> {
    fn new(model: M, forward: F, label: &'static str) -> Self {
        Self {
            model: Some(model),
            forward,
            optim: crate::train::adamw(1e-2),
            label,
            f: Vec::new(),
            b: Vec::new(),
            o: Vec::new(),
            tot: Vec::new(),
        }
    }

    fn step(&mut self, x: &Tensor<3>, y: &Tensor<3>, i: usize, record: bool) {
        let Some(model) = self.model.take() else {
            return;
        };
        let t0 = Instant::now();
        let loss = ((self.forward)(&model, x.clone()) - y.clone())
            .powf_scalar(2.0)
            .mean();
        let _: f32 = loss.clone().into_scalar();
        let tf = ms(t0);
        let t1 = Instant::now();
        let grads = loss.backward();
        let tb = ms(t1);
        let t2 = Instant::now();
        let grads = GradientsParams::from_grads(grads, &model);
        let model = self.optim.step(1e-4, model, grads);
        // Materialise the parameters so the update has certainly run.
        model.visit(&mut Touch);
        let to = ms(t2);
        let total = ms(t0);
        self.model = Some(model);
        eprintln!(
            "{} step {i}{}: {total:.1} ms (forward {tf:.1}, backward {tb:.1}, optimizer {to:.1})",
            self.label,
            if record { "" } else { " (warm-up)" }
        );
        if record {
            self.f.push(tf);
            self.b.push(tb);
            self.o.push(to);
            self.tot.push(total);
        }
    }

    fn times(&self) -> PhaseTimes {
        PhaseTimes {
            step_ms: median(&self.tot),
            forward_ms: median(&self.f),
            backward_ms: median(&self.b),
            optimizer_ms: median(&self.o),
            all_steps_ms: self.tot.clone(),
        }
    }
}

struct Touch;
impl burn::module::ModuleVisitor for Touch {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        let _ = param.val().into_data();
    }
}

/// Run the benchmark on `device` (autodiff is enabled here).
pub fn run_bench(cfg: &BenchConfig, device: &Device) -> BenchReport {
    let dev = device.clone().autodiff();
    let mut r = NnRng::new(1);
    let n = cfg.batch * cfg.seq * cfg.d_model;
    let mut rand = |n: usize| (0..n).map(|_| r.normal() as f32).collect::<Vec<_>>();
    let shape = [cfg.batch, cfg.seq, cfg.d_model];
    let x = Tensor::<3>::from_data(TensorData::new(rand(n), shape), &dev);
    let y = Tensor::<3>::from_data(TensorData::new(rand(n), shape), &dev);

    let tc = TransformerConfig::new(cfg.d_model, cfg.n_heads, cfg.d_ff);
    let mut init = Init::new(&dev, 0);
    let ours = OursNet {
        layers: (0..cfg.n_layers)
            .map(|_| tc.init_layer(&mut init))
            .collect(),
    };
    dev.seed(0);
    let stock: TransformerEncoder =
        TransformerEncoderConfig::new(cfg.d_model, cfg.d_ff, cfg.n_heads, cfg.n_layers)
            .with_norm_first(true)
            .with_dropout(0.0)
            .init(&dev);
    let mut a = Trainee::new(ours, |m: &OursNet, x| m.forward(x), "ours");
    let mut b = Trainee::new(
        stock,
        |m: &TransformerEncoder, x| m.forward(TransformerEncoderInput::new(x)),
        "stock",
    );
    for i in 0..cfg.warmup + cfg.steps {
        let record = i >= cfg.warmup;
        // Alternate which goes first, so neither always follows the other's allocations.
        if i % 2 == 0 {
            a.step(&x, &y, i, record);
            b.step(&x, &y, i, record);
        } else {
            b.step(&x, &y, i, record);
            a.step(&x, &y, i, record);
        }
    }
    let (ours_t, stock_t) = (a.times(), b.times());

    BenchReport {
        ours_ms: ours_t.step_ms,
        stock_ms: stock_t.step_ms,
        speedup: stock_t.step_ms / ours_t.step_ms,
        ours: ours_t,
        stock: stock_t,
        config: cfg.clone(),
        device: format!("{device:?}"),
        threads: std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_bench_runs_and_reports() {
        let cfg = BenchConfig {
            n_layers: 1,
            d_model: 16,
            n_heads: 2,
            d_ff: 32,
            seq: 8,
            batch: 2,
            warmup: 1,
            steps: 3,
        };
        let r = run_bench(&cfg, &Device::flex());
        assert_eq!(r.ours.all_steps_ms.len(), 3);
        assert!(r.ours_ms > 0.0 && r.stock_ms > 0.0 && r.speedup > 0.0);
        let v = serde_json::to_value(&r).unwrap();
        for k in ["ours_ms", "stock_ms", "speedup"] {
            assert!(v[k].is_number(), "{k}");
        }
    }
}
