//! The README's main job on built-in rigs ([`demo`]).

use crate::error::{fail, ResultExt};
use crate::eval::{self, Score};
use crate::recipe::{Recipe, RigWithSpace, Trained};
use crate::regions::PatchRecipe;
use crate::rigs::builtin;
use crate::train::RunOptions;
use crate::{Pair, Result, SourceTake};
use blendshape::AnimationStyle;
use std::path::PathBuf;

/// Options of [`demo`].
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Built-in source rig.
    pub source: String,
    /// Built-in target rig.
    pub target: String,
    /// Frames of the held-out source animation.
    pub frames: usize,
    /// Frames per second of that animation.
    pub frame_rate: f32,
    /// Seed of the held-out take and the baselines (the networks' is the recipe's).
    pub seed: u64,
    /// Output folder.
    pub out: PathBuf,
    /// Train and run the networks with this recipe, and (for shaded renders) the BPNet loss ablation beside
    /// it ([`Recipe::demo`] by default; `None`: baselines only).
    pub networks: Option<Recipe>,
    /// Where datasets and training report progress (none: silent).
    pub progress: trainkit::ProgressSink,
    /// Set on Ctrl-C: training stops after a checkpoint; rerunning the demo resumes.
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            source: "ada".into(),
            target: "ben".into(),
            frames: 240,
            frame_rate: 30.0,
            seed: 7,
            out: "out/demo".into(),
            networks: Some(Recipe::demo()),
            progress: None,
            stop: None,
        }
    }
}

/// What [`demo`] produced.
#[derive(Debug, Clone)]
pub struct DemoReport {
    /// The learned pipeline's figures, when it ran.
    pub networks: Option<NetworkFigures>,
    /// One row per method against the ground truth.
    pub scores: Vec<Score>,
    /// How the source channels matched the target's names.
    pub match_report: blendshape::MatchReport,
    /// Every file written.
    pub files: Vec<PathBuf>,
}

/// The main job on built-in rigs; writes its artefacts under `options.out`: a held-out source
/// performance sampled from the source rig's expression space, the networks trained on
/// rendered datasets (unless `options.networks` is `None`), and [`eval::evaluate`] against the
/// exact ground truth the built-in rigs carry, with the baselines and the ablation.
pub fn demo(options: &DemoOptions) -> Result<DemoReport> {
    let source = builtin(&options.source)?;
    let target = builtin(&options.target)?;
    if options.frames == 0 {
        fail!(Settings, "the demo's take needs at least one frame");
    }
    let out = &options.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let space = source.expression_space();
    let sampled = space.sample_animation(
        options.frames,
        options.frame_rate,
        AnimationStyle::default(),
        options.seed,
    )?;
    let take = SourceTake::on_rig(sampled, &source.rig)?;
    // Checked before the networks train, not after: a take that holds the rest pose has
    // nothing to score (a short one may, its first key being the neutral).
    if take.weights().values().iter().all(|&w| w == 0.0) {
        fail!(
            Settings,
            "the demo's take of {} frames (seed {}) holds the rest pose throughout: ask for more frames",
            options.frames,
            options.seed
        );
    }
    let truth = eval::GroundTruth::builtin(&source, &target);

    let trained = match &options.networks {
        Some(recipe) => {
            let run =
                RunOptions { resume: true, progress: options.progress.clone(), stop: options.stop.clone() };
            let target_space = target.expression_space();
            let rigs = Pair {
                source: RigWithSpace { rig: &source.rig, space: &space },
                target: RigWithSpace { rig: &target.rig, space: &target_space },
            };
            let mut trained = recipe.train(rigs, out, &run, |_| {})?;
            // The ablation compares the rendering loss, which compares shaded renders.
            if recipe.images.is_shaded() {
                recipe.train_ablation(rigs, &mut trained, out, &run)?;
            }
            Some((recipe, trained))
        }
        None => None,
    };
    let started = std::time::Instant::now();
    let title = format!("Retargeting demo: `{}` → `{}`", options.source, options.target);
    let spec = eval::EvalSpec {
        truth: Some(&truth),
        rbf_poses: vec![RBF_POSES],
        seed: options.seed,
        models: trained.as_ref().map(|(_, t)| &t.models),
        ..eval::EvalSpec::new(&title, &source.rig, &target.rig, &take, &space)
    };
    let report = eval::evaluate(&spec)?;
    let appendix = trained.as_ref().map(|(recipe, t)| training_markdown(recipe, t)).unwrap_or_default();
    let mut files = crate::report::write(&spec, &report, out, &appendix)?.files;
    let networks = match (trained, report.networks) {
        (Some((recipe, t)), Some(n)) => {
            let mut stage_seconds = t.stage_seconds;
            stage_seconds.push(("retarget + evaluation".into(), started.elapsed().as_secs_f64()));
            files.extend(recipe.patch.map(|_| out.join("regions.png")));
            let figures = NetworkFigures {
                recipe: recipe.name.clone(),
                patch: recipe.patch,
                cycle_mae: n.cycle.map_or(f64::NAN, |c| c.mae),
                cycle_ssim: n.cycle.map_or(f64::NAN, |c| c.ssim),
                cycle_neutral: n.cycle_neutral.map_or((f64::NAN, f64::NAN), |c| (c.mae, c.ssim)),
                cycle_region: (
                    n.cycle.and_then(|c| c.region_mae).unwrap_or(f64::NAN),
                    n.cycle_neutral.and_then(|c| c.region_mae).unwrap_or(f64::NAN),
                ),
                reenactment_region: n.reenactment.and_then(|[r, z]| Some((r.region_mae?, z.region_mae?))),
                retarget_fps: n.retarget_fps,
                ablation: n
                    .ablation
                    .iter()
                    .map(|a| (a.loss.clone(), a.renders.psnr, a.renders.ssim))
                    .collect(),
                stage_seconds,
                losses: t.losses,
            };
            let path = out.join("networks.json");
            atomicfile::write(&path, serde_json::to_string_pretty(&figures)?.as_bytes())?;
            files.push(path);
            Some(figures)
        }
        _ => None,
    };
    Ok(DemoReport { scores: report.scores, match_report: report.match_report, files, networks })
}

impl DemoReport {
    /// What the demo measured, as a terminal shows it: name matching, the score table, the
    /// networks' cycle, ReenactNet alone and the ablation.
    pub fn text_summary(&self) -> String {
        let mut out = format!("{}{}", self.match_report, crate::report::score_table(&self.scores));
        if let Some(n) = &self.networks {
            out.push_str(&format!(
                "cycle consistency: MAE {:.4}, SSIM {:.4} (neutral-pose reference: MAE {:.4}, SSIM {:.4}; where the \
                 expression shows: MAE {:.4} vs {:.4}); retarget {:.1} frames/s\n",
                n.cycle_mae,
                n.cycle_ssim,
                n.cycle_neutral.0,
                n.cycle_neutral.1,
                n.cycle_region.0,
                n.cycle_region.1,
                n.retarget_fps
            ));
            if let Some((reenacted, neutral)) = n.reenactment_region {
                out.push_str(&format!(
                    "the translation alone (the images the target's BPNet reads) against the ground truth's, \
                     where the expression shows: MAE {reenacted:.4}, the target's neutral image {neutral:.4}\n"
                ));
            }
            for (mode, psnr, ssim) in &n.ablation {
                out.push_str(&format!("BPNet ablation {mode:>5}: PSNR {psnr:.2} dB, SSIM {ssim:.4}\n"));
            }
        }
        out
    }
}

/// Paired poses of the demo's RBF cross-mapping baseline (the paper's k for its first pair).
const RBF_POSES: usize = 31;

/// Figures of the learned pipeline in one demo run (`networks.json`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct NetworkFigures {
    /// The recipe's name.
    pub recipe: String,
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
    /// Seconds spent per stage of training, then retargeting and evaluation.
    pub stage_seconds: Vec<(String, f64)>,
    /// Final training losses per network: `(name, first total, last total)`.
    pub losses: Vec<(String, f64, f64)>,
}

/// The report's section on training: the recipe, each network's losses, each stage's time.
fn training_markdown(recipe: &Recipe, trained: &Trained) -> String {
    let mut md = format!(
        "\n### Training (the {} recipe, {}², {}{} for the BPNets{})\n\n\
         | network | first loss | last loss |\n|---|---|---|\n",
        recipe.name,
        recipe.size,
        recipe
            .reenact
            .as_ref()
            .map(|r| format!("{} frames per rig for ReenactNet, ", r.poses.frames))
            .unwrap_or_else(|| "motion images, no ReenactNet, ".into()),
        recipe.bpnet.poses.frames,
        recipe
            .patch
            .map(|p| format!("; the {} also read at a {}² patch, `regions.png`", p.part, p.side))
            .unwrap_or_default()
    );
    for (name, first, last) in &trained.losses {
        md.push_str(&format!("| {name} | {first:.5} | {last:.5} |\n"));
    }
    md.push_str(
        "\nCheckpoints, `loss.csv` and sample strips: `models/*/`.\n\n| stage | seconds |\n|---|---|\n",
    );
    for (stage, secs) in &trained.stage_seconds {
        md.push_str(&format!("| {stage} | {secs:.1} |\n"));
    }
    md
}
