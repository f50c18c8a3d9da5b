//! The evaluation's report folder ([`write`]).
//!
//! [`write`] turns an [`Evaluation`] into `report.md` and what it shows: `scores.json`,
//! `preview.png` (source | each method | ground truth), `preview.gif` and, where ffmpeg is
//! installed, `preview.mp4` (the whole take), `error-maps.png` (per-pixel error of each
//! method's render against the ground truth's), `channels.png` (weight MAE per target channel),
//! `over-time.png` (the most active channels over the take), `networks.png` (source |
//! `D_t(E(I_s))` | target at BPNet's weights | truth), each model's loss curve under
//! `curves/`, every method's take as CSV and the busiest frame's meshes as OBJ.
//!
//! [`text_summary`] is the same evaluation as the lines a terminal shows.

use crate::error::ResultExt;
use crate::eval::{
    EvalSpec, Evaluation, GroundTruth, Method, Score, BPNET_ON_TRUTH, BPNET_ON_TRUTH_UNCALIBRATED,
    NAME_MATCHING, NEUTRAL, OURS, OURS_UNCALIBRATED, OURS_UNSMOOTHED, OURS_WITHOUT_PROFILE,
};
use crate::parts::{PartFigure, PartKind};
use crate::Result;
use crate::{strip_with_row_labels, PreviewColumn};
use blendshape::{Animation, Rig};
use std::path::{Path, PathBuf};

/// The label of the source's column or row in previews.
const SOURCE_LABEL: &str = "source";
/// The label of the ground truth's column or row in previews.
const TRUTH_LABEL: &str = "ground truth";

/// Per-pixel error (linear RGB, mean over channels) drawn at full scale in error maps.
const ERROR_MAP_FULL_SCALE: f32 = 0.1;

/// What [`write`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// Every file, in the order written.
    pub files: Vec<PathBuf>,
    /// `report.md`'s text.
    pub markdown: String,
}

/// Writes the report of `ev` (evaluated from `spec`) into `out`; `appendix` is Markdown added
/// at the end of `report.md` (the demo's training figures).
pub fn write(spec: &EvalSpec, ev: &Evaluation, out: &Path, appendix: &str) -> Result<Written> {
    let (source, target, animation) = (spec.source, spec.target, spec.take.weights());
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut files = Vec::new();
    let mut keep = |path: PathBuf| -> PathBuf {
        files.push(path.clone());
        path
    };
    let target_names: Vec<String> = target.shape_names().map(str::to_string).collect();
    animation.write_csv(&keep(out.join("source.csv")))?;
    for (name, anim) in &ev.methods {
        if *name != NEUTRAL {
            anim.write_csv(&keep(out.join(format!("target-{}.csv", name.slug()))))?;
        }
    }
    if let Some(t) = &ev.truth {
        t.write_json(&keep(out.join("target-ground-truth.json")))?;
    }
    let busiest = busiest_frame(animation);
    let mesh_dir = out.join("meshes");
    std::fs::create_dir_all(&mesh_dir).with_context(|| format!("creating {}", mesh_dir.display()))?;
    let mut meshes: Vec<(String, &Rig, &[f32])> = vec![("source".into(), source, animation.frame(busiest))];
    for (name, anim) in ev.methods.iter().filter(|(n, _)| *n == NAME_MATCHING || *n == OURS) {
        meshes.push((format!("target-{}", name.slug()), target, anim.frame(busiest)));
    }
    if let Some(t) = &ev.truth {
        meshes.push(("target-ground-truth".into(), target, t.frame(busiest)));
    }
    let mut written = Vec::new();
    for (label, rig, weights) in meshes {
        let path = keep(mesh_dir.join(format!("{label}-frame{busiest:04}.obj")));
        blendshape::obj::write_obj(&path, &rig.evaluate(weights)?, rig.triangles(), rig.uvs())?;
        written.push(path);
    }
    // A report written again into its folder (the demo's) on another take has another busiest
    // frame: the meshes of the earlier one would be left beside these as if they were its.
    for entry in std::fs::read_dir(&mesh_dir).with_context(|| format!("reading {}", mesh_dir.display()))? {
        let path = entry.with_context(|| format!("reading {}", mesh_dir.display()))?.path();
        if path.extension().is_some_and(|e| e == "obj") && !written.contains(&path) {
            std::fs::remove_file(&path).with_context(|| format!("removing the stale {}", path.display()))?;
        }
    }
    let method_labels: Vec<String> = ev.methods.iter().map(|(n, _)| n.short_label()).collect();
    let mut row_labels: Vec<&str> = vec![SOURCE_LABEL];
    row_labels.extend(method_labels.iter().map(String::as_str));
    row_labels.extend(ev.truth.as_ref().map(|_| TRUTH_LABEL));
    raster::write_png(
        &strip_with_row_labels(&ev.preview_renders, &row_labels),
        &keep(out.join("preview.png")),
        raster::ColorEncoding::Srgb,
    )?;
    let mut columns = vec![PreviewColumn { label: SOURCE_LABEL, rig: source, animation }];
    for (m, (name, anim)) in ev.methods.iter().enumerate() {
        if animated_column(name, ev.scores.get(m)) {
            columns.push(PreviewColumn { label: &method_labels[m], rig: target, animation: anim });
        }
    }
    if let Some(t) = &ev.truth {
        columns.push(PreviewColumn { label: TRUTH_LABEL, rig: target, animation: t });
    }
    // The whole take animated: a GIF always, an MP4 too where ffmpeg is installed.
    let mut animated = vec![keep(out.join("preview.gif"))];
    if crate::ffmpeg_available() {
        animated.push(keep(out.join("preview.mp4")));
    }
    crate::write_take_animations(&columns, &animated.iter().map(PathBuf::as_path).collect::<Vec<_>>())?;
    if ev.truth.is_some() {
        let error_labels: Vec<&str> = row_labels[1..row_labels.len() - 1].to_vec();
        raster::write_png(
            &strip_with_row_labels(&error_rows(ev), &error_labels),
            &keep(out.join("error-maps.png")),
            raster::ColorEncoding::Srgb,
        )?;
        let legend: Vec<String> =
            ev.methods.iter().map(|(n, _)| n).filter(|n| **n != NEUTRAL).map(Method::short_label).collect();
        let legend: Vec<&str> = legend.iter().map(String::as_str).collect();
        let rows: Vec<(String, Vec<f64>)> = target_names
            .iter()
            .enumerate()
            .map(|(j, name)| {
                let values = ev
                    .scores
                    .iter()
                    .filter(|s| s.method != NEUTRAL)
                    .map(|s| s.per_channel[j] as f64)
                    .collect();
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
    if let Some(t) = &ev.truth {
        let shown: Vec<&(Method, Animation)> = ev
            .methods
            .iter()
            .filter(|(n, _)| {
                *n == OURS
                    || *n == OURS_UNSMOOTHED
                    || spec.rbf_poses.first().map(|&poses| Method::Rbf { poses }).as_ref() == Some(n)
            })
            .collect();
        let mut legend = vec!["truth".to_string()];
        legend.extend(shown.iter().map(|(n, _)| n.short_label()));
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
    if let (Some(models), Some(grid), Some(n)) = (spec.models, &ev.network_images, &ev.networks) {
        trainkit::write_grid(grid, n.image_size, &keep(out.join("networks.png")))?;
        let curve_dir = out.join("curves");
        let all = [
            models.reenact.as_ref(),
            Some(&models.target_bpnet),
            models.target_brow_bpnet.as_ref(),
            models.source_bpnet.as_ref(),
        ];
        for checkpoint in all.into_iter().flatten().chain(&models.more_target_bpnets).chain(&models.ablation)
        {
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
    let markdown = report_markdown(spec, ev, busiest, &curves, appendix);
    atomicfile::write(&keep(out.join("report.md")), markdown.as_bytes())?;
    let part_figures = part_rows(ev).map(|rows| {
        rows.into_iter()
            .map(|(method, figures)| serde_json::json!({ "method": method, "parts": figures }))
            .collect::<Vec<_>>()
    });
    let scores = serde_json::json!({
        "scores": ev.scores,
        "part_figures": part_figures,
        "networks": ev.networks,
        "truth_jitter": ev.truth_jitter
    });
    atomicfile::write(&keep(out.join("scores.json")), serde_json::to_string_pretty(&scores)?.as_bytes())?;
    Ok(Written { files, markdown })
}

/// A method and its figure in each part of the face.
type PartRow<'a> = (&'a Method, Vec<(PartKind, PartFigure)>);

/// Each method's figure in each part of the face ([`crate::eval::part_figures`]), where the
/// evaluation has parts and a neutral row to measure them against.
fn part_rows(ev: &Evaluation) -> Option<Vec<PartRow<'_>>> {
    let parts = ev.parts.as_ref().ok()?;
    let figures = crate::eval::part_figures(&ev.scores, parts).ok()?;
    Some(
        ev.scores
            .iter()
            .zip(figures)
            .map(|(s, f)| (&s.method, parts.parts().iter().map(|p| p.kind).zip(f).collect()))
            .collect(),
    )
}

/// The per-part table as Markdown (empty without parts).
fn part_markdown(ev: &Evaluation) -> String {
    let Some(rows) = part_rows(ev) else {
        return match &ev.parts {
            Err(e) if !ev.scores.is_empty() => {
                format!("\nNo per-part scores: the target's face parts were not found ({e}).\n")
            }
            _ => String::new(),
        };
    };
    let Some((_, first)) = rows.first() else { return String::new() };
    let listed: Vec<String> = ev
        .parts
        .iter()
        .flat_map(|p| p.parts())
        .map(|p| format!("{} ({} vertices)", p.kind, p.vertices.len()))
        .collect();
    let mut md = format!(
        "\n### Per part of the face\n\nThe share of the neutral pose's error each method removes in each part of \
         the target's face — {}, found from its shapes (the vertices each region's shapes move by at least {:.0}% \
         of their largest offset); where this take holds a part still (the neutral's error there under {:.0}% of \
         its range of motion), the error a method adds there as a share of that range.\n\n| method |",
        listed.join(", "),
        100.0 * crate::parts::PART_FRACTION,
        100.0 * crate::parts::STILL_FRACTION
    );
    for (kind, _) in first {
        md.push_str(&format!(" {kind} |"));
    }
    md.push_str(&format!("\n|---|{}\n", "---|".repeat(first.len())));
    for (method, figures) in &rows {
        md.push_str(&format!("| {method} |"));
        for (_, f) in figures {
            md.push_str(&format!(" {f} |"));
        }
        md.push('\n');
    }
    md.push_str("\nMean absolute weight error over each part's shapes:\n\n| method |");
    for (kind, _) in first {
        md.push_str(&format!(" {kind} |"));
    }
    md.push_str(&format!("\n|---|{}\n", "---|".repeat(first.len())));
    for s in &ev.scores {
        md.push_str(&format!("| {} |", s.method));
        for p in &s.parts {
            md.push_str(&format!(" {:.4} |", p.weight_mae));
        }
        md.push('\n');
    }
    md
}

/// The frame of the take with the most source weight (its meshes go in the report).
fn busiest_frame(animation: &Animation) -> usize {
    let energy = |f: usize| animation.frame(f).iter().sum::<f32>();
    (0..animation.frame_count()).max_by(|&a, &b| energy(a).total_cmp(&energy(b))).unwrap_or(0)
}

/// The error map of each method's preview renders against the ground truth's.
fn error_rows(ev: &Evaluation) -> Vec<Vec<raster::Frame>> {
    let Some(truth) = ev.preview_renders.last().filter(|_| ev.truth.is_some()) else { return Vec::new() };
    ev.preview_renders[1..ev.preview_renders.len() - 1]
        .iter()
        .map(|row| row.iter().zip(truth).map(|(render, t)| error_map(render, t)).collect())
        .collect()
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
fn animated_column(name: &Method, score: Option<&Score>) -> bool {
    let variant =
        [NEUTRAL, OURS_UNCALIBRATED, OURS_UNSMOOTHED, OURS_WITHOUT_PROFILE, BPNET_ON_TRUTH_UNCALIBRATED]
            .contains(name);
    let is_truth = *name == NAME_MATCHING && score.is_some_and(|s| s.weight_mae == 0.0);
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

fn report_markdown(
    spec: &EvalSpec,
    ev: &Evaluation,
    busiest: usize,
    curves: &[String],
    appendix: &str,
) -> String {
    let (source, target, scores, truth_jitter) = (spec.source, spec.target, &ev.scores, ev.truth_jitter);
    let report = &ev.match_report;
    let mut md = format!(
        "# {}\n\n{} frames at {} fps. Source `{}`: {} vertices, {} shapes. Target `{}`: {} vertices, {} shapes.\n\n",
        spec.title,
        spec.take.weights().frame_count(),
        spec.take.weights().frame_rate(),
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
                md.push_str(&format!("| ground truth | | | | | {:.2e} (1×) |\n", j.vertices));
            }
            md.push_str(&part_markdown(ev));
            if let Some(j) = truth_jitter {
                md.push_str(&format!(
                    "\nJitter: mean length of each vertex's second \
                     difference over frames, `p[f+1] − 2p[f] + p[f−1]`, in rig units per frame²; the \
                     ground truth's weights jitter {:.4} per frame², ours {}.\n\n\
                     ![channels over time](over-time.png)\n\nThe target channels that move most in the \
                     ground truth, over the take.\n",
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
                    .map(|s| s.method.short_label())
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
    if let Some(n) = &ev.networks {
        md.push_str(&format!(
            "\n## The networks: {} ({}²)\n\n![networks](networks.png)\n\nColumns: source render, the image \
             the target's BPNet reads (D_t(E(I_s)), or without ReenactNet the source's own), target rendered \
             at BPNet's weights{}.\n\n- Retargeting: {:.1} frames/s (render, translate, predict).\n",
            n.chain,
            n.image_size,
            match (spec.truth.is_some(), &n.patch) {
                (true, Some(_)) =>
                    ", target ground truth, the patch branch's reenacted patch D^p_t(E(I_s)), \
                                   the truth's patch"
                        .to_string(),
                (false, Some(_)) => ", the patch branch's reenacted patch D^p_t(E(I_s))".to_string(),
                (true, None) => ", target ground truth".to_string(),
                (false, None) => String::new(),
            },
            n.retarget_fps
        ));
        if let Some(p) = &n.patch {
            md.push_str(&format!("- The target BPNet reads a patch beside each image: {}.\n", p.view));
            if let Some([ours, neutral]) = p.reenactment {
                md.push_str(&format!(
                    "- The patch branch against the truth's patches: MAE where the expression shows {:.4} \
                     (the neutral patch's {:.4}), SSIM {:.3} ({:.3}).\n",
                    ours.region_mae.unwrap_or(f64::NAN),
                    neutral.region_mae.unwrap_or(f64::NAN),
                    ours.ssim,
                    neutral.ssim
                ));
            }
            if let Some([ours, neutral]) = p.cycle {
                md.push_str(&format!(
                    "- The cycle in the source's box of the same region, at the patch's resolution: MAE where \
                     the expression shows {:.4} (a cycle that returned the neutral pose: {:.4}), SSIM {:.3} \
                     ({:.3}).\n",
                    ours.region_mae.unwrap_or(f64::NAN),
                    neutral.region_mae.unwrap_or(f64::NAN),
                    ours.ssim,
                    neutral.ssim
                ));
            }
        }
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
                "- The translation alone: the images the target's BPNet reads (ReenactNet's, or without it \
                 the source's own motion images on the target's layout) against the target's images of the \
                 ground truth, MAE {:.4}, SSIM {:.4}; where the expression shows (pixels where the truth \
                 differs from the target's neutral image) MAE {:.4}, the neutral image's {:.4} (lower is \
                 better; equal means the images carry no expression). The row \"{BPNET_ON_TRUTH}\" above \
                 is BPNet on the target's images of the truth: the gap between it and ours is the \
                 translation's.\n",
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
            let patches = n.ablation.iter().any(|a| a.patch.is_some());
            md.push_str(if patches {
                "\n### BPNet loss ablation (held-out target renders)\n\n| training loss | reads | PSNR (dB) | SSIM | \
                 MAE | patch PSNR (dB) | patch SSIM | patch MAE |\n|---|---|---|---|---|---|---|---|\n"
            } else {
                "\n### BPNet loss ablation (held-out target renders)\n\n| training loss | PSNR (dB) | SSIM | MAE |\n|---|---|---|---|\n"
            });
            for a in &n.ablation {
                let r = a.renders;
                let reads = match (patches, a.reads_patch) {
                    (false, _) => String::new(),
                    (true, true) => " face and patch |".into(),
                    (true, false) => " face |".into(),
                };
                md.push_str(&format!("| {} |{reads} {:.2} | {:.4} | {:.4} |", a.loss, r.psnr, r.ssim, r.mae));
                match (patches, a.patch) {
                    (true, Some(p)) => {
                        md.push_str(&format!(" {:.2} | {:.4} | {:.4} |\n", p.psnr, p.ssim, p.mae))
                    }
                    (true, None) => md.push_str(" – | – | – |\n"),
                    (false, _) => md.push('\n'),
                }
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
    md.push_str(appendix);
    md.push_str(&format!(
        "\n## Name matching\n\n```\n{report}```\n\nMeshes of frame {busiest} are in `meshes/`.\n"
    ));
    md
}

/// The scores as a fixed-width table (method, weight MAE, vertex error, worst frame, render
/// SSIM, vertex jitter), one line per method; empty without scores.
pub fn score_table(scores: &[Score]) -> String {
    if scores.is_empty() {
        return String::new();
    }
    let mut out = format!(
        "{:<44} {:>10} {:>14} {:>12} {:>12} {:>14}\n",
        "method", "weight MAE", "vertex error", "worst frame", "render SSIM", "vertex jitter"
    );
    for s in scores {
        out.push_str(&format!(
            "{:<44} {:>10.4} {:>14.4} {:>12.4} {:>12.4} {:>14.3e}\n",
            s.method,
            s.weight_mae,
            s.mean_vertex_error,
            s.worst_frame_vertex_error,
            s.render_ssim,
            s.jitter.vertices
        ));
    }
    out
}

/// The evaluation as a terminal shows it: the ground truth used, the score table, and the
/// networks' figures (cycle, ReenactNet alone, neutral in / out, speed, ablation).
pub fn text_summary(ev: &Evaluation, truth: Option<&GroundTruth>) -> String {
    let mut out = match truth {
        Some(t) => format!("ground truth: {}\n", t.description),
        None => "no ground truth for these rigs: cycle consistency and previews only\n".into(),
    };
    out.push_str(&score_table(&ev.scores));
    if let Some(j) = ev.truth_jitter {
        out.push_str(&format!("{:<44} {:>63.3e}\n", "ground truth", j.vertices));
    }
    if let Some(rows) = part_rows(ev) {
        if let Some((_, first)) = rows.first() {
            out.push_str(&format!("{:<44}", "per part (neutral's error removed)"));
            for (kind, _) in first {
                out.push_str(&format!(" {:>13}", kind.short()));
            }
            out.push('\n');
            for (method, figures) in &rows {
                out.push_str(&format!("{method:<44}"));
                for (_, f) in figures {
                    out.push_str(&format!(" {:>13}", f.to_string()));
                }
                out.push('\n');
            }
        }
    }
    let Some(n) = &ev.networks else { return out };
    if let (Some(c), Some(z)) = (n.cycle, n.cycle_neutral) {
        out.push_str(&format!(
            "cycle consistency: MAE {:.4}, SSIM {:.4} (neutral-pose reference: MAE {:.4}, SSIM {:.4})\n",
            c.mae, c.ssim, z.mae, z.ssim
        ));
        if let (Some(cr), Some(zr)) = (c.region_mae, z.region_mae) {
            out.push_str(&format!(
                "  where the expression shows: cycle MAE {cr:.4}, neutral-pose reference {zr:.4}\n"
            ));
        }
    }
    if let Some([c, z]) = n.patch.as_ref().and_then(|p| p.cycle) {
        out.push_str(&format!(
            "  in the source's patch, where the expression shows: cycle MAE {:.4}, neutral-pose reference {:.4}\n",
            c.region_mae.unwrap_or(f64::NAN),
            z.region_mae.unwrap_or(f64::NAN)
        ));
    }
    if let Some([r, z]) = n.reenactment {
        out.push_str(&format!(
            "the translation alone (the images the target's BPNet reads) against the ground truth's, where the \
             expression shows: MAE {:.4}, the target's neutral image {:.4}\n",
            r.region_mae.unwrap_or(f64::NAN),
            z.region_mae.unwrap_or(f64::NAN)
        ));
    }
    let z = &n.neutral;
    out.push_str(&format!(
        "neutral in, neutral out: BPNet on the target's neutral render mean weight {:.4} (max {:.3} {}), the \
         chain on the source's neutral {:.4} (max {:.3} {})\nretarget {:.1} frames/s\n",
        z.bpnet_mean, z.bpnet_max.0, z.bpnet_max.1, z.ours_mean, z.ours_max.0, z.ours_max.1, n.retarget_fps
    ));
    for a in &n.ablation {
        out.push_str(&format!(
            "BPNet ablation {:>5}: PSNR {:.2} dB, SSIM {:.4}",
            a.loss, a.renders.psnr, a.renders.ssim
        ));
        if let Some(p) = a.patch {
            let reads = if a.reads_patch { "face and patch" } else { "face" };
            out.push_str(&format!(
                "; in the patch PSNR {:.2} dB, SSIM {:.4} (reads the {reads})",
                p.psnr, p.ssim
            ));
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn slugs_are_file_names() {
        assert_eq!(Method::Rbf { poses: 31 }.slug(), "rbf-cross-mapping-k-31");
        assert_eq!(OURS.slug(), "ours");
        assert_eq!(NAME_MATCHING.slug(), "name-matching");
        assert_eq!(Method::Other("Mine, v2!".into()).slug(), "mine-v2");
        assert_eq!(Method::Rbf { poses: 22 }.short_label(), "RBF k=22");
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
}
