//! Pipeline glue behind the `faceretarget` binary, callable from other programs.
//!
//! - [`RigSpec`]: `builtin:NAME` or a rig manifest path, loaded into a [`blendshape::Rig`].
//! - [`demo`]: the README's main job on built-in rigs. Today it samples a held-out source
//!   animation, retargets it by channel-name matching (the baseline the learned pipeline is
//!   measured against), scores it against the exact ground truth the built-in rigs carry (weights,
//!   vertices, and SSIM of renders), and renders a preview strip. ReenactNet and BPNet join it
//!   as their crates land.
//! - [`render_rig`] and [`strip`]: rig renders and image grids for previews.
//! - [`dataset`]: rendered training datasets (format, building, resuming, reading).

use anyhow::{bail, Context, Result};
use blendshape::procedural::{self, BuiltinRig};
use blendshape::{Animation, AnimationStyle, ChannelMap, Manifest, Rig, WeightPolicy};
use std::path::PathBuf;

pub mod dataset;
pub mod pipeline;

/// Where a rig comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum RigSpec {
    /// One of [`procedural::BUILTIN_NAMES`].
    Builtin(String),
    /// A rig manifest (TOML).
    Manifest(PathBuf),
}

impl std::str::FromStr for RigSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.strip_prefix("builtin:") {
            Some(name) if procedural::BUILTIN_NAMES.contains(&name) => Ok(RigSpec::Builtin(name.into())),
            Some(name) => {
                Err(format!("no built-in rig `{name}` (there are: {})", procedural::BUILTIN_NAMES.join(", ")))
            }
            None => Ok(RigSpec::Manifest(PathBuf::from(s))),
        }
    }
}

impl RigSpec {
    /// Loads the rig.
    pub fn load(&self) -> Result<Rig> {
        match self {
            RigSpec::Builtin(name) => Ok(builtin(name)?.rig),
            RigSpec::Manifest(path) => {
                Manifest::load(path).with_context(|| format!("loading rig {}", path.display()))
            }
        }
    }
}

impl RigSpec {
    /// The rig's expression space: a built-in rig's carries the constraints its meanings imply;
    /// a manifest rig's those its names show.
    pub fn expression_space(&self, rig: &Rig) -> Result<blendshape::ExpressionSpace> {
        Ok(match self {
            RigSpec::Builtin(name) => builtin(name)?.expression_space(),
            RigSpec::Manifest(_) => {
                let names: Vec<&str> = rig.shape_names().collect();
                blendshape::ExpressionSpace::for_names(&names)
            }
        })
    }
}

fn builtin(name: &str) -> Result<BuiltinRig> {
    match procedural::builtin(name) {
        Some(rig) => Ok(rig),
        None => bail!("no built-in rig `{name}`"),
    }
}

/// Parses `name=value,name=value` into a weight vector for `rig` (unnamed shapes are 0).
pub fn parse_weights(rig: &Rig, text: &str) -> Result<Vec<f32>> {
    let mut w = vec![0.0; rig.shape_count()];
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (name, value) = part.split_once('=').with_context(|| format!("`{part}` is not `name=value`"))?;
        let k = rig.shape_index(name.trim()).with_context(|| {
            format!("rig {} has no shape `{}` (see `faceretarget inspect`)", rig.name(), name.trim())
        })?;
        w[k] = value.trim().parse().with_context(|| format!("`{value}` is not a number (shape `{name}`)"))?;
    }
    Ok(rig.check_weights(&w, (0.0, 1.0), WeightPolicy::Reject)?)
}

/// A one-paragraph description of a rig.
pub fn describe(rig: &Rig) -> String {
    let (lo, hi) = rig.bounds();
    let units = match rig.units() {
        blendshape::Units::Unknown => "units".to_string(),
        u => format!("{u:?}").to_lowercase(),
    };
    let names: Vec<&str> = rig.shape_names().collect();
    format!(
        "{}: {} vertices, {} triangles, {} shapes ({} stored dense), uvs: {}\n  size {:.2} × {:.2} × {:.2} {}\n  shapes: {}",
        rig.name(),
        rig.vertex_count(),
        rig.triangles().len(),
        rig.shape_count(),
        rig.dense_shape_count(),
        if rig.uvs().is_some() { "yes" } else { "no" },
        hi[0] - lo[0],
        hi[1] - lo[1],
        hi[2] - lo[2],
        units,
        names.join(", ")
    )
}

/// The frames of `animation` to show in a preview: the most active frame of each of `count`
/// equal windows.
pub fn preview_frames(animation: &Animation, count: usize) -> Vec<usize> {
    let activity = |f: usize| animation.frame(f).iter().map(|v| v.abs()).sum::<f32>();
    let (n, windows) = (animation.frame_count(), count.min(animation.frame_count()));
    (0..windows)
        .map(|i| {
            let (start, end) = (i * n / windows, ((i + 1) * n / windows).max(i * n / windows + 1));
            (start..end).max_by(|&a, &b| activity(a).total_cmp(&activity(b))).unwrap_or(start)
        })
        .collect()
}

/// What [`retarget_by_name`] produced.
#[derive(Debug)]
pub struct Retargeted {
    /// The animation on the target rig's shapes.
    pub animation: Animation,
    /// What matched.
    pub report: blendshape::MatchReport,
    /// Frames retargeted per second (mapping and range checks, not rendering).
    pub frames_per_second: f64,
}

/// Retargets `take` onto `target` by channel names (weights clamped to [0, 1]); with `preview`,
/// writes a strip of the most active frames: `source` rig renders (when given) over `target`
/// renders.
pub fn retarget_by_name(
    take: &Animation,
    source: Option<&Rig>,
    target: &Rig,
    preview: Option<&std::path::Path>,
) -> Result<Retargeted> {
    let names: Vec<&str> = target.shape_names().collect();
    let started = std::time::Instant::now();
    let map = ChannelMap::by_name(take.channels(), &names);
    let animation = take.map_to_rig(&map, target, (0.0, 1.0), WeightPolicy::Clamp)?;
    let frames_per_second = take.frame_count() as f64 / started.elapsed().as_secs_f64().max(1e-9);
    if let Some(path) = preview {
        let frames = preview_frames(&animation, PREVIEW_FRAMES);
        let mut rows = Vec::new();
        if let Some(source) = source {
            let source_names: Vec<&str> = source.shape_names().collect();
            let to_source = ChannelMap::by_name(take.channels(), &source_names);
            let on_source = take.map_to_rig(&to_source, source, (0.0, 1.0), WeightPolicy::Clamp)?;
            rows.push(
                frames
                    .iter()
                    .map(|&f| render_rig(source, on_source.frame(f), PREVIEW_SIZE))
                    .collect::<Result<_>>()?,
            );
        }
        rows.push(
            frames
                .iter()
                .map(|&f| render_rig(target, animation.frame(f), PREVIEW_SIZE))
                .collect::<Result<_>>()?,
        );
        raster::write_png(&strip(&rows), path, raster::ColorEncoding::Srgb)?;
    }
    Ok(Retargeted { animation, report: map.report, frames_per_second })
}

/// Frames shown in the demo's preview strip.
const PREVIEW_FRAMES: usize = 6;
/// Paired poses of the RBF cross-mapping baseline (the paper's k for its first pair of rigs).
const RBF_POSES: usize = 31;
/// Side of each preview render, pixels.
const PREVIEW_SIZE: usize = 96;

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
    /// Seed of every random choice.
    pub seed: u64,
    /// Output folder.
    pub out: PathBuf,
    /// Train and run ReenactNet + BPNet at this scale (`None`: baselines only).
    pub networks: Option<pipeline::Scale>,
    /// Show progress bars.
    pub progress: bool,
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
            networks: Some(pipeline::Scale::demo()),
            progress: false,
            stop: None,
        }
    }
}

/// Renders `rig` at `weights`, framed from the front by its neutral bounds.
pub fn render_rig(rig: &Rig, weights: &[f32], size: usize) -> Result<raster::Frame> {
    let positions = rig.evaluate(weights)?;
    let (lo, hi) = rig.bounds();
    let scene = raster::Scene::framing(lo.into(), hi.into(), 0.5);
    let settings = raster::RenderSettings { supersample: 2, ..raster::RenderSettings::new(size, size) };
    Ok(raster::Renderer::new().render(&raster::Mesh::new(&positions, rig.triangles()), &scene, &settings)?)
}

/// Lays equally sized frames out in a grid, one `rows` entry per row.
pub fn strip(rows: &[Vec<raster::Frame>]) -> raster::Frame {
    let (w, h) = rows.first().and_then(|r| r.first()).map(|f| (f.width, f.height)).unwrap_or((0, 0));
    let columns = rows.iter().map(Vec::len).max().unwrap_or(0);
    let (width, height) = (w * columns, h * rows.len());
    let mut out = raster::Frame {
        width,
        height,
        color: vec![glam::Vec3::splat(0.15); width * height],
        alpha: vec![1.0; width * height],
    };
    for (r, row) in rows.iter().enumerate() {
        for (c, frame) in row.iter().enumerate() {
            for y in 0..h {
                for x in 0..w {
                    let a = frame.alpha[y * w + x];
                    let dst = &mut out.color[(r * h + y) * width + c * w + x];
                    *dst = frame.color[y * w + x] * a + *dst * (1.0 - a);
                }
            }
        }
    }
    out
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
}

/// What [`demo`] produced.
#[derive(Debug, Clone)]
pub struct DemoReport {
    /// The learned pipeline's figures, when it ran.
    pub networks: Option<pipeline::NetworkFigures>,
    pub scores: Vec<Score>,
    pub match_report: blendshape::MatchReport,
    pub files: Vec<PathBuf>,
}

/// Scores target animation `predicted` against `truth` (same rig, same frames).
pub fn score(method: &str, rig: &Rig, predicted: &Animation, truth: &Animation) -> Result<Score> {
    if predicted.frame_count() != truth.frame_count() || predicted.channels() != truth.channels() {
        bail!("{method}: predicted and ground-truth animations differ in frames or channels");
    }
    let weight_mae = predicted.values().iter().zip(truth.values()).map(|(a, b)| (a - b).abs()).sum::<f32>()
        / predicted.values().len().max(1) as f32;
    let mut total = 0.0f64;
    let mut worst = 0.0f32;
    for f in 0..truth.frame_count() {
        let (a, b) = (rig.evaluate(predicted.frame(f))?, rig.evaluate(truth.frame(f))?);
        let frame_error = a
            .iter()
            .zip(&b)
            .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
            .sum::<f32>()
            / a.len() as f32;
        total += frame_error as f64;
        worst = worst.max(frame_error);
    }
    Ok(Score {
        method: method.into(),
        weight_mae,
        mean_vertex_error: (total / truth.frame_count().max(1) as f64) as f32,
        worst_frame_vertex_error: worst,
        render_ssim: f64::NAN,
    })
}

/// The main job on built-in rigs; writes its artefacts under `options.out`.
pub fn demo(options: &DemoOptions) -> Result<DemoReport> {
    let source = builtin(&options.source)?;
    let target = builtin(&options.target)?;
    if options.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let out = &options.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;

    // A held-out source performance from the source rig's expression space.
    let space = source.expression_space();
    let animation =
        space.sample_animation(options.frames, options.frame_rate, AnimationStyle::default(), options.seed);

    // Ground truth: the target weights that reproduce the same facial components.
    let truth_map = procedural::ground_truth_map(&source, &target);
    let truth = animation.map_to_rig(&truth_map, &target.rig, (0.0, 1.0), WeightPolicy::Clamp)?;

    // Baseline: channel-name matching.
    let target_names: Vec<&str> = target.rig.shape_names().collect();
    let by_name = ChannelMap::by_name(animation.channels(), &target_names);
    let named = animation.map_to_rig(&by_name, &target.rig, (0.0, 1.0), WeightPolicy::Clamp)?;

    let zero = Animation::new(
        target.rig.shape_names().map(str::to_string).collect(),
        options.frame_rate,
        vec![0.0; truth.values().len()],
    )?;
    // Baseline: RBF cross-mapping from k paired poses (the paper's k = 31): the neutral and
    // k − 1 sampled source poses, each matched on the target as an animator would (here exactly,
    // through the ground truth).
    let mut paired_source = vec![vec![0.0; source.rig.shape_count()]];
    let poses = space.sample_poses(RBF_POSES - 1, options.seed ^ 0x5eed);
    paired_source.extend(poses.chunks(source.rig.shape_count().max(1)).map(<[f32]>::to_vec));
    let paired_target: Vec<Vec<f32>> = paired_source
        .iter()
        .map(|s| {
            let mut t = vec![0.0; target.rig.shape_count()];
            truth_map.apply(s, &mut t);
            t
        })
        .collect();
    let rbf = blendshape::RbfMap::fit(&paired_source, &paired_target, 1e-6)?;
    let mut rbf_values = vec![0.0; truth.values().len()];
    for (f, out) in rbf_values.chunks_mut(target.rig.shape_count().max(1)).enumerate() {
        rbf.apply(animation.frame(f), out);
        let clamped = target.rig.check_weights(out, (0.0, 1.0), WeightPolicy::Clamp)?;
        out.copy_from_slice(&clamped);
    }
    let rbf_animation = Animation::new(
        target.rig.shape_names().map(str::to_string).collect(),
        options.frame_rate,
        rbf_values,
    )?;
    let rbf_label = format!("RBF cross-mapping (k = {RBF_POSES})");
    let networks = match &options.networks {
        Some(scale) => {
            let run =
                pipeline::RunOptions { resume: true, progress: options.progress, stop: options.stop.clone() };
            let target_space = target.expression_space();
            Some(pipeline::run_networks(
                pipeline::RigWithSpace { rig: &source.rig, space: &space },
                pipeline::RigWithSpace { rig: &target.rig, space: &target_space },
                &animation,
                scale,
                options.seed,
                out,
                &run,
            )?)
        }
        None => None,
    };
    let mut methods = vec![
        ("name matching", &named),
        (rbf_label.as_str(), &rbf_animation),
        ("neutral (all weights 0)", &zero),
    ];
    if let Some(n) = &networks {
        methods.push((OURS, &n.result.animation));
    }
    let mut scores = methods
        .iter()
        .map(|(name, anim)| score(name, &target.rig, anim, &truth))
        .collect::<Result<Vec<_>>>()?;

    // Preview: source render, each method's target render and the ground truth, per frame.
    let preview_frames = preview_frames(&animation, PREVIEW_FRAMES);
    let mut rows = vec![Vec::new(); methods.len() + 2];
    let mut ssim = vec![0.0; methods.len()];
    for &f in &preview_frames {
        let truth_render = render_rig(&target.rig, truth.frame(f), PREVIEW_SIZE)?;
        rows[0].push(render_rig(&source.rig, animation.frame(f), PREVIEW_SIZE)?);
        for (m, (_, anim)) in methods.iter().enumerate() {
            let render = render_rig(&target.rig, anim.frame(f), PREVIEW_SIZE)?;
            let (a, b) = (render.rgb(), truth_render.rgb());
            let image = |d| metrics::Image::new(d, PREVIEW_SIZE, PREVIEW_SIZE, 3);
            ssim[m] += metrics::ssim(&image(&a)?, &image(&b)?, &metrics::SsimConfig::wang2004(1.0), None)?
                / preview_frames.len() as f64;
            rows[m + 1].push(render);
        }
        rows[methods.len() + 1].push(truth_render);
    }
    for (s, value) in scores.iter_mut().zip(ssim) {
        s.render_ssim = value;
    }

    let mut files = Vec::new();
    let mut keep = |path: PathBuf| -> PathBuf {
        files.push(path.clone());
        path
    };
    animation.write_csv(&keep(out.join("source.csv")))?;
    named.write_csv(&keep(out.join("target-name-matching.csv")))?;
    truth.write_json(&keep(out.join("target-ground-truth.json")))?;
    let mesh_dir = out.join("meshes");
    std::fs::create_dir_all(&mesh_dir)?;
    let busiest = (0..animation.frame_count())
        .max_by(|&a, &b| {
            let energy = |f: usize| animation.frame(f).iter().sum::<f32>();
            energy(a).total_cmp(&energy(b))
        })
        .unwrap_or(0);
    for (label, rig, weights) in [
        ("source", &source.rig, animation.frame(busiest)),
        ("target-name-matching", &target.rig, named.frame(busiest)),
        ("target-ground-truth", &target.rig, truth.frame(busiest)),
    ] {
        let path = keep(mesh_dir.join(format!("{label}-frame{busiest:04}.obj")));
        blendshape::obj::write_obj(&path, &rig.evaluate(weights)?, rig.triangles(), rig.uvs())?;
    }
    raster::write_png(&strip(&rows), &keep(out.join("preview.png")), raster::ColorEncoding::Srgb)?;
    if let Some(n) = &networks {
        n.result.animation.write_csv(&keep(out.join("target-ours.csv")))?;
        // Per preview frame: source render | D_t(E(source)) | render of BPNet's weights | truth,
        // all in the networks' own view and size.
        let size = n.reenact_image_size;
        let view = |rig: &Rig| {
            let (scene, _, _) = dataset::base_scene(rig, &Default::default());
            (scene, raster::RenderSettings { shadows: true, ..raster::RenderSettings::new(size, size) })
        };
        let (tv_scene, tv_settings) = view(&target.rig);
        let mut grid = Vec::new();
        for &f in &preview_frames {
            grid.push(vec![
                n.result.source_images[f].clone(),
                n.result.reenacted[f].clone(),
                pipeline::render_bytes(&target.rig, n.result.animation.frame(f), &tv_scene, &tv_settings)?,
                pipeline::render_bytes(&target.rig, truth.frame(f), &tv_scene, &tv_settings)?,
            ]);
        }
        trainkit::write_grid(&grid, size, &keep(out.join("networks.png")))?;
        // Per-channel weight error of each method against the ground truth.
        let k = target.rig.shape_count();
        let per_channel = |a: &Animation| -> Vec<f64> {
            (0..k)
                .map(|j| {
                    (0..a.frame_count())
                        .map(|f| (a.frame(f)[j] - truth.frame(f)[j]).abs() as f64)
                        .sum::<f64>()
                        / a.frame_count().max(1) as f64
                })
                .collect()
        };
        let (ours, by_name_err, rbf_err) =
            (per_channel(&n.result.animation), per_channel(&named), per_channel(&rbf_animation));
        let rows: Vec<(String, Vec<f64>)> = target
            .rig
            .shape_names()
            .enumerate()
            .map(|(j, name)| (name.to_string(), vec![ours[j], by_name_err[j], rbf_err[j]]))
            .collect();
        trainkit::plot::bar_chart(
            "weight MAE per target channel",
            &["ours", "name matching", "RBF k=31"],
            &rows,
            &keep(out.join("channels.png")),
        )?;
        blendshape::write_atomic(
            &keep(out.join("networks.json")),
            serde_json::to_string_pretty(&n.figures)?.as_bytes(),
        )?;
    }
    let report_path = keep(out.join("report.md"));
    blendshape::write_atomic(
        &report_path,
        report_markdown(
            options,
            &source.rig,
            &target.rig,
            &scores,
            &by_name.report,
            busiest,
            networks.as_ref().map(|n| &n.figures),
        )
        .as_bytes(),
    )?;
    Ok(DemoReport { scores, match_report: by_name.report, files, networks: networks.map(|n| n.figures) })
}

fn report_markdown(
    options: &DemoOptions,
    source: &Rig,
    target: &Rig,
    scores: &[Score],
    report: &blendshape::MatchReport,
    busiest: usize,
    networks: Option<&pipeline::NetworkFigures>,
) -> String {
    let mut md = format!(
        "# Retargeting demo: `{}` → `{}`\n\n{} frames at {} fps, seed {}. Source: {} vertices, {} shapes. Target: {} vertices, {} shapes.\n\n",
        options.source,
        options.target,
        options.frames,
        options.frame_rate,
        options.seed,
        source.vertex_count(),
        source.shape_count(),
        target.vertex_count(),
        target.shape_count()
    );
    md.push_str(
        "| method | weight MAE | mean vertex error (cm) | worst frame (cm) | render SSIM |\n|---|---|---|---|---|\n",
    );
    for s in scores {
        md.push_str(&format!(
            "| {} | {:.4} | {:.4} | {:.4} | {:.4} |\n",
            s.method, s.weight_mae, s.mean_vertex_error, s.worst_frame_vertex_error, s.render_ssim
        ));
    }
    md.push_str(
        "\n![preview](preview.png)\n\nRows: the source, the target by each method above, the target ground truth.\n",
    );
    if let Some(n) = networks {
        md.push_str(&format!(
            "\n## ReenactNet + BPNet ({} scale, {}²)\n\n![networks](networks.png)\n\nColumns: source render, \
             reenacted image D_t(E(I_s)), target rendered at BPNet's weights, target ground truth.\n\n\
             ![per-channel error](channels.png)\n\n\
             - Cycle consistency source → target → source (renders): MAE {:.4}, SSIM {:.4} (paper, 128²: MAE \
             0.016–0.017, SSIM 0.886–0.895).\n- Retargeting: {:.1} frames/s (render, reenact, predict).\n\n",
            n.scale.name, n.scale.size, n.cycle_mae, n.cycle_ssim, n.retarget_fps
        ));
        md.push_str("### BPNet loss ablation (held-out target renders)\n\n| training loss | PSNR (dB) | SSIM |\n|---|---|---|\n");
        for (mode, psnr, ssim) in &n.ablation {
            md.push_str(&format!("| {mode} | {psnr:.2} | {ssim:.4} |\n"));
        }
        md.push_str("\nPaper (Man B, 128²): L_r only 34.41 dB / 0.966, L_w only 37.66 / 0.973, both 38.65 / 0.977.\n\n");
        md.push_str("### Training\n\n| network | first loss | last loss |\n|---|---|---|\n");
        for (name, first, last) in &n.losses {
            md.push_str(&format!("| {name} | {first:.5} | {last:.5} |\n"));
        }
        md.push_str("\nLoss curves: `models/*/loss.png`; sample strips: `models/*/samples/`.\n\n| stage | seconds |\n|---|---|\n");
        for (stage, secs) in &n.stage_seconds {
            md.push_str(&format!("| {stage} | {secs:.1} |\n"));
        }
    }
    md.push_str(&format!(
        "\n## Name matching\n\n```\n{report}```\n\nMeshes of frame {busiest} are in `meshes/`.\n"
    ));
    md
}

/// The learned method's row in reports.
pub const OURS: &str = "ReenactNet + BPNet (ours)";
