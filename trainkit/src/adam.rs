//! Adam with each parameter's update done in one pass over memory.
//!
//! burn's `Adam` builds the update from about ten tensor operations per parameter, each a full
//! pass that allocates a fresh tensor; on ReenactNet (8.37 M parameters) that took ~40 ms of a
//! ~190 ms step. [`FusedAdam`] computes the same arithmetic, in the same order, in one loop over
//! the parameter, its gradient and the two moments, updating them in place where their buffers are
//! not shared. It keeps burn's [`AdamState`] as its state, so its optimizer records are burn Adam's
//! (checkpoints written before it load unchanged) and [`fused_adam`] is a drop-in
//! [`ModuleOptimizer`].

use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Backend, Dispatch, Flex};
use burn::optim::{AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer};
use burn::tensor::{Device, Tensor};
use rayon::prelude::*;

/// burn's Adam defaults (`AdamConfig::new()`): β₁ 0.9, β₂ 0.999, ε 1e-5.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedAdam {
    /// Decay of the first moment.
    pub beta_1: f32,
    /// Decay of the second moment.
    pub beta_2: f32,
    /// Added to the second moment's square root (scaled by its bias correction, as burn does).
    pub epsilon: f32,
}

impl Default for FusedAdam {
    fn default() -> Self {
        Self { beta_1: 0.9, beta_2: 0.999, epsilon: 1e-5 }
    }
}

/// A whole-module [`FusedAdam`] with the default settings, in place of `AdamConfig::new().init()`.
pub fn fused_adam() -> ModuleOptimizer {
    ModuleOptimizer::from(FusedAdam::default())
}

/// The scalars of one update (step `t`), precomputed once per parameter.
#[derive(Debug, Clone, Copy)]
pub struct AdamCoefficients {
    /// Learning rate.
    pub lr: f32,
    /// β₁.
    pub beta_1: f32,
    /// β₂.
    pub beta_2: f32,
    /// `√(1 − β₂ᵗ) / (1 − β₁ᵗ)`.
    pub combined: f32,
    /// `ε · √(1 − β₂ᵗ)`.
    pub epsilon: f32,
}

/// Backend extension: the fused update on a backend's own tensors.
#[backend_extension(Flex)]
pub trait FusedAdamBackend: Backend {
    /// `(param′, m′, v′)` from a parameter, its gradient and its moments (all the same shape).
    fn adam_update(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        moment_1: FloatTensor<Self>,
        moment_2: FloatTensor<Self>,
        coefficients: AdamCoefficients,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

impl FusedAdamBackend for Flex {
    fn adam_update(
        param: FlexTensor,
        grad: FlexTensor,
        moment_1: FlexTensor,
        moment_2: FlexTensor,
        c: AdamCoefficients,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let (mut p, mut m, mut v) = (dense(param), dense(moment_1), dense(moment_2));
        let g = grad.to_contiguous();
        let g: &[f32] = g.as_slice().expect("adam: a contiguous f32 gradient");
        // Copy-on-write: in place unless another tensor shares the buffer.
        let (ps, ms, vs) = (p.storage_mut::<f32>(), m.storage_mut::<f32>(), v.storage_mut::<f32>());
        assert!(ps.len() == g.len() && ms.len() == g.len() && vs.len() == g.len(), "adam: shapes differ");
        const CHUNK: usize = 1 << 14;
        ps.par_chunks_mut(CHUNK)
            .zip(ms.par_chunks_mut(CHUNK))
            .zip(vs.par_chunks_mut(CHUNK))
            .zip(g.par_chunks(CHUNK))
            .for_each(|(((p, m), v), g)| {
                for (((p, m), v), g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                    // burn's order of operations, so both give the same numbers.
                    *m = *m * c.beta_1 + *g * (1.0 - c.beta_1);
                    *v = *v * c.beta_2 + (*g * *g) * (1.0 - c.beta_2);
                    let update = (*m * c.combined) / (v.sqrt() + c.epsilon);
                    *p -= update * c.lr;
                }
            });
        (p, m, v)
    }
}

/// The tensor as a dense buffer starting at offset 0 (a view is copied out first).
fn dense(t: FlexTensor) -> FlexTensor {
    let shape = t.layout().shape().clone();
    let whole = t.layout().contiguous_offsets() == Some((0, shape.num_elements()))
        && t.bytes().len() == shape.num_elements() * std::mem::size_of::<f32>();
    if whole {
        t
    } else {
        FlexTensor::from_data(t.into_data())
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let (time, moment_1, moment_2) = match state {
            Some(s) => (s.momentum.time + 1, s.momentum.moment_1, s.momentum.moment_2),
            None => (1, grad.zeros_like(), grad.zeros_like()),
        };
        let t = time as i32;
        let bias_correction_2 = (1.0 - self.beta_2.powi(t)).sqrt();
        let coefficients = AdamCoefficients {
            lr: lr as f32,
            beta_1: self.beta_1,
            beta_2: self.beta_2,
            combined: bias_correction_2 / (1.0 - self.beta_1.powi(t)),
            epsilon: self.epsilon * bias_correction_2,
        };
        let (p, m, v) = <Dispatch as FusedAdamBackend>::adam_update(
            tensor.into_dispatch(),
            grad.into_dispatch(),
            moment_1.into_dispatch(),
            moment_2.into_dispatch(),
            coefficients,
        );
        let momentum = AdaptiveMomentumState::new(time, Tensor::from_dispatch(m), Tensor::from_dispatch(v));
        (Tensor::from_dispatch(p), Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::TensorData;

    fn run(mut optim: ModuleOptimizer, steps: usize) -> Vec<f32> {
        let device = crate::training_device();
        let mut init = crate::SeededInit::new(3);
        let mut layer: Linear = LinearConfig::new(37, 19).init(&device);
        init.linear(&mut layer, &device);
        // Fixed data (burn's global generator is not seeded).
        let wave = |n: usize, f: f32| (0..n).map(|i| (i as f32 * f).sin()).collect::<Vec<f32>>();
        let x = Tensor::<2>::from_data(TensorData::new(wave(8 * 37, 0.37), [8, 37]), &device);
        let y = Tensor::<2>::from_data(TensorData::new(wave(8 * 19, 1.3), [8, 19]), &device);
        for _ in 0..steps {
            let loss = (layer.forward(x.clone()) - y.clone()).powf_scalar(2.0).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &layer);
            layer = optim.step(1e-2, layer, grads);
        }
        let mut out = layer.weight.val().into_data().try_to_vec::<f32>().unwrap();
        out.extend(layer.bias.unwrap().val().into_data().try_to_vec::<f32>().unwrap());
        out
    }

    /// Ten steps move the parameters far from their start; both optimizers end within float
    /// rounding of each other.
    #[test]
    fn matches_burn_adam() {
        let ours = run(fused_adam(), 10);
        let burns = run(AdamConfig::new().init(), 10);
        let start = run(fused_adam(), 0);
        let moved = start.iter().zip(&burns).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        let worst = ours.iter().zip(&burns).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(moved > 0.05, "the parameters barely moved ({moved})");
        assert!(worst < 1e-5, "fused Adam differs from burn's Adam by {worst}");
    }

    /// A record written by one loads into the other and the next step agrees.
    #[test]
    fn records_are_burn_adams() {
        let device = crate::training_device();
        let layer: Linear = LinearConfig::new(5, 3).init(&device);
        let x = Tensor::<2>::ones([2, 5], &device);
        let grads = GradientsParams::from_grads(layer.forward(x.clone()).sum().backward(), &layer);
        let mut burns = AdamConfig::new().init();
        let layer = burns.step(1e-2, layer, grads);
        let bytes = crate::optimizer_to_bytes(&burns).unwrap();
        let mut ours = crate::adam_from_bytes(&bytes, std::path::Path::new("test")).unwrap();
        let step = |optim: &mut ModuleOptimizer, layer: Linear| {
            let grads = GradientsParams::from_grads(layer.forward(x.clone()).sum().backward(), &layer);
            optim.step(1e-2, layer, grads).weight.val().into_data().try_to_vec::<f32>().unwrap()
        };
        let a = step(&mut ours, layer.clone());
        let b = step(&mut burns, layer.clone());
        let worst = a.iter().zip(&b).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-6, "step after reload differs by {worst}");
        let _ = layer.into_record();
    }
}
