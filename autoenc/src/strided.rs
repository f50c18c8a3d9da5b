//! ReenactNet's two layer kinds — a stride-2 4×4 convolution with padding 1 and its transpose, each
//! with bias and LeakyReLU — as one batched GEMM each, on NHWC feature maps.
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
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

/// Kernel side of both layers.
const KERNEL: usize = 4;
/// Kernel taps, `KERNEL²`.
const TAPS: usize = KERNEL * KERNEL;

/// Backend extension: the two layers on a backend's own tensors.
#[backend_extension(Flex, Autodiff)]
pub trait StridedConvBackend: Backend {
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
}

/// `leaky(conv(x, w) + b)` of a stride-2 4×4 padding-1 [`Conv2d`] over an NHWC map
/// `[B, H, W, Ci]` (`H`, `W` even) → `[B, H/2, W/2, Co]`. `slope` 1 is no activation.
pub fn down_conv(x: Tensor<4>, conv: &Conv2d, slope: f32) -> Tensor<4> {
    let bias = layer_bias(conv.bias.as_ref().map(|b| b.val()), conv.weight.dims()[0], &x);
    let out = <Dispatch as StridedConvBackend>::down_conv(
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
    let bias = layer_bias(deconv.bias.as_ref().map(|b| b.val()), deconv.weight.dims()[1], &x);
    let out = <Dispatch as StridedConvBackend>::up_conv(
        x.into_dispatch(),
        deconv.weight.val().into_dispatch(),
        bias.into_dispatch(),
        slope,
    );
    Tensor::from_dispatch(out)
}

fn layer_bias(bias: Option<Tensor<1>>, channels: usize, like: &Tensor<4>) -> Tensor<1> {
    bias.unwrap_or_else(|| Tensor::zeros([channels], &like.device()))
}

impl StridedConvBackend for Flex {
    fn down_conv(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, slope: f32) -> FlexTensor {
        down_forward(&x, &weight, &bias, slope).0
    }

    fn up_conv(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, slope: f32) -> FlexTensor {
        up_forward(&x, &weight, &bias, slope)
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

#[derive(Debug)]
struct DownConvBackward;

impl Backward<Flex, 3> for DownConvBackward {
    type State = DownState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let s = ops.state;
        let (dx, dw, db) = down_backward(&s, &grad, node_x.is_some());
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
}

#[derive(Debug)]
struct UpConvBackward;

impl Backward<Flex, 3> for UpConvBackward {
    type State = UpState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (dx, dw, db) = up_backward(&ops.state, &grad, node_x.is_some());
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
}

impl<C: CheckpointStrategy> StridedConvBackend for Autodiff<Flex, C> {
    fn down_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        slope: f32,
    ) -> FloatTensor<Self> {
        let (x, x_node) = x.into_parts();
        let (weight, w_node) = weight.into_parts();
        let (bias, b_node) = bias.into_parts();
        match DownConvBackward.prepare::<C>([x_node, w_node, b_node]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let input_shape = dims4(&x);
                let weight = contiguous(&weight);
                let (output, patches) = down_forward(&x, &weight, &bias, slope);
                let state = DownState { patches, weight, output: output.clone(), input_shape, slope };
                prep.finish(state, output)
            }
            OpsKind::UnTracked(prep) => prep.finish(down_forward(&x, &weight, &bias, slope).0),
        }
    }

    fn up_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        slope: f32,
    ) -> FloatTensor<Self> {
        let (x, x_node) = x.into_parts();
        let (weight, w_node) = weight.into_parts();
        let (bias, b_node) = bias.into_parts();
        match UpConvBackward.prepare::<C>([x_node, w_node, b_node]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (x, weight) = (contiguous(&x), contiguous(&weight));
                let output = up_forward(&x, &weight, &bias, slope);
                let state = UpState { input: x, weight, output: output.clone(), slope };
                prep.finish(state, output)
            }
            OpsKind::UnTracked(prep) => prep.finish(up_forward(&x, &weight, &bias, slope)),
        }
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
fn down_backward(
    s: &DownState,
    grad: &FlexTensor,
    want_dx: bool,
) -> (Option<FlexTensor>, FlexTensor, FlexTensor) {
    let [batch, height, width, cin] = s.input_shape;
    let [cout, ..] = dims4(&s.weight);
    let map = PatchMap { batch, fine_h: height, fine_w: width, channels: cin };
    let rows = map.rows();
    let k = TAPS * cin;
    let dz = activation_backward(slice(&contiguous(grad)), slice(&s.output), s.slope);
    let db = column_sums(&dz, cout);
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
    let mut out = col2im(map, &patches);
    bias_activation(&mut out, slice(&contiguous(bias)), slope);
    tensor(out, [batch, 2 * height, 2 * width, cout])
}

/// Backward transposed convolution: `(dx if wanted, dw, db)`.
fn up_backward(
    s: &UpState,
    grad: &FlexTensor,
    want_dx: bool,
) -> (Option<FlexTensor>, FlexTensor, FlexTensor) {
    let [batch, height, width, cin] = dims4(&s.input);
    let [_, cout, ..] = dims4(&s.weight);
    let map = PatchMap { batch, fine_h: 2 * height, fine_w: 2 * width, channels: cout };
    let rows = map.rows();
    let k = TAPS * cout;
    let dz = activation_backward(slice(&contiguous(grad)), slice(&s.output), s.slope);
    let db = column_sums(&dz, cout);
    let dpatches = im2col(map, &dz);
    let dw = matmul(slice(&s.input), true, &dpatches, false, cin, k, rows);
    let dx = want_dx.then(|| {
        let dx = matmul(&dpatches, false, slice(&s.weight), true, rows, cin, k);
        tensor(dx, [batch, height, width, cin])
    });
    (dx, tensor(dw, [cin, cout, KERNEL, KERNEL]), tensor(db, [cout]))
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
    });
    fine
}

/// Rows per task of the elementwise passes.
const ELEMENTWISE_CHUNK: usize = 1 << 14;

/// In place over rows of `bias.len()` channels: `z ← leaky(z + b)`.
fn bias_activation(z: &mut [f32], bias: &[f32], slope: f32) {
    let c = bias.len();
    let chunk = (ELEMENTWISE_CHUNK / c).max(1) * c;
    z.par_chunks_mut(chunk).for_each(|part| {
        for row in part.chunks_exact_mut(c) {
            for (v, b) in row.iter_mut().zip(bias) {
                let s = *v + b;
                *v = if s > 0.0 { s } else { s * slope };
            }
        }
    });
}

/// `dL/dz` from `dL/dy` and `y = leaky(z)`: the slope is 1 where `y > 0` (same sign as `z`).
fn activation_backward(grad: &[f32], output: &[f32], slope: f32) -> Vec<f32> {
    grad.par_iter()
        .zip(output)
        .with_min_len(ELEMENTWISE_CHUNK)
        .map(|(g, y)| if *y > 0.0 { *g } else { g * slope })
        .collect()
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
    // Reduced in chunk order: the same sums whatever the thread count.
    let mut sums = vec![0.0; channels];
    for p in partial {
        for (s, v) in sums.iter_mut().zip(p) {
            *s += v;
        }
    }
    sums
}

/// `a · b` (`m × n`), all row-major; `a_t`: `a` is stored `[k, m]`, `b_t`: `b` is `[n, k]`.
///
/// The product is written into fresh, uninitialised memory: a zero fill would be one more pass
/// over the largest buffers of the step, and the page faults of fresh allocations already are one.
fn matmul(a: &[f32], a_t: bool, b: &[f32], b_t: bool, m: usize, n: usize, k: usize) -> Vec<f32> {
    assert!(a.len() == m * k && b.len() == k * n, "matmul: operand sizes");
    if m == 0 || n == 0 || k == 0 {
        return vec![0.0; m * n];
    }
    let mut dst: Vec<f32> = Vec::with_capacity(m * n);
    let (a_cs, a_rs) = if a_t { (m as isize, 1) } else { (1, k as isize) };
    let (b_cs, b_rs) = if b_t { (k as isize, 1) } else { (1, n as isize) };
    let threads = rayon::current_num_threads();
    let parallelism = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    // SAFETY: the operand sizes were checked above; each is a dense row-major matrix read through
    // the strides of itself or of its transpose, all in bounds. `dst` has capacity m·n and is
    // written, never read (`read_dst` false), through a raw pointer; every one of its m·n elements
    // is written before `set_len` makes them visible.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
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
    assert_eq!(shape.num_dims(), 4, "strided conv: expected a rank-4 tensor, got {shape:?}");
    [shape[0], shape[1], shape[2], shape[3]]
}

fn contiguous(t: &FlexTensor) -> FlexTensor {
    t.to_contiguous()
}

fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("strided conv: a contiguous f32 tensor")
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
        trainkit::training_device()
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
        let device = trainkit::cpu_device();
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
}
