//! The network: encoder `E`, decoders `D_s` and `D_t`.

use crate::align::Alignment;
use crate::layers::{dense, down_conv, up_conv};
use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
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
        if self.image_size < step || self.image_size % step != 0 {
            return Err(TrainError::Config(format!(
                "image size {} is not a multiple of {step} (2^{levels} for {levels} stride-2 layers)",
                self.image_size
            )));
        }
        // Sizes may come from a checkpoint: bound them before anything is allocated.
        let (mut parameters, mut largest, mut cin, mut side) =
            (0.0f64, 0.0f64, 3.0f64, self.image_size as f64);
        for &c in &self.channels {
            let c = c as f64;
            side /= 2.0;
            parameters += 3.0 * (cin * c * 16.0 + c); // the encoder's and both decoders' mirrors
            largest = largest.max(c * side * side);
            cin = c;
        }
        let flat = cin * side * side;
        parameters += 3.0 * flat * self.latent as f64;
        largest = largest.max(self.latent as f64).max(3.0 * (self.image_size as f64).powi(2));
        trainkit::check_network_size("ReenactNet", self.image_size, parameters, largest)
    }

    /// Side of the innermost feature map.
    pub fn bottleneck_side(&self) -> usize {
        self.image_size >> self.channels.len()
    }

    /// Parameters of the whole network (encoder + both decoders).
    pub fn parameter_count(&self) -> usize {
        let mut convs = 0;
        let mut cin = 3;
        for &c in &self.channels {
            convs += cin * c * 16 + c;
            cin = c;
        }
        let flat = cin * self.bottleneck_side().pow(2);
        let encoder = convs + flat * self.latent + self.latent;
        let mut decoder = self.latent * flat + flat;
        let mut outs: Vec<usize> = self.channels.iter().rev().skip(1).copied().collect();
        outs.push(3);
        let mut cin = *self.channels.last().unwrap();
        for c in outs {
            decoder += cin * c * 16 + c;
            cin = c;
        }
        encoder + 2 * decoder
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
    side: usize,
    deep_channels: usize,
    leaky_slope: f64,
    /// See [`ReenactNetConfig::source_alignment`] (rebuilt from the config, not saved).
    #[module(skip)]
    source_alignment: Option<Alignment>,
}

/// Which decoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Identity {
    /// The source rig's decoder `D_s`.
    Source,
    /// The target rig's decoder `D_t`.
    Target,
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
        let mut decoder = || {
            let mut dense = LinearConfig::new(config.latent, flat).init(device);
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
        let source_decoder = decoder();
        let target_decoder = decoder();
        let fixed = || {
            Param::from_tensor(Tensor::zeros([3, config.image_size, config.image_size], device))
                .set_require_grad(false)
        };
        Ok(Self {
            source_mean: fixed(),
            target_mean: fixed(),
            source_prior: fixed(),
            target_prior: fixed(),
            encoder,
            source_decoder,
            target_decoder,
            side,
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
        let logit = |m: Tensor<3>| {
            let m = m.clamp(1e-3, 1.0 - 1e-3);
            (m.clone() / m.neg().add_scalar(1.0)).log()
        };
        let fixed = |t: Tensor<3>| Param::from_tensor(t).set_require_grad(false);
        self.source_prior = fixed(logit(source_mean.clone()));
        self.target_prior = fixed(logit(target_mean.clone()));
        self.source_mean = fixed(source_mean);
        self.target_mean = fixed(target_mean);
        self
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
        let [b, _] = latent.dims();
        let mut x = dense(latent, &decoder.dense)
            .reshape([b, self.deep_channels, self.side, self.side])
            .permute([0, 2, 3, 1]);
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
