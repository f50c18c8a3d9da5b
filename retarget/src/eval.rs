//! Evaluation of a retargeting, as the paper measures it and against baselines (Sec. 4.2–4.4).
//!
//! [`evaluate`] takes a source animation, both rigs, optionally the trained networks
//! ([`TrainedModels`]) and a [`GroundTruth`] correspondence where the rigs' channels share
//! meaning, and writes a report folder:
//!
//! 1. **Ground truth** (when there is one): weight MAE and mean vertex error of every method's
//!    target animation against the ground truth, and SSIM of their renders.
//! 2. **Baselines** on the same frames: channel-name matching, RBF cross-mapping fitted on `k`
//!    paired poses for each requested `k` (the paper's 31 and 22), and the neutral.
//! 3. **Cycle consistency** source → target → source through both BPNets, MAE and SSIM of the
//!    renders (the paper's Table 2).
//! 4. **BPNet loss ablation**: target BPNets trained with different losses, scored by
//!    re-rendering their predictions on a held-out dataset (the paper's Table 3).
//!
//! Figures: `preview.png` (source | each method | ground truth), `error-maps.png` (per-pixel
//! error of each method's render against the ground truth's), `channels.png` (weight MAE per
//! target channel), `networks.png` (source | `D_t(E(I_s))` | target at BPNet's weights | truth),
//! and each model's loss curve under `curves/`; `report.md` ties them together.
//!
//! ```no_run
//! # fn main() -> retarget::Result<()> {
//! use retarget::eval::{evaluate, EvalSpec, GroundTruth};
//! let ada = blendshape::procedural::builtin("ada").unwrap();
//! let ben = blendshape::procedural::builtin("ben").unwrap();
//! let space = ada.expression_space();
//! let take = space.sample_animation(120, 30.0, Default::default(), 1)?;
//! let truth = GroundTruth::builtin(&ada, &ben);
//! let report = evaluate(&EvalSpec {
//!     truth: Some(&truth),
//!     ..EvalSpec::new("ada → ben", &ada.rig, &ben.rig, &take, &space, "out/eval".as_ref())
//! })?;
//! println!("{}", report.markdown);
//! # Ok(()) }
//! ```

use crate::error::{fail, ResultExt};
use crate::pipeline::{
    image_agreement, post_process, ImageAgreement, NetworkRetargeter, RasterRenderingLoss, TrainedModels,
};
use crate::Result;
use crate::{preview_frames, render_rig, strip, RigSpec};
use blendshape::procedural::BuiltinRig;
use blendshape::{
    Animation, ChannelMap, ExpressionSpace, MatchReport, Profile, Rig, Smoothing, WeightPolicy,
};
use bpnet::RenderingLoss;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The method rows of a report, as named in tables.
pub const NAME_MATCHING: &str = "name matching";
/// The neutral baseline's row.
pub const NEUTRAL: &str = "neutral (all weights 0)";
/// The learned method's row in reports.
pub const OURS: &str = "ReenactNet + BPNet (ours)";
/// The learned method's row before neutral calibration ([`crate::pipeline::calibrate_to_neutral`];
/// the retargeter's output, [`OURS`], is calibrated).
pub const OURS_UNSMOOTHED: &str = "ours without smoothing";
/// The networks' row with the default post-processing, when a calibration profile gives "ours".
pub const OURS_WITHOUT_PROFILE: &str = "ours without the profile";
/// The networks' row before neutral calibration (and smoothing): BPNet's weights as read.
pub const OURS_UNCALIBRATED: &str = "ours without neutral calibration";
/// The row of the target BPNet on the ground-truth target renders, neutral-calibrated against
/// its reading of the target's neutral render: the networks with a perfect ReenactNet (a bound,
/// not a method).
pub const BPNET_ON_TRUTH: &str = "BPNet on ground-truth target renders (bound)";
/// The bound before neutral calibration.
pub const BPNET_ON_TRUTH_UNCALIBRATED: &str = "bound without neutral calibration";

/// The RBF baseline's row for `k` paired poses.
pub fn rbf_label(k: usize) -> String {
    format!("RBF cross-mapping (k = {k})")
}

/// Frames shown in previews.
const PREVIEW_FRAMES: usize = 6;
/// Side of each preview render, pixels.
const PREVIEW_SIZE: usize = 96;
/// Per-pixel error (linear RGB, mean over channels) drawn at full scale in error maps.
const ERROR_MAP_FULL_SCALE: f32 = 0.1;

/// How the target weights that reproduce a source pose are known, where they are.
#[derive(Debug, Clone)]
pub struct GroundTruth {
    /// Source weights → target weights.
    pub map: ChannelMap,
    /// Where it comes from, for reports.
    pub description: String,
}

impl GroundTruth {
    /// The exact correspondence of two built-in rigs (through the facial components each
    /// shape drives).
    pub fn builtin(source: &BuiltinRig, target: &BuiltinRig) -> Self {
        let map = blendshape::procedural::ground_truth_map(source, target);
        let description = format!(
            "exact: the facial components each built-in shape drives ({} of {} target shapes covered)",
            covered(&map),
            map.target_count()
        );
        Self { map, description }
    }

    /// Channels that share names share meaning (ICT-FaceKit → MakeHuman ARKit units, one ICT
    /// identity → another): the name-mapped ground truth.
    pub fn by_names(source: &Rig, target: &Rig) -> Self {
        let (s, t): (Vec<&str>, Vec<&str>) = (source.shape_names().collect(), target.shape_names().collect());
        let map = ChannelMap::by_name(&s, &t);
        let description = format!(
            "channel names share meaning ({} of {} target shapes matched by name; name matching is then \
             the ground truth itself, an upper bound)",
            covered(&map),
            map.target_count()
        );
        Self { map, description }
    }

    /// Target shapes the correspondence drives.
    pub fn covered(&self) -> usize {
        covered(&self.map)
    }

    /// `choice` for these rigs: `auto` is the exact correspondence of two built-in rigs, else
    /// the names where they cover at least half of the target's shapes, else none.
    pub fn choose(
        choice: TruthChoice,
        source_spec: &RigSpec,
        source: &Rig,
        target_spec: &RigSpec,
        target: &Rig,
    ) -> Result<Option<Self>> {
        let builtins = match (source_spec, target_spec) {
            (RigSpec::Builtin(s), RigSpec::Builtin(t)) => {
                Some((crate::rigs::builtin(s)?, crate::rigs::builtin(t)?))
            }
            _ => None,
        };
        Ok(match choice {
            TruthChoice::None => None,
            TruthChoice::Names => Some(Self::by_names(source, target)),
            TruthChoice::Builtin => match builtins {
                Some((s, t)) => Some(Self::builtin(&s, &t)),
                None => fail!(Settings, "--truth builtin needs two built-in rigs (builtin:NAME)"),
            },
            TruthChoice::Auto => match builtins {
                Some((s, t)) => Some(Self::builtin(&s, &t)),
                None => {
                    let names = Self::by_names(source, target);
                    (2 * names.covered() >= target.shape_count()).then_some(names)
                }
            },
        })
    }
}

fn covered(map: &ChannelMap) -> usize {
    map.rows().iter().filter(|r| !r.is_empty()).count()
}

/// Which [`GroundTruth`] an evaluation uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TruthChoice {
    /// See [`GroundTruth::choose`].
    Auto,
    /// [`GroundTruth::builtin`].
    Builtin,
    /// [`GroundTruth::by_names`].
    Names,
    /// No ground truth: cycle consistency, the ablation and previews only.
    None,
}

impl std::str::FromStr for TruthChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "builtin" => Ok(Self::Builtin),
            "names" => Ok(Self::Names),
            "none" => Ok(Self::None),
            _ => Err(format!("`{s}` is not a ground truth (auto, builtin, names or none)")),
        }
    }
}

/// What to evaluate; [`EvalSpec::new`] fills the defaults.
pub struct EvalSpec<'a> {
    /// Report title.
    pub title: String,
    /// The rig the animation is for.
    pub source: &'a Rig,
    /// The rig it is retargeted to.
    pub target: &'a Rig,
    /// The source animation, on the source rig's channels.
    pub animation: &'a Animation,
    /// The source rig's expression space: RBF's paired poses are sampled from it.
    pub pose_space: &'a ExpressionSpace,
    /// The correspondence that gives target ground truth, if the rigs have one.
    pub truth: Option<&'a GroundTruth>,
    /// Paired poses of each RBF cross-mapping baseline (the neutral plus `k − 1` sampled
    /// poses, each paired with its ground-truth target pose as an animator would by hand).
    pub rbf_poses: Vec<usize>,
    /// The learned pipeline, if trained.
    pub models: Option<&'a TrainedModels>,
    /// Seed of the RBF pose sampling.
    pub seed: u64,
    /// Report folder.
    pub out: &'a Path,
    /// Markdown appended to the report (the demo's training figures).
    pub appendix: String,
    /// The filter over time on the networks' output (and the bound's).
    pub smoothing: Smoothing,
    /// A calibration profile for the networks' output; the report then scores "ours" with it
    /// and without it.
    pub profile: Option<&'a Profile>,
}

impl<'a> EvalSpec<'a> {
    /// No ground truth and no models yet; RBF with the paper's k = 31 and 22; seed 0.
    pub fn new(
        title: &str,
        source: &'a Rig,
        target: &'a Rig,
        animation: &'a Animation,
        pose_space: &'a ExpressionSpace,
        out: &'a Path,
    ) -> Self {
        Self {
            title: title.into(),
            source,
            target,
            animation,
            pose_space,
            truth: None,
            rbf_poses: vec![31, 22],
            models: None,
            seed: 0,
            out,
            appendix: String::new(),
            smoothing: Smoothing::DEFAULT,
            profile: None,
        }
    }
}

/// Figures of one retargeting method against the ground truth.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Score {
    /// Method name.
    pub method: String,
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
    /// The shared latent on the same frames of both rigs, where the ground truth is known.
    pub latent: Option<crate::pipeline::LatentAgreement>,
    /// The ablation: each BPNet's loss and its re-rendered agreement with held-out renders.
    pub ablation: Vec<(String, Agreement)>,
    /// Neutral in, neutral out: the networks on the rigs' rest poses.
    pub neutral: crate::pipeline::NeutralCheck,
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

/// What [`evaluate`] produced.
#[derive(Debug, Clone)]
pub struct EvalReport {
    /// One row per method (empty without ground truth).
    pub scores: Vec<Score>,
    /// The learned pipeline's figures, when it ran.
    pub networks: Option<NetworkEval>,
    /// How the animation's channels matched the target's names.
    pub match_report: MatchReport,
    /// Frame whose meshes were written.
    pub busiest_frame: usize,
    /// Every file written.
    pub files: Vec<PathBuf>,
    /// The report's Markdown (also in `report.md`).
    pub markdown: String,
    /// Jitter of the ground-truth take (what a method's jitter is measured against).
    pub truth_jitter: Option<Jitter>,
}

/// The target animation by RBF cross-mapping from `k` paired poses: the neutral and `k − 1`
/// poses sampled from `space` (seeded), each paired with its ground-truth target pose.
pub fn rbf_baseline(
    animation: &Animation,
    space: &ExpressionSpace,
    target: &Rig,
    truth: &GroundTruth,
    k: usize,
    seed: u64,
) -> Result<Animation> {
    if !(2..=blendshape::rbf::MAX_EXAMPLES).contains(&k) {
        fail!(
            Settings,
            "RBF cross-mapping takes 2 to {} paired poses, not {k}",
            blendshape::rbf::MAX_EXAMPLES
        );
    }
    let n = animation.channels().len();
    let mut paired_source = vec![vec![0.0; n]];
    let poses = space.sample_poses(k - 1, seed ^ 0x5eed);
    paired_source.extend(poses.chunks(n.max(1)).map(<[f32]>::to_vec));
    let paired_target: Vec<Vec<f32>> = paired_source
        .iter()
        .map(|s| {
            let mut t = vec![0.0; target.shape_count()];
            truth.map.apply(s, &mut t);
            t
        })
        .collect();
    let rbf = blendshape::RbfMap::fit(&paired_source, &paired_target, 1e-6)?;
    let mut values = vec![0.0; animation.frame_count() * target.shape_count()];
    for (f, out) in values.chunks_mut(target.shape_count().max(1)).enumerate() {
        rbf.apply(animation.frame(f), out);
        let clamped = target.check_weights(out, (0.0, 1.0), WeightPolicy::Clamp)?;
        out.copy_from_slice(&clamped);
    }
    Ok(Animation::new(target.shape_names().map(str::to_string).collect(), animation.frame_rate(), values)?)
}

/// Scores target animation `predicted` against `truth` (same rig, same frames); the render SSIM
/// is left NaN for [`evaluate`] to fill.
pub fn score(method: &str, rig: &Rig, predicted: &Animation, truth: &Animation) -> Result<Score> {
    if predicted.frame_count() != truth.frame_count() || predicted.channels() != truth.channels() {
        fail!("{method}: predicted and ground-truth animations differ in frames or channels");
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
    let errors: Vec<f32> = ours
        .par_iter()
        .zip(&truth_meshes)
        .map(|(a, b)| {
            a.iter()
                .zip(b)
                .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
                .sum::<f32>()
                / a.len().max(1) as f32
        })
        .collect();
    Ok(Score {
        method: method.into(),
        weight_mae,
        mean_vertex_error: (errors.iter().map(|&e| e as f64).sum::<f64>() / frames as f64) as f32,
        worst_frame_vertex_error: errors.iter().copied().fold(0.0, f32::max),
        render_ssim: f64::NAN,
        jitter: Jitter::of_meshes(predicted, &ours),
        per_channel: per_channel.iter().map(|&e| (e / frames as f64) as f32).collect(),
    })
}

/// A method's name in chart legends: `RBF cross-mapping (k = 31)` → `RBF k=31`.
pub(crate) fn short_label(name: &str) -> String {
    match name {
        NAME_MATCHING => "names".into(),
        OURS => "ours".into(),
        OURS_UNCALIBRATED => "ours raw".into(),
        OURS_UNSMOOTHED => "ours unsmoothed".into(),
        OURS_WITHOUT_PROFILE => "ours default".into(),
        BPNET_ON_TRUTH => "BPNet on truth".into(),
        BPNET_ON_TRUTH_UNCALIBRATED => "bound raw".into(),
        n => match n.strip_prefix("RBF cross-mapping (k = ").and_then(|k| k.strip_suffix(')')) {
            Some(k) => format!("RBF k={k}"),
            None => n.into(),
        },
    }
}

/// A file-name slug of a method name: `RBF cross-mapping (k = 31)` → `rbf-cross-mapping-k-31`,
/// the networks' row → `ours`.
fn slug(name: &str) -> String {
    if name == OURS {
        return "ours".into();
    }
    let mut out = String::new();
    for c in name.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    out.trim_end_matches('-').to_string()
}

/// |a − b| per pixel (linear RGB composited over the strip background, mean over channels) as
/// a black → red → yellow → white heat map, full scale at [`ERROR_MAP_FULL_SCALE`].
fn error_map(a: &raster::Frame, b: &raster::Frame) -> raster::Frame {
    let background = glam::Vec3::splat(0.15);
    let over = |f: &raster::Frame, i: usize| f.color[i] * f.alpha[i] + background * (1.0 - f.alpha[i]);
    let color = (0..a.color.len())
        .map(|i| {
            let d = (over(a, i) - over(b, i)).abs();
            let t = ((d.x + d.y + d.z) / 3.0 / ERROR_MAP_FULL_SCALE).clamp(0.0, 1.0) * 3.0;
            glam::Vec3::new(t.min(1.0), (t - 1.0).clamp(0.0, 1.0), (t - 2.0).clamp(0.0, 1.0))
        })
        .collect();
    raster::Frame { width: a.width, height: a.height, color, alpha: vec![1.0; a.color.len()] }
}

/// Whether the animated preview shows method `name` (source | each method | ground truth): not
/// the neutral (it does not move), not the variants of ours or the bound without one of their
/// steps, not name matching where it is the ground truth itself (its score is exact).
fn animated_column(name: &str, score: Option<&Score>) -> bool {
    let variant =
        [NEUTRAL, OURS_UNCALIBRATED, OURS_UNSMOOTHED, OURS_WITHOUT_PROFILE, BPNET_ON_TRUTH_UNCALIBRATED]
            .contains(&name);
    let is_truth = name == NAME_MATCHING && score.is_some_and(|s| s.weight_mae == 0.0);
    !variant && !is_truth
}

/// Channels shown in the report's plot over time.
const TIME_PLOT_CHANNELS: usize = 4;

/// The `n` channels of `animation` that move most (largest standard deviation over frames), most
/// first.
fn most_active_channels(animation: &Animation, n: usize) -> Vec<usize> {
    let (frames, k) = (animation.frame_count().max(1) as f64, animation.channels().len());
    let mut spread: Vec<(usize, f64)> = (0..k)
        .map(|j| {
            let values = (0..animation.frame_count()).map(|f| animation.frame(f)[j] as f64);
            let mean = values.clone().sum::<f64>() / frames;
            (j, values.map(|v| (v - mean).powi(2)).sum::<f64>() / frames)
        })
        .collect();
    spread.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    spread.into_iter().take(n).map(|(j, _)| j).collect()
}

/// Runs the evaluation `spec` describes and writes its report under `spec.out`.
pub fn evaluate(spec: &EvalSpec) -> Result<EvalReport> {
    let (source, target, animation, out) = (spec.source, spec.target, spec.animation, spec.out);
    if animation.channels().len() != source.shape_count() {
        fail!(
            "the animation has {} channels, the source rig {} {} shapes",
            animation.channels().len(),
            source.name(),
            source.shape_count()
        );
    }
    if animation.frame_count() == 0 {
        fail!("the source animation has no frames");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut files = Vec::new();
    let mut keep = |path: PathBuf| -> PathBuf {
        files.push(path.clone());
        path
    };
    let target_names: Vec<String> = target.shape_names().map(str::to_string).collect();

    let truth = spec
        .truth
        .map(|t| animation.map_to_rig(&t.map, target, (0.0, 1.0), WeightPolicy::Clamp))
        .transpose()?;
    let by_name = ChannelMap::by_name(animation.channels(), &target_names);
    let named = animation.map_to_rig(&by_name, target, (0.0, 1.0), WeightPolicy::Clamp)?;

    // Methods: baselines, then the networks.
    let mut methods: Vec<(String, Animation)> = vec![(NAME_MATCHING.into(), named)];
    if let (Some(truth_map), Some(truth)) = (spec.truth, &truth) {
        for &k in &spec.rbf_poses {
            let rbf = rbf_baseline(animation, spec.pose_space, target, truth_map, k, spec.seed)?;
            methods.push((rbf_label(k), rbf));
        }
        let zero = vec![0.0; truth.values().len()];
        methods.push((NEUTRAL.into(), Animation::new(target_names.clone(), animation.frame_rate(), zero)?));
    }
    let mut networks = None;
    let mut network_images = None;
    if let Some(models) = spec.models {
        let mut nets = NetworkRetargeter::load(
            source,
            target,
            &models.reenact,
            &models.target_bpnet,
            models.source_bpnet.as_deref(),
            models.shadows,
        )?;
        nets.smoothing = spec.smoothing;
        if let Some(profile) = spec.profile {
            profile.check_channels(&target_names)?;
            nets.profile = profile.clone();
        }
        let result = nets.retarget(animation)?;
        let (cycle, cycle_neutral) = match &nets.source_bpnet {
            Some(_) => (Some(nets.cycle(&result)?), Some(nets.cycle_neutral_reference(&result)?)),
            None => (None, None),
        };
        let ablation = ablation(target, models)?;
        let frames = preview_frames(&result.animation, PREVIEW_FRAMES);
        let mut grid = Vec::new();
        let predicted = nets.render_target(&result.animation)?;
        let truth_renders = match &truth {
            Some(t) => Some(nets.render_target(t)?),
            None => None,
        };
        let neutral_check = nets.neutral_check()?;
        let (mut reenactment, mut latent) = (None, None);
        if let (Some(t), Some(renders)) = (&truth, &truth_renders) {
            let (ours, neutral) = nets.reenactment_against_truth(&result, renders)?;
            reenactment = Some([Agreement::from(ours), Agreement::from(neutral)]);
            latent = Some(nets.latent_against_truth(&result, renders)?);
            let bound = nets.predict_from_target_renders(renders, t.frame_rate())?;
            let calibrated = crate::pipeline::calibrated_to_neutral(&bound, &neutral_check.bpnet_weights)?;
            methods.push((BPNET_ON_TRUTH.into(), spec.smoothing.apply(&calibrated)?));
            methods.push((BPNET_ON_TRUTH_UNCALIBRATED.into(), bound));
        }
        for &f in &frames {
            let mut row =
                vec![result.source_images[f].clone(), result.reenacted[f].clone(), predicted[f].clone()];
            if let Some(t) = &truth_renders {
                row.push(t[f].clone());
            }
            grid.push(row);
        }
        network_images = Some(grid);
        networks = Some(NetworkEval {
            image_size: nets.reenactor.image_size(),
            cycle: cycle.map(Agreement::from),
            cycle_neutral: cycle_neutral.map(Agreement::from),
            retarget_fps: result.frames_per_second,
            reenactment,
            latent,
            ablation,
            neutral: neutral_check,
        });
        if spec.profile.is_some() {
            let neutral = nets.neutral_weights()?;
            let (_, default) =
                post_process(&result.uncalibrated, &neutral, &Profile::default(), spec.smoothing)?;
            methods.push((OURS_WITHOUT_PROFILE.into(), default));
        }
        if spec.smoothing != Smoothing::Off {
            methods.push((OURS_UNSMOOTHED.into(), result.unsmoothed));
        }
        methods.push((OURS_UNCALIBRATED.into(), result.uncalibrated));
        methods.push((OURS.into(), result.animation));
    }

    // Scores against the ground truth, and SSIM of renders on the preview frames.
    let frames = preview_frames(animation, PREVIEW_FRAMES);
    let mut scores = Vec::new();
    let truth_jitter = truth.as_ref().map(|t| Jitter::of(target, t)).transpose()?;
    if let Some(truth) = &truth {
        for (name, anim) in &methods {
            scores.push(Score { render_ssim: 0.0, ..score(name, target, anim, truth)? });
        }
    }
    let mut preview_rows = vec![Vec::new(); methods.len() + 1 + truth.is_some() as usize];
    let mut error_rows = vec![Vec::new(); if truth.is_some() { methods.len() } else { 0 }];
    for &f in &frames {
        preview_rows[0].push(render_rig(source, animation.frame(f), PREVIEW_SIZE)?);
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
                error_rows[m].push(error_map(&render, t));
            }
            preview_rows[m + 1].push(render);
        }
        if let Some(t) = truth_render {
            preview_rows[methods.len() + 1].push(t);
        }
    }

    // Files.
    animation.write_csv(&keep(out.join("source.csv")))?;
    for (name, anim) in &methods {
        if name != NEUTRAL {
            anim.write_csv(&keep(out.join(format!("target-{}.csv", slug(name)))))?;
        }
    }
    if let Some(t) = &truth {
        t.write_json(&keep(out.join("target-ground-truth.json")))?;
    }
    let energy = |f: usize| animation.frame(f).iter().sum::<f32>();
    let busiest = (0..animation.frame_count()).max_by(|&a, &b| energy(a).total_cmp(&energy(b))).unwrap_or(0);
    let mesh_dir = out.join("meshes");
    std::fs::create_dir_all(&mesh_dir).with_context(|| format!("creating {}", mesh_dir.display()))?;
    let mut meshes: Vec<(String, &Rig, &[f32])> = vec![("source".into(), source, animation.frame(busiest))];
    for (name, anim) in methods.iter().filter(|(n, _)| n == NAME_MATCHING || n == OURS) {
        meshes.push((format!("target-{}", slug(name)), target, anim.frame(busiest)));
    }
    if let Some(t) = &truth {
        meshes.push(("target-ground-truth".into(), target, t.frame(busiest)));
    }
    for (label, rig, weights) in meshes {
        let path = keep(mesh_dir.join(format!("{label}-frame{busiest:04}.obj")));
        blendshape::obj::write_obj(&path, &rig.evaluate(weights)?, rig.triangles(), rig.uvs())?;
    }
    raster::write_png(&strip(&preview_rows), &keep(out.join("preview.png")), raster::ColorEncoding::Srgb)?;
    let mut columns: Vec<(&Rig, &Animation)> = vec![(source, animation)];
    for (m, (name, anim)) in methods.iter().enumerate() {
        if animated_column(name, scores.get(m)) {
            columns.push((target, anim));
        }
    }
    if let Some(t) = &truth {
        columns.push((target, t));
    }
    // The whole take animated: a GIF always, an MP4 too where ffmpeg is installed.
    let mut animated = vec![keep(out.join("preview.gif"))];
    if crate::ffmpeg_available() {
        animated.push(keep(out.join("preview.mp4")));
    }
    crate::write_take_animations(&columns, &animated.iter().map(PathBuf::as_path).collect::<Vec<_>>())?;
    if truth.is_some() {
        raster::write_png(
            &strip(&error_rows),
            &keep(out.join("error-maps.png")),
            raster::ColorEncoding::Srgb,
        )?;
        let legend: Vec<String> =
            methods.iter().map(|(n, _)| n.as_str()).filter(|n| *n != NEUTRAL).map(short_label).collect();
        let legend: Vec<&str> = legend.iter().map(String::as_str).collect();
        let rows: Vec<(String, Vec<f64>)> = target_names
            .iter()
            .enumerate()
            .map(|(j, name)| {
                let values =
                    scores.iter().filter(|s| s.method != NEUTRAL).map(|s| s.per_channel[j] as f64).collect();
                (name.clone(), values)
            })
            .collect();
        trainkit::plot::bar_chart(
            "weight MAE per target channel",
            &legend,
            &rows,
            &keep(out.join("channels.png")),
        )?;
    }
    if let Some(t) = &truth {
        let shown: Vec<&(String, Animation)> = methods
            .iter()
            .filter(|(n, _)| {
                n == OURS
                    || n == OURS_UNSMOOTHED
                    || spec.rbf_poses.first().map(|&k| rbf_label(k)) == Some(n.clone())
            })
            .collect();
        let mut legend = vec!["truth".to_string()];
        legend.extend(shown.iter().map(|(n, _)| short_label(n)));
        let legend: Vec<&str> = legend.iter().map(String::as_str).collect();
        let channel = |a: &Animation, j: usize| -> Vec<f64> {
            (0..a.frame_count()).map(|f| a.frame(f)[j] as f64).collect()
        };
        let panels: Vec<(String, Vec<Vec<f64>>)> = most_active_channels(t, TIME_PLOT_CHANNELS)
            .into_iter()
            .map(|j| {
                let mut series = vec![channel(t, j)];
                series.extend(shown.iter().map(|(_, a)| channel(a, j)));
                (target_names[j].clone(), series)
            })
            .collect();
        trainkit::plot::time_series(
            "most active target channels over time",
            &legend,
            &panels,
            t.frame_rate() as f64,
            &keep(out.join("over-time.png")),
        )?;
    }
    let mut curves = Vec::new();
    if let (Some(models), Some(grid), Some(n)) = (spec.models, &network_images, &networks) {
        trainkit::write_grid(grid, n.image_size, &keep(out.join("networks.png")))?;
        let curve_dir = out.join("curves");
        let all = [Some(&models.reenact), Some(&models.target_bpnet), models.source_bpnet.as_ref()];
        for checkpoint in all.into_iter().flatten().chain(&models.ablation) {
            let Some(dir) = checkpoint.parent() else { continue };
            let curve = dir.join("loss.png");
            if curve.is_file() {
                std::fs::create_dir_all(&curve_dir)?;
                let name =
                    dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or("model".into());
                let copy = curve_dir.join(format!("{name}.png"));
                if !curves.contains(&name) {
                    std::fs::copy(&curve, &copy)
                        .with_context(|| format!("copying {} to {}", curve.display(), copy.display()))?;
                    keep(copy);
                    curves.push(name);
                }
            }
        }
    }
    let markdown =
        report_markdown(spec, &scores, truth_jitter, &by_name.report, busiest, networks.as_ref(), &curves);
    atomicfile::write(&keep(out.join("report.md")), markdown.as_bytes())?;
    atomicfile::write(
        &keep(out.join("scores.json")),
        serde_json::to_string_pretty(
            &serde_json::json!({ "scores": scores, "networks": networks, "truth_jitter": truth_jitter }),
        )?
        .as_bytes(),
    )?;
    Ok(EvalReport {
        scores,
        networks,
        match_report: by_name.report,
        busiest_frame: busiest,
        files,
        markdown,
        truth_jitter,
    })
}

/// Each ablation BPNet's predictions on the held-out renders, re-rendered with each sample's
/// own rendering parameters, against those renders.
fn ablation(target: &Rig, models: &TrainedModels) -> Result<Vec<(String, Agreement)>> {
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
    let mut rows = Vec::new();
    for path in &models.ablation {
        let predictor = crate::pipeline::load_bpnet(path, target)?;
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
        let predicted = NetworkRetargeter::predict(&predictor, &truth)?;
        let renders: Vec<Vec<u8>> = predicted
            .par_iter()
            .enumerate()
            .map(|(i, w)| Ok(provider.preview(i, w)?.expect("the raster provider always draws")))
            .collect::<Result<_, trainkit::TrainError>>()?;
        let agreement = image_agreement(&renders, &truth, data.manifest.view.size, None)?;
        rows.push((predictor.config.mode.name().to_string(), agreement.into()));
    }
    Ok(rows)
}

fn report_markdown(
    spec: &EvalSpec,
    scores: &[Score],
    truth_jitter: Option<Jitter>,
    report: &MatchReport,
    busiest: usize,
    networks: Option<&NetworkEval>,
    curves: &[String],
) -> String {
    let (source, target) = (spec.source, spec.target);
    let mut md = format!(
        "# {}\n\n{} frames at {} fps. Source `{}`: {} vertices, {} shapes. Target `{}`: {} vertices, {} shapes.\n\n",
        spec.title,
        spec.animation.frame_count(),
        spec.animation.frame_rate(),
        source.name(),
        source.vertex_count(),
        source.shape_count(),
        target.name(),
        target.vertex_count(),
        target.shape_count()
    );
    match spec.truth {
        Some(truth) => {
            md.push_str(&format!("Ground truth: {}.\n\n", truth.description));
            md.push_str(
                "| method | weight MAE | mean vertex error | worst frame | render SSIM | vertex jitter (× truth) |\n\
                 |---|---|---|---|---|---|\n",
            );
            let truth_vertices = truth_jitter.map_or(f64::NAN, |j| j.vertices);
            for s in scores {
                md.push_str(&format!(
                    "| {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.2e} ({:.2}×) |\n",
                    s.method,
                    s.weight_mae,
                    s.mean_vertex_error,
                    s.worst_frame_vertex_error,
                    s.render_ssim,
                    s.jitter.vertices,
                    s.jitter.vertices / truth_vertices
                ));
            }
            if let Some(j) = truth_jitter {
                md.push_str(&format!(
                    "| ground truth | | | | | {:.2e} (1×) |\n\nJitter: mean length of each vertex's second \
                     difference over frames, `p[f+1] − 2p[f] + p[f−1]`, in rig units per frame²; the \
                     ground truth's weights jitter {:.4} per frame², ours {}.\n\n\
                     ![channels over time](over-time.png)\n\nThe target channels that move most in the \
                     ground truth, over the take.\n",
                    j.vertices,
                    j.weights,
                    scores
                        .iter()
                        .find(|s| s.method == OURS)
                        .map_or("not run".into(), |s| format!("{:.4}", s.jitter.weights))
                ));
            }
            md.push_str(&format!(
                "\nVertex errors in the target rig's units ({:?}). RBF pairs: the neutral and k − 1 poses \
                 sampled from the source's expression space (seed {}), each paired with its ground-truth \
                 target pose.\n\n![preview](preview.png)\n\nRows: the source, the target by each method \
                 above, the ground truth. The whole take: [preview.gif](preview.gif) (and preview.mp4 where \
                 ffmpeg is installed): source, {}, ground truth.\n\n![error maps](error-maps.png)\n\nPer-pixel error of each \
                 method's render against the ground truth's (rows as the table; white = {} or more).\n\n\
                 ![per-channel error](channels.png)\n",
                target.units(),
                spec.seed,
                scores
                    .iter()
                    .filter(|s| animated_column(&s.method, Some(s)))
                    .map(|s| short_label(&s.method))
                    .collect::<Vec<_>>()
                    .join(", "),
                ERROR_MAP_FULL_SCALE
            ));
        }
        None => md.push_str(
            "No ground truth for this pair of rigs (their channels share no meaning): cycle consistency \
             and previews only.\n\n![preview](preview.png)\n\nRows: the source, the target by name matching, \
             by the networks. The whole take: [preview.gif](preview.gif).\n",
        ),
    }
    if let Some(n) = networks {
        md.push_str(&format!(
            "\n## ReenactNet + BPNet ({}²)\n\n![networks](networks.png)\n\nColumns: source render, reenacted \
             image D_t(E(I_s)), target rendered at BPNet's weights{}.\n\n- Retargeting: {:.1} frames/s \
             (render, reenact, predict).\n",
            n.image_size,
            if spec.truth.is_some() { ", target ground truth" } else { "" },
            n.retarget_fps
        ));
        match (n.cycle, n.cycle_neutral) {
            (Some(c), Some(z)) => {
                md.push_str(&format!(
                    "- Cycle consistency source → target → source (renders): MAE {:.4}, SSIM {:.4} (paper, 128²: \
                     MAE 0.016–0.017, SSIM 0.886–0.895); a cycle that always returned the neutral pose would \
                     score MAE {:.4}, SSIM {:.4}.\n",
                    c.mae, c.ssim, z.mae, z.ssim
                ));
                if let (Some(cr), Some(zr)) = (c.region_mae, z.region_mae) {
                    md.push_str(&format!(
                        "- The same where the source's expression shows (pixels differing from its neutral \
                         render): cycle MAE {cr:.4}, neutral pose {zr:.4} (lower is better; equal means the \
                         cycle carries no expression).\n"
                    ));
                }
            }
            _ => md.push_str("- Cycle consistency: not measured (no source BPNet given).\n"),
        }
        if let Some([r, z]) = n.reenactment {
            md.push_str(&format!(
                "- ReenactNet alone: reenacted images against the target rendered at the ground truth, \
                 MAE {:.4}, SSIM {:.4}; where the expression shows (pixels where the truth differs from \
                 the target's neutral render) MAE {:.4}, the neutral render's {:.4} (lower is better; \
                 equal means the reenactment carries no expression). The row \"{BPNET_ON_TRUTH}\" above \
                 is BPNet on those ground-truth renders: the gap between it and ours is ReenactNet's.\n",
                r.mae,
                r.ssim,
                r.region_mae.unwrap_or(f64::NAN),
                z.region_mae.unwrap_or(f64::NAN)
            ));
        }
        if let Some(l) = n.latent {
            md.push_str(&format!(
                "- Shared latent: the codes of a frame's source render and of its ground-truth target \
                 render lie {:.3} apart (squared distance over the target codes' spread; 0 = one code \
                 per expression), against {:.3} for unrelated frames (2 for two sets from one \
                 distribution, more when the identities' codes sit apart).\n",
                l.paired, l.unpaired
            ));
        }
        let z = &n.neutral;
        md.push_str(&format!(
            "- Neutral in, neutral out: BPNet on the target's neutral render predicts weights of mean {:.4}, \
             at most {:.3} (`{}`); the whole chain on the source's neutral frame, mean {:.4}, at most {:.3} \
             (`{}`); the reenacted source neutral is MAE {:.4} from the target's neutral render (all 0 is \
             right). The chain's output is neutral-calibrated: each weight w becomes (w − n) / (1 − n), clamped \
             to [0, 1], with n the chain's weight for the source's neutral frame (the bound likewise with \
             BPNet's reading of the target's neutral render); the rows \"{OURS_UNCALIBRATED}\" and \
             \"{BPNET_ON_TRUTH_UNCALIBRATED}\" are the same before it.\n",
            z.bpnet_mean, z.bpnet_max.0, z.bpnet_max.1, z.ours_mean, z.ours_max.0, z.ours_max.1, z.reenacted_mae
        ));
        if !n.ablation.is_empty() {
            md.push_str(
                "\n### BPNet loss ablation (held-out target renders)\n\n| training loss | PSNR (dB) | SSIM | MAE |\n|---|---|---|---|\n",
            );
            for (mode, a) in &n.ablation {
                md.push_str(&format!("| {mode} | {:.2} | {:.4} | {:.4} |\n", a.psnr, a.ssim, a.mae));
            }
            md.push_str(
                "\nPaper (Man B, 128²): L_r only 34.41 dB / 0.966, L_w only 37.66 / 0.973, both 38.65 / 0.977.\n",
            );
        }
        if !curves.is_empty() {
            md.push_str("\n### Loss curves\n\n");
            for c in curves {
                md.push_str(&format!("![{c}](curves/{c}.png)\n"));
            }
        }
    }
    md.push_str(&spec.appendix);
    md.push_str(&format!(
        "\n## Name matching\n\n```\n{report}```\n\nMeshes of frame {busiest} are in `meshes/`.\n"
    ));
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs_are_file_names() {
        assert_eq!(slug(&rbf_label(31)), "rbf-cross-mapping-k-31");
        assert_eq!(slug(OURS), "ours");
        assert_eq!(slug(NAME_MATCHING), "name-matching");
        assert_eq!(short_label(&rbf_label(22)), "RBF k=22");
    }

    #[test]
    fn error_map_is_black_where_equal_and_bright_where_not() {
        let frame = |c: f32| raster::Frame {
            width: 2,
            height: 1,
            color: vec![glam::Vec3::splat(c), glam::Vec3::splat(0.5)],
            alpha: vec![1.0; 2],
        };
        let map = error_map(&frame(0.9), &frame(0.1));
        assert_eq!(map.color[1], glam::Vec3::ZERO);
        assert_eq!(map.color[0], glam::Vec3::ONE);
    }

    #[test]
    fn truth_choices_parse_and_auto_picks_by_rig_kind() {
        assert_eq!("names".parse::<TruthChoice>().unwrap(), TruthChoice::Names);
        assert!("exact".parse::<TruthChoice>().unwrap_err().contains("auto, builtin"));
        let (ada, ben) = (crate::rigs::builtin("ada").unwrap(), crate::rigs::builtin("ben").unwrap());
        let specs = (RigSpec::Builtin("ada".into()), RigSpec::Builtin("ben".into()));
        let auto = GroundTruth::choose(TruthChoice::Auto, &specs.0, &ada.rig, &specs.1, &ben.rig).unwrap();
        assert!(auto.unwrap().description.starts_with("exact"));
        let manifest = RigSpec::Manifest("a.toml".into());
        let err =
            GroundTruth::choose(TruthChoice::Builtin, &manifest, &ada.rig, &specs.1, &ben.rig).unwrap_err();
        assert!(err.to_string().contains("built-in"), "{err}");
        // ada's ARKit names cover all of ben's merged shapes.
        let names = GroundTruth::choose(TruthChoice::Auto, &manifest, &ada.rig, &specs.1, &ben.rig).unwrap();
        assert!(names.unwrap().description.contains("matched by name"));
    }
}
