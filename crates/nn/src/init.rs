//! Seeded, deterministic construction of parameters and of burn's stock layers.
//!
//! [`Init`] carries the device, a [`NnRng`] and a parameter-id counter. Every parameter made
//! through it gets its values from the seed and a [`ParamId`] from the counter, so two builds
//! with the same seed are bit-identical *and* carry the same ids — which is what lets an
//! optimizer state saved by one process be applied to a model rebuilt by another (`resume`).
//!
//! Initialisation follows PyTorch's defaults: Linear and Conv weights and biases uniform in
//! `±1/sqrt(fan_in)`; norms start at scale 1, shift 0.

use burn::module::{Param, ParamId};
use burn::nn::conv::{Conv1d, Conv1dConfig, Conv2d, Conv2dConfig};
/// The ε of every LayerNorm [`Init::layer_norm`] builds (burn's default); the fused LayerNorm
/// ([`crate::fused::layer_norm`]) uses it, since burn keeps a module's ε private.
pub const LAYER_NORM_EPS: f64 = 1e-5;

use burn::nn::{GroupNorm, GroupNormConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};

use crate::rng::NnRng;

/// Seeded parameter factory (see the module docs).
#[derive(Debug, Clone)]
pub struct Init {
    /// Where the parameters live (use an autodiff device to train them).
    pub device: Device,
    rng: NnRng,
    next_id: u64,
}

impl Init {
    /// A factory on `device` drawing from `seed`; parameter ids start at 1.
    pub fn new(device: &Device, seed: u64) -> Self {
        Self {
            device: device.clone(),
            rng: NnRng::new(seed),
            next_id: 1,
        }
    }

    /// The next parameter id.
    pub fn next_id(&mut self) -> ParamId {
        let id = ParamId::from(self.next_id);
        self.next_id += 1;
        id
    }

    /// A trainable parameter holding `values` with `shape`.
    pub fn param_from<const D: usize>(
        &mut self,
        values: Vec<f32>,
        shape: [usize; D],
    ) -> Param<Tensor<D>> {
        let t = Tensor::<D>::from_data(TensorData::new(values, shape), &self.device);
        Param::initialized(self.next_id(), t).set_require_grad(true)
    }

    /// A parameter uniform in `[-bound, bound)`.
    pub fn uniform<const D: usize>(&mut self, shape: [usize; D], bound: f64) -> Param<Tensor<D>> {
        let n: usize = shape.iter().product();
        let v = (0..n)
            .map(|_| self.rng.uniform_range(-bound, bound) as f32)
            .collect();
        self.param_from(v, shape)
    }

    /// A parameter drawn from `N(0, std²)`.
    pub fn normal<const D: usize>(&mut self, shape: [usize; D], std: f64) -> Param<Tensor<D>> {
        let n: usize = shape.iter().product();
        let v = (0..n).map(|_| (self.rng.normal() * std) as f32).collect();
        self.param_from(v, shape)
    }

    /// A parameter filled with `value`.
    pub fn constant<const D: usize>(&mut self, shape: [usize; D], value: f32) -> Param<Tensor<D>> {
        let n: usize = shape.iter().product();
        self.param_from(vec![value; n], shape)
    }

    /// burn's [`Linear`] (`[d_in, d_out]` weight, row layout), seeded.
    pub fn linear(&mut self, d_in: usize, d_out: usize, bias: bool) -> Linear {
        let mut l = LinearConfig::new(d_in, d_out)
            .with_bias(bias)
            .init(&self.device);
        let b = 1.0 / (d_in as f64).sqrt();
        l.weight = self.uniform([d_in, d_out], b);
        l.bias = bias.then(|| self.uniform([d_out], b));
        l
    }

    /// burn's [`LayerNorm`] over `d` features (scale 1, shift 0, ε = [`LAYER_NORM_EPS`]).
    pub fn layer_norm(&mut self, d: usize) -> LayerNorm {
        let mut n = LayerNormConfig::new(d)
            .with_epsilon(LAYER_NORM_EPS)
            .init(&self.device);
        n.gamma = self.constant([d], 1.0);
        n.beta = Some(self.constant([d], 0.0));
        n
    }

    /// burn's [`GroupNorm`] (affine, ε = 1e-5).
    pub fn group_norm(&mut self, groups: usize, channels: usize) -> GroupNorm {
        let mut n = GroupNormConfig::new(groups, channels).init(&self.device);
        n.gamma = Some(self.constant([channels], 1.0));
        n.beta = Some(self.constant([channels], 0.0));
        n
    }

    /// burn's [`Conv1d`] from a config, its weight `[out, in/groups, k]` and bias seeded.
    pub fn conv1d(&mut self, config: Conv1dConfig) -> Conv1d {
        let mut c = config.init(&self.device);
        let [o, i, k] = c.weight.val().dims();
        let b = 1.0 / ((i * k) as f64).sqrt();
        c.weight = self.uniform([o, i, k], b);
        if c.bias.is_some() {
            c.bias = Some(self.uniform([o], b));
        }
        c
    }

    /// burn's [`Conv2d`] from a config, its weight `[out, in/groups, kh, kw]` and bias seeded.
    pub fn conv2d(&mut self, config: Conv2dConfig) -> Conv2d {
        let mut c = config.init(&self.device);
        let [o, i, kh, kw] = c.weight.val().dims();
        let b = 1.0 / ((i * kh * kw) as f64).sqrt();
        c.weight = self.uniform([o, i, kh, kw], b);
        if c.bias.is_some() {
            c.bias = Some(self.uniform([o], b));
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vals(l: &Linear) -> Vec<f32> {
        l.weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap_or_default()
    }

    #[test]
    fn same_seed_same_values_and_ids() {
        let dev = Device::flex();
        let (mut a, mut b) = (Init::new(&dev, 5), Init::new(&dev, 5));
        let (la, lb) = (a.linear(4, 3, true), b.linear(4, 3, true));
        assert_eq!(vals(&la), vals(&lb));
        assert_eq!(la.weight.id, lb.weight.id);
        assert_eq!(la.weight.id, ParamId::from(1));
        let n = b.layer_norm(3);
        assert_eq!(
            n.gamma.id,
            ParamId::from(3),
            "ids count up in construction order"
        );
        let lc = Init::new(&dev, 6).linear(4, 3, true);
        assert_ne!(vals(&la), vals(&lc));
        // PyTorch's default bound: |w| ≤ 1/sqrt(fan_in).
        assert!(vals(&la).iter().all(|w| w.abs() <= 0.5));
    }
}
