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
    /// L1 plus `weight ×` the gradient difference `|∂x D − ∂x I| + |∂y D − ∂y I|` (mean over
    /// pixels; Mathieu et al. 2016's sharpening term for predicted frames). Under plain L1 a
    /// shading change across a few pixels costs its area; its edges cost as much again here, so
    /// a decoder that blurs a lip line or a crease pays for it.
    L1Gradient {
        /// Weight of the gradient term.
        weight: f32,
    },
}

impl ReconLoss {
    /// The name `FromStr` reads: `l1`, `l1+dssim:WEIGHT`.
    pub fn name(&self) -> String {
        match self {
            Self::L1 => "l1".into(),
            Self::L1Dssim { weight } => format!("l1+dssim:{weight}"),
            Self::L1Gradient { weight } => format!("l1+grad:{weight}"),
        }
    }

    /// The loss of `decoded` against `images` (`[B, 3, S, S]`).
    pub fn apply(&self, decoded: Tensor<4>, images: Tensor<4>) -> Tensor<1> {
        self.apply_focused(decoded, images, None)
    }

    /// [`ReconLoss::apply`] with the L1 term's pixels weighted by `focus` (`[1, C, S, S]`,
    /// mean 1, see [`focus_map`]); the structural terms are left unweighted.
    pub fn apply_focused(
        &self,
        decoded: Tensor<4>,
        images: Tensor<4>,
        focus: Option<&Tensor<4>>,
    ) -> Tensor<1> {
        let difference = (decoded.clone() - images.clone()).abs();
        let l1 = match focus {
            Some(focus) => (difference * focus.clone()).mean(),
            None => difference.mean(),
        };
        match *self {
            Self::L1 => l1,
            Self::L1Dssim { weight } => l1 + trainkit::ssim::dssim(decoded, images, 1.0) * weight as f64,
            Self::L1Gradient { weight } => l1 + gradient_difference(decoded, images) * weight as f64,
        }
    }
}

/// The per-pixel weights of the focused L1 term: `1 + weight · a / mean(a)` for a set's
/// [`crate::align::activity_map`] `a` (where its images differ from each other: with a fixed
/// framing, the eyes, brows and mouth), scaled to mean 1 so the loss keeps L1's scale. Uniform
/// (all 1) when the weight is 0 or the set does not vary.
///
/// Why: a face's expression lives in a few percent of the pixels, so under the plain mean a
/// decoder that draws the mean face there loses little, and drops the expression it should
/// carry across identities (DeepFaceLab weights eyes and mouth the same way, from landmarks).
pub fn focus_map(activity: &[f64], weight: f32) -> Vec<f32> {
    let n = activity.len().max(1) as f64;
    let mean = activity.iter().sum::<f64>() / n;
    if !(weight > 0.0 && mean > 0.0 && mean.is_finite()) {
        return vec![1.0; activity.len()];
    }
    let raw: Vec<f64> = activity.iter().map(|a| 1.0 + weight as f64 * a / mean).collect();
    let raw_mean = raw.iter().sum::<f64>() / n;
    raw.iter().map(|m| (m / raw_mean) as f32).collect()
}

/// `mean |∂x a − ∂x b| + mean |∂y a − ∂y b|` of `[B, C, H, W]` images, with forward
/// differences between neighbouring pixels.
pub fn gradient_difference(a: Tensor<4>, b: Tensor<4>) -> Tensor<1> {
    let d = a - b;
    let [_, _, h, w] = d.dims();
    let dx = d.clone().narrow(3, 1, w - 1) - d.clone().narrow(3, 0, w - 1);
    let dy = d.clone().narrow(2, 1, h - 1) - d.narrow(2, 0, h - 1);
    dx.abs().mean() + dy.abs().mean()
}

impl std::str::FromStr for ReconLoss {
    type Err = String;
    /// `l1`, `l1+dssim`, `l1+grad` (weight 1) or `l1+dssim:WEIGHT`, `l1+grad:WEIGHT` (finite, ≥ 0).
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "`{s}` is not a reconstruction loss (l1, l1+dssim[:WEIGHT] or l1+grad[:WEIGHT], WEIGHT ≥ 0)"
            )
        };
        if s == "l1" {
            return Ok(Self::L1);
        }
        let (term, weight) = match s.split_once(':') {
            Some((term, w)) => match w.parse::<f32>() {
                Ok(w) if w.is_finite() && w >= 0.0 => (term, w),
                _ => return Err(bad()),
            },
            None => (s, 1.0),
        };
        match term {
            "l1+dssim" => Ok(Self::L1Dssim { weight }),
            "l1+grad" => Ok(Self::L1Gradient { weight }),
            _ => Err(bad()),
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
    /// Weight of the latent moment-matching term [`latent_gap`] between the two identities'
    /// codes in each step (0, the paper's and the default, leaves it out; checkpoints from before
    /// it existed read as 0).
    #[serde(default)]
    pub latent_match: f32,
    /// Register the source images onto the target's layout ([`crate::align::register`]) and
    /// train in that layout; the alignment found replaces `network.source_alignment` (without
    /// it, an alignment given there is used as it is).
    #[serde(default)]
    pub align_source: bool,
    /// Weight `W` of the expression focus: each identity's L1 term weights its pixels by
    /// [`focus_map`] of that identity's training images (`1 + W · activity / mean activity`,
    /// mean 1), so the decoders spend their capacity where expressions show. 0 (the paper's
    /// plain mean, the default, and what checkpoints from before it existed read as) leaves
    /// every pixel at weight 1.
    #[serde(default)]
    pub expression_focus: f32,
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
            latent_match: 0.0,
            align_source: false,
            expression_focus: 0.0,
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
    let terms = reconstruction_terms(net, source, target, None, loss, None);
    [terms.source.clone() + terms.target.clone(), terms.source, terms.target]
}

/// Each identity's [`focus_map`] as a `[1, 3, S, S]` tensor in the network's layout (the
/// source's resampled by its alignment).
#[derive(Debug, Clone)]
pub struct FocusMaps {
    /// Weights of the source reconstruction's pixels.
    pub source: Tensor<4>,
    /// Weights of the target reconstruction's pixels.
    pub target: Tensor<4>,
}

impl FocusMaps {
    /// The maps of `source` and `target` for `weight`, in `net`'s layout.
    pub fn new(
        net: &ReenactNet,
        source: &dyn ImageSet,
        target: &dyn ImageSet,
        weight: f32,
        device: &Device,
    ) -> Result<Self, TrainError> {
        let map = |set: &dyn ImageSet| -> Result<Tensor<4>, TrainError> {
            let s = set.size();
            let weights = focus_map(&crate::align::activity_map(set)?, weight);
            let planes: Vec<f32> = weights.iter().cycle().take(3 * s * s).copied().collect();
            Ok(Tensor::<4>::from_data(burn::tensor::TensorData::new(planes, [1, 3, s, s]), device))
        };
        let source = net.to_network_layout(map(source)?, Identity::Source);
        // Resampling leaves the border uncovered; rescale so the mean stays 1.
        let source = source.clone() / source.mean().unsqueeze::<4>();
        Ok(Self { source, target: map(target)? })
    }
}

/// Both identities' reconstruction losses and the codes they came from.
struct ReconstructionTerms {
    source: Tensor<1>,
    target: Tensor<1>,
    /// The patch branch's source and target losses, when patches were given.
    patches: Option<[Tensor<1>; 2]>,
    source_codes: Tensor<2>,
    target_codes: Tensor<2>,
}

/// One encoder pass over both batches (the encoder is shared, and a batch of 2B runs faster
/// than two of B), each decoder's output against its batch in the network's layout. `patches` are the same frames' region patches, which the patch branch decodes from the same
/// codes.
fn reconstruction_terms(
    net: &ReenactNet,
    source: Tensor<4>,
    target: Tensor<4>,
    patches: Option<[Tensor<4>; 2]>,
    loss: ReconLoss,
    focus: Option<&FocusMaps>,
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
        [
            loss.apply(decode(&zs, Identity::Source), patch_s),
            loss.apply(decode(&zt, Identity::Target), patch_t),
        ]
    });
    ReconstructionTerms {
        patches,
        source: loss.apply_focused(
            net.decode_aligned(zs.clone(), Identity::Source),
            source,
            focus.map(|f| &f.source),
        ),
        target: loss.apply_focused(
            net.decode_aligned(zt.clone(), Identity::Target),
            target,
            focus.map(|f| &f.target),
        ),
        source_codes: zs,
        target_codes: zt,
    }
}

/// How far apart the two identities' codes lie: the squared differences of the per-dimension
/// batch means and standard deviations of `zs` and `zt` (`[B, latent]` each), summed over the
/// dimensions and divided by their summed pooled variance, so `E` cannot shrink it by scaling
/// its codes down (the decoders' dense layers would scale them back up).
///
/// 0 when both batches have the same first two moments, of order `1 / B` for two batches drawn
/// from one distribution, and over 1 when the codes sit apart by more than their spread.
/// Why: `D_t` learns only from codes of target images; a source code outside their region is
/// decoded by extrapolation. Pulling the moments together (as Deep CORAL aligns domains,
/// Sun & Saenko 2016) keeps the source codes where `D_t` has learned to decode.
pub fn latent_gap(zs: Tensor<2>, zt: Tensor<2>) -> Tensor<1> {
    let moments = |z: Tensor<2>| {
        let mean = z.clone().mean_dim(0);
        let var = (z - mean.clone()).powi_scalar(2).mean_dim(0);
        (mean, var)
    };
    let (mean_s, var_s) = moments(zs);
    let (mean_t, var_t) = moments(zt);
    // The small floor keeps the square root differentiable at a dimension with no spread.
    let (std_s, std_t) = ((var_s.clone() + 1e-8).sqrt(), (var_t.clone() + 1e-8).sqrt());
    let gap = (mean_s - mean_t).powi_scalar(2).sum() + (std_s - std_t).powi_scalar(2).sum();
    let pooled = ((var_s + var_t) * 0.5).sum() + 1e-8;
    gap / pooled
}

/// The optimised total of one training step and its terms: `[total, recon_source,
/// recon_target]` (as [`reconstruction_loss_with`]), then [`latent_gap`] when
/// `config.latent_match > 0`; the total is the reconstructions plus `latent_match ·
/// latent_gap`. With `focus` (the trainer builds it when `config.expression_focus > 0`) each
/// L1 term weights its pixels by that identity's map.
/// With `patches` (the same frames' source and target region patches; the network must have a
/// patch branch) the patch branch's two losses join the total and follow as the last two terms.
pub fn training_losses(
    net: &ReenactNet,
    source: Tensor<4>,
    target: Tensor<4>,
    patches: Option<[Tensor<4>; 2]>,
    config: &ReenactTrainConfig,
    focus: Option<&FocusMaps>,
) -> (Tensor<1>, Vec<Tensor<1>>) {
    let terms = reconstruction_terms(net, source, target, patches, config.recon, focus);
    let (ls, lt) = (terms.source, terms.target);
    let mut recon = ls.clone() + lt.clone();
    if let Some([ps, pt]) = &terms.patches {
        recon = recon + ps.clone() + pt.clone();
    }
    let mut total = recon;
    let gap = (config.latent_match > 0.0).then(|| latent_gap(terms.source_codes, terms.target_codes));
    if let Some(gap) = &gap {
        total = total + gap.clone() * config.latent_match as f64;
    }
    // The first value is the optimised total, as `Trainable::loss_names` promises.
    let mut values = vec![total.clone(), ls, lt];
    values.extend(gap);
    values.extend(terms.patches.into_iter().flatten());
    (total, values)
}

/// A ReenactNet with its optimizer and data, for [`trainkit::train`].
pub struct ReenactTrainer<'a> {
    config: ReenactTrainConfig,
    model: Option<ReenactNet>,
    optimizer: ModuleOptimizer,
    source: &'a dyn ImageSet,
    target: &'a dyn ImageSet,
    /// The same frames' source and target region patches, for the patch branch.
    patches: Option<[&'a dyn ImageSet; 2]>,
    source_order: BatchOrder,
    target_order: BatchOrder,
    focus: Option<FocusMaps>,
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
        if !(config.latent_match.is_finite() && config.latent_match >= 0.0) {
            return Err(TrainError::Config(format!(
                "the latent-matching weight must be finite and ≥ 0, not {}",
                config.latent_match
            )));
        }
        if !(config.expression_focus.is_finite() && config.expression_focus >= 0.0) {
            return Err(TrainError::Config(format!(
                "the expression-focus weight must be finite and ≥ 0, not {}",
                config.expression_focus
            )));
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
        let focus = (config.expression_focus > 0.0)
            .then(|| FocusMaps::new(&model, source, target, config.expression_focus, device))
            .transpose()?;
        let source_order = BatchOrder { len: source.len(), batch: config.batch, seed: config.seed ^ 0x5 };
        let target_order = BatchOrder { len: target.len(), batch: config.batch, seed: config.seed ^ 0x7 };
        Ok(Self {
            config,
            model: Some(model),
            optimizer: trainkit::fused_adam(),
            source,
            target,
            patches,
            source_order,
            target_order,
            focus,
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
        // The first column is the optimised total: the reconstructions alone unless the codes
        // are matched too.
        let first = if self.config.latent_match > 0.0 { "total" } else { "recon" };
        let mut names = vec![first.into(), "recon_source".into(), "recon_target".into()];
        if self.config.latent_match > 0.0 {
            names.push("latent_gap".into());
        }
        if self.patches.is_some() {
            names.extend(["recon_patch_source".into(), "recon_patch_target".into()]);
        }
        names
    }

    fn images_per_step(&self) -> usize {
        2 * self.config.batch
    }

    fn upgrade_config(&self, stored: serde_json::Value) -> serde_json::Value {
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
        let model = self.model.take().expect("model present between steps");
        let (total, terms) =
            training_losses(&model, source, target, patches, &self.config, self.focus.as_ref());
        let grads = total.backward();
        let values: Vec<f64> = terms.into_iter().map(|t| t.into_scalar::<f32>() as f64).collect();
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

    /// The [`trainkit::ImageSet::provenance`] of its source and target training images, as the
    /// checkpoint recorded them (`None` for checkpoints from before they were recorded).
    pub fn trained_on(&self) -> [Option<&str>; 2] {
        [self.trained_on[0].as_deref(), self.trained_on[1].as_deref()]
    }

    /// The [`trainkit::ImageSet::view`] of its source and target training images, as recorded
    /// (`None` for checkpoints from before views were recorded).
    pub fn trained_views(&self) -> [Option<&str>; 2] {
        [self.trained_views[0].as_deref(), self.trained_views[1].as_deref()]
    }

    /// The [`trainkit::ImageSet::view`] of the source and target patches its patch branch was
    /// trained on (`None` without a patch branch).
    pub fn trained_patch_views(&self) -> [Option<&str>; 2] {
        [self.trained_patch_views[0].as_deref(), self.trained_patch_views[1].as_deref()]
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
    fn focus_maps_have_mean_one_and_follow_the_activity() {
        let activity = [0.0, 0.1, 0.3, 0.0, 0.6, 0.2];
        let map = focus_map(&activity, 4.0);
        let mean = map.iter().sum::<f32>() / map.len() as f32;
        assert!((mean - 1.0).abs() < 1e-6, "{mean}");
        // 1 + 4 · a / mean(a), mean(a) = 0.2: [1, 3, 7, 1, 13, 5] / 5.
        for (m, expected) in map.iter().zip([1.0, 3.0, 7.0, 1.0, 13.0, 5.0]) {
            assert!((m - expected / 5.0).abs() < 1e-6, "{map:?}");
        }
        assert_eq!(focus_map(&activity, 0.0), vec![1.0; 6]);
        assert_eq!(focus_map(&[0.0; 4], 3.0), vec![1.0; 4], "a set that does not vary");
    }

    #[test]
    fn the_focused_l1_is_the_weighted_mean_of_the_differences() {
        let device = trainkit::cpu_device();
        let values = |seed: usize| -> Vec<f32> {
            (0..2 * 3 * 16).map(|i| ((i * 37 + seed * 11) % 97) as f32 / 97.0).collect()
        };
        let tensor = |v: Vec<f32>| Tensor::<4>::from_data(TensorData::new(v, [2, 3, 4, 4]), &device);
        let (a, b) = (values(1), values(2));
        let weights = focus_map(&(0..16).map(|p| (p % 5) as f64).collect::<Vec<_>>(), 2.0);
        let planes: Vec<f32> = weights.iter().cycle().take(48).copied().collect();
        let focus = Tensor::<4>::from_data(TensorData::new(planes, [1, 3, 4, 4]), &device);
        let loss = ReconLoss::L1.apply_focused(tensor(a.clone()), tensor(b.clone()), Some(&focus));
        let expected: f64 = a
            .iter()
            .zip(&b)
            .enumerate()
            .map(|(i, (x, y))| ((x - y).abs() * weights[i % 16]) as f64)
            .sum::<f64>()
            / 96.0;
        assert!((loss.into_scalar::<f32>() as f64 - expected).abs() < 1e-6);
        // Uniform weights are the plain mean.
        let ones = Tensor::<4>::ones([1, 3, 4, 4], &device);
        let plain = ReconLoss::L1.apply(tensor(a.clone()), tensor(b.clone())).into_scalar::<f32>();
        let uniform = ReconLoss::L1.apply_focused(tensor(a), tensor(b), Some(&ones)).into_scalar::<f32>();
        assert!((plain - uniform).abs() < 1e-7);
    }

    #[test]
    fn recon_losses_parse_and_round_trip() {
        assert_eq!("l1".parse::<ReconLoss>().unwrap(), ReconLoss::L1);
        assert_eq!("l1+dssim".parse::<ReconLoss>().unwrap(), ReconLoss::L1Dssim { weight: 1.0 });
        assert_eq!("l1+dssim:2.5".parse::<ReconLoss>().unwrap(), ReconLoss::L1Dssim { weight: 2.5 });
        assert_eq!("l1+grad".parse::<ReconLoss>().unwrap(), ReconLoss::L1Gradient { weight: 1.0 });
        assert_eq!("l1+grad:0.5".parse::<ReconLoss>().unwrap(), ReconLoss::L1Gradient { weight: 0.5 });
        for bad in ["l2", "l1+dssim:", "l1+dssim:-1", "l1+dssim:inf", "dssim", "l1:2", "l1+grad:x", "grad"] {
            assert!(bad.parse::<ReconLoss>().is_err(), "{bad}");
        }
        for loss in
            [ReconLoss::L1, ReconLoss::L1Dssim { weight: 3.0 }, ReconLoss::L1Gradient { weight: 0.25 }]
        {
            assert_eq!(loss.name().parse::<ReconLoss>().unwrap(), loss);
        }
        // Configurations written before the field existed read as the paper's L1.
        let mut json = serde_json::to_value(ReenactTrainConfig::default()).unwrap();
        json.as_object_mut().unwrap().remove("recon");
        assert_eq!(serde_json::from_value::<ReenactTrainConfig>(json).unwrap().recon, ReconLoss::L1);
        let mut json = serde_json::to_value(ReenactTrainConfig::default()).unwrap();
        json.as_object_mut().unwrap().remove("expression_focus");
        assert_eq!(serde_json::from_value::<ReenactTrainConfig>(json).unwrap().expression_focus, 0.0);
    }

    #[test]
    fn losses_are_l1_plus_the_weighted_dssim() {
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

    fn codes(values: &[f64], rows: usize) -> Tensor<2> {
        let cols = values.len() / rows;
        let data: Vec<f32> = values.iter().map(|&v| v as f32).collect();
        Tensor::<2>::from_data(TensorData::new(data, [rows, cols]), &trainkit::cpu_device())
    }

    /// `latent_gap` by its definition, in f64 loops.
    fn naive_gap(zs: &[f64], zt: &[f64], rows: usize) -> f64 {
        let cols = zs.len() / rows;
        let moments = |z: &[f64], c: usize| {
            let mean = (0..rows).map(|r| z[r * cols + c]).sum::<f64>() / rows as f64;
            let var = (0..rows).map(|r| (z[r * cols + c] - mean).powi(2)).sum::<f64>() / rows as f64;
            (mean, var)
        };
        let (mut gap, mut pooled) = (0.0, 0.0);
        for c in 0..cols {
            let ((ms, vs), (mt, vt)) = (moments(zs, c), moments(zt, c));
            gap += (ms - mt).powi(2) + (vs.sqrt() - vt.sqrt()).powi(2);
            pooled += (vs + vt) / 2.0;
        }
        gap / pooled
    }

    fn pseudo_random(n: usize, seed: u64) -> Vec<f64> {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn latent_gap_is_its_definition_zero_on_equal_moments_and_scale_free() {
        let (rows, cols) = (6, 5);
        let zs = pseudo_random(rows * cols, 1);
        // Shifted and stretched per dimension.
        let zt: Vec<f64> = pseudo_random(rows * cols, 2)
            .iter()
            .enumerate()
            .map(|(i, v)| 1.5 * v + 0.3 * (i % cols) as f64)
            .collect();
        let gap =
            |a: &[f64], b: &[f64]| latent_gap(codes(a, rows), codes(b, rows)).into_scalar::<f32>() as f64;
        let expected = naive_gap(&zs, &zt, rows);
        assert!(expected > 0.1, "{expected}");
        assert!(
            (gap(&zs, &zt) - expected).abs() < 1e-5 * expected.max(1.0),
            "{} vs {expected}",
            gap(&zs, &zt)
        );
        // A batch against itself, and against a reordering of itself: no gap.
        let reversed: Vec<f64> = zs.chunks(cols).rev().flatten().copied().collect();
        assert!(gap(&zs, &zs).abs() < 1e-6);
        assert!(gap(&zs, &reversed).abs() < 1e-5, "{}", gap(&zs, &reversed));
        // Scaling both codes by 10 leaves it unchanged: the encoder cannot shrink it away.
        let scaled = |z: &[f64]| z.iter().map(|v| 10.0 * v).collect::<Vec<f64>>();
        assert!((gap(&scaled(&zs), &scaled(&zt)) - expected).abs() < 1e-4 * expected);
    }

    #[test]
    fn latent_gap_gradient_matches_finite_differences() {
        let device = trainkit::training_device();
        let (rows, cols) = (4, 3);
        let zs = pseudo_random(rows * cols, 5);
        let zt: Vec<f64> = pseudo_random(rows * cols, 6).iter().map(|v| 0.5 * v + 0.2).collect();
        let on = |z: &[f64]| {
            let data: Vec<f32> = z.iter().map(|&v| v as f32).collect();
            Tensor::<2>::from_data(TensorData::new(data, [rows, cols]), &device)
        };
        let x = on(&zs).require_grad();
        let y = on(&zt);
        let grads = latent_gap(x.clone(), y).backward();
        let grad: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let h = 1e-5;
        for i in 0..rows * cols {
            let (mut plus, mut minus) = (zs.clone(), zs.clone());
            plus[i] += h;
            minus[i] -= h;
            let numeric = (naive_gap(&plus, &zt, rows) - naive_gap(&minus, &zt, rows)) / (2.0 * h);
            assert!(
                (grad[i] as f64 - numeric).abs() < 2e-3 * numeric.abs().max(0.1),
                "{i}: {} vs {numeric}",
                grad[i]
            );
        }
    }

    #[test]
    fn gradient_difference_is_its_definition_and_blind_to_constant_offsets() {
        let device = trainkit::cpu_device();
        let (b, c, h, w) = (2, 3, 5, 4);
        let a = pseudo_random(b * c * h * w, 7);
        let z = pseudo_random(b * c * h * w, 8);
        let tensor = |v: &[f64]| {
            let data: Vec<f32> = v.iter().map(|&x| x as f32).collect();
            Tensor::<4>::from_data(TensorData::new(data, [b, c, h, w]), &device)
        };
        let at = |v: &[f64], n: usize, ch: usize, y: usize, x: usize| v[((n * c + ch) * h + y) * w + x];
        let (mut sx, mut sy) = (0.0, 0.0);
        for n in 0..b {
            for ch in 0..c {
                for y in 0..h {
                    for x in 0..w {
                        let d = |y: usize, x: usize| at(&a, n, ch, y, x) - at(&z, n, ch, y, x);
                        if x + 1 < w {
                            sx += (d(y, x + 1) - d(y, x)).abs();
                        }
                        if y + 1 < h {
                            sy += (d(y + 1, x) - d(y, x)).abs();
                        }
                    }
                }
            }
        }
        let expected = sx / (b * c * h * (w - 1)) as f64 + sy / (b * c * (h - 1) * w) as f64;
        let got = gradient_difference(tensor(&a), tensor(&z)).into_scalar::<f32>() as f64;
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
        // An image and the same image brightened everywhere by one constant have equal gradients.
        let brighter: Vec<f64> = a.iter().map(|v| v + 0.3).collect();
        assert!(gradient_difference(tensor(&a), tensor(&brighter)).into_scalar::<f32>().abs() < 1e-6);
    }
}
