//! Pipeline glue behind the `faceretarget` binary, callable from other programs.
//!
//! - [`RigSpec`]: `builtin:NAME` or a rig manifest path, loaded into a [`blendshape::Rig`].
//! - [`demo`]: the README's main job on built-in rigs: a held-out source performance, datasets
//!   and both networks trained ([`pipeline::train_networks`]), then [`eval::evaluate`] against the
//!   exact ground truth the built-in rigs carry.
//! - [`eval`]: ground truth, baselines (name matching, RBF cross-mapping, neutral), cycle
//!   consistency, the BPNet ablation, and the Markdown/PNG report.
//! - [`pipeline`]: the rendering loss, training wrappers, [`pipeline::NetworkRetargeter`].
//! - [`dataset`]: rendered training datasets (format, framing, building, resuming, reading).
//! - [`config`]: `--config FILE` defaults for any command.
//! - [`retarget_by_name`], [`render_rig`] and [`strip`]: name matching, rig renders and image
//!   grids for previews.

use anyhow::{bail, Context, Result};
use blendshape::procedural::{self, BuiltinRig};
use blendshape::{Animation, AnimationStyle, ChannelMap, Manifest, Rig, WeightPolicy};
use std::path::PathBuf;

pub mod config;
pub mod dataset;
pub mod eval;
pub mod fit;
pub mod pipeline;
pub mod suite;

pub use eval::{Score, OURS};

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
    /// The manifest's path, for a rig read from a file.
    pub fn path(&self) -> Option<&std::path::Path> {
        match self {
            RigSpec::Builtin(_) => None,
            RigSpec::Manifest(path) => Some(path),
        }
    }

    /// Loads the rig.
    pub fn load(&self) -> Result<Rig> {
        match self {
            RigSpec::Builtin(name) => Ok(builtin(name)?.rig),
            RigSpec::Manifest(path) if self.is_gltf() => blendshape::gltf::load_gltf(path, None)
                .with_context(|| format!("loading rig {}", path.display())),
            RigSpec::Manifest(path) => {
                Manifest::load(path).with_context(|| format!("loading rig {}", path.display()))
            }
        }
    }

    /// Whether the rig is a glTF file itself (`.glb` / `.gltf`) rather than a manifest.
    pub fn is_gltf(&self) -> bool {
        self.path().is_some_and(is_gltf_path)
    }
}

/// Whether `path` names a glTF file (`.glb` or `.gltf`).
pub fn is_gltf_path(path: &std::path::Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("glb") || e.eq_ignore_ascii_case("gltf"))
}

/// Writes a take on `target` to `out`: Live Link CSV or JSON by extension, or a `.glb` with the
/// take as a morph-weight animation — added to the target's own GLB (everything else in it kept)
/// when the target is one, else the target rig written whole.
///
/// `nodes` (a profile's `[nodes]`) names the GLB's nodes that the take's head and eye angles
/// turn; they need a `.glb` target (a rig written whole has no such nodes).
pub fn write_take(
    take: &Animation,
    target: &RigSpec,
    rig: &Rig,
    nodes: &blendshape::RotationNodes,
    out: &std::path::Path,
) -> Result<()> {
    let glb = out.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("glb"));
    match target.path() {
        Some(original) if glb && original.extension().is_some_and(|e| e.eq_ignore_ascii_case("glb")) => {
            blendshape::gltf::add_animation_to_glb(original, None, take, nodes, out)?
        }
        _ if glb && !nodes.named().is_empty() => {
            bail!("the profile's [nodes] name nodes of a .glb target; {} is not one", rig.name())
        }
        _ if glb => blendshape::gltf::write_glb(rig, Some(take), out)?,
        _ => take.write(out)?,
    }
    Ok(())
}

/// `inspect` on a glTF file: its meshes with their vertex and morph target counts.
pub fn describe_gltf(path: &std::path::Path) -> Result<String> {
    let meshes =
        blendshape::gltf::list_meshes(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = format!("{}: {} meshes\n", path.display(), meshes.len());
    for m in meshes {
        let shown: Vec<&str> = m.targets.iter().take(12).map(String::as_str).collect();
        out.push_str(&format!(
            "  mesh `{}`: {} vertices, {} morph targets{}{}\n",
            m.name,
            m.vertices,
            m.targets.len(),
            if shown.is_empty() { String::new() } else { format!(": {}", shown.join(", ")) },
            if m.targets.len() > shown.len() { ", …" } else { "" }
        ));
    }
    Ok(out)
}

impl RigSpec {
    /// The rig's expression space: a built-in rig's carries the constraints its meanings imply;
    /// a manifest rig's those its names show.
    pub fn expression_space(&self, rig: &Rig) -> Result<blendshape::ExpressionSpace> {
        Ok(match self {
            RigSpec::Builtin(name) => builtin(name)?.expression_space(),
            RigSpec::Manifest(_) => {
                let names: Vec<&str> = rig.shape_names().collect();
                blendshape::ExpressionSpace::for_names(&names).with_face_regions(rig)
            }
        })
    }
}

pub(crate) fn builtin(name: &str) -> Result<BuiltinRig> {
    match procedural::builtin(name) {
        Some(rig) => Ok(rig),
        None => bail!("no built-in rig `{name}`"),
    }
}

/// Errors when `out` is one of `inputs` (the same file, by canonical path): a command must never
/// replace what it reads.
pub fn check_output_is_not_an_input(out: &std::path::Path, inputs: &[&std::path::Path]) -> Result<()> {
    let canonical = |p: &std::path::Path| -> Option<PathBuf> {
        if let Ok(c) = p.canonicalize() {
            return Some(c);
        }
        let parent = match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.canonicalize().ok()?,
            _ => std::env::current_dir().ok()?,
        };
        Some(parent.join(p.file_name()?))
    };
    let Some(target) = canonical(out) else { return Ok(()) };
    for input in inputs {
        if canonical(input).is_some_and(|c| c == target) {
            bail!("--out {} is an input of this command: write the result elsewhere", out.display());
        }
    }
    Ok(())
}

/// Errors when the output file `out` exists and `force` is not given: an existing result is
/// replaced only when asked (and then atomically, as every writer here writes).
pub fn check_output_is_new(out: &std::path::Path, force: bool) -> Result<()> {
    if !force && std::fs::symlink_metadata(out).is_ok() {
        bail!("{} exists: pass --force to replace it", out.display());
    }
    Ok(())
}

/// A folder of results written whole: the command writes into [`StagedFolder::path`], a fresh
/// folder beside the destination, and [`StagedFolder::commit`] puts it in the destination's
/// place, so a failed or interrupted run leaves the old results as they were and a new one never
/// mixes its files with an earlier run's. A destination that exists and is not empty is
/// replaced only with `force`.
#[derive(Debug)]
pub struct StagedFolder {
    destination: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl StagedFolder {
    /// Prepares to write `destination`; errors if one of the command's `inputs` lies inside it
    /// (replacing the folder would delete what the command reads).
    pub fn begin(destination: &std::path::Path, force: bool, inputs: &[&std::path::Path]) -> Result<Self> {
        if let Ok(folder) = destination.canonicalize() {
            if let Some(input) =
                inputs.iter().find(|i| i.canonicalize().is_ok_and(|c| c.starts_with(&folder)))
            {
                bail!(
                    "--out {} holds {}, an input of this command: write the results elsewhere",
                    destination.display(),
                    input.display()
                );
            }
        }
        let occupied = match std::fs::read_dir(destination) {
            Ok(mut entries) => entries.next().is_some(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(_) if destination.exists() => bail!("{} exists and is not a folder", destination.display()),
            Err(e) => return Err(e).with_context(|| format!("reading {}", destination.display())),
        };
        if occupied && !force {
            bail!(
                "{} exists and holds files: pass --force to replace it, or write elsewhere",
                destination.display()
            );
        }
        let name = destination
            .file_name()
            .with_context(|| format!("{} names no folder", destination.display()))?
            .to_string_lossy()
            .into_owned();
        let parent = match destination.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&staging);
        std::fs::create_dir(&staging).with_context(|| format!("creating {}", staging.display()))?;
        Ok(Self { destination: destination.to_path_buf(), staging, committed: false })
    }

    /// Where the command writes.
    pub fn path(&self) -> &std::path::Path {
        &self.staging
    }

    /// Moves the finished folder into place (the old one, if any, is removed after).
    pub fn commit(mut self) -> Result<()> {
        let old = self.staging.with_file_name(format!(
            "{}.old",
            self.staging.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        ));
        let had_old = self.destination.exists();
        if had_old {
            std::fs::rename(&self.destination, &old)
                .with_context(|| format!("moving {} aside", self.destination.display()))?;
        }
        if let Err(e) = std::fs::rename(&self.staging, &self.destination) {
            if had_old {
                let _ = std::fs::rename(&old, &self.destination);
            }
            return Err(e).with_context(|| format!("moving the results into {}", self.destination.display()));
        }
        self.committed = true;
        if had_old {
            std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
        }
        Ok(())
    }
}

impl Drop for StagedFolder {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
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

/// Retargets `take` onto `target` by channel names (weights clamped to [0, 1], then through
/// `profile`'s channel calibrations; head and eye rotations passed through); with `preview`, writes a `.png` strip of the most active frames or
/// a `.gif` of the whole take: `source` rig renders (when given) beside `target` renders.
pub fn retarget_by_name(
    take: &Animation,
    source: Option<&Rig>,
    target: &Rig,
    profile: Option<&blendshape::Profile>,
    preview: Option<&std::path::Path>,
) -> Result<Retargeted> {
    let names: Vec<&str> = target.shape_names().collect();
    let started = std::time::Instant::now();
    let map = ChannelMap::by_name(take.channels(), &names);
    let mut animation = take.map_to_rig(&map, target, (0.0, 1.0), WeightPolicy::Clamp)?;
    if let Some(profile) = profile {
        animation = profile.apply(&animation)?;
    }
    let frames_per_second = take.frame_count() as f64 / started.elapsed().as_secs_f64().max(1e-9);
    if let Some(path) = preview {
        let on_source = source
            .map(|source| {
                let source_names: Vec<&str> = source.shape_names().collect();
                let to_source = ChannelMap::by_name(take.channels(), &source_names);
                take.map_to_rig(&to_source, source, (0.0, 1.0), WeightPolicy::Clamp).map(|a| (source, a))
            })
            .transpose()?;
        if preview_is_animated(path)? {
            let mut columns: Vec<(&Rig, &Animation)> = on_source.iter().map(|(r, a)| (*r, a)).collect();
            columns.push((target, &animation));
            write_take_animation(&columns, path)?;
        } else {
            let frames = preview_frames(&animation, PREVIEW_FRAMES);
            let mut rows = Vec::new();
            for (rig, a) in on_source.iter().map(|(r, a)| (*r, a)).chain([(target, &animation)]) {
                rows.push(
                    frames
                        .iter()
                        .map(|&f| render_rig(rig, a.frame(f), PREVIEW_SIZE))
                        .collect::<Result<_>>()?,
                );
            }
            raster::write_png(&strip(&rows), path, raster::ColorEncoding::Srgb)?;
        }
    }
    let animation = animation.with_rotations_of(take)?;
    Ok(Retargeted { animation, report: map.report, frames_per_second })
}

/// Side of each face in an animated preview, pixels.
pub const ANIMATED_PREVIEW_SIZE: usize = 256;

/// Whether a preview path asks for the whole take animated (`.gif`, or `.mp4` where `ffmpeg` is
/// installed) rather than a strip of still frames (`.png`); any other extension is an error
/// naming the path.
pub fn preview_is_animated(path: &std::path::Path) -> Result<bool> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("gif" | "mp4") => Ok(true),
        Some("png") => Ok(false),
        _ => bail!(
            "{}: a preview is a .png strip of still frames, or the whole take as .gif or .mp4",
            path.display()
        ),
    }
}

/// Whether the `ffmpeg` program runs on this machine (MP4 previews need it).
pub fn ffmpeg_available() -> bool {
    std::process::Command::new("ffmpeg")
        .arg("-version")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Writes the whole take animated at `path` (`.gif`, or `.mp4` through `ffmpeg`); see
/// [`write_take_animations`]. Returns the frames written.
pub fn write_take_animation(columns: &[(&Rig, &Animation)], path: &std::path::Path) -> Result<u64> {
    Ok(write_take_animations(columns, &[path])?[0])
}

/// Writes the whole take animated at each of `paths` (`.gif`, or `.mp4` through `ffmpeg`),
/// rendering each frame once: one column per `(rig, animation)` pair (same frame count and
/// rate), each face [`ANIMATED_PREVIEW_SIZE`]²; a GIF shows frames at up to
/// [`raster::MAX_GIF_FPS`], an MP4 every frame at the take's rate. Returns the frames each got.
pub fn write_take_animations(columns: &[(&Rig, &Animation)], paths: &[&std::path::Path]) -> Result<Vec<u64>> {
    use rayon::prelude::*;
    let Some((_, first)) = columns.first() else { bail!("an animated preview needs an animation") };
    if columns.iter().any(|(_, a)| a.frame_count() != first.frame_count()) {
        bail!("the columns of an animated preview differ in frame count");
    }
    let render = |f: usize| -> Result<raster::Frame> {
        let row: Vec<raster::Frame> = columns
            .iter()
            .map(|(rig, a)| render_rig(rig, a.frame(f), ANIMATED_PREVIEW_SIZE))
            .collect::<Result<_>>()?;
        Ok(strip(&[row]))
    };
    let samples: Vec<raster::Frame> =
        preview_frames(first, 4).into_par_iter().map(render).collect::<Result<_>>()?;
    enum Writer {
        Gif(raster::GifWriter, usize),
        Mp4(raster::Mp4Writer),
    }
    let gif_stride = raster::gif_stride(first.frame_rate());
    let mut writers = Vec::new();
    for path in paths {
        writers.push(if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mp4")) {
            let (w, h) = (samples[0].width, samples[0].height);
            Writer::Mp4(raster::Mp4Writer::create(path, w, h, first.frame_rate())?)
        } else {
            let rate = first.frame_rate() / gif_stride as f32;
            Writer::Gif(raster::GifWriter::create(path, &samples, rate)?, gif_stride)
        });
    }
    let every_frame = writers.iter().any(|w| matches!(w, Writer::Mp4(_)));
    let step = if every_frame { 1 } else { gif_stride };
    let shown: Vec<usize> = (0..first.frame_count()).step_by(step).collect();
    for chunk in shown.chunks(32) {
        let frames: Vec<raster::Frame> = chunk.par_iter().map(|&f| render(f)).collect::<Result<_>>()?;
        for (&f, frame) in chunk.iter().zip(&frames) {
            for writer in &mut writers {
                match writer {
                    Writer::Gif(w, stride) if f % *stride == 0 => w.push(frame)?,
                    Writer::Gif(..) => {}
                    Writer::Mp4(w) => w.push(frame)?,
                }
            }
        }
    }
    let mut written = Vec::new();
    for writer in writers {
        written.push(match writer {
            Writer::Gif(w, _) => {
                let n = w.frames();
                w.finish()?;
                n
            }
            Writer::Mp4(w) => {
                let n = w.frames();
                w.finish()?;
                n
            }
        });
    }
    Ok(written)
}

/// Frames shown in a `retarget` preview strip.
const PREVIEW_FRAMES: usize = 6;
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

/// What [`demo`] produced.
#[derive(Debug, Clone)]
pub struct DemoReport {
    /// The learned pipeline's figures, when it ran.
    pub networks: Option<pipeline::NetworkFigures>,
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
        bail!("--frames must be at least 1");
    }
    let out = &options.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let space = source.expression_space();
    let animation = space.sample_animation(
        options.frames,
        options.frame_rate,
        AnimationStyle::default(),
        options.seed,
    )?;
    let truth = eval::GroundTruth::builtin(&source, &target);

    let trained = match &options.networks {
        Some(scale) => {
            let run =
                pipeline::RunOptions { resume: true, progress: options.progress, stop: options.stop.clone() };
            let target_space = target.expression_space();
            Some(pipeline::train_networks(
                pipeline::RigWithSpace { rig: &source.rig, space: &space },
                pipeline::RigWithSpace { rig: &target.rig, space: &target_space },
                scale,
                options.seed,
                out,
                &run,
            )?)
        }
        None => None,
    };
    let started = std::time::Instant::now();
    let mut spec = eval::EvalSpec::new(
        &format!("Retargeting demo: `{}` → `{}`", options.source, options.target),
        &source.rig,
        &target.rig,
        &animation,
        &space,
        out,
    );
    spec.truth = Some(&truth);
    spec.rbf_poses = vec![RBF_POSES];
    spec.seed = options.seed;
    spec.models = trained.as_ref().map(|t| &t.models);
    if let Some(t) = &trained {
        spec.appendix = t.markdown();
    }
    let report = eval::evaluate(&spec)?;
    let mut files = report.files;
    let networks = match (trained, report.networks) {
        (Some(t), Some(n)) => {
            let mut stage_seconds = t.stage_seconds;
            stage_seconds.push(("retarget + evaluation".into(), started.elapsed().as_secs_f64()));
            let figures = pipeline::NetworkFigures {
                scale: t.scale,
                cycle_mae: n.cycle.map_or(f64::NAN, |c| c.mae),
                cycle_ssim: n.cycle.map_or(f64::NAN, |c| c.ssim),
                cycle_neutral: n.cycle_neutral.map_or((f64::NAN, f64::NAN), |c| (c.mae, c.ssim)),
                cycle_region: (
                    n.cycle.and_then(|c| c.region_mae).unwrap_or(f64::NAN),
                    n.cycle_neutral.and_then(|c| c.region_mae).unwrap_or(f64::NAN),
                ),
                reenactment_region: n.reenactment.and_then(|[r, z]| Some((r.region_mae?, z.region_mae?))),
                retarget_fps: n.retarget_fps,
                ablation: n.ablation.iter().map(|(m, a)| (m.clone(), a.psnr, a.ssim)).collect(),
                stage_seconds,
                losses: t.losses,
            };
            let path = out.join("networks.json");
            blendshape::write_atomic(&path, serde_json::to_string_pretty(&figures)?.as_bytes())?;
            files.push(path);
            Some(figures)
        }
        _ => None,
    };
    Ok(DemoReport { scores: report.scores, match_report: report.match_report, files, networks })
}

/// Paired poses of the demo's RBF cross-mapping baseline (the paper's k for its first pair).
const RBF_POSES: usize = 31;
