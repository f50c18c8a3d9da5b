//! Rendered training datasets: frames of a rig (sampled from its expression space, or taken from
//! an animation) rendered with seeded rendering-parameter jitter, packed for streaming.
//!
//! Every image for the networks — dataset frames, the retargeter's renders, the rendering
//! loss's — is made through one [`View`] (size, framing, shadows, supersampling, byte encoding,
//! per-frame jitter) placed on a rig ([`View::on`] → [`RigView`]); the view is stored in the
//! manifest and, as [`View`]'s text, in every checkpoint trained on the dataset, and a network
//! used with images of another view is an error.
//!
//! On-disk format (a folder):
//! - `manifest.json`: [`DatasetManifest`] — rig name and hash, the [`View`], frame count, seed,
//!   source, and `frames_done` (how many records are complete).
//! - `images.u8`: `frames × size × size × 3` bytes in the view's [`ImageEncoding`], row-major,
//!   row 0 at the top; one fixed-size record per frame, so frame `i` is at `i · size² · 3`.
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
    /// Seed of the poses and the jitter.
    pub seed: u64,
    /// How the frames are rendered (its jitter is each frame's, seeded by `seed` and the frame).
    pub view: View,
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

/// How far past the frame's edges a view's window may reach (frame units).
pub const WINDOW_REACH: f32 = 0.5;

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
    /// How the images were rendered.
    pub view: View,
    /// Frames the dataset has when complete.
    pub frames: usize,
    /// Complete records on disk.
    pub frames_done: usize,
    /// Seed.
    pub seed: u64,
    /// `sampled` or `animation:<frames>`.
    pub source: String,
}

/// A v2 manifest: the view's fields at the top level, images always linear 8-bit without
/// supersampling. Read and upgraded; never written.
#[derive(Deserialize)]
struct ManifestV2 {
    format: String,
    rig: String,
    rig_hash: String,
    shapes: Vec<String>,
    width: usize,
    height: usize,
    frames: usize,
    frames_done: usize,
    seed: u64,
    source: String,
    shadows: bool,
    jitter: RelativeJitter,
}

/// How image bytes encode colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImageEncoding {
    /// Linear RGB × 255, rounded and clamped ([`raster::Frame::rgb8`]), 3 bytes per pixel.
    #[default]
    LinearRgb8,
}

impl ImageEncoding {
    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> usize {
        3
    }

    /// A rendered frame's bytes.
    pub fn encode(self, frame: &raster::Frame) -> Vec<u8> {
        frame.rgb8()
    }

    /// The linear value a byte stands for.
    pub fn decode(self, byte: u8) -> f32 {
        byte as f32 / 255.0
    }
}

/// How images for the networks are made: the one description shared by dataset building, the
/// rendering loss and retargeting ([`View::on`]). Stored in dataset manifests; checkpoints record
/// its text ([`Display`](std::fmt::Display)), which names everything a renderer must match for a
/// network to read its images — all fields but `jitter`, per-frame training augmentation that
/// retargeting renders without ([`View::unjittered`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct View {
    /// Image side, pixels (images are square).
    pub size: usize,
    /// The framing's version ([`FRAMING_VERSION`]: v2 frames the rig's expressive region).
    pub framing: u32,
    /// Shadows cast.
    pub shadows: bool,
    /// Samples per pixel side, box-filtered down (1: one sample at each pixel centre).
    pub supersample: usize,
    /// How colour becomes bytes.
    pub encoding: ImageEncoding,
    /// Per-frame camera, model and light jitter (zero: every frame in the base view).
    pub jitter: RelativeJitter,
    /// A patch: only the box `[x0, y0, x1, y1]` of the frame (frame units, y down), rendered
    /// through a crop camera at `size²` as large as it fits ([`raster::Crop::covering`]);
    /// `None` for the whole frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<[f32; 4]>,
}

impl View {
    /// Square `size`² images in the current framing, with or without shadows, one sample per
    /// pixel, linear 8-bit, no jitter.
    pub fn new(size: usize, shadows: bool) -> Self {
        Self {
            size,
            framing: FRAMING_VERSION,
            shadows,
            supersample: 1,
            encoding: ImageEncoding::LinearRgb8,
            jitter: RelativeJitter::default().scaled(0.0),
            window: None,
        }
    }

    /// The patch of this view showing `bounds` of its frame at `size²` pixels.
    pub fn windowed(self, bounds: [f32; 4], size: usize) -> Self {
        Self { size, window: Some(bounds), ..self }
    }

    /// This view of the whole frame (its window dropped).
    pub fn whole(self) -> Self {
        Self { window: None, ..self }
    }

    /// The crop camera of the window, if any.
    fn crop(&self) -> Result<Option<raster::Crop>> {
        let Some(bounds) = self.window else { return Ok(None) };
        let [x0, y0, x1, y1] = bounds;
        let inside = |v: f32| v.is_finite() && (-WINDOW_REACH..=1.0 + WINDOW_REACH).contains(&v);
        if !(bounds.iter().all(|&v| inside(v)) && x1 > x0 && y1 > y0) {
            fail!(
                Settings,
                "window {bounds:?} is not a box of the frame (x0 < x1, y0 < y1, each within {} to {})",
                -WINDOW_REACH,
                1.0 + WINDOW_REACH
            );
        }
        Ok(Some(
            raster::Crop::covering(bounds, 1.0, self.size, self.size)
                .map_err(|e| crate::Error::Settings(format!("window {bounds:?} at {}²: {e}", self.size)))?,
        ))
    }

    /// This view with per-frame `jitter`.
    pub fn with_jitter(self, jitter: RelativeJitter) -> Self {
        Self { jitter, ..self }
    }

    /// This view without jitter: the one retargeting renders in.
    pub fn unjittered(self) -> Self {
        self.with_jitter(RelativeJitter::default().scaled(0.0))
    }

    /// Bytes of one image.
    pub fn image_bytes(&self) -> usize {
        self.size * self.size * self.encoding.bytes_per_pixel()
    }

    /// Errors unless this build renders such a view (a view read from a file is checked before
    /// any size in it is used).
    pub fn validate(&self) -> Result<()> {
        if !(1..=raster::MAX_IMAGE_SIDE).contains(&self.size) {
            fail!(
                Settings,
                "{}² images are past the limits (sides 1 to {})",
                self.size,
                raster::MAX_IMAGE_SIDE
            );
        }
        if self.framing != FRAMING_VERSION {
            fail!(Settings, "framing v{} is not one this build renders (v{FRAMING_VERSION})", self.framing);
        }
        if !(1..=raster::MAX_SUPERSAMPLE).contains(&self.supersample) {
            fail!(
                Settings,
                "supersampling {} is past the limits (1 to {})",
                self.supersample,
                raster::MAX_SUPERSAMPLE
            );
        }
        let (j, most) = (self.jitter, RelativeJitter::default().scaled(MAX_JITTER_SCALE));
        let amplitudes = [
            ("camera angle", j.camera_angle, most.camera_angle),
            ("model offset", j.model_offset, most.model_offset),
            ("model scale", j.model_scale, most.model_scale),
            ("light offset", j.light_offset, most.light_offset),
        ];
        for (name, value, max) in amplitudes {
            if !(value.is_finite() && (0.0..=max).contains(&value)) {
                fail!(
                    Settings,
                    "jitter {name} {value} is past the limits (0 to {max}, {MAX_JITTER_SCALE} × the default)"
                );
            }
        }
        self.crop()?;
        Ok(())
    }

    /// This view placed on `rig`: the scene framing its [`expressive_bounds`], the settings, the
    /// jitter in the rig's units.
    pub fn on<'a>(&self, rig: &'a Rig) -> RigView<'a> {
        let (scene, jitter, centre) = base_scene(rig, &self.jitter);
        let settings = RenderSettings {
            shadows: self.shadows,
            supersample: self.supersample,
            // A window `validate` refuses renders nothing: the renderer refuses its crop.
            crop: self.crop().unwrap_or(Some(raster::Crop { full_width: 0, full_height: 0, x: 0, y: 0 })),
            ..RenderSettings::new(self.size, self.size)
        };
        RigView { rig, view: *self, scene, settings, jitter, centre }
    }
}

impl std::fmt::Display for View {
    /// What a reader must match. Supersampling and the encoding are named only where they are
    /// not the defaults, so the text of every view recorded before they were fields reads the
    /// same.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let shadows = if self.shadows { "shadows" } else { "no shadows" };
        write!(f, "{}² images, {shadows}, framing v{}", self.size, self.framing)?;
        if self.supersample != 1 {
            write!(f, ", {}× supersampling", self.supersample)?;
        }
        if let Some([x0, y0, x1, y1]) = self.window {
            write!(f, ", window {x0} {y0} {x1} {y1}")?;
        }
        match self.encoding {
            ImageEncoding::LinearRgb8 => Ok(()),
        }
    }
}

impl std::str::FromStr for View {
    type Err = Error;

    /// Reads a view's text back (without jitter: the text does not carry it).
    fn from_str(text: &str) -> Result<Self> {
        let bad = || {
            crate::error::Error::Input(format!(
                "`{text}` is not a view (e.g. `64² images, shadows, framing v2`)"
            ))
        };
        let mut parts = text.split(", ");
        let size = parts.next().and_then(|p| p.strip_suffix("² images")).and_then(|n| n.parse().ok());
        let shadows = match parts.next() {
            Some("shadows") => Some(true),
            Some("no shadows") => Some(false),
            _ => None,
        };
        let framing = parts.next().and_then(|p| p.strip_prefix("framing v")).and_then(|n| n.parse().ok());
        let (Some(size), Some(shadows), Some(framing)) = (size, shadows, framing) else { return Err(bad()) };
        let mut view = Self { framing, ..Self::new(size, shadows) };
        for part in parts {
            if let Some(bounds) = part.strip_prefix("window ") {
                let values: Vec<f32> =
                    bounds.split(' ').map(str::parse).collect::<Result<_, _>>().map_err(|_| bad())?;
                match values[..] {
                    [x0, y0, x1, y1] if view.window.is_none() => view.window = Some([x0, y0, x1, y1]),
                    _ => return Err(bad()),
                }
                continue;
            }
            match part.strip_suffix("× supersampling").and_then(|n| n.parse().ok()) {
                Some(n) if view.supersample == 1 && view.window.is_none() && n != 1 => view.supersample = n,
                _ => return Err(bad()),
            }
        }
        view.validate()?;
        Ok(view)
    }
}

/// A [`View`] on a rig: renders the rig's poses as network images.
#[derive(Debug, Clone)]
pub struct RigView<'a> {
    rig: &'a Rig,
    view: View,
    scene: Scene,
    settings: RenderSettings,
    jitter: Jitter,
    centre: glam::Vec3,
}

impl RigView<'_> {
    /// The view.
    pub fn view(&self) -> &View {
        &self.view
    }

    /// The rig.
    pub fn rig(&self) -> &Rig {
        self.rig
    }

    /// The rendering parameters of dataset frame `index` under `seed`: the base scene's, moved
    /// by the view's jitter.
    pub fn frame_params(&self, seed: u64, index: u64) -> RenderParams {
        RenderParams::from_scene(&self.scene).jittered(self.centre, &self.jitter, seed, index)
    }

    /// The scene under `params` (the base scene for `None`).
    pub fn scene(&self, params: Option<&RenderParams>) -> Scene {
        let mut scene = self.scene.clone();
        if let Some(params) = params {
            params.apply(&mut scene);
        }
        scene
    }

    /// The render settings.
    pub fn settings(&self) -> &RenderSettings {
        &self.settings
    }

    /// The rig at `weights` under `params` (the base view for `None`), encoded.
    pub fn render(
        &self,
        renderer: &mut Renderer,
        weights: &[f32],
        params: Option<&RenderParams>,
    ) -> Result<Vec<u8>> {
        let positions = self.rig.evaluate(weights)?;
        let frame = renderer.render(
            &Mesh::new(&positions, self.rig.triangles()),
            &self.scene(params),
            &self.settings,
        )?;
        Ok(self.view.encoding.encode(&frame))
    }
}

/// FNV-1a, fed in pieces.
struct Fnv1a(u64);

impl Fnv1a {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }

    fn eat(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= *b as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }

    fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

/// FNV-1a of `bytes` (hex).
pub fn bytes_hash(bytes: &[u8]) -> String {
    let mut h = Fnv1a::new();
    h.eat(bytes);
    h.hex()
}

/// FNV-1a over the rig's neutral, triangles, shape names and offsets.
pub fn rig_hash(rig: &Rig) -> String {
    let mut h = Fnv1a::new();
    for p in rig.neutral().iter().flatten() {
        h.eat(&p.to_le_bytes());
    }
    for i in rig.triangles().iter().flatten() {
        h.eat(&i.to_le_bytes());
    }
    for shape in rig.shapes() {
        h.eat(shape.name.as_bytes());
        for d in shape.delta.to_dense(rig.vertex_count()).iter().flatten() {
            h.eat(&d.to_le_bytes());
        }
    }
    h.hex()
}

/// Manifest format version: 3 stores the [`View`] whole (v2 had its fields at the top level and
/// is upgraded on reading; v1 framed the whole mesh and is refused).
pub const FORMAT_VERSION: u32 = 3;

/// The framing's version: 2 frames the rig's expressive region ([`expressive_bounds`]), 1 framed
/// the whole mesh.
pub const FRAMING_VERSION: u32 = 2;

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
    atomicfile::write(path, serde_json::to_string_pretty(manifest)?.as_bytes())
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

/// A dataset's three record files opened for appending after the manifest's complete records.
struct Records {
    files: Files,
    images: std::fs::File,
    weights: std::fs::File,
    params: std::fs::File,
}

impl Records {
    /// Opens `dir`'s record files, truncated to `manifest.frames_done` records (a partial record
    /// of an interrupted run is dropped), and writes the manifest.
    fn open(dir: &Path, manifest: &DatasetManifest) -> Result<Self> {
        let (done, k) = (manifest.frames_done, manifest.shapes.len());
        let files = files(dir);
        let images = append_at(&files.images, (done * manifest.view.image_bytes()) as u64)?;
        let weights = append_at(&files.weights, (done * k * 4) as u64)?;
        let params = append_at(&files.params, (done * 19 * 4) as u64)?;
        write_manifest(&files.manifest, manifest)?;
        Ok(Self { files, images, weights, params })
    }

    /// Appends one frame's record.
    fn push(&mut self, image: &[u8], weights: &[f32], params: &RenderParams) -> Result<()> {
        let f = &self.files;
        self.images.write_all(image).map_err(Error::io(&f.images))?;
        for w in weights {
            self.weights.write_all(&w.to_le_bytes()).map_err(Error::io(&f.weights))?;
        }
        for v in params.to_array() {
            self.params.write_all(&v.to_le_bytes()).map_err(Error::io(&f.params))?;
        }
        Ok(())
    }

    /// Syncs the records, then records `manifest` (whose `frames_done` now counts them).
    fn commit(&self, manifest: &DatasetManifest) -> Result<()> {
        let f = &self.files;
        for (file, path) in
            [(&self.images, &f.images), (&self.weights, &f.weights), (&self.params, &f.params)]
        {
            file.sync_data().map_err(Error::io(path))?;
        }
        write_manifest(&f.manifest, manifest)
    }
}

/// Errors with how far the dataset in `dir` got when `stop` is set (what is on disk resumes).
fn check_stop(
    stop: Option<&std::sync::atomic::AtomicBool>,
    manifest: &DatasetManifest,
    dir: &Path,
) -> Result<()> {
    if stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
        fail!(
            Stopped,
            "stopped after {} of {} frames of {}: run the command again to resume",
            manifest.frames_done,
            manifest.frames,
            dir.display()
        );
    }
    Ok(())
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
    if spec.frames == 0 || spec.frames > MAX_FRAMES {
        fail!(Settings, "a dataset has 1 to {MAX_FRAMES} frames, not {}", spec.frames);
    }
    spec.view.validate()?;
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
        view: spec.view,
        frames: spec.frames,
        frames_done: 0,
        seed: spec.seed,
        source: source_name,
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
                "{} was made with other settings (rig {} / {}, {}, {} frames, seed {}, source {}); use another folder",
                f.manifest.display(),
                existing.rig,
                existing.rig_hash,
                existing.view,
                existing.frames,
                existing.seed,
                existing.source
            );
        }
        manifest.frames_done = existing.frames_done;
    }
    let mut records = Records::open(dir, &manifest)?;

    let view = spec.view.on(rig);
    progress(manifest.frames_done, spec.frames);
    while manifest.frames_done < spec.frames {
        check_stop(stop, &manifest, dir)?;
        let chunk: Vec<usize> =
            (manifest.frames_done..(manifest.frames_done + CHUNK).min(spec.frames)).collect();
        let rendered: Vec<(Vec<u8>, RenderParams)> = chunk
            .par_iter()
            .map_init(Renderer::new, |renderer, &i| -> Result<(Vec<u8>, RenderParams)> {
                // Jittered even at zero amplitudes, so every dataset frame goes one way.
                let params = view.frame_params(spec.seed, i as u64);
                Ok((view.render(renderer, &weights[i * k..(i + 1) * k], Some(&params))?, params))
            })
            .collect::<Result<_>>()?;
        for (&i, (bytes, params)) in chunk.iter().zip(&rendered) {
            records.push(bytes, &weights[i * k..(i + 1) * k], params)?;
        }
        manifest.frames_done += chunk.len();
        records.commit(&manifest)?;
        progress(manifest.frames_done, spec.frames);
    }
    Ok(manifest)
}

/// Writes (or resumes) in `dir` a dataset with `from`'s frames — its weights and rendering
/// parameters — and images made from its images by `transform` (called on chunks, in order,
/// with the chunk's frame indices; it returns one image of the same view per input). `how` names the transform in the
/// manifest's `source`, so a folder made by another transform is refused. `stop` and `progress`
/// as in [`build`].
pub fn derive(
    from: &Dataset,
    how: &str,
    dir: &Path,
    stop: Option<&std::sync::atomic::AtomicBool>,
    mut progress: impl FnMut(usize, usize),
    mut transform: impl FnMut(&[usize], &[Vec<u8>]) -> Result<Vec<Vec<u8>>>,
) -> Result<DatasetManifest> {
    let mut manifest = DatasetManifest {
        frames_done: 0,
        source: format!("{how} of ({})", from.manifest.source),
        ..from.manifest.clone()
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let f = files(dir);
    if f.manifest.exists() {
        let existing = open_manifest(&f.manifest)?;
        if existing != (DatasetManifest { frames_done: existing.frames_done, ..manifest.clone() }) {
            fail!(
                Mismatch,
                "{} holds another dataset ({}); use another folder",
                dir.display(),
                existing.source
            );
        }
        manifest.frames_done = existing.frames_done;
    }
    let record = manifest.view.image_bytes();
    let mut records = Records::open(dir, &manifest)?;
    progress(manifest.frames_done, manifest.frames);
    while manifest.frames_done < manifest.frames {
        check_stop(stop, &manifest, dir)?;
        let chunk: Vec<usize> =
            (manifest.frames_done..(manifest.frames_done + 8 * CHUNK).min(manifest.frames)).collect();
        let inputs: Vec<Vec<u8>> = chunk.iter().map(|&i| from.image(i)).collect::<Result<_>>()?;
        let outputs = transform(&chunk, &inputs)?;
        if outputs.len() != inputs.len() || outputs.iter().any(|o| o.len() != record) {
            fail!(
                Mismatch,
                "{how} made {} images for {} inputs of {record} bytes",
                outputs.len(),
                inputs.len()
            );
        }
        for (&i, image) in chunk.iter().zip(&outputs) {
            records.push(image, &from.weights(i)?, &from.params(i)?)?;
        }
        manifest.frames_done += chunk.len();
        records.commit(&manifest)?;
        progress(manifest.frames_done, manifest.frames);
    }
    Ok(manifest)
}

fn open_manifest(path: &Path) -> Result<DatasetManifest> {
    let text = blendshape::read_text(path).with_context(|| format!("reading {}", path.display()))?;
    let not_a_manifest = || format!("{} is not a dataset manifest", path.display());
    let value: serde_json::Value = serde_json::from_str(&text).with_context(not_a_manifest)?;
    if value.get("format").and_then(|f| f.as_str()) != Some("faceretarget-dataset") {
        fail!("{}: not a faceretarget dataset manifest (format {})", path.display(), value["format"]);
    }
    let version = value.get("version").and_then(|v| v.as_u64()).unwrap_or(0);
    let manifest: DatasetManifest = match version {
        3 => serde_json::from_value(value).with_context(not_a_manifest)?,
        2 => {
            let old: ManifestV2 = serde_json::from_value(value).with_context(not_a_manifest)?;
            if old.width != old.height {
                fail!("{}: {}×{} images; datasets are square", path.display(), old.width, old.height);
            }
            DatasetManifest {
                format: old.format,
                version: FORMAT_VERSION,
                rig: old.rig,
                rig_hash: old.rig_hash,
                shapes: old.shapes,
                view: View::new(old.width, old.shadows).with_jitter(old.jitter),
                frames: old.frames,
                frames_done: old.frames_done,
                seed: old.seed,
                source: old.source,
            }
        }
        v => fail!(
            "{}: dataset format v{v}, this build reads v2 and v{FORMAT_VERSION} (v2 frames the rig's \
             expressive region): render it again with `dataset`",
            path.display()
        ),
    };
    // Sizes come from a file: check them before anything is allocated or offset by them.
    if let Err(e) = manifest.view.validate() {
        fail!("{}: {e}", path.display());
    }
    let total = manifest.view.image_bytes().checked_mul(manifest.frames);
    if manifest.frames > MAX_FRAMES
        || manifest.frames_done > manifest.frames
        || manifest.shapes.len() > MAX_SHAPES
        || total.is_none()
    {
        fail!(
            "{}: {} frames ({} done), {} shapes is not a dataset this build reads (up to {MAX_FRAMES} \
             frames and {MAX_SHAPES} shapes)",
            path.display(),
            manifest.frames,
            manifest.frames_done,
            manifest.shapes.len(),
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
        self.manifest.view
    }

    /// The folder it was opened from.
    pub fn dir(&self) -> &Path {
        &self.dir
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
        let record = self.manifest.view.image_bytes();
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
