//! Fused kernels with hand-written backward passes for the transformer blocks' hot paths:
//! LayerNorm, GroupNorm, Mish, linear layers (`x·W + b`, with a residual `r + x·W + b`, or `GELU(x·W + b)`) and
//! packed-QKV softmax attention (causal and RoPE optional).
//!
//! Under burn's autodiff each of these is otherwise a chain of small ops, each allocating its
//! output, saving its inputs and running its own gradient pass; here each is one graph node
//! whose forward and backward are single passes over the data ([`kernels`]). They are a burn
//! backend extension ([`backend::FusedOps`]) implemented for the Flex CPU backend and
//! `Autodiff<Flex>`. The functions below take ordinary tensors and modules: on Flex with `f32`
//! they call the fused op, anywhere else (CUDA, other dtypes) the composed burn ops, with the
//! same results up to rounding (tests below compare both, values and gradients).

// `kernels` first: its chunk macros (`for_each_chunk!`, `map_chunks!`) serve `conv` too.
#[macro_use]
pub mod kernels;

pub mod backend;
pub mod conv;

use burn::backend::Dispatch;
use burn::nn::conv::{Conv1d, Conv2d};
use burn::nn::{GroupNorm, LayerNorm, Linear, PaddingConfig1d, PaddingConfig2d};
use burn::tensor::{DType, Tensor};

use backend::FusedOps;

/// Whether `x` lives where the fused ops are implemented (Flex, with or without autodiff, f32).
pub fn fusable<const D: usize>(x: &Tensor<D>) -> bool {
    x.dtype() == DType::F32
        && matches!(
            x.device().inner().as_dispatch(),
            burn::backend::DispatchDevice::Flex(_)
        )
}

/// LayerNorm `norm` over the last axis. The fused path uses ε = [`crate::init::LAYER_NORM_EPS`],
/// the ε of every LayerNorm built by [`crate::Init::layer_norm`] (burn keeps a module's ε
/// private); a norm without β takes the composed path.
///
/// Shapes: `x [.., d]` → `[.., d]`.
pub fn layer_norm<const D: usize>(x: Tensor<D>, norm: &LayerNorm) -> Tensor<D> {
    match &norm.beta {
        Some(beta) if fusable(&x) => {
            Tensor::from_dispatch(<Dispatch as FusedOps>::fused_layer_norm(
                x.into_dispatch(),
                norm.gamma.val().into_dispatch(),
                beta.val().into_dispatch(),
                crate::init::LAYER_NORM_EPS,
            ))
        }
        _ => norm.forward(x),
    }
}

/// GroupNorm `norm` over `x [B, C, ...]` (any trailing axes). Without an affine γ and β, or off
/// Flex, burn's GroupNorm.
///
/// Shapes: `x [B, C, ...]` → the same.
pub fn group_norm<const D: usize>(x: Tensor<D>, norm: &GroupNorm) -> Tensor<D> {
    match (&norm.gamma, &norm.beta) {
        (Some(gamma), Some(beta)) if fusable(&x) => {
            Tensor::from_dispatch(<Dispatch as FusedOps>::fused_group_norm(
                x.into_dispatch(),
                gamma.val().into_dispatch(),
                beta.val().into_dispatch(),
                norm.num_groups,
                norm.epsilon,
            ))
        }
        _ => norm.forward(x),
    }
}

/// Mish `x·tanh(softplus(x))` as one node (one exponential per element); off Flex, burn's.
///
/// Shapes: any → the same.
pub fn mish<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if fusable(&x) {
        Tensor::from_dispatch(<Dispatch as FusedOps>::fused_mish(x.into_dispatch()))
    } else {
        burn::tensor::activation::mish(x)
    }
}

/// GELU (exact, erf form) as one node, with a vectorised erf; off Flex, burn's.
///
/// Shapes: any → the same.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if fusable(&x) {
        Tensor::from_dispatch(<Dispatch as FusedOps>::fused_gelu(x.into_dispatch()))
    } else {
        burn::tensor::activation::gelu(x)
    }
}

/// `lin(x) = x·W + b` as one node (the bias is the product's starting value, not a pass of its
/// own). Without a bias, or off Flex, burn's linear.
///
/// Shapes: `x [.., d_in]` → `[.., d_out]`.
pub fn linear<const D: usize>(x: Tensor<D>, lin: &Linear) -> Tensor<D> {
    match &lin.bias {
        Some(bias) if fusable(&x) => Tensor::from_dispatch(<Dispatch as FusedOps>::fused_linear(
            x.into_dispatch(),
            lin.weight.val().into_dispatch(),
            bias.val().into_dispatch(),
        )),
        _ => lin.forward(x),
    }
}

/// `residual + lin(x)`: a residual connection folded into the linear layer (the sum starts
/// from the residual). Without a bias, or off Flex, the composed ops.
///
/// Shapes: `x [.., d_in]`, `residual [.., d_out]` → `[.., d_out]`.
pub fn linear_residual<const D: usize>(
    x: Tensor<D>,
    lin: &Linear,
    residual: Tensor<D>,
) -> Tensor<D> {
    match &lin.bias {
        Some(bias) if fusable(&x) && fusable(&residual) => {
            Tensor::from_dispatch(<Dispatch as FusedOps>::fused_linear_residual(
                x.into_dispatch(),
                lin.weight.val().into_dispatch(),
                bias.val().into_dispatch(),
                residual.into_dispatch(),
            ))
        }
        _ => residual + lin.forward(x),
    }
}

/// `GELU(lin(x))` (exact erf GELU) as one node. Without a bias, or off Flex, the composed ops.
///
/// Shapes: `x [.., d_in]` → `[.., d_out]`.
pub fn linear_gelu<const D: usize>(x: Tensor<D>, lin: &Linear) -> Tensor<D> {
    match &lin.bias {
        Some(bias) if fusable(&x) => {
            Tensor::from_dispatch(<Dispatch as FusedOps>::fused_linear_gelu(
                x.into_dispatch(),
                lin.weight.val().into_dispatch(),
                bias.val().into_dispatch(),
            ))
        }
        _ => burn::tensor::activation::gelu(lin.forward(x)),
    }
}

/// Multi-head softmax self-attention from a packed projection `(q | k | v)` (heads contiguous
/// inside each third), scaled by `1/√hd`, keys after the query masked when `causal`, RoPE
/// (rotate-half, positions along `L`) on queries and keys when `rope_theta` is given. Returns
/// the heads concatenated, ready for the output projection.
///
/// Shapes: `qkv [B, L, 3D]` → `[B, L, D]`.
pub fn qkv_attention(
    qkv: Tensor<3>,
    heads: usize,
    causal: bool,
    rope_theta: Option<f64>,
) -> Tensor<3> {
    if fusable(&qkv) {
        Tensor::from_dispatch(<Dispatch as FusedOps>::fused_qkv_attention(
            qkv.into_dispatch(),
            heads,
            causal,
            rope_theta.unwrap_or(0.0),
        ))
    } else {
        composed_qkv_attention(qkv, heads, causal, rope_theta)
    }
}

/// `conv` (burn's [`Conv2d`]) as one node: im2col and matrix products forward and backward
/// ([`conv`]). Grouped or dilated convolutions, `Same` padding, no bias, or off Flex: burn's.
///
/// Shapes: `x [B, C, H, W]` → `[B, O, Ho, Wo]`.
pub fn conv2d(x: Tensor<4>, conv: &Conv2d) -> Tensor<4> {
    let padding = match &conv.padding {
        PaddingConfig2d::Valid => Some([0; 4]),
        PaddingConfig2d::Explicit(t, l, b, r) => Some([*t, *l, *b, *r]),
        PaddingConfig2d::Same => None,
    };
    match (&conv.bias, padding) {
        (Some(bias), Some(padding))
            if fusable(&x)
                && conv.groups == 1
                && conv.dilation == [1, 1]
                && fits(x.dims(), conv.weight.dims(), conv.stride, padding) =>
        {
            Tensor::from_dispatch(<Dispatch as FusedOps>::fused_conv2d(
                x.into_dispatch(),
                conv.weight.val().into_dispatch(),
                bias.val().into_dispatch(),
                conv.stride,
                padding,
            ))
        }
        _ => conv.forward(x),
    }
}

/// `conv` (burn's [`Conv1d`]) as one node: the one-row case of [`conv2d`]. Grouped or dilated
/// convolutions, `Same` padding, no bias, or off Flex: burn's.
///
/// Shapes: `x [B, C, L]` → `[B, O, Lo]`.
pub fn conv1d(x: Tensor<3>, conv: &Conv1d) -> Tensor<3> {
    let padding = match &conv.padding {
        PaddingConfig1d::Valid => Some([0; 4]),
        PaddingConfig1d::Explicit(l, r) => Some([0, *l, 0, *r]),
        PaddingConfig1d::Same => None,
    };
    let [b, c, l] = x.dims();
    let [o, _, k] = conv.weight.dims();
    let stride = [1, conv.stride];
    match (&conv.bias, padding) {
        (Some(bias), Some(padding))
            if fusable(&x)
                && conv.groups == 1
                && conv.dilation == 1
                && fits([b, c, 1, l], [o, c, 1, k], stride, padding) =>
        {
            let y = Tensor::<4>::from_dispatch(<Dispatch as FusedOps>::fused_conv2d(
                x.reshape([b, c, 1, l]).into_dispatch(),
                conv.weight.val().reshape([o, c, 1, k]).into_dispatch(),
                bias.val().into_dispatch(),
                stride,
                padding,
            ));
            let [_, _, _, lo] = y.dims();
            y.reshape([b, o, lo])
        }
        _ => conv.forward(x),
    }
}

/// Whether a convolution of `x` by `w` has a non-empty output (else burn's reports it).
fn fits(x: [usize; 4], w: [usize; 4], stride: [usize; 2], padding: [usize; 4]) -> bool {
    x[1] == w[1]
        && conv::ConvShape::new(x, w, stride, padding)
            .output()
            .is_some()
}

/// Run `f` on a fresh rayon pool of `n` threads: the tests that check results do not depend on
/// the thread count.
#[cfg(test)]
pub(crate) fn with_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .expect("a test thread pool")
        .install(f)
}

/// [`qkv_attention`] from burn's differentiable ops (the path off Flex, and the reference the
/// fused op is tested against).
///
/// Shapes: `qkv [B, L, 3D]` → `[B, L, D]`.
pub fn composed_qkv_attention(
    qkv: Tensor<3>,
    heads: usize,
    causal: bool,
    rope_theta: Option<f64>,
) -> Tensor<3> {
    let [b, l, d3] = qkv.dims();
    let d = d3 / 3;
    let hd = d / heads;
    let part = |i: usize| {
        qkv.clone()
            .narrow(2, i * d, d)
            .reshape([b, l, heads, hd])
            .swap_dims(1, 2) // [B, H, L, hd]
    };
    let (mut q, mut k, v) = (part(0), part(1), part(2));
    if let Some(theta) = rope_theta {
        q = crate::blocks::rope::apply_rope(q, theta);
        k = crate::blocks::rope::apply_rope(k, theta);
    }
    crate::blocks::attention::explicit_attention(q, k, v, causal)
        .swap_dims(1, 2)
        .reshape([b, l, d])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;
    use crate::{Init, NnRng};
    use burn::tensor::{Device, TensorData};

    fn randn<const D: usize>(shape: [usize; D], seed: u64, dev: &Device) -> Tensor<D> {
        let mut r = NnRng::new(seed);
        let n = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| r.normal() as f32).collect();
        Tensor::from_data(TensorData::new(v, shape), dev)
    }

    /// Gradient of `Σ f(x)·w` with respect to `x` and to the parameters `params`.
    fn grads<const D: usize, const E: usize>(
        x: Tensor<D>,
        w: Tensor<E>,
        params: &[Tensor<1>],
        f: impl Fn(Tensor<D>) -> Tensor<E>,
    ) -> (Vec<f64>, Vec<f64>, Vec<Vec<f64>>) {
        let x = x.require_grad();
        let y = f(x.clone());
        let out = naive::values(y.clone());
        let g = (y * w).sum().backward();
        let gx = naive::values(x.grad(&g).expect("x has a gradient"));
        let gp = params
            .iter()
            .map(|p| naive::values(p.grad(&g).expect("parameter has a gradient")))
            .collect();
        (out, gx, gp)
    }

    #[test]
    fn fused_ops_are_used_on_flex_only() {
        let t = Tensor::<1>::zeros([2], &Device::flex());
        assert!(fusable(&t));
        assert!(fusable(&Tensor::<1>::zeros(
            [2],
            &Device::flex().autodiff()
        )));
        assert!(!fusable(&t.cast(DType::F64)));
    }

    #[test]
    fn layer_norm_matches_burn_values_and_gradients() {
        let dev = Device::flex().autodiff();
        let mut init = Init::new(&dev, 1);
        let mut norm = init.layer_norm(6);
        norm.gamma = norm.gamma.map(|_| randn([6], 2, &dev).require_grad());
        norm.beta = norm
            .beta
            .map(|b| b.map(|_| randn([6], 3, &dev).require_grad()));
        let x = randn([3, 5, 6], 4, &dev);
        let w = randn([3, 5, 6], 5, &dev);
        let params = [norm.gamma.val(), norm.beta.as_ref().unwrap().val()];
        let fused = grads(x.clone(), w.clone(), &params, |x| layer_norm(x, &norm));
        let stock = grads(x, w, &params, |x| norm.forward(x));
        naive::assert_close(&fused.0, &stock.0, 1e-5, "values");
        naive::assert_close(&fused.1, &stock.1, 1e-4, "dx");
        naive::assert_close(&fused.2[0], &stock.2[0], 1e-4, "dgamma");
        naive::assert_close(&fused.2[1], &stock.2[1], 1e-4, "dbeta");
    }

    #[test]
    fn linear_ops_match_burn_values_and_gradients() {
        let dev = Device::flex().autodiff();
        let mut lin = Init::new(&dev, 6).linear(5, 7, true);
        lin.bias = lin
            .bias
            .map(|b| b.map(|_| randn([7], 12, &dev).require_grad()));
        let x = randn([2, 4, 5], 7, &dev);
        let r = randn([2, 4, 7], 13, &dev).require_grad();
        let w = randn([2, 4, 7], 8, &dev);
        let params = [lin.bias.as_ref().unwrap().val()];
        type Op<'a> = Box<dyn Fn(Tensor<3>) -> Tensor<3> + 'a>;
        let cases: [(&str, Op, Op); 3] = [
            (
                "linear",
                Box::new(|x| linear(x, &lin)),
                Box::new(|x| lin.forward(x)),
            ),
            (
                "linear + residual",
                Box::new(|x| linear_residual(x, &lin, r.clone())),
                Box::new(|x| r.clone() + lin.forward(x)),
            ),
            (
                "linear + gelu",
                Box::new(|x| linear_gelu(x, &lin)),
                Box::new(|x| burn::tensor::activation::gelu(lin.forward(x))),
            ),
        ];
        for (what, fused_op, stock_op) in cases {
            let fused = grads(x.clone(), w.clone(), &params, &fused_op);
            let stock = grads(x.clone(), w.clone(), &params, &stock_op);
            naive::assert_close(&fused.0, &stock.0, 1e-5, what);
            naive::assert_close(&fused.1, &stock.1, 1e-4, what);
            naive::assert_close(&fused.2[0], &stock.2[0], 1e-4, what);
            // The weight's gradient too.
            let wg = |op: &Op| {
                let g = (op(x.clone()) * w.clone()).sum().backward();
                naive::values(lin.weight.val().grad(&g).expect("weight gradient"))
            };
            naive::assert_close(&wg(&fused_op), &wg(&stock_op), 1e-4, what);
        }
        // The residual's gradient is the output's.
        let g = (linear_residual(x, &lin, r.clone()) * w.clone())
            .sum()
            .backward();
        naive::assert_close(
            &naive::values(r.grad(&g).unwrap()),
            &naive::values(w),
            0.0,
            "dr",
        );
    }

    #[test]
    fn group_norm_and_mish_match_burn_values_and_gradients() {
        let dev = Device::flex().autodiff();
        let mut norm = Init::new(&dev, 16).group_norm(2, 4);
        norm.gamma = norm
            .gamma
            .map(|g| g.map(|_| randn([4], 17, &dev).require_grad()));
        norm.beta = norm
            .beta
            .map(|b| b.map(|_| randn([4], 18, &dev).require_grad()));
        let params = [
            norm.gamma.as_ref().unwrap().val(),
            norm.beta.as_ref().unwrap().val(),
        ];
        // [B, C, L] (the UNet) and [B, C, H, W] (the image encoder).
        let x = randn([3, 4, 5], 19, &dev);
        let w = randn([3, 4, 5], 20, &dev);
        // GELU alone too (no parameters).
        let xg = randn([3, 4, 5], 25, &dev);
        let wg = randn([3, 4, 5], 26, &dev);
        let fused = grads(xg.clone(), wg.clone(), &[], gelu);
        let stock = grads(xg, wg, &[], burn::tensor::activation::gelu);
        naive::assert_close(&fused.0, &stock.0, 1e-5, "gelu values");
        naive::assert_close(&fused.1, &stock.1, 1e-5, "gelu dx");
        let fused = grads(x.clone(), w.clone(), &params, |x| {
            mish(group_norm(x, &norm))
        });
        let stock = grads(x, w, &params, |x| {
            burn::tensor::activation::mish(norm.forward(x))
        });
        for (i, what) in ["values", "dx"].iter().enumerate() {
            let (a, b) = if i == 0 {
                (&fused.0, &stock.0)
            } else {
                (&fused.1, &stock.1)
            };
            naive::assert_close(a, b, 1e-4, what);
        }
        naive::assert_close(&fused.2[0], &stock.2[0], 1e-4, "dgamma");
        naive::assert_close(&fused.2[1], &stock.2[1], 1e-4, "dbeta");
        let x = randn([2, 4, 3, 3], 21, &dev);
        let w = randn([2, 4, 3, 3], 22, &dev);
        let fused = grads(x.clone(), w.clone(), &params, |x| group_norm(x, &norm));
        let stock = grads(x, w, &params, |x| norm.forward(x));
        naive::assert_close(&fused.1, &stock.1, 1e-4, "dx 2-D");
        naive::assert_close(&fused.2[0], &stock.2[0], 1e-4, "dgamma 2-D");
    }

    #[test]
    fn qkv_attention_matches_composed_values_and_gradients() {
        let dev = Device::flex().autodiff();
        for (causal, rope) in [(false, None), (true, None), (true, Some(10_000.0))] {
            let x = randn([2, 6, 3 * 8], 9, &dev);
            let w = randn([2, 6, 8], 10, &dev);
            let fused = grads(x.clone(), w.clone(), &[], |x| {
                qkv_attention(x, 2, causal, rope)
            });
            let stock = grads(x, w, &[], |x| composed_qkv_attention(x, 2, causal, rope));
            naive::assert_close(&fused.0, &stock.0, 1e-5, "values");
            naive::assert_close(&fused.1, &stock.1, 1e-4, "dqkv");
        }
    }

    #[test]
    fn convolutions_match_burn_values_and_gradients() {
        use burn::nn::conv::{Conv1dConfig, Conv2dConfig};
        let dev = Device::flex().autodiff();
        let mut init = Init::new(&dev, 23);
        // The DP encoder's stride-2 3×3 layer, an asymmetric explicit padding, and a 1×1 head.
        for (i, config) in [
            Conv2dConfig::new([3, 4], [3, 3])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)),
            Conv2dConfig::new([3, 4], [2, 3]).with_padding(PaddingConfig2d::Explicit(0, 2, 1, 0)),
            Conv2dConfig::new([3, 4], [1, 1]),
        ]
        .into_iter()
        .enumerate()
        {
            let conv = init.conv2d(config);
            let x = randn([2, 3, 7, 6], 24 + i as u64, &dev);
            let y = conv2d(x.clone(), &conv);
            let w = randn(y.dims(), 30 + i as u64, &dev);
            let params = [conv.bias.as_ref().unwrap().val()];
            let fused = grads(x.clone(), w.clone(), &params, |x| conv2d(x, &conv));
            let stock = grads(x.clone(), w.clone(), &params, |x| conv.forward(x));
            naive::assert_close(&fused.0, &stock.0, 1e-5, "conv2d values");
            naive::assert_close(&fused.1, &stock.1, 1e-4, "conv2d dx");
            naive::assert_close(&fused.2[0], &stock.2[0], 1e-4, "conv2d db");
            let wg = |f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
                let g = (f(x.clone()) * w.clone()).sum().backward();
                naive::values(conv.weight.val().grad(&g).expect("weight gradient"))
            };
            naive::assert_close(
                &wg(&|x| conv2d(x, &conv)),
                &wg(&|x| conv.forward(x)),
                1e-4,
                "conv2d dW",
            );
        }
        // The UNet's kernel-5 same-padded convolution and its stride-2 downsampling.
        for (i, config) in [
            Conv1dConfig::new(6, 5, 5).with_padding(PaddingConfig1d::Explicit(2, 2)),
            Conv1dConfig::new(6, 6, 3)
                .with_stride(2)
                .with_padding(PaddingConfig1d::Explicit(1, 1)),
        ]
        .into_iter()
        .enumerate()
        {
            let conv = init.conv1d(config);
            let x = randn([3, 6, 8], 40 + i as u64, &dev);
            let y = conv1d(x.clone(), &conv);
            let w = randn(y.dims(), 50 + i as u64, &dev);
            let params = [conv.bias.as_ref().unwrap().val()];
            let fused = grads(x.clone(), w.clone(), &params, |x| conv1d(x, &conv));
            let stock = grads(x.clone(), w.clone(), &params, |x| conv.forward(x));
            naive::assert_close(&fused.0, &stock.0, 1e-5, "conv1d values");
            naive::assert_close(&fused.1, &stock.1, 1e-4, "conv1d dx");
            naive::assert_close(&fused.2[0], &stock.2[0], 1e-4, "conv1d db");
            let g = (conv1d(x.clone(), &conv) * w.clone()).sum().backward();
            let gs = (conv.forward(x.clone()) * w.clone()).sum().backward();
            naive::assert_close(
                &naive::values(conv.weight.val().grad(&g).unwrap()),
                &naive::values(conv.weight.val().grad(&gs).unwrap()),
                1e-4,
                "conv1d dW",
            );
        }
        // Inference (no autodiff) gives the training path's values.
        let conv = Init::new(&Device::flex(), 60).conv2d(Conv2dConfig::new([3, 4], [3, 3]));
        let x = randn([2, 3, 5, 5], 61, &Device::flex());
        naive::assert_close(
            &naive::values(conv2d(x.clone(), &conv)),
            &naive::values(conv.forward(x)),
            1e-5,
            "conv2d inference",
        );
    }

    #[test]
    fn layer_gradients_do_not_depend_on_the_thread_count() {
        // Big enough for gemm to split its products across threads.
        let dev = Device::flex().autodiff();
        let layer = crate::blocks::TransformerConfig::new(64, 4, 256)
            .with_causal(true)
            .init_layer(&mut Init::new(&dev, 14));
        let x = randn([4, 64, 64], 15, &dev);
        let run = || {
            let x = x.clone().require_grad();
            let g = layer.forward(x.clone()).powf_scalar(2.0).sum().backward();
            let gw = layer.ff1.weight.val().grad(&g).unwrap();
            (naive::values(x.grad(&g).unwrap()), naive::values(gw))
        };
        let one = with_threads(1, run);
        let three = with_threads(3, run);
        assert!(one == three, "gradients differ between 1 and 3 threads");
    }

    #[test]
    fn inference_path_matches_training_path() {
        let x = randn([2, 5, 12], 11, &Device::flex());
        let xa = randn([2, 5, 12], 11, &Device::flex().autodiff());
        let a = naive::values(qkv_attention(x, 2, true, None));
        let b = naive::values(qkv_attention(xa, 2, true, None));
        assert_eq!(a, b);
    }
}
