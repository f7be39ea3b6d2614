//! The [`Encoder`] interface every frozen image encoder implements, and the helpers around it:
//! turning RGB bytes into input tensors, resizing a patch grid (the authors resize DINOv2's
//! 16×16 grid to 20×20 bilinearly), reading a grid back to the host.

use burn::prelude::*;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use crate::error::{EncoderError, Result};

/// A frozen image encoder: RGB frames in, a normalised grid of patch features out.
///
/// Implementations are inference-only (no gradients flow into them) and deterministic.
pub trait Encoder {
    /// A short stable name (`sim-cnn-v1`, `dinov2-vitb14-reg`, …), used in cache keys.
    fn name(&self) -> &str;

    /// A stable hash of the weights (hex). Two encoders with the same name and weight hash
    /// produce the same features; the feature cache keys on it.
    fn weight_hash(&self) -> &str;

    /// The patch grid `[H_p, W_p]` produced for an input of `height`×`width` pixels.
    fn grid(&self, height: usize, width: usize) -> Result<[usize; 2]>;

    /// Pixels per output cell `[rows, cols]` for that input size (the ViT patch size for
    /// DINOv2; fractional when the grid is resized).
    fn cell_size(&self, height: usize, width: usize) -> Result<[f32; 2]> {
        let [gh, gw] = self.grid(height, width)?;
        Ok([height as f32 / gh as f32, width as f32 / gw as f32])
    }

    /// Feature channels `C` of the output grid.
    fn channels(&self) -> usize;

    /// The device the weights live on; inputs must be on it.
    fn device(&self) -> &Device;

    /// Encode frames.
    ///
    /// - `frames`: `[B, 3, H, W]`, RGB in `[0, 1]` (the encoder applies its own normalisation)
    /// - returns: `[B, H_p, W_p, C]` with `[H_p, W_p] = self.grid(H, W)`
    fn encode(&self, frames: Tensor<4>) -> Result<Tensor<4>>;
}

/// Check that `frames` is `[B ≥ 1, 3, H ≥ min, W ≥ min]`; returns `[B, H, W]`.
pub(crate) fn check_frames(encoder: &str, frames: &Tensor<4>, min: usize) -> Result<[usize; 3]> {
    let [b, c, h, w] = frames.dims();
    let bad = |message: String| EncoderError::InputShape {
        encoder: encoder.to_string(),
        found: vec![b, c, h, w],
        message,
    };
    if c != 3 {
        return Err(bad("expected 3 (RGB) channels in dimension 1".into()));
    }
    if b == 0 {
        return Err(bad("empty batch".into()));
    }
    if h < min || w < min {
        return Err(bad(format!("frames must be at least {min}×{min} pixels")));
    }
    Ok([b, h, w])
}

/// Frames as an input tensor: `rgb` holds `n` images of `height`×`width` pixels, row-major,
/// 3 bytes per pixel (the renderer's layout). Returns `[n, 3, height, width]` in `[0, 1]`.
pub fn frames_from_rgb8(
    rgb: &[u8],
    n: usize,
    height: usize,
    width: usize,
    device: &Device,
) -> Result<Tensor<4>> {
    let plane = height * width;
    if rgb.len() != n * plane * 3 {
        return Err(EncoderError::InputShape {
            encoder: "frames_from_rgb8".into(),
            found: vec![rgb.len()],
            message: format!("expected {n}×{height}×{width}×3 = {} bytes", n * plane * 3),
        });
    }
    let mut data = vec![0f32; rgb.len()];
    for (i, img) in rgb.chunks_exact(plane * 3).enumerate() {
        let out = &mut data[i * plane * 3..(i + 1) * plane * 3];
        for (p, px) in img.chunks_exact(3).enumerate() {
            for (ch, v) in px.iter().enumerate() {
                out[ch * plane + p] = *v as f32 / 255.0;
            }
        }
    }
    Ok(Tensor::from_data(
        TensorData::new(data, [n, 3, height, width]),
        device,
    ))
}

/// Resize a patch grid bilinearly (half-pixel centres, `align_corners = false`, like PyTorch's
/// `F.interpolate(..., mode="bilinear")`).
///
/// - `grid`: `[B, H, W, C]`
/// - returns: `[B, size[0], size[1], C]` (the input itself when the size already matches)
pub fn resize_grid(grid: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    let [_, h, w, _] = grid.dims();
    if [h, w] == size {
        return grid;
    }
    let mut options = InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size(size);
    options.align_corners = false;
    let nchw = grid.permute([0, 3, 1, 2]);
    interpolate(nchw, options).permute([0, 2, 3, 1])
}

/// Copy a tensor to the host as `f32` values (row-major) with its shape.
pub fn to_host<const D: usize>(t: Tensor<D>) -> (Vec<usize>, Vec<f32>) {
    let shape = t.dims().to_vec();
    let data = t.into_data().convert::<f32>();
    let values = data.try_into_vec::<f32>().unwrap_or_default();
    (shape, values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resize_grid_matches_pytorch_bilinear_hand_case() {
        let dev = Device::flex();
        // One 2×2 grid with two channels: channel 1 = 10 × channel 0.
        let g = Tensor::<4>::from_data(
            TensorData::new(
                vec![0.0f32, 0.0, 1.0, 10.0, 2.0, 20.0, 3.0, 30.0],
                [1, 2, 2, 2],
            ),
            &dev,
        );
        let (shape, v) = to_host(resize_grid(g, [4, 4]));
        assert_eq!(shape, vec![1, 4, 4, 2]);
        // torch.nn.functional.interpolate(torch.tensor([[[[0., 1.], [2., 3.]]]]), size=(4, 4),
        // mode="bilinear", align_corners=False)
        let expected = [
            [0.0, 0.25, 0.75, 1.0],
            [0.5, 0.75, 1.25, 1.5],
            [1.5, 1.75, 2.25, 2.5],
            [2.0, 2.25, 2.75, 3.0],
        ];
        for (r, row) in expected.iter().enumerate() {
            for (c, want) in row.iter().enumerate() {
                let i = (r * 4 + c) * 2;
                assert!((v[i] - want).abs() < 1e-6, "({r},{c}): {}", v[i]);
                assert!((v[i + 1] - 10.0 * want).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn resize_grid_downsamples_a_ramp() {
        let dev = Device::flex();
        // A horizontal ramp 0..16 on a 16-wide grid, resized to 20 and to 8: still a ramp,
        // with the half-pixel mapping x_in = (x_out + 0.5)·16/n − 0.5 (clamped at 0).
        let ramp: Vec<f32> = (0..16).map(|x| x as f32).collect();
        let g = Tensor::<4>::from_data(TensorData::new(ramp, [1, 1, 16, 1]), &dev);
        for n in [20usize, 8] {
            let (_, v) = to_host(resize_grid(g.clone(), [1, n]));
            for (x, got) in v.iter().enumerate() {
                let want = ((x as f32 + 0.5) * 16.0 / n as f32 - 0.5).clamp(0.0, 15.0);
                assert!((got - want).abs() < 1e-5, "n {n} x {x}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn frames_from_rgb8_is_planar_and_scaled() {
        let dev = Device::flex();
        let rgb = [255u8, 0, 51, 0, 255, 102];
        let (shape, v) = to_host(frames_from_rgb8(&rgb, 1, 1, 2, &dev).unwrap());
        assert_eq!(shape, vec![1, 3, 1, 2]);
        assert_eq!(v, vec![1.0, 0.0, 0.0, 1.0, 0.2, 0.4]);
        assert!(frames_from_rgb8(&rgb, 2, 1, 2, &dev).is_err());
    }
}
