//! The dynamics model of the Dynamics-DP baseline (Wu et al. 2025; paper §5, "Baselines"):
//! given the state of every object and one action primitive, predict how each object's pose
//! changes and whether it ends up hidden. Trained on robot play; the baseline plans with it
//! (MPPI) to carry out-of-distribution starts back into the demos' region.
//!
//! This is the **state-based** variant: its input is the object-state vector `sim.objects`
//! (kind and pose of every object, hidden/held flags), which the simulator knows exactly and
//! a real lab would have to estimate. The features are built by
//! `reset_datagen::dynamics_data::features` (which knows the object catalogue); this file
//! knows only their sizes.
//!
//! Architecture: an interaction network over object slots. Each slot's features, joined
//! with the primitive's, are embedded by a two-layer MLP; then `n_layers` rounds of message
//! passing, where the message from slot j to slot i is `W_m·GELU(W_r·x_i + W_s·x_j +
//! W_p·pair_ij)` (`pair_ij`: where j lies relative to i, and whether either rests on the
//! other), averaged over the other occupied slots and added back through a residual MLP.
//! Messages are what let a carrot in a dragged bowl move with it. A per-slot MLP head
//! predicts `[Δx, Δy, sin Δθ, cos Δθ]` (normalised by the trainer) and a hidden logit.
//! A set-transformer would do too, but the attention block of `reset-nn` has no key mask and
//! pairwise geometry is what the physics depends on.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::activation::{gelu, log_sigmoid};
use burn::tensor::{Tensor, TensorData};
use reset_nn::Init;

/// Outputs per slot: four regression values and one hidden logit.
pub const OUTPUTS: usize = 5;
/// Index of the hidden logit among the outputs.
pub const HIDDEN_LOGIT: usize = 4;

/// Configuration of [`DynamicsNet`].
#[derive(Config, Debug, PartialEq)]
pub struct DynamicsConfig {
    /// Features per object slot.
    pub slot_features: usize,
    /// Features per ordered pair of slots.
    pub pair_features: usize,
    /// Features of the primitive.
    pub prim_features: usize,
    /// Width of every hidden layer.
    #[config(default = 64)]
    pub d_model: usize,
    /// Message-passing rounds (2: a push reaches what rests on what is pushed).
    #[config(default = 2)]
    pub n_layers: usize,
    /// Weight of the hidden-flag cross-entropy against the pose regression.
    #[config(default = 0.2)]
    pub hidden_weight: f32,
}

impl DynamicsConfig {
    /// The default size: trains in a minute or two on two cores.
    pub fn cpu(slot_features: usize, pair_features: usize, prim_features: usize) -> Self {
        Self::new(slot_features, pair_features, prim_features)
    }

    /// A larger size (the original baseline's model is visual and much larger; with the
    /// state given, this is plenty).
    pub fn paper(slot_features: usize, pair_features: usize, prim_features: usize) -> Self {
        Self::new(slot_features, pair_features, prim_features)
            .with_d_model(128)
            .with_n_layers(3)
    }

    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> DynamicsNet {
        let d = self.d_model;
        DynamicsNet {
            embed1: init.linear(self.slot_features + self.prim_features, d, true),
            embed2: init.linear(d, d, true),
            layers: (0..self.n_layers)
                .map(|_| InteractionLayer {
                    norm: init.layer_norm(d),
                    receiver: init.linear(d, d, true),
                    sender: init.linear(d, d, false),
                    pair: init.linear(self.pair_features, d, false),
                    message: init.linear(d, d, true),
                    update1: init.linear(2 * d, d, true),
                    update2: init.linear(d, d, true),
                })
                .collect(),
            norm_out: init.layer_norm(d),
            head1: init.linear(d, d, true),
            head2: init.linear(d, OUTPUTS, true),
            hidden_weight: self.hidden_weight,
        }
    }
}

/// One round of message passing between object slots.
#[derive(Module, Debug)]
pub struct InteractionLayer {
    /// Norm of the slot states before the round.
    pub norm: LayerNorm,
    /// Receiver's part of the message.
    pub receiver: Linear,
    /// Sender's part of the message.
    pub sender: Linear,
    /// Pair geometry's part of the message.
    pub pair: Linear,
    /// Message output.
    pub message: Linear,
    /// Update MLP in (`[state, mean message]`).
    pub update1: Linear,
    /// Update MLP out (added to the slot state).
    pub update2: Linear,
}

impl InteractionLayer {
    /// Shapes: `h [B, S, D]`, `pairs [B, S, S, P]`, `pair_mask [B, S, S, 1]` → `[B, S, D]`.
    pub fn forward(&self, h: Tensor<3>, pairs: Tensor<4>, pair_mask: Tensor<4>) -> Tensor<3> {
        let x = self.norm.forward(h.clone());
        // [B, S, 1, D] (receiver i) + [B, 1, S, D] (sender j) + [B, S, S, D].
        let r = self.receiver.forward(x.clone()).unsqueeze_dim::<4>(2);
        let s = self.sender.forward(x.clone()).unsqueeze_dim::<4>(1);
        let e = self.message.forward(gelu(r + s + self.pair.forward(pairs)));
        // Mean over the occupied senders j ≠ i: [B, S, D].
        let count = pair_mask.clone().sum_dim(2).clamp_min(1.0); // [B, S, 1, 1]
        let agg = (e * pair_mask).sum_dim(2) / count;
        let [b, n, _, d] = agg.dims();
        let agg = agg.reshape([b, n, d]);
        let u = self
            .update2
            .forward(gelu(self.update1.forward(Tensor::cat(vec![x, agg], 2))));
        h + u
    }
}

/// Object state + primitive → per-slot change (see the module docs).
#[derive(Module, Debug)]
pub struct DynamicsNet {
    /// Slot + primitive features → `d`.
    pub embed1: Linear,
    /// Second embedding layer.
    pub embed2: Linear,
    /// Message-passing rounds.
    pub layers: Vec<InteractionLayer>,
    /// Norm before the head.
    pub norm_out: LayerNorm,
    /// Head hidden layer.
    pub head1: Linear,
    /// Head output ([`OUTPUTS`] per slot).
    pub head2: Linear,
    /// Weight of the hidden-flag loss.
    pub hidden_weight: f32,
}

impl DynamicsNet {
    /// Shapes: `slots [B, S, F_s]`, `pairs [B, S, S, F_p]`, `prim [B, F_q]`, `mask [B, S]`
    /// (1: occupied slot) → `[B, S, OUTPUTS]`: normalised Δx, Δy, sin Δθ, cos Δθ and the
    /// hidden logit. Rows of empty slots are meaningless (mask them).
    pub fn forward(
        &self,
        slots: Tensor<3>,
        pairs: Tensor<4>,
        prim: Tensor<2>,
        mask: Tensor<2>,
    ) -> Tensor<3> {
        let [b, s, _] = slots.dims();
        let q = prim.dims()[1];
        let device = slots.device();
        let prim = prim.unsqueeze_dim::<3>(1).expand([b, s, q]);
        let mut h = self
            .embed2
            .forward(gelu(self.embed1.forward(Tensor::cat(vec![slots, prim], 2))));
        // Messages flow between occupied slots only, never from a slot to itself.
        let off_diagonal: Vec<f32> = (0..s * s)
            .map(|k| if k / s == k % s { 0.0 } else { 1.0 })
            .collect();
        let off_diagonal = Tensor::<2>::from_data(TensorData::new(off_diagonal, [s, s]), &device)
            .reshape([1, s, s, 1]);
        let pair_mask = mask.clone().reshape([b, s, 1, 1]) * mask.reshape([b, 1, s, 1]);
        let pair_mask = pair_mask * off_diagonal;
        for layer in &self.layers {
            h = layer.forward(h, pairs.clone(), pair_mask.clone());
        }
        self.head2
            .forward(gelu(self.head1.forward(self.norm_out.forward(h))))
    }

    /// Masked loss of `out [B, S, OUTPUTS]` (from [`DynamicsNet::forward`]) against
    /// `target [B, S, OUTPUTS]` (normalised Δx, Δy, sin Δθ, cos Δθ, hidden 0/1) over the
    /// occupied slots of `mask [B, S]`: mean squared error of the four regression values plus
    /// `hidden_weight` × the hidden flag's binary cross-entropy. Returns `(total [1],
    /// regression [1], hidden [1])`.
    pub fn loss(
        &self,
        out: Tensor<3>,
        target: Tensor<3>,
        mask: Tensor<2>,
    ) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
        let [b, s, _] = out.dims();
        let m = mask.reshape([b, s, 1]);
        let count = m.clone().sum().clamp_min(1.0);
        let reg = (out.clone().narrow(2, 0, 4) - target.clone().narrow(2, 0, 4))
            .powf_scalar(2.0)
            .sum_dim(2)
            * m.clone();
        let reg = reg.sum() / count.clone();
        let z = out.narrow(2, HIDDEN_LOGIT, 1);
        let y = target.narrow(2, HIDDEN_LOGIT, 1);
        let bce = (y.clone() * log_sigmoid(z.clone())
            + (y.neg().add_scalar(1.0)) * log_sigmoid(z.neg()))
        .neg()
            * m;
        let bce = bce.sum() / count;
        let total = reg.clone() + bce.clone().mul_scalar(self.hidden_weight);
        (total, reg, bce)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;
    use reset_nn::train::{adamw, train_step};
    use reset_nn::NnRng;

    fn batch(
        dev: &Device,
        b: usize,
        s: usize,
        cfg: &DynamicsConfig,
        seed: u64,
    ) -> (Tensor<3>, Tensor<4>, Tensor<2>, Tensor<2>) {
        let mut rng = NnRng::new(seed);
        let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal() as f32).collect() };
        let slots = Tensor::<3>::from_data(
            TensorData::new(v(b * s * cfg.slot_features), [b, s, cfg.slot_features]),
            dev,
        );
        let pairs = Tensor::<4>::from_data(
            TensorData::new(
                v(b * s * s * cfg.pair_features),
                [b, s, s, cfg.pair_features],
            ),
            dev,
        );
        let prim = Tensor::<2>::from_data(
            TensorData::new(v(b * cfg.prim_features), [b, cfg.prim_features]),
            dev,
        );
        // The last slot of every other sample is empty.
        let mask: Vec<f32> = (0..b * s)
            .map(|k| {
                if k % s == s - 1 && (k / s) % 2 == 1 {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        let mask = Tensor::<2>::from_data(TensorData::new(mask, [b, s]), dev);
        (slots, pairs, prim, mask)
    }

    #[test]
    fn shapes_and_empty_slots_do_not_leak() {
        let dev = Device::flex();
        let cfg = DynamicsConfig::cpu(7, 3, 4).with_d_model(16);
        let net = cfg.init(&mut Init::new(&dev, 1));
        let (slots, pairs, prim, mask) = batch(&dev, 4, 3, &cfg, 2);
        let out = net.forward(slots.clone(), pairs.clone(), prim.clone(), mask.clone());
        assert_eq!(out.dims(), [4, 3, OUTPUTS]);
        // Changing an empty slot's features changes no occupied slot's prediction.
        let [b, s, f] = slots.dims();
        let mut v = slots.into_data().try_to_vec::<f32>().unwrap();
        for x in &mut v[(s + (s - 1)) * f..(s + s) * f] {
            *x += 5.0;
        }
        let slots2 = Tensor::<3>::from_data(TensorData::new(v, [b, s, f]), &dev);
        let out2 = net.forward(slots2, pairs, prim, mask);
        let (a, c) = (
            out.into_data().try_to_vec::<f32>().unwrap(),
            out2.into_data().try_to_vec::<f32>().unwrap(),
        );
        for k in 0..b * s {
            if k == s + s - 1 {
                continue;
            }
            for o in 0..OUTPUTS {
                let i = k * OUTPUTS + o;
                assert!((a[i] - c[i]).abs() < 1e-5, "slot {k} changed");
            }
        }
    }

    #[test]
    fn same_seed_same_parameters() {
        let dev = Device::flex();
        let cfg = DynamicsConfig::cpu(5, 2, 3).with_d_model(8);
        let (slots, pairs, prim, mask) = batch(&dev, 2, 2, &cfg, 3);
        let run = |seed| {
            cfg.init(&mut Init::new(&dev, seed))
                .forward(slots.clone(), pairs.clone(), prim.clone(), mask.clone())
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        assert_eq!(run(4), run(4));
        assert_ne!(run(4), run(5));
    }

    #[test]
    fn overfits_a_fixed_batch() {
        let dev = Device::flex().autodiff();
        let cfg = DynamicsConfig::cpu(6, 3, 4).with_d_model(32);
        let mut net = cfg.init(&mut Init::new(&dev, 7));
        let (b, s) = (8, 3);
        let (slots, pairs, prim, mask) = batch(&dev, b, s, &cfg, 8);
        let mut rng = NnRng::new(9);
        let target: Vec<f32> = (0..b * s)
            .flat_map(|_| {
                let t = rng.normal() as f32;
                [
                    0.5 * rng.normal() as f32,
                    0.5 * rng.normal() as f32,
                    t.sin(),
                    t.cos(),
                    if rng.uniform() < 0.3 { 1.0 } else { 0.0 },
                ]
            })
            .collect();
        let target = Tensor::<3>::from_data(TensorData::new(target, [b, s, OUTPUTS]), &dev);
        let mut optim = adamw(0.0);
        let loss_of = |net: &DynamicsNet| {
            let out = net.forward(slots.clone(), pairs.clone(), prim.clone(), mask.clone());
            net.loss(out, target.clone(), mask.clone())
        };
        let first: f32 = loss_of(&net).0.into_scalar();
        for step in 0..300 {
            let (loss, _, _) = loss_of(&net);
            net = train_step(net, &mut optim, loss, 3e-3, Some(1.0), step)
                .unwrap()
                .0;
        }
        let (total, reg, bce) = loss_of(&net);
        let (last, reg, bce): (f32, f32, f32) =
            (total.into_scalar(), reg.into_scalar(), bce.into_scalar());
        assert!(last < 0.05 * first, "{first} → {last}");
        assert!(reg < 0.02 && bce < 0.1, "regression {reg}, hidden {bce}");
    }
}
