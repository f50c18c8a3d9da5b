//! The regressor: stride-2 4×4 convolutions with LeakyReLU, a dense hidden layer, a sigmoid head,
//! on [`trainkit::layers`].

use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{leaky_relu, sigmoid};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use trainkit::layers::{dense, down_conv};
use trainkit::{SeededInit, TrainError};

/// Shape of a BPNet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BpNetConfig {
    /// Image side in pixels; a multiple of `2^channels.len()`.
    pub image_size: usize,
    /// Output channels of the stride-2 4×4 convolutions.
    pub channels: Vec<usize>,
    /// Width of the dense hidden layer.
    pub hidden: usize,
    /// Blendshape weights predicted (the target rig's shape count).
    pub outputs: usize,
    /// Negative slope of the LeakyReLUs.
    pub leaky_slope: f64,
    /// Side of a region's patch (the mouth, say, through its crop camera) read by a second
    /// tower of the same convolutions, its features joined to the whole image's before the
    /// dense layer, so the region is read at more pixels than the whole frame gives it. A
    /// multiple of `2^channels.len()`; `None`: the whole image only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patch_size: Option<usize>,
}

impl BpNetConfig {
    /// The CPU default for `outputs` weights at 64²: 3→16→32→64→128, dense 2048→256→outputs.
    pub fn new(outputs: usize) -> Self {
        Self {
            image_size: 64,
            channels: vec![16, 32, 64, 128],
            hidden: 256,
            outputs,
            leaky_slope: 0.05,
            patch_size: None,
        }
    }

    /// Errors unless the shape is buildable.
    pub fn validate(&self) -> Result<(), TrainError> {
        if self.channels.is_empty() || self.channels.contains(&0) || self.hidden == 0 || self.outputs == 0 {
            return Err(TrainError::Config(
                "BPNet needs layers, a hidden width and at least one output".into(),
            ));
        }
        let step = 1usize << self.channels.len();
        for (what, size) in [("image", Some(self.image_size)), ("patch", self.patch_size)] {
            let Some(size) = size else { continue };
            if size < step || size % step != 0 {
                return Err(TrainError::Config(format!(
                    "{what} size {size} is not a multiple of {step} (2^{} stride-2 layers)",
                    self.channels.len()
                )));
            }
        }
        // Sizes may come from a checkpoint: bound them before anything is allocated.
        let (mut parameters, mut largest, mut flat) = (0.0f64, 0.0f64, 0.0f64);
        for size in [Some(self.image_size), self.patch_size].into_iter().flatten() {
            let (mut cin, mut side) = (3.0f64, size as f64);
            for &c in &self.channels {
                let c = c as f64;
                side /= 2.0;
                parameters += cin * c * 16.0 + c;
                largest = largest.max(c * side * side);
                cin = c;
            }
            flat += cin * side * side;
        }
        parameters += flat * self.hidden as f64
            + self.hidden as f64 * (1.0 + self.outputs as f64)
            + self.outputs as f64;
        largest = largest.max(self.hidden as f64).max(self.outputs as f64);
        let side = self.image_size.max(self.patch_size.unwrap_or(0));
        trainkit::check_network_size("BPNet", side, parameters, largest)
    }

    /// Features one tower of side `size` hands the dense layer.
    fn tower_flat(&self, size: usize) -> usize {
        self.channels.last().unwrap() * (size >> self.channels.len()).pow(2)
    }

    /// The dense layer's input: the whole image's features, then the patch's.
    fn flat(&self) -> usize {
        self.tower_flat(self.image_size) + self.patch_size.map_or(0, |p| self.tower_flat(p))
    }

    fn towers(&self) -> impl Iterator<Item = usize> {
        [Some(self.image_size), self.patch_size].into_iter().flatten()
    }

    /// Trainable parameters.
    pub fn parameter_count(&self) -> usize {
        let mut n = 0;
        for _ in self.towers() {
            let mut cin = 3;
            for &c in &self.channels {
                n += cin * c * 16 + c;
                cin = c;
            }
        }
        n + self.flat() * self.hidden + self.hidden + self.hidden * self.outputs + self.outputs
    }

    /// About the peak bytes of one training step at `batch` ([`trainkit::training_step_bytes`]
    /// of each tower's convolutions).
    pub fn training_step_bytes(&self, batch: usize) -> f64 {
        let per_image: f64 =
            self.towers().map(|size| trainkit::strided_conv_activations(size, &self.channels)).sum();
        trainkit::training_step_bytes(self.parameter_count(), batch as f64 * per_image)
    }

    /// Multiply-adds × 2 of one input (the image and, with a patch tower, its patch).
    pub fn flops_per_image(&self) -> f64 {
        let mut flops = 0.0;
        for size in self.towers() {
            let mut side = size;
            let mut cin = 3;
            for &c in &self.channels {
                side /= 2;
                flops += 2.0 * (cin * 16 * c * side * side) as f64;
                cin = c;
            }
        }
        flops + 2.0 * (self.flat() * self.hidden + self.hidden * self.outputs) as f64
    }
}

/// BPNet: image (and, with a patch tower, a region's patch) → blendshape weights in (0, 1), each
/// weight independent (a sigmoid, not a softmax).
#[derive(Module, Debug)]
pub struct BpNet {
    /// Mean training image `[3, S, S]`, subtracted from every input (not trained).
    input_mean: Param<Tensor<3>>,
    convs: Vec<Conv2d>,
    hidden: Linear,
    head: Linear,
    leaky_slope: f64,
    /// The patch tower ([`BpNetConfig::patch_size`]): its convolutions and the mean training
    /// patch it subtracts, as the whole image's.
    patch_convs: Option<Vec<Conv2d>>,
    patch_mean: Option<Param<Tensor<3>>>,
}

impl BpNet {
    /// A freshly initialised network (PyTorch default bounds, from `seed`; the patch tower is
    /// drawn last).
    pub fn new(config: &BpNetConfig, seed: u64, device: &Device) -> Result<Self, TrainError> {
        config.validate()?;
        let mut init = SeededInit::he(seed);
        let convs = init.strided_convs(&config.channels, device);
        let mut hidden = LinearConfig::new(config.flat(), config.hidden).init(device);
        init.linear(&mut hidden, device);
        let mut head = LinearConfig::new(config.hidden, config.outputs).init(device);
        init.linear(&mut head, device);
        let fixed =
            |size: usize| Param::from_tensor(Tensor::zeros([3, size, size], device)).set_require_grad(false);
        let input_mean = fixed(config.image_size);
        let patch_convs = config.patch_size.map(|_| init.strided_convs(&config.channels, device));
        let patch_mean = config.patch_size.map(fixed);
        Ok(Self { input_mean, convs, hidden, head, leaky_slope: config.leaky_slope, patch_convs, patch_mean })
    }

    /// Sets the image subtracted from every input: the training set's mean, so the first layer
    /// sees what differs between expressions rather than the face every image shares (on our
    /// renders the network otherwise learned to ignore its input for thousands of steps).
    pub fn with_input_mean(mut self, mean: Tensor<3>) -> Self {
        self.input_mean = Param::from_tensor(mean).set_require_grad(false);
        self
    }

    /// Sets the patch subtracted from every input patch (the training patches' mean), as
    /// [`Self::with_input_mean`]; no effect without a patch tower.
    pub fn with_patch_mean(mut self, mean: Tensor<3>) -> Self {
        if self.patch_mean.is_some() {
            self.patch_mean = Some(Param::from_tensor(mean).set_require_grad(false));
        }
        self
    }

    /// Whether the network reads a patch beside the image ([`BpNetConfig::patch_size`]).
    pub fn has_patch_tower(&self) -> bool {
        self.patch_convs.is_some()
    }

    /// Sets the head's bias to `logit(mean weight)` per output, so training starts from the
    /// training set's average pose instead of 0.5 everywhere.
    ///
    /// Why: blendshape weights are sparse (mean ≈ 0.07 per shape on sampled poses). From 0.5 the
    /// first steps drive every sigmoid down together and the network lands on the constant
    /// "predict ~0" solution, where σ' is tiny and the input barely matters; we saw training
    /// losses identical to four digits for two learning rates from step 400 on. Starting at the
    /// prior keeps σ' about 25× larger and the early gradient about the images, not the bias.
    pub fn with_output_prior(mut self, mean_weights: &[f32]) -> Self {
        if let Some(bias) = self.head.bias.as_mut() {
            let logits: Vec<f32> = mean_weights
                .iter()
                .map(|&m| {
                    let m = m.clamp(0.01, 0.99);
                    (m / (1.0 - m)).ln()
                })
                .collect();
            let device = bias.val().device();
            *bias = Param::from_tensor(Tensor::from_data(
                burn::tensor::TensorData::new(logits, [mean_weights.len()]),
                &device,
            ));
        }
        self
    }

    /// `[B, 3, S, S]` images in [0, 1] (and, for a network with a patch tower, `[B, 3, P, P]`
    /// patches of the same frames) → `[B, outputs]` weights in (0, 1).
    ///
    /// # Panics
    /// If `patches` is given to a network without a patch tower or missing for one with it
    /// (callers holding user data check [`Self::has_patch_tower`] first, as
    /// [`crate::WeightPredictor`] does).
    pub fn forward(&self, images: Tensor<4>, patches: Option<Tensor<4>>) -> Tensor<2> {
        sigmoid(self.forward_logits(images, patches))
    }

    /// The head's pre-sigmoid values (see [`Self::forward`]).
    pub fn forward_logits(&self, images: Tensor<4>, patches: Option<Tensor<4>>) -> Tensor<2> {
        // The convolutions run on NHWC maps ([`trainkit::layers`]): one layout change in, one
        // out, flattened in NCHW order as the dense layer's weights always were.
        let tower = |x: Tensor<4>, mean: &Param<Tensor<3>>, convs: &[Conv2d]| {
            let mut x = (x - mean.val().unsqueeze::<4>()).permute([0, 2, 3, 1]);
            for conv in convs {
                x = down_conv(x, conv, self.leaky_slope as f32);
            }
            let [b, ..] = x.dims();
            x.permute([0, 3, 1, 2]).reshape([b as i64, -1])
        };
        let flat = tower(images, &self.input_mean, &self.convs);
        let flat = match self.patch_input(patches) {
            Some((patches, mean, convs)) => Tensor::cat(vec![flat, tower(patches, mean, convs)], 1),
            None => flat,
        };
        let h = leaky_relu(dense(flat, &self.hidden), self.leaky_slope);
        dense(h, &self.head)
    }

    fn patch_input(&self, patches: Option<Tensor<4>>) -> Option<(Tensor<4>, &Param<Tensor<3>>, &[Conv2d])> {
        match (patches, &self.patch_convs, &self.patch_mean) {
            (Some(p), Some(convs), Some(mean)) => Some((p, mean, convs)),
            (None, None, _) => None,
            (p, _, _) => panic!(
                "BPNet {} a patch tower but was given {} patches",
                if self.has_patch_tower() { "has" } else { "has no" },
                if p.is_some() { "" } else { "no" }
            ),
        }
    }

    /// [`BpNet::forward_logits`] through burn's own `Conv2d` / `Linear`: the reference the fast
    /// layers are tested and benchmarked against.
    pub fn forward_logits_with_burn_layers(
        &self,
        images: Tensor<4>,
        patches: Option<Tensor<4>>,
    ) -> Tensor<2> {
        let tower = |mut x: Tensor<4>, mean: &Param<Tensor<3>>, convs: &[Conv2d]| {
            x = x - mean.val().unsqueeze::<4>();
            for conv in convs {
                x = leaky_relu(conv.forward(x), self.leaky_slope);
            }
            let [b, ..] = x.dims();
            x.reshape([b as i64, -1])
        };
        let flat = tower(images, &self.input_mean, &self.convs);
        let flat = match self.patch_input(patches) {
            Some((patches, mean, convs)) => Tensor::cat(vec![flat, tower(patches, mean, convs)], 1),
            None => flat,
        };
        let h = leaky_relu(self.hidden.forward(flat), self.leaky_slope);
        self.head.forward(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// Largest |a − b| over the elements, relative to the largest |b|.
    fn relative_gap<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
        let scale = b.clone().abs().max().into_scalar::<f32>().max(1e-12);
        (a - b).abs().max().into_scalar::<f32>() / scale
    }

    #[test]
    fn the_fast_layers_compute_burns_network_values_and_gradients() {
        // Odd widths and a non-square batch, so no layout slip can hide; with and without a
        // patch tower of another side.
        for patch_size in [None, Some(8)] {
            let config = BpNetConfig {
                image_size: 16,
                channels: vec![5, 7, 3],
                hidden: 11,
                outputs: 4,
                leaky_slope: 0.05,
                patch_size,
            };
            let device = trainkit::training_device();
            let net = BpNet::new(&config, 3, &device)
                .unwrap()
                .with_input_mean(Tensor::random([3, 16, 16], Distribution::Uniform(0.2, 0.6), &device))
                .with_patch_mean(Tensor::random([3, 8, 8], Distribution::Uniform(0.2, 0.6), &device))
                .with_output_prior(&[0.1, 0.3, 0.5, 0.02]);
            // `num_params` also counts the fixed mean image and patch.
            let means = 3 * 16 * 16 + patch_size.map_or(0, |p| 3 * p * p);
            assert_eq!(net.num_params(), config.parameter_count() + means);
            assert_eq!(net.has_patch_tower(), patch_size.is_some());
            let images = Tensor::<4>::random([3, 3, 16, 16], Distribution::Uniform(0.0, 1.0), &device);
            let patches = patch_size
                .map(|p| Tensor::<4>::random([3, 3, p, p], Distribution::Uniform(0.0, 1.0), &device));
            let fast = net.forward_logits(images.clone(), patches.clone());
            let reference = net.forward_logits_with_burn_layers(images.clone(), patches.clone());
            assert!(relative_gap(fast, reference) < 1e-5);
            // A loss that weighs every output differently, so each output's gradient counts.
            let weights = Tensor::<2>::random([3, 4], Distribution::Uniform(-1.0, 1.0), &device);
            let (x_fast, x_reference) = (images.clone().require_grad(), images.require_grad());
            let (p_fast, p_reference) =
                (patches.clone().map(Tensor::require_grad), patches.map(Tensor::require_grad));
            let grads_fast =
                (net.forward_logits(x_fast.clone(), p_fast.clone()) * weights.clone()).sum().backward();
            let grads_reference =
                (net.forward_logits_with_burn_layers(x_reference.clone(), p_reference.clone()) * weights)
                    .sum()
                    .backward();
            let gap = |a: Option<Tensor<4>>, b: Option<Tensor<4>>| relative_gap(a.unwrap(), b.unwrap());
            assert!(
                gap(x_fast.grad(&grads_fast), x_reference.grad(&grads_reference)) < 1e-4,
                "input gradient"
            );
            if let (Some(a), Some(b)) = (p_fast, p_reference) {
                assert!(gap(a.grad(&grads_fast), b.grad(&grads_reference)) < 1e-4, "patch gradient");
            }
            let mut checked = 0;
            for conv in net.convs.iter().chain(net.patch_convs.iter().flatten()) {
                assert!(gap(conv.weight.grad(&grads_fast), conv.weight.grad(&grads_reference)) < 1e-4);
                let bias = conv.bias.as_ref().unwrap();
                assert!(
                    relative_gap(bias.grad(&grads_fast).unwrap(), bias.grad(&grads_reference).unwrap())
                        < 1e-4
                );
                checked += 2;
            }
            for linear in [&net.hidden, &net.head] {
                let (a, b) =
                    (linear.weight.grad(&grads_fast).unwrap(), linear.weight.grad(&grads_reference).unwrap());
                assert!(relative_gap(a, b) < 1e-4);
                let bias = linear.bias.as_ref().unwrap();
                assert!(
                    relative_gap(bias.grad(&grads_fast).unwrap(), bias.grad(&grads_reference).unwrap())
                        < 1e-4
                );
                checked += 2;
            }
            let towers = 1 + patch_size.is_some() as usize;
            assert_eq!(checked, 6 * towers + 4, "every trained parameter's gradient compared");
        }
    }

    #[test]
    fn a_config_from_before_patch_towers_reads_as_whole_image_only() {
        let old = r#"{"image_size":64,"channels":[16,32],"hidden":8,"outputs":3,"leaky_slope":0.05}"#;
        let config: BpNetConfig = serde_json::from_str(old).unwrap();
        assert_eq!(config.patch_size, None);
        assert_eq!(serde_json::to_string(&config).unwrap(), old, "written back as it was");
        let bad = BpNetConfig { patch_size: Some(18), ..config };
        assert!(bad.validate().is_err(), "a patch side that is not a multiple of 4");
    }
}
