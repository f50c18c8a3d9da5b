//! Training ReenactNet on two image sets with `L_recon = |I_s − D_s(E(I_s))|₁ + |I_t − D_t(E(I_t))|₁`.

use crate::model::{Identity, ReenactNet, ReenactNetConfig};
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::path::Path;
use trainkit::{
    batch_tensor, check_finite, module_from_bytes, module_to_bytes, tensor_to_rgb, BatchOrder, Checkpoint,
    ImageSet, LoopOptions, TrainError, TrainSummary, Trainable,
};

/// The reconstruction loss of each identity.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum ReconLoss {
    /// The paper's: the mean of `|I − D(E(I))|` over every pixel.
    #[default]
    L1,
    /// L1 plus `weight ×` the structural dissimilarity `(1 − SSIM) / 2` (Wang 2004 window, see
    /// [`trainkit::ssim`]), as DeepFaceLab trains its face autoencoders. A face's expression
    /// lives in a few percent of the pixels, and on an untextured rig mostly in low-contrast
    /// shading: under the plain mean a decoder that draws the mean face there loses little.
    /// SSIM normalises each window by its own contrast, so that shading structure counts.
    L1Dssim {
        /// Weight of the DSSIM term.
        weight: f32,
    },
}

impl ReconLoss {
    /// The name `FromStr` reads: `l1`, `l1+dssim:WEIGHT`.
    pub fn name(&self) -> String {
        match self {
            Self::L1 => "l1".into(),
            Self::L1Dssim { weight } => format!("l1+dssim:{weight}"),
        }
    }

    /// The loss of `decoded` against `images` (`[B, 3, S, S]`).
    pub fn apply(&self, decoded: Tensor<4>, images: Tensor<4>) -> Tensor<1> {
        let l1 = (decoded.clone() - images.clone()).abs().mean();
        match *self {
            Self::L1 => l1,
            Self::L1Dssim { weight } => l1 + trainkit::ssim::dssim(decoded, images, 1.0) * weight as f64,
        }
    }
}

impl std::str::FromStr for ReconLoss {
    type Err = String;
    /// `l1`, `l1+dssim` (weight 1) or `l1+dssim:WEIGHT` (finite, ≥ 0).
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "l1" => Ok(Self::L1),
            "l1+dssim" => Ok(Self::L1Dssim { weight: 1.0 }),
            other => match other.strip_prefix("l1+dssim:").map(str::parse::<f32>) {
                Some(Ok(w)) if w.is_finite() && w >= 0.0 => Ok(Self::L1Dssim { weight: w }),
                _ => Err(format!("`{s}` is not a reconstruction loss (l1, l1+dssim or l1+dssim:WEIGHT ≥ 0)")),
            },
        }
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReenactTrainConfig {
    /// The network.
    pub network: ReenactNetConfig,
    /// The reconstruction loss (checkpoints from before it existed trained with `L1`).
    #[serde(default)]
    pub recon: ReconLoss,
    /// Images per identity per step (a step sees `batch` source and `batch` target images).
    pub batch: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Seed of the initial weights and the batch order.
    pub seed: u64,
}

impl Default for ReenactTrainConfig {
    /// The paper's: Adam 3e-4, batch 16.
    fn default() -> Self {
        Self {
            network: ReenactNetConfig::default(),
            recon: ReconLoss::L1,
            batch: 16,
            learning_rate: 3e-4,
            seed: 0,
        }
    }
}

impl ReenactTrainConfig {
    /// Steps in `epochs` passes over the larger of the two sets.
    pub fn steps_for_epochs(&self, epochs: u64, source_len: usize, target_len: usize) -> u64 {
        epochs * source_len.max(target_len).div_ceil(self.batch.max(1)) as u64
    }
}

/// The L1 reconstruction loss of one step on both identities, and its two terms.
pub fn reconstruction_loss(net: &ReenactNet, source: Tensor<4>, target: Tensor<4>) -> [Tensor<1>; 3] {
    reconstruction_loss_with(net, source, target, ReconLoss::L1)
}

/// [`reconstruction_loss`] with `loss` on each identity.
pub fn reconstruction_loss_with(
    net: &ReenactNet,
    source: Tensor<4>,
    target: Tensor<4>,
    loss: ReconLoss,
) -> [Tensor<1>; 3] {
    let b = source.dims()[0];
    // One encoder pass over both batches: the encoder is shared, and a batch of 2B runs faster
    // than two of B.
    let centred = Tensor::cat(
        vec![source.clone() - net.mean_of(Identity::Source), target.clone() - net.mean_of(Identity::Target)],
        0,
    );
    let latent = net.encode_centred(centred);
    let zs = latent.clone().narrow(0, 0, b);
    let zt = latent.narrow(0, b, b);
    let ls = loss.apply(net.decode(zs, Identity::Source), source);
    let lt = loss.apply(net.decode(zt, Identity::Target), target);
    [ls.clone() + lt.clone(), ls, lt]
}

/// A ReenactNet with its optimizer and data, for [`trainkit::train`].
pub struct ReenactTrainer<'a> {
    config: ReenactTrainConfig,
    model: Option<ReenactNet>,
    optimizer: ModuleOptimizer,
    source: &'a dyn ImageSet,
    target: &'a dyn ImageSet,
    source_order: BatchOrder,
    target_order: BatchOrder,
    device: Device,
}

impl<'a> ReenactTrainer<'a> {
    /// A fresh network on `device` (an autodiff device) for `source` and `target` images.
    pub fn new(
        config: ReenactTrainConfig,
        source: &'a dyn ImageSet,
        target: &'a dyn ImageSet,
        device: &Device,
    ) -> Result<Self, TrainError> {
        for (name, set) in [("source", source), ("target", target)] {
            if set.is_empty() {
                return Err(TrainError::Data(format!("the {name} image set is empty")));
            }
            if set.size() != config.network.image_size {
                return Err(TrainError::Data(format!(
                    "the {name} images are {}², the network takes {}²",
                    set.size(),
                    config.network.image_size
                )));
            }
        }
        if config.batch == 0 || config.learning_rate.is_nan() || config.learning_rate <= 0.0 {
            return Err(TrainError::Config("batch and learning rate must be positive".into()));
        }
        if matches!(config.recon, ReconLoss::L1Dssim { .. })
            && config.network.image_size < trainkit::ssim::WINDOW
        {
            return Err(TrainError::Config(format!(
                "the DSSIM term needs images of at least {0}×{0} (its window), these are {1}²",
                trainkit::ssim::WINDOW,
                config.network.image_size
            )));
        }
        let model = ReenactNet::new(&config.network, config.seed, device)?.with_identity_means(
            trainkit::mean_image(source, device)?,
            trainkit::mean_image(target, device)?,
        );
        let source_order = BatchOrder { len: source.len(), batch: config.batch, seed: config.seed ^ 0x5 };
        let target_order = BatchOrder { len: target.len(), batch: config.batch, seed: config.seed ^ 0x7 };
        Ok(Self {
            config,
            model: Some(model),
            optimizer: trainkit::fused_adam(),
            source,
            target,
            source_order,
            target_order,
            device: device.clone(),
        })
    }

    /// The network being trained.
    pub fn model(&self) -> &ReenactNet {
        self.model.as_ref().expect("model present between steps")
    }

    /// Trains with `options` (see [`trainkit::train`]).
    pub fn run(&mut self, options: &LoopOptions) -> Result<TrainSummary, TrainError> {
        trainkit::train(self, options)
    }
}

impl Trainable for ReenactTrainer<'_> {
    fn kind(&self) -> &'static str {
        "reenactnet"
    }

    fn config(&self) -> serde_json::Value {
        serde_json::json!({
            "train": self.config,
            "source_images": self.source.len(),
            "target_images": self.target.len(),
        })
    }

    fn loss_names(&self) -> Vec<String> {
        vec!["recon".into(), "recon_source".into(), "recon_target".into()]
    }

    fn images_per_step(&self) -> usize {
        2 * self.config.batch
    }

    fn train_step(&mut self, step: u64) -> Result<Vec<f64>, TrainError> {
        let source = batch_tensor(self.source, &self.source_order.batch(step), &self.device)?;
        let target = batch_tensor(self.target, &self.target_order.batch(step), &self.device)?;
        let model = self.model.take().expect("model present between steps");
        let [loss, ls, lt] = reconstruction_loss_with(&model, source, target, self.config.recon);
        let grads = loss.backward();
        let values = [loss, ls, lt].map(|t| t.into_scalar::<f32>() as f64).to_vec();
        if let Err(e) = check_finite(step, &self.loss_names(), &values) {
            self.model = Some(model);
            return Err(e);
        }
        let grads = GradientsParams::from_grads(grads, &model);
        self.model = Some(self.optimizer.step(self.config.learning_rate, model, grads));
        Ok(values)
    }

    fn save_state(&self) -> Result<(Vec<u8>, Vec<u8>), TrainError> {
        Ok((module_to_bytes(self.model())?, trainkit::optimizer_to_bytes(&self.optimizer)?))
    }

    fn load_state(&mut self, model: &[u8], optimizer: &[u8], path: &Path) -> Result<(), TrainError> {
        let current = self.model.take().expect("model present between steps");
        self.model = Some(module_from_bytes(current, model, path)?);
        self.optimizer = trainkit::adam_from_bytes(optimizer, path)?;
        Ok(())
    }

    fn write_samples(&mut self, _step: u64, path: &Path) -> Result<(), TrainError> {
        let n = 4.min(self.source.len()).min(self.target.len());
        let indices: Vec<usize> = (0..n).collect();
        let net = self.model().valid();
        let device = trainkit::cpu_device();
        let source = batch_tensor(self.source, &indices, &device)?;
        let target = batch_tensor(self.target, &indices, &device)?;
        let zs = net.encode(source.clone(), Identity::Source);
        let zt = net.encode(target.clone(), Identity::Target);
        let columns = [
            tensor_to_rgb(source),
            tensor_to_rgb(net.decode(zs.clone(), Identity::Source)),
            tensor_to_rgb(net.decode(zs, Identity::Target)),
            tensor_to_rgb(target),
            tensor_to_rgb(net.decode(zt.clone(), Identity::Target)),
            tensor_to_rgb(net.decode(zt, Identity::Source)),
        ];
        // One row per sample: source | D_s(E(source)) | D_t(E(source)) | target | D_t | D_s.
        let rows: Vec<Vec<Vec<u8>>> =
            (0..n).map(|i| columns.iter().map(|c| c[i].clone()).collect()).collect();
        trainkit::write_grid(&rows, self.config.network.image_size, path)
    }
}

/// A trained ReenactNet loaded for inference.
#[derive(Debug)]
pub struct Reenactor {
    /// The network (no autodiff).
    pub net: ReenactNet,
    /// How it was trained.
    pub config: ReenactTrainConfig,
    device: Device,
}

impl Reenactor {
    /// Loads `checkpoint` on `device`.
    pub fn load(checkpoint: &Path, device: &Device) -> Result<Self, TrainError> {
        let (ckpt, config): (Checkpoint, ReenactTrainConfig) =
            Checkpoint::read_trained(checkpoint, "reenactnet")?;
        let net = ReenactNet::new(&config.network, config.seed, device)?;
        let net = module_from_bytes(net, &ckpt.model, checkpoint)?;
        Ok(Self { net, config, device: device.clone() })
    }

    /// The image side the network takes.
    pub fn image_size(&self) -> usize {
        self.config.network.image_size
    }

    /// Reenacts interleaved RGB byte images of the source rig into target-rig images.
    pub fn reenact_rgb(&self, images: &[Vec<u8>]) -> Result<Vec<Vec<u8>>, TrainError> {
        let set = trainkit::InMemoryImages::new(self.image_size(), images.to_vec())?;
        let indices: Vec<usize> = (0..images.len()).collect();
        let batch = batch_tensor(&set, &indices, &self.device)?;
        Ok(tensor_to_rgb(self.net.reenact(batch)))
    }

    /// Translates a `[B, 3, S, S]` batch with one decoder.
    pub fn translate(&self, images: Tensor<4>, to: Identity) -> Tensor<4> {
        self.net.translate(images, to)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn recon_losses_parse_and_round_trip() {
        assert_eq!("l1".parse::<ReconLoss>().unwrap(), ReconLoss::L1);
        assert_eq!("l1+dssim".parse::<ReconLoss>().unwrap(), ReconLoss::L1Dssim { weight: 1.0 });
        assert_eq!("l1+dssim:2.5".parse::<ReconLoss>().unwrap(), ReconLoss::L1Dssim { weight: 2.5 });
        for bad in ["l2", "l1+dssim:", "l1+dssim:-1", "l1+dssim:inf", "dssim"] {
            assert!(bad.parse::<ReconLoss>().is_err(), "{bad}");
        }
        for loss in [ReconLoss::L1, ReconLoss::L1Dssim { weight: 3.0 }] {
            assert_eq!(loss.name().parse::<ReconLoss>().unwrap(), loss);
        }
        // Configurations written before the field existed read as the paper's L1.
        let mut json = serde_json::to_value(ReenactTrainConfig::default()).unwrap();
        json.as_object_mut().unwrap().remove("recon");
        assert_eq!(serde_json::from_value::<ReenactTrainConfig>(json).unwrap().recon, ReconLoss::L1);
    }

    #[test]
    fn losses_are_l1_plus_the_weighted_dssim() {
        let device = trainkit::cpu_device();
        let config = ReenactNetConfig { image_size: 16, channels: vec![4, 8], latent: 8, leaky_slope: 0.05 };
        let net = ReenactNet::new(&config, 3, &device).unwrap();
        let image = |seed: u64| {
            let values: Vec<f32> =
                (0..2 * 3 * 256).map(|i| ((i as u64 * 37 + seed * 11) % 97) as f32 / 97.0).collect();
            Tensor::<4>::from_data(TensorData::new(values, [2, 3, 16, 16]), &device)
        };
        let (source, target) = (image(1), image(2));
        let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
        let plain = reconstruction_loss(&net, source.clone(), target.clone());
        let zero = reconstruction_loss_with(
            &net,
            source.clone(),
            target.clone(),
            ReconLoss::L1Dssim { weight: 0.0 },
        );
        for (a, b) in plain.iter().zip(&zero) {
            assert!((scalar(a) - scalar(b)).abs() < 1e-6);
        }
        let [total, ls, lt] = reconstruction_loss_with(
            &net,
            source.clone(),
            target.clone(),
            ReconLoss::L1Dssim { weight: 2.0 },
        );
        let decoded = net.decode(net.encode(source.clone(), Identity::Source), Identity::Source);
        let dssim = scalar(&trainkit::ssim::dssim(decoded, source, 1.0));
        assert!(dssim > 0.01, "{dssim}");
        assert!((scalar(&ls) - (scalar(&plain[1]) + 2.0 * dssim)).abs() < 1e-5);
        assert!(scalar(&lt) > scalar(&plain[2]));
        assert!((scalar(&total) - scalar(&ls) - scalar(&lt)).abs() < 1e-5);
    }
}
