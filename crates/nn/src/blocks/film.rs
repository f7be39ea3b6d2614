//! FiLM: feature-wise linear modulation (Perez et al. 2018). A condition vector is projected
//! to a per-channel scale `γ` and shift `β`; the features become `γ ⊙ x + β`.
//!
//! Following Diffusion Policy's conditional UNet, the projection is `Linear(Mish(cond))` and the
//! output is laid out `(γ | β)`.

use crate::fused::mish;
use burn::config::Config;
use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::Tensor;

use crate::Init;

/// Configuration of [`Film`].
#[derive(Config, Debug, PartialEq)]
pub struct FilmConfig {
    /// Condition width `K`.
    pub cond_dim: usize,
    /// Modulated channels `C`.
    pub channels: usize,
}

impl FilmConfig {
    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> Film {
        Film {
            proj: init.linear(self.cond_dim, 2 * self.channels, true),
            channels: self.channels,
        }
    }
}

/// FiLM conditioning (see the module docs).
#[derive(Module, Debug)]
pub struct Film {
    /// `Linear(K, 2C)` applied to `Mish(cond)`.
    pub proj: Linear,
    /// `C`.
    pub channels: usize,
}

impl Film {
    /// The scale and shift. Shapes: `cond [B, K]` → (`γ [B, C]`, `β [B, C]`).
    pub fn scale_shift(&self, cond: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let gb = self.proj.forward(mish(cond));
        let c = self.channels;
        (gb.clone().narrow(1, 0, c), gb.narrow(1, c, c))
    }

    /// Modulate channels-first features. Shapes: `x [B, C, L]`, `cond [B, K]` → `[B, C, L]`.
    pub fn forward(&self, x: Tensor<3>, cond: Tensor<2>) -> Tensor<3> {
        let (g, b) = self.scale_shift(cond);
        x * g.unsqueeze_dim::<3>(2) + b.unsqueeze_dim::<3>(2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn film_matches_naive() {
        let dev = Device::flex();
        let (b, k, c, l) = (2, 3, 4, 5);
        let m = FilmConfig::new(k, c).init(&mut Init::new(&dev, 8));
        let mut r = crate::NnRng::new(1);
        let xv: Vec<f32> = (0..b * c * l).map(|_| r.normal() as f32).collect();
        let cv: Vec<f32> = (0..b * k).map(|_| r.normal() as f32).collect();
        let got = naive::values(m.forward(
            Tensor::from_data(TensorData::new(xv.clone(), [b, c, l]), &dev),
            Tensor::from_data(TensorData::new(cv.clone(), [b, k]), &dev),
        ));
        let cm: Vec<f64> = cv.iter().map(|&a| naive::mish(a as f64)).collect();
        let gb = naive::linear(
            &cm,
            b,
            k,
            &naive::pvalues(&m.proj.weight),
            Some(&naive::pvalues(m.proj.bias.as_ref().unwrap())),
            2 * c,
        );
        let mut want = vec![0.0; b * c * l];
        for bi in 0..b {
            for ch in 0..c {
                for t in 0..l {
                    let i = (bi * c + ch) * l + t;
                    want[i] = gb[bi * 2 * c + ch] * xv[i] as f64 + gb[bi * 2 * c + c + ch];
                }
            }
        }
        naive::assert_close(&got, &want, 1e-5, "film");
    }
}
