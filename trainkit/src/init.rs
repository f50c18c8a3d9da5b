//! Seeded parameter initialisation with PyTorch's default bounds, independent of any backend's
//! global random state (so two models built with one seed are identical, even when tests run in
//! parallel threads).

use burn::module::Param;
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};

/// A seeded source of initial parameter values.
#[derive(Debug, Clone)]
pub struct SeededInit {
    rng: rand_chacha::ChaCha8Rng,
    /// Weight bounds are `gain / √fan_in` (1 = PyTorch's default).
    weight_gain: f32,
}

impl SeededInit {
    /// From a seed.
    pub fn new(seed: u64) -> Self {
        Self { rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed), weight_gain: 1.0 }
    }

    /// He (Kaiming) uniform for ReLU-like layers, `U(±√6/√fan_in)`, biases as PyTorch's. Keeps
    /// the activations' variance through the stack where PyTorch's default divides it by ~3 per
    /// layer (which left BPNet's output almost independent of its input at the start).
    pub fn he(seed: u64) -> Self {
        Self { weight_gain: 6f32.sqrt(), ..Self::new(seed) }
    }

    fn uniform<const D: usize>(&mut self, shape: [usize; D], bound: f32, device: &Device) -> Tensor<D> {
        let n = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| self.rng.random_range(-bound..=bound)).collect();
        Tensor::from_data(TensorData::new(values, shape), device)
    }

    fn replace<const D: usize>(&mut self, param: &mut Param<Tensor<D>>, bound: f32, device: &Device) {
        let shape: [usize; D] = param.val().dims();
        *param = Param::from_tensor(self.uniform(shape, bound, device));
    }

    /// `U(±1/√fan_in)` for weight and bias, `fan_in = in · k²` (PyTorch's `Conv2d` default).
    pub fn conv2d(&mut self, layer: &mut Conv2d, device: &Device) {
        let [_, cin, kh, kw] = layer.weight.val().dims();
        let bound = 1.0 / ((cin * kh * kw) as f32).sqrt();
        self.replace(&mut layer.weight, bound * self.weight_gain, device);
        if let Some(bias) = layer.bias.as_mut() {
            self.replace(bias, bound, device);
        }
    }

    /// PyTorch's `ConvTranspose2d` default: its fan-in is taken from the weight's second axis
    /// (`out · k²`).
    pub fn conv_transpose2d(&mut self, layer: &mut ConvTranspose2d, device: &Device) {
        let [_, cout, kh, kw] = layer.weight.val().dims();
        let bound = 1.0 / ((cout * kh * kw) as f32).sqrt();
        self.replace(&mut layer.weight, bound * self.weight_gain, device);
        if let Some(bias) = layer.bias.as_mut() {
            self.replace(bias, bound, device);
        }
    }

    /// The encoder stack both networks use: stride-2 4×4 convolutions with padding 1 (each
    /// halves the image), `3 → channels[0] → …`, initialised from this generator.
    pub fn strided_convs(&mut self, channels: &[usize], device: &Device) -> Vec<Conv2d> {
        let mut cin = 3;
        channels
            .iter()
            .map(|&c| {
                let mut conv = burn::nn::conv::Conv2dConfig::new([cin, c], [4, 4])
                    .with_stride([2, 2])
                    .with_padding(burn::nn::PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .init(device);
                self.conv2d(&mut conv, device);
                cin = c;
                conv
            })
            .collect()
    }

    /// `U(±1/√in)` (PyTorch's `Linear` default); burn stores the weight as `[in, out]`.
    pub fn linear(&mut self, layer: &mut Linear, device: &Device) {
        let [d_in, _] = layer.weight.val().dims();
        let bound = 1.0 / (d_in as f32).sqrt();
        self.replace(&mut layer.weight, bound * self.weight_gain, device);
        if let Some(bias) = layer.bias.as_mut() {
            self.replace(bias, bound, device);
        }
    }
}

/// `module` with its parameters' ids numbered 1, 2, … in the order the module visits them.
///
/// Why: burn draws each parameter's id at random, and checkpoints store the ids (the optimizer's
/// state is keyed by them), so two runs of one seed wrote different bytes. Numbered in a fixed
/// order, the same seed and data give the same checkpoint, byte for byte. Call it once the
/// module has every parameter it will train with.
pub fn numbered_params<M: burn::module::Module>(module: M) -> M {
    use burn::module::{ModuleMapper, ParamId};
    use burn::tensor::{Bool, Int};
    struct Numbered(u64);
    impl Numbered {
        fn next(&mut self) -> ParamId {
            self.0 += 1;
            ParamId::from(self.0)
        }
    }
    impl ModuleMapper for Numbered {
        fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            param.id = self.next();
            param
        }
        fn map_int<const D: usize>(&mut self, mut param: Param<Tensor<D, Int>>) -> Param<Tensor<D, Int>> {
            param.id = self.next();
            param
        }
        fn map_bool<const D: usize>(&mut self, mut param: Param<Tensor<D, Bool>>) -> Param<Tensor<D, Bool>> {
            param.id = self.next();
            param
        }
    }
    module.map(&mut Numbered(0))
}
