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
use crate::view::{RelativeJitter, View};
use crate::{Error, Result};
use blendshape::{Animation, ExpressionSpace, PoseMixture, Regime, Rig};
use raster::{RenderParams, Renderer};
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

/// The most frames a dataset holds.
pub const MAX_FRAMES: usize = 10_000_000;
/// The most shapes a dataset's rig has.
pub const MAX_SHAPES: usize = 4096;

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
