//! The evaluation suite: one [`crate::eval::evaluate`] per take, over a folder of real takes and
//! generated takes of distinct styles, summarised per take and over all takes.
//!
//! A method that helps one take and hurts another is no gain, so the figure that matters is
//! each method's share of the neutral pose's vertex error it removes, per take, then its mean
//! and its worst take. [`collect_takes`] gathers the takes: every `.csv` and `.json` animation
//! under the given folders (recursively, in path order; JSON files that are not animations are
//! reported as skipped), mapped onto the source rig by name, plus one generated take of each
//! [`TakeStyle`] from the source's expression space. [`evaluate_suite`] writes each take's full
//! report into its own folder (`scores.json`, `report.md`, previews) and `summary.json`,
//! `summary.md` and `summary.png` beside them.

use crate::error::{fail, ResultExt};
use crate::eval::{evaluate, EvalSpec, GroundTruth, Jitter, Method, Score, NEUTRAL};
use crate::retargeter::TrainedModels;
use crate::{Result, SourceTake};
use blendshape::{Animation, ExpressionSpace, Rig, Smoothing, TakeStyle};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Frames of each generated take (10 s at [`GENERATED_FPS`]).
pub const GENERATED_FRAMES: usize = 600;
/// Frame rate of the generated takes.
pub const GENERATED_FPS: f32 = 60.0;

/// One take of a suite, on the source rig's channels.
#[derive(Debug, Clone)]
pub struct SuiteTake {
    /// Its name in tables and its folder's name (`livelink-dao`, `generated-speech`).
    pub name: String,
    /// Where it comes from (a path, or the generated style and seed).
    pub origin: String,
    /// The take on the source rig.
    pub take: SourceTake,
}

/// What [`collect_takes`] found.
#[derive(Debug, Clone)]
pub struct CollectedTakes {
    /// The takes, real ones first (in path order), then the generated ones.
    pub takes: Vec<SuiteTake>,
    /// Files passed over, with the reason.
    pub skipped: Vec<(PathBuf, String)>,
}

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading suite folder {}", dir.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()
        .with_context(|| format!("reading suite folder {}", dir.display()))?;
    entries.sort();
    for path in entries {
        if path.is_dir() {
            files_under(&path, out)?;
        } else {
            out.push(path);
        }
    }
    Ok(())
}

/// The suite's takes: every animation under `dirs` and one generated take per [`TakeStyle`]
/// (`GENERATED_FRAMES` frames, seeded by `seed`). A CSV that does not read, or a take none of
/// whose channels match a source shape, is an error naming the file (it would score as a
/// neutral take, silently).
pub fn collect_takes(
    dirs: &[PathBuf],
    source: &Rig,
    space: &ExpressionSpace,
    csv_fps: f32,
    seed: u64,
) -> Result<CollectedTakes> {
    let (mut takes, mut skipped) = (Vec::new(), Vec::new());
    for dir in dirs {
        let mut files = Vec::new();
        files_under(dir, &mut files)?;
        for path in files {
            let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
            let take = match ext.as_deref() {
                Some("csv") => Animation::read(&path, csv_fps)?,
                Some("json") => match Animation::read(&path, csv_fps) {
                    Ok(take) => take,
                    Err(e) => {
                        skipped.push((path, format!("not an animation ({e})")));
                        continue;
                    }
                },
                _ => continue,
            };
            let (on_source, report) = SourceTake::by_name(&take, source)
                .with_context(|| format!("mapping {} onto {}", path.display(), source.name()))?;
            if report.matched.is_empty() {
                fail!(
                    "{}: none of its {} channels matches a shape of the source rig {}",
                    path.display(),
                    take.channels().len(),
                    source.name()
                );
            }
            if on_source.frame_count() == 0 {
                fail!("{}: the take has no frames", path.display());
            }
            if on_source.weights().values().iter().all(|&w| w == 0.0) {
                // Every method would score as exactly as the face that does not move.
                skipped.push((path, "it does not move any shape of the source rig: nothing to score".into()));
                continue;
            }
            let relative = path.strip_prefix(dir).unwrap_or(&path).with_extension("");
            let name = relative
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("-");
            takes.push(SuiteTake { name, origin: path.display().to_string(), take: on_source });
        }
    }
    for style in TakeStyle::ALL {
        let sampled = style.sample(space, GENERATED_FRAMES, GENERATED_FPS, seed)?;
        takes.push(SuiteTake {
            name: format!("generated-{}", style.name()),
            origin: format!("generated: `sample --style {} --seed {seed}`", style.name()),
            take: SourceTake::on_rig(sampled, source)?,
        });
    }
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = takes.iter().find(|t| !seen.insert(t.name.clone())) {
        fail!("two takes are named `{}` (one is {}): give them distinct file names", dup.name, dup.origin);
    }
    Ok(CollectedTakes { takes, skipped })
}

/// What to evaluate on every take.
pub struct SuiteSpec<'a> {
    /// The rig the takes are for.
    pub source: &'a Rig,
    /// The rig they are retargeted to.
    pub target: &'a Rig,
    /// The source's expression space (RBF's paired poses).
    pub pose_space: &'a ExpressionSpace,
    /// The correspondence that gives the target's ground truth: a suite scores against it.
    pub truth: &'a GroundTruth,
    /// RBF baselines' paired poses.
    pub rbf_poses: Vec<usize>,
    /// The learned pipeline, if trained (its ablation is not repeated per take).
    pub models: Option<&'a TrainedModels>,
    /// Seed of RBF's poses.
    pub seed: u64,
    /// The filter over time on the networks' output.
    pub smoothing: Smoothing,
    /// A calibration profile for the networks' output (scored with and without).
    pub profile: Option<&'a blendshape::Profile>,
    /// Report folder: one subfolder per take, and the summary.
    pub out: &'a Path,
}

/// One method on one take.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TakeScore {
    /// Which method.
    pub method: Method,
    /// Weight MAE against the ground truth.
    pub weight_mae: f32,
    /// Mean vertex error (target rig units).
    pub mean_vertex_error: f32,
    /// Worst frame's mean vertex error.
    pub worst_frame_vertex_error: f32,
    /// `1 − mean vertex error / the neutral's`: the share of the neutral pose's error removed
    /// (1 = perfect, 0 = no better than a face that does not move, negative = worse).
    pub removed: f32,
    /// Vertex jitter over the ground truth's ([`crate::eval::Jitter`]; 1 = as smooth as the
    /// truth, the neutral's 0).
    pub jitter_vs_truth: f32,
}

/// One take's figures.
#[derive(Debug, Clone, Serialize)]
pub struct TakeSummary {
    /// Take name (its report's folder).
    pub name: String,
    /// Where it came from.
    pub origin: String,
    /// Frames.
    pub frames: usize,
    /// Mean source weight over frames and channels (how much the take moves).
    pub mean_source_weight: f32,
    /// One row per method.
    pub scores: Vec<TakeScore>,
}

/// One method over the whole suite.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodSummary {
    /// Which method.
    pub method: Method,
    /// Mean over takes of the share of the neutral's error removed.
    pub mean_removed: f32,
    /// The worst take's share.
    pub worst_removed: f32,
    /// Which take that is.
    pub worst_take: String,
    /// Takes on which the method's mean vertex error is under the neutral's.
    pub takes_better_than_neutral: usize,
    /// Mean over takes of the weight MAE.
    pub mean_weight_mae: f32,
    /// Mean over takes of the vertex jitter over the ground truth's.
    pub mean_jitter_vs_truth: f32,
}

/// What [`evaluate_suite`] produced.
#[derive(Debug, Clone, Serialize)]
pub struct SuiteReport {
    /// Per take, in suite order.
    pub takes: Vec<TakeSummary>,
    /// Per method, in the order of the takes' rows.
    pub overall: Vec<MethodSummary>,
    /// Files written (each take's report files and the summary).
    #[serde(skip)]
    pub files: Vec<PathBuf>,
    /// `summary.md`.
    #[serde(skip)]
    pub markdown: String,
}

/// One take's rows from an evaluation's `scores` (which must hold the neutral's, what `removed`
/// is measured against) and the ground truth's jitter.
pub fn take_scores(scores: &[Score], truth_jitter: Option<Jitter>) -> Result<Vec<TakeScore>> {
    let Some(neutral) = scores.iter().find(|s| s.method == NEUTRAL) else {
        fail!("the evaluation has no neutral row to measure against");
    };
    let reference = neutral.mean_vertex_error;
    Ok(scores
        .iter()
        .map(|s| TakeScore {
            method: s.method.clone(),
            weight_mae: s.weight_mae,
            mean_vertex_error: s.mean_vertex_error,
            worst_frame_vertex_error: s.worst_frame_vertex_error,
            // A take that does not move has no neutral error to remove: a method is perfect
            // there (1) or not (−∞ would swamp every mean), so it scores 1 − error / tiny.
            removed: 1.0 - s.mean_vertex_error / reference.max(f32::MIN_POSITIVE),
            jitter_vs_truth: truth_jitter
                .map_or(f32::NAN, |t| (s.jitter.vertices / t.vertices.max(f64::MIN_POSITIVE)) as f32),
        })
        .collect())
}

/// Per-method figures over `takes` (methods as in the first take's rows).
pub fn summarise(takes: &[TakeSummary]) -> Vec<MethodSummary> {
    let Some(first) = takes.first() else { return Vec::new() };
    first
        .scores
        .iter()
        .map(|row| {
            let of_method: Vec<(&str, &TakeScore)> = takes
                .iter()
                .filter_map(|t| {
                    t.scores.iter().find(|s| s.method == row.method).map(|s| (t.name.as_str(), s))
                })
                .collect();
            let n = of_method.len().max(1) as f32;
            let (worst_take, worst) = of_method
                .iter()
                .min_by(|a, b| a.1.removed.total_cmp(&b.1.removed))
                .map(|(t, s)| (t.to_string(), s.removed))
                .unwrap_or_default();
            MethodSummary {
                method: row.method.clone(),
                mean_removed: of_method.iter().map(|(_, s)| s.removed).sum::<f32>() / n,
                worst_removed: worst,
                worst_take,
                takes_better_than_neutral: of_method.iter().filter(|(_, s)| s.removed > 0.0).count(),
                mean_weight_mae: of_method.iter().map(|(_, s)| s.weight_mae).sum::<f32>() / n,
                mean_jitter_vs_truth: of_method.iter().map(|(_, s)| s.jitter_vs_truth).sum::<f32>() / n,
            }
        })
        .collect()
}

/// Evaluates every take of `takes` as `spec` says and writes the summary.
pub fn evaluate_suite(
    spec: &SuiteSpec,
    takes: &[SuiteTake],
    mut progress: impl FnMut(usize, &SuiteTake),
) -> Result<SuiteReport> {
    if takes.is_empty() {
        fail!(Settings, "the suite has no takes");
    }
    std::fs::create_dir_all(spec.out).with_context(|| format!("creating {}", spec.out.display()))?;
    let models = spec.models.map(|m| TrainedModels { ablation: Vec::new(), test_data: None, ..m.clone() });
    let (mut summaries, mut files) = (Vec::new(), Vec::new());
    for (i, take) in takes.iter().enumerate() {
        progress(i, take);
        let dir = spec.out.join(&take.name);
        let title = format!("`{}` → `{}`, take `{}`", spec.source.name(), spec.target.name(), take.name);
        let eval = EvalSpec {
            truth: Some(spec.truth),
            rbf_poses: spec.rbf_poses.clone(),
            models: models.as_ref(),
            seed: spec.seed,
            smoothing: spec.smoothing,
            profile: spec.profile,
            ..EvalSpec::new(&title, spec.source, spec.target, &take.take, spec.pose_space)
        };
        let context = || format!("take {} ({})", take.name, take.origin);
        let report = evaluate(&eval).with_context(context)?;
        files.extend(crate::report::write(&eval, &report, &dir, "").with_context(context)?.files);
        let values = take.take.weights().values();
        summaries.push(TakeSummary {
            name: take.name.clone(),
            origin: take.origin.clone(),
            frames: take.take.frame_count(),
            mean_source_weight: values.iter().sum::<f32>() / values.len().max(1) as f32,
            scores: take_scores(&report.scores, report.truth_jitter)?,
        });
    }
    let overall = summarise(&summaries);
    let mut report = SuiteReport { takes: summaries, overall, files, markdown: String::new() };
    let (written, markdown) = write_summary(spec, &report)?;
    report.files.extend(written);
    report.markdown = markdown;
    Ok(report)
}

impl SuiteReport {
    /// Each method over the suite as a fixed-width table (mean and worst share of the neutral's
    /// error removed, the worst take, takes better than the neutral).
    pub fn text_table(&self) -> String {
        let mut out = format!(
            "{:<48} {:>8} {:>10} {:>12} {:>10}\n",
            "method (share of the neutral's vertex error removed)",
            "mean",
            "worst",
            "worst take",
            "≥ neutral"
        );
        for m in &self.overall {
            out.push_str(&format!(
                "{:<48} {:>7.1}% {:>9.1}% {:>12} {:>7} of {}\n",
                m.method,
                100.0 * m.mean_removed,
                100.0 * m.worst_removed,
                m.worst_take.chars().take(12).collect::<String>(),
                m.takes_better_than_neutral,
                self.takes.len()
            ));
        }
        out
    }
}

/// Writes the suite's `summary.json`, `summary.md` and `summary.png` (each method's error over
/// the neutral's, per take) into `spec.out`; returns the files and the Markdown.
pub fn write_summary(spec: &SuiteSpec, report: &SuiteReport) -> Result<(Vec<PathBuf>, String)> {
    let markdown = summary_markdown(spec, report);
    let json = spec.out.join("summary.json");
    atomicfile::write(&json, serde_json::to_string_pretty(report)?.as_bytes())
        .with_context(|| format!("writing {}", json.display()))?;
    let md = spec.out.join("summary.md");
    atomicfile::write(&md, markdown.as_bytes()).with_context(|| format!("writing {}", md.display()))?;
    let chart = spec.out.join("summary.png");
    let legend: Vec<String> =
        report.overall.iter().filter(|m| m.method != NEUTRAL).map(|m| m.method.short_label()).collect();
    let legend: Vec<&str> = legend.iter().map(String::as_str).collect();
    let rows: Vec<(String, Vec<f64>)> = report
        .takes
        .iter()
        .map(|t| {
            let values =
                t.scores.iter().filter(|s| s.method != NEUTRAL).map(|s| (1.0 - s.removed) as f64).collect();
            (t.name.chars().take(28).collect(), values)
        })
        .collect();
    trainkit::plot::bar_chart(
        "mean vertex error / the neutral's (1 = no better than not moving)",
        &legend,
        &rows,
        &chart,
    )?;
    Ok((vec![json, md, chart], markdown))
}

fn summary_markdown(spec: &SuiteSpec, report: &SuiteReport) -> String {
    let (takes, overall) = (&report.takes, &report.overall);
    let mut md = format!(
        "# Suite: `{}` → `{}`\n\nGround truth: {}. \"Removed\" is the share of the neutral pose's mean vertex \
         error a method removes (1 = exact, 0 = no better than a face that does not move, negative = worse). \
         Vertex errors in the target rig's units ({:?}).\n\n## Over all {} takes\n\n\
         | method | mean removed | worst take (removed) | takes better than neutral | mean weight MAE | \
         vertex jitter × truth |\n|---|---|---|---|---|---|\n",
        spec.source.name(),
        spec.target.name(),
        spec.truth.description,
        spec.target.units(),
        takes.len()
    );
    for m in overall {
        md.push_str(&format!(
            "| {} | {:.1}% | {} ({:.1}%) | {} of {} | {:.4} | {:.2} |\n",
            m.method,
            100.0 * m.mean_removed,
            m.worst_take,
            100.0 * m.worst_removed,
            m.takes_better_than_neutral,
            takes.len(),
            m.mean_weight_mae,
            m.mean_jitter_vs_truth
        ));
    }
    md.push_str("\n![vertex error over the neutral's, per take](summary.png)\n\n## Per take\n");
    for t in takes {
        md.push_str(&format!(
            "\n### [{}]({}/report.md)\n\n{} frames, mean source weight {:.3}; {}.\n\n\
             | method | weight MAE | mean vertex error | worst frame | removed | vertex jitter × truth |\n\
             |---|---|---|---|---|---|\n",
            t.name, t.name, t.frames, t.mean_source_weight, t.origin
        ));
        for s in &t.scores {
            md.push_str(&format!(
                "| {} | {:.4} | {:.5} | {:.5} | {:.1}% | {:.2} |\n",
                s.method,
                s.weight_mae,
                s.mean_vertex_error,
                s.worst_frame_vertex_error,
                100.0 * s.removed,
                s.jitter_vs_truth
            ));
        }
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(method: Method, vertex: f32) -> TakeScore {
        TakeScore {
            method,
            weight_mae: vertex / 10.0,
            mean_vertex_error: vertex,
            worst_frame_vertex_error: 2.0 * vertex,
            removed: 0.0,
            jitter_vs_truth: 0.0,
        }
    }

    #[test]
    fn removed_share_and_summary_by_hand() {
        let as_score = |t: &TakeScore| Score {
            method: t.method.clone(),
            weight_mae: t.weight_mae,
            mean_vertex_error: t.mean_vertex_error,
            worst_frame_vertex_error: t.worst_frame_vertex_error,
            render_ssim: 1.0,
            jitter: Jitter { weights: 0.0, vertices: t.mean_vertex_error as f64 },
            per_channel: Vec::new(),
        };
        let take = |name: &str, ours: f32, neutral: f32| TakeSummary {
            name: name.into(),
            origin: String::new(),
            frames: 1,
            mean_source_weight: 0.0,
            scores: take_scores(
                &[as_score(&score(crate::eval::OURS, ours)), as_score(&score(NEUTRAL, neutral))],
                Some(Jitter { weights: 0.0, vertices: 2.0 }),
            )
            .unwrap(),
        };
        let takes = [take("a", 1.0, 4.0), take("b", 3.0, 2.0)];
        assert_eq!(takes[0].scores[0].removed, 0.75);
        assert_eq!(takes[1].scores[0].removed, -0.5);
        assert_eq!((takes[0].scores[0].jitter_vs_truth, takes[1].scores[0].jitter_vs_truth), (0.5, 1.5));
        let overall = summarise(&takes);
        assert_eq!(overall[0].method, crate::eval::OURS);
        assert!((overall[0].mean_removed - 0.125).abs() < 1e-6);
        assert_eq!((overall[0].worst_removed, overall[0].worst_take.as_str()), (-0.5, "b"));
        assert_eq!(overall[0].takes_better_than_neutral, 1);
        assert_eq!(overall[1].mean_removed, 0.0);
        assert_eq!(overall[1].takes_better_than_neutral, 0);
        assert!((overall[0].mean_jitter_vs_truth - 1.0).abs() < 1e-6);
        assert!(take_scores(&[as_score(&score(crate::eval::OURS, 1.0))], None).is_err());
    }

    #[test]
    fn takes_come_from_folders_and_styles_and_bad_ones_are_named() {
        let ada = blendshape::procedural::builtin("ada").unwrap();
        let space = ada.expression_space();
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("live")).unwrap();
        let take = space.sample_animation(30, 60.0, Default::default(), 2).unwrap();
        take.write_csv(&dir.path().join("live/a.csv")).unwrap();
        std::fs::write(dir.path().join("notes.json"), "{\"landmarks\": [1, 2]}").unwrap();
        std::fs::write(dir.path().join("readme.txt"), "not a take").unwrap();
        let still = Animation::new(vec!["jawOpen".into()], 60.0, vec![0.0; 3]).unwrap();
        still.write_csv(&dir.path().join("still.csv")).unwrap();
        let found = collect_takes(&[dir.path().to_path_buf()], &ada.rig, &space, 60.0, 5).unwrap();
        let names: Vec<&str> = found.takes.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            names,
            ["live-a", "generated-blinks", "generated-speech", "generated-sparse", "generated-dense"]
        );
        assert_eq!(found.takes[0].take.frame_count(), 30);
        assert_eq!(found.skipped.len(), 2);
        let skipped =
            |name: &str| found.skipped.iter().find(|(p, _)| p.ends_with(name)).map(|(_, why)| why.clone());
        assert!(skipped("notes.json").is_some());
        assert!(skipped("still.csv").is_some_and(|why| why.contains("does not move")), "{:?}", found.skipped);
        assert_eq!(found.takes[2].take.frame_count(), GENERATED_FRAMES);
        // A take none of whose channels match is an error naming it, not a neutral take.
        let other = Animation::new(vec!["HeadYaw".into()], 60.0, vec![0.1, 0.2]).unwrap();
        other.write_csv(&dir.path().join("live/b.csv")).unwrap();
        let err = collect_takes(&[dir.path().to_path_buf()], &ada.rig, &space, 60.0, 5).unwrap_err();
        assert!(format!("{err:#}").contains("b.csv"), "{err:#}");
        std::fs::write(dir.path().join("live/b.csv"), "Timecode,BlendShapeCount,JawOpen\n00:00,1,zero\n")
            .unwrap();
        let err = collect_takes(&[dir.path().to_path_buf()], &ada.rig, &space, 60.0, 5).unwrap_err();
        assert!(format!("{err:#}").contains("b.csv"), "{err:#}");
    }
}
