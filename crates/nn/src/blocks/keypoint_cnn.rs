//! A small image CNN ending in a spatial softmax (Levine et al. 2016, "End-to-End Training of
//! Deep Visuomotor Policies"): each of K feature maps becomes a probability distribution over
//! pixels, and its expected image coordinate is a keypoint.
//!
//! Layers: `n_layers` × (Conv2d 3×3, stride 2 for the first two, padding 1, ReLU), then a 1×1
//! convolution to K maps, then the spatial softmax. Coordinates are normalised to `[-1, 1]`
//! (pixel centres: `x_j = -1 + (2j + 1)/W`), `x` across the width, `y` down the height.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::PaddingConfig2d;
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Tensor, TensorData};

use crate::fused::conv2d;
use crate::Init;

/// Configuration of [`KeypointCnn`].
#[derive(Config, Debug, PartialEq)]
pub struct KeypointCnnConfig {
    /// Image channels.
    #[config(default = 3)]
    pub in_channels: usize,
    /// Channels of every 3×3 layer.
    #[config(default = 32)]
    pub channels: usize,
    /// Number of 3×3 layers (the first two have stride 2).
    #[config(default = 3)]
    pub n_layers: usize,
    /// Keypoints K.
    #[config(default = 16)]
    pub keypoints: usize,
}

impl KeypointCnnConfig {
    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> KeypointCnn {
        let convs = (0..self.n_layers)
            .map(|i| {
                let cin = if i == 0 {
                    self.in_channels
                } else {
                    self.channels
                };
                let stride = if i < 2 { 2 } else { 1 };
                init.conv2d(
                    Conv2dConfig::new([cin, self.channels], [3, 3])
                        .with_stride([stride, stride])
                        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)),
                )
            })
            .collect();
        let cin = if self.n_layers == 0 {
            self.in_channels
        } else {
            self.channels
        };
        KeypointCnn {
            convs,
            head: init.conv2d(Conv2dConfig::new([cin, self.keypoints], [1, 1])),
        }
    }
}

/// Image → keypoints (see the module docs).
#[derive(Module, Debug)]
pub struct KeypointCnn {
    /// 3×3 conv layers (ReLU after each).
    pub convs: Vec<Conv2d>,
    /// 1×1 conv to K maps.
    pub head: Conv2d,
}

/// Spatial softmax. Shapes: `maps [B, K, H, W]` → expected `(x, y)` per map, `[B, K, 2]`.
pub fn spatial_softmax(maps: Tensor<4>) -> Tensor<3> {
    let [b, k, h, w] = maps.dims();
    let dev = maps.device();
    let p = softmax(maps.reshape([b, k, h * w]), 2); // [B, K, HW]
    let mut grid = Vec::with_capacity(h * w * 2);
    for yi in 0..h {
        for xi in 0..w {
            grid.push((-1.0 + (2 * xi + 1) as f64 / w as f64) as f32);
            grid.push((-1.0 + (2 * yi + 1) as f64 / h as f64) as f32);
        }
    }
    let grid = Tensor::<2>::from_data(TensorData::new(grid, [h * w, 2]), &dev);
    p.matmul(grid.unsqueeze_dim::<3>(0))
}

impl KeypointCnn {
    /// The K feature maps. Shapes: `img [B, C, H, W]` → `[B, K, H', W']` (`H' ≈ H/4`).
    pub fn feature_maps(&self, img: Tensor<4>) -> Tensor<4> {
        let mut x = img;
        for c in &self.convs {
            x = relu(conv2d(x, c));
        }
        conv2d(x, &self.head)
    }

    /// Shapes: `img [B, C, H, W]` → keypoints `[B, K, 2]` in `[-1, 1]`.
    pub fn forward(&self, img: Tensor<4>) -> Tensor<3> {
        spatial_softmax(self.feature_maps(img))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;
    use burn::tensor::Device;

    #[test]
    fn keypoint_cnn_matches_naive() {
        let dev = Device::flex();
        let cfg = KeypointCnnConfig::new()
            .with_channels(4)
            .with_n_layers(2)
            .with_keypoints(3);
        let m = cfg.init(&mut Init::new(&dev, 31));
        let (b, c, h, w) = (2, 3, 9, 8);
        let mut r = crate::NnRng::new(32);
        let xv: Vec<f64> = (0..b * c * h * w).map(|_| r.normal()).collect();
        let img = Tensor::<4>::from_data(
            TensorData::new(
                xv.iter().map(|&a| a as f32).collect::<Vec<_>>(),
                [b, c, h, w],
            ),
            &dev,
        );
        let got = naive::values(m.forward(img));

        let (mut x, mut dims) = (xv, (b, c, h, w));
        for conv in &m.convs {
            let (y, ho, wo) = naive::conv2d(
                &x,
                dims,
                &naive::pvalues(&conv.weight),
                &naive::pvalues(conv.bias.as_ref().unwrap()),
                (4, 3),
                2,
                1,
            );
            x = y.into_iter().map(|v| v.max(0.0)).collect();
            dims = (b, 4, ho, wo);
        }
        let (maps, ho, wo) = naive::conv2d(
            &x,
            dims,
            &naive::pvalues(&m.head.weight),
            &naive::pvalues(m.head.bias.as_ref().unwrap()),
            (3, 1),
            1,
            0,
        );
        let mut want = Vec::new();
        for map in maps.chunks(ho * wo) {
            let mx = map.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = map.iter().map(|v| (v - mx).exp()).collect();
            let z: f64 = e.iter().sum();
            let (mut ex, mut ey) = (0.0, 0.0);
            for yi in 0..ho {
                for xi in 0..wo {
                    let pr = e[yi * wo + xi] / z;
                    ex += pr * (-1.0 + (2 * xi + 1) as f64 / wo as f64);
                    ey += pr * (-1.0 + (2 * yi + 1) as f64 / ho as f64);
                }
            }
            want.push(ex);
            want.push(ey);
        }
        naive::assert_close(&got, &want, 1e-5, "keypoints");
    }

    #[test]
    fn spatial_softmax_peaks_at_the_hot_pixel() {
        let dev = Device::flex();
        let mut v = vec![0.0f32; 5 * 4];
        v[2 * 4 + 3] = 50.0; // row 2, column 3
        let kp = naive::values(spatial_softmax(Tensor::from_data(
            TensorData::new(v, [1, 1, 5, 4]),
            &dev,
        )));
        naive::assert_close(&kp, &[-1.0 + 7.0 / 4.0, -1.0 + 5.0 / 5.0], 1e-4, "peak");
    }
}
