//! The fused ops as a burn backend extension ([`FusedOps`]): implemented for the Flex CPU
//! backend (forward only, for inference) and for `Autodiff<Flex>` (forward that keeps what the
//! backward needs, and a hand-written backward node per op).
//!
//! Each autodiff op registers one graph node with all its inputs as parents, so a LayerNorm is
//! one node instead of burn's dozen (mean, subtract, square, …, each with its own saved tensors
//! and gradient pass), and attention one node instead of the reshape/matmul/softmax chain.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, NodeGuard, Ops, OpsKind};
use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::NodeId;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Backend, Flex, TensorMetadata};
use burn::tensor::{Shape, TensorData};

use super::conv::{self, ConvShape};
use super::kernels::{self, AttentionShape, Epilogue};

/// Fused kernels for the blocks' hot paths. Call them through [`super::layer_norm`],
/// [`super::group_norm`], [`super::mish`],
/// [`super::linear`], [`super::linear_residual`], [`super::linear_gelu`] and
/// [`super::qkv_attention`], which check that the tensor lives on a
/// backend that has them and fall back to composed burn ops otherwise.
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// LayerNorm over the last axis. Shapes: `x [.., d]`, `gamma, beta [d]` → `[.., d]`.
    fn fused_layer_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self>;

    /// GroupNorm with `groups` groups over `x [B, C, ...]`. Shapes: `gamma, beta [C]` → `x`'s.
    fn fused_group_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        groups: usize,
        eps: f64,
    ) -> FloatTensor<Self>;

    /// Mish `x·tanh(softplus(x))`. Shapes: any → the same.
    fn fused_mish(x: FloatTensor<Self>) -> FloatTensor<Self>;

    /// GELU (exact, erf form). Shapes: any → the same.
    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self>;

    /// `x·W + b`. Shapes: `x [.., d]`, `w [d, f]`, `b [f]` → `[.., f]`.
    fn fused_linear(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// `r + x·W + b`. Shapes: `x [.., d]`, `w [d, f]`, `b [f]`, `r [.., f]` → `[.., f]`.
    fn fused_linear_residual(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
        r: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// `GELU(x·W + b)`. Shapes: `x [.., d]`, `w [d, f]`, `b [f]` → `[.., f]`.
    fn fused_linear_gelu(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// Multi-head softmax self-attention from the packed projection `(q | k | v)`, RoPE with
    /// base `rope_theta` when it is positive. Shapes: `qkv [B, L, 3D]` → `[B, L, D]`.
    fn fused_qkv_attention(
        qkv: FloatTensor<Self>,
        heads: usize,
        causal: bool,
        rope_theta: f64,
    ) -> FloatTensor<Self>;

    /// 2-D convolution (groups 1, dilation 1), zero padding `[top, left, bottom, right]`.
    /// Shapes: `x [B, C, H, W]`, `w [O, C, kh, kw]`, `b [O]` → `[B, O, Ho, Wo]`.
    fn fused_conv2d(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
        stride: [usize; 2],
        padding: [usize; 4],
    ) -> FloatTensor<Self>;
}

/// The tensor's elements in row-major order (copied only when it is a strided view).
fn contiguous(t: FlexTensor) -> FlexTensor {
    if t.as_slice::<f32>().is_some() {
        t
    } else {
        t.to_contiguous()
    }
}

fn values(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>()
        .expect("fused ops take contiguous f32 tensors (checked by the callers)")
}

fn tensor(v: Vec<f32>, shape: Shape) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(v, shape))
}

fn last_dim(shape: &Shape) -> usize {
    shape[shape.num_dims() - 1]
}

fn attention_shape(qkv: &Shape, heads: usize, causal: bool, rope_theta: f64) -> AttentionShape {
    assert_eq!(qkv.num_dims(), 3, "fused attention takes qkv [B, L, 3D]");
    let d = qkv[2] / 3;
    assert!(
        qkv[2] == 3 * d && heads > 0 && d % heads == 0,
        "fused attention: {} features is not 3·D with D divisible by {heads} heads",
        qkv[2]
    );
    AttentionShape {
        batch: qkv[0],
        len: qkv[1],
        d_model: d,
        heads,
        causal,
        rope_theta: (rope_theta > 0.0).then_some(rope_theta),
    }
}

fn attention_out_shape(s: &AttentionShape) -> Shape {
    Shape::new([s.batch, s.len, s.d_model])
}

/// The geometry of a convolution of `x [B, C, H, W]` by `w [O, C, kh, kw]`.
fn conv_shape(x: &Shape, w: &Shape, stride: [usize; 2], padding: [usize; 4]) -> ConvShape {
    assert!(
        x.num_dims() == 4 && w.num_dims() == 4 && x[1] == w[1],
        "fused conv2d takes x [B, C, H, W] and w [O, C, kh, kw]"
    );
    let dims = |t: &Shape| [t[0], t[1], t[2], t[3]];
    let s = ConvShape::new(dims(x), dims(w), stride, padding);
    assert!(
        s.output().is_some(),
        "fused conv2d: the kernel does not fit the padded input"
    );
    s
}

fn conv_out_shape(s: &ConvShape) -> Shape {
    let [ho, wo] = s.output().unwrap_or([0, 0]);
    Shape::new([s.batch, s.out_channels, ho, wo])
}

/// `(C, S)` of a `[B, C, ...]` tensor: channels and the product of the trailing axes.
fn channels_and_rest(shape: &Shape) -> (usize, usize) {
    assert!(shape.num_dims() >= 2, "GroupNorm takes [B, C, ...]");
    (shape[1], shape.iter().skip(2).product())
}

/// Register what a backward pass computed, `(parent, gradient, its shape)` per input: skipped
/// where the parent is not tracked or the gradient was not asked for.
fn register_grads<const N: usize>(
    grads: &mut Gradients,
    items: [(Option<NodeId>, Option<Vec<f32>>, Shape); N],
) {
    for (node, grad, shape) in items {
        if let (Some(node), Some(g)) = (node, grad) {
            grads.register::<Flex>(node, tensor(g, shape));
        }
    }
}

/// Output shape of a linear layer: `x`'s with the last axis replaced by `w`'s output width.
fn linear_out_shape(x: &Shape, w: &Shape) -> Shape {
    let mut dims: Vec<usize> = x.iter().copied().collect();
    let last = dims.len() - 1;
    dims[last] = w[1];
    Shape::from(dims)
}

/// The forward pass of the three linear ops, without autodiff.
fn linear_inference(
    x: FlexTensor,
    w: FlexTensor,
    b: FlexTensor,
    r: Option<FlexTensor>,
    epilogue: Epilogue,
) -> FlexTensor {
    let shape = linear_out_shape(&x.shape(), &w.shape());
    let (x, w, b) = (contiguous(x), contiguous(w), contiguous(b));
    let r = r.map(contiguous);
    let (y, _) = kernels::linear_forward(
        values(&x),
        values(&w),
        values(&b),
        epilogue,
        r.as_ref().map(values),
    );
    tensor(y, shape)
}

impl FusedOps for Flex {
    fn fused_layer_norm(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        eps: f64,
    ) -> FlexTensor {
        let shape = x.shape();
        let (x, gamma, beta) = (contiguous(x), contiguous(gamma), contiguous(beta));
        let (y, _) = kernels::layer_norm_forward(
            values(&x),
            last_dim(&shape),
            values(&gamma),
            values(&beta),
            eps as f32,
        );
        tensor(y, shape)
    }

    fn fused_group_norm(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        groups: usize,
        eps: f64,
    ) -> FlexTensor {
        let shape = x.shape();
        let (x, gamma, beta) = (contiguous(x), contiguous(gamma), contiguous(beta));
        let (y, _) = kernels::group_norm_forward(
            values(&x),
            channels_and_rest(&shape),
            groups,
            values(&gamma),
            values(&beta),
            eps as f32,
        );
        tensor(y, shape)
    }

    fn fused_mish(x: FlexTensor) -> FlexTensor {
        let shape = x.shape();
        let x = contiguous(x);
        tensor(kernels::mish_forward(values(&x)), shape)
    }

    fn fused_gelu(x: FlexTensor) -> FlexTensor {
        let shape = x.shape();
        let x = contiguous(x);
        tensor(kernels::gelu_forward(values(&x)), shape)
    }

    fn fused_linear(x: FlexTensor, w: FlexTensor, b: FlexTensor) -> FlexTensor {
        linear_inference(x, w, b, None, Epilogue::Bias)
    }

    fn fused_linear_residual(
        x: FlexTensor,
        w: FlexTensor,
        b: FlexTensor,
        r: FlexTensor,
    ) -> FlexTensor {
        linear_inference(x, w, b, Some(r), Epilogue::Residual)
    }

    fn fused_linear_gelu(x: FlexTensor, w: FlexTensor, b: FlexTensor) -> FlexTensor {
        linear_inference(x, w, b, None, Epilogue::Gelu)
    }

    fn fused_qkv_attention(
        qkv: FlexTensor,
        heads: usize,
        causal: bool,
        rope_theta: f64,
    ) -> FlexTensor {
        let s = attention_shape(&qkv.shape(), heads, causal, rope_theta);
        let qkv = contiguous(qkv);
        let (out, _) = kernels::attention_forward(values(&qkv), s, false);
        tensor(out, attention_out_shape(&s))
    }

    fn fused_conv2d(
        x: FlexTensor,
        w: FlexTensor,
        b: FlexTensor,
        stride: [usize; 2],
        padding: [usize; 4],
    ) -> FlexTensor {
        let s = conv_shape(&x.shape(), &w.shape(), stride, padding);
        let (x, w, b) = (contiguous(x), contiguous(w), contiguous(b));
        let (y, _) = conv::conv2d_forward(values(&x), values(&w), values(&b), &s, false);
        tensor(y, conv_out_shape(&s))
    }
}

/// Backward node of the LayerNorm: state `(x, γ, per-row (μ, 1/σ), shape)`.
#[derive(Debug)]
struct LayerNormBackward;

impl Backward<Flex, 3> for LayerNormBackward {
    type State = (FlexTensor, FlexTensor, FlexTensor, Shape);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (x, gamma, stats, shape) = ops.state;
        let dy = contiguous(grads.consume::<Flex>(&ops.node));
        let d = last_dim(&shape);
        let (dx, dgamma, dbeta) = kernels::layer_norm_backward(
            values(&x),
            d,
            values(&gamma),
            values(&stats),
            values(&dy),
        );
        let [node_x, node_gamma, node_beta] = ops.parents.map(|n| n.map(|n| n.id));
        register_grads(
            grads,
            [
                (node_x, Some(dx), shape),
                (node_gamma, Some(dgamma), Shape::new([d])),
                (node_beta, Some(dbeta), Shape::new([d])),
            ],
        );
    }
}

/// Backward node of the GroupNorm: state `(x, γ, per-block (μ, 1/σ), groups, shape)`.
#[derive(Debug)]
struct GroupNormBackward;

impl Backward<Flex, 3> for GroupNormBackward {
    type State = (FlexTensor, FlexTensor, FlexTensor, usize, Shape);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (x, gamma, stats, groups, shape) = ops.state;
        let dy = contiguous(grads.consume::<Flex>(&ops.node));
        let cs = channels_and_rest(&shape);
        let (dx, dgamma, dbeta) = kernels::group_norm_backward(
            values(&x),
            cs,
            groups,
            values(&gamma),
            values(&stats),
            values(&dy),
        );
        let [node_x, node_gamma, node_beta] = ops.parents.map(|n| n.map(|n| n.id));
        register_grads(
            grads,
            [
                (node_x, Some(dx), shape),
                (node_gamma, Some(dgamma), Shape::new([cs.0])),
                (node_beta, Some(dbeta), Shape::new([cs.0])),
            ],
        );
    }
}

/// The elementwise activations with a fused node.
#[derive(Debug, Clone, Copy)]
enum Activation {
    Mish,
    Gelu,
}

/// Backward node of an elementwise activation: state `(x, shape)`.
#[derive(Debug)]
struct ActivationBackward(Activation);

impl Backward<Flex, 1> for ActivationBackward {
    type State = (FlexTensor, Shape);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (x, shape) = ops.state;
        let dy = contiguous(grads.consume::<Flex>(&ops.node));
        let [node_x] = ops.parents;
        if let Some(node) = node_x {
            let dx = match self.0 {
                Activation::Mish => kernels::mish_backward(values(&x), values(&dy)),
                Activation::Gelu => kernels::gelu_backward(values(&x), values(&dy)),
            };
            grads.register::<Flex>(node.id, tensor(dx, shape));
        }
    }
}

/// Backward node of the linear ops (3 parents `x, W, b`, or 4 with the residual `r`).
#[derive(Debug)]
struct LinearBackward;

/// What the linear ops' backward pass keeps.
#[derive(Debug, Clone)]
struct LinearState {
    x: FlexTensor,
    w: FlexTensor,
    /// `x·W + b` before the GELU; `None` without one.
    pre: Option<FlexTensor>,
    out_shape: Shape,
}

fn linear_backward_into<const N: usize>(ops: Ops<LinearState, N>, grads: &mut Gradients) {
    let LinearState {
        x,
        w,
        pre,
        out_shape,
    } = ops.state;
    let dy = contiguous(grads.consume::<Flex>(&ops.node));
    let dh = match &pre {
        Some(pre) => tensor(kernels::gelu_backward(values(pre), values(&dy)), out_shape),
        None => dy,
    };
    let f = w.shape()[1];
    let [node_x, node_w, node_b] = [0, 1, 2].map(|i| ops.parents[i].clone());
    let want = (node_x.is_some(), node_w.is_some(), node_b.is_some());
    let (dx, dw, db) = kernels::linear_backward(values(&x), values(&w), values(&dh), f, want);
    register_grads(
        grads,
        [
            (node_x.map(|n| n.id), dx, x.shape()),
            (node_w.map(|n| n.id), dw, w.shape()),
            (node_b.map(|n| n.id), db, Shape::new([f])),
        ],
    );
    // The residual's gradient is the output's, unchanged (a shared handle, not a copy).
    if let Some(Some(node)) = ops.parents.get(3) {
        grads.register::<Flex>(node.id, dh);
    }
}

impl Backward<Flex, 3> for LinearBackward {
    type State = LinearState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        linear_backward_into(ops, grads);
    }
}

impl Backward<Flex, 4> for LinearBackward {
    type State = LinearState;

    fn backward(self, ops: Ops<Self::State, 4>, grads: &mut Gradients, _: &mut Checkpointer) {
        linear_backward_into(ops, grads);
    }
}

/// Backward node of the packed attention: state `(qkv, softmax probabilities, shape)`.
#[derive(Debug)]
struct QkvAttentionBackward;

impl Backward<Flex, 1> for QkvAttentionBackward {
    type State = (FlexTensor, FlexTensor, AttentionShape);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (qkv, probs, s) = ops.state;
        let dout = contiguous(grads.consume::<Flex>(&ops.node));
        let [node_qkv] = ops.parents;
        if let Some(node) = node_qkv {
            let dqkv = kernels::attention_backward(values(&qkv), values(&probs), values(&dout), s);
            grads.register::<Flex>(
                node.id,
                tensor(dqkv, Shape::new([s.batch, s.len, 3 * s.d_model])),
            );
        }
    }
}

/// Backward node of the convolution: state `(x, w, patch matrices, shape)`.
#[derive(Debug)]
struct Conv2dBackward;

impl Backward<Flex, 3> for Conv2dBackward {
    type State = (FlexTensor, FlexTensor, FlexTensor, ConvShape);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (x, w, cols, s) = ops.state;
        let dy = contiguous(grads.consume::<Flex>(&ops.node));
        let [node_x, node_w, node_b] = ops.parents;
        let want = (node_x.is_some(), node_w.is_some(), node_b.is_some());
        let (dx, dw, db) =
            conv::conv2d_backward(values(&x), values(&w), values(&cols), values(&dy), &s, want);
        register_grads(
            grads,
            [
                (node_x.map(|n| n.id), dx, x.shape()),
                (node_w.map(|n| n.id), dw, w.shape()),
                (node_b.map(|n| n.id), db, Shape::new([s.out_channels])),
            ],
        );
    }
}

/// The autodiff output `y` of `op` over the inputs `nodes`: a graph node holding `state` for the
/// backward pass when any input is tracked, a plain result otherwise.
fn record<Op, const N: usize, C: CheckpointStrategy>(
    op: Op,
    nodes: [NodeGuard; N],
    state: Op::State,
    y: FlexTensor,
) -> FloatTensor<Autodiff<Flex, C>>
where
    Op: Backward<Flex, N>,
{
    match op.prepare::<C>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => prep.finish(state, y),
        OpsKind::UnTracked(prep) => prep.finish(y),
    }
}

/// The forward pass of the three linear ops, keeping what their backward needs.
fn linear_train(
    x: FlexTensor,
    w: FlexTensor,
    b: FlexTensor,
    r: Option<FlexTensor>,
    epilogue: Epilogue,
) -> (FlexTensor, LinearState) {
    let out_shape = linear_out_shape(&x.shape(), &w.shape());
    let (x, w, b) = (contiguous(x), contiguous(w), contiguous(b));
    let r = r.map(contiguous);
    let (y, pre) = kernels::linear_forward(
        values(&x),
        values(&w),
        values(&b),
        epilogue,
        r.as_ref().map(values),
    );
    let pre = (epilogue == Epilogue::Gelu).then(|| tensor(pre, out_shape.clone()));
    let state = LinearState {
        x,
        w,
        pre,
        out_shape: out_shape.clone(),
    };
    (tensor(y, out_shape), state)
}

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
    fn fused_layer_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), gamma.node(), beta.node()];
        let shape = x.shape();
        let x = contiguous(x.into_primitive());
        let gamma = contiguous(gamma.into_primitive());
        let beta = contiguous(beta.into_primitive());
        let (y, stats) = kernels::layer_norm_forward(
            values(&x),
            last_dim(&shape),
            values(&gamma),
            values(&beta),
            eps as f32,
        );
        let rows = stats.len() / 2;
        let y = tensor(y, shape.clone());
        let state = (x, gamma, tensor(stats, Shape::new([rows, 2])), shape);
        record::<_, _, C>(LayerNormBackward, nodes, state, y)
    }

    fn fused_group_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        groups: usize,
        eps: f64,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), gamma.node(), beta.node()];
        let shape = x.shape();
        let x = contiguous(x.into_primitive());
        let gamma = contiguous(gamma.into_primitive());
        let beta = contiguous(beta.into_primitive());
        let (y, stats) = kernels::group_norm_forward(
            values(&x),
            channels_and_rest(&shape),
            groups,
            values(&gamma),
            values(&beta),
            eps as f32,
        );
        let blocks = stats.len() / 2;
        let y = tensor(y, shape.clone());
        let stats = tensor(stats, Shape::new([blocks, 2]));
        record::<_, _, C>(
            GroupNormBackward,
            nodes,
            (x, gamma, stats, groups, shape),
            y,
        )
    }

    fn fused_mish(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let nodes = [x.node()];
        let shape = x.shape();
        let x = contiguous(x.into_primitive());
        let y = tensor(kernels::mish_forward(values(&x)), shape.clone());
        record::<_, _, C>(ActivationBackward(Activation::Mish), nodes, (x, shape), y)
    }

    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let nodes = [x.node()];
        let shape = x.shape();
        let x = contiguous(x.into_primitive());
        let y = tensor(kernels::gelu_forward(values(&x)), shape.clone());
        record::<_, _, C>(ActivationBackward(Activation::Gelu), nodes, (x, shape), y)
    }

    fn fused_linear(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), w.node(), b.node()];
        let (x, w, b) = (x.into_primitive(), w.into_primitive(), b.into_primitive());
        let (y, state) = linear_train(x, w, b, None, Epilogue::Bias);
        record::<_, _, C>(LinearBackward, nodes, state, y)
    }

    fn fused_linear_residual(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
        r: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), w.node(), b.node(), r.node()];
        let (x, w, b) = (x.into_primitive(), w.into_primitive(), b.into_primitive());
        let (y, state) = linear_train(x, w, b, Some(r.into_primitive()), Epilogue::Residual);
        record::<_, _, C>(LinearBackward, nodes, state, y)
    }

    fn fused_linear_gelu(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), w.node(), b.node()];
        let (x, w, b) = (x.into_primitive(), w.into_primitive(), b.into_primitive());
        let (y, state) = linear_train(x, w, b, None, Epilogue::Gelu);
        record::<_, _, C>(LinearBackward, nodes, state, y)
    }

    fn fused_qkv_attention(
        qkv: FloatTensor<Self>,
        heads: usize,
        causal: bool,
        rope_theta: f64,
    ) -> FloatTensor<Self> {
        let nodes = [qkv.node()];
        let s = attention_shape(&qkv.shape(), heads, causal, rope_theta);
        let qkv = contiguous(qkv.into_primitive());
        match QkvAttentionBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (out, probs) = kernels::attention_forward(values(&qkv), s, true);
                let probs = tensor(probs, Shape::new([s.probs_len()]));
                prep.finish((qkv, probs, s), tensor(out, attention_out_shape(&s)))
            }
            OpsKind::UnTracked(prep) => {
                let (out, _) = kernels::attention_forward(values(&qkv), s, false);
                prep.finish(tensor(out, attention_out_shape(&s)))
            }
        }
    }

    fn fused_conv2d(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
        stride: [usize; 2],
        padding: [usize; 4],
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), w.node(), b.node()];
        let s = conv_shape(&x.shape(), &w.shape(), stride, padding);
        let x = contiguous(x.into_primitive());
        let w = contiguous(w.into_primitive());
        let b = contiguous(b.into_primitive());
        // Keep the patch matrices only when the graph will run the backward pass.
        match Conv2dBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (y, cols) = conv::conv2d_forward(values(&x), values(&w), values(&b), &s, true);
                let n = cols.len();
                let cols = tensor(cols, Shape::new([n]));
                prep.finish((x, w, cols, s), tensor(y, conv_out_shape(&s)))
            }
            OpsKind::UnTracked(prep) => {
                let (y, _) = conv::conv2d_forward(values(&x), values(&w), values(&b), &s, false);
                prep.finish(tensor(y, conv_out_shape(&s)))
            }
        }
    }
}
