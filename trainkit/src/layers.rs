//! The networks' layers (ReenactNet's and BPNet's) — a stride-2 4×4 convolution with padding 1
//! and its transpose, each with bias and LeakyReLU, on NHWC feature maps, and the dense layers —
//! each product one GEMM over the whole batch, with their own backward pass.
//!
//! Why not burn's `Conv2d` / `ConvTranspose2d`: burn-flex runs a convolution as one small GEMM per
//! image and 512-pixel tile, and takes the weight gradient as a convolution whose "kernel" is the
//! whole output gradient, so on our shapes most GEMMs are a few rows thick (perf: gemm's 1×6
//! microkernel alone took 18% of a step) and every layer converts NCHW ↔ NHWC twice. Here the
//! pixels of the whole batch form the GEMM's long side in every product of the forward and backward
//! pass, so the matrices are large and the layout is converted once per network, not per layer.
//!
//! - [`down_conv`]: `leaky(conv(x, w) + b)`, `[B, H, W, Ci]` → `[B, H/2, W/2, Co]`, the weights
//!   and bias of a burn [`Conv2d`] (`[Co, Ci, 4, 4]`, `[Co]`).
//! - [`up_conv`]: `leaky(conv_transpose(x, w) + b)`, `[B, H, W, Ci]` → `[B, 2H, 2W, Co]`, the
//!   weights and bias of a burn [`ConvTranspose2d`] (`[Ci, Co, 4, 4]`, `[Co]`).
//! - [`dense`]: `x · W + b` of a burn [`Linear`] (`[in, out]`, `[out]`): as burn's, but its
//!   products with a long inner dimension (`dL/dx` of the decoders' 512 → 4096 layer) are split
//!   along it, where burn's single GEMM ran at ~20 GFLOP/s.
//!
//! Both are burn backend extensions with their own backward pass, so they take part in autodiff
//! like any burn op and their parameters stay ordinary burn `Param`s (records, optimizers,
//! checkpoints unchanged). They run on the Flex backend, the one this project builds; the tests
//! check them against burn's own layers, values and gradients.
//!
//! The two share their data movement: the transposed layer's forward scatter is the convolution's
//! backward scatter ([`col2im`]), and its backward gather is the convolution's forward gather
//! ([`im2col`]): both are the adjoint pair of one patch layout, where row `(b, y, x)` of the patch
//! matrix holds the 16 fine-map pixels `(2y − 1 + ky, 2x − 1 + kx)` of a coarse pixel, `ky` and
//! `kx` in `0..4`, ordered channel-major as burn's weights are (zeros outside the map).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::module::Param;
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

/// Kernel side of both layers.
const KERNEL: usize = 4;
/// Kernel taps, `KERNEL²`.
const TAPS: usize = KERNEL * KERNEL;

/// Backend extension: the two layers on a backend's own tensors.
#[backend_extension(Flex, Autodiff)]
pub trait LayerBackend: Backend {
    /// `leaky(conv(x, w) + b)` over NHWC `x` `[B, H, W, Ci]`, `w` `[Co, Ci, 4, 4]`, `b` `[Co]`.
    fn down_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        slope: f32,
    ) -> FloatTensor<Self>;

    /// `leaky(conv_transpose(x, w) + b)` over NHWC `x` `[B, H, W, Ci]`, `w` `[Ci, Co, 4, 4]`,
    /// `b` `[Co]`.
    fn up_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        slope: f32,
    ) -> FloatTensor<Self>;

    /// `x · w + b` for `x` `[B, in]`, `w` `[in, out]`, `b` `[out]`.
    fn dense(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// `leaky(conv(x, w) + b)` of a stride-2 4×4 padding-1 [`Conv2d`] over an NHWC map
/// `[B, H, W, Ci]` (`H`, `W` even) → `[B, H/2, W/2, Co]`. `slope` 1 is no activation.
pub fn down_conv(x: Tensor<4>, conv: &Conv2d, slope: f32) -> Tensor<4> {
    let bias = layer_bias(conv.bias.as_ref(), conv.weight.dims()[0], &x.device());
    let out = <Dispatch as LayerBackend>::down_conv(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        bias.into_dispatch(),
        slope,
    );
    Tensor::from_dispatch(out)
}

/// `leaky(conv_transpose(x, w) + b)` of a stride-2 4×4 padding-1 [`ConvTranspose2d`] over an NHWC
/// map `[B, H, W, Ci]` → `[B, 2H, 2W, Co]`. `slope` 1 is no activation.
pub fn up_conv(x: Tensor<4>, deconv: &ConvTranspose2d, slope: f32) -> Tensor<4> {
    let bias = layer_bias(deconv.bias.as_ref(), deconv.weight.dims()[1], &x.device());
    let out = <Dispatch as LayerBackend>::up_conv(
        x.into_dispatch(),
        deconv.weight.val().into_dispatch(),
        bias.into_dispatch(),
        slope,
    );
    Tensor::from_dispatch(out)
}

/// `x · W + b` of a burn [`Linear`] over `[B, in]` → `[B, out]`.
pub fn dense(x: Tensor<2>, linear: &Linear) -> Tensor<2> {
    let bias = layer_bias(linear.bias.as_ref(), linear.weight.dims()[1], &x.device());
    let out = <Dispatch as LayerBackend>::dense(
        x.into_dispatch(),
        linear.weight.val().into_dispatch(),
        bias.into_dispatch(),
    );
    Tensor::from_dispatch(out)
}

/// A layer's bias, or zeros for a layer built without one.
fn layer_bias(bias: Option<&Param<Tensor<1>>>, channels: usize, device: &Device) -> Tensor<1> {
    bias.map(|b| b.val()).unwrap_or_else(|| Tensor::zeros([channels], device))
}

impl LayerBackend for Flex {
    fn down_conv(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, slope: f32) -> FlexTensor {
        down_forward(&x, &weight, &bias, slope).0
    }

    fn up_conv(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, slope: f32) -> FlexTensor {
        up_forward(&x, &weight, &bias, slope)
    }

    fn dense(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
        dense_forward(&contiguous(&x), &contiguous(&weight), &bias)
    }
}

/// What the convolution's backward pass needs: its patch matrix (kept from the forward pass
/// rather than gathered twice), weights, activated output and slope.
#[derive(Debug, Clone)]
struct DownState {
    patches: FlexTensor,
    /// `[Co, Ci, 4, 4]`, contiguous.
    weight: FlexTensor,
    output: FlexTensor,
    input_shape: [usize; 4],
    slope: f32,
}

/// What the transposed convolution's backward pass needs.
#[derive(Debug, Clone)]
struct UpState {
    /// Contiguous.
    input: FlexTensor,
    /// `[Ci, Co, 4, 4]`, contiguous.
    weight: FlexTensor,
    output: FlexTensor,
    slope: f32,
}

/// What the dense layer's backward pass needs (both contiguous).
#[derive(Debug, Clone)]
struct DenseState {
    input: FlexTensor,
    weight: FlexTensor,
}

/// `(dL/dx if wanted, dL/dw, dL/db)` of one layer.
type LayerGradients = (Option<FlexTensor>, FlexTensor, FlexTensor);

/// The backward step all three layers share: the layer's gradients for the parents that need them.
fn backward_step<S>(
    ops: Ops<S, 3>,
    grads: &mut Gradients,
    layer_backward: fn(&S, &FlexTensor, bool) -> LayerGradients,
) {
    let [node_x, node_w, node_b] = ops.parents;
    let grad = grads.consume::<Flex>(&ops.node);
    let (dx, dw, db) = layer_backward(&ops.state, &grad, node_x.is_some());
    if let (Some(node), Some(dx)) = (node_x, dx) {
        grads.register::<Flex>(node.id, dx);
    }
    if let Some(node) = node_w {
        grads.register::<Flex>(node.id, dw);
    }
    if let Some(node) = node_b {
        grads.register::<Flex>(node.id, db);
    }
}

#[derive(Debug)]
struct DenseBackward;

impl Backward<Flex, 3> for DenseBackward {
    type State = DenseState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        backward_step(ops, grads, dense_backward);
    }
}

#[derive(Debug)]
struct DownConvBackward;

impl Backward<Flex, 3> for DownConvBackward {
    type State = DownState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        backward_step(ops, grads, down_backward);
    }
}

#[derive(Debug)]
struct UpConvBackward;

impl Backward<Flex, 3> for UpConvBackward {
    type State = UpState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        backward_step(ops, grads, up_backward);
    }
}

/// The forward step all three layers share: `forward(x, w, b)` gives the output and the state the
/// backward pass needs (cheap handles; dropped at once when nothing is tracked).
fn tracked_layer<C: CheckpointStrategy, O: Backward<Flex, 3>>(
    op: O,
    x: FloatTensor<Autodiff<Flex, C>>,
    weight: FloatTensor<Autodiff<Flex, C>>,
    bias: FloatTensor<Autodiff<Flex, C>>,
    forward: impl FnOnce(FlexTensor, FlexTensor, FlexTensor) -> (FlexTensor, O::State),
) -> FloatTensor<Autodiff<Flex, C>> {
    let (x, x_node) = x.into_parts();
    let (weight, w_node) = weight.into_parts();
    let (bias, b_node) = bias.into_parts();
    match op.prepare::<C>([x_node, w_node, b_node]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let (output, state) = forward(x, weight, bias);
            prep.finish(state, output)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(x, weight, bias).0),
    }
}

impl<C: CheckpointStrategy> LayerBackend for Autodiff<Flex, C> {
    fn down_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        slope: f32,
    ) -> FloatTensor<Self> {
        tracked_layer::<C, _>(DownConvBackward, x, weight, bias, |x, weight, bias| {
            let input_shape = dims4(&x);
            let weight = contiguous(&weight);
            let (output, patches) = down_forward(&x, &weight, &bias, slope);
            (output.clone(), DownState { patches, weight, output, input_shape, slope })
        })
    }

    fn up_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        slope: f32,
    ) -> FloatTensor<Self> {
        tracked_layer::<C, _>(UpConvBackward, x, weight, bias, |x, weight, bias| {
            let (x, weight) = (contiguous(&x), contiguous(&weight));
            let output = up_forward(&x, &weight, &bias, slope);
            (output.clone(), UpState { input: x, weight, output, slope })
        })
    }

    fn dense(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked_layer::<C, _>(DenseBackward, x, weight, bias, |x, weight, bias| {
            let (x, weight) = (contiguous(&x), contiguous(&weight));
            let output = dense_forward(&x, &weight, &bias);
            (output, DenseState { input: x, weight })
        })
    }
}

// ---------------------------------------------------------------------------------------------
// The layers on Flex tensors.
//
// Patch columns are ordered (channel, tap), the order of burn's weight layouts, so every GEMM
// reads the weights and writes their gradients in burn's own layout: a convolution's `[Co, Ci, 4,
// 4]` is its `[Co, 16·Ci]` matrix, a transposed convolution's `[Ci, Co, 4, 4]` its `[Ci, 16·Co]`
// matrix, and no weight is ever reordered (at batch 1 a reorder cost more than the products).

/// Forward convolution; returns the output and the patch matrix `[B·H/2·W/2, 16·Ci]`.
fn down_forward(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    slope: f32,
) -> (FlexTensor, FlexTensor) {
    let [batch, height, width, cin] = dims4(x);
    let [cout, wcin, kh, kw] = dims4(weight);
    assert!(
        wcin == cin && kh == KERNEL && kw == KERNEL && height % 2 == 0 && width % 2 == 0,
        "down_conv: input {:?} and weight {:?} are not a stride-2 4×4 layer",
        [batch, height, width, cin],
        [cout, wcin, kh, kw]
    );
    let map = PatchMap { batch, fine_h: height, fine_w: width, channels: cin };
    let patches = im2col(map, slice(&contiguous(x)));
    let rows = map.rows();
    let mut out = matmul(&patches, false, slice(&contiguous(weight)), true, rows, cout, TAPS * cin);
    bias_activation(&mut out, slice(&contiguous(bias)), slope);
    (tensor(out, [batch, height / 2, width / 2, cout]), tensor(patches, [rows, TAPS * cin]))
}

/// Backward convolution: `(dx if wanted, dw, db)`.
fn down_backward(s: &DownState, grad: &FlexTensor, want_dx: bool) -> LayerGradients {
    let [batch, height, width, cin] = s.input_shape;
    let [cout, ..] = dims4(&s.weight);
    let map = PatchMap { batch, fine_h: height, fine_w: width, channels: cin };
    let rows = map.rows();
    let k = TAPS * cin;
    let (dz, db) = activation_backward(slice(&contiguous(grad)), slice(&s.output), s.slope, cout);
    let dw = matmul(&dz, true, slice(&s.patches), false, cout, k, rows);
    let dx = want_dx.then(|| {
        let dpatches = matmul(&dz, false, slice(&s.weight), false, rows, k, cout);
        tensor(col2im(map, &dpatches), [batch, height, width, cin])
    });
    (dx, tensor(dw, [cout, cin, KERNEL, KERNEL]), tensor(db, [cout]))
}

/// Forward transposed convolution.
fn up_forward(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor, slope: f32) -> FlexTensor {
    let [batch, height, width, cin] = dims4(x);
    let [wcin, cout, kh, kw] = dims4(weight);
    assert!(
        wcin == cin && kh == KERNEL && kw == KERNEL,
        "up_conv: input {:?} and weight {:?} are not a stride-2 4×4 layer",
        [batch, height, width, cin],
        [wcin, cout, kh, kw]
    );
    let map = PatchMap { batch, fine_h: 2 * height, fine_w: 2 * width, channels: cout };
    let rows = map.rows();
    let patches =
        matmul(slice(&contiguous(x)), false, slice(&contiguous(weight)), false, rows, TAPS * cout, cin);
    let bias = contiguous(bias);
    let bias = slice(&bias);
    let out = col2im_then(map, &patches, |image| bias_activation_serial(image, bias, slope));
    tensor(out, [batch, 2 * height, 2 * width, cout])
}

/// Backward transposed convolution: `(dx if wanted, dw, db)`.
fn up_backward(s: &UpState, grad: &FlexTensor, want_dx: bool) -> LayerGradients {
    let [batch, height, width, cin] = dims4(&s.input);
    let [_, cout, ..] = dims4(&s.weight);
    let map = PatchMap { batch, fine_h: 2 * height, fine_w: 2 * width, channels: cout };
    let rows = map.rows();
    let k = TAPS * cout;
    let (dz, db) = activation_backward(slice(&contiguous(grad)), slice(&s.output), s.slope, cout);
    let dpatches = im2col(map, &dz);
    let dw = matmul(slice(&s.input), true, &dpatches, false, cin, k, rows);
    let dx = want_dx.then(|| {
        let dx = matmul(&dpatches, false, slice(&s.weight), true, rows, cin, k);
        tensor(dx, [batch, height, width, cin])
    });
    (dx, tensor(dw, [cin, cout, KERNEL, KERNEL]), tensor(db, [cout]))
}

/// Forward dense layer over contiguous `x` `[B, in]` and `w` `[in, out]`.
fn dense_forward(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor) -> FlexTensor {
    let [batch, inputs] = dims2(x);
    let [w_in, outputs] = dims2(weight);
    assert_eq!(w_in, inputs, "dense: input [{batch}, {inputs}] against weight [{w_in}, {outputs}]");
    let mut out = matmul(slice(x), false, slice(weight), false, batch, outputs, inputs);
    bias_activation(&mut out, slice(&contiguous(bias)), 1.0);
    tensor(out, [batch, outputs])
}

/// Backward dense layer: `(dx if wanted, dw, db)`.
fn dense_backward(s: &DenseState, grad: &FlexTensor, want_dx: bool) -> LayerGradients {
    let [batch, inputs] = dims2(&s.input);
    let [_, outputs] = dims2(&s.weight);
    let grad = contiguous(grad);
    let dy = slice(&grad);
    let dw = matmul(slice(&s.input), true, dy, false, inputs, outputs, batch);
    let db = column_sums(dy, outputs);
    // `dxᵀ = W · dyᵀ`, then one small transpose: with the batch (16 or 32) as the GEMM's short
    // side in `n` rather than `m`, the decoders' `16 × 512 × 4096` product took 0.56 ms instead of
    // 1.28 (gemm crate, 2 threads).
    let dx = want_dx.then(|| {
        let dx_t = matmul(slice(&s.weight), false, dy, true, inputs, batch, outputs);
        tensor(transpose(&dx_t, inputs, batch), [batch, inputs])
    });
    (dx, tensor(dw, [inputs, outputs]), tensor(db, [outputs]))
}

// ---------------------------------------------------------------------------------------------
// Kernels on slices.

/// One fine NHWC map and the coarse map a stride-2 4×4 padding-1 layer pairs with it.
#[derive(Debug, Clone, Copy)]
struct PatchMap {
    /// Images.
    batch: usize,
    /// Fine map height (the convolution's input, the transposed convolution's output); even.
    fine_h: usize,
    /// Fine map width; even.
    fine_w: usize,
    /// Channels of the fine map.
    channels: usize,
}

impl PatchMap {
    fn coarse_h(&self) -> usize {
        self.fine_h / 2
    }
    fn coarse_w(&self) -> usize {
        self.fine_w / 2
    }
    /// Rows of the patch matrix: coarse pixels of the whole batch.
    fn rows(&self) -> usize {
        self.batch * self.coarse_h() * self.coarse_w()
    }
}

/// Fine map `[B, Hf, Wf, C]` → patch matrix `[B·Hc·Wc, C·16]`, columns (channel, tap); taps
/// outside the map are zeros.
fn im2col(map: PatchMap, fine: &[f32]) -> Vec<f32> {
    let c = map.channels;
    let (hf, wf, hc, wc) = (map.fine_h, map.fine_w, map.coarse_h(), map.coarse_w());
    debug_assert_eq!(fine.len(), map.batch * hf * wf * c);
    let row_len = TAPS * c;
    let len = map.rows() * row_len;
    // Every element is written below (a pixel or a zero), so no zero fill first.
    let mut patches: Vec<f32> = Vec::with_capacity(len);
    // One task per coarse row of one image.
    patches.spare_capacity_mut()[..len].par_chunks_mut(wc * row_len).enumerate().for_each(|(task, out)| {
        let (b, y) = (task / hc, task % hc);
        let image = &fine[b * hf * wf * c..(b + 1) * hf * wf * c];
        for (x, row) in out.chunks_exact_mut(row_len).enumerate() {
            for ky in 0..KERNEL {
                let fy = (2 * y + ky).checked_sub(1).filter(|&fy| fy < hf);
                for kx in 0..KERNEL {
                    let fx = (2 * x + kx).checked_sub(1).filter(|&fx| fx < wf);
                    let tap = ky * KERNEL + kx;
                    match (fy, fx) {
                        (Some(fy), Some(fx)) => {
                            let pixel = &image[(fy * wf + fx) * c..][..c];
                            for (ci, v) in pixel.iter().enumerate() {
                                row[ci * TAPS + tap].write(*v);
                            }
                        }
                        _ => {
                            for ci in 0..c {
                                row[ci * TAPS + tap].write(0.0);
                            }
                        }
                    }
                }
            }
        }
    });
    // SAFETY: the chunks cover `0..len` (rows × row_len, rows = B·Hc tasks of Wc rows each) and
    // every row's C·16 elements were written above.
    unsafe { patches.set_len(len) };
    patches
}

/// The adjoint of [`im2col`]: each patch row's taps are added into the fine map.
fn col2im(map: PatchMap, patches: &[f32]) -> Vec<f32> {
    col2im_then(map, patches, |_| {})
}

/// [`col2im`], then `finish` on each image's part of the fine map while it is still in cache.
fn col2im_then(map: PatchMap, patches: &[f32], finish: impl Fn(&mut [f32]) + Sync) -> Vec<f32> {
    let c = map.channels;
    let (hf, wf, hc, wc) = (map.fine_h, map.fine_w, map.coarse_h(), map.coarse_w());
    let row_len = TAPS * c;
    debug_assert_eq!(patches.len(), map.rows() * row_len);
    let mut fine = vec![0.0; map.batch * hf * wf * c];
    // One task per image: images are disjoint in the output.
    fine.par_chunks_mut(hf * wf * c).enumerate().for_each(|(b, image)| {
        for y in 0..hc {
            for x in 0..wc {
                let row = &patches[((b * hc + y) * wc + x) * row_len..][..row_len];
                for ky in 0..KERNEL {
                    let Some(fy) = (2 * y + ky).checked_sub(1).filter(|&fy| fy < hf) else { continue };
                    for kx in 0..KERNEL {
                        let Some(fx) = (2 * x + kx).checked_sub(1).filter(|&fx| fx < wf) else { continue };
                        let tap = ky * KERNEL + kx;
                        let pixel = &mut image[(fy * wf + fx) * c..][..c];
                        for (ci, v) in pixel.iter_mut().enumerate() {
                            *v += row[ci * TAPS + tap];
                        }
                    }
                }
            }
        }
        finish(image);
    });
    fine
}

/// Rows per task of the elementwise passes.
const ELEMENTWISE_CHUNK: usize = 1 << 14;

/// In place over rows of `bias.len()` channels: `z ← leaky(z + b)`.
fn bias_activation(z: &mut [f32], bias: &[f32], slope: f32) {
    let c = bias.len();
    let chunk = (ELEMENTWISE_CHUNK / c).max(1) * c;
    z.par_chunks_mut(chunk).for_each(|part| bias_activation_serial(part, bias, slope));
}

/// [`bias_activation`] on one thread (inside an outer parallel loop).
fn bias_activation_serial(z: &mut [f32], bias: &[f32], slope: f32) {
    for row in z.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            let s = *v + b;
            *v = if s > 0.0 { s } else { s * slope };
        }
    }
}

/// `dL/dz` from `dL/dy` and `y = leaky(z)` (the slope is 1 where `y > 0`, the sign of `z`), and in
/// the same pass `dL/db`, the sums of `dL/dz` over rows of `channels`.
fn activation_backward(grad: &[f32], output: &[f32], slope: f32, channels: usize) -> (Vec<f32>, Vec<f32>) {
    let chunk = (ELEMENTWISE_CHUNK / channels).max(1) * channels;
    let mut dz: Vec<f32> = Vec::with_capacity(grad.len());
    let partial: Vec<Vec<f32>> = dz.spare_capacity_mut()[..grad.len()]
        .par_chunks_mut(chunk)
        .zip(grad.par_chunks(chunk).zip(output.par_chunks(chunk)))
        .map(|(d, (g, y))| {
            let mut sums = vec![0.0; channels];
            for ((d, g), y) in
                d.chunks_exact_mut(channels).zip(g.chunks_exact(channels)).zip(y.chunks_exact(channels))
            {
                for (((d, g), y), s) in d.iter_mut().zip(g).zip(y).zip(sums.iter_mut()) {
                    let v = if *y > 0.0 { *g } else { g * slope };
                    d.write(v);
                    *s += v;
                }
            }
            sums
        })
        .collect();
    // SAFETY: the chunks cover `0..grad.len()` (a multiple of `channels`: asserted by the
    // callers' shapes) and each element was written above.
    debug_assert_eq!(grad.len() % channels, 0);
    unsafe { dz.set_len(grad.len()) };
    (dz, sum_in_order(partial, channels))
}

/// Adds per-chunk partial sums in chunk order: the same sums whatever the thread count.
fn sum_in_order(partial: Vec<Vec<f32>>, channels: usize) -> Vec<f32> {
    let mut sums = vec![0.0; channels];
    for p in partial {
        for (s, v) in sums.iter_mut().zip(p) {
            *s += v;
        }
    }
    sums
}

/// `[rows, cols]` → `[cols, rows]`.
fn transpose(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; rows * cols];
    for (r, row) in m.chunks_exact(cols).enumerate() {
        for (c, v) in row.iter().enumerate() {
            t[c * rows + r] = *v;
        }
    }
    t
}

/// Sums over rows of `channels` columns.
fn column_sums(m: &[f32], channels: usize) -> Vec<f32> {
    let chunk = (ELEMENTWISE_CHUNK / channels).max(1) * channels;
    let partial: Vec<Vec<f32>> = m
        .par_chunks(chunk)
        .map(|part| {
            let mut sums = vec![0.0; channels];
            for row in part.chunks_exact(channels) {
                for (s, v) in sums.iter_mut().zip(row) {
                    *s += v;
                }
            }
            sums
        })
        .collect();
    sum_in_order(partial, channels)
}

/// `a · b` (`m × n`), all row-major; `a_t`: `a` is stored `[k, m]`, `b_t`: `b` is `[n, k]`.
///
/// Weight gradients are products with a short, wide output and a long inner dimension (all pixels
/// of the batch): gemm parallelises over the output only, so those are split along `k` into
/// [`SPLIT_K_CHUNKS`] slices run in parallel and summed in slice order — a fixed split, so the
/// bits do not depend on the thread count. Measured with the `gemm` crate here (2 threads):
/// `32 × 48 × 32768` 1.88 → 0.54 ms, `64 × 512 × 8192` 3.94 → 2.33 ms, `256 × 2048 × 512`
/// 1.96 → 2.24 ms (hence the rule in [`split_k`]).
fn matmul(a: &[f32], a_t: bool, b: &[f32], b_t: bool, m: usize, n: usize, k: usize) -> Vec<f32> {
    assert!(a.len() == m * k && b.len() == k * n, "matmul: operand sizes");
    if m == 0 || n == 0 || k == 0 {
        return vec![0.0; m * n];
    }
    // Element (i, l) of `a` and (l, j) of `b` through their strides.
    let (a_cs, a_rs) = if a_t { (m as isize, 1) } else { (1, k as isize) };
    let (b_cs, b_rs) = if b_t { (k as isize, 1) } else { (1, n as isize) };
    let threads = rayon::current_num_threads();
    if !split_k(m, n, k) {
        let parallelism =
            if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
        // SAFETY: both operands cover their whole slices (sizes checked above).
        return unsafe { product(m, n, k, a.as_ptr(), a_cs, a_rs, b.as_ptr(), b_cs, b_rs, parallelism) };
    }
    let per = k.div_ceil(SPLIT_K_CHUNKS);
    let inner = gemm::Parallelism::Rayon((threads / SPLIT_K_CHUNKS).max(1));
    let parts: Vec<Vec<f32>> = (0..SPLIT_K_CHUNKS)
        .into_par_iter()
        .map(|chunk| {
            let start = chunk * per;
            let len = per.min(k.saturating_sub(start));
            // Offset of inner index `start`: one row of a `[k, ·]` operand, one column of a `[·, k]`.
            let a_off = start * if a_t { m } else { 1 };
            let b_off = start * if b_t { 1 } else { n };
            // SAFETY: inner indices `start..start + len` lie in `0..k`, so every element read is
            // one of the full product's, in bounds of `a` and `b`.
            unsafe {
                product(
                    m,
                    n,
                    len,
                    a.as_ptr().add(a_off),
                    a_cs,
                    a_rs,
                    b.as_ptr().add(b_off),
                    b_cs,
                    b_rs,
                    inner,
                )
            }
        })
        .collect();
    let mut parts = parts.into_iter();
    let mut sum = parts.next().expect("at least one slice");
    for part in parts {
        sum.par_chunks_mut(ELEMENTWISE_CHUNK).zip(part.par_chunks(ELEMENTWISE_CHUNK)).for_each(|(s, p)| {
            for (s, p) in s.iter_mut().zip(p) {
                *s += p;
            }
        });
    }
    sum
}

/// Slices of a split-`k` product.
const SPLIT_K_CHUNKS: usize = 4;

/// Whether [`matmul`] splits `k`: a long inner dimension against a small output (measured:
/// helps from `k ≥ 2·√(m·n)`, hurts below).
fn split_k(m: usize, n: usize, k: usize) -> bool {
    k >= 1024 && (k * k) as f64 >= 4.0 * (m * n) as f64
}

/// `m × n` row-major product into fresh memory (no zero fill: a fill would be one more pass over
/// the largest buffers of the step).
///
/// # Safety
/// Element `(i, l)` of the left operand at `a + i·a_rs + l·a_cs` and `(l, j)` of the right at
/// `b + l·b_rs + j·b_cs` must be readable for `i < m`, `j < n`, `l < k`.
#[allow(clippy::too_many_arguments)]
unsafe fn product(
    m: usize,
    n: usize,
    k: usize,
    a: *const f32,
    a_cs: isize,
    a_rs: isize,
    b: *const f32,
    b_cs: isize,
    b_rs: isize,
    parallelism: gemm::Parallelism,
) -> Vec<f32> {
    let mut dst: Vec<f32> = Vec::with_capacity(m * n);
    if k == 0 {
        dst.resize(m * n, 0.0);
        return dst;
    }
    // SAFETY: operands as the caller guarantees; `dst` has capacity m·n and is written, never
    // read (`read_dst` false), through a raw pointer, and all m·n elements are written before
    // `set_len` makes them visible.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            a,
            a_cs,
            a_rs,
            b,
            b_cs,
            b_rs,
            0.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
        dst.set_len(m * n);
    }
    dst
}

fn dims4(t: &FlexTensor) -> [usize; 4] {
    let shape = t.layout().shape();
    assert_eq!(shape.num_dims(), 4, "layers: expected a rank-4 tensor, got {shape:?}");
    [shape[0], shape[1], shape[2], shape[3]]
}

fn dims2(t: &FlexTensor) -> [usize; 2] {
    let shape = t.layout().shape();
    assert_eq!(shape.num_dims(), 2, "dense: expected a rank-2 tensor, got {shape:?}");
    [shape[0], shape[1]]
}

fn contiguous(t: &FlexTensor) -> FlexTensor {
    t.to_contiguous()
}

fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("layers: a contiguous f32 tensor")
}

fn tensor<const D: usize>(data: Vec<f32>, shape: [usize; D]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, shape))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::conv::{Conv2dConfig, ConvTranspose2dConfig};
    use burn::tensor::activation::leaky_relu;
    use burn::tensor::{Device, Distribution};

    fn to_nhwc(x: Tensor<4>) -> Tensor<4> {
        x.permute([0, 2, 3, 1])
    }
    fn to_nchw(x: Tensor<4>) -> Tensor<4> {
        x.permute([0, 3, 1, 2])
    }

    fn assert_close(name: &str, ours: Tensor<4>, reference: Tensor<4>) {
        let (a, b) = (
            ours.into_data().try_to_vec::<f32>().unwrap(),
            reference.into_data().try_to_vec::<f32>().unwrap(),
        );
        assert_eq!(a.len(), b.len(), "{name}: sizes");
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(worst <= 1e-5 * scale.max(1.0), "{name}: worst difference {worst} (scale {scale})");
    }

    fn assert_close_1d(name: &str, ours: Tensor<1>, reference: Tensor<1>) {
        assert_close(name, ours.reshape([1, 1, 1, -1]), reference.reshape([1, 1, 1, -1]));
    }

    fn device() -> Device {
        crate::training_device()
    }

    /// Values and all three gradients of a loss `Σ r ⊙ y` against burn's `Conv2d` + LeakyReLU,
    /// with odd channel counts and a non-square map so no index can be swapped unnoticed.
    #[test]
    fn down_conv_matches_burn_conv2d() {
        let device = device();
        for (cin, cout, h, w, slope) in [(5, 6, 8, 6, 0.05), (3, 4, 4, 10, 1.0), (1, 2, 2, 2, 0.3)] {
            let conv = Conv2dConfig::new([cin, cout], [4, 4])
                .with_stride([2, 2])
                .with_padding(burn::nn::PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(&device);
            let x =
                Tensor::<4>::random([3, cin, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let r = Tensor::<4>::random([3, cout, h / 2, w / 2], Distribution::Normal(0.0, 1.0), &device);
            let ours = to_nchw(down_conv(to_nhwc(x.clone()), &conv, slope));
            let reference = leaky_relu(conv.forward(x.clone()), slope as f64);
            assert_close("output", ours.clone(), reference.clone());
            let g_ours = (ours * r.clone()).sum().backward();
            let g_ref = (reference * r).sum().backward();
            assert_close("dx", x.grad(&g_ours).unwrap(), x.grad(&g_ref).unwrap());
            let wt = conv.weight.val();
            assert_close("dw", wt.grad(&g_ours).unwrap(), wt.grad(&g_ref).unwrap());
            let bt = conv.bias.as_ref().unwrap().val();
            assert_close_1d("db", bt.grad(&g_ours).unwrap(), bt.grad(&g_ref).unwrap());
        }
    }

    #[test]
    fn dense_matches_burn_linear() {
        let device = device();
        // 1100 inputs: the products over the inputs take the split-`k` path.
        for (batch, inputs, outputs) in [(3, 7, 5), (4, 1100, 6)] {
            let linear = burn::nn::LinearConfig::new(inputs, outputs).init(&device);
            let x =
                Tensor::<2>::random([batch, inputs], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let r = Tensor::<2>::random([batch, outputs], Distribution::Normal(0.0, 1.0), &device);
            let ours = dense(x.clone(), &linear);
            let reference = linear.forward(x.clone());
            let as4 = |t: Tensor<2>| t.reshape([1, 1, batch as i64, -1]);
            assert_close("output", as4(ours.clone()), as4(reference.clone()));
            let g_ours = (ours * r.clone()).sum().backward();
            let g_ref = (reference * r).sum().backward();
            assert_close("dx", as4(x.grad(&g_ours).unwrap()), as4(x.grad(&g_ref).unwrap()));
            let wt = linear.weight.val();
            let w4 = |t: Tensor<2>| t.reshape([1, 1, inputs as i64, -1]);
            assert_close("dw", w4(wt.grad(&g_ours).unwrap()), w4(wt.grad(&g_ref).unwrap()));
            let bt = linear.bias.as_ref().unwrap().val();
            assert_close_1d("db", bt.grad(&g_ours).unwrap(), bt.grad(&g_ref).unwrap());
        }
    }

    #[test]
    fn up_conv_matches_burn_conv_transpose2d() {
        let device = device();
        for (cin, cout, h, w, slope) in [(5, 6, 4, 3, 0.05), (4, 3, 2, 5, 1.0), (2, 1, 1, 1, 0.3)] {
            let deconv = ConvTranspose2dConfig::new([cin, cout], [4, 4])
                .with_stride([2, 2])
                .with_padding([1, 1])
                .init(&device);
            let x =
                Tensor::<4>::random([3, cin, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let r = Tensor::<4>::random([3, cout, 2 * h, 2 * w], Distribution::Normal(0.0, 1.0), &device);
            let ours = to_nchw(up_conv(to_nhwc(x.clone()), &deconv, slope));
            let reference = leaky_relu(deconv.forward(x.clone()), slope as f64);
            assert_close("output", ours.clone(), reference.clone());
            let g_ours = (ours * r.clone()).sum().backward();
            let g_ref = (reference * r).sum().backward();
            assert_close("dx", x.grad(&g_ours).unwrap(), x.grad(&g_ref).unwrap());
            let wt = deconv.weight.val();
            assert_close("dw", wt.grad(&g_ours).unwrap(), wt.grad(&g_ref).unwrap());
            let bt = deconv.bias.as_ref().unwrap().val();
            assert_close_1d("db", bt.grad(&g_ours).unwrap(), bt.grad(&g_ref).unwrap());
        }
    }

    /// Without autodiff (inference) the same values come out, and the two thread counts agree
    /// bit for bit (every sum runs in a fixed order).
    #[test]
    fn inference_path_and_thread_counts_agree() {
        let device = crate::cpu_device();
        let conv = Conv2dConfig::new([4, 8], [4, 4])
            .with_stride([2, 2])
            .with_padding(burn::nn::PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device);
        let deconv =
            ConvTranspose2dConfig::new([8, 3], [4, 4]).with_stride([2, 2]).with_padding([1, 1]).init(&device);
        let x = Tensor::<4>::random([2, 16, 16, 4], Distribution::Normal(0.0, 1.0), &device);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                up_conv(down_conv(x.clone(), &conv, 0.05), &deconv, 1.0)
                    .into_data()
                    .try_to_vec::<f32>()
                    .unwrap()
            })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        let reference = to_nhwc(deconv.forward(leaky_relu(conv.forward(to_nchw(x.clone())), 0.05)));
        assert_close(
            "two layers",
            Tensor::<4>::from_data(TensorData::new(one, [2, 16, 16, 3]), &device),
            reference,
        );
    }
    /// Both paths of `matmul` (one GEMM, and split along `k`) in all four operand layouts against
    /// a naive triple loop in f64.
    #[test]
    fn matmul_matches_naive_in_every_layout() {
        for (m, n, k) in [(7, 5, 3), (3, 5, 1500), (9, 33, 4100)] {
            let split = split_k(m, n, k);
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 53 % 97) as f32 - 48.0) / 48.0).collect();
            for (a_t, b_t) in [(false, false), (true, false), (false, true), (true, true)] {
                let at = |i: usize, l: usize| if a_t { a[l * m + i] } else { a[i * k + l] } as f64;
                let bt = |l: usize, j: usize| if b_t { b[j * k + l] } else { b[l * n + j] } as f64;
                let ours = matmul(&a, a_t, &b, b_t, m, n, k);
                for i in 0..m {
                    for j in 0..n {
                        let want: f64 = (0..k).map(|l| at(i, l) * bt(l, j)).sum();
                        let got = ours[i * n + j] as f64;
                        assert!(
                            (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                            "{m}×{n}×{k} (split {split}) a_t {a_t} b_t {b_t} at ({i}, {j}): {got} vs {want}"
                        );
                    }
                }
            }
        }
        assert!(!split_k(7, 5, 3) && split_k(3, 5, 1500) && split_k(9, 33, 4100));
    }

    /// A training step's gradients through both layers at a size where the weight gradients are
    /// split along `k`: one and two threads give the same bits.
    #[test]
    fn gradients_do_not_depend_on_thread_count() {
        let device = device();
        let conv = Conv2dConfig::new([3, 8], [4, 4])
            .with_stride([2, 2])
            .with_padding(burn::nn::PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device);
        let deconv =
            ConvTranspose2dConfig::new([8, 3], [4, 4]).with_stride([2, 2]).with_padding([1, 1]).init(&device);
        let wave: Vec<f32> = (0..4 * 32 * 32 * 3).map(|i| (i as f32 * 0.013).sin()).collect();
        assert!(split_k(8, 48, 4 * 16 * 16), "the test must exercise the split");
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let x = Tensor::<4>::from_data(TensorData::new(wave.clone(), [4, 32, 32, 3]), &device)
                    .require_grad();
                let y = up_conv(down_conv(x.clone(), &conv, 0.05), &deconv, 1.0);
                let grads = (y.clone() * y).sum().backward();
                let mut bits = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
                bits.extend(conv.weight.val().grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap());
                bits.extend(
                    deconv.weight.val().grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap(),
                );
                bits
            })
        };
        assert_eq!(run(1), run(2));
    }
}
