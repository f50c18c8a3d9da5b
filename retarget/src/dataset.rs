//! Rendered training datasets: frames of a rig (sampled from its expression space, or taken from
//! an animation) rendered with seeded rendering-parameter jitter, packed for streaming.
//!
//! On-disk format (a folder):
//! - `manifest.json`: [`DatasetManifest`] — rig name and hash, image size, frame count, seed,
//!   source, jitter, file names, and `frames_done` (how many records are complete).
//! - `images.u8`: `frames × height × width × 3` bytes, linear RGB × 255 (clamped), row-major,
//!   row 0 at the top; one fixed-size record per frame, so frame `i` is at `i · H · W · 3`.
//! - `weights.f32`: `frames × shapes` little-endian `f32`, the rig weights of each frame.
//! - `params.f32`: `frames × 19` little-endian `f32`, the paper's rendering parameters `p`.
//!
//! Building is parallel (frames in chunks across threads), shows progress, and is resumable: an
//! interrupted run leaves `frames_done` at the last complete chunk, and the next run with the same
//! settings truncates any partial record and continues. The same settings give the same bytes.
//! Camera and light jitter depend only on `(seed, frame)` and the rig's size, so a source and a
//! target dataset made with one seed share their relative camera and light motion per frame.

use crate::error::{fail, ResultExt};
use crate::{Error, Result};
use blendshape::{Animation, ExpressionSpace, PoseMixture, Regime, Rig};
use raster::{Jitter, Mesh, RenderParams, RenderSettings, Renderer, Scene};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Frames rendered between two manifest updates.
const CHUNK: usize = 32;

/// Where a dataset's weights come from.
#[derive(Debug, Clone)]
pub enum FrameSource {
    /// Sparse valid poses from the rig's expression space (the paper's Discussion), with the
    /// space's `active_shapes`.
    Sampled(ExpressionSpace),
    /// Poses from a mixture of regimes (rest, subtle, speech, sparse, dense) over the rig's
    /// expression space; `sparse` and `dense` alone give exactly [`FrameSource::Sampled`]'s
    /// poses with 3 and 15 active shapes.
    Mixture(ExpressionSpace, PoseMixture),
    /// The frames of an animation already mapped onto the rig's shapes.
    Animation(Animation),
}

/// What to build.
#[derive(Debug, Clone)]
pub struct DatasetSpec {
    /// Frames to render.
    pub frames: usize,
    /// Image side in pixels.
    pub size: usize,
    /// Seed of the poses and the jitter.
    pub seed: u64,
    /// Cast shadows.
    pub shadows: bool,
    /// Jitter of the rendering parameters, as fractions of the rig's size for offsets.
    pub jitter: RelativeJitter,
}

/// [`raster::Jitter`] with offsets relative to the rig's size, so rigs in different units move
/// alike.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RelativeJitter {
    /// Camera orbit, radians.
    pub camera_angle: f32,
    /// Model offset, fraction of the rig's largest extent.
    pub model_offset: f32,
    /// Relative scale change.
    pub model_scale: f32,
    /// Light offset, fraction of the camera distance.
    pub light_offset: f32,
}

impl Default for RelativeJitter {
    fn default() -> Self {
        Self { camera_angle: 0.08, model_offset: 0.02, model_scale: 0.05, light_offset: 0.3 }
    }
}

/// The most frames a dataset holds.
pub const MAX_FRAMES: usize = 10_000_000;
/// The most shapes a dataset's rig has.
pub const MAX_SHAPES: usize = 4096;

/// The largest `dataset --jitter` scale: past a few times the default amplitudes the camera
/// orbits and the model moves so far that the face leaves the frame.
pub const MAX_JITTER_SCALE: f32 = 4.0;

impl RelativeJitter {
    /// Every amplitude times `factor` (0: no jitter).
    pub fn scaled(self, factor: f32) -> Self {
        Self {
            camera_angle: self.camera_angle * factor,
            model_offset: self.model_offset * factor,
            model_scale: self.model_scale * factor,
            light_offset: self.light_offset * factor,
        }
    }
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetManifest {
    /// Always `faceretarget-dataset`.
    pub format: String,
    /// Format version.
    pub version: u32,
    /// Rig name.
    pub rig: String,
    /// FNV-1a hash of the rig's geometry and shapes (hex).
    pub rig_hash: String,
    /// Shape names, the columns of `weights.f32`.
    pub shapes: Vec<String>,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Frames the dataset has when complete.
    pub frames: usize,
    /// Complete records on disk.
    pub frames_done: usize,
    /// Seed.
    pub seed: u64,
    /// `sampled` or `animation:<frames>`.
    pub source: String,
    /// Shadows on.
    pub shadows: bool,
    /// Jitter.
    pub jitter: RelativeJitter,
}

/// How a dataset's images were made, as far as a network trained on them sees it: what a
/// renderer must match for the network to read its images. Per-frame jitter is training
/// augmentation and not part of it. Recorded in every checkpoint (as its `Display` text).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct View {
    /// Image side, pixels.
    pub size: usize,
    /// Shadows cast.
    pub shadows: bool,
    /// The framing's version ([`FORMAT_VERSION`]: v2 frames the rig's expressive region).
    pub framing: u32,
}

impl std::fmt::Display for View {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let shadows = if self.shadows { "shadows" } else { "no shadows" };
        write!(f, "{}² images, {shadows}, framing v{}", self.size, self.framing)
    }
}

/// FNV-1a over the rig's neutral, triangles, shape names and offsets.
pub fn rig_hash(rig: &Rig) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= *b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for p in rig.neutral().iter().flatten() {
        eat(&p.to_le_bytes());
    }
    for i in rig.triangles().iter().flatten() {
        eat(&i.to_le_bytes());
    }
    for shape in rig.shapes() {
        eat(shape.name.as_bytes());
        for d in shape.delta.to_dense(rig.vertex_count()).iter().flatten() {
            eat(&d.to_le_bytes());
        }
    }
    format!("{h:016x}")
}

/// Dataset format version: 2 frames the rig's expressive region (v1 framed the whole mesh).
pub const FORMAT_VERSION: u32 = 2;

/// The box datasets and retargeting frame: the vertices some shape moves by at least
/// [`EXPRESSIVE_FRACTION`] of that shape's own largest displacement (so eyelids count for a blink
/// as the chin does for the jaw; shapes that move under 1% of the rig's largest offset are noise), padded by [`FRAMING_PAD`] of its size per side; the whole rig
/// when no shape moves anything. On a head with neck and scalp (ICT-FaceKit, MakeHuman) this is
/// brows to chin, cheek to cheek, so the expressions get the pixels.
pub fn expressive_bounds(rig: &Rig) -> (glam::Vec3, glam::Vec3) {
    let squared = |o: &[f32; 3]| o[0] * o[0] + o[1] * o[1] + o[2] * o[2];
    let largest_of = |delta: &blendshape::Delta| match delta {
        blendshape::Delta::Dense(d) => d.iter().map(squared).fold(0.0f32, f32::max),
        blendshape::Delta::Sparse { offsets, .. } => offsets.iter().map(squared).fold(0.0f32, f32::max),
    };
    let largest: Vec<f32> = rig.shapes().iter().map(|s| largest_of(&s.delta)).collect();
    let overall = largest.iter().copied().fold(0.0f32, f32::max);
    let fraction = EXPRESSIVE_FRACTION * EXPRESSIVE_FRACTION; // of squared lengths
    let mut expressive = vec![false; rig.vertex_count()];
    for (shape, &most) in rig.shapes().iter().zip(&largest) {
        // A shape whose largest offset is below 1% of the rig's moves nothing here but
        // rounding noise (ICT's pupil shapes inside the face region): it would frame noise.
        if most <= overall * 1e-4 {
            continue;
        }
        match &shape.delta {
            blendshape::Delta::Dense(d) => {
                for (e, o) in expressive.iter_mut().zip(d) {
                    *e |= squared(o) >= most * fraction;
                }
            }
            blendshape::Delta::Sparse { indices, offsets } => {
                for (&i, o) in indices.iter().zip(offsets) {
                    expressive[i as usize] |= squared(o) >= most * fraction;
                }
            }
        }
    }
    let (whole_lo, whole_hi) = rig.bounds();
    let (whole_lo, whole_hi) = (glam::Vec3::from(whole_lo), glam::Vec3::from(whole_hi));
    let (mut lo, mut hi) = (glam::Vec3::splat(f32::INFINITY), glam::Vec3::splat(f32::NEG_INFINITY));
    for (p, _) in rig.neutral().iter().zip(&expressive).filter(|(_, &e)| e) {
        lo = lo.min(glam::Vec3::from(*p));
        hi = hi.max(glam::Vec3::from(*p));
    }
    if !(lo.cmple(hi).all() && lo.is_finite() && hi.is_finite()) {
        return (whole_lo, whole_hi);
    }
    let pad = (hi - lo) * FRAMING_PAD;
    ((lo - pad).max(whole_lo), (hi + pad).min(whole_hi))
}

/// See [`expressive_bounds`].
pub const EXPRESSIVE_FRACTION: f32 = 0.5;
/// See [`expressive_bounds`].
pub const FRAMING_PAD: f32 = 0.1;

/// The base scene of a rig (framing its [`expressive_bounds`]) and the jitter scaled to it.
pub fn base_scene(rig: &Rig, jitter: &RelativeJitter) -> (Scene, Jitter, glam::Vec3) {
    let (lo, hi) = expressive_bounds(rig);
    let scene = Scene::framing(lo, hi, 0.5);
    let size = (hi - lo).max_element();
    let distance = (scene.camera.position() - (lo + hi) * 0.5).length();
    let absolute = Jitter {
        camera_angle: jitter.camera_angle,
        model_offset: jitter.model_offset * size,
        model_scale: jitter.model_scale,
        light_offset: jitter.light_offset * distance,
    };
    (scene, absolute, (lo + hi) * 0.5)
}

struct Files {
    images: PathBuf,
    weights: PathBuf,
    params: PathBuf,
    manifest: PathBuf,
}

fn files(dir: &Path) -> Files {
    Files {
        images: dir.join("images.u8"),
        weights: dir.join("weights.f32"),
        params: dir.join("params.f32"),
        manifest: dir.join("manifest.json"),
    }
}

fn write_manifest(path: &Path, manifest: &DatasetManifest) -> Result<()> {
    blendshape::write_atomic(path, serde_json::to_string_pretty(manifest)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Opens `path` for appending after truncating it to `len` bytes (dropping a partial record).
fn append_at(path: &Path, len: u64) -> Result<std::fs::File> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let on_disk = file.metadata()?.len();
    if on_disk < len {
        fail!(
            "{} is shorter ({on_disk} bytes) than its manifest says ({len}): the dataset is damaged",
            path.display()
        );
    }
    file.set_len(len)?;
    let mut file = file;
    use std::io::Seek;
    file.seek(std::io::SeekFrom::End(0))?;
    Ok(file)
}

/// Builds (or resumes) the dataset of `rig` in `dir`. `progress(done, total)` is called after
/// every chunk. When `stop` is set, returns after the current chunk with an error saying how
/// far it got (what is on disk resumes). Returns the final manifest.
pub fn build(
    rig: &Rig,
    source: &FrameSource,
    spec: &DatasetSpec,
    dir: &Path,
    stop: Option<&std::sync::atomic::AtomicBool>,
    mut progress: impl FnMut(usize, usize),
) -> Result<DatasetManifest> {
    if spec.frames == 0 || spec.size == 0 {
        fail!(Settings, "a dataset needs at least one frame and one pixel");
    }
    if spec.frames > MAX_FRAMES || spec.size > raster::MAX_IMAGE_SIDE {
        fail!(
            Settings,
            "{} frames of {}² is past the limits ({MAX_FRAMES} frames, {}² images)",
            spec.frames,
            spec.size,
            raster::MAX_IMAGE_SIDE
        );
    }
    let k = rig.shape_count();
    let weights: Vec<f32> = match source {
        FrameSource::Sampled(space) => {
            if space.names().len() != k {
                fail!("the expression space has {} shapes, the rig {k}", space.names().len());
            }
            space.sample_poses(spec.frames, spec.seed)
        }
        FrameSource::Mixture(space, mixture) => {
            if space.names().len() != k {
                fail!("the expression space has {} shapes, the rig {k}", space.names().len());
            }
            mixture.sample_poses(space, spec.frames, spec.seed)
        }
        FrameSource::Animation(animation) => {
            if animation.frame_count() == 0 {
                fail!("the animation has no frames to render");
            }
            if animation.channels().len() != k {
                fail!(
                    "the animation has {} channels, the rig {k} shapes: map it onto the rig first",
                    animation.channels().len()
                );
            }
            (0..spec.frames).flat_map(|f| animation.frame(f % animation.frame_count()).to_vec()).collect()
        }
    };
    let source_name = match source {
        FrameSource::Sampled(space) => format!("sampled, {} active shapes per pose", space.active_shapes),
        // The single sparse / dense regimes name themselves as the plain sampler did, so
        // datasets made with `--active-shapes 3` / `15` before the mixtures still resume.
        FrameSource::Mixture(_, m) if *m == PoseMixture::only(Regime::Sparse) => {
            format!("sampled, {} active shapes per pose", blendshape::mixture::SPARSE_ACTIVE)
        }
        FrameSource::Mixture(_, m) if *m == PoseMixture::only(Regime::Dense) => {
            format!("sampled, {} active shapes per pose", blendshape::mixture::DENSE_ACTIVE)
        }
        FrameSource::Mixture(_, m) => format!("sampled, poses {m}"),
        FrameSource::Animation(a) => format!("animation:{}", a.frame_count()),
    };
    let mut manifest = DatasetManifest {
        format: "faceretarget-dataset".into(),
        version: FORMAT_VERSION,
        rig: rig.name().into(),
        rig_hash: rig_hash(rig),
        shapes: rig.shape_names().map(str::to_string).collect(),
        width: spec.size,
        height: spec.size,
        frames: spec.frames,
        frames_done: 0,
        seed: spec.seed,
        source: source_name,
        shadows: spec.shadows,
        jitter: spec.jitter,
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let f = files(dir);
    if !f.manifest.exists() {
        if let Some(stray) = [&f.images, &f.weights, &f.params].into_iter().find(|p| p.exists()) {
            fail!(
                "{} holds {} but no manifest.json: it is not a dataset this command would resume, and \
                 writing would truncate that file; use another folder",
                dir.display(),
                stray.display()
            );
        }
    }
    if f.manifest.exists() {
        let existing = open_manifest(&f.manifest)?;
        let mut expected = manifest.clone();
        expected.frames_done = existing.frames_done;
        if existing != expected {
            fail!(Mismatch,
                "{} was made with other settings (rig {} / {}, {}×{}, {} frames, seed {}, source {}); use another folder",
                f.manifest.display(),
                existing.rig,
                existing.rig_hash,
                existing.width,
                existing.height,
                existing.frames,
                existing.seed,
                existing.source
            );
        }
        manifest.frames_done = existing.frames_done;
    }
    let record = spec.size * spec.size * 3;
    let mut images = append_at(&f.images, (manifest.frames_done * record) as u64)?;
    let mut weight_file = append_at(&f.weights, (manifest.frames_done * k * 4) as u64)?;
    let mut params_file = append_at(&f.params, (manifest.frames_done * 19 * 4) as u64)?;
    write_manifest(&f.manifest, &manifest)?;

    let (scene, jitter, centre) = base_scene(rig, &spec.jitter);
    let base = RenderParams::from_scene(&scene);
    let settings = RenderSettings { shadows: spec.shadows, ..RenderSettings::new(spec.size, spec.size) };
    progress(manifest.frames_done, spec.frames);
    while manifest.frames_done < spec.frames {
        if stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
            fail!(
                Stopped,
                "stopped after {} of {} frames of {}: run the command again to resume",
                manifest.frames_done,
                spec.frames,
                dir.display()
            );
        }
        let chunk: Vec<usize> =
            (manifest.frames_done..(manifest.frames_done + CHUNK).min(spec.frames)).collect();
        let rendered: Vec<(Vec<u8>, RenderParams)> = chunk
            .par_iter()
            .map_init(Renderer::new, |renderer, &i| -> Result<(Vec<u8>, RenderParams)> {
                let w = &weights[i * k..(i + 1) * k];
                let positions = rig.evaluate(w)?;
                let params = base.jittered(centre, &jitter, spec.seed, i as u64);
                let mut frame_scene = scene.clone();
                params.apply(&mut frame_scene);
                let frame =
                    renderer.render(&Mesh::new(&positions, rig.triangles()), &frame_scene, &settings)?;
                let bytes = frame.rgb8();
                Ok((bytes, params))
            })
            .collect::<Result<_>>()?;
        for (&i, (bytes, params)) in chunk.iter().zip(&rendered) {
            images.write_all(bytes).map_err(Error::io(&f.images))?;
            for w in &weights[i * k..(i + 1) * k] {
                weight_file.write_all(&w.to_le_bytes()).map_err(Error::io(&f.weights))?;
            }
            for v in params.to_array() {
                params_file.write_all(&v.to_le_bytes()).map_err(Error::io(&f.params))?;
            }
        }
        for (file, path) in [(&images, &f.images), (&weight_file, &f.weights), (&params_file, &f.params)] {
            file.sync_data().map_err(Error::io(path))?;
        }
        manifest.frames_done += chunk.len();
        write_manifest(&f.manifest, &manifest)?;
        progress(manifest.frames_done, spec.frames);
    }
    Ok(manifest)
}

fn open_manifest(path: &Path) -> Result<DatasetManifest> {
    let text = blendshape::read_text(path).with_context(|| format!("reading {}", path.display()))?;
    let manifest: DatasetManifest = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a dataset manifest", path.display()))?;
    if manifest.format != "faceretarget-dataset" {
        fail!("{}: unknown dataset format {}", path.display(), manifest.format);
    }
    // Sizes come from a file: check them before anything is allocated or offset by them.
    let record = manifest.width.checked_mul(manifest.height).and_then(|p| p.checked_mul(3));
    let total = record.and_then(|r| r.checked_mul(manifest.frames));
    if manifest.width != manifest.height
        || manifest.width == 0
        || manifest.width > raster::MAX_IMAGE_SIDE
        || manifest.frames > MAX_FRAMES
        || manifest.frames_done > manifest.frames
        || manifest.shapes.len() > MAX_SHAPES
        || total.is_none()
    {
        fail!(
            "{}: {}×{} images, {} frames ({} done), {} shapes is not a dataset this build reads (square \
             images up to {}², up to {MAX_FRAMES} frames and {MAX_SHAPES} shapes)",
            path.display(),
            manifest.width,
            manifest.height,
            manifest.frames,
            manifest.frames_done,
            manifest.shapes.len(),
            raster::MAX_IMAGE_SIDE
        );
    }
    if manifest.version != FORMAT_VERSION {
        fail!(
            "{}: dataset format v{}, this build reads v{FORMAT_VERSION} (v2 frames the rig's expressive region): \
             render it again with `dataset`",
            path.display(),
            manifest.version
        );
    }
    Ok(manifest)
}

/// A dataset opened for reading; records are read on demand (nothing is loaded up front).
#[derive(Debug)]
pub struct Dataset {
    /// Its manifest.
    pub manifest: DatasetManifest,
    dir: PathBuf,
}

impl Dataset {
    /// Opens a complete dataset.
    pub fn open(dir: &Path) -> Result<Self> {
        let manifest = open_manifest(&files(dir).manifest)?;
        if manifest.frames_done != manifest.frames {
            fail!(
                "{}: only {} of {} frames are rendered; run `dataset` again to finish it",
                dir.display(),
                manifest.frames_done,
                manifest.frames
            );
        }
        Ok(Self { manifest, dir: dir.to_path_buf() })
    }

    /// The view its images were rendered in.
    pub fn view(&self) -> View {
        View { size: self.manifest.width, shadows: self.manifest.shadows, framing: self.manifest.version }
    }

    /// Errors unless the dataset was rendered from exactly `rig`.
    pub fn check_rig(&self, rig: &Rig) -> Result<()> {
        let hash = rig_hash(rig);
        if hash != self.manifest.rig_hash {
            fail!(
                Mismatch,
                "{} was rendered from rig {} ({}), not from {} ({hash})",
                self.dir.display(),
                self.manifest.rig,
                self.manifest.rig_hash,
                rig.name()
            );
        }
        Ok(())
    }

    fn read(&self, path: &Path, offset: usize, len: usize) -> Result<Vec<u8>> {
        use std::io::{Read, Seek};
        let mut file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
        file.seek(std::io::SeekFrom::Start(offset as u64))?;
        let mut bytes = vec![0; len];
        file.read_exact(&mut bytes).with_context(|| format!("{} is truncated", path.display()))?;
        Ok(bytes)
    }

    /// Image `i` as interleaved RGB bytes.
    pub fn image(&self, i: usize) -> Result<Vec<u8>> {
        self.check_index(i)?;
        let record = self.manifest.width * self.manifest.height * 3;
        self.read(&files(&self.dir).images, i * record, record)
    }

    fn check_index(&self, i: usize) -> Result<()> {
        if i >= self.manifest.frames {
            fail!("{}: frame {i} asked of {} frames", self.dir.display(), self.manifest.frames);
        }
        Ok(())
    }

    fn floats(&self, path: &Path, i: usize, n: usize) -> Result<Vec<f32>> {
        let bytes = self.read(path, i * n * 4, n * 4)?;
        Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect())
    }

    /// The rig weights of frame `i`.
    pub fn weights(&self, i: usize) -> Result<Vec<f32>> {
        self.check_index(i)?;
        self.floats(&files(&self.dir).weights, i, self.manifest.shapes.len())
    }

    /// The rendering parameters of frame `i`.
    pub fn params(&self, i: usize) -> Result<RenderParams> {
        self.check_index(i)?;
        let v = self.floats(&files(&self.dir).params, i, 19)?;
        Ok(RenderParams::from_array(v.try_into().unwrap()))
    }
}
