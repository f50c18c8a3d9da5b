//! The networks as a retargeter: source animation → source renders → `D_t(E(·))` → BPNet →
//! neutral calibration → smoothing → the profile's channels, batched; the cycle back through
//! `D_s` and the source BPNet; and the figures that separate ReenactNet's share of the error
//! from BPNet's.
//!
//! - [`TrainedModels`]: the checkpoints of a trained pair.
//! - [`NetworkRetargeter`]: loads them (checking rigs and views) and runs takes
//!   ([`NetworkResult`]).
//! - [`NetworkRetargeter::post_process`], [`calibrate_to_neutral`]: what happens to BPNet's
//!   weights afterwards.

use crate::error::{fail, ResultExt};
use crate::eval::agreement::{
    differs_from, image_agreement, latent_agreement, Cycle, ImageAgreement, LatentAgreement,
};
use crate::method::Retargeter;
use crate::refine::PartFit;
use crate::render_loss::{render_in, RENDERER};
use crate::train::{check_trained_on, check_view, load_bpnet, patch_view_of};
use crate::view::{RigView, View};
use crate::{Result, SourceTake};
use autoenc::align::Alignment;
use autoenc::{Identity, Reenactor};
use blendshape::{Animation, Profile, Rig, Smoothing};
use bpnet::WeightPredictor;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Checkpoints of a trained pipeline (`train reenact`, `train bpnet`).
#[derive(Debug, Clone, Default)]
pub struct TrainedModels {
    /// ReenactNet; none: the target's BPNet reads the source's images as they are (motion
    /// images, [`crate::view::ImageEncoding::Motion`]).
    pub reenact: Option<PathBuf>,
    /// BPNet of the target rig, the one retargeting uses.
    pub target_bpnet: PathBuf,
    /// Further readers of the target (the recipe's `target_readers`), each trained on its own
    /// draw of poses; retargeting averages their weights with `target_bpnet`'s.
    pub more_target_bpnets: Vec<PathBuf>,
    /// The target's [`BrowReader`]'s BPNet, if the recipe trained one.
    pub target_brow_bpnet: Option<PathBuf>,
    /// BPNet of the source rig, for the cycle.
    pub source_bpnet: Option<PathBuf>,
    /// Target BPNets trained with other losses, for the ablation (each names its loss).
    pub ablation: Vec<PathBuf>,
    /// A held-out target dataset (`dataset`) the ablation is scored on.
    pub test_data: Option<PathBuf>,
    /// Whether the training datasets were rendered with shadows (retargeting renders match);
    /// `None`: as the checkpoints recorded (shadows for checkpoints that predate it).
    pub shadows: Option<bool>,
    /// Without a ReenactNet: the registration of the source's motion images onto the target's
    /// layout ([`crate::view::align_motion`]) that the pair was fitted with; `None`: read as
    /// rendered.
    pub source_alignment: Option<Alignment>,
    /// Without a ReenactNet: the target's mouth and jaw fitted to the source's motion after the
    /// readers ([`PartFit::mouth`], the recipe's `mouth_fit`).
    pub mouth_fit: bool,
    /// Without a ReenactNet: the target's brows fitted to the source's motion after the readers
    /// and the mouth fit ([`PartFit::brows`], the recipe's `brow_fit`).
    pub brow_fit: bool,
}

/// A reader of the target's brows (the recipe's `brow_reader`): a target BPNet learnt on the
/// first reader's images under [`bpnet::WeightLoss::BrowVertex`], whose readings of the brows' channels
/// ([`brow_channels`]) replace the main reader's. Under the mesh's vertex loss a reader leaves
/// the brows nearly still (they move a few hundredths of what the jaw does); one that weighs
/// them fully reads them but gives up some of the mouth, so each reads its own part.
pub struct BrowReader {
    /// The network.
    pub bpnet: WeightPredictor,
    /// The target channels taken from it.
    pub channels: Vec<usize>,
}

impl BrowReader {
    /// Loads `path` for `target` and checks that it was trained as a brow reader on the images
    /// `main` (loaded from `main_path`) reads.
    pub fn load(path: &Path, target: &Rig, main: &WeightPredictor, main_path: &Path) -> Result<Self> {
        let bpnet = load_companion(path, target, main, main_path)?;
        if bpnet.weight_loss() != bpnet::WeightLoss::BrowVertex {
            fail!(
                Mismatch,
                "{} was trained with the {:?} weight loss, not as a brow reader (brow_vertex)",
                path.display(),
                bpnet.weight_loss()
            );
        }
        let channels = brow_channels(target)?;
        if channels.is_empty() {
            fail!(
                Mismatch,
                "{} is a brow reader for {}, whose brows go with its eyes",
                path.display(),
                target.name()
            );
        }
        Ok(Self { bpnet, channels })
    }
}

/// A target BPNet that reads beside `main` (loaded from `main_path`): `path` for `target`,
/// checked to read the images and patches `main` reads.
fn load_companion(
    path: &Path,
    target: &Rig,
    main: &WeightPredictor,
    main_path: &Path,
) -> Result<WeightPredictor> {
    let bpnet = load_bpnet(path, target)?;
    if bpnet.trained_view() != main.trained_view() || bpnet.trained_patch_view() != main.trained_patch_view()
    {
        fail!(
                Mismatch,
                "the reader {} was trained on other images ({:?}, patches {:?}) than the target's BPNet {} ({:?}, patches {:?})",
                path.display(),
                bpnet.trained_view(),
                bpnet.trained_patch_view(),
                main_path.display(),
                main.trained_view(),
                main.trained_patch_view()
            );
    }
    Ok(bpnet)
}

/// The channels a [`BrowReader`] reads: the shapes of `rig`'s brows ([`crate::parts::FaceParts`]),
/// less any the mouth and jaw share; none where the brows are no part of their own.
pub fn brow_channels(rig: &Rig) -> Result<Vec<usize>> {
    use crate::parts::{FaceParts, PartKind};
    let parts = FaceParts::of(rig)?;
    let k = rig.shape_count();
    let brows = parts.shapes_in(k, |p| matches!(p, PartKind::Brow(_)));
    let mouth = parts.shapes_in(k, |p| !p.is_upper());
    Ok((0..k).filter(|&s| brows[s] && !mouth[s]).collect())
}

/// Trained networks and both rigs, ready to retarget.
pub struct NetworkRetargeter<'a> {
    /// Source rig.
    pub source: &'a Rig,
    /// Target rig.
    pub target: &'a Rig,
    /// ReenactNet; none: the source's images are read as they are.
    pub reenactor: Option<Reenactor>,
    /// BPNet of the target rig.
    pub target_bpnet: WeightPredictor,
    /// Further readers of the target, trained on their own draws of poses: a take's weights
    /// are the mean of every reader's (each reads another rig's images a little differently,
    /// and the mean keeps what they read alike).
    pub more_target_bpnets: Vec<WeightPredictor>,
    /// The second reader of the target's brows, if the bundle has one.
    pub brow_reader: Option<BrowReader>,
    /// BPNet of the source rig (for the cycle), if trained.
    pub source_bpnet: Option<WeightPredictor>,
    /// What happens to BPNet's weights after calibration ([`Self::with_options`]).
    options: RetargetOptions,
    /// [`crate::dataset::rig_hash`] of the source rig, which every take is checked against.
    source_hash: String,
    source_view: RigView<'a>,
    target_view: RigView<'a>,
    /// The region patch the target BPNet reads beside each image, drawn by ReenactNet's patch
    /// branch (`None`: the image only).
    target_patch_view: Option<RigView<'a>>,
    /// Without a ReenactNet, how the source's motion images are registered onto the target's
    /// layout (and, inverted, the target's onto the source's for the cycle).
    source_alignment: Option<Alignment>,
    /// The source's box of the same region (with `target_patch_view`): the patch branch's
    /// source view, or without ReenactNet the patch the target's BPNet reads of the source;
    /// where the cycle is also scored at the patch's resolution.
    source_patch_view: Option<RigView<'a>>,
    /// The parts fitted to the source's motion after the readers, in order, each from the
    /// weights the one before left (the recipe's `mouth_fit`, then its `brow_fit`).
    part_fits: Vec<PartFit>,
    /// [`Self::neutral_weights`], computed once (it renders and runs both networks).
    neutral: std::sync::OnceLock<Vec<f32>>,
}

/// How a [`NetworkRetargeter`] post-processes BPNet's weights, after neutral calibration.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RetargetOptions {
    /// The filter over time ([`Smoothing::DEFAULT`]: two-way One-Euro).
    pub smoothing: Smoothing,
    /// The target's calibration (the default: neutral calibration only).
    pub profile: Profile,
}

/// What [`NetworkRetargeter::run`] produced.
pub struct NetworkResult {
    /// The target animation (target channel names): BPNet's weights through
    /// [`NetworkRetargeter::post_process`] with the retargeter's profile and smoothing.
    pub animation: Animation,
    /// The same after the neutral step and the mouth fit only (before smoothing and the
    /// profile's channels).
    pub unsmoothed: Animation,
    /// The same before calibration: BPNet's weights as read off the reenacted images.
    pub uncalibrated: Animation,
    /// Source renders, one per frame.
    pub source_images: Vec<Vec<u8>>,
    /// Reenacted target images `D_t(E(I_s))`.
    pub reenacted: Vec<Vec<u8>>,
    /// The patch branch's reenacted target patches `D^p_t(E(I_s))`, when the target BPNet
    /// reads them.
    pub reenacted_patches: Option<Vec<Vec<u8>>>,
    /// Frames per second of the whole chain (render, reenact, predict), excluding file I/O.
    pub frames_per_second: f64,
}

impl<'a> NetworkRetargeter<'a> {
    /// Loads the checkpoints and checks they fit the rigs and were trained on images of one
    /// [`View`]; renders are made in it (without jitter). `shadows` overrides the view's shadows
    /// for checkpoints that predate recorded views (for others it must agree with them). Without
    /// a ReenactNet, the target's BPNet reads the source's images, in the view it recorded.
    pub fn load(
        source: &'a Rig,
        target: &'a Rig,
        reenact: Option<&Path>,
        target_bpnet: &Path,
        source_bpnet: Option<&Path>,
        shadows: Option<bool>,
    ) -> Result<Self> {
        let device = trainkit::cpu_device();
        let reenactor = match reenact {
            Some(path) => {
                let reenactor =
                    Reenactor::load(path, &device).with_context(|| format!("loading {}", path.display()))?;
                let (trained_source, trained_target) =
                    (reenactor.trained_on(Identity::Source), reenactor.trained_on(Identity::Target));
                check_trained_on(trained_source, source, "source", path)?;
                check_trained_on(trained_target, target, "target", path)?;
                Some((reenactor, path))
            }
            None => None,
        };
        let target_bpnet_path = target_bpnet;
        let target_bpnet = load_bpnet(target_bpnet, target)?;
        // The view the ReenactNet recorded, or without one the target BPNet's (checkpoints from
        // before views were recorded: the one every build rendered then, with `shadows`),
        // checked against every network.
        let (recorded, size, recorder) = match &reenactor {
            Some((r, path)) => {
                (r.trained_view(Identity::Source).or(r.trained_view(Identity::Target)), r.image_size(), *path)
            }
            None => (target_bpnet.trained_view(), target_bpnet.image_size(), target_bpnet_path),
        };
        let mut view = match recorded {
            Some(text) => text.parse::<View>().with_context(|| format!("{}", recorder.display()))?,
            None => View::new(size, true),
        };
        view.shadows = shadows.unwrap_or(view.shadows);
        if let Some((r, path)) = &reenactor {
            check_view(r.trained_view(Identity::Source), &view, "source", path)?;
            check_view(r.trained_view(Identity::Target), &view, "target", path)?;
        } else if view.encoding.is_shaded() {
            fail!(
                Mismatch,
                "{} reads shaded {view}: without a ReenactNet the source's images are read as they are, \
                 which needs motion images",
                target_bpnet_path.display()
            );
        }
        let check_size = |p: WeightPredictor, path: &Path| -> Result<WeightPredictor> {
            if p.image_size() != size {
                fail!(
                    Mismatch,
                    "{} takes {}² images, the chain makes {size}²",
                    path.display(),
                    p.image_size()
                );
            }
            Ok(p)
        };
        check_view(target_bpnet.trained_view(), &view, "the target", target_bpnet_path)?;
        let target_bpnet = check_size(target_bpnet, target_bpnet_path)?;
        let source_bpnet = match source_bpnet {
            Some(path) => {
                let p = check_size(load_bpnet(path, source)?, path)?;
                check_view(p.trained_view(), &view, "the source", path)?;
                Some((p, path))
            }
            None => None,
        };
        // A BPNet that reads a patch reads the one ReenactNet's patch branch draws, or without
        // one the source's own box of the part, which the source's BPNet learnt to read.
        let target_patch_view = match patch_view_of(&target_bpnet, target_bpnet_path)? {
            None => None,
            Some(patch) => {
                if let Some((r, path)) = &reenactor {
                    if r.trained_patch_view(Identity::Target) != target_bpnet.trained_patch_view() {
                        fail!(
                            Mismatch,
                            "{} reads the patch {patch}, the ReenactNet {} draws {}",
                            target_bpnet_path.display(),
                            path.display(),
                            r.trained_patch_view(Identity::Target).unwrap_or("no patch")
                        );
                    }
                }
                Some(patch.on(target))
            }
        };
        let source_patch_view = match (&target_patch_view, &reenactor, &source_bpnet) {
            (None, _, _) => None,
            (Some(_), Some((r, path)), _) => match r.trained_patch_view(Identity::Source) {
                Some(patch) => {
                    Some(patch.parse::<View>().with_context(|| format!("{}", path.display()))?.on(source))
                }
                None => fail!(
                    Mismatch,
                    "{} draws a target patch but records no source patch view",
                    path.display()
                ),
            },
            (Some(_), None, Some((bp, path))) => match patch_view_of(bp, path)? {
                Some(patch) => Some(patch.on(source)),
                None => fail!(
                    Mismatch,
                    "{} reads a patch beside the face, the source's BPNet {} none: without a ReenactNet the \
                     source's BPNet records the source's box of the part",
                    target_bpnet_path.display(),
                    path.display()
                ),
            },
            (Some(_), None, None) => fail!(
                Settings,
                "{} reads a patch beside the face: without a ReenactNet the source's BPNet, which records \
                 the source's box of the part, is needed too",
                target_bpnet_path.display()
            ),
        };
        let (source_view, target_view) = (view.on(source), view.on(target));
        Ok(Self {
            source,
            target,
            reenactor: reenactor.map(|(r, _)| r),
            target_bpnet,
            more_target_bpnets: Vec::new(),
            source_bpnet: source_bpnet.map(|(p, _)| p),
            brow_reader: None,
            options: RetargetOptions::default(),
            source_hash: crate::dataset::rig_hash(source),
            source_view,
            target_view,
            target_patch_view,
            source_patch_view,
            source_alignment: None,
            part_fits: Vec::new(),
            neutral: std::sync::OnceLock::new(),
        })
    }

    /// [`Self::load`] of `models`' checkpoints, with the source alignment they record.
    pub fn from_models(source: &'a Rig, target: &'a Rig, models: &TrainedModels) -> Result<Self> {
        let mut nets = Self::load(
            source,
            target,
            models.reenact.as_deref(),
            &models.target_bpnet,
            models.source_bpnet.as_deref(),
            models.shadows,
        )?;
        if let Some(alignment) = models.source_alignment {
            if nets.reenactor.is_some() {
                fail!(
                    Mismatch,
                    "a source alignment of motion images is given beside a ReenactNet, which aligns its own"
                );
            }
            check_alignment(&alignment)?;
            nets.source_alignment = Some(alignment);
        }
        for path in &models.more_target_bpnets {
            let reader = load_companion(path, target, &nets.target_bpnet, &models.target_bpnet)?;
            if reader.weight_loss() != nets.target_bpnet.weight_loss() {
                fail!(
                    Mismatch,
                    "the reader {} was trained with the {:?} weight loss, the target's BPNet {} with {:?}",
                    path.display(),
                    reader.weight_loss(),
                    models.target_bpnet.display(),
                    nets.target_bpnet.weight_loss()
                );
            }
            nets.more_target_bpnets.push(reader);
        }
        if let Some(path) = &models.target_brow_bpnet {
            nets.brow_reader =
                Some(BrowReader::load(path, target, &nets.target_bpnet, &models.target_bpnet)?);
        }
        if (models.mouth_fit || models.brow_fit) && nets.reenactor.is_some() {
            fail!(
                Mismatch,
                "the mouth and brow fits read the source's motion images: a chain with ReenactNet has none"
            );
        }
        if models.mouth_fit {
            nets.part_fits.push(PartFit::mouth(&nets.target_view)?);
        }
        if models.brow_fit {
            nets.part_fits.push(PartFit::brows(&nets.target_view)?);
        }
        Ok(nets)
    }

    /// These networks post-processing with `options`; errors unless every channel the profile
    /// names is a shape of the target rig.
    pub fn with_options(mut self, options: RetargetOptions) -> Result<Self> {
        options.profile.check_channels(&self.target.shape_names().collect::<Vec<_>>())?;
        self.options = options;
        Ok(self)
    }

    /// How the weights are post-processed.
    pub fn options(&self) -> &RetargetOptions {
        &self.options
    }

    /// What retargeting does to BPNet's weights `raw` of the source frames `frames`, in order:
    /// [`calibrate_to_neutral`] against [`Self::neutral_weights`] if `profile` asks for it (the
    /// default does), the part fits the bundle has ([`PartFit`]: the mouth's, then the brows'
    /// shapes fitted to the source's motion), the filter over time, then the profile's channel
    /// calibrations. Returns `(before the filter, the whole)`.
    pub fn post_process(
        &self,
        raw: &Animation,
        frames: &[Vec<f32>],
        profile: &Profile,
        smoothing: Smoothing,
    ) -> Result<(Animation, Animation)> {
        let calibrated = if profile.neutral_calibration {
            calibrated_to_neutral(raw, &self.neutral_weights()?)?
        } else {
            raw.clone()
        };
        let fitted = match self.part_fits.is_empty() {
            true => calibrated,
            false => self.fit_parts(&calibrated, frames)?,
        };
        let done = profile.apply(&smoothing.apply(&fitted)?)?;
        Ok((fitted, done))
    }

    /// `weights` (one row per frame of `frames`) with each part fit's shapes fitted to each
    /// source frame's motion, registered onto the target's layout.
    fn fit_parts(&self, weights: &Animation, frames: &[Vec<f32>]) -> Result<Animation> {
        let k = self.target.shape_count();
        if weights.values().len() != frames.len() * k {
            fail!(
                Mismatch,
                "{} frames of weights for {} source frames",
                weights.values().len() / k.max(1),
                frames.len()
            );
        }
        let fitted: Vec<Vec<f32>> = weights
            .values()
            .par_chunks(k)
            .zip(frames)
            .map(|(read, source)| {
                let moved = RENDERER.with(|r| self.source_view.rest_motion(&mut r.borrow_mut(), source))?;
                let image = match &self.source_alignment {
                    Some(a) => crate::view::align_motion_values(&moved, self.image_size(), a),
                    None => moved,
                };
                self.part_fits
                    .iter()
                    .try_fold(read.to_vec(), |w, fit| fit.fit(&image, &w, crate::refine::READERS_PRIOR))
            })
            .collect::<Result<_>>()?;
        Ok(weights.with_values(fitted.concat())?)
    }

    fn render_all(frames: &[Vec<f32>], view: &RigView) -> Result<Vec<Vec<u8>>> {
        frames.par_iter().map(|w| render_in(view, w, None)).collect()
    }

    /// `D_to(E(·))` of `images`; without a ReenactNet, the images registered onto the other
    /// rig's layout by the source alignment (as they are without one).
    fn translate(&self, images: &[Vec<u8>], to: Identity) -> Result<Vec<Vec<u8>>> {
        let alignment = match (&self.reenactor, self.source_alignment, to) {
            (Some(r), _, _) => return Ok(r.translate_rgb(images, to)?),
            (None, None, _) => return Ok(images.to_vec()),
            (None, Some(a), Identity::Target) => a,
            (None, Some(a), Identity::Source) => a.inverse(),
        };
        let side = self.image_size();
        Ok(images.par_iter().map(|image| crate::view::align_motion(image, side, &alignment)).collect())
    }

    /// What the chain is, for reports: `ReenactNet + BPNet`, or the target's BPNet reading the
    /// source's motion images.
    pub fn chain(&self) -> &'static str {
        match self.reenactor {
            Some(_) => "ReenactNet + BPNet",
            None => "the target's BPNet on the source's motion images",
        }
    }

    /// The image side of every network of the chain.
    pub fn image_size(&self) -> usize {
        self.target_view.view().size
    }

    /// The target's reading of `images` (and their patches): the mean of its readers' weights,
    /// the brows' channels from the [`BrowReader`] where there is one.
    fn read_target(&self, images: &[Vec<u8>], patches: Option<&[Vec<u8>]>) -> Result<Vec<Vec<f32>>> {
        let mut weights = Self::predict(&self.target_bpnet, images, patches)?;
        for reader in &self.more_target_bpnets {
            let read = Self::predict(reader, images, patches)?;
            for (a, b) in weights.iter_mut().flatten().zip(read.iter().flatten()) {
                *a += b;
            }
        }
        let readers = (1 + self.more_target_bpnets.len()) as f32;
        for a in weights.iter_mut().flatten() {
            *a /= readers;
        }
        if let Some(brows) = &self.brow_reader {
            let read = Self::predict(&brows.bpnet, images, patches)?;
            for (w, b) in weights.iter_mut().zip(&read) {
                for &k in &brows.channels {
                    w[k] = b[k];
                }
            }
        }
        Ok(weights)
    }

    /// BPNet's weights for RGB byte images (and the same frames' patches, for a BPNet with a
    /// patch tower), in batches.
    pub(crate) fn predict(
        bp: &WeightPredictor,
        images: &[Vec<u8>],
        patches: Option<&[Vec<u8>]>,
    ) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(images.len());
        for (c, chunk) in images.chunks(64).enumerate() {
            let patches = patches.map(|p| &p[(64 * c).min(p.len())..(64 * c + chunk.len()).min(p.len())]);
            out.extend(bp.predict_rgb(chunk, patches)?);
        }
        Ok(out)
    }

    /// The patches the target BPNet reads of source frames `frames` (rendered as
    /// `source_images`), when it reads patches: the patch branch's reenacted target patches, or
    /// without a ReenactNet the source's own patches.
    fn reenact_patches(
        &self,
        frames: &[Vec<f32>],
        source_images: &[Vec<u8>],
    ) -> Result<Option<Vec<Vec<u8>>>> {
        if self.target_patch_view.is_none() {
            return Ok(None);
        }
        match (&self.reenactor, &self.source_patch_view) {
            (Some(r), _) => Ok(Some(r.translate_patch_rgb(source_images, Identity::Target)?)),
            (None, Some(view)) => Ok(Some(Self::render_all(frames, view)?)),
            (None, None) => fail!(Mismatch, "the target's BPNet reads a patch the chain has no view of"),
        }
    }

    /// The target's renders of `animation` in the patch view the target BPNet reads (`None`
    /// for a BPNet without a patch tower).
    pub fn render_target_patches(&self, animation: &Animation) -> Result<Option<Vec<Vec<u8>>>> {
        let Some(view) = &self.target_patch_view else { return Ok(None) };
        let frames = frames_of(animation);
        Ok(Some(Self::render_all(&frames, view)?))
    }

    /// The source rig's [`crate::dataset::rig_hash`], computed once.
    pub(crate) fn source_hash(&self) -> &str {
        &self.source_hash
    }

    /// Retargets `take` (a take on the source rig), with the chain's intermediate images and each
    /// post-processing stage ([`Retargeter::retarget`] is its final animation).
    pub fn run(&self, take: &SourceTake) -> Result<NetworkResult> {
        take.check_rig_hash(self.source, &self.source_hash)?;
        let animation = take.weights();
        let started = std::time::Instant::now();
        let frames = frames_of(animation);
        let source_images = Self::render_all(&frames, &self.source_view)?;
        let reenacted = self.translate(&source_images, Identity::Target)?;
        let reenacted_patches = self.reenact_patches(&frames, &source_images)?;
        let weights = self.read_target(&reenacted, reenacted_patches.as_deref())?.concat();
        let names: Vec<String> = self.target.shape_names().map(str::to_string).collect();
        let uncalibrated = animation.with_channels(names, weights)?;
        let (unsmoothed, animation) =
            self.post_process(&uncalibrated, &frames, &self.options.profile, self.options.smoothing)?;
        let frames_per_second = frames.len() as f64 / started.elapsed().as_secs_f64().max(1e-9);
        Ok(NetworkResult {
            animation,
            unsmoothed,
            uncalibrated,
            source_images,
            reenacted,
            reenacted_patches,
            frames_per_second,
        })
    }

    /// Target renders of a target animation in the retargeting view.
    pub fn render_target(&self, animation: &Animation) -> Result<Vec<Vec<u8>>> {
        let frames = frames_of(animation);
        Self::render_all(&frames, &self.target_view)
    }

    /// Cycle consistency source → target → source: MAE and SSIM (Wang 2004) of the source renders
    /// of `animation` (`forward` is [`Self::run`] of it) against the renders of the weights that
    /// come back, averaged over frames; region MAE where the source's expression shows. For a
    /// patch model also in the source's patch view, at the patch's resolution.
    pub fn cycle(&self, take: &SourceTake, forward: &NetworkResult) -> Result<Cycle> {
        let animation = take.weights();
        let Some(source_bp) = &self.source_bpnet else {
            fail!(Settings, "the cycle needs a BPNet for the source rig")
        };
        let target_images = self.render_target(&forward.animation)?;
        let back = self.translate(&target_images, Identity::Source)?;
        // Without a ReenactNet the source's BPNet reads the target's images and patches as they are.
        let back_patches = match (&self.reenactor, source_bp.patch_size()) {
            (None, Some(_)) => self.render_target_patches(&forward.animation)?,
            _ => None,
        };
        let weights = Self::predict(source_bp, &back, back_patches.as_deref())?;
        let returned = Self::render_all(&weights, &self.source_view)?;
        let whole =
            self.agreement_where_source_moves(&forward.source_images, &returned, &self.source_view)?;
        let patch = match &self.source_patch_view {
            Some(view) => {
                let truth = Self::render_all(&frames_of(animation), view)?;
                Some(self.agreement_where_source_moves(&truth, &Self::render_all(&weights, view)?, view)?)
            }
            None => None,
        };
        Ok(Cycle { whole, patch })
    }

    /// `returned` against the source's `renders` in `view`, region MAE where the renders differ
    /// from the source's neutral render in that view.
    fn agreement_where_source_moves(
        &self,
        renders: &[Vec<u8>],
        returned: &[Vec<u8>],
        view: &RigView,
    ) -> Result<ImageAgreement> {
        let regions = differs_from(renders, &Self::neutral_render(view)?);
        image_agreement(renders, returned, view.view().size, Some(&regions))
    }

    fn neutral_render(view: &RigView) -> Result<Vec<u8>> {
        render_in(view, &vec![0.0; view.rig().shape_count()], None)
    }

    /// The cycle's reference ([`Self::cycle`]'s figures for a cycle that always came back to the
    /// neutral pose; a collapsed BPNet scores near it).
    pub fn cycle_neutral_reference(&self, take: &SourceTake, forward: &NetworkResult) -> Result<Cycle> {
        let animation = take.weights();
        let neutrals = |view: &RigView| {
            Ok::<_, crate::Error>(vec![Self::neutral_render(view)?; forward.source_images.len()])
        };
        let whole = self.agreement_where_source_moves(
            &forward.source_images,
            &neutrals(&self.source_view)?,
            &self.source_view,
        )?;
        let patch = match &self.source_patch_view {
            Some(view) => {
                let truth = Self::render_all(&frames_of(animation), view)?;
                Some(self.agreement_where_source_moves(&truth, &neutrals(view)?, view)?)
            }
            None => None,
        };
        Ok(Cycle { whole, patch })
    }

    /// ReenactNet alone, where the target's ground truth is known: the reenacted images
    /// `D_t(E(I_s))` against the target rendered at the ground-truth weights (`truth_renders`,
    /// from [`Self::render_target`]), and the same for the target's neutral render (what a
    /// decoder that ignores the source's expression would score). Region MAE is over the pixels
    /// where each truth render differs from the target's neutral one.
    pub fn reenactment_against_truth(
        &self,
        forward: &NetworkResult,
        truth_renders: &[Vec<u8>],
    ) -> Result<(ImageAgreement, ImageAgreement)> {
        let neutral = Self::neutral_render(&self.target_view)?;
        let regions = differs_from(truth_renders, &neutral);
        let size = self.image_size();
        let ours = image_agreement(truth_renders, &forward.reenacted, size, Some(&regions))?;
        let neutrals = vec![neutral; truth_renders.len()];
        Ok((ours, image_agreement(truth_renders, &neutrals, size, Some(&regions))?))
    }

    /// [`Self::reenactment_against_truth`] for the patch the target BPNet reads: the patch
    /// branch's `D^p_t(E(I_s))` and the target's neutral patch against the truth's patches
    /// (`truth_patches`, from [`Self::render_target_patches`]); `None` without a patch.
    pub fn patch_reenactment_against_truth(
        &self,
        forward: &NetworkResult,
        truth_patches: &[Vec<u8>],
    ) -> Result<Option<(ImageAgreement, ImageAgreement)>> {
        let (Some(view), Some(reenacted)) = (&self.target_patch_view, &forward.reenacted_patches) else {
            return Ok(None);
        };
        let neutral = Self::neutral_render(view)?;
        let regions = differs_from(truth_patches, &neutral);
        let size = view.view().size;
        let ours = image_agreement(truth_patches, reenacted, size, Some(&regions))?;
        let neutrals = vec![neutral; truth_patches.len()];
        Ok(Some((ours, image_agreement(truth_patches, &neutrals, size, Some(&regions))?)))
    }

    /// The patch view the target BPNet reads beside each image, if it reads one.
    pub fn target_patch_view(&self) -> Option<&View> {
        self.target_patch_view.as_ref().map(RigView::view)
    }

    /// `E`'s codes of the source renders and of the target's ground-truth renders of the same
    /// frames (from [`Self::render_target`]), compared: does the shared latent give one
    /// expression one code on both rigs? `None` without a ReenactNet.
    pub fn latent_against_truth(
        &self,
        forward: &NetworkResult,
        truth_renders: &[Vec<u8>],
    ) -> Result<Option<LatentAgreement>> {
        let Some(reenactor) = &self.reenactor else { return Ok(None) };
        let source = reenactor.encode_rgb(&forward.source_images, Identity::Source)?;
        let target = reenactor.encode_rgb(truth_renders, Identity::Target)?;
        Ok(Some(latent_agreement(&source, &target)))
    }

    /// Target BPNet's weights read off the target's ground-truth renders of `truth`
    /// (`truth_renders`, from [`Self::render_target`]; the patches, if BPNet reads them, are
    /// rendered here): the pipeline with a perfect ReenactNet, which bounds what the networks
    /// can reach and separates BPNet's share of the error from ReenactNet's.
    pub fn predict_from_target_renders(
        &self,
        truth_renders: &[Vec<u8>],
        truth: &Animation,
    ) -> Result<Animation> {
        let patches = self.render_target_patches(truth)?;
        let weights = self.read_target(truth_renders, patches.as_deref())?;
        let names = self.target.shape_names().map(str::to_string).collect();
        Ok(Animation::new(names, truth.frame_rate(), weights.concat())?)
    }
}

impl NetworkRetargeter<'_> {
    /// Writes a preview of `result` (from [`Self::run`] on `take`): a `.gif` / `.mp4` of the
    /// whole take (source | target, [`crate::ANIMATED_PREVIEW_SIZE`] per face, labelled, the
    /// frame and time below), or a still strip of the most active frames under column labels
    /// (source render | reenacted image | target at BPNet's weights | the reenacted patch, if
    /// BPNet reads one; network-sized). Returns the frames of an
    /// animated preview.
    pub fn write_preview(
        &self,
        take: &SourceTake,
        result: &NetworkResult,
        path: &Path,
    ) -> Result<Option<u64>> {
        if crate::preview_is_animated(path)? {
            let columns = [
                crate::PreviewColumn { label: "source", rig: self.source, animation: take.weights() },
                crate::PreviewColumn { label: "ours", rig: self.target, animation: &result.animation },
            ];
            return Ok(Some(crate::write_take_animation(&columns, path)?));
        }
        let renders = self.render_target(&result.animation)?;
        let side = self.target_patch_view().map_or(0, |v| v.size);
        let rows: Vec<Vec<Vec<u8>>> = crate::preview_frames(&result.animation, 8)
            .iter()
            .map(|&f| {
                let mut row =
                    vec![result.source_images[f].clone(), result.reenacted[f].clone(), renders[f].clone()];
                row.extend(
                    result
                        .reenacted_patches
                        .as_ref()
                        .map(|p| nearest_resampled(&p[f], side, self.image_size())),
                );
                row
            })
            .collect();
        let mut labels = vec!["source", "translated", "target at its weights"];
        labels.extend(result.reenacted_patches.as_ref().map(|_| "translated patch"));
        trainkit::write_labelled_grid(&labels, &rows, self.image_size(), path)?;
        Ok(None)
    }
}

impl Retargeter for NetworkRetargeter<'_> {
    fn name(&self) -> String {
        crate::method::OURS.label()
    }

    fn method(&self) -> crate::method::Method {
        crate::method::OURS
    }

    fn retarget(&self, take: &SourceTake) -> Result<Animation> {
        Ok(self.run(take)?.animation)
    }
}

/// A `from`² RGB image at `to`² by nearest neighbour (unchanged when the sides agree): a patch
/// in a grid of network-sized cells.
pub(crate) fn nearest_resampled(image: &[u8], from: usize, to: usize) -> Vec<u8> {
    if from == to {
        return image.to_vec();
    }
    let mut out = Vec::with_capacity(3 * to * to);
    for y in 0..to {
        for x in 0..to {
            let at = 3 * ((y * from / to) * from + x * from / to);
            out.extend_from_slice(&image[at..at + 3]);
        }
    }
    out
}

/// Neutral calibration: `(w − n) / (1 − n)` per channel, clamped to `[0, 1]`, where `n` is what
/// the chain gives for the source's neutral frame, so the neutral maps to the target's neutral
/// and a full weight stays full (a channel the neutral already drives to 1 stays as it was).
pub fn calibrate_to_neutral(weights: &mut [f32], neutral: &[f32]) {
    for (w, chunk) in weights.iter_mut().zip(neutral.iter().cycle()) {
        let n = chunk.clamp(0.0, 1.0);
        if n < 1.0 {
            *w = ((*w - n) / (1.0 - n)).clamp(0.0, 1.0);
        }
    }
}

/// `animation` through [`calibrate_to_neutral`] against `neutral` (one weight per channel).
pub fn calibrated_to_neutral(animation: &Animation, neutral: &[f32]) -> Result<Animation> {
    let mut values = animation.values().to_vec();
    calibrate_to_neutral(&mut values, neutral);
    Ok(animation.with_values(values)?)
}

/// Neutral in, neutral out: what the networks make of the rigs' rest poses (weights all 0 is
/// the right answer for both predictions).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NeutralCheck {
    /// Target BPNet on the target's neutral render: mean of the predicted weights.
    pub bpnet_mean: f32,
    /// … their largest, and the shape it is on.
    pub bpnet_max: (f32, String),
    /// The whole chain (source neutral render → `D_t(E(·))` → BPNet): mean predicted weight.
    pub ours_mean: f32,
    /// … the largest, and its shape.
    pub ours_max: (f32, String),
    /// MAE between the reenacted source neutral `D_t(E(I_s(0)))` and the target's neutral
    /// render (data range 1).
    pub reenacted_mae: f64,
    /// Target BPNet's weights on the target's neutral render.
    pub bpnet_weights: Vec<f32>,
    /// The chain's weights for the source's neutral frame ([`NetworkRetargeter::neutral_weights`]).
    pub ours_weights: Vec<f32>,
}

impl NetworkRetargeter<'_> {
    /// The chain's target weights for the source's neutral frame (all weights 0): what
    /// [`Self::retarget`] calibrates against, so that the source's neutral maps to the target's.
    pub fn neutral_weights(&self) -> Result<Vec<f32>> {
        if let Some(neutral) = self.neutral.get() {
            return Ok(neutral.clone());
        }
        let neutral = self.neutral_check()?.ours_weights;
        Ok(self.neutral.get_or_init(|| neutral).clone())
    }

    /// [`NeutralCheck`] of these networks.
    pub fn neutral_check(&self) -> Result<NeutralCheck> {
        let source_neutral = Self::neutral_render(&self.source_view)?;
        let target_neutral = Self::neutral_render(&self.target_view)?;
        let reenacted = self.translate(std::slice::from_ref(&source_neutral), Identity::Target)?;
        let both = [target_neutral.clone(), reenacted[0].clone()];
        let patches = match &self.target_patch_view {
            Some(view) => {
                let neutral = vec![0.0; self.source.shape_count()];
                let reenacted = self
                    .reenact_patches(std::slice::from_ref(&neutral), std::slice::from_ref(&source_neutral))?
                    .unwrap_or_default();
                Some([vec![Self::neutral_render(view)?], reenacted].concat())
            }
            None => None,
        };
        let weights = self.read_target(&both, patches.as_deref())?;
        let names: Vec<&str> = self.target.shape_names().collect();
        let stats = |w: &[f32]| {
            let mean = w.iter().sum::<f32>() / w.len().max(1) as f32;
            let (i, max) =
                w.iter().copied().enumerate().fold((0, 0.0f32), |a, (i, v)| if v > a.1 { (i, v) } else { a });
            (mean, (max, names.get(i).map(|n| n.to_string()).unwrap_or_default()))
        };
        let (bpnet_mean, bpnet_max) = stats(&weights[0]);
        let (ours_mean, ours_max) = stats(&weights[1]);
        let reenacted_mae = image_agreement(&reenacted, &[target_neutral], self.image_size(), None)?.mae;
        let [bpnet_weights, ours_weights]: [Vec<f32>; 2] = weights.try_into().expect("two predictions");
        Ok(NeutralCheck {
            bpnet_mean,
            bpnet_max,
            ours_mean,
            ours_max,
            reenacted_mae,
            bpnet_weights,
            ours_weights,
        })
    }
}

/// Errors unless `alignment` is a stretch and shift of each axis (finite, positive scales).
pub fn check_alignment(alignment: &Alignment) -> Result<()> {
    let fine = [alignment.rows, alignment.columns]
        .iter()
        .all(|a| a.scale.is_finite() && a.scale > 0.0 && a.offset.is_finite());
    if !fine {
        fail!("the source alignment {alignment:?} is not a stretch and shift of each axis");
    }
    Ok(())
}

/// An animation's frames as weight vectors.
pub(crate) fn frames_of(animation: &Animation) -> Vec<Vec<f32>> {
    (0..animation.frame_count()).map(|f| animation.frame(f).to_vec()).collect()
}

#[cfg(test)]
mod calibration_tests {
    use super::calibrate_to_neutral;

    #[test]
    fn the_neutral_maps_to_zero_and_full_weights_stay_full() {
        let neutral = [0.2, 0.0, 1.0];
        // Two frames: the neutral itself, then other values.
        let mut w = vec![0.2, 0.0, 1.0, 0.6, 0.5, 0.3];
        calibrate_to_neutral(&mut w, &neutral);
        assert_eq!(&w[..3], &[0.0, 0.0, 1.0]);
        assert!((w[3] - 0.5).abs() < 1e-6, "(0.6 − 0.2) / 0.8 = 0.5, got {}", w[3]);
        assert_eq!(w[4], 0.5);
        assert_eq!(w[5], 0.3, "a channel the neutral drives to 1 is left alone");
        let mut below = vec![0.1, 0.0, 0.0];
        calibrate_to_neutral(&mut below, &neutral);
        assert_eq!(below[0], 0.0, "under the neutral's value clamps to 0");
        let mut full = vec![1.0, 1.0, 1.0];
        calibrate_to_neutral(&mut full, &neutral);
        assert_eq!(full, [1.0, 1.0, 1.0]);
    }
}
