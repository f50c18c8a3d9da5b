//! Training ReenactNet on two image sets with `L_recon = |I_s − D_s(E(I_s))|₁ + |I_t − D_t(E(I_t))|₁`.

use crate::model::{Identity, ReenactNet, ReenactNetConfig};
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::path::Path;
use trainkit::{
    batch_tensor, check_finite, module_from_bytes, tensor_to_rgb, BatchOrder, Checkpoint, ImageSet,
    LoopOptions, TrainError, TrainSummary, Trainable,
};

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReenactTrainConfig {
    /// The network.
    pub network: ReenactNetConfig,
    /// Register the source images onto the target's layout ([`crate::align::register`]) and
    /// train in that layout; the alignment found replaces `network.source_alignment` (without
    /// it, an alignment given there is used as it is).
    #[serde(default)]
    pub align_source: bool,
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
            align_source: false,
            batch: 16,
            learning_rate: 3e-4,
            seed: 0,
        }
    }
}

impl ReenactTrainConfig {
    /// Steps in `epochs` passes over the larger of the two sets.
    /// `None` when that many steps would not fit a `u64`.
    pub fn steps_for_epochs(&self, epochs: u64, source_len: usize, target_len: usize) -> Option<u64> {
        epochs.checked_mul(source_len.max(target_len).div_ceil(self.batch.max(1)) as u64)
    }
}

/// The L1 reconstruction loss of one step on both identities, and its two terms.
pub fn reconstruction_loss(net: &ReenactNet, source: Tensor<4>, target: Tensor<4>) -> [Tensor<1>; 3] {
    let terms = reconstruction_terms(net, source, target, None);
    [terms.source.clone() + terms.target.clone(), terms.source, terms.target]
}

/// The paper's `|D(E(I)) − I|₁`: the mean absolute difference of `decoded` and `images`.
fn l1(decoded: Tensor<4>, images: Tensor<4>) -> Tensor<1> {
    (decoded - images).abs().mean()
}

/// Both identities' reconstruction losses and the codes they came from.
struct ReconstructionTerms {
    source: Tensor<1>,
    target: Tensor<1>,
    /// The patch branch's source and target losses, when patches were given.
    patches: Option<[Tensor<1>; 2]>,
}

/// One encoder pass over both batches (the encoder is shared, and a batch of 2B runs faster
/// than two of B), each decoder's output against its batch in the network's layout. `patches` are the same frames' region patches, which the patch branch decodes from the same
/// codes.
fn reconstruction_terms(
    net: &ReenactNet,
    source: Tensor<4>,
    target: Tensor<4>,
    patches: Option<[Tensor<4>; 2]>,
) -> ReconstructionTerms {
    let b = source.dims()[0];
    let source = net.to_network_layout(source, Identity::Source);
    let centred = Tensor::cat(
        vec![source.clone() - net.mean_of(Identity::Source), target.clone() - net.mean_of(Identity::Target)],
        0,
    );
    let latent = net.encode_centred(centred);
    let (zs, zt) = (latent.clone().narrow(0, 0, b), latent.narrow(0, b, b));
    let patches = patches.map(|[patch_s, patch_t]| {
        let decode = |z: &Tensor<2>, identity| {
            net.decode_patch(z.clone(), identity).expect("checked: the network has a patch branch")
        };
        [l1(decode(&zs, Identity::Source), patch_s), l1(decode(&zt, Identity::Target), patch_t)]
    });
    ReconstructionTerms {
        patches,
        source: l1(net.decode_aligned(zs, Identity::Source), source),
        target: l1(net.decode_aligned(zt, Identity::Target), target),
    }
}

/// The optimised total of one training step and its terms: `[total, recon_source,
/// recon_target]` (as [`reconstruction_loss`]). With `patches` (the same frames' source and target region patches; the network must have a
/// patch branch) the patch branch's two losses join the total and follow as the last two terms.
pub fn training_losses(
    net: &ReenactNet,
    source: Tensor<4>,
    target: Tensor<4>,
    patches: Option<[Tensor<4>; 2]>,
) -> (Tensor<1>, Vec<Tensor<1>>) {
    let terms = reconstruction_terms(net, source, target, patches);
    let (ls, lt) = (terms.source, terms.target);
    let mut total = ls.clone() + lt.clone();
    if let Some([ps, pt]) = &terms.patches {
        total = total + ps.clone() + pt.clone();
    }
    // The first value is the optimised total, as `Trainable::loss_names` promises.
    let mut values = vec![total.clone(), ls, lt];
    values.extend(terms.patches.into_iter().flatten());
    (total, values)
}

/// Whether a stored training configuration has every setting of older builds that measured no
/// gain and was removed off, or absent: the reconstruction loss L1 only, no latent matching, no
/// expression focus.
fn removed_settings_off(train: &serde_json::Value) -> bool {
    let off = |key: &str, value: serde_json::Value| train.get(key).is_none_or(|v| *v == value);
    off("recon", serde_json::json!("L1"))
        && off("latent_match", serde_json::json!(0.0))
        && off("expression_focus", serde_json::json!(0.0))
}

/// A ReenactNet with its optimizer and data, for [`trainkit::train`].
pub struct ReenactTrainer<'a> {
    config: ReenactTrainConfig,
    network: trainkit::Network<ReenactNet>,
    source: &'a dyn ImageSet,
    target: &'a dyn ImageSet,
    /// The same frames' source and target region patches, for the patch branch.
    patches: Option<[&'a dyn ImageSet; 2]>,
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
        Self::build(config, source, target, None, device)
    }

    /// [`ReenactTrainer::new`] for a network with a patch branch
    /// ([`ReenactNetConfig::patch_size`]): `patches` are the source's and the target's region
    /// patches of the same frames as `source` and `target`, image `i` of each.
    pub fn with_patches(
        config: ReenactTrainConfig,
        source: &'a dyn ImageSet,
        target: &'a dyn ImageSet,
        patches: [&'a dyn ImageSet; 2],
        device: &Device,
    ) -> Result<Self, TrainError> {
        Self::build(config, source, target, Some(patches), device)
    }

    fn build(
        config: ReenactTrainConfig,
        source: &'a dyn ImageSet,
        target: &'a dyn ImageSet,
        patches: Option<[&'a dyn ImageSet; 2]>,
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
        match (config.network.patch_size, patches) {
            (None, None) => {}
            (Some(size), Some([patch_s, patch_t])) => {
                for (name, set, whole) in [("source", patch_s, source), ("target", patch_t, target)] {
                    if set.len() != whole.len() {
                        return Err(TrainError::Data(format!(
                            "the {name} patches are {} images, its whole frames {}: they must be the same frames",
                            set.len(),
                            whole.len()
                        )));
                    }
                    if set.size() != size {
                        return Err(TrainError::Data(format!(
                            "the {name} patches are {}², the patch branch draws {size}²",
                            set.size()
                        )));
                    }
                }
            }
            (Some(size), None) => {
                return Err(TrainError::Config(format!(
                    "the network has a {size}² patch branch: train it with its patches (ReenactTrainer::with_patches)"
                )))
            }
            (None, Some(_)) => {
                return Err(TrainError::Config(
                    "patches were given to a network without a patch branch (ReenactNetConfig::patch_size)".into(),
                ))
            }
        }
        trainkit::check_batch_and_rate(config.batch, config.learning_rate)?;
        config.network.validate()?;
        trainkit::check_step_memory("ReenactNet", config.network.training_step_bytes(config.batch))?;
        let mut config = config;
        if config.align_source {
            config.network.source_alignment = Some(crate::align::register(source, target)?);
        }
        let model = ReenactNet::new(&config.network, config.seed, device)?;
        // The source mean in the network's layout: resampling is linear, so the mean of the
        // aligned images is the aligned mean.
        let source_mean = model
            .to_network_layout(trainkit::mean_image(source, device)?.unsqueeze::<4>(), Identity::Source)
            .squeeze::<3>();
        let model = model.with_identity_means(source_mean, trainkit::mean_image(target, device)?);
        let model = match patches {
            Some([patch_s, patch_t]) => model.with_patch_means(
                trainkit::mean_image(patch_s, device)?,
                trainkit::mean_image(patch_t, device)?,
            ),
            None => model,
        };
        let model = trainkit::numbered_params(model);
        let source_order = BatchOrder { len: source.len(), batch: config.batch, seed: config.seed ^ 0x5 };
        let target_order = BatchOrder { len: target.len(), batch: config.batch, seed: config.seed ^ 0x7 };
        Ok(Self {
            config,
            network: trainkit::Network::new(model),
            source,
            target,
            patches,
            source_order,
            target_order,
            device: device.clone(),
        })
    }

    /// The network being trained.
    pub fn model(&self) -> &ReenactNet {
        self.network.model()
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
        let mut config = serde_json::json!({
            "train": self.config,
            "source_images": self.source.len(),
            "target_images": self.target.len(),
            "source_rig": self.source.provenance(),
            "target_rig": self.target.provenance(),
            "source_view": self.source.view(),
            "target_view": self.target.view(),
        });
        if let Some([patch_s, patch_t]) = self.patches {
            config["source_patch_view"] = patch_s.view().into();
            config["target_patch_view"] = patch_t.view().into();
        }
        config
    }

    fn loss_names(&self) -> Vec<String> {
        // The first column is the optimised total.
        let mut names = vec!["recon".into(), "recon_source".into(), "recon_target".into()];
        if self.patches.is_some() {
            names.extend(["recon_patch_source".into(), "recon_patch_target".into()]);
        }
        names
    }

    fn images_per_step(&self) -> usize {
        2 * self.config.batch
    }

    fn upgrade_config(&self, stored: serde_json::Value) -> serde_json::Value {
        // Settings older builds recorded and that measured no gain were removed: at their
        // defaults the run is today's; with one on it is another run, kept as stored so the
        // check names the setting.
        if !stored.get("train").is_some_and(removed_settings_off) {
            return stored;
        }
        let stored = trainkit::upgrade_train_config::<ReenactTrainConfig>(stored);
        trainkit::upgrade_provenance(
            stored,
            &self.config(),
            &["source_rig", "target_rig", "source_view", "target_view"],
        )
    }

    fn train_step(&mut self, step: u64) -> Result<Vec<f64>, TrainError> {
        let (source_batch, target_batch) = (self.source_order.batch(step), self.target_order.batch(step));
        let source = batch_tensor(self.source, &source_batch, &self.device)?;
        let target = batch_tensor(self.target, &target_batch, &self.device)?;
        let patches = match self.patches {
            Some([patch_s, patch_t]) => Some([
                batch_tensor(patch_s, &source_batch, &self.device)?,
                batch_tensor(patch_t, &target_batch, &self.device)?,
            ]),
            None => None,
        };
        let (total, terms) = training_losses(self.network.model(), source, target, patches);
        let grads = total.backward();
        let values: Vec<f64> = terms.into_iter().map(|t| t.into_scalar::<f32>() as f64).collect();
        check_finite(step, &self.loss_names(), &values)?;
        self.network.step(self.config.learning_rate, grads);
        Ok(values)
    }

    fn save_state(&self) -> Result<(Vec<u8>, Vec<u8>), TrainError> {
        self.network.to_bytes()
    }

    fn load_state(&mut self, model: &[u8], optimizer: &[u8], path: &Path) -> Result<(), TrainError> {
        self.network.load(model, optimizer, path)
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
            tensor_to_rgb(net.decode(zs.clone(), Identity::Target)),
            tensor_to_rgb(target),
            tensor_to_rgb(net.decode(zt.clone(), Identity::Target)),
            tensor_to_rgb(net.decode(zt.clone(), Identity::Source)),
        ];
        // One row per sample: source | D_s(E(source)) | D_t(E(source)) | target | D_t | D_s.
        let rows: Vec<Vec<Vec<u8>>> =
            (0..n).map(|i| columns.iter().map(|c| c[i].clone()).collect()).collect();
        trainkit::write_grid(&rows, self.config.network.image_size, path)?;
        let (Some([patch_s, patch_t]), Some(size)) = (self.patches, self.config.network.patch_size) else {
            return Ok(());
        };
        // The patch branch's strip beside it, the same columns: `…-patch.png`.
        let patch = |z: &Tensor<2>, identity| {
            tensor_to_rgb(net.decode_patch(z.clone(), identity).expect("the network has a patch branch"))
        };
        let columns = [
            tensor_to_rgb(batch_tensor(patch_s, &indices, &device)?),
            patch(&zs, Identity::Source),
            patch(&zs, Identity::Target),
            tensor_to_rgb(batch_tensor(patch_t, &indices, &device)?),
            patch(&zt, Identity::Target),
            patch(&zt, Identity::Source),
        ];
        let rows: Vec<Vec<Vec<u8>>> =
            (0..n).map(|i| columns.iter().map(|c| c[i].clone()).collect()).collect();
        let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        trainkit::write_grid(&rows, size, &path.with_file_name(format!("{stem}-patch.png")))
    }
}

/// A trained ReenactNet loaded for inference.
#[derive(Debug)]
pub struct Reenactor {
    /// The network (no autodiff).
    pub net: ReenactNet,
    /// How it was trained.
    pub config: ReenactTrainConfig,
    /// Provenance of the source and target training images, when recorded.
    trained_on: [Option<String>; 2],
    /// The views they were rendered in, when recorded.
    trained_views: [Option<String>; 2],
    /// The views of the source and target patches the patch branch was trained on, if any.
    trained_patch_views: [Option<String>; 2],
    device: Device,
}

impl Reenactor {
    /// Loads `checkpoint` on `device`.
    pub fn load(checkpoint: &Path, device: &Device) -> Result<Self, TrainError> {
        let (ckpt, config): (Checkpoint, ReenactTrainConfig) =
            Checkpoint::read_trained(checkpoint, "reenactnet")?;
        config.network.validate()?;
        let parameters = config.network.parameter_count();
        trainkit::check_record_holds("ReenactNet", parameters, ckpt.model.len(), checkpoint)?;
        let net = ReenactNet::new(&config.network, config.seed, device)?;
        let net = module_from_bytes(net, &ckpt.model, checkpoint)?;
        let rig = |key: &str| ckpt.meta.config.get(key).and_then(|v| v.as_str()).map(str::to_string);
        let trained_on = [rig("source_rig"), rig("target_rig")];
        let trained_views = [rig("source_view"), rig("target_view")];
        let trained_patch_views = [rig("source_patch_view"), rig("target_patch_view")];
        Ok(Self { net, config, trained_on, trained_views, trained_patch_views, device: device.clone() })
    }

    /// The image side the network takes.
    pub fn image_size(&self) -> usize {
        self.config.network.image_size
    }

    /// The [`trainkit::ImageSet::provenance`] of `identity`'s training images, as the
    /// checkpoint recorded it (`None` for checkpoints from before it was recorded).
    pub fn trained_on(&self, identity: Identity) -> Option<&str> {
        self.trained_on[identity as usize].as_deref()
    }

    /// The [`trainkit::ImageSet::view`] of `identity`'s training images, as recorded (`None`
    /// for checkpoints from before views were recorded).
    pub fn trained_view(&self, identity: Identity) -> Option<&str> {
        self.trained_views[identity as usize].as_deref()
    }

    /// The [`trainkit::ImageSet::view`] of `identity`'s patches the patch branch was trained
    /// on (`None` without a patch branch).
    pub fn trained_patch_view(&self, identity: Identity) -> Option<&str> {
        self.trained_patch_views[identity as usize].as_deref()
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

    /// [`Reenactor::translate`] on interleaved RGB byte images (any number, 32 per batch).
    pub fn translate_rgb(&self, images: &[Vec<u8>], to: Identity) -> Result<Vec<Vec<u8>>, TrainError> {
        self.in_batches(images, |batch| tensor_to_rgb(self.net.translate(batch, to)))
    }

    /// The patch branch's translation `D^p_to(E(x))` of interleaved RGB byte whole-face images
    /// of the other identity (32 per batch) into `to`'s region patches
    /// ([`ReenactNetConfig::patch_size`]² each).
    pub fn translate_patch_rgb(&self, images: &[Vec<u8>], to: Identity) -> Result<Vec<Vec<u8>>, TrainError> {
        let from = match to {
            Identity::Source => Identity::Target,
            Identity::Target => Identity::Source,
        };
        self.patches_rgb(images, from, to)
    }

    /// The patch branch's reconstruction `D^p_id(E(x))` of interleaved RGB byte whole-face
    /// images of `identity` (32 per batch): that identity's patches drawn from its own codes.
    pub fn reconstruct_patch_rgb(
        &self,
        images: &[Vec<u8>],
        identity: Identity,
    ) -> Result<Vec<Vec<u8>>, TrainError> {
        self.patches_rgb(images, identity, identity)
    }

    /// `D^p_to(E(x))` of whole-face images of `from`.
    fn patches_rgb(
        &self,
        images: &[Vec<u8>],
        from: Identity,
        to: Identity,
    ) -> Result<Vec<Vec<u8>>, TrainError> {
        if !self.net.has_patch_branch() {
            return Err(TrainError::Config("this ReenactNet has no patch branch".into()));
        }
        self.in_batches(images, |batch| {
            let z = self.net.encode(batch, from);
            tensor_to_rgb(self.net.decode_patch(z, to).expect("checked above"))
        })
    }

    /// Reconstructions `D_id(E(x))` of interleaved RGB byte images of `identity` (32 per batch):
    /// a rig's own frames as its decoder draws them.
    pub fn reconstruct_rgb(
        &self,
        images: &[Vec<u8>],
        identity: Identity,
    ) -> Result<Vec<Vec<u8>>, TrainError> {
        self.in_batches(images, |batch| tensor_to_rgb(self.net.reconstruct(batch, identity)))
    }

    /// `E`'s latent codes of interleaved RGB byte images of `identity` (32 per batch).
    pub fn encode_rgb(&self, images: &[Vec<u8>], identity: Identity) -> Result<Vec<Vec<f32>>, TrainError> {
        self.in_batches(images, |batch| {
            let z = self.net.encode(batch, identity);
            let width = z.dims()[1];
            let values: Vec<f32> = z.into_data().iter::<f32>().collect();
            values.chunks(width).map(<[f32]>::to_vec).collect()
        })
    }

    /// `per_batch` on the images as `[B, 3, S, S]` batches of up to 32, results in order.
    fn in_batches<T>(
        &self,
        images: &[Vec<u8>],
        mut per_batch: impl FnMut(Tensor<4>) -> Vec<T>,
    ) -> Result<Vec<T>, TrainError> {
        let mut out = Vec::with_capacity(images.len());
        for chunk in images.chunks(32) {
            let set = trainkit::InMemoryImages::new(self.image_size(), chunk.to_vec())?;
            let indices: Vec<usize> = (0..chunk.len()).collect();
            out.extend(per_batch(batch_tensor(&set, &indices, &self.device)?));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn the_reconstruction_loss_is_each_decoders_mean_absolute_difference() {
        let device = trainkit::cpu_device();
        let config = ReenactNetConfig {
            image_size: 16,
            channels: vec![4, 8],
            latent: 8,
            leaky_slope: 0.05,
            source_alignment: None,
            patch_size: None,
        };
        let net = ReenactNet::new(&config, 3, &device).unwrap();
        let values = |seed: u64| -> Vec<f32> {
            (0..2 * 3 * 256).map(|i| ((i as u64 * 37 + seed * 11) % 97) as f32 / 97.0).collect()
        };
        let image = |v: &[f32]| Tensor::<4>::from_data(TensorData::new(v.to_vec(), [2, 3, 16, 16]), &device);
        let (source, target) = (values(1), values(2));
        let [total, ls, lt] = reconstruction_loss(&net, image(&source), image(&target));
        let scalar = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
        // Naive: decode each batch alone and average |decoded − image| in f64.
        let naive = |pixels: &[f32], identity| {
            let decoded = net.decode(net.encode(image(pixels), identity), identity);
            let decoded: Vec<f32> = decoded.into_data().try_to_vec().unwrap();
            decoded.iter().zip(pixels).map(|(d, p)| (*d as f64 - *p as f64).abs()).sum::<f64>()
                / pixels.len() as f64
        };
        let (ns, nt) = (naive(&source, Identity::Source), naive(&target, Identity::Target));
        let (ls, lt, total) = (scalar(ls), scalar(lt), scalar(total));
        assert!((ls - ns).abs() < 1e-5 && (lt - nt).abs() < 1e-5, "{ls} vs {ns}, {lt} vs {nt}");
        assert!((total - ls - lt).abs() < 1e-6 && ls > 0.01, "{total} {ls} {lt}");
    }
}
