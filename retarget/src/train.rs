//! Training the networks on rendered datasets, each function taking what it reads.
//!
//! - [`train_reenact`]: ReenactNet on a source and a target [`Images`] (with a patch branch
//!   when both carry patches of the same frames).
//! - [`train_bpnet`]: a BPNet on one or more [`Images`] of its rig (several are read as one
//!   [`DatasetMix`], with the weight loss only).
//! - [`reconstructions`] / [`patch_reconstructions`]: the target decoder's drawings of a
//!   target dataset, as a derived dataset with known weights.
//! - [`RunOptions`]: resume, progress and Ctrl-C, shared by every run.
//! - [`load_bpnet`], [`score_bpnet_held_out`], [`patches_of`]: reading BPNets back.
//!
//! Invariant: a network is trained only on datasets of the rig and view it records, and a
//! patch set is checked, frame for frame, to be windows of its whole-frame set.

use crate::dataset::{build, Dataset, DatasetSpec, FrameSource};
use crate::error::{fail, ResultExt};
use crate::parts::{FaceParts, PartKind};
use crate::render_loss::{render_in, RasterRenderingLoss};
use crate::view::View;
use crate::Result;
use autoenc::{Identity, ReenactTrainConfig, ReenactTrainer, Reenactor};
use blendshape::Rig;
use bpnet::{BpTrainConfig, BpTrainer, LabelledImages, RenderingLoss, WeightLoss, WeightPredictor};
use rayon::prelude::*;
use std::path::Path;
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

/// Errors unless `recorded` (a checkpoint's provenance) is `rig`. A checkpoint that records no
/// rig is refused too: nothing says which rig it reads, and a check that passes on a missing
/// record can be bypassed by deleting it.
pub(crate) fn check_trained_on(
    recorded: Option<&str>,
    rig: &Rig,
    what: &str,
    checkpoint: &Path,
) -> Result<()> {
    let Some(recorded) = recorded else {
        let role = if what == "the" { String::new() } else { format!("{what} ") };
        fail!(
            Mismatch,
            "{} does not record the {role}rig it was trained on, so it cannot be checked against {}: train it \
             again for these rigs (`fit` reuses the datasets it finds)",
            checkpoint.display(),
            rig.name()
        )
    };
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
pub(crate) fn check_view(recorded: Option<&str>, view: &View, what: &str, checkpoint: &Path) -> Result<()> {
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
                "a training run needs at least one step (zero steps would write an untrained checkpoint)"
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

/// A rig's training images: a dataset and, for a network that also reads a region's patch,
/// the same frames' patches (each rig's own box of the region).
#[derive(Clone, Copy)]
pub struct Images<'a> {
    /// The whole frames.
    pub whole: &'a Dataset,
    /// The same frames' patches, if the network reads them.
    pub patch: Option<&'a Dataset>,
}

impl<'a> Images<'a> {
    /// Whole frames only.
    pub fn whole(whole: &'a Dataset) -> Self {
        Self { whole, patch: None }
    }

    /// Whole frames and their patches.
    pub fn with_patch(whole: &'a Dataset, patch: &'a Dataset) -> Self {
        Self { whole, patch: Some(patch) }
    }
}

/// Trains ReenactNet on a source and a target set into `dir`. With patches on both sides the
/// network gains a patch branch (`config.network.patch_size` is set to their side); they must be
/// built from the same poses, seed and frames as their whole frames — checked, since the patch
/// branch learns frame `i`'s patch from frame `i`'s whole-face code.
pub fn train_reenact(
    source: Images,
    target: Images,
    mut config: ReenactTrainConfig,
    steps: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<TrainSummary> {
    let device = trainkit::training_device();
    let (s, t) = (source.whole.view().unjittered(), target.whole.view().unjittered());
    match (source.patch, target.patch) {
        (None, None) => {
            let options = run.loop_options(dir, steps, "ReenactNet L1 reconstruction")?;
            // Retargeting renders both rigs in one view: the networks must learn both in it.
            // Patches pair a region of each rig, each rig's own box.
            if s.whole() != t.whole() || s.window.is_some() != t.window.is_some() {
                fail!(Mismatch, "the source dataset is {s}, the target's {t}: render both in one view");
            }
            let mut trainer = ReenactTrainer::new(config, source.whole, target.whole, &device)?;
            Ok(trainer.run(&options)?)
        }
        (Some(source_patches), Some(target_patches)) => {
            let options =
                run.loop_options(dir, steps, "ReenactNet L1 reconstruction, whole face and patches")?;
            if s != t || s.window.is_some() {
                fail!(
                    Mismatch,
                    "the source dataset is {s}, the target's {t}: render both whole frames in one view"
                );
            }
            for (name, whole, patch) in
                [("source", source.whole, source_patches), ("target", target.whole, target_patches)]
            {
                check_windows(name, whole, patch)?;
            }
            config.network.patch_size = Some(source_patches.manifest.view.size);
            let mut trainer = ReenactTrainer::with_patches(
                config,
                source.whole,
                target.whole,
                [source_patches, target_patches],
                &device,
            )?;
            Ok(trainer.run(&options)?)
        }
        _ => fail!(Settings, "ReenactNet's patch branch needs patches of both rigs"),
    }
}

/// Errors unless `patch` holds, frame for frame, windows of `whole`'s frames (`name` says
/// whose, in errors): a patch view of the same view, one rig, frame count and seed, and at the
/// first, middle and last frame the same pose and rendering parameters (so the same jitter; a
/// derived set, such as reconstructions, names its source otherwise). What the patch branch and a patch tower learn frame `i`'s patch from.
fn check_windows(name: &str, whole: &Dataset, patch: &Dataset) -> Result<()> {
    let (w, p) = (&whole.manifest, &patch.manifest);
    let (whole_view, patch_view) = (whole.view(), patch.view());
    if patch_view.window.is_none() {
        fail!(Mismatch, "the {name} patch dataset is {patch_view}, not a patch of the frame");
    }
    let last = w.frames.saturating_sub(1);
    let same_frames = w.rig_hash == p.rig_hash
        && w.seed == p.seed
        && w.frames == p.frames
        && patch_view.whole() == (View { size: p.view.size, ..whole_view })
        && [0, last / 2, last].iter().try_fold(true, |same, &i| {
            Ok::<_, crate::Error>(
                same && whole.weights(i)? == patch.weights(i)?
                    && whole.params(i)?.to_array() == patch.params(i)?.to_array(),
            )
        })?;
    if !same_frames {
        fail!(
            Mismatch,
            "the {name} patches ({} frames of {}, seed {}, {}, {patch_view}) are not windows of the dataset's \
             frames ({} frames of {}, seed {}, {}, {whole_view}): build both from one frame source, seed and jitter",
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
    Ok(())
}

/// Trains BPNet for `rig` into `dir` on `parts`: one set (the loss `config.mode` names, `L_r`
/// through our rasterizer included), or several read as one ([`DatasetMix`], the weight loss
/// only: a mixture may hold images that are not renders, such as [`reconstructions`]). Parts
/// with patches give the network a patch tower (`config.network.patch_size` is set to their
/// side; `L_r` renders the patch through its crop camera too); each patch set must hold,
/// frame for frame, windows of its part's frames. Every part must carry patches, or none.
pub fn train_bpnet(
    rig: &Rig,
    parts: &[Images],
    mut config: BpTrainConfig,
    steps: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<TrainSummary> {
    let Some(first) = parts.first() else { fail!(Settings, "BPNet needs a dataset to learn from") };
    let with_patches = first.patch.is_some();
    if parts.iter().any(|p| p.patch.is_some() != with_patches) {
        fail!(Settings, "every dataset of a BPNet with a patch tower needs its patches");
    }
    let mode = config.mode.name();
    let title = match (parts.len(), with_patches) {
        (1, false) => format!("BPNet ({mode})"),
        (1, true) => format!("BPNet ({mode}, image and patch)"),
        (n, false) => format!("BPNet ({mode}, {n} datasets)"),
        (n, true) => format!("BPNet ({mode}, image and patch, {n} datasets)"),
    };
    if parts.len() > 1 && config.mode.renders() {
        fail!(Settings, "a mixture of datasets trains BPNet with the weight loss only (loss l_w)");
    }
    let options = run.loop_options(dir, steps, &title)?;
    for part in parts {
        match part.patch {
            Some(patch) => {
                part.whole.check_rig(rig)?;
                check_windows(rig.name(), part.whole, patch)?
            }
            None => part.whole.check_rig(rig)?,
        }
    }
    if let Some(patch) = first.patch {
        config.network.patch_size = Some(patch.manifest.view.size);
    }
    let device = trainkit::training_device();
    let renders = config.mode.renders();
    match (parts, first.patch) {
        ([single], None) => {
            let rendering = RasterRenderingLoss::new(rig, single.whole)?;
            let provider = renders.then_some(&rendering as &dyn RenderingLoss);
            let trainer = BpTrainer::new(config, single.whole, provider, &device)?;
            Ok(with_metric_for(trainer, rig)?.run(&options)?)
        }
        ([single], Some(patches)) => {
            let (rendering, patch_rendering) =
                (RasterRenderingLoss::new(rig, single.whole)?, RasterRenderingLoss::new(rig, patches)?);
            let provider = renders.then_some(&rendering as &dyn RenderingLoss);
            let with = bpnet::Patches {
                images: patches,
                rendering: renders.then_some(&patch_rendering as &dyn RenderingLoss),
            };
            let trainer = BpTrainer::with_patches(config, single.whole, provider, with, &device)?;
            Ok(with_metric_for(trainer, rig)?.run(&options)?)
        }
        (_, None) => {
            let wholes: Vec<&Dataset> = parts.iter().map(|p| p.whole).collect();
            let wholes = DatasetMix::new(&wholes)?;
            let trainer = BpTrainer::new(config, &wholes, None, &device)?;
            Ok(with_metric_for(trainer, rig)?.run(&options)?)
        }
        (_, Some(_)) => {
            let wholes: Vec<&Dataset> = parts.iter().map(|p| p.whole).collect();
            let patches: Vec<&Dataset> = parts.iter().filter_map(|p| p.patch).collect();
            let (wholes, patches) = (DatasetMix::new(&wholes)?, DatasetMix::new(&patches)?);
            let with = bpnet::Patches { images: &patches, rendering: None };
            let trainer = BpTrainer::with_patches(config, &wholes, None, with, &device)?;
            Ok(with_metric_for(trainer, rig)?.run(&options)?)
        }
    }
}

/// The shape metric of [`WeightLoss::Vertex`]: `G_ij` = the mean over `rig`'s vertices of shape
/// `i`'s offset dotted with shape `j`'s, scaled so the mean of its diagonal is 1 (row-major,
/// `K × K`). Offsets are each shape at full weight against the neutral, as the rig evaluates it.
pub fn shape_metric(rig: &Rig) -> Result<Vec<f32>> {
    let offsets = shape_offsets(rig)?;
    Ok(mesh_metric(rig, &offsets)?.iter().map(|&m| m as f32).collect())
}

/// The shape metric of [`WeightLoss::BrowVertex`]: [`shape_metric`] plus, for each brow of
/// [`FaceParts::of`] `rig`, the same form over the brow's vertices scaled so that its mean
/// diagonal over the brow's own shapes is 1 — a brow left still costs what the jaw left still
/// does. Fails for a rig whose face has no brow apart from its eyes.
pub fn brow_shape_metric(rig: &Rig) -> Result<Vec<f32>> {
    let offsets = shape_offsets(rig)?;
    let mut metric = mesh_metric(rig, &offsets)?;
    let k = rig.shape_count();
    let parts = FaceParts::of(rig)?;
    let brows: Vec<_> = parts.parts().iter().filter(|p| matches!(p.kind, PartKind::Brow(_))).collect();
    if brows.is_empty() {
        fail!(Settings, "rig {} has no brow apart from its eyes for the brow-vertex loss", rig.name());
    }
    for brow in brows {
        let part = gram(&offsets, &brow.vertices);
        let scale =
            brow.shapes.iter().map(|&i| part[i * k + i]).sum::<f64>() / brow.shapes.len().max(1) as f64;
        if scale > 0.0 {
            for (m, p) in metric.iter_mut().zip(&part) {
                *m += p / scale;
            }
        }
    }
    Ok(metric.iter().map(|&m| m as f32).collect())
}

/// Each shape's offset from the neutral at full weight, per vertex.
fn shape_offsets(rig: &Rig) -> Result<Vec<Vec<[f32; 3]>>> {
    let k = rig.shape_count();
    let neutral = rig.neutral();
    let mut weights = vec![0.0; k];
    (0..k)
        .map(|i| {
            weights[i] = 1.0;
            let moved = rig.evaluate(&weights);
            weights[i] = 0.0;
            Ok(moved?.iter().zip(neutral).map(|(m, o)| [m[0] - o[0], m[1] - o[1], m[2] - o[2]]).collect())
        })
        .collect()
}

/// `G_ij` = the mean over `vertices` of shape `i`'s offset dotted with shape `j`'s.
fn gram(offsets: &[Vec<[f32; 3]>], vertices: &[u32]) -> Vec<f64> {
    let k = offsets.len();
    let mut metric = vec![0f64; k * k];
    for i in 0..k {
        for j in i..k {
            let dot: f64 = vertices
                .iter()
                .map(|&v| {
                    let (a, b) = (offsets[i][v as usize], offsets[j][v as usize]);
                    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) as f64
                })
                .sum();
            metric[i * k + j] = dot / vertices.len().max(1) as f64;
            metric[j * k + i] = metric[i * k + j];
        }
    }
    metric
}

/// The mesh's [`gram`], its diagonal floored and the whole scaled to a mean diagonal of 1.
fn mesh_metric(rig: &Rig, offsets: &[Vec<[f32; 3]>]) -> Result<Vec<f64>> {
    let k = rig.shape_count();
    let every: Vec<u32> = (0..rig.vertex_count() as u32).collect();
    let mut metric = gram(offsets, &every);
    let mean_diagonal = (0..k).map(|i| metric[i * k + i]).sum::<f64>() / k.max(1) as f64;
    if mean_diagonal.is_nan() || mean_diagonal <= 0.0 {
        fail!(Settings, "rig {} has no shape that moves a vertex", rig.name());
    }
    // A shape that moves nothing would leave its output free: give it a small floor.
    let floor = 1e-3 * mean_diagonal;
    for i in 0..k {
        metric[i * k + i] = metric[i * k + i].max(floor);
    }
    Ok(metric.iter().map(|m| m / mean_diagonal).collect())
}

/// `trainer` with `rig`'s [`shape_metric`] or [`brow_shape_metric`], as its weight loss needs.
fn with_metric_for<'a>(trainer: BpTrainer<'a>, rig: &Rig) -> Result<BpTrainer<'a>> {
    Ok(match trainer.train_config().weight_loss {
        WeightLoss::Vertex => trainer.with_shape_metric(&shape_metric(rig)?)?,
        WeightLoss::BrowVertex => trainer.with_shape_metric(&brow_shape_metric(rig)?)?,
        _ => trainer,
    })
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
/// in its view, and the hash of its weights (which names the reconstructions it draws).
fn reenactor_of_target(reenact: &Path, dataset: &Dataset) -> Result<(Reenactor, String)> {
    let reenactor = Reenactor::load(reenact, &trainkit::cpu_device())
        .with_context(|| format!("loading {}", reenact.display()))?;
    let trained_target = reenactor.trained_on(Identity::Target);
    let recorded = rig_provenance(&dataset.manifest.rig, &dataset.manifest.rig_hash);
    if trained_target.is_some_and(|t| t != recorded) {
        fail!(
            Mismatch,
            "{} was trained on target rig {}, not on {recorded}",
            reenact.display(),
            trained_target.unwrap_or_default()
        );
    }
    check_view(reenactor.trained_view(Identity::Target), &dataset.view(), "target", reenact)?;
    // The weights name what draws the reconstructions (not the optimizer's state, which
    // burn lays out in hash-map order).
    let weights = trainkit::Checkpoint::read(reenact)?.model;
    Ok((reenactor, crate::dataset::bytes_hash(&weights)))
}

/// The target decoder's reconstructions `D_t(E(I))` of `dataset` (frames of the ReenactNet's
/// target rig, in its view), written as a dataset in `dir` (resumable): the target's frames as
/// the decoder draws them — the images BPNet reads when it retargets — with their known
/// weights.
pub fn reconstructions(reenact: &Path, dataset: &Dataset, dir: &Path, run: &RunOptions) -> Result<Dataset> {
    let (reenactor, hash) = reenactor_of_target(reenact, dataset)?;
    let how = format!("D_t(E(·)) through ReenactNet {hash}");
    derive_reporting(dataset, &how, "reconstructions", dir, run, |_, images| {
        Ok(reenactor.reconstruct_rgb(images, Identity::Target)?)
    })
}

/// [`crate::dataset::derive`] of `from` into `dir` (resumable; Ctrl-C stops it after a chunk),
/// reporting its frames as `label`, then opened.
fn derive_reporting(
    from: &Dataset,
    how: &str,
    label: &str,
    dir: &Path,
    run: &RunOptions,
    transform: impl FnMut(&[usize], &[Vec<u8>]) -> Result<Vec<Vec<u8>>>,
) -> Result<Dataset> {
    let bar = trainkit::Reporter::start(&run.progress, label, from.manifest.frames as u64, 0);
    crate::dataset::derive(
        from,
        how,
        dir,
        run.stop.as_deref(),
        |done, _| bar.update(done as u64, ""),
        transform,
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
    if reenactor.trained_patch_view(Identity::Target) != Some(patch_view.as_str()) {
        fail!(
            Mismatch,
            "{} draws the patch {}, the patch dataset is {patch_view}",
            reenact.display(),
            reenactor.trained_patch_view(Identity::Target).unwrap_or("no patch")
        );
    }
    check_windows("target", whole, patches)?;
    let how = format!("D^p_t(E(·)) through ReenactNet {hash}");
    derive_reporting(patches, &how, "patch reconstructions", dir, run, |indices, _| {
        let images: Vec<Vec<u8>> = indices.iter().map(|&i| whole.image(i)).collect::<Result<_>>()?;
        Ok(reenactor.reconstruct_patch_rgb(&images, Identity::Target)?)
    })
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

#[cfg(test)]
mod shape_metric_tests {
    use super::{brow_shape_metric, shape_metric};
    use crate::parts::{FaceParts, PartKind};

    /// `rᵀ G r`.
    fn quadratic(metric: &[f32], r: &[f32]) -> f64 {
        let k = r.len();
        (0..k).map(|i| (0..k).map(|j| (r[i] * metric[i * k + j] * r[j]) as f64).sum::<f64>()).sum()
    }

    #[test]
    fn the_brow_metric_adds_each_brows_squared_offsets_over_its_own_shapes_scale() {
        let rig = blendshape::procedural::builtin("ada").unwrap().rig;
        let k = rig.shape_count();
        let (mesh, brow) = (shape_metric(&rig).unwrap(), brow_shape_metric(&rig).unwrap());
        let parts = FaceParts::of(&rig).unwrap();
        let brows: Vec<_> = parts.parts().iter().filter(|p| matches!(p.kind, PartKind::Brow(_))).collect();
        assert_eq!(brows.len(), 2, "ada's brows are parts of their own");
        // Naive, through the rig: the mean squared offset over some vertices of a pose.
        let neutral = rig.neutral().to_vec();
        let squared = |w: &[f32], vertices: &[u32]| {
            let moved = rig.evaluate(w).unwrap();
            vertices
                .iter()
                .map(|&v| {
                    (0..3)
                        .map(|c| ((moved[v as usize][c] - neutral[v as usize][c]) as f64).powi(2))
                        .sum::<f64>()
                })
                .sum::<f64>()
                / vertices.len() as f64
        };
        let every: Vec<u32> = (0..neutral.len() as u32).collect();
        let unit = |i: usize| (0..k).map(|j| if j == i { 1.0 } else { 0.0 }).collect::<Vec<f32>>();
        // The mesh's scale: its metric's mean diagonal is 1.
        let mesh_scale = (0..k).map(|i| squared(&unit(i), &every)).sum::<f64>() / k as f64;
        let brow_scale = |p: &crate::parts::FacePart| {
            p.shapes.iter().map(|&i| squared(&unit(i), &p.vertices)).sum::<f64>() / p.shapes.len() as f64
        };
        let mut checked = 0;
        for r in [
            (0..k).map(|i| 0.05 * (i % 5) as f32).collect::<Vec<f32>>(),
            (0..k).map(|i| if i % 3 == 0 { 0.4 } else { 0.0 }).collect(),
            (0..k).map(|i| if brows[0].shapes.contains(&i) { 0.7 } else { 0.0 }).collect(),
        ] {
            let naive = squared(&r, &every) / mesh_scale
                + brows.iter().map(|p| squared(&r, &p.vertices) / brow_scale(p)).sum::<f64>();
            let form = quadratic(&brow, &r);
            assert!((form / naive - 1.0).abs() < 1e-3, "{form} vs the rig's {naive}");
            assert!(form > quadratic(&mesh, &r), "the brows' terms only add");
            checked += 1;
        }
        assert_eq!(checked, 3);
        // A pose of the brows alone weighs far more than under the mesh's metric.
        let lone: Vec<f32> = (0..k).map(|i| if brows[0].shapes.contains(&i) { 0.5 } else { 0.0 }).collect();
        assert!(quadratic(&brow, &lone) > 3.0 * quadratic(&mesh, &lone));
    }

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
