//! One optimisation step, the way every model in the project takes it: read the loss (and
//! stop with [`TrainError::NonFinite`] if it is NaN/Inf), backpropagate, clip the global
//! gradient norm, apply the optimizer at the scheduled learning rate.

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;
use serde::Serialize;

use super::{check_finite, clip_grad_norm, grad_norm, TrainError};

/// What one step measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepStats {
    /// Global step (0-based).
    pub step: u64,
    /// Loss before the update.
    pub loss: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Learning rate used.
    pub lr: f64,
}

/// Backpropagate `loss` (a scalar `[1]` tensor of `model`'s graph), clip to `max_grad_norm`
/// (if given) and update `model` with `optim` at `lr`. Fails before touching the model when
/// the loss is not finite.
pub fn train_step<M: Module>(
    model: M,
    optim: &mut ModuleOptimizer,
    loss: Tensor<1>,
    lr: f64,
    max_grad_norm: Option<f64>,
    step: u64,
) -> Result<(M, StepStats), TrainError> {
    let value: f32 = loss.clone().into_scalar();
    let loss_v = check_finite("loss", value as f64, step)?;
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    let (grads, norm) = match max_grad_norm {
        Some(max) => clip_grad_norm(&model, grads, max),
        None => {
            let n = grad_norm(&model, &grads);
            (grads, n)
        }
    };
    let model = optim.step(lr, model, grads);
    Ok((
        model,
        StepStats {
            step,
            loss: loss_v,
            grad_norm: norm,
            lr,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Init;
    use burn::tensor::Device;

    #[test]
    fn step_descends_and_nan_stops_with_the_step_number() {
        let dev = Device::flex().autodiff();
        let mut lin = Init::new(&dev, 4).linear(3, 1, true);
        let mut optim = crate::train::adamw(0.0);
        let x = Tensor::<2>::ones([8, 3], &dev);
        let loss_of = |l: &burn::nn::Linear| l.forward(x.clone()).powf_scalar(2.0).mean();
        let first: f32 = loss_of(&lin).into_scalar();
        for t in 0..20 {
            let loss = loss_of(&lin);
            lin = train_step(lin, &mut optim, loss, 1e-2, Some(1.0), t)
                .unwrap()
                .0;
        }
        let last: f32 = loss_of(&lin).into_scalar();
        assert!(last < first * 0.8, "{first} → {last}");
        let nan = loss_of(&lin).mul_scalar(f32::NAN);
        match train_step(lin, &mut optim, nan, 1e-2, None, 20) {
            Err(TrainError::NonFinite { step: 20, .. }) => {}
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("NaN loss accepted"),
        }
    }
}
