//! Gradient clipping by the global L2 norm over all parameters (PyTorch's
//! `clip_grad_norm_`): when `‖g‖₂ > max`, every gradient is scaled by `max / ‖g‖₂`.
//!
//! burn's own `GradientClipping::Norm` clips each parameter tensor separately, which is a
//! different rule; this one treats the model's gradient as one vector.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;

struct NormVisitor<'a> {
    grads: &'a GradientsParams,
    sum_sq: f64,
}

impl ModuleVisitor for NormVisitor<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s: f32 = g.powf_scalar(2.0).sum().into_scalar();
            self.sum_sq += s as f64;
        }
    }
}

struct ScaleVisitor<'a> {
    grads: &'a mut GradientsParams,
    factor: f32,
}

impl ModuleVisitor for ScaleVisitor<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads
                .register::<D>(param.id, g.mul_scalar(self.factor));
        }
    }
}

/// The global L2 norm of the gradients of `module`'s parameters.
pub fn grad_norm<M: Module>(module: &M, grads: &GradientsParams) -> f64 {
    let mut v = NormVisitor { grads, sum_sq: 0.0 };
    module.visit(&mut v);
    v.sum_sq.sqrt()
}

/// Clip to global norm `max_norm`; returns the clipped gradients and the norm *before*
/// clipping.
pub fn clip_grad_norm<M: Module>(
    module: &M,
    mut grads: GradientsParams,
    max_norm: f64,
) -> (GradientsParams, f64) {
    let norm = grad_norm(module, &grads);
    if norm > max_norm && norm.is_finite() {
        let factor = (max_norm / (norm + 1e-6)) as f32;
        let mut v = ScaleVisitor {
            grads: &mut grads,
            factor,
        };
        module.visit(&mut v);
    }
    (grads, norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Init;
    use burn::tensor::Device;

    #[test]
    fn clips_to_global_norm() {
        let dev = Device::flex().autodiff();
        let lin = Init::new(&dev, 1).linear(3, 2, true);
        let x = Tensor::<2>::ones([4, 3], &dev);
        let loss = lin.forward(x).sum().mul_scalar(10.0);
        let grads = GradientsParams::from_grads(loss.backward(), &lin);
        // d/dW of 10·Σ (x W + b) with x = 1: every weight gets 10·4 = 40, every bias 40.
        let want = (8.0f64 * 40.0 * 40.0).sqrt();
        let n = grad_norm(&lin, &grads);
        assert!((n - want).abs() < 1e-3, "{n} vs {want}");
        let (clipped, before) = clip_grad_norm(&lin, grads, 1.0);
        assert!((before - want).abs() < 1e-3);
        assert!((grad_norm(&lin, &clipped) - 1.0).abs() < 1e-4);
        let (same, _) = clip_grad_norm(&lin, clipped, 5.0);
        assert!(
            (grad_norm(&lin, &same) - 1.0).abs() < 1e-4,
            "below max: untouched"
        );
    }
}
