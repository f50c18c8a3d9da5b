//! Evaluation of a retargeting, as the paper measures it and against baselines (Sec. 4.2–4.4).
//!
//! [`evaluate`] takes a take on the source rig ([`SourceTake`]), both rigs, optionally the trained networks
//! ([`TrainedModels`]), any further [`Retargeter`]s to compare, and a [`GroundTruth`]
//! correspondence where the rigs' channels share meaning, and returns an [`Evaluation`] — a
//! plain value; [`crate::report`] writes it as a report folder:
//!
//! 1. **Ground truth** (when there is one): weight MAE, mean and worst vertex error and jitter
//!    of every method's target animation against the ground truth, and SSIM of their renders.
//! 2. **Baselines** on the same frames ([`crate::method`]): channel-name matching, RBF
//!    cross-mapping fitted on `k` paired poses for each requested `k` (the paper's 31 and 22),
//!    and the neutral.
//! 3. **Cycle consistency** source → target → source through both BPNets, MAE and SSIM of the
//!    renders (the paper's Table 2), ReenactNet alone and the shared latent against the ground
//!    truth, neutral in / neutral out, and the bound: BPNet on the ground-truth renders.
//! 4. **BPNet loss ablation**: target BPNets trained with different losses, scored by
//!    re-rendering their predictions on a held-out dataset (the paper's Table 3).
//!
//! ```no_run
//! # fn main() -> retarget::Result<()> {
//! use retarget::eval::{evaluate, EvalSpec, GroundTruth};
//! let ada = blendshape::procedural::builtin("ada").unwrap();
//! let ben = blendshape::procedural::builtin("ben").unwrap();
//! let space = ada.expression_space();
//! let take = retarget::SourceTake::on_rig(space.sample_animation(120, 30.0, Default::default(), 1)?, &ada.rig)?;
//! let truth = GroundTruth::builtin(&ada, &ben);
//! let spec = EvalSpec { truth: Some(&truth), ..EvalSpec::new("ada → ben", &ada.rig, &ben.rig, &take, &space) };
//! let evaluation = evaluate(&spec)?;
//! for score in &evaluation.scores {
//!     println!("{}: {:.4}", score.method, score.mean_vertex_error);
//! }
//! retarget::report::write(&spec, &evaluation, "out/eval".as_ref(), "")?;
//! # Ok(()) }
//! ```

use crate::error::{fail, ResultExt};
use crate::method::{NameMatching, Neutral, RbfCrossMapping, Retargeter};
use crate::parts::{FaceParts, PartFigure, PartKind};
use crate::render_loss::RasterRenderingLoss;
use crate::retargeter::{NetworkRetargeter, RetargetOptions, TrainedModels};
use crate::{preview_frames, render_rig};
use crate::{Result, SourceTake};
use blendshape::{Animation, ExpressionSpace, MatchReport, Profile, Rig, Smoothing, WeightPolicy};
use bpnet::RenderingLoss;
use rayon::prelude::*;

pub mod agreement;
mod truth;

pub use crate::method::{Method, NAME_MATCHING, NEUTRAL, OURS};
pub use agreement::{image_agreement, latent_agreement, Cycle, ImageAgreement, LatentAgreement};
pub use truth::{GroundTruth, TruthChoice};

/// The learned method's row after neutral calibration but before smoothing and the profile's
/// channels ([`crate::retargeter::NetworkRetargeter::post_process`]).
pub const OURS_UNSMOOTHED: Method = Method::OursUnsmoothed;
/// The networks' row with the default post-processing, when a calibration profile gives "ours".
pub const OURS_WITHOUT_PROFILE: Method = Method::OursWithoutProfile;
/// The networks' row before neutral calibration (and smoothing): BPNet's weights as read.
pub const OURS_UNCALIBRATED: Method = Method::OursUncalibrated;
/// The row of the target BPNet on the ground-truth target renders, neutral-calibrated against
/// its reading of the target's neutral render: the networks with a perfect ReenactNet (a bound,
/// not a method).
pub const BPNET_ON_TRUTH: Method = Method::Bound;
/// The bound before neutral calibration.
pub const BPNET_ON_TRUTH_UNCALIBRATED: Method = Method::BoundUncalibrated;

/// Frames shown in previews.
pub const PREVIEW_FRAMES: usize = 6;
/// Side of each preview render, pixels.
pub const PREVIEW_SIZE: usize = 96;

/// What to evaluate; [`EvalSpec::new`] fills the defaults.
#[derive(Clone)]
pub struct EvalSpec<'a> {
    /// Report title.
    pub title: String,
    /// The rig the animation is for.
    pub source: &'a Rig,
    /// The rig it is retargeted to.
    pub target: &'a Rig,
    /// The take on the source rig.
    pub take: &'a SourceTake,
    /// The source rig's expression space: RBF's paired poses are sampled from it.
    pub pose_space: &'a ExpressionSpace,
    /// The correspondence that gives target ground truth, if the rigs have one.
    pub truth: Option<&'a GroundTruth>,
    /// Paired poses of each RBF cross-mapping baseline (the neutral plus `k − 1` sampled
    /// poses, each paired with its ground-truth target pose as an animator would by hand).
    pub rbf_poses: Vec<usize>,
    /// The learned pipeline, if trained.
    pub models: Option<&'a TrainedModels>,
    /// Further methods to score beside the baselines and the networks (rows after the
    /// baselines, named by [`Retargeter::name`]).
    pub methods: Vec<&'a dyn Retargeter>,
    /// Seed of the RBF pose sampling.
    pub seed: u64,
    /// The filter over time on the networks' output (and the bound's).
    pub smoothing: Smoothing,
    /// A calibration profile for the networks' output; the evaluation then scores "ours" with
    /// it and without it.
    pub profile: Option<&'a Profile>,
    /// The target's face parts, found once by a caller scoring many takes; [`evaluate`] finds
    /// them when this is `None`.
    pub parts: Option<&'a FaceParts>,
}

impl<'a> EvalSpec<'a> {
    /// No ground truth, no models and no further methods yet; RBF with the paper's k = 31 and
    /// 22; seed 0; the default smoothing.
    pub fn new(
        title: &str,
        source: &'a Rig,
        target: &'a Rig,
        take: &'a SourceTake,
        pose_space: &'a ExpressionSpace,
    ) -> Self {
        Self {
            title: title.into(),
            source,
            target,
            take,
            pose_space,
            truth: None,
            rbf_poses: vec![31, 22],
            models: None,
            methods: Vec::new(),
            seed: 0,
            smoothing: Smoothing::DEFAULT,
            profile: None,
            parts: None,
        }
    }
}

/// Figures of one retargeting method against the ground truth.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Score {
    /// Which method.
    pub method: Method,
    /// Mean absolute error of target weights over frames and shapes.
    pub weight_mae: f32,
    /// Mean distance between target vertices and the ground-truth target vertices (rig units).
    pub mean_vertex_error: f32,
    /// Worst frame's mean vertex error.
    pub worst_frame_vertex_error: f32,
    /// Mean SSIM (Wang et al. 2004) of target renders against ground-truth renders on the
    /// preview frames.
    pub render_ssim: f64,
    /// Frame-to-frame jitter of the method's take.
    pub jitter: Jitter,
    /// Weight MAE per target channel.
    pub per_channel: Vec<f32>,
    /// The same figures in each part of the target's face ([`FaceParts`]), in its order; empty
    /// where the parts were not found.
    pub parts: Vec<PartScore>,
}

/// A method's figures in one part of the target's face.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PartScore {
    /// Which part.
    pub part: PartKind,
    /// Mean distance between its vertices and the ground truth's (rig units).
    pub mean_vertex_error: f32,
    /// Mean absolute weight error over its shapes.
    pub weight_mae: f32,
}

/// Temporal jitter of a take on a rig ([`blendshape::temporal`]): the mean magnitude of the
/// second difference over frames, of the weights and of the vertex positions.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Jitter {
    /// Mean `|w[f+1] − 2w[f] + w[f−1]|` over frames and channels.
    pub weights: f64,
    /// Mean length of `p[f+1] − 2p[f] + p[f−1]` over frames and vertices (rig units).
    pub vertices: f64,
}

impl Jitter {
    /// The jitter of `animation` on `rig`.
    pub fn of(rig: &Rig, animation: &Animation) -> Result<Self> {
        let meshes: Vec<Vec<[f32; 3]>> = (0..animation.frame_count())
            .into_par_iter()
            .map(|f| Ok(rig.evaluate(animation.frame(f))?))
            .collect::<Result<_>>()?;
        Ok(Self::of_meshes(animation, &meshes))
    }

    fn of_meshes(animation: &Animation, meshes: &[Vec<[f32; 3]>]) -> Self {
        Self {
            weights: blendshape::temporal::jitter(animation.values(), animation.channels().len()),
            vertices: blendshape::temporal::vertex_jitter(meshes),
        }
    }
}

/// The learned pipeline's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NetworkEval {
    /// What the chain is ([`NetworkRetargeter::chain`]).
    pub chain: String,
    /// Side of the networks' images.
    pub image_size: usize,
    /// Cycle consistency source → target → source on renders (needs the source BPNet).
    pub cycle: Option<Agreement>,
    /// The same score for a cycle that always returns the neutral pose (for reference).
    pub cycle_neutral: Option<Agreement>,
    /// Retargeting throughput (render, reenact, predict; batched), frames/s.
    pub retarget_fps: f64,
    /// ReenactNet alone where the ground truth is known: `[reenacted images, the target's
    /// neutral render]` against the ground-truth target renders (region: where the truth
    /// differs from the neutral).
    pub reenactment: Option<[Agreement; 2]>,
    /// With a target BPNet that reads a patch: its view, and ReenactNet's patch branch against
    /// the truth's patches as [`Self::reenactment`] (`[reenacted patches, the neutral patch]`).
    pub patch: Option<PatchEval>,
    /// The shared latent on the same frames of both rigs, where the ground truth is known.
    pub latent: Option<LatentAgreement>,
    /// The ablation: each BPNet's loss and its re-rendered agreement with held-out renders.
    pub ablation: Vec<Ablation>,
    /// Neutral in, neutral out: the networks on the rigs' rest poses.
    pub neutral: crate::retargeter::NeutralCheck,
}

/// One BPNet of the loss ablation ([`NetworkEval::ablation`]), on a held-out target dataset.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Ablation {
    /// The loss it was trained with.
    pub loss: String,
    /// Whether it reads a patch beside the face.
    pub reads_patch: bool,
    /// Its checkpoint.
    pub checkpoint: std::path::PathBuf,
    /// Its predictions re-rendered with each sample's rendering parameters, against the
    /// held-out renders.
    pub renders: Agreement,
    /// The same in a patch view (its own, or for a BPNet of the whole face the first patch
    /// BPNet's), when a BPNet of the ablation reads a patch.
    pub patch: Option<Agreement>,
}

/// The patch a target BPNet reads beside each image ([`NetworkEval::patch`]).
#[derive(Debug, Clone, serde::Serialize)]
pub struct PatchEval {
    /// The patch's view (its box of the frame, side and rendering).
    pub view: String,
    /// `[the patch branch's reenacted patches, the target's neutral patch]` against the truth's
    /// patches, where the ground truth is known.
    pub reenactment: Option<[Agreement; 2]>,
    /// The cycle in the source's box of the region, at the patch's resolution: `[the returned
    /// weights' patches, the source's neutral patch]` against the source's patches (region MAE
    /// where they differ from the neutral patch), when there is a source BPNet.
    pub cycle: Option<[Agreement; 2]>,
}

/// [`ImageAgreement`] as reports store it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Agreement {
    /// Mean absolute error (data range 1).
    pub mae: f64,
    /// PSNR, dB.
    pub psnr: f64,
    /// SSIM, Wang et al. 2004.
    pub ssim: f64,
    /// MAE where the expression shows (pixels where the reference image differs from its rig's
    /// neutral render), for the cycle, the reenactment and their references.
    pub region_mae: Option<f64>,
}

impl From<ImageAgreement> for Agreement {
    fn from(a: ImageAgreement) -> Self {
        Self { mae: a.mae, psnr: a.psnr, ssim: a.ssim, region_mae: a.region_mae }
    }
}

/// What [`evaluate`] measured: scores and figures, and the animations and renders they were
/// measured on (what [`crate::report::write`] draws).
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// One row per method (empty without ground truth).
    pub scores: Vec<Score>,
    /// The target's face parts the scores are broken down by, or why they were not found (the
    /// scores then cover the whole mesh only).
    pub parts: std::result::Result<FaceParts, String>,
    /// The learned pipeline's figures, when it ran.
    pub networks: Option<NetworkEval>,
    /// How the animation's channels matched the target's names.
    pub match_report: MatchReport,
    /// Jitter of the ground-truth take (what a method's jitter is measured against).
    pub truth_jitter: Option<Jitter>,
    /// Each method's target animation, in row order.
    pub methods: Vec<(Method, Animation)>,
    /// The ground-truth target animation, when there is one.
    pub truth: Option<Animation>,
    /// The frames the previews and the render SSIM use.
    pub preview_frames: Vec<usize>,
    /// Renders of those frames at [`PREVIEW_SIZE`]: the source, each method, the ground truth.
    pub preview_renders: Vec<Vec<raster::Frame>>,
    /// The networks' images of the preview frames: source render, `D_t(E(I_s))`, the target
    /// at BPNet's weights, the ground truth's render (network-sized RGB bytes).
    pub network_images: Option<Vec<Vec<Vec<u8>>>>,
}

/// Scores target animation `predicted` against `truth` (same rig, same frames), over the whole
/// mesh and in each of `parts` (the rig's); the render SSIM is left NaN for [`evaluate`] to fill.
pub fn score(
    method: &Method,
    rig: &Rig,
    predicted: &Animation,
    truth: &Animation,
    parts: Option<&FaceParts>,
) -> Result<Score> {
    if predicted.frame_count() != truth.frame_count() || predicted.channels() != truth.channels() {
        fail!("{method}: predicted and ground-truth animations differ in frames or channels");
    }
    if let Some(parts) = parts.filter(|p| p.vertex_count() != rig.vertex_count()) {
        fail!(
            Mismatch,
            "{method}: face parts found on a rig of {} vertices, scored on {} of {}",
            parts.vertex_count(),
            rig.name(),
            rig.vertex_count()
        );
    }
    let frames = truth.frame_count().max(1);
    let k = rig.shape_count();
    let mut per_channel = vec![0.0f64; k];
    for f in 0..truth.frame_count() {
        for (j, (a, b)) in predicted.frame(f).iter().zip(truth.frame(f)).enumerate() {
            per_channel[j] += (a - b).abs() as f64;
        }
    }
    let weight_mae = (per_channel.iter().sum::<f64>() / (frames * k.max(1)) as f64) as f32;
    let meshes = |a: &Animation| -> Result<Vec<Vec<[f32; 3]>>> {
        (0..a.frame_count()).into_par_iter().map(|f| Ok(rig.evaluate(a.frame(f))?)).collect()
    };
    let (ours, truth_meshes) = (meshes(predicted)?, meshes(truth)?);
    // Per frame: the mean vertex error, and each part's.
    let per_frame: Vec<(f32, Vec<f32>)> = ours
        .par_iter()
        .zip(&truth_meshes)
        .map(|(a, b)| {
            let distances: Vec<f32> = a
                .iter()
                .zip(b)
                .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
                .collect();
            let mean = distances.iter().sum::<f32>() / a.len().max(1) as f32;
            (mean, parts.map(|p| p.means(&distances)).unwrap_or_default())
        })
        .collect();
    let errors: Vec<f32> = per_frame.iter().map(|f| f.0).collect();
    let part_scores = parts.map_or_else(Vec::new, |parts| {
        parts
            .parts()
            .iter()
            .enumerate()
            .map(|(i, part)| PartScore {
                part: part.kind,
                mean_vertex_error: (per_frame.iter().map(|f| f.1[i] as f64).sum::<f64>() / frames as f64)
                    as f32,
                weight_mae: (part.shapes.iter().map(|&j| per_channel[j]).sum::<f64>()
                    / (frames * part.shapes.len().max(1)) as f64) as f32,
            })
            .collect()
    });
    Ok(Score {
        method: method.clone(),
        weight_mae,
        mean_vertex_error: (errors.iter().map(|&e| e as f64).sum::<f64>() / frames as f64) as f32,
        worst_frame_vertex_error: errors.iter().copied().fold(0.0, f32::max),
        render_ssim: f64::NAN,
        jitter: Jitter::of_meshes(predicted, &ours),
        per_channel: per_channel.iter().map(|&e| (e / frames as f64) as f32).collect(),
        parts: part_scores,
    })
}

/// Each row's figure in each part of the face ([`crate::parts::FacePart::figure`]), against the
/// neutral row's error there; rows in `scores`' order, parts in `parts`' order.
pub fn part_figures(scores: &[Score], parts: &FaceParts) -> Result<Vec<Vec<PartFigure>>> {
    let Some(neutral) = scores.iter().find(|s| s.method == NEUTRAL) else {
        fail!("the evaluation has no neutral row to measure the parts against");
    };
    let rows_fit = |s: &Score| {
        s.parts.len() == parts.parts().len()
            && s.parts.iter().zip(parts.parts()).all(|(a, b)| a.part == b.kind)
    };
    if let Some(s) = scores.iter().find(|s| !rows_fit(s)) {
        fail!(Mismatch, "{}: its scores are not of these face parts", s.method);
    }
    Ok(scores
        .iter()
        .map(|s| {
            parts
                .parts()
                .iter()
                .zip(&s.parts)
                .zip(&neutral.parts)
                .map(|((part, ours), zero)| part.figure(ours.mean_vertex_error, zero.mean_vertex_error))
                .collect()
        })
        .collect())
}

/// Runs the evaluation `spec` describes.
pub fn evaluate(spec: &EvalSpec) -> Result<Evaluation> {
    let (source, target, take) = (spec.source, spec.target, spec.take);
    take.check_rig(source)?;
    let animation = take.weights();
    if animation.frame_count() == 0 {
        fail!("the source animation has no frames");
    }
    if animation.values().iter().all(|&w| w == 0.0) {
        // Every method would score as exactly as the face that does not move.
        fail!("the take does not move any shape of the source rig (every weight is 0): there is nothing to score");
    }
    let truth = spec
        .truth
        .map(|t| animation.map_to_rig(&t.map, target, (0.0, 1.0), WeightPolicy::Clamp))
        .transpose()?;

    // Methods: baselines, the caller's, then the networks.
    let by_name = NameMatching::new(target);
    let match_report = by_name.map(animation.channels()).report;
    let mut baselines: Vec<Box<dyn Retargeter + '_>> = vec![Box::new(by_name)];
    if let Some(truth_map) = spec.truth {
        for &k in &spec.rbf_poses {
            baselines.push(Box::new(RbfCrossMapping::fit(
                spec.pose_space,
                target,
                &truth_map.map,
                k,
                spec.seed,
            )?));
        }
        baselines.push(Box::new(Neutral::new(target)));
    }
    // A caller's method may not show under a name this evaluation gives its own rows, nor under
    // another method's: a reader could not tell the rows apart.
    let own = [
        OURS,
        OURS_UNSMOOTHED,
        OURS_WITHOUT_PROFILE,
        OURS_UNCALIBRATED,
        BPNET_ON_TRUTH,
        BPNET_ON_TRUTH_UNCALIBRATED,
    ];
    let reserved: Vec<String> = baselines.iter().map(|b| b.method()).chain(own).map(|m| m.label()).collect();
    let mut taken = reserved.clone();
    for method in &spec.methods {
        let name = method.method().label();
        if taken.contains(&name) {
            fail!(
                Settings,
                "a method named {name:?} would share its row with {}: name it otherwise",
                if reserved.contains(&name) { "one of the evaluation's own" } else { "another method" }
            );
        }
        taken.push(name);
    }
    let mut methods: Vec<(Method, Animation)> = Vec::new();
    for method in baselines.iter().map(|b| b.as_ref()).chain(spec.methods.iter().copied()) {
        let name = method.method();
        let on_target = method.retarget(take).with_context(|| format!("method {name}"))?;
        if on_target.frame_count() != animation.frame_count()
            || on_target.channels().len() != target.shape_count()
        {
            fail!(
                Mismatch,
                "method {name} returned {} frames of {} channels for {} frames on a target of {} shapes",
                on_target.frame_count(),
                on_target.channels().len(),
                animation.frame_count(),
                target.shape_count()
            );
        }
        methods.push((name, on_target));
    }
    let frames = preview_frames(animation, PREVIEW_FRAMES);
    let (mut networks, mut network_images) = (None, None);
    if let Some(models) = spec.models {
        let options =
            RetargetOptions { smoothing: spec.smoothing, profile: spec.profile.cloned().unwrap_or_default() };
        let nets = NetworkRetargeter::from_models(source, target, models)?.with_options(options)?;
        let result = nets.run(take)?;
        let (cycle, cycle_neutral) = match &nets.source_bpnet {
            Some(_) => (Some(nets.cycle(take, &result)?), Some(nets.cycle_neutral_reference(take, &result)?)),
            None => (None, None),
        };
        let ablation = ablation(target, models)?;
        let predicted = nets.render_target(&result.animation)?;
        let truth_renders = truth.as_ref().map(|t| nets.render_target(t)).transpose()?;
        let truth_patches = truth.as_ref().map(|t| nets.render_target_patches(t)).transpose()?.flatten();
        let neutral_check = nets.neutral_check()?;
        let (mut reenactment, mut latent) = (None, None);
        let mut patch = nets.target_patch_view().map(|v| PatchEval {
            view: v.to_string(),
            reenactment: None,
            cycle: match (cycle.and_then(|c| c.patch), cycle_neutral.and_then(|c| c.patch)) {
                (Some(ours), Some(neutral)) => Some([Agreement::from(ours), Agreement::from(neutral)]),
                _ => None,
            },
        });
        if let (Some(p), Some(truth_patches)) = (&mut patch, &truth_patches) {
            p.reenactment = nets
                .patch_reenactment_against_truth(&result, truth_patches)?
                .map(|(ours, neutral)| [Agreement::from(ours), Agreement::from(neutral)]);
        }
        if let (Some(t), Some(renders)) = (&truth, &truth_renders) {
            let (ours, neutral) = nets.reenactment_against_truth(&result, renders)?;
            reenactment = Some([Agreement::from(ours), Agreement::from(neutral)]);
            latent = nets.latent_against_truth(&result, renders)?;
            let bound = nets.predict_from_target_renders(renders, t)?;
            let calibrated = crate::retargeter::calibrated_to_neutral(&bound, &neutral_check.bpnet_weights)?;
            methods.push((BPNET_ON_TRUTH, spec.smoothing.apply(&calibrated)?));
            methods.push((BPNET_ON_TRUTH_UNCALIBRATED, bound));
        }
        let rows = frames
            .iter()
            .map(|&f| {
                let mut row =
                    vec![result.source_images[f].clone(), result.reenacted[f].clone(), predicted[f].clone()];
                row.extend(truth_renders.as_ref().map(|t| t[f].clone()));
                // The patch branch's patch and the truth's, at the grid's cell size.
                let side = nets.target_patch_view().map_or(0, |v| v.size);
                let cell =
                    |image: &Vec<u8>| crate::retargeter::nearest_resampled(image, side, nets.image_size());
                row.extend(result.reenacted_patches.as_ref().map(|p| cell(&p[f])));
                row.extend(truth_patches.as_ref().map(|p| cell(&p[f])));
                row
            })
            .collect();
        network_images = Some(rows);
        networks = Some(NetworkEval {
            chain: nets.chain().into(),
            image_size: nets.image_size(),
            cycle: cycle.map(|c| Agreement::from(c.whole)),
            cycle_neutral: cycle_neutral.map(|c| Agreement::from(c.whole)),
            retarget_fps: result.frames_per_second,
            reenactment,
            patch,
            latent,
            ablation,
            neutral: neutral_check,
        });
        if spec.profile.is_some() {
            let frames = crate::retargeter::frames_of(spec.take.weights());
            let (_, default) =
                nets.post_process(&result.uncalibrated, &frames, &Profile::default(), spec.smoothing)?;
            methods.push((OURS_WITHOUT_PROFILE, default));
        }
        if spec.smoothing != Smoothing::Off {
            methods.push((OURS_UNSMOOTHED, result.unsmoothed));
        }
        methods.push((OURS_UNCALIBRATED, result.uncalibrated));
        methods.push((OURS, result.animation));
    }

    // Scores against the ground truth, and SSIM of renders on the preview frames.
    let mut scores = Vec::new();
    let truth_jitter = truth.as_ref().map(|t| Jitter::of(target, t)).transpose()?;
    let parts = match spec.parts {
        Some(parts) => Ok(parts.clone()),
        None if truth.is_some() => FaceParts::of(target).map_err(|e| e.to_string()),
        None => Err("there is no ground truth to score".into()),
    };
    if let Some(truth) = &truth {
        for (name, anim) in &methods {
            scores.push(Score { render_ssim: 0.0, ..score(name, target, anim, truth, parts.as_ref().ok())? });
        }
    }
    let mut preview_renders = vec![Vec::new(); methods.len() + 1 + truth.is_some() as usize];
    for &f in &frames {
        preview_renders[0].push(render_rig(source, animation.frame(f), PREVIEW_SIZE)?);
        let truth_render =
            truth.as_ref().map(|t| render_rig(target, t.frame(f), PREVIEW_SIZE)).transpose()?;
        for (m, (_, anim)) in methods.iter().enumerate() {
            let render = render_rig(target, anim.frame(f), PREVIEW_SIZE)?;
            if let Some(t) = &truth_render {
                let (a, b) = (render.rgb(), t.rgb());
                let image = |d| metrics::Image::new(d, PREVIEW_SIZE, PREVIEW_SIZE, 3);
                scores[m].render_ssim +=
                    metrics::ssim(&image(&a)?, &image(&b)?, &metrics::SsimConfig::wang2004(1.0), None)?
                        / frames.len() as f64;
            }
            preview_renders[m + 1].push(render);
        }
        if let Some(t) = truth_render {
            preview_renders[methods.len() + 1].push(t);
        }
    }
    Ok(Evaluation {
        scores,
        parts,
        networks,
        match_report,
        truth_jitter,
        methods,
        truth,
        preview_frames: frames,
        preview_renders,
        network_images,
    })
}

/// Each ablation BPNet's predictions on the held-out renders, re-rendered with each sample's
/// own rendering parameters, against those renders. When a BPNet of the ablation reads a patch,
/// every row is also scored in a patch view — its own, or for a BPNet of the whole face the
/// first patch BPNet's, so both kinds compare on one region — against the held-out frames'
/// patches rendered through it ([`crate::train::patches_of`]).
fn ablation(target: &Rig, models: &TrainedModels) -> Result<Vec<Ablation>> {
    if models.ablation.is_empty() {
        return Ok(Vec::new());
    }
    let Some(test) = &models.test_data else {
        fail!(Settings, "the BPNet ablation needs a held-out target dataset")
    };
    let data = crate::dataset::Dataset::open(test)?;
    let provider = RasterRenderingLoss::new(target, &data)
        .with_context(|| format!("held-out dataset {} vs target rig {}", test.display(), target.name()))?;
    let truth: Vec<Vec<u8>> = (0..data.manifest.frames).map(|i| data.image(i)).collect::<Result<_>>()?;
    let mut predictors = Vec::new();
    for path in &models.ablation {
        let predictor = crate::train::load_bpnet(path, target)?;
        if predictor.image_size() != data.manifest.view.size {
            fail!(
                Mismatch,
                "{} takes {}² images, {} has {}²",
                path.display(),
                predictor.image_size(),
                test.display(),
                data.manifest.view.size
            );
        }
        let patch_view = crate::train::patch_view_of(&predictor, path)?;
        predictors.push((path, predictor, patch_view));
    }
    let shared_view = predictors.iter().find_map(|p| p.2);
    let mut patches: Vec<(crate::view::View, Vec<Vec<u8>>)> = Vec::new();
    let mut rows = Vec::new();
    for (path, predictor, own_view) in predictors {
        let scored_in = own_view.or(shared_view);
        if let Some(view) = scored_in.filter(|v| !patches.iter().any(|(w, _)| w == v)) {
            let rendered = crate::train::patches_of(target, &data, &view)
                .with_context(|| format!("the patches {} is scored on", path.display()))?;
            patches.push((view, rendered));
        }
        let truth_patches = scored_in.and_then(|v| patches.iter().find(|(w, _)| *w == v)).map(|p| &p.1);
        let read = own_view.and(truth_patches).map(Vec::as_slice);
        let predicted = NetworkRetargeter::predict(&predictor, &truth, read)?;
        let renders: Vec<Vec<u8>> = predicted
            .par_iter()
            .enumerate()
            .map(|(i, w)| Ok(provider.preview(i, w)?.expect("the raster provider always draws")))
            .collect::<Result<_, trainkit::TrainError>>()?;
        let renders = image_agreement(&renders, &truth, data.manifest.view.size, None)?.into();
        let patch = match (scored_in, truth_patches) {
            (Some(view), Some(truth_patches)) => {
                let on = view.on(target);
                let returned: Vec<Vec<u8>> = predicted
                    .par_iter()
                    .enumerate()
                    .map(|(i, w)| crate::render_loss::render_in(&on, w, Some(&data.params(i)?)))
                    .collect::<Result<_>>()?;
                Some(image_agreement(&returned, truth_patches, view.size, None)?.into())
            }
            _ => None,
        };
        rows.push(Ablation {
            loss: predictor.config.mode.name().to_string(),
            reads_patch: own_view.is_some(),
            checkpoint: path.clone(),
            renders,
            patch,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Per-part errors against a naive loop, and a method wrong only in the jaw is wrong only
    /// where the jaw moves.
    #[test]
    fn part_scores_match_a_naive_loop_and_stay_where_the_error_is() {
        let ada = blendshape::procedural::builtin("ada").unwrap();
        let rig = &ada.rig;
        let parts = FaceParts::of(rig).unwrap();
        let truth = ada.expression_space().sample_animation(12, 30.0, Default::default(), 4).unwrap();
        let jaw = rig.shape_index("jawOpen").unwrap();
        let mut values = truth.values().to_vec();
        for frame in values.chunks_mut(rig.shape_count()) {
            frame[jaw] = (frame[jaw] + 0.5).min(1.0);
        }
        let predicted = Animation::new(truth.channels().to_vec(), truth.frame_rate(), values).unwrap();
        let score = score(&OURS, rig, &predicted, &truth, Some(&parts)).unwrap();
        assert_eq!(score.parts.len(), parts.parts().len());
        let jaw_moves: std::collections::HashSet<u32> = match &rig.shapes()[jaw].delta {
            blendshape::Delta::Dense(d) => {
                (0..d.len() as u32).filter(|&v| d[v as usize] != [0.0; 3]).collect()
            }
            blendshape::Delta::Sparse { indices, .. } => indices.iter().copied().collect(),
        };
        for (part, got) in parts.parts().iter().zip(&score.parts) {
            let mut naive = 0.0f64;
            for f in 0..truth.frame_count() {
                let (a, b) =
                    (rig.evaluate(predicted.frame(f)).unwrap(), rig.evaluate(truth.frame(f)).unwrap());
                for &v in &part.vertices {
                    let (p, q) = (a[v as usize], b[v as usize]);
                    naive += (((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)) as f64)
                        .sqrt();
                }
            }
            naive /= (truth.frame_count() * part.vertices.len()) as f64;
            assert!((got.mean_vertex_error as f64 - naive).abs() <= 1e-6 * naive.max(1e-3), "{}", part.kind);
            let touched = part.vertices.iter().any(|v| jaw_moves.contains(v));
            assert_eq!(got.mean_vertex_error > 0.0, touched, "{}: {}", part.kind, got.mean_vertex_error);
            let expected_weights = if part.shapes.contains(&jaw) {
                score.per_channel[jaw] / part.shapes.len() as f32
            } else {
                0.0
            };
            assert!((got.weight_mae - expected_weights).abs() < 1e-6, "{}", part.kind);
        }
        assert!(score.parts[0].part == PartKind::MouthAndJaw && score.parts[0].mean_vertex_error > 0.0);
        assert!(score.parts.iter().any(|p| p.part.is_upper() && p.mean_vertex_error == 0.0));
    }
}
