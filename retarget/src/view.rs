//! How every image for the networks is made: [`View`] (size, framing, shadows, supersampling,
//! byte encoding, per-frame jitter, and a window: one box of the frame through a crop camera)
//! placed on a rig ([`View::on`] → [`RigView`]), which renders it.
//!
//! Dataset frames, the rendering loss, the retargeter's and the evaluation's renders all go
//! through a [`RigView`]; datasets and checkpoints record the [`View`] (as its text), and a
//! network used with images of another view is an error. Renders frame the rig's
//! [`expressive_bounds`], so the expressions get the pixels.

use crate::error::fail;
use crate::{Error, Result};
use blendshape::Rig;
use raster::{Jitter, Mesh, RenderParams, RenderSettings, Renderer, Scene};
use serde::{Deserialize, Serialize};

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

/// How image bytes encode colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImageEncoding {
    /// Linear RGB × 255, rounded and clamped ([`raster::Frame::rgb8`]), 3 bytes per pixel.
    #[default]
    LinearRgb8,
    /// No shading: each pixel's motion from the rig's own neutral ([`raster::MotionFrame`]:
    /// x, y and depth in units of the image), as [`encode_motion`] bytes, 3 per pixel. Every rig
    /// is measured against its own rest pose, so the same expression on two heads gives
    /// similar images.
    Motion,
}

/// The motion [`ImageEncoding::Motion`] encodes at full scale, in units of the image.
pub const MOTION_RANGE: f32 = 0.25;

/// A motion component as a byte: 128 for none, a signed square root of its share of
/// [`MOTION_RANGE`] (clamped) otherwise, so a brow's few-hundredths move takes tens of levels
/// beside the jaw's tenths.
pub fn encode_motion(m: f32) -> u8 {
    let share = (m.abs() / MOTION_RANGE).min(1.0).sqrt().copysign(m);
    (127.5 + 127.5 * share).round().clamp(0.0, 255.0) as u8
}

/// The motion an [`encode_motion`] byte stands for (the byte's centre).
pub fn decode_motion(byte: u8) -> f32 {
    let share = (byte as f32 - 127.5) / 127.5;
    share * share.abs() * MOTION_RANGE
}

/// A `side`² motion image ([`ImageEncoding::Motion`] bytes) registered onto another layout by
/// `alignment` ([`autoenc::align::register`] of two rigs' motion images): each aligned pixel
/// samples the original bilinearly (still outside it), and its motion is rescaled into the
/// aligned image's units (x and depth by the columns' stretch, y by the rows').
pub fn align_motion(image: &[u8], side: usize, alignment: &autoenc::align::Alignment) -> Vec<u8> {
    let decoded: Vec<f32> = image.iter().map(|&b| decode_motion(b)).collect();
    align_motion_values(&decoded, side, alignment).into_iter().map(encode_motion).collect()
}

/// [`align_motion`] on decoded motion components (3 per pixel).
pub fn align_motion_values(decoded: &[f32], side: usize, alignment: &autoenc::align::Alignment) -> Vec<f32> {
    let at = |x: i64, y: i64, c: usize| -> f32 {
        if x < 0 || y < 0 || x >= side as i64 || y >= side as i64 {
            return 0.0;
        }
        decoded[(y as usize * side + x as usize) * 3 + c]
    };
    let (columns, rows) = (alignment.columns, alignment.rows);
    let mut out = vec![0.0f32; decoded.len()];
    for v in 0..side {
        // Pixel centres: aligned `u + 0.5` samples the original at `scale (u + 0.5) + offset`.
        let y = rows.scale * (v as f32 + 0.5) + rows.offset - 0.5;
        let (y0, fy) = (y.floor(), y - y.floor());
        for u in 0..side {
            let x = columns.scale * (u as f32 + 0.5) + columns.offset - 0.5;
            let (x0, fx) = (x.floor(), x - x.floor());
            let (x0, y0) = (x0 as i64, y0 as i64);
            for c in 0..3 {
                let m = at(x0, y0, c) * (1.0 - fx) * (1.0 - fy)
                    + at(x0 + 1, y0, c) * fx * (1.0 - fy)
                    + at(x0, y0 + 1, c) * (1.0 - fx) * fy
                    + at(x0 + 1, y0 + 1, c) * fx * fy;
                let stretch = if c == 1 { rows.scale } else { columns.scale };
                out[(v * side + u) * 3 + c] = m / stretch;
            }
        }
    }
    out
}

impl ImageEncoding {
    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> usize {
        3
    }

    /// A rendered frame's bytes (shaded encodings only).
    pub fn encode(self, frame: &raster::Frame) -> Vec<u8> {
        frame.rgb8()
    }

    /// The linear value a byte stands for (shaded encodings only).
    pub fn decode(self, byte: u8) -> f32 {
        byte as f32 / 255.0
    }

    /// Whether images are shaded renders (what the rendering loss compares).
    pub fn is_shaded(self) -> bool {
        self == Self::LinearRgb8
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
            ImageEncoding::Motion => write!(f, ", motion"),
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
            if part == "motion" && view.encoding == ImageEncoding::LinearRgb8 {
                view.encoding = ImageEncoding::Motion;
                continue;
            }
            if let Some(bounds) = part.strip_prefix("window ") {
                let values: Vec<f32> =
                    bounds.split(' ').map(str::parse).collect::<Result<_, _>>().map_err(|_| bad())?;
                match values[..] {
                    [x0, y0, x1, y1]
                        if view.window.is_none() && view.encoding == ImageEncoding::LinearRgb8 =>
                    {
                        view.window = Some([x0, y0, x1, y1])
                    }
                    _ => return Err(bad()),
                }
                continue;
            }
            match part.strip_suffix("× supersampling").and_then(|n| n.parse().ok()) {
                Some(n)
                    if view.supersample == 1
                        && view.window.is_none()
                        && view.encoding == ImageEncoding::LinearRgb8
                        && n != 1 =>
                {
                    view.supersample = n
                }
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

    /// Where each surface point seen at rest moves at `weights` (the base view, no encoding):
    /// per pixel the decoded units of [`ImageEncoding::Motion`], x, y and depth, but rasterized
    /// at rest, so the image is linear in the rig's weights up to the projection.
    pub fn rest_motion(&self, renderer: &mut Renderer, weights: &[f32]) -> Result<Vec<f32>> {
        let positions = self.rig.evaluate(weights)?;
        let rest = Mesh::new(self.rig.neutral(), self.rig.triangles());
        let frame = renderer.render_motion(&rest, &positions, &self.scene(None), &self.settings)?;
        Ok(frame.motion.iter().flat_map(|m| (-*m).to_array()).collect())
    }

    /// The rig at `weights` under `params` (the base view for `None`), encoded.
    pub fn render(
        &self,
        renderer: &mut Renderer,
        weights: &[f32],
        params: Option<&RenderParams>,
    ) -> Result<Vec<u8>> {
        let positions = self.rig.evaluate(weights)?;
        let mesh = Mesh::new(&positions, self.rig.triangles());
        match self.view.encoding {
            ImageEncoding::LinearRgb8 => {
                let frame = renderer.render(&mesh, &self.scene(params), &self.settings)?;
                Ok(self.view.encoding.encode(&frame))
            }
            ImageEncoding::Motion => {
                let frame =
                    renderer.render_motion(&mesh, self.rig.neutral(), &self.scene(params), &self.settings)?;
                Ok(frame.motion.iter().flat_map(|m| m.to_array()).map(encode_motion).collect())
            }
        }
    }
}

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
