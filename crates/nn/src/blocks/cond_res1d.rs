//! Diffusion Policy's conditional residual block for 1-D (temporal) features (Chi et al. 2023,
//! "Diffusion Policy"; the `ConditionalResidualBlock1D` of its conditional UNet):
//!
//! ```text
//! h = Mish(GroupNorm₈(Conv1d_k5(x)))          [B, Cout, L]
//! h = γ(cond) ⊙ h + β(cond)                   FiLM, γ/β from Linear(Mish(cond))
//! h = Mish(GroupNorm₈(Conv1d_k5(h)))
//! y = h + residual(x)                         residual = 1×1 conv when Cin ≠ Cout, else identity
//! ```
//!
//! Convolutions use "same" padding (`k/2` each side), so the length is kept.

use crate::fused::{conv1d, group_norm, mish};
use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{GroupNorm, PaddingConfig1d};
use burn::tensor::Tensor;

use super::film::{Film, FilmConfig};
use crate::Init;

/// Configuration of [`ConditionalResidualBlock1d`].
#[derive(Config, Debug, PartialEq)]
pub struct CondRes1dConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels (divisible by `groups`).
    pub out_channels: usize,
    /// Condition width.
    pub cond_dim: usize,
    /// Kernel size (odd).
    #[config(default = 5)]
    pub kernel_size: usize,
    /// GroupNorm groups.
    #[config(default = 8)]
    pub groups: usize,
}

/// Conv1d → GroupNorm → Mish.
#[derive(Module, Debug)]
pub struct Conv1dBlock {
    /// Convolution (`same` padding).
    pub conv: Conv1d,
    /// Group norm.
    pub norm: GroupNorm,
}

impl Conv1dBlock {
    /// Shapes: `x [B, Cin, L]` → `[B, Cout, L]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        mish(group_norm(conv1d(x, &self.conv), &self.norm))
    }
}

impl CondRes1dConfig {
    fn conv_block(&self, init: &mut Init, cin: usize) -> Conv1dBlock {
        let p = self.kernel_size / 2;
        Conv1dBlock {
            conv: init.conv1d(
                Conv1dConfig::new(cin, self.out_channels, self.kernel_size)
                    .with_padding(PaddingConfig1d::Explicit(p, p)),
            ),
            norm: init.group_norm(self.groups, self.out_channels),
        }
    }

    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> ConditionalResidualBlock1d {
        assert!(self.kernel_size % 2 == 1, "kernel size must be odd");
        ConditionalResidualBlock1d {
            block1: self.conv_block(init, self.in_channels),
            film: FilmConfig::new(self.cond_dim, self.out_channels).init(init),
            block2: self.conv_block(init, self.out_channels),
            residual: (self.in_channels != self.out_channels)
                .then(|| init.conv1d(Conv1dConfig::new(self.in_channels, self.out_channels, 1))),
        }
    }
}

/// The conditional residual block (see the module docs).
#[derive(Module, Debug)]
pub struct ConditionalResidualBlock1d {
    /// First conv block.
    pub block1: Conv1dBlock,
    /// FiLM from the condition.
    pub film: Film,
    /// Second conv block.
    pub block2: Conv1dBlock,
    /// 1×1 convolution when channels change.
    pub residual: Option<Conv1d>,
}

impl ConditionalResidualBlock1d {
    /// Shapes: `x [B, Cin, L]`, `cond [B, K]` → `[B, Cout, L]`.
    pub fn forward(&self, x: Tensor<3>, cond: Tensor<2>) -> Tensor<3> {
        let h = self.block1.forward(x.clone());
        let h = self.film.forward(h, cond);
        let h = self.block2.forward(h);
        let r = match &self.residual {
            Some(c) => conv1d(x, c),
            None => x,
        };
        h + r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;
    use burn::tensor::{Device, TensorData};

    fn check(cin: usize, cout: usize) {
        let dev = Device::flex();
        let (b, l, k) = (2, 7, 3);
        let m = CondRes1dConfig::new(cin, cout, k).init(&mut Init::new(&dev, 5));
        assert_eq!(m.residual.is_some(), cin != cout);
        let mut r = crate::NnRng::new(6);
        let xv: Vec<f64> = (0..b * cin * l).map(|_| r.normal()).collect();
        let cv: Vec<f64> = (0..b * k).map(|_| r.normal()).collect();
        let tx = |v: &[f64], s: [usize; 3]| {
            Tensor::<3>::from_data(
                TensorData::new(v.iter().map(|&a| a as f32).collect::<Vec<_>>(), s),
                &dev,
            )
        };
        let cond = Tensor::<2>::from_data(
            TensorData::new(cv.iter().map(|&a| a as f32).collect::<Vec<_>>(), [b, k]),
            &dev,
        );
        let got = naive::values(m.forward(tx(&xv, [b, cin, l]), cond));

        let p = |t: &burn::module::Param<Tensor<3>>| naive::pvalues(t);
        let p1 = |t: &burn::module::Param<Tensor<1>>| naive::pvalues(t);
        let block = |blk: &Conv1dBlock, x: &[f64], ci: usize| {
            let y = naive::conv1d(
                x,
                b,
                ci,
                l,
                &p(&blk.conv.weight),
                &p1(blk.conv.bias.as_ref().unwrap()),
                cout,
                5,
                2,
            );
            let y = naive::group_norm(
                &y,
                b,
                cout,
                l,
                8,
                &p1(blk.norm.gamma.as_ref().unwrap()),
                &p1(blk.norm.beta.as_ref().unwrap()),
                1e-5,
            );
            y.into_iter().map(naive::mish).collect::<Vec<_>>()
        };
        let h = block(&m.block1, &xv, cin);
        let cm: Vec<f64> = cv.iter().map(|&a| naive::mish(a)).collect();
        let gb = naive::linear(
            &cm,
            b,
            k,
            &naive::pvalues(&m.film.proj.weight),
            Some(&p1(m.film.proj.bias.as_ref().unwrap())),
            2 * cout,
        );
        let mut hf = h.clone();
        for bi in 0..b {
            for ch in 0..cout {
                for t in 0..l {
                    let i = (bi * cout + ch) * l + t;
                    hf[i] = gb[bi * 2 * cout + ch] * h[i] + gb[bi * 2 * cout + cout + ch];
                }
            }
        }
        let h2 = block(&m.block2, &hf, cout);
        let res = match &m.residual {
            Some(c) => naive::conv1d(
                &xv,
                b,
                cin,
                l,
                &p(&c.weight),
                &p1(c.bias.as_ref().unwrap()),
                cout,
                1,
                0,
            ),
            None => xv.clone(),
        };
        let want: Vec<f64> = h2.iter().zip(&res).map(|(a, c)| a + c).collect();
        naive::assert_close(&got, &want, 1e-4, "cond res block");
    }

    #[test]
    fn cond_res_block_with_residual_conv_matches_naive() {
        check(4, 16);
    }

    #[test]
    fn cond_res_block_identity_residual_matches_naive() {
        check(16, 16);
    }
}
