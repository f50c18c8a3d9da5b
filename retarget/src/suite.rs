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
//! `summary.md`, `summary.png` and `parts.png` beside them.
//!
//! Every score is also taken in each part of the target's face ([`crate::parts`]: the mouth
//! and jaw, each eye, each brow): the whole-mesh error is dominated by the jaw, so the headline
//! is the mean over every part of every take that moves it.

use crate::error::{fail, ResultExt};
use crate::eval::{evaluate, part_figures, EvalSpec, GroundTruth, Jitter, Method, Score, NEUTRAL};
use crate::parts::{FaceParts, PartFigure, PartKind};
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

/// The files under `dir` (recursively, in path order) that could be takes: only regular files
/// (a FIFO named `take.csv` would block the read forever), each folder and file once however
/// many symlinks reach it (a symlink loop ends). What is passed over goes to `skipped`.
fn files_under(
    dir: &Path,
    seen: &mut std::collections::HashSet<PathBuf>,
    out: &mut Vec<PathBuf>,
    skipped: &mut Vec<(PathBuf, String)>,
) -> Result<()> {
    let canonical = dir.canonicalize().with_context(|| format!("reading suite folder {}", dir.display()))?;
    if !seen.insert(canonical) {
        skipped
            .push((dir.to_path_buf(), "a folder already read through another path (a symlink loop?)".into()));
        return Ok(());
    }
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading suite folder {}", dir.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()
        .with_context(|| format!("reading suite folder {}", dir.display()))?;
    entries.sort();
    for path in entries {
        // Through symlinks: a link to a take is a take.
        let metadata = match std::fs::metadata(&path) {
            Ok(m) => m,
            Err(e) => {
                skipped.push((path, format!("cannot be read ({e})")));
                continue;
            }
        };
        if metadata.is_dir() {
            files_under(&path, seen, out, skipped)?;
            continue;
        }
        if !is_take_file(&path) {
            continue;
        }
        if !metadata.is_file() {
            skipped.push((path, "not a regular file".into()));
            continue;
        }
        match path.canonicalize() {
            Ok(canonical) if seen.insert(canonical.clone()) => out.push(path),
            Ok(canonical) => {
                skipped.push((path, format!("the same file as {} read before", canonical.display())))
            }
            Err(e) => skipped.push((path, format!("cannot be read ({e})"))),
        }
    }
    Ok(())
}

/// Whether `path` names a take by its extension (`.csv`, `.json`).
fn is_take_file(path: &Path) -> bool {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    matches!(ext.as_deref(), Some("csv" | "json"))
}

/// The suite's takes: every animation under `dirs` and one generated take per [`TakeStyle`]
/// (`GENERATED_FRAMES` frames, seeded by `seed`). One policy for every file that is not a take
/// of this rig — a CSV or JSON that does not read as an animation, one none of whose channels
/// matches a source shape, one with no frames or no motion, a FIFO, a second path to a file
/// already read — it is passed over and listed in [`CollectedTakes::skipped`] with the reason
/// (the suite's summary lists them too); a folder that cannot be read is an error.
pub fn collect_takes(
    dirs: &[PathBuf],
    source: &Rig,
    space: &ExpressionSpace,
    csv_fps: f32,
    seed: u64,
) -> Result<CollectedTakes> {
    let (mut takes, mut skipped) = (Vec::new(), Vec::new());
    let mut seen = std::collections::HashSet::new();
    for dir in dirs {
        let mut files = Vec::new();
        files_under(dir, &mut seen, &mut files, &mut skipped)?;
        for path in files {
            let take = match Animation::read(&path, csv_fps) {
                Ok(take) => take,
                Err(e) => {
                    skipped.push((path, format!("not an animation ({e})")));
                    continue;
                }
            };
            let (on_source, report) = match SourceTake::by_name(&take, source) {
                Ok(mapped) => mapped,
                Err(e) => {
                    skipped.push((path, format!("does not map onto {} ({e})", source.name())));
                    continue;
                }
            };
            let why = if report.matched.is_empty() {
                Some(format!(
                    "none of its {} channels matches a shape of the source rig {}",
                    take.channels().len(),
                    source.name()
                ))
            } else if on_source.frame_count() == 0 {
                Some("the take has no frames".into())
            } else if on_source.weights().values().iter().all(|&w| w == 0.0) {
                // Every method would score as exactly as the face that does not move.
                Some("it does not move any shape of the source rig: nothing to score".into())
            } else {
                None
            };
            if let Some(why) = why {
                skipped.push((path, why));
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
    let mut names = std::collections::HashSet::new();
    if let Some(dup) = takes.iter().find(|t| !names.insert(t.name.clone())) {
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
    /// Its figures in each part of the target's face (empty where the parts were not found).
    pub parts: Vec<TakePartScore>,
}

/// One method in one part of the face on one take.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TakePartScore {
    /// Which part.
    pub part: PartKind,
    /// Mean vertex error there (target rig units).
    pub mean_vertex_error: f32,
    /// Mean weight error over its shapes.
    pub weight_mae: f32,
    /// The share of the neutral's error there removed, or, where the take holds the part still,
    /// the error over the part's range of motion.
    pub figure: PartFigure,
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
    /// The headline: the mean share of the neutral's error removed over every part of every
    /// take that moves it (a method cannot win by the jaw alone); NaN without face parts.
    pub mean_removed_over_parts: f32,
    /// The worst of those, and which take and part.
    pub worst_part: Option<(f32, String)>,
    /// Per part of the face, over the takes.
    pub parts: Vec<PartSummary>,
}

/// One method in one part of the face over the suite.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartSummary {
    /// Which part.
    pub part: PartKind,
    /// Mean share of the neutral's error removed over the takes that move it (NaN when none).
    pub mean_removed: f32,
    /// Takes that move it.
    pub takes_moving: usize,
    /// The largest error over the part's range of motion on a take that holds it still.
    pub worst_still_error: Option<f32>,
}

/// One part of the target's face as the summary names it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartDescription {
    /// Which part.
    pub part: PartKind,
    /// How many vertices it holds.
    pub vertices: usize,
    /// Its range of motion (target rig units, [`crate::parts::FacePart::range`]).
    pub range: f32,
    /// Its shapes' names.
    pub shapes: Vec<String>,
}

impl PartDescription {
    fn of(part: &crate::parts::FacePart, rig: &Rig) -> Self {
        let names: Vec<&str> = rig.shape_names().collect();
        Self {
            part: part.kind,
            vertices: part.vertices.len(),
            range: part.range,
            shapes: part.shapes.iter().map(|&s| names[s].to_string()).collect(),
        }
    }
}

/// What [`evaluate_suite`] produced.
#[derive(Debug, Clone, Serialize)]
pub struct SuiteReport {
    /// Per take, in suite order.
    pub takes: Vec<TakeSummary>,
    /// Per method, in the order of the takes' rows.
    pub overall: Vec<MethodSummary>,
    /// The target's face parts the scores break down by (empty when they were not found).
    pub parts: Vec<PartDescription>,
    /// Why the target's face parts were not found, when they were not.
    pub parts_not_found: Option<String>,
    /// The files under the suite's folders passed over, with the reason.
    pub skipped: Vec<(String, String)>,
    /// Files written (each take's report files and the summary).
    #[serde(skip)]
    pub files: Vec<PathBuf>,
    /// `summary.md`.
    #[serde(skip)]
    pub markdown: String,
}

/// One take's rows from an evaluation's `scores` (which must hold the neutral's, what `removed`
/// is measured against), the ground truth's jitter and the face parts the scores break down by.
pub fn take_scores(
    scores: &[Score],
    truth_jitter: Option<Jitter>,
    parts: Option<&FaceParts>,
) -> Result<Vec<TakeScore>> {
    let Some(neutral) = scores.iter().find(|s| s.method == NEUTRAL) else {
        fail!("the evaluation has no neutral row to measure against");
    };
    let reference = neutral.mean_vertex_error;
    let figures = parts.map(|p| part_figures(scores, p)).transpose()?;
    Ok(scores
        .iter()
        .enumerate()
        .map(|(row, s)| TakeScore {
            method: s.method.clone(),
            weight_mae: s.weight_mae,
            mean_vertex_error: s.mean_vertex_error,
            worst_frame_vertex_error: s.worst_frame_vertex_error,
            // A take that does not move has no neutral error to remove: a method is perfect
            // there (1) or not (−∞ would swamp every mean), so it scores 1 − error / tiny.
            removed: 1.0 - s.mean_vertex_error / reference.max(f32::MIN_POSITIVE),
            jitter_vs_truth: truth_jitter
                .map_or(f32::NAN, |t| (s.jitter.vertices / t.vertices.max(f64::MIN_POSITIVE)) as f32),
            parts: figures.as_ref().map_or_else(Vec::new, |f| {
                s.parts
                    .iter()
                    .zip(&f[row])
                    .map(|(p, &figure)| TakePartScore {
                        part: p.part,
                        mean_vertex_error: p.mean_vertex_error,
                        weight_mae: p.weight_mae,
                        figure,
                    })
                    .collect()
            }),
        })
        .collect())
}

/// The mean of `values`, NaN for none.
fn mean(values: &[f32]) -> f32 {
    if values.is_empty() {
        f32::NAN
    } else {
        values.iter().sum::<f32>() / values.len() as f32
    }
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
            let moving: Vec<(String, f32)> = of_method
                .iter()
                .flat_map(|(t, s)| {
                    s.parts
                        .iter()
                        .filter_map(move |p| p.figure.removed().map(|r| (format!("{t}: {}", p.part), r)))
                })
                .collect();
            let parts = row
                .parts
                .iter()
                .map(|p| {
                    let figures: Vec<PartFigure> = of_method
                        .iter()
                        .filter_map(|(_, s)| s.parts.iter().find(|q| q.part == p.part).map(|q| q.figure))
                        .collect();
                    let removed: Vec<f32> = figures.iter().filter_map(|f| f.removed()).collect();
                    PartSummary {
                        part: p.part,
                        mean_removed: mean(&removed),
                        takes_moving: removed.len(),
                        worst_still_error: figures
                            .iter()
                            .filter_map(|f| match f {
                                PartFigure::StillError(e) => Some(*e),
                                PartFigure::Removed(_) => None,
                            })
                            .reduce(f32::max),
                    }
                })
                .collect();
            MethodSummary {
                mean_removed_over_parts: mean(&moving.iter().map(|m| m.1).collect::<Vec<_>>()),
                worst_part: moving.iter().min_by(|a, b| a.1.total_cmp(&b.1)).map(|(n, r)| (*r, n.clone())),
                parts,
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

/// Evaluates every take [`collect_takes`] found as `spec` says and writes the summary (which
/// lists the files it passed over, too).
pub fn evaluate_suite(
    spec: &SuiteSpec,
    found: &CollectedTakes,
    mut progress: impl FnMut(usize, &SuiteTake),
) -> Result<SuiteReport> {
    let takes = &found.takes;
    if takes.is_empty() {
        fail!(Settings, "the suite has no takes");
    }
    std::fs::create_dir_all(spec.out).with_context(|| format!("creating {}", spec.out.display()))?;
    let models = spec.models.map(|m| TrainedModels { ablation: Vec::new(), test_data: None, ..m.clone() });
    let (mut summaries, mut files) = (Vec::new(), Vec::new());
    let parts = FaceParts::of(spec.target).map_err(|e| e.to_string());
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
            parts: parts.as_ref().ok(),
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
            scores: take_scores(&report.scores, report.truth_jitter, parts.as_ref().ok())?,
        });
    }
    let overall = summarise(&summaries);
    let (parts, parts_not_found) = match &parts {
        Ok(parts) => (parts.parts().iter().map(|p| PartDescription::of(p, spec.target)).collect(), None),
        Err(e) => (Vec::new(), Some(e.clone())),
    };
    let skipped = found.skipped.iter().map(|(p, why)| (p.display().to_string(), why.clone())).collect();
    let mut report = SuiteReport {
        takes: summaries,
        overall,
        parts,
        parts_not_found,
        skipped,
        files,
        markdown: String::new(),
    };
    let (written, markdown) = write_summary(spec, &report)?;
    report.files.extend(written);
    report.markdown = markdown;
    Ok(report)
}

impl SuiteReport {
    /// Each method over the suite as a fixed-width table: the mean share of the neutral's error
    /// removed over the parts of the face the takes move (the headline), over the whole mesh,
    /// the worst take, takes better than the neutral, and each part's mean.
    pub fn text_table(&self) -> String {
        let part_columns: Vec<String> = self.parts.iter().map(|p| p.part.short()).collect();
        let mut out = format!(
            "{:<44} {:>7} {:>7} {:>7} {:>12} {:>9}",
            "method (share of the neutral's error removed)",
            "parts",
            "face",
            "worst",
            "worst take",
            "≥ neutral"
        );
        for c in &part_columns {
            out.push_str(&format!(" {c:>10}"));
        }
        out.push('\n');
        for m in &self.overall {
            out.push_str(&format!(
                "{:<44} {:>6.1}% {:>6.1}% {:>6.1}% {:>12} {:>6} of {}",
                m.method,
                100.0 * m.mean_removed_over_parts,
                100.0 * m.mean_removed,
                100.0 * m.worst_removed,
                m.worst_take.chars().take(12).collect::<String>(),
                m.takes_better_than_neutral,
                self.takes.len()
            ));
            for p in &m.parts {
                out.push_str(&format!(" {:>9.1}%", 100.0 * p.mean_removed));
            }
            out.push('\n');
        }
        match &self.parts_not_found {
            None => out.push_str(
                "parts: the mean over every part of the face on every take that moves it; a part a take holds \
                 still is scored apart (summary.md)\n",
            ),
            Some(e) => out.push_str(&format!("no face parts (whole mesh only): {e}\n")),
        }
        out
    }
}

/// Writes the suite's `summary.json`, `summary.md`, `summary.png` (each method's error over
/// the neutral's, per take) and `parts.png` (the same per part of the face, over the takes)
/// into `spec.out`; returns the files and the Markdown.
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
    let mut files = vec![json, md, chart];
    if !report.parts.is_empty() {
        let parts = &report.parts;
        let chart = spec.out.join("parts.png");
        let rows: Vec<(String, Vec<f64>)> = parts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let values = report
                    .overall
                    .iter()
                    .filter(|m| m.method != NEUTRAL)
                    .map(|m| m.parts.get(i).map_or(f64::NAN, |q| (1.0 - q.mean_removed) as f64))
                    .collect();
                (p.part.to_string(), values)
            })
            .collect();
        trainkit::plot::bar_chart(
            "per part of the face, over the takes that move it: vertex error / the neutral's",
            &legend,
            &rows,
            &chart,
        )?;
        files.push(chart);
    }
    Ok((files, markdown))
}

fn summary_markdown(spec: &SuiteSpec, report: &SuiteReport) -> String {
    let (takes, overall) = (&report.takes, &report.overall);
    let mut md = format!(
        "# Suite: `{}` → `{}`\n\nGround truth: {}. \"Removed\" is the share of the neutral pose's mean vertex \
         error a method removes (1 = exact, 0 = no better than a face that does not move, negative = worse), \
         over the whole mesh (\"face\") and in each part of the face (\"parts\": the mean over every part of \
         every take that moves it, so a method cannot win by the jaw alone). Vertex errors in the target \
         rig's units ({:?}).\n\n## Over all {} takes\n\n\
         | method | parts: mean removed | worst part | face: mean removed | worst take (removed) | takes better \
         than neutral | mean weight MAE | vertex jitter × truth |\n|---|---|---|---|---|---|---|---|\n",
        spec.source.name(),
        spec.target.name(),
        spec.truth.description,
        spec.target.units(),
        takes.len()
    );
    for m in overall {
        md.push_str(&format!(
            "| {} | {:.1}% | {} | {:.1}% | {} ({:.1}%) | {} of {} | {:.4} | {:.2} |\n",
            m.method,
            100.0 * m.mean_removed_over_parts,
            m.worst_part.as_ref().map_or("–".into(), |(r, at)| format!("{at} ({:.1}%)", 100.0 * r)),
            100.0 * m.mean_removed,
            m.worst_take,
            100.0 * m.worst_removed,
            m.takes_better_than_neutral,
            takes.len(),
            m.mean_weight_mae,
            m.mean_jitter_vs_truth
        ));
    }
    match &report.parts_not_found {
        None => {
            let parts = &report.parts;
            md.push_str(&format!(
                "\n### Per part of the face\n\nParts found on `{}` from its shapes (the vertices each region's \
                 shapes move by at least {:.0}% of their largest offset; no shape names are used):\n\n",
                spec.target.name(),
                100.0 * crate::parts::PART_FRACTION
            ));
            for p in parts {
                md.push_str(&format!(
                    "- **{}**: {} vertices, range of motion {:.4}; {}\n",
                    p.part,
                    p.vertices,
                    p.range,
                    p.shapes.join(", ")
                ));
            }
            md.push_str(&format!(
                "\nEach cell: the mean share of the neutral's error removed over the takes that move the part (how \
                 many), and where a take holds it still (the neutral's error there under {:.0}% of its range of \
                 motion) the largest error a method adds there, as a share of that range.\n\n| method |",
                100.0 * crate::parts::STILL_FRACTION
            ));
            for p in parts {
                md.push_str(&format!(" {} |", p.part));
            }
            md.push_str(&format!("\n|---|{}\n", "---|".repeat(parts.len())));
            for m in overall {
                md.push_str(&format!("| {} |", m.method));
                for p in &m.parts {
                    let still =
                        p.worst_still_error.map_or(String::new(), |e| format!("; still +{:.1}%", 100.0 * e));
                    md.push_str(&format!(" {:.1}% ({}){} |", 100.0 * p.mean_removed, p.takes_moving, still));
                }
                md.push('\n');
            }
        }
        Some(e) => {
            md.push_str(&format!("\nNo per-part scores: the target's face parts were not found ({e}).\n"))
        }
    }
    if !report.skipped.is_empty() {
        md.push_str(&format!("\n### Files passed over ({})\n\n", report.skipped.len()));
        for (path, why) in &report.skipped {
            md.push_str(&format!("- `{path}`: {why}\n"));
        }
    }
    md.push_str("\n![vertex error over the neutral's, per take](summary.png)\n\n## Per take\n");
    for t in takes {
        md.push_str(&format!(
            "\n### [{}]({}/report.md)\n\n{} frames, mean source weight {:.3}; {}.\n\n\
             | method | weight MAE | mean vertex error | worst frame | removed | vertex jitter × truth |",
            t.name, t.name, t.frames, t.mean_source_weight, t.origin
        ));
        let part_names: Vec<PartKind> =
            t.scores.first().map_or_else(Vec::new, |s| s.parts.iter().map(|p| p.part).collect());
        for p in &part_names {
            md.push_str(&format!(" {p} |"));
        }
        md.push_str(&format!("\n|---|---|---|---|---|---|{}\n", "---|".repeat(part_names.len())));
        for s in &t.scores {
            md.push_str(&format!(
                "| {} | {:.4} | {:.5} | {:.5} | {:.1}% | {:.2} |",
                s.method,
                s.weight_mae,
                s.mean_vertex_error,
                s.worst_frame_vertex_error,
                100.0 * s.removed,
                s.jitter_vs_truth
            ));
            for p in &s.parts {
                md.push_str(&format!(" {} |", p.figure));
            }
            md.push('\n');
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
            parts: Vec::new(),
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
            parts: Vec::new(),
        };
        let take = |name: &str, ours: f32, neutral: f32| TakeSummary {
            name: name.into(),
            origin: String::new(),
            frames: 1,
            mean_source_weight: 0.0,
            scores: take_scores(
                &[as_score(&score(crate::eval::OURS, ours)), as_score(&score(NEUTRAL, neutral))],
                Some(Jitter { weights: 0.0, vertices: 2.0 }),
                None,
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
        assert!(take_scores(&[as_score(&score(crate::eval::OURS, 1.0))], None, None).is_err());
        assert!(overall[0].mean_removed_over_parts.is_nan() && overall[0].parts.is_empty());
    }

    #[test]
    fn part_figures_and_their_summary_by_hand() {
        let ada = blendshape::procedural::builtin("ada").unwrap();
        let parts = FaceParts::of(&ada.rig).unwrap();
        let n = parts.parts().len();
        let row = |method: Method, errors: &[f32]| Score {
            method,
            weight_mae: 0.0,
            mean_vertex_error: errors.iter().sum::<f32>() / n as f32,
            worst_frame_vertex_error: 0.0,
            render_ssim: 1.0,
            jitter: Jitter { weights: 0.0, vertices: 1.0 },
            per_channel: Vec::new(),
            parts: parts
                .parts()
                .iter()
                .zip(errors)
                .map(|(p, &e)| crate::eval::PartScore {
                    part: p.kind,
                    mean_vertex_error: e,
                    weight_mae: e / 10.0,
                })
                .collect(),
        };
        // Take a holds the last part still; take b moves every part.
        let mut still = vec![4.0; n];
        still[n - 1] = 0.0;
        let take = |name: &str, ours: f32, neutral: &[f32]| TakeSummary {
            name: name.into(),
            origin: String::new(),
            frames: 1,
            mean_source_weight: 0.0,
            scores: take_scores(
                &[row(crate::eval::OURS, &vec![ours; n]), row(NEUTRAL, neutral)],
                None,
                Some(&parts),
            )
            .unwrap(),
        };
        let takes = [take("a", 1.0, &still), take("b", 3.0, &vec![2.0; n])];
        let last = &parts.parts()[n - 1];
        assert_eq!(takes[0].scores[0].parts[0].figure, PartFigure::Removed(0.75));
        assert_eq!(takes[0].scores[0].parts[n - 1].figure, PartFigure::StillError(1.0 / last.range));
        assert_eq!(takes[0].scores[1].parts[n - 1].figure, PartFigure::StillError(0.0));
        assert_eq!(takes[1].scores[0].parts[n - 1].figure, PartFigure::Removed(-0.5));
        let overall = summarise(&takes);
        let expected = ((n - 1) as f32 * 0.75 - n as f32 * 0.5) / (2 * n - 1) as f32;
        assert!((overall[0].mean_removed_over_parts - expected).abs() < 1e-6);
        assert_eq!(overall[0].worst_part, Some((-0.5, format!("b: {}", parts.parts()[0].kind))));
        let (first, end) = (&overall[0].parts[0], &overall[0].parts[n - 1]);
        assert_eq!((first.mean_removed, first.takes_moving, first.worst_still_error), (0.125, 2, None));
        assert_eq!(
            (end.mean_removed, end.takes_moving, end.worst_still_error),
            (-0.5, 1, Some(1.0 / last.range))
        );
        // Rows of other parts are refused, not matched by position.
        let mut other = row(crate::eval::OURS, &vec![1.0; n]);
        other.parts.swap(0, 1);
        assert!(take_scores(&[other, row(NEUTRAL, &still)], None, Some(&parts)).is_err());
    }

    fn skipped_in(found: &CollectedTakes, name: &str) -> Option<String> {
        found.skipped.iter().find(|(p, _)| p.ends_with(name)).map(|(_, why)| why.clone())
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
        // One policy for every file that is not a take of this rig, CSV or JSON: passed over
        // with the reason, never a neutral take and never the whole suite's failure.
        let other = Animation::new(vec!["HeadYaw".into()], 60.0, vec![0.1, 0.2]).unwrap();
        other.write_csv(&dir.path().join("live/b.csv")).unwrap();
        std::fs::write(dir.path().join("live/c.csv"), "Timecode,BlendShapeCount,JawOpen\n00:00,1,zero\n")
            .unwrap();
        let found = collect_takes(&[dir.path().to_path_buf()], &ada.rig, &space, 60.0, 5).unwrap();
        assert!(
            skipped_in(&found, "b.csv").is_some_and(|why| why.contains("none of its")),
            "{:?}",
            found.skipped
        );
        assert!(skipped_in(&found, "c.csv").is_some_and(|why| why.contains("not an animation")));
        assert_eq!(found.takes.len(), 5);
        #[cfg(unix)]
        {
            // A FIFO named like a take is not opened (it would block forever), a symlink loop
            // ends, and a take reached through a second path is scored once.
            let fifo = dir.path().join("live/pipe.csv");
            assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
            std::os::unix::fs::symlink(dir.path(), dir.path().join("live/loop")).unwrap();
            std::os::unix::fs::symlink(dir.path().join("live/a.csv"), dir.path().join("again.csv")).unwrap();
            let found = collect_takes(&[dir.path().to_path_buf()], &ada.rig, &space, 60.0, 5).unwrap();
            assert!(
                skipped_in(&found, "pipe.csv").is_some_and(|why| why.contains("regular")),
                "{:?}",
                found.skipped
            );
            assert!(skipped_in(&found, "loop").is_some_and(|why| why.contains("already read")));
            let again = skipped_in(&found, "again.csv").or_else(|| skipped_in(&found, "a.csv"));
            assert!(again.is_some_and(|why| why.contains("same file")), "{:?}", found.skipped);
            assert_eq!(found.takes.len(), 5, "{:?}", found.takes.iter().map(|t| &t.name).collect::<Vec<_>>());
        }
    }
}
