//! The learned pipeline: datasets → ReenactNet and BPNet training → retargeting → evaluation.
//!
//! - [`Dataset`] is an [`ImageSet`] and a [`LabelledImages`], so the networks stream it.
//! - [`RasterRenderingLoss`]: BPNet's `L_r` — evaluate the target rig at the predicted weights,
//!   render with the sample's own rendering parameters, L1 against the sample's image, raster
//!   backward, blendshape adjoint — computed per sample on a per-thread renderer.
//! - [`Scale`]: image size, network widths and step counts of a run (`tiny` for tests, `demo`
//!   for the 15-minute demo, `paper` for 128² and the paper's epochs).
//! - [`NetworkRetargeter`]: source animation → source renders → `D_t(E(·))` → BPNet → target
//!   animation, batched; and the cycle back through `D_s` and the source BPNet.

use crate::dataset::{build, Dataset, DatasetSpec, FrameSource, RigView, View};
use crate::error::{fail, ResultExt};
use crate::method::Retargeter;
use crate::regions::{FacialPart, PatchRecipe};
use crate::Result;
use autoenc::{Identity, ReenactNetConfig, ReenactTrainConfig, ReenactTrainer, Reenactor};
use blendshape::{Animation, PoseMixture, Profile, Rig, Smoothing};
use bpnet::{
    BpNetConfig, BpTrainConfig, BpTrainer, LabelledImages, LossMode, RenderingLoss, WeightLoss,
    WeightPredictor,
};
use raster::{Mesh, RenderParams, Renderer};
use rayon::prelude::*;
use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use trainkit::{ImageSet, LoopOptions, TrainError, TrainSummary};

impl ImageSet for Dataset {
    fn len(&self) -> usize {
        self.manifest.frames
    }
    fn size(&self) -> usize {
        self.manifest.view.size
    }
    fn read_rgb(&self, index: usize) -> Result<Vec<u8>, TrainError> {
        self.image(index).map_err(|e| TrainError::Data(format!("{e:#}")))
    }
    fn provenance(&self) -> Option<String> {
        Some(rig_provenance(&self.manifest.rig, &self.manifest.rig_hash))
    }
    fn view(&self) -> Option<String> {
        Some(Dataset::view(self).to_string())
    }
}

/// How checkpoints name the rig their training images were rendered from: `NAME@HASH`
/// ([`crate::dataset::rig_hash`]).
pub fn rig_provenance(name: &str, hash: &str) -> String {
    format!("{name}@{hash}")
}

/// Errors unless `recorded` (a checkpoint's provenance, if it has one) is `rig`.
fn check_trained_on(recorded: Option<&str>, rig: &Rig, what: &str, checkpoint: &Path) -> Result<()> {
    let Some(recorded) = recorded else { return Ok(()) };
    let hash = crate::dataset::rig_hash(rig);
    if recorded.rsplit('@').next() != Some(hash.as_str()) {
        fail!(
            Mismatch,
            "{} was trained on {what} rig {recorded}, not on {} ({}): train it for these rigs",
            checkpoint.display(),
            rig.name(),
            rig_provenance(rig.name(), &hash)
        );
    }
    Ok(())
}

/// Errors unless `recorded` (a checkpoint's view of its training images, if it has one) reads
/// as `view`, the view retargeting renders in.
fn check_view(recorded: Option<&str>, view: &View, what: &str, checkpoint: &Path) -> Result<()> {
    match recorded {
        Some(recorded) if recorded.parse::<View>().map(View::unjittered).ok() != Some(view.unjittered()) => {
            fail!(Mismatch,
            "{} was trained on {what} images rendered as {recorded}, but retargeting renders {view}: the \
             networks only read images made the way their training images were (eval --no-shadows for \
             datasets rendered without shadows; otherwise retrain)",
            checkpoint.display(),
        )
        }
        _ => Ok(()),
    }
}

impl LabelledImages for Dataset {
    fn shape_count(&self) -> usize {
        self.manifest.shapes.len()
    }
    fn weights(&self, index: usize) -> Result<Vec<f32>, TrainError> {
        Dataset::weights(self, index).map_err(|e| TrainError::Data(format!("{e:#}")))
    }
}

thread_local! {
    static RENDERER: RefCell<Renderer> = RefCell::new(Renderer::new());
}

/// Renders through `view` with this thread's renderer (one per worker, reused).
pub(crate) fn render_in(view: &RigView, weights: &[f32], params: Option<&RenderParams>) -> Result<Vec<u8>> {
    RENDERER.with(|r| view.render(&mut r.borrow_mut(), weights, params))
}

/// BPNet's rendering loss through our rasterizer and the rig's adjoint.
pub struct RasterRenderingLoss<'a> {
    rig: &'a Rig,
    dataset: &'a Dataset,
    view: RigView<'a>,
}

impl<'a> RasterRenderingLoss<'a> {
    /// For samples of `dataset`, which must have been rendered from `rig`.
    pub fn new(rig: &'a Rig, dataset: &'a Dataset) -> Result<Self> {
        dataset.check_rig(rig)?;
        Ok(Self { rig, dataset, view: dataset.view().on(rig) })
    }

    fn sample_params(&self, sample: usize) -> Result<RenderParams, TrainError> {
        self.dataset.params(sample).map_err(|e| TrainError::Data(format!("{e:#}")))
    }

    /// `L_r = mean |I − R(V(w), p)|` over pixels and channels, and `dL_r/dw`.
    pub fn evaluate(&self, sample: usize, weights: &[f32]) -> Result<(f64, Vec<f32>), TrainError> {
        let params = self.sample_params(sample)?;
        let target = self.dataset.read_rgb(sample)?;
        render_l1_and_gradient(self.rig, &self.view, Some(&params), &target, weights)
            .map_err(|e| TrainError::Data(format!("rendering loss, sample {sample}: {e:#}")))
    }
}

/// `mean |I − R(V(w), p)|` over pixels and channels of `view`'s render of `rig` at `weights`
/// against the RGB bytes `image` (decoded by the view's encoding), and its gradient with respect
/// to the weights.
pub fn render_l1_and_gradient(
    rig: &Rig,
    view: &RigView,
    params: Option<&RenderParams>,
    image: &[u8],
    weights: &[f32],
) -> Result<(f64, Vec<f32>)> {
    let settings = view.settings();
    if image.len() != settings.width * settings.height * 3 {
        fail!(
            Mismatch,
            "the image has {} bytes, the view renders {}×{} RGB",
            image.len(),
            settings.width,
            settings.height
        );
    }
    let encoding = view.view().encoding;
    render_loss_and_gradient(rig, view, params, weights, |color| {
        let n = (color.len() * 3) as f64;
        let mut loss = 0.0f64;
        let grad = color
            .iter()
            .enumerate()
            .map(|(p, c)| {
                let mut g = [0.0f32; 3];
                for ch in 0..3 {
                    let d = c[ch] - encoding.decode(image[p * 3 + ch]);
                    loss += d.abs() as f64;
                    g[ch] = (d.signum() * (d != 0.0) as i32 as f32) / n as f32;
                }
                glam::Vec3::from(g)
            })
            .collect();
        (loss / n, grad)
    })
}

/// An image loss of `view`'s render of `rig` at `weights` and its gradient with respect to the
/// weights: `loss` maps the render's linear colours (row major) to its value and its gradient
/// per pixel; the renderer's backward pass and the rig's adjoint carry that to the weights. Runs
/// on this thread's renderer.
pub fn render_loss_and_gradient(
    rig: &Rig,
    view: &RigView,
    params: Option<&RenderParams>,
    weights: &[f32],
    loss: impl FnOnce(&[glam::Vec3]) -> (f64, Vec<glam::Vec3>),
) -> Result<(f64, Vec<f32>)> {
    let scene = view.scene(params);
    let positions = rig.evaluate(weights)?;
    let mesh = Mesh::new(&positions, rig.triangles());
    RENDERER.with(|cell| {
        let mut renderer = cell.borrow_mut();
        let (frame, tape) = renderer.render_differentiable(&mesh, &scene, view.settings())?;
        let (value, grad_color) = loss(&frame.color);
        let grads = tape.backward(&mesh, &grad_color)?;
        renderer.recycle(tape);
        Ok((value, rig.adjoint(&grads.positions)?))
    })
}

impl RenderingLoss for RasterRenderingLoss<'_> {
    fn loss_and_gradient(&self, sample: usize, weights: &[f32]) -> Result<(f64, Vec<f32>), TrainError> {
        self.evaluate(sample, weights)
    }

    fn preview(&self, sample: usize, weights: &[f32]) -> Result<Option<Vec<u8>>, TrainError> {
        render_in(&self.view, weights, Some(&self.sample_params(sample)?))
            .map(Some)
            .map_err(|e| TrainError::Data(format!("{e:#}")))
    }
}

/// Sizes and step counts of a pipeline run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scale {
    /// Preset name.
    pub name: String,
    /// Image side.
    pub size: usize,
    /// Frames of ReenactNet's pair of datasets (sparse sampled poses).
    pub frames: usize,
    /// Frames of the BPNets' datasets (performance-like poses, [`PoseMixture::performance`]).
    pub bpnet_frames: usize,
    /// ReenactNet widths and latent.
    pub reenact_channels: Vec<usize>,
    /// ReenactNet bottleneck.
    pub reenact_latent: usize,
    /// ReenactNet steps (batch 16 + 16).
    pub reenact_steps: u64,
    /// BPNet widths.
    pub bpnet_channels: Vec<usize>,
    /// BPNet hidden width.
    pub bpnet_hidden: usize,
    /// BPNet steps (batch 5).
    pub bpnet_steps: u64,
    /// ReenactNet batch per identity.
    pub reenact_batch: usize,
    /// BPNet batch (the paper's 5 at `paper` scale; the demo's shorter run learns the sparse
    /// weights only with larger batches).
    pub bpnet_batch: usize,
    /// Adam learning rate of both networks (the paper's 3e-4 at `paper` scale; the shorter
    /// runs use a larger one).
    pub learning_rate: f64,
}

impl Scale {
    /// 32², tiny nets, a few steps: the end-to-end test.
    pub fn tiny() -> Self {
        Self {
            name: "tiny".into(),
            size: 32,
            frames: 64,
            // Unlike `frames`, so a checkpoint's image count tells which set it learned from.
            bpnet_frames: 48,
            reenact_channels: vec![8, 16, 32],
            reenact_latent: 32,
            reenact_steps: 6,
            bpnet_channels: vec![8, 16, 32],
            bpnet_hidden: 32,
            bpnet_steps: 6,
            bpnet_batch: 4,
            reenact_batch: 8,
            learning_rate: 1e-3,
        }
    }

    /// 64², small nets: the README's demo, ≤ 15 minutes on 2 cores.
    pub fn demo() -> Self {
        Self {
            name: "demo".into(),
            size: 64,
            frames: 1500,
            bpnet_frames: 5000,
            reenact_channels: vec![16, 32, 64, 128],
            reenact_latent: 256,
            reenact_steps: 1200,
            bpnet_channels: vec![16, 32, 64, 128],
            bpnet_hidden: 256,
            bpnet_steps: 2000,
            bpnet_batch: 16,
            reenact_batch: 16,
            learning_rate: 1e-3,
        }
    }

    /// 128², the paper's ReenactNet widths, 16 / 8 epochs over 3,000 frames.
    pub fn paper() -> Self {
        Self {
            name: "paper".into(),
            size: 128,
            frames: 3000,
            bpnet_frames: 3000,
            reenact_channels: vec![32, 64, 128, 256],
            reenact_latent: 512,
            reenact_steps: 16 * 3000 / 16,
            bpnet_channels: vec![32, 64, 128, 256],
            bpnet_hidden: 256,
            bpnet_steps: 8 * 3000 / 5,
            bpnet_batch: 5,
            reenact_batch: 16,
            learning_rate: 3e-4,
        }
    }

    /// By name.
    pub fn named(name: &str) -> Result<Self> {
        match name {
            "tiny" => Ok(Self::tiny()),
            "demo" => Ok(Self::demo()),
            "paper" => Ok(Self::paper()),
            other => fail!(Settings, "quality {other:?}: expected tiny, demo or paper"),
        }
    }

    /// ReenactNet training settings.
    pub fn reenact_config(&self, seed: u64) -> ReenactTrainConfig {
        ReenactTrainConfig {
            network: ReenactNetConfig {
                image_size: self.size,
                channels: self.reenact_channels.clone(),
                latent: self.reenact_latent,
                leaky_slope: 0.05,
                source_alignment: None,
                patch_size: None,
            },
            recon: autoenc::ReconLoss::L1,
            latent_match: 0.0,
            align_source: false,
            expression_focus: 0.0,
            batch: self.reenact_batch,
            learning_rate: self.learning_rate,
            seed,
        }
    }

    /// BPNet training settings for `rig`.
    pub fn bpnet_config(&self, rig: &Rig, mode: LossMode, seed: u64) -> BpTrainConfig {
        let mut config = BpTrainConfig::new(rig.shape_names().map(str::to_string).collect());
        config.network = BpNetConfig {
            image_size: self.size,
            channels: self.bpnet_channels.clone(),
            hidden: self.bpnet_hidden,
            outputs: rig.shape_count(),
            leaky_slope: 0.05,
            patch_size: None,
        };
        config.mode = mode;
        config.seed = seed;
        config.learning_rate = self.learning_rate;
        config.batch = self.bpnet_batch;
        config
    }
}

/// Options shared by training runs.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Continue from an existing checkpoint.
    pub resume: bool,
    /// Where datasets and training report progress (none: silent).
    pub progress: trainkit::ProgressSink,
    /// Set on Ctrl-C.
    pub stop: Option<Arc<AtomicBool>>,
}

impl RunOptions {
    /// The training loop's options; a run of zero steps is refused (it would write an
    /// untrained checkpoint).
    fn loop_options(&self, dir: &Path, steps: u64, title: &str) -> Result<LoopOptions> {
        if steps == 0 {
            fail!(
                Settings,
                "a training run needs at least one step (--steps 0 would write an untrained checkpoint)"
            );
        }
        Ok(LoopOptions {
            resume: self.resume,
            progress: self.progress.clone(),
            stop: self.stop.clone(),
            title: title.into(),
            checkpoint_every: 250,
            sample_every: 250,
            ..LoopOptions::new(dir, steps)
        })
    }

    /// Builds (or resumes) the dataset `name` of `rig` in `dir`, reporting its frames, then
    /// opens it; Ctrl-C stops it after the current chunk.
    pub fn build_dataset(
        &self,
        rig: &Rig,
        source: &FrameSource,
        spec: &DatasetSpec,
        dir: &Path,
        name: &str,
    ) -> Result<Dataset> {
        let bar =
            trainkit::Reporter::start(&self.progress, &format!("dataset {name}"), spec.frames as u64, 0);
        build(rig, source, spec, dir, self.stop.as_deref(), |done, _| bar.update(done as u64, ""))
            .with_context(|| format!("dataset {}", dir.display()))?;
        drop(bar);
        Dataset::open(dir)
    }
}

/// Trains ReenactNet on a source and a target dataset into `dir`.
pub fn train_reenact(
    source: &Dataset,
    target: &Dataset,
    config: ReenactTrainConfig,
    steps: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<TrainSummary> {
    let options = run.loop_options(dir, steps, "ReenactNet L1 reconstruction")?;
    // Retargeting renders both rigs in one view: the networks must learn both in it. Patches
    // pair a region of each rig, each rig's own box.
    let (s, t) = (source.view().unjittered(), target.view().unjittered());
    if s.whole() != t.whole() || s.window.is_some() != t.window.is_some() {
        fail!(Mismatch, "the source dataset is {s}, the target's {t}: render both in one view");
    }
    let device = trainkit::training_device();
    let mut trainer = ReenactTrainer::new(config, source, target, &device)?;
    Ok(trainer.run(&options)?)
}

/// [`train_reenact`] of a network with a patch branch (`config.network.patch_size`): `patches`
/// are the source's and the target's patch datasets of one region (each rig's own box), built
/// from the same poses, seed and frames as `source` and `target` — checked, since the patch
/// branch learns frame `i`'s patch from frame `i`'s whole-face code.
pub fn train_reenact_with_patches(
    source: &Dataset,
    target: &Dataset,
    patches: [&Dataset; 2],
    config: ReenactTrainConfig,
    steps: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<TrainSummary> {
    let options = run.loop_options(dir, steps, "ReenactNet L1 reconstruction, whole face and patches")?;
    let (s, t) = (source.view().unjittered(), target.view().unjittered());
    if s != t || s.window.is_some() {
        fail!(Mismatch, "the source dataset is {s}, the target's {t}: render both whole frames in one view");
    }
    for (name, whole, patch) in [("source", source, patches[0]), ("target", target, patches[1])] {
        let (w, p) = (&whole.manifest, &patch.manifest);
        if patch.view().window.is_none() {
            fail!(Mismatch, "the {name} patch dataset is {}, not a patch of the frame", patch.view());
        }
        let same_frames = w.rig_hash == p.rig_hash
            && w.frames == p.frames
            && w.seed == p.seed
            && w.source == p.source
            && patch.view().whole() == View { size: p.view.size, ..w.view };
        let last = w.frames.saturating_sub(1);
        let same_poses = same_frames
            && [0, last / 2, last].iter().try_fold(true, |same, &i| {
                Ok::<_, crate::Error>(same && whole.weights(i)? == patch.weights(i)?)
            })?;
        if !same_poses {
            fail!(
                Mismatch,
                "the {name} patches ({} frames of {}, seed {}, {}) are not the whole-face dataset's frames \
                 ({} frames of {}, seed {}, {}): build both from one frame source and seed",
                p.frames,
                p.rig,
                p.seed,
                p.source,
                w.frames,
                w.rig,
                w.seed,
                w.source
            );
        }
    }
    let device = trainkit::training_device();
    let mut trainer =
        ReenactTrainer::with_patches(config, source, target, [patches[0], patches[1]], &device)?;
    Ok(trainer.run(&options)?)
}

/// Trains BPNet for `rig` on `dataset` into `dir`.
pub fn train_bpnet(
    rig: &Rig,
    dataset: &Dataset,
    config: BpTrainConfig,
    steps: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<TrainSummary> {
    let options = run.loop_options(dir, steps, &format!("BPNet ({})", config.mode.name()))?;
    dataset.check_rig(rig)?;
    let device = trainkit::training_device();
    let rendering = RasterRenderingLoss::new(rig, dataset)?;
    let provider: Option<&dyn RenderingLoss> =
        config.mode.renders().then_some(&rendering as &dyn RenderingLoss);
    let mut trainer = with_metric_for(BpTrainer::new(config, dataset, provider, &device)?, rig)?;
    Ok(trainer.run(&options)?)
}

/// The shape metric of [`WeightLoss::Vertex`]: `G_ij` = the mean over `rig`'s vertices of shape
/// `i`'s offset dotted with shape `j`'s, scaled so the mean of its diagonal is 1 (row-major,
/// `K × K`). Offsets are each shape at full weight against the neutral, as the rig evaluates it.
pub fn shape_metric(rig: &Rig) -> Result<Vec<f32>> {
    let (k, n) = (rig.shape_count(), rig.vertex_count());
    let neutral = rig.neutral();
    let mut weights = vec![0.0; k];
    let offsets = (0..k)
        .map(|i| {
            weights[i] = 1.0;
            let moved = rig.evaluate(&weights);
            weights[i] = 0.0;
            Ok(moved?.iter().zip(neutral).map(|(m, o)| [m[0] - o[0], m[1] - o[1], m[2] - o[2]]).collect())
        })
        .collect::<Result<Vec<Vec<[f32; 3]>>>>()?;
    let mut metric = vec![0f64; k * k];
    for i in 0..k {
        for j in i..k {
            let dot: f64 = offsets[i]
                .iter()
                .zip(&offsets[j])
                .map(|(a, b)| (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) as f64)
                .sum();
            metric[i * k + j] = dot / n.max(1) as f64;
            metric[j * k + i] = metric[i * k + j];
        }
    }
    let mean_diagonal = (0..k).map(|i| metric[i * k + i]).sum::<f64>() / k.max(1) as f64;
    if mean_diagonal.is_nan() || mean_diagonal <= 0.0 {
        fail!(Settings, "rig {} has no shape that moves a vertex", rig.name());
    }
    // A shape that moves nothing would leave its output free: give it a small floor.
    let floor = 1e-3 * mean_diagonal;
    for i in 0..k {
        metric[i * k + i] = metric[i * k + i].max(floor);
    }
    Ok(metric.iter().map(|m| (m / mean_diagonal) as f32).collect())
}

/// `trainer` with `rig`'s [`shape_metric`] when its weight loss is [`WeightLoss::Vertex`].
fn with_metric_for<'a>(trainer: BpTrainer<'a>, rig: &Rig) -> Result<BpTrainer<'a>> {
    Ok(match trainer.train_config().weight_loss {
        WeightLoss::Vertex => trainer.with_shape_metric(&shape_metric(rig)?)?,
        _ => trainer,
    })
}

/// [`train_bpnet`] of a network with a patch tower (`config.network.patch_size`): `patches` is
/// `rig`'s dataset of one region's patch (its crop camera) of `dataset`'s frames — the same
/// poses, seed and jitter, so patch `i` is a window of image `i`'s frame (checked: the trainer
/// compares the weights too).
pub fn train_bpnet_with_patches(
    rig: &Rig,
    dataset: &Dataset,
    patches: &Dataset,
    config: BpTrainConfig,
    steps: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<TrainSummary> {
    let options =
        run.loop_options(dir, steps, &format!("BPNet ({}, image and patch)", config.mode.name()))?;
    check_patch_windows(rig, dataset, patches)?;
    let device = trainkit::training_device();
    let (rendering, patch_rendering) =
        (RasterRenderingLoss::new(rig, dataset)?, RasterRenderingLoss::new(rig, patches)?);
    let renders = config.mode.renders();
    let provider = renders.then_some(&rendering as &dyn RenderingLoss);
    let with = bpnet::Patches {
        images: patches,
        rendering: renders.then_some(&patch_rendering as &dyn RenderingLoss),
    };
    let mut trainer =
        with_metric_for(BpTrainer::with_patches(config, dataset, provider, with, &device)?, rig)?;
    Ok(trainer.run(&options)?)
}

/// Errors unless `patches` holds, frame for frame, windows of `dataset`'s frames of `rig`: a
/// patch view of the same view, the same seed and frame count, and at the first, middle and
/// last frame the same pose and rendering parameters (so the same jitter).
fn check_patch_windows(rig: &Rig, dataset: &Dataset, patches: &Dataset) -> Result<()> {
    dataset.check_rig(rig)?;
    patches.check_rig(rig)?;
    let (w, p) = (&dataset.manifest, &patches.manifest);
    let (whole_view, patch_view) = (dataset.view(), patches.view());
    if patch_view.window.is_none() {
        fail!(Mismatch, "the patch dataset is {patch_view}, not a patch of the frame");
    }
    let last = w.frames.saturating_sub(1);
    let same_frames = w.seed == p.seed
        && w.frames == p.frames
        && patch_view.whole() == (View { size: p.view.size, ..whole_view })
        && [0, last / 2, last].iter().try_fold(true, |same, &i| {
            Ok::<_, crate::Error>(
                same && dataset.weights(i)? == patches.weights(i)?
                    && dataset.params(i)?.to_array() == patches.params(i)?.to_array(),
            )
        })?;
    if !same_frames {
        fail!(
            Mismatch,
            "the patches ({} frames of {}, seed {}, {patch_view}) are not windows of the dataset's frames \
             ({} frames, seed {}, {whole_view}): build both from one frame source, seed and jitter",
            p.frames,
            p.source,
            p.seed,
            w.frames,
            w.seed
        );
    }
    Ok(())
}

/// [`train_bpnet_with_patches`] on several `(dataset, its patches)` pairs of `rig` read as one
/// ([`DatasetMix`] each), with the weight loss only, as [`train_bpnet_on_mix`] (a pair may be
/// [`reconstructions`] and [`patch_reconstructions`] of one dataset and its patches).
pub fn train_bpnet_on_mix_with_patches(
    rig: &Rig,
    parts: &[(&Dataset, &Dataset)],
    config: BpTrainConfig,
    steps: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<TrainSummary> {
    if config.mode.renders() {
        fail!(Settings, "a mixture of datasets trains BPNet with the weight loss only (--loss l_w)");
    }
    let options = run.loop_options(
        dir,
        steps,
        &format!("BPNet ({}, image and patch, {} datasets)", config.mode.name(), parts.len()),
    )?;
    for (whole, patches) in parts {
        check_patch_windows(rig, whole, patches)?;
    }
    let wholes: Vec<&Dataset> = parts.iter().map(|p| p.0).collect();
    let patches: Vec<&Dataset> = parts.iter().map(|p| p.1).collect();
    let (wholes, patches) = (DatasetMix::new(&wholes)?, DatasetMix::new(&patches)?);
    let with = bpnet::Patches { images: &patches, rendering: None };
    let trainer = BpTrainer::with_patches(config, &wholes, None, with, &trainkit::training_device())?;
    let mut trainer = with_metric_for(trainer, rig)?;
    Ok(trainer.run(&options)?)
}

/// Trains BPNet for `rig` on several datasets of it read as one ([`DatasetMix`]), with the
/// weight loss only (a mixture may hold images that are not renders, such as
/// [`reconstructions`]).
pub fn train_bpnet_on_mix(
    rig: &Rig,
    parts: &[&Dataset],
    config: BpTrainConfig,
    steps: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<TrainSummary> {
    if config.mode.renders() {
        fail!(Settings, "a mixture of datasets trains BPNet with the weight loss only (--loss l_w)");
    }
    let options =
        run.loop_options(dir, steps, &format!("BPNet ({}, {} datasets)", config.mode.name(), parts.len()))?;
    for part in parts {
        part.check_rig(rig)?;
    }
    let mix = DatasetMix::new(parts)?;
    let mut trainer =
        with_metric_for(BpTrainer::new(config, &mix, None, &trainkit::training_device())?, rig)?;
    Ok(trainer.run(&options)?)
}

/// Datasets of one rig in one view read as one: indices run through the parts in order.
pub struct DatasetMix<'a> {
    parts: Vec<&'a Dataset>,
    /// Index of each part's first frame.
    starts: Vec<usize>,
}

impl<'a> DatasetMix<'a> {
    /// Errors unless every part is of the first part's rig, shapes and view (jitter aside).
    pub fn new(parts: &[&'a Dataset]) -> Result<Self> {
        let Some(first) = parts.first() else { fail!(Settings, "a mixture needs a dataset") };
        let mut starts = Vec::new();
        let mut total = 0;
        for part in parts {
            let (a, b) = (&first.manifest, &part.manifest);
            if (&a.rig_hash, &a.shapes, a.view.unjittered()) != (&b.rig_hash, &b.shapes, b.view.unjittered())
            {
                fail!(
                    Mismatch,
                    "datasets of {} ({}) and {} ({}) do not mix: one rig and one view only",
                    a.rig,
                    a.view,
                    b.rig,
                    b.view
                );
            }
            starts.push(total);
            total += b.frames;
        }
        Ok(Self { parts: parts.to_vec(), starts })
    }

    fn locate(&self, index: usize) -> (&Dataset, usize) {
        let part = self.starts.partition_point(|&s| s <= index) - 1;
        (self.parts[part], index - self.starts[part])
    }
}

impl ImageSet for DatasetMix<'_> {
    fn len(&self) -> usize {
        self.parts.iter().map(|p| p.manifest.frames).sum()
    }
    fn size(&self) -> usize {
        self.parts[0].manifest.view.size
    }
    fn read_rgb(&self, index: usize) -> Result<Vec<u8>, TrainError> {
        let (part, i) = self.locate(index);
        part.read_rgb(i)
    }
    fn provenance(&self) -> Option<String> {
        self.parts[0].provenance()
    }
    fn view(&self) -> Option<String> {
        ImageSet::view(self.parts[0])
    }
}

impl LabelledImages for DatasetMix<'_> {
    fn shape_count(&self) -> usize {
        self.parts[0].manifest.shapes.len()
    }
    fn weights(&self, index: usize) -> Result<Vec<f32>, TrainError> {
        let (part, i) = self.locate(index);
        LabelledImages::weights(part, i)
    }
}

/// The ReenactNet `reenact`, checked to have been trained on `dataset`'s rig as its target and
/// in its view, and the checkpoint's hash (which names the reconstructions it draws).
fn reenactor_of_target(reenact: &Path, dataset: &Dataset) -> Result<(Reenactor, String)> {
    let reenactor = Reenactor::load(reenact, &trainkit::cpu_device())
        .with_context(|| format!("loading {}", reenact.display()))?;
    let [_, trained_target] = reenactor.trained_on();
    let recorded = rig_provenance(&dataset.manifest.rig, &dataset.manifest.rig_hash);
    if trained_target.is_some_and(|t| t != recorded) {
        fail!(
            Mismatch,
            "{} was trained on target rig {}, not on {recorded}",
            reenact.display(),
            trained_target.unwrap_or_default()
        );
    }
    check_view(reenactor.trained_views()[1], &dataset.view(), "target", reenact)?;
    let bytes = std::fs::read(reenact).with_context(|| format!("reading {}", reenact.display()))?;
    Ok((reenactor, crate::dataset::bytes_hash(&bytes)))
}

/// The target decoder's reconstructions `D_t(E(I))` of `dataset` (frames of the ReenactNet's
/// target rig, in its view), written as a dataset in `dir` (resumable): the target's frames as
/// the decoder draws them — the images BPNet reads when it retargets — with their known
/// weights.
pub fn reconstructions(reenact: &Path, dataset: &Dataset, dir: &Path, run: &RunOptions) -> Result<Dataset> {
    let (reenactor, hash) = reenactor_of_target(reenact, dataset)?;
    let how = format!("D_t(E(·)) through ReenactNet {hash}");
    let bar = trainkit::Reporter::start(&run.progress, "reconstructions", dataset.manifest.frames as u64, 0);
    crate::dataset::derive(
        dataset,
        &how,
        dir,
        run.stop.as_deref(),
        |done, _| bar.update(done as u64, ""),
        |_, images| Ok(reenactor.reconstruct_rgb(images, Identity::Target)?),
    )?;
    drop(bar);
    Dataset::open(dir)
}

/// The patch branch's reconstructions `D^p_t(E(I_t))` of `whole`'s frames (target images of
/// the view `reenact` was trained in), stored as a dataset derived from `patches`, the same
/// frames' patches in the branch's view: what a patch BPNet reads, with known weights.
pub fn patch_reconstructions(
    reenact: &Path,
    whole: &Dataset,
    patches: &Dataset,
    dir: &Path,
    run: &RunOptions,
) -> Result<Dataset> {
    let (reenactor, hash) = reenactor_of_target(reenact, whole)?;
    let patch_view = patches.view().to_string();
    if reenactor.trained_patch_views()[1] != Some(patch_view.as_str()) {
        fail!(
            Mismatch,
            "{} draws the patch {}, the patch dataset is {patch_view}",
            reenact.display(),
            reenactor.trained_patch_views()[1].unwrap_or("no patch")
        );
    }
    let rig = whole.manifest.rig.clone();
    let same_rig = patches.manifest.rig_hash == whole.manifest.rig_hash;
    let last = whole.manifest.frames.saturating_sub(1);
    let same_poses = same_rig
        && whole.manifest.frames == patches.manifest.frames
        && [0, last / 2, last].iter().try_fold(true, |same, &i| {
            Ok::<_, crate::Error>(same && whole.weights(i)? == patches.weights(i)?)
        })?;
    if !same_poses {
        fail!(Mismatch, "the patches are not the frames of the {rig} dataset they should reconstruct");
    }
    let how = format!("D^p_t(E(·)) through ReenactNet {hash}");
    let bar =
        trainkit::Reporter::start(&run.progress, "patch reconstructions", patches.manifest.frames as u64, 0);
    crate::dataset::derive(
        patches,
        &how,
        dir,
        run.stop.as_deref(),
        |done, _| bar.update(done as u64, ""),
        |indices, _| {
            let images: Vec<Vec<u8>> = indices.iter().map(|&i| whole.image(i)).collect::<Result<_>>()?;
            Ok(reenactor.reconstruct_patch_rgb(&images, Identity::Target)?)
        },
    )?;
    drop(bar);
    Dataset::open(dir)
}

/// Scores the BPNet trained in `dir` (by [`train_bpnet`] on `train`) on the held-out `test`
/// dataset of the same rig, beside the training set's mean pose and the neutral, and writes the
/// report to `dir/held-out.json` (atomically).
pub fn score_bpnet_held_out(
    rig: &Rig,
    train: &Dataset,
    test: &Dataset,
    dir: &Path,
) -> Result<bpnet::HeldOut> {
    test.check_rig(rig)?;
    let path = dir.join("checkpoint.ckpt");
    let predictor = load_bpnet(&path, rig)?;
    let patches = patches_for(&predictor, rig, test, &path)?
        .map(|p| trainkit::InMemoryImages::new(predictor.patch_size().unwrap_or(0), p))
        .transpose()?;
    let patches = patches.as_ref().map(|p| p as &dyn ImageSet);
    let report = bpnet::held_out(&predictor, test, patches, &bpnet::mean_weights(train)?)?;
    atomicfile::write(&dir.join("held-out.json"), &serde_json::to_vec_pretty(&report)?)?;
    Ok(report)
}

/// `dataset`'s frames of `rig` rendered through `patch_view`, each under its own rendering
/// parameters: the patches a patch dataset of the same frames would hold. `patch_view` must be a
/// window of the dataset's view (its jitter aside: the parameters are the dataset's).
pub fn patches_of(rig: &Rig, dataset: &Dataset, patch_view: &View) -> Result<Vec<Vec<u8>>> {
    dataset.check_rig(rig)?;
    let whole = dataset.view();
    let patch = View { jitter: whole.jitter, ..*patch_view };
    if patch.window.is_none() || (View { size: whole.size, ..patch.whole() }) != whole {
        fail!(
            Mismatch,
            "the patch {patch_view} is not a window of the view of {} ({whole})",
            dataset.dir().display()
        );
    }
    let view = patch.on(rig);
    (0..dataset.manifest.frames)
        .into_par_iter()
        .map(|i| render_in(&view, &dataset.weights(i)?, Some(&dataset.params(i)?)))
        .collect()
}

/// The patch view a BPNet (loaded from `path`) reads beside each image; `None` for a BPNet
/// without a patch tower.
pub(crate) fn patch_view_of(predictor: &WeightPredictor, path: &Path) -> Result<Option<View>> {
    match (predictor.patch_size(), predictor.trained_patch_view()) {
        (None, _) => Ok(None),
        (Some(_), Some(view)) => {
            Ok(Some(view.parse::<View>().with_context(|| format!("{}", path.display()))?))
        }
        (Some(_), None) => fail!(Mismatch, "{} reads patches of an unrecorded view", path.display()),
    }
}

/// The patches a patch BPNet reads beside `dataset`'s frames ([`patches_of`] through the patch
/// view it was trained on); `None` for a BPNet without a patch tower.
fn patches_for(
    predictor: &WeightPredictor,
    rig: &Rig,
    dataset: &Dataset,
    path: &Path,
) -> Result<Option<Vec<Vec<u8>>>> {
    let Some(view) = patch_view_of(predictor, path)? else { return Ok(None) };
    Ok(Some(
        patches_of(rig, dataset, &view).with_context(|| format!("the patches {} reads", path.display()))?,
    ))
}

/// Loads a BPNet checkpoint and checks it predicts `rig`'s shapes; errors name the file.
pub fn load_bpnet(path: &Path, rig: &Rig) -> Result<WeightPredictor> {
    let p = WeightPredictor::load(path, &trainkit::cpu_device())
        .with_context(|| format!("loading {}", path.display()))?;
    check_trained_on(p.trained_on(), rig, "the", path)?;
    p.check_shapes(rig.shape_names(), path)
        .with_context(|| format!("BPNet {} vs rig {}", path.display(), rig.name()))?;
    Ok(p)
}

/// Checkpoints of a trained pipeline (`train reenact`, `train bpnet`).
#[derive(Debug, Clone, Default)]
pub struct TrainedModels {
    /// ReenactNet.
    pub reenact: PathBuf,
    /// BPNet of the target rig, the one retargeting uses.
    pub target_bpnet: PathBuf,
    /// BPNet of the source rig, for the cycle.
    pub source_bpnet: Option<PathBuf>,
    /// Target BPNets trained with other losses, for the ablation (each names its loss).
    pub ablation: Vec<PathBuf>,
    /// A held-out target dataset (`dataset`) the ablation is scored on.
    pub test_data: Option<PathBuf>,
    /// Whether the training datasets were rendered with shadows (retargeting renders match);
    /// `None`: as the checkpoints recorded (shadows for checkpoints that predate it).
    pub shadows: Option<bool>,
}

/// Trained networks and both rigs, ready to retarget.
pub struct NetworkRetargeter<'a> {
    /// Source rig.
    pub source: &'a Rig,
    /// Target rig.
    pub target: &'a Rig,
    /// ReenactNet.
    pub reenactor: Reenactor,
    /// BPNet of the target rig.
    pub target_bpnet: WeightPredictor,
    /// BPNet of the source rig (for the cycle), if trained.
    pub source_bpnet: Option<WeightPredictor>,
    /// The filter over time applied to the calibrated weights ([`Smoothing::DEFAULT`] unless
    /// set).
    pub smoothing: Smoothing,
    /// The target's calibration ([`Profile::default`] unless set: neutral calibration only).
    pub profile: Profile,
    source_view: RigView<'a>,
    target_view: RigView<'a>,
    /// The region patch the target BPNet reads beside each image, drawn by ReenactNet's patch
    /// branch (`None`: the image only).
    target_patch_view: Option<RigView<'a>>,
    /// The source's box of the same region, the patch branch's source view (with
    /// `target_patch_view`): where the cycle is also scored at the patch's resolution.
    source_patch_view: Option<RigView<'a>>,
}

/// What [`NetworkRetargeter::run`] produced.
pub struct NetworkResult {
    /// The target animation (target channel names): BPNet's weights through [`post_process`]
    /// with the retargeter's profile and smoothing.
    pub animation: Animation,
    /// The same after the neutral step only (before smoothing and the profile's channels).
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
    /// for checkpoints that predate recorded views (for others it must agree with them).
    pub fn load(
        source: &'a Rig,
        target: &'a Rig,
        reenact: &Path,
        target_bpnet: &Path,
        source_bpnet: Option<&Path>,
        shadows: Option<bool>,
    ) -> Result<Self> {
        let device = trainkit::cpu_device();
        let reenactor =
            Reenactor::load(reenact, &device).with_context(|| format!("loading {}", reenact.display()))?;
        let [trained_source, trained_target] = reenactor.trained_on();
        check_trained_on(trained_source, source, "source", reenact)?;
        check_trained_on(trained_target, target, "target", reenact)?;
        let load_bp = |path: &Path, rig: &Rig| -> Result<WeightPredictor> {
            let p = load_bpnet(path, rig)?;
            if p.image_size() != reenactor.image_size() {
                fail!(
                    Mismatch,
                    "{} takes {}² images, the ReenactNet {} makes {}²",
                    path.display(),
                    p.image_size(),
                    reenact.display(),
                    reenactor.image_size()
                );
            }
            Ok(p)
        };
        // The view the ReenactNet recorded (checkpoints from before views were recorded: the
        // one every build rendered then, with `shadows`), checked against every network.
        let size = reenactor.image_size();
        let recorded = reenactor.trained_views().into_iter().flatten().next();
        let mut view = match recorded {
            Some(text) => text.parse::<View>().with_context(|| format!("{}", reenact.display()))?,
            None => View::new(size, true),
        };
        view.shadows = shadows.unwrap_or(view.shadows);
        let [source_view, target_view] = reenactor.trained_views();
        check_view(source_view, &view, "source", reenact)?;
        check_view(target_view, &view, "target", reenact)?;
        let target_bpnet_path = target_bpnet;
        let target_bpnet = load_bp(target_bpnet, target)?;
        check_view(target_bpnet.trained_view(), &view, "the target", target_bpnet_path)?;
        let source_bpnet = match source_bpnet {
            Some(path) => {
                let p = load_bp(path, source)?;
                check_view(p.trained_view(), &view, "the source", path)?;
                Some(p)
            }
            None => None,
        };
        // A BPNet that reads a patch reads the one ReenactNet's patch branch draws.
        let target_patch_view = match patch_view_of(&target_bpnet, target_bpnet_path)? {
            None => None,
            Some(patch) => {
                if reenactor.trained_patch_views()[1] != target_bpnet.trained_patch_view() {
                    fail!(
                        Mismatch,
                        "{} reads the patch {patch}, the ReenactNet {} draws {}",
                        target_bpnet_path.display(),
                        reenact.display(),
                        reenactor.trained_patch_views()[1].unwrap_or("no patch")
                    );
                }
                Some(patch.on(target))
            }
        };
        let source_patch_view = match (&target_patch_view, reenactor.trained_patch_views()[0]) {
            (None, _) => None,
            (Some(_), Some(patch)) => {
                Some(patch.parse::<View>().with_context(|| format!("{}", reenact.display()))?.on(source))
            }
            (Some(_), None) => {
                fail!(Mismatch, "{} draws a target patch but records no source patch view", reenact.display())
            }
        };
        let (source_view, target_view) = (view.on(source), view.on(target));
        Ok(Self {
            source,
            target,
            reenactor,
            target_bpnet,
            source_bpnet,
            smoothing: Smoothing::DEFAULT,
            profile: Profile::default(),
            source_view,
            target_view,
            target_patch_view,
            source_patch_view,
        })
    }

    fn render_all(frames: &[Vec<f32>], view: &RigView) -> Result<Vec<Vec<u8>>> {
        frames.par_iter().map(|w| render_in(view, w, None)).collect()
    }

    fn translate(&self, images: &[Vec<u8>], to: Identity) -> Result<Vec<Vec<u8>>> {
        Ok(self.reenactor.translate_rgb(images, to)?)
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

    /// The patch branch's reenacted target patches of source renders, when the target BPNet
    /// reads patches.
    fn reenact_patches(&self, source_images: &[Vec<u8>]) -> Result<Option<Vec<Vec<u8>>>> {
        match self.target_patch_view {
            Some(_) => Ok(Some(self.reenactor.translate_patch_rgb(source_images, Identity::Target)?)),
            None => Ok(None),
        }
    }

    /// The target's renders of `animation` in the patch view the target BPNet reads (`None`
    /// for a BPNet without a patch tower).
    pub fn render_target_patches(&self, animation: &Animation) -> Result<Option<Vec<Vec<u8>>>> {
        let Some(view) = &self.target_patch_view else { return Ok(None) };
        let frames = frames_of(animation);
        Ok(Some(Self::render_all(&frames, view)?))
    }

    /// Retargets `animation` (already on the source rig's channels), with the chain's
    /// intermediate images and each post-processing stage ([`Retargeter::retarget`] is its
    /// final animation).
    pub fn run(&self, animation: &Animation) -> Result<NetworkResult> {
        if animation.channels().len() != self.source.shape_count() {
            fail!(
                "the animation has {} channels, the source rig {} shapes",
                animation.channels().len(),
                self.source.shape_count()
            );
        }
        let started = std::time::Instant::now();
        let frames = frames_of(animation);
        let source_images = Self::render_all(&frames, &self.source_view)?;
        let reenacted = self.translate(&source_images, Identity::Target)?;
        let reenacted_patches = self.reenact_patches(&source_images)?;
        let weights = Self::predict(&self.target_bpnet, &reenacted, reenacted_patches.as_deref())?.concat();
        let names: Vec<String> = self.target.shape_names().map(str::to_string).collect();
        let uncalibrated = animation.with_channels(names, weights)?;
        let (unsmoothed, animation) =
            post_process(&uncalibrated, &self.neutral_weights()?, &self.profile, self.smoothing)?;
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
    pub fn cycle(&self, animation: &Animation, forward: &NetworkResult) -> Result<Cycle> {
        let Some(source_bp) = &self.source_bpnet else {
            fail!(Settings, "the cycle needs a BPNet for the source rig")
        };
        let target_images = self.render_target(&forward.animation)?;
        let back = self.translate(&target_images, Identity::Source)?;
        let weights = Self::predict(source_bp, &back, None)?;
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
    pub fn cycle_neutral_reference(&self, animation: &Animation, forward: &NetworkResult) -> Result<Cycle> {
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
        let size = self.reenactor.image_size();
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
    /// expression one code on both rigs?
    pub fn latent_against_truth(
        &self,
        forward: &NetworkResult,
        truth_renders: &[Vec<u8>],
    ) -> Result<LatentAgreement> {
        let source = self.reenactor.encode_rgb(&forward.source_images, Identity::Source)?;
        let target = self.reenactor.encode_rgb(truth_renders, Identity::Target)?;
        Ok(latent_agreement(&source, &target))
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
        let weights = Self::predict(&self.target_bpnet, truth_renders, patches.as_deref())?;
        let names = self.target.shape_names().map(str::to_string).collect();
        Ok(Animation::new(names, truth.frame_rate(), weights.concat())?)
    }
}

impl NetworkRetargeter<'_> {
    /// Writes a preview of `result` (from [`Self::run`] on `take`): a `.gif` / `.mp4` of the
    /// whole take (source | target, [`crate::ANIMATED_PREVIEW_SIZE`] per face), or a still strip
    /// of the most active frames (source render | reenacted image | target at BPNet's weights |
    /// the reenacted patch, if BPNet reads one; network-sized). Returns the frames of an
    /// animated preview.
    pub fn write_preview(
        &self,
        take: &Animation,
        result: &NetworkResult,
        path: &Path,
    ) -> Result<Option<u64>> {
        if crate::preview_is_animated(path)? {
            let columns = [(self.source, take), (self.target, &result.animation)];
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
                        .map(|p| nearest_resampled(&p[f], side, self.reenactor.image_size())),
                );
                row
            })
            .collect();
        trainkit::write_grid(&rows, self.reenactor.image_size(), path)?;
        Ok(None)
    }
}

impl Retargeter for NetworkRetargeter<'_> {
    fn name(&self) -> String {
        crate::method::OURS.into()
    }

    fn retarget(&self, take: &Animation) -> Result<Animation> {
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

/// What retargeting does to BPNet's weights `raw`, in order: [`calibrate_to_neutral`] against
/// `neutral` (what the chain gives for the source's neutral frame) if the profile asks for it
/// (the default does), the filter over time, then the profile's channel calibrations. Returns
/// `(after the neutral step, the whole)`.
pub fn post_process(
    raw: &Animation,
    neutral: &[f32],
    profile: &Profile,
    smoothing: Smoothing,
) -> Result<(Animation, Animation)> {
    let calibrated =
        if profile.neutral_calibration { calibrated_to_neutral(raw, neutral)? } else { raw.clone() };
    let done = profile.apply(&smoothing.apply(&calibrated)?)?;
    Ok((calibrated, done))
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
        Ok(self.neutral_check()?.ours_weights)
    }

    /// [`NeutralCheck`] of these networks.
    pub fn neutral_check(&self) -> Result<NeutralCheck> {
        let source_neutral = Self::neutral_render(&self.source_view)?;
        let target_neutral = Self::neutral_render(&self.target_view)?;
        let reenacted = self.translate(std::slice::from_ref(&source_neutral), Identity::Target)?;
        let both = [target_neutral.clone(), reenacted[0].clone()];
        let patches = match &self.target_patch_view {
            Some(view) => {
                let reenacted =
                    self.reenact_patches(std::slice::from_ref(&source_neutral))?.unwrap_or_default();
                Some([vec![Self::neutral_render(view)?], reenacted].concat())
            }
            None => None,
        };
        let weights = Self::predict(&self.target_bpnet, &both, patches.as_deref())?;
        let names: Vec<&str> = self.target.shape_names().collect();
        let stats = |w: &[f32]| {
            let mean = w.iter().sum::<f32>() / w.len().max(1) as f32;
            let (i, max) =
                w.iter().copied().enumerate().fold((0, 0.0f32), |a, (i, v)| if v > a.1 { (i, v) } else { a });
            (mean, (max, names.get(i).map(|n| n.to_string()).unwrap_or_default()))
        };
        let (bpnet_mean, bpnet_max) = stats(&weights[0]);
        let (ours_mean, ours_max) = stats(&weights[1]);
        let reenacted_mae =
            image_agreement(&reenacted, &[target_neutral], self.reenactor.image_size(), None)?.mae;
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

/// How well the shared latent pairs the rigs, on frames whose correspondence is known (the
/// source's renders and the target's ground-truth renders of the same frames).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LatentAgreement {
    /// `mean_i |E(I_s,i) − E(I_t,i)|²` over the target codes' spread `mean_i |E(I_t,i) − mean|²`:
    /// 0 when each frame's two renders get one code, as the method assumes.
    pub paired: f64,
    /// The same over every (source frame, target frame) pair: what codes that share no
    /// expression score (2 for two sets drawn from one distribution, more when they sit apart).
    pub unpaired: f64,
}

/// [`LatentAgreement`] of per-frame codes `source[i]`, `target[i]` (equal lengths and widths).
pub fn latent_agreement(source: &[Vec<f32>], target: &[Vec<f32>]) -> LatentAgreement {
    let n = target.len().max(1) as f64;
    let width = target.first().map_or(0, Vec::len);
    let mean_of = |codes: &[Vec<f32>]| -> Vec<f64> {
        (0..width).map(|d| codes.iter().map(|z| z[d] as f64).sum::<f64>() / n).collect()
    };
    let distance =
        |a: &[f32], b: &[f32]| -> f64 { a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum() };
    let (mean_s, mean_t) = (mean_of(source), mean_of(target));
    let spread_of = |codes: &[Vec<f32>], mean: &[f64]| -> f64 {
        codes
            .iter()
            .map(|z| z.iter().zip(mean).map(|(x, m)| (*x as f64 - m).powi(2)).sum::<f64>())
            .sum::<f64>()
            / n
    };
    let (spread_s, spread_t) = (spread_of(source, &mean_s), spread_of(target, &mean_t));
    let paired = source.iter().zip(target).map(|(a, b)| distance(a, b)).sum::<f64>() / n;
    // mean over all (i, j) of |s_i − t_j|² = spread_s + spread_t + |mean_s − mean_t|².
    let offset: f64 = mean_s.iter().zip(&mean_t).map(|(a, b)| (a - b).powi(2)).sum();
    let scale = spread_t.max(f64::MIN_POSITIVE);
    LatentAgreement { paired: paired / scale, unpaired: (spread_s + spread_t + offset) / scale }
}

/// Per image, the pixels where it differs from `neutral` (any channel by more than 2/255): where
/// the expression shows. Whole-frame scores are dominated by pixels every frame shares
/// (background, forehead), so a collapsed network scores nearly as well as a working one there;
/// in this region it cannot.
fn differs_from(images: &[Vec<u8>], neutral: &[u8]) -> Vec<Vec<bool>> {
    images
        .iter()
        .map(|image| {
            image
                .chunks(3)
                .zip(neutral.chunks(3))
                .map(|(a, b)| a.iter().zip(b).any(|(x, y)| x.abs_diff(*y) > 2))
                .collect()
        })
        .collect()
}

/// What [`NetworkRetargeter::cycle`] measures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cycle {
    /// On the whole face, in the retargeting view.
    pub whole: ImageAgreement,
    /// In the source's patch view, for a patch model.
    pub patch: Option<ImageAgreement>,
}

/// An animation's frames as weight vectors.
fn frames_of(animation: &Animation) -> Vec<Vec<f32>> {
    (0..animation.frame_count()).map(|f| animation.frame(f).to_vec()).collect()
}

/// Frame-averaged agreement of paired RGB byte images (data range 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageAgreement {
    /// Mean absolute error.
    pub mae: f64,
    /// PSNR in dB (a frame of identical images counts as 100 dB).
    pub psnr: f64,
    /// SSIM, Wang et al. 2004 preset.
    pub ssim: f64,
    /// MAE inside each frame's region (when regions were given), averaged over frames whose
    /// region is not empty; `None` without regions or when every region is empty.
    pub region_mae: Option<f64>,
}

/// MAE, PSNR and SSIM of paired RGB byte images, averaged over frames; with `regions` (one
/// pixel mask per frame) also the MAE inside them.
pub fn image_agreement(
    a: &[Vec<u8>],
    b: &[Vec<u8>],
    size: usize,
    regions: Option<&[Vec<bool>]>,
) -> Result<ImageAgreement> {
    let (mut mae, mut psnr, mut ssim, mut region_sum, mut region_frames) = (0.0, 0.0, 0.0, 0.0, 0usize);
    for (f, (x, y)) in a.iter().zip(b).enumerate() {
        let fx: Vec<f32> = x.iter().map(|v| *v as f32 / 255.0).collect();
        let fy: Vec<f32> = y.iter().map(|v| *v as f32 / 255.0).collect();
        let (ix, iy) = (metrics::Image::new(&fx, size, size, 3)?, metrics::Image::new(&fy, size, size, 3)?);
        mae += metrics::mae(&ix, &iy, None)?;
        psnr += metrics::psnr(&ix, &iy, 1.0, None)?.min(100.0);
        ssim += metrics::ssim(&ix, &iy, &metrics::SsimConfig::wang2004(1.0), None)?;
        if let Some(region) = regions.and_then(|r| r.get(f)).filter(|r| r.iter().any(|&c| c)) {
            region_sum += metrics::mae(&ix, &iy, Some(&metrics::Mask::new(region, size, size)?))?;
            region_frames += 1;
        }
    }
    let n = a.len().max(1) as f64;
    Ok(ImageAgreement {
        mae: mae / n,
        psnr: psnr / n,
        ssim: ssim / n,
        region_mae: (region_frames > 0).then(|| region_sum / region_frames as f64),
    })
}

/// Figures of the learned pipeline in one run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NetworkFigures {
    /// The scale used.
    pub scale: Scale,
    /// The region also read at a patch's resolution, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub patch: Option<PatchRecipe>,
    /// Cycle consistency source → target → source: mean MAE of renders.
    pub cycle_mae: f64,
    /// Cycle consistency: mean SSIM of renders.
    pub cycle_ssim: f64,
    /// The cycle's neutral-pose reference `(MAE, SSIM)`: what always returning the neutral scores.
    pub cycle_neutral: (f64, f64),
    /// MAE where the source's expression shows `(cycle, neutral-pose reference)`.
    pub cycle_region: (f64, f64),
    /// ReenactNet alone where the target's expression shows `(reenacted images, the target's
    /// neutral render)` against the ground-truth target renders; `None` without a ground truth.
    pub reenactment_region: Option<(f64, f64)>,
    /// Retargeting throughput (render + reenact + predict), frames/s.
    pub retarget_fps: f64,
    /// BPNet ablation on held-out target renders: `(mode, PSNR dB, SSIM)`.
    pub ablation: Vec<(String, f64, f64)>,
    /// Seconds spent per stage: datasets, ReenactNet, BPNets, retarget + evaluation.
    pub stage_seconds: Vec<(String, f64)>,
    /// Final training losses per network: `(name, first total, last total)`.
    pub losses: Vec<(String, f64, f64)>,
}

/// A rig and the expression space its training poses are sampled from.
#[derive(Clone, Copy)]
pub struct RigWithSpace<'a> {
    /// The rig.
    pub rig: &'a Rig,
    /// Its expression space.
    pub space: &'a blendshape::ExpressionSpace,
}

/// The learned pipeline trained by [`train_networks`].
pub struct TrainedNetworks {
    /// Checkpoints and the held-out dataset, ready for [`crate::eval::evaluate`].
    pub models: TrainedModels,
    /// The scale trained at.
    pub scale: Scale,
    /// The region also read at a patch's resolution, if any.
    pub patch: Option<PatchRecipe>,
    /// Seconds spent per stage: datasets, ReenactNet, BPNets.
    pub stage_seconds: Vec<(String, f64)>,
    /// Training losses per network: `(name, first total, last total)`.
    pub losses: Vec<(String, f64, f64)>,
}

impl TrainedNetworks {
    /// A Markdown section with the training figures.
    pub fn markdown(&self) -> String {
        let mut md = format!(
            "\n### Training ({} scale, {}², {} frames per rig for ReenactNet, {} for the BPNets{})\n\n| network | first loss | last loss |\n|---|---|---|\n",
            self.scale.name,
            self.scale.size,
            self.scale.frames,
            self.scale.bpnet_frames,
            self.patch.map(|p| format!("; the {} also read at a {}² patch, `regions.png`", p.part, p.side)).unwrap_or_default()
        );
        for (name, first, last) in &self.losses {
            md.push_str(&format!("| {name} | {first:.5} | {last:.5} |\n"));
        }
        md.push_str(
            "\nCheckpoints, `loss.csv` and sample strips: `models/*/`.\n\n| stage | seconds |\n|---|---|\n",
        );
        for (stage, secs) in &self.stage_seconds {
            md.push_str(&format!("| {stage} | {secs:.1} |\n"));
        }
        md
    }
}

/// Builds datasets for both rigs (and a held-out target set), trains ReenactNet, the target
/// BPNet (`L_w`, the retargeting reader), the source BPNet (for the cycle) and the ablation's
/// other two target BPNets. ReenactNet learns from a short run on each rig's sparse sampled
/// poses under the same jitter, with the source registered onto the target's layout; the BPNets
/// from the performance-like poses `fit` uses. With a `patch` (read at the scale's image side),
/// every dataset but the source BPNet's and the held-out set also has the part's patches of the
/// same frames (each rig's own box; `out/regions.png` draws them), ReenactNet gains the patch
/// branch, the ablation's BPNets read the patch beside the face, and the takes are read by a
/// sixth BPNet, trained as `fit`'s patch reader on the target's renders and on ReenactNet's
/// reconstructions of its frames. Everything goes under `out/data` and `out/models`; with
/// `run.resume` a rerun reuses what is complete and finishes what is not.
pub fn train_networks(
    source: RigWithSpace,
    target: RigWithSpace,
    scale: &Scale,
    patch: Option<FacialPart>,
    seed: u64,
    out: &Path,
    run: &RunOptions,
) -> Result<TrainedNetworks> {
    let (source, source_space, target, target_space) = (source.rig, source.space, target.rig, target.space);
    let mut stages = Vec::new();
    let mut clock = std::time::Instant::now();
    let mut lap = |name: &str, stages: &mut Vec<(String, f64)>| {
        stages.push((name.to_string(), clock.elapsed().as_secs_f64()));
        clock = std::time::Instant::now();
    };
    let data = out.join("data");
    let models = out.join("models");
    let whole = View::new(scale.size, true);
    let patch = patch.map(|part| PatchRecipe { part, side: scale.size });
    let patch_size = patch.map(|p| p.side);
    let patch_views =
        patch.map(|p| p.paired_views([source, target], &whole, &out.join("regions.png"))).transpose()?;
    let make_in = |view: View, rig: &Rig, frames: &FrameSource, name: &str, count: usize, seed: u64| {
        let spec = DatasetSpec { frames: count, seed, view: view.with_jitter(Default::default()) };
        run.build_dataset(rig, frames, &spec, &data.join(name), name)
    };
    let make = |rig: &Rig, frames: &FrameSource, name: &str, count: usize, seed: u64| {
        make_in(whole, rig, frames, name, count, seed)
    };
    let sampled = |space: &blendshape::ExpressionSpace| FrameSource::Sampled(space.clone());
    let performance =
        |space: &blendshape::ExpressionSpace| FrameSource::Mixture(space.clone(), PoseMixture::performance());
    // One seed for each pair of sets: they share the camera and light jitter of each frame, and
    // a patch set holds windows of its whole-frame set's frames.
    let source_data = make(source, &sampled(source_space), "source", scale.frames, seed)?;
    let target_data = make(target, &sampled(target_space), "target", scale.frames, seed)?;
    let test_frames = (scale.frames / 5).clamp(8, 200);
    make(target, &sampled(target_space), "target-test", test_frames, seed ^ 0x7e57)?;
    let source_bp_data = make(source, &performance(source_space), "source-bpnet", scale.bpnet_frames, seed)?;
    let target_bp_data = make(target, &performance(target_space), "target-bpnet", scale.bpnet_frames, seed)?;
    let patches = match patch_views {
        Some([source_view, target_view]) => Some([
            make_in(source_view, source, &sampled(source_space), "source-patch", scale.frames, seed)?,
            make_in(target_view, target, &sampled(target_space), "target-patch", scale.frames, seed)?,
            make_in(
                target_view,
                target,
                &performance(target_space),
                "target-bpnet-patch",
                scale.bpnet_frames,
                seed,
            )?,
        ]),
        None => None,
    };
    lap("datasets", &mut stages);

    let mut losses = Vec::new();
    let mut record = |name: &str, s: &TrainSummary| {
        let first = s.first_losses.as_ref().map(|l| l[0]).unwrap_or(f64::NAN);
        losses.push((name.to_string(), first, s.last_losses.first().copied().unwrap_or(f64::NAN)));
    };
    let resume = RunOptions { resume: true, ..run.clone() };
    let reenact_dir = models.join("reenactnet");
    // Registered onto the target's layout, as `fit` trains it.
    let mut config = ReenactTrainConfig { align_source: true, ..scale.reenact_config(seed) };
    let s = match &patches {
        Some([source_patches, target_patches, _]) => {
            config.network.patch_size = patch_size;
            let pair = [source_patches, target_patches];
            train_reenact_with_patches(
                &source_data,
                &target_data,
                pair,
                config,
                scale.reenact_steps,
                &reenact_dir,
                &resume,
            )?
        }
        None => {
            train_reenact(&source_data, &target_data, config, scale.reenact_steps, &reenact_dir, &resume)?
        }
    };
    record("ReenactNet", &s);
    lap("ReenactNet", &mut stages);

    let bp_dir = |rig: &str, mode: LossMode| models.join(format!("bpnet-{rig}-{}", mode.name()));
    let bp_config = |rig: &Rig, mode: LossMode| {
        let mut config = scale.bpnet_config(rig, mode, seed);
        // Not `fit`'s vertex form: on this pair it read the reenacted images worse.
        config.weight_loss = WeightLoss::L2;
        config
    };
    let s = train_bpnet(
        source,
        &source_bp_data,
        bp_config(source, LossMode::Weights),
        scale.bpnet_steps,
        &bp_dir("source", LossMode::Weights),
        &resume,
    )?;
    record(&format!("BPNet source ({})", LossMode::Weights.name()), &s);
    // The ablation: each loss on the target's renders (and their patches).
    for mode in LossMode::ALL {
        let mut config = bp_config(target, mode);
        let (steps, dir) = (scale.bpnet_steps, bp_dir("target", mode));
        let s = match &patches {
            Some([_, _, target_bp_patches]) => {
                config.network.patch_size = patch_size;
                train_bpnet_with_patches(
                    target,
                    &target_bp_data,
                    target_bp_patches,
                    config,
                    steps,
                    &dir,
                    &resume,
                )?
            }
            None => train_bpnet(target, &target_bp_data, config, steps, &dir, &resume)?,
        };
        record(&format!("BPNet target ({})", mode.name()), &s);
    }
    // The reader of the takes: the ablation's `L_w` network (as `fit`'s); with a patch, as
    // `fit`'s patch reader, one trained on the renders and on ReenactNet's reconstructions of
    // the target's frames and patches, so it reads images as the decoders draw them.
    let checkpoint = |dir: PathBuf| dir.join("checkpoint.ckpt");
    let target_bpnet = match &patches {
        Some([_, target_patches, target_bp_patches]) => {
            let reenact = checkpoint(reenact_dir.clone());
            let recon = reconstructions(&reenact, &target_data, &data.join("target-recon"), &resume)?;
            let recon_patches = patch_reconstructions(
                &reenact,
                &target_data,
                target_patches,
                &data.join("target-patch-recon"),
                &resume,
            )?;
            let mut config = bp_config(target, LossMode::Weights);
            config.network.patch_size = patch_size;
            let parts = [(&target_bp_data, target_bp_patches), (&recon, &recon_patches)];
            let dir = models.join("bpnet-target-reader");
            let s =
                train_bpnet_on_mix_with_patches(target, &parts, config, scale.bpnet_steps, &dir, &resume)?;
            record("BPNet target (l_w, renders and reconstructions)", &s);
            checkpoint(dir)
        }
        None => checkpoint(bp_dir("target", LossMode::Weights)),
    };
    lap("BPNets", &mut stages);
    let models = TrainedModels {
        reenact: checkpoint(reenact_dir),
        target_bpnet,
        source_bpnet: Some(checkpoint(bp_dir("source", LossMode::Weights))),
        ablation: LossMode::ALL.iter().map(|&m| checkpoint(bp_dir("target", m))).collect(),
        test_data: Some(data.join("target-test")),
        shadows: None,
    };
    Ok(TrainedNetworks { models, scale: scale.clone(), patch, stage_seconds: stages, losses })
}

#[cfg(test)]
mod latent_tests {
    use super::latent_agreement;

    fn codes(n: usize, offset: f32) -> Vec<Vec<f32>> {
        (0..n).map(|i| (0..3).map(|d| ((i * 7 + d * 3) % 11) as f32 * 0.1 + offset).collect()).collect()
    }

    #[test]
    fn one_code_per_frame_scores_0_and_unrelated_frames_2() {
        let z = codes(20, 0.0);
        let same = latent_agreement(&z, &z);
        assert!(same.paired.abs() < 1e-12 && (same.unpaired - 2.0).abs() < 1e-9, "{same:?}");
        // Shifted codes: both grow by the squared shift over the spread.
        let shifted = latent_agreement(&codes(20, 0.5), &z);
        let spread: f64 = {
            let mean: Vec<f64> = (0..3).map(|d| z.iter().map(|c| c[d] as f64).sum::<f64>() / 20.0).collect();
            z.iter().map(|c| (0..3).map(|d| (c[d] as f64 - mean[d]).powi(2)).sum::<f64>()).sum::<f64>() / 20.0
        };
        let shift = 3.0 * 0.25 / spread;
        assert!(
            (shifted.paired - shift).abs() < 1e-5 && (shifted.unpaired - 2.0 - shift).abs() < 1e-5,
            "{shifted:?}"
        );
        // The unpaired score is the mean over every pair, by brute force.
        let other: Vec<Vec<f32>> =
            codes(20, 0.0).into_iter().rev().map(|c| c.iter().map(|x| x * 1.5).collect()).collect();
        let a = latent_agreement(&other, &z);
        let all: f64 = other
            .iter()
            .flat_map(|s| {
                z.iter()
                    .map(move |t| s.iter().zip(t).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>())
            })
            .sum::<f64>()
            / 400.0;
        assert!((a.unpaired - all / spread).abs() < 1e-6, "{a:?} vs {}", all / spread);
    }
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

#[cfg(test)]
mod shape_metric_tests {
    use super::shape_metric;

    #[test]
    fn the_shape_metric_gives_the_mean_squared_vertex_offset_of_a_residual() {
        let rig = blendshape::procedural::builtin("ben").unwrap().rig;
        let k = rig.shape_count();
        let metric = shape_metric(&rig).unwrap();
        assert_eq!(metric.len(), k * k);
        let diagonal = (0..k).map(|i| metric[i * k + i] as f64).sum::<f64>() / k as f64;
        assert!((diagonal - 1.0).abs() < 1e-5, "mean diagonal {diagonal}");
        // Naive: r's vertex offsets through the rig, squared and averaged, against rᵀ G r —
        // both scaled by the same constant, so compare two residuals' ratio.
        let neutral = rig.neutral().to_vec();
        let naive = |r: &[f32]| {
            let moved = rig.evaluate(r).unwrap();
            moved
                .iter()
                .zip(&neutral)
                .map(|(m, n)| (0..3).map(|c| ((m[c] - n[c]) as f64).powi(2)).sum::<f64>())
                .sum::<f64>()
                / neutral.len() as f64
        };
        let quadratic = |r: &[f32]| {
            (0..k).map(|i| (0..k).map(|j| (r[i] * metric[i * k + j] * r[j]) as f64).sum::<f64>()).sum::<f64>()
        };
        let a: Vec<f32> = (0..k).map(|i| 0.05 * (i % 5) as f32).collect();
        let b: Vec<f32> = (0..k).map(|i| if i % 3 == 0 { 0.4 } else { 0.0 }).collect();
        let (ratio_a, ratio_b) = (naive(&a) / quadratic(&a), naive(&b) / quadratic(&b));
        assert!(ratio_a > 0.0 && (ratio_a / ratio_b - 1.0).abs() < 1e-3, "{ratio_a} vs {ratio_b}");
        // A shape that moves much gets more weight than one that moves little.
        let size = |i: usize| rig.shapes()[i].delta.max_offset();
        let (big, small) = (0..k).fold((0, 0), |(big, small), i| {
            (if size(i) > size(big) { i } else { big }, if size(i) < size(small) { i } else { small })
        });
        assert!(metric[big * k + big] > metric[small * k + small]);
    }
}
