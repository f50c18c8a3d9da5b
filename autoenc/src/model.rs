//! The network: encoder `E`, decoders `D_s` and `D_t`.

use crate::align::Alignment;
use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use trainkit::layers::{dense, down_conv, up_conv};
use trainkit::{SeededInit, TrainError};

/// Shape of a ReenactNet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReenactNetConfig {
    /// Image side in pixels; a multiple of `2^channels.len()`.
    pub image_size: usize,
    /// Output channels of the encoder's stride-2 4×4 convolutions (the decoders mirror them).
    pub channels: Vec<usize>,
    /// Bottleneck width.
    pub latent: usize,
    /// Negative slope of the LeakyReLUs.
    pub leaky_slope: f64,
    /// Resampling of the source images into the target's layout before `E` (and of `D_s`'s
    /// output back), from [`crate::align::register`]; `None` (the paper's, and every checkpoint
    /// from before it existed) uses the renders as they are.
    #[serde(default)]
    pub source_alignment: Option<Alignment>,
    /// Side of the region patches the patch branch draws: a second decoder per identity that
    /// decodes the same shared code into that identity's patch (each rig's own box of one
    /// region, at this side), so the patch keeps the whole face's shared code. A multiple of
    /// `2^channels.len()`; `None` (the default, and every checkpoint from before it existed)
    /// has no patch branch.
    #[serde(default)]
    pub patch_size: Option<usize>,
}

impl Default for ReenactNetConfig {
    /// The CPU default: 64², 3→32→64→128→256, latent 512 (8.37 M parameters).
    fn default() -> Self {
        Self {
            image_size: 64,
            channels: vec![32, 64, 128, 256],
            latent: 512,
            leaky_slope: 0.05,
            source_alignment: None,
            patch_size: None,
        }
    }
}

impl ReenactNetConfig {
    /// The default widths at another image size.
    pub fn with_size(image_size: usize) -> Self {
        Self { image_size, ..Self::default() }
    }

    /// Errors unless the shape is buildable.
    pub fn validate(&self) -> Result<(), TrainError> {
        let levels = self.channels.len();
        if levels == 0 || self.channels.contains(&0) || self.latent == 0 {
            return Err(TrainError::Config(
                "ReenactNet needs at least one non-empty layer and a latent".into(),
            ));
        }
        let step = 1usize << levels;
        for (what, size) in [("image", Some(self.image_size)), ("patch", self.patch_size)] {
            let Some(size) = size else { continue };
            if size < step || size % step != 0 {
                return Err(TrainError::Config(format!(
                    "{what} size {size} is not a multiple of {step} (2^{levels} for {levels} stride-2 layers)"
                )));
            }
        }
        // Sizes may come from a checkpoint: bound them before anything is allocated.
        let (mut convs, mut largest, mut cin, mut side) = (0.0f64, 0.0f64, 3.0f64, self.image_size as f64);
        for &c in &self.channels {
            let c = c as f64;
            side /= 2.0;
            convs += cin * c * 16.0 + c;
            largest = largest.max(c * side * side);
            cin = c;
        }
        let latent = self.latent as f64;
        // The encoder's convolutions and both decoders' mirrors, and the three dense layers.
        let mut parameters = 3.0 * convs + 3.0 * cin * side * side * latent;
        largest = largest.max(latent).max(3.0 * (self.image_size as f64).powi(2));
        let mut side_checked = self.image_size;
        if let Some(patch) = self.patch_size {
            // Two more decoders, at the patch's side.
            let patch_side = (patch >> levels) as f64;
            parameters += 2.0 * convs + 2.0 * cin * patch_side * patch_side * latent;
            let first = self.channels[0] as f64;
            largest = largest.max(3.0 * (patch as f64).powi(2)).max(first * (patch as f64 / 2.0).powi(2));
            side_checked = side_checked.max(patch);
        }
        trainkit::check_network_size("ReenactNet", side_checked, parameters, largest)
    }

    /// Side of the innermost feature map.
    pub fn bottleneck_side(&self) -> usize {
        self.image_size >> self.channels.len()
    }

    /// Parameters of the whole network (encoder, both decoders, and the patch branch's two).
    pub fn parameter_count(&self) -> usize {
        let mut convs = 0;
        let mut cin = 3;
        for &c in &self.channels {
            convs += cin * c * 16 + c;
            cin = c;
        }
        let deep = cin;
        let flat = deep * self.bottleneck_side().pow(2);
        let encoder = convs + flat * self.latent + self.latent;
        let decoder = |flat: usize| {
            let mut count = self.latent * flat + flat;
            let mut outs: Vec<usize> = self.channels.iter().rev().skip(1).copied().collect();
            outs.push(3);
            let mut cin = deep;
            for c in outs {
                count += cin * c * 16 + c;
                cin = c;
            }
            count
        };
        let patch = self.patch_size.map_or(0, |p| 2 * decoder(deep * (p >> self.channels.len()).pow(2)));
        encoder + 2 * decoder(flat) + patch
    }

    /// About the peak bytes of one training step at `batch` images per identity
    /// ([`trainkit::training_step_bytes`]): per image the encoder's activations and a decoder's,
    /// counted as the encoder's; the patch branch as a second image of its side.
    pub fn training_step_bytes(&self, batch: usize) -> f64 {
        let per_image = |size: usize| 2.0 * trainkit::strided_conv_activations(size, &self.channels);
        let images = per_image(self.image_size) + self.patch_size.map_or(0.0, per_image);
        trainkit::training_step_bytes(self.parameter_count(), 2.0 * batch as f64 * images)
    }

    /// Multiply-adds × 2 of one image through the encoder and one decoder (inference).
    pub fn flops_per_image(&self) -> f64 {
        let mut flops = 0.0;
        let mut side = self.image_size;
        let mut cin = 3;
        for &c in &self.channels {
            side /= 2;
            flops += 2.0 * (cin * 16 * c * side * side) as f64;
            cin = c;
        }
        let flat = cin * side * side;
        flops += 2.0 * 2.0 * (flat * self.latent) as f64;
        let mut outs: Vec<usize> = self.channels.iter().rev().skip(1).copied().collect();
        outs.push(3);
        for c in outs {
            // A transposed convolution does the work of a convolution over its output.
            flops += 2.0 * (cin * 16 * c * side * side) as f64;
            side *= 2;
            cin = c;
        }
        flops
    }
}

/// The shared encoder: stride-2 4×4 convolutions with LeakyReLU, then a dense bottleneck.
#[derive(Module, Debug)]
pub struct Encoder {
    convs: Vec<Conv2d>,
    dense: Linear,
}

/// One identity's decoder: dense, reshape, stride-2 4×4 transposed convolutions, sigmoid.
#[derive(Module, Debug)]
pub struct Decoder {
    dense: Linear,
    deconvs: Vec<ConvTranspose2d>,
}

/// ReenactNet: `E`, `D_s`, `D_t`.
#[derive(Module, Debug)]
pub struct ReenactNet {
    /// Mean training image of each identity `[3, S, S]`, subtracted from the encoder's input
    /// (not trained; zero until [`ReenactNet::with_identity_means`]).
    source_mean: Param<Tensor<3>>,
    target_mean: Param<Tensor<3>>,
    /// `logit(mean image)` of each identity, added before the decoder's sigmoid, so a decoder
    /// starts from its identity's mean image and learns the expression's difference from it.
    source_prior: Param<Tensor<3>>,
    target_prior: Param<Tensor<3>>,
    encoder: Encoder,
    source_decoder: Decoder,
    target_decoder: Decoder,
    /// The patch branch (see [`ReenactNetConfig::patch_size`]): each identity's patch decoder
    /// and its prior, `logit(mean patch)`, as the whole-face decoders'.
    source_patch_decoder: Option<Decoder>,
    target_patch_decoder: Option<Decoder>,
    source_patch_prior: Option<Param<Tensor<3>>>,
    target_patch_prior: Option<Param<Tensor<3>>>,
    side: usize,
    /// Side of the patch decoders' innermost map (0 without a patch branch).
    patch_side: usize,
    deep_channels: usize,
    leaky_slope: f64,
    /// See [`ReenactNetConfig::source_alignment`] (rebuilt from the config, not saved).
    #[module(skip)]
    source_alignment: Option<Alignment>,
}

/// `log(m / (1 − m))` of a mean image, clamped away from 0 and 1.
fn logit(m: Tensor<3>) -> Tensor<3> {
    let m = m.clamp(1e-3, 1.0 - 1e-3);
    (m.clone() / m.neg().add_scalar(1.0)).log()
}

/// Which decoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Identity {
    /// The source rig's decoder `D_s`.
    Source = 0,
    /// The target rig's decoder `D_t`.
    Target = 1,
}

impl ReenactNet {
    /// A freshly initialised network (PyTorch default bounds, from `seed`).
    pub fn new(config: &ReenactNetConfig, seed: u64, device: &Device) -> Result<Self, TrainError> {
        config.validate()?;
        let mut init = SeededInit::new(seed);
        let convs = init.strided_convs(&config.channels, device);
        let cin = *config.channels.last().expect("validated: at least one layer");
        let side = config.bottleneck_side();
        let flat = cin * side * side;
        let mut dense = LinearConfig::new(flat, config.latent).init(device);
        init.linear(&mut dense, device);
        let encoder = Encoder { convs, dense };
        let mut decoder = |side: usize| {
            let mut dense = LinearConfig::new(config.latent, cin * side * side).init(device);
            init.linear(&mut dense, device);
            let mut outs: Vec<usize> = config.channels.iter().rev().skip(1).copied().collect();
            outs.push(3);
            let mut cin = cin;
            let deconvs = outs
                .into_iter()
                .map(|c| {
                    let mut d = ConvTranspose2dConfig::new([cin, c], [4, 4])
                        .with_stride([2, 2])
                        .with_padding([1, 1])
                        .init(device);
                    init.conv_transpose2d(&mut d, device);
                    cin = c;
                    d
                })
                .collect();
            Decoder { dense, deconvs }
        };
        let source_decoder = decoder(side);
        let target_decoder = decoder(side);
        // Drawn after the rest, so a network without the branch starts as it always did.
        let patch_side = config.patch_size.map_or(0, |p| p >> config.channels.len());
        let (source_patch_decoder, target_patch_decoder) = match config.patch_size {
            Some(_) => (Some(decoder(patch_side)), Some(decoder(patch_side))),
            None => (None, None),
        };
        let fixed =
            |size: usize| Param::from_tensor(Tensor::zeros([3, size, size], device)).set_require_grad(false);
        Ok(Self {
            source_mean: fixed(config.image_size),
            target_mean: fixed(config.image_size),
            source_prior: fixed(config.image_size),
            target_prior: fixed(config.image_size),
            encoder,
            source_decoder,
            target_decoder,
            source_patch_decoder,
            target_patch_decoder,
            source_patch_prior: config.patch_size.map(fixed),
            target_patch_prior: config.patch_size.map(fixed),
            side,
            patch_side,
            deep_channels: cin,
            leaky_slope: config.leaky_slope,
            source_alignment: config.source_alignment,
        })
    }

    /// Centres the network on each identity's mean training image: the encoder sees
    /// `I − mean_id`, and `D_id` predicts a correction to `mean_id` in logit space.
    ///
    /// Why: the renders of one rig differ from frame to frame in a few pixels of mouth and eyes,
    /// so an uncentred autoencoder sits for thousands of steps at the "mean image" solution
    /// (each decoder outputs its identity's average face whatever the latent); in our demo run
    /// the source reconstruction L1 stayed at 0.068–0.070 from step 500 to 1,250.
    pub fn with_identity_means(mut self, source_mean: Tensor<3>, target_mean: Tensor<3>) -> Self {
        let fixed = |t: Tensor<3>| Param::from_tensor(t).set_require_grad(false);
        self.source_prior = fixed(logit(source_mean.clone()));
        self.target_prior = fixed(logit(target_mean.clone()));
        self.source_mean = fixed(source_mean);
        self.target_mean = fixed(target_mean);
        self
    }

    /// Starts each patch decoder from its identity's mean training patch, as
    /// [`ReenactNet::with_identity_means`] does the whole-face decoders. No change without a
    /// patch branch.
    pub fn with_patch_means(mut self, source_mean: Tensor<3>, target_mean: Tensor<3>) -> Self {
        if self.source_patch_prior.is_some() {
            self.source_patch_prior = Some(Param::from_tensor(logit(source_mean)).set_require_grad(false));
            self.target_patch_prior = Some(Param::from_tensor(logit(target_mean)).set_require_grad(false));
        }
        self
    }

    /// Whether the network has a patch branch ([`ReenactNetConfig::patch_size`]).
    pub fn has_patch_branch(&self) -> bool {
        self.source_patch_decoder.is_some()
    }

    /// The mean image subtracted from `identity`'s inputs, `[1, 3, S, S]`.
    pub fn mean_of(&self, identity: Identity) -> Tensor<4> {
        match identity {
            Identity::Source => self.source_mean.val(),
            Identity::Target => self.target_mean.val(),
        }
        .unsqueeze::<4>()
    }

    /// `E(x)` of images of `identity`: `[B, 3, S, S]` in [0, 1] → `[B, latent]`.
    pub fn encode(&self, images: Tensor<4>, identity: Identity) -> Tensor<2> {
        self.encode_centred(self.to_network_layout(images, identity) - self.mean_of(identity))
    }

    /// Images of `identity` in the layout the network works in: the source's resampled by its
    /// alignment (when it has one), the target's as they are. The means, the priors and the
    /// raw decoder outputs ([`ReenactNet::decode_aligned`]) are in this layout.
    pub fn to_network_layout(&self, images: Tensor<4>, identity: Identity) -> Tensor<4> {
        match (identity, self.source_alignment) {
            (Identity::Source, Some(alignment)) => alignment.apply(images),
            _ => images,
        }
    }

    /// `E` of images from which their identity's mean was already subtracted.
    pub fn encode_centred(&self, centred: Tensor<4>) -> Tensor<2> {
        // The convolutions run on NHWC maps (`layers`): one layout change in, one out.
        let mut x = centred.permute([0, 2, 3, 1]);
        for conv in &self.encoder.convs {
            x = down_conv(x, conv, self.leaky_slope as f32);
        }
        let [b, ..] = x.dims();
        dense(x.permute([0, 3, 1, 2]).reshape([b as i64, -1]), &self.encoder.dense)
    }

    /// `D(z)` of one identity: `[B, latent]` → `[B, 3, S, S]` in (0, 1), in that identity's own
    /// image layout (the source's alignment undone).
    pub fn decode(&self, latent: Tensor<2>, identity: Identity) -> Tensor<4> {
        let decoded = self.decode_aligned(latent, identity);
        match (identity, self.source_alignment) {
            (Identity::Source, Some(alignment)) => alignment.inverse().apply(decoded),
            _ => decoded,
        }
    }

    /// `D(z)` in the network's layout (see [`ReenactNet::to_network_layout`]): what the
    /// reconstruction loss compares.
    pub fn decode_aligned(&self, latent: Tensor<2>, identity: Identity) -> Tensor<4> {
        let (decoder, prior) = match identity {
            Identity::Source => (&self.source_decoder, &self.source_prior),
            Identity::Target => (&self.target_decoder, &self.target_prior),
        };
        self.run_decoder(decoder, prior, self.side, latent)
    }

    /// The patch branch's `D^p(z)` of one identity: `[B, latent]` → `[B, 3, P, P]` in (0, 1),
    /// that identity's region patch (its own box; no alignment). `None` without a patch branch.
    pub fn decode_patch(&self, latent: Tensor<2>, identity: Identity) -> Option<Tensor<4>> {
        let (decoder, prior) = match identity {
            Identity::Source => (self.source_patch_decoder.as_ref()?, self.source_patch_prior.as_ref()?),
            Identity::Target => (self.target_patch_decoder.as_ref()?, self.target_patch_prior.as_ref()?),
        };
        Some(self.run_decoder(decoder, prior, self.patch_side, latent))
    }

    /// Dense, reshape to `[B, C, side, side]`, the transposed convolutions, `+ prior`, sigmoid.
    fn run_decoder(
        &self,
        decoder: &Decoder,
        prior: &Param<Tensor<3>>,
        side: usize,
        latent: Tensor<2>,
    ) -> Tensor<4> {
        let [b, _] = latent.dims();
        let mut x =
            dense(latent, &decoder.dense).reshape([b, self.deep_channels, side, side]).permute([0, 2, 3, 1]);
        let last = decoder.deconvs.len() - 1;
        for (i, deconv) in decoder.deconvs.iter().enumerate() {
            // Slope 1: the last layer has no activation before the sigmoid.
            let slope = if i < last { self.leaky_slope as f32 } else { 1.0 };
            x = up_conv(x, deconv, slope);
        }
        sigmoid(x.permute([0, 3, 1, 2]) + prior.val().unsqueeze::<4>())
    }

    /// Reenactment `Ī_t = D_t(E(I_s))`.
    pub fn reenact(&self, source_images: Tensor<4>) -> Tensor<4> {
        self.decode(self.encode(source_images, Identity::Source), Identity::Target)
    }

    /// Reconstruction `D_id(E(x))`.
    pub fn reconstruct(&self, images: Tensor<4>, identity: Identity) -> Tensor<4> {
        self.decode(self.encode(images, identity), identity)
    }

    /// Translation of images of one identity into the other: `D_to(E(x))`.
    pub fn translate(&self, images: Tensor<4>, to: Identity) -> Tensor<4> {
        let from = match to {
            Identity::Source => Identity::Target,
            Identity::Target => Identity::Source,
        };
        self.decode(self.encode(images, from), to)
    }
}
