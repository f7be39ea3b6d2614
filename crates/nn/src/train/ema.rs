//! Exponential moving average of model weights (as Diffusion Policy evaluates with):
//! `θ̄ ← d·θ̄ + (1 − d)·θ`, parameter by parameter, matched by [`ParamId`].
//!
//! The averaged copy lives on a plain (non-autodiff) device and never joins a graph.
//! [`dp_decay`] is Diffusion Policy's warm-up of the decay (`power = 0.75`).

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::Tensor;

/// Diffusion Policy's EMA decay at optimisation step `step`:
/// `clamp(1 − (1 + step / inv_gamma)^(−power), min, max)` with `inv_gamma = 1`.
pub fn dp_decay(step: u64, power: f64, min_decay: f64, max_decay: f64) -> f64 {
    let v = 1.0 - (1.0 + step as f64).powf(-power);
    if step == 0 {
        return 0.0;
    }
    v.clamp(min_decay, max_decay)
}

struct Collect {
    flat: HashMap<ParamId, Tensor<1>>,
}

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().detach().flatten::<1>(0, D - 1);
        self.flat.insert(param.id, t);
    }
}

struct Blend {
    flat: HashMap<ParamId, Tensor<1>>,
    decay: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(src) = self.flat.remove(&param.id) else {
            return param;
        };
        let d = self.decay;
        param.map(|avg| {
            let shape = avg.shape();
            let dev = avg.device();
            let src = src.to_device(&dev).reshape(shape);
            (avg.mul_scalar(d) + src.mul_scalar(1.0 - d)).detach()
        })
    }
}

/// An EMA of a model's weights.
#[derive(Debug, Clone)]
pub struct Ema<M: Module> {
    /// The averaged model (inference copy).
    pub model: M,
    /// Updates applied so far.
    pub updates: u64,
}

impl<M: Module> Ema<M> {
    /// Start the average at the current weights of `model` (copied to its inference form).
    pub fn new(model: &M) -> Self {
        Self {
            model: model.valid(),
            updates: 0,
        }
    }

    /// Resume an average (e.g. loaded from a checkpoint) that has seen `updates` updates.
    pub fn from_parts(model: M, updates: u64) -> Self {
        Self { model, updates }
    }

    /// `θ̄ ← decay·θ̄ + (1 − decay)·θ` with `θ` the weights of `model` (same parameter ids).
    pub fn update(&mut self, model: &M, decay: f64) {
        let mut c = Collect {
            flat: HashMap::new(),
        };
        model.visit(&mut c);
        let mut blend = Blend {
            flat: c.flat,
            decay,
        };
        self.model = self.model.clone().map(&mut blend);
        self.updates += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;
    use crate::Init;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn ema_matches_hand_computation() {
        let dev = Device::flex();
        let mut init = Init::new(&dev, 0);
        let mut lin = init.linear(2, 1, true);
        let set = |v: Vec<f32>, b: f32, l: &mut burn::nn::Linear| {
            l.weight = l
                .weight
                .clone()
                .map(|_| Tensor::from_data(TensorData::new(v, [2, 1]), &dev));
            l.bias = l
                .bias
                .clone()
                .map(|p| p.map(|_| Tensor::from_data(TensorData::new(vec![b], [1]), &dev)));
        };
        set(vec![1.0, 2.0], 0.0, &mut lin);
        let mut ema = Ema::new(&lin);
        set(vec![3.0, 4.0], 10.0, &mut lin);
        ema.update(&lin, 0.9);
        // 0.9·1 + 0.1·3 = 1.2; 0.9·2 + 0.1·4 = 2.2; 0.9·0 + 0.1·10 = 1.0
        naive::assert_close(&naive::pvalues(&ema.model.weight), &[1.2, 2.2], 1e-6, "w1");
        naive::assert_close(
            &naive::pvalues(ema.model.bias.as_ref().unwrap()),
            &[1.0],
            1e-6,
            "b1",
        );
        set(vec![0.0, 0.0], 0.0, &mut lin);
        ema.update(&lin, 0.5);
        naive::assert_close(&naive::pvalues(&ema.model.weight), &[0.6, 1.1], 1e-6, "w2");
        assert_eq!(ema.updates, 2);
    }

    #[test]
    fn dp_decay_schedule() {
        assert_eq!(dp_decay(0, 0.75, 0.0, 0.9999), 0.0);
        assert!((dp_decay(1, 0.75, 0.0, 0.9999) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12);
        assert_eq!(dp_decay(10_000_000, 0.75, 0.0, 0.9999), 0.9999);
    }
}
