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

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReenactTrainConfig {
    /// The network.
    pub network: ReenactNetConfig,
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
        Self { network: ReenactNetConfig::default(), batch: 16, learning_rate: 3e-4, seed: 0 }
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
    let ls = (net.decode(zs, Identity::Source) - source).abs().mean();
    let lt = (net.decode(zt, Identity::Target) - target).abs().mean();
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
        let [loss, ls, lt] = reconstruction_loss(&model, source, target);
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
