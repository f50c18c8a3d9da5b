//! What is rendered: camera, model transform, light, material, texture, settings, and the
//! paper's 19-value rendering parameter vector.

use crate::RenderError;
use glam::{Mat3, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Which image axis the field of view spans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FovAxis {
    /// Horizontal: `tx = tan(fov / 2)`, `ty = tx · H / W`.
    X,
    /// Vertical: `ty = tan(fov / 2)`, `tx = ty · W / H`.
    #[default]
    Y,
}

/// A pinhole camera: a world→camera rotation + translation (`c = R p + t`, rows of `R` the
/// camera's right, up and forward axes) and a field of view. Camera space looks down +z with
/// +y up; image row 0 is at the top (Mitsuba's convention).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Rows `right`, `up`, `forward` of the world→camera rotation.
    pub rotation: Mat3,
    /// Translation `t` of `c = R p + t`.
    pub translation: Vec3,
    /// Full field of view along `fov_axis`, radians.
    pub fov: f32,
    /// Axis the field of view spans.
    pub fov_axis: FovAxis,
    /// Triangles with a vertex nearer than this (camera-space z) are not drawn.
    pub near: f32,
}

impl Camera {
    /// Looks from `origin` at `target`: `f = normalize(target − origin)`,
    /// `right = normalize(f × up)`, `up' = right × f` (Mitsuba's `look_at`).
    pub fn look_at(origin: Vec3, target: Vec3, up: Vec3, fov: f32, fov_axis: FovAxis) -> Self {
        let f = (target - origin).normalize();
        let right = f.cross(up).normalize();
        let up = right.cross(f);
        let rotation = Mat3::from_cols(right, up, f).transpose();
        Self { rotation, translation: -(rotation * origin), fov, fov_axis, near: 1e-3 }
    }

    /// From a row-major 3×4 world→camera matrix `[R | t]`.
    pub fn from_matrix(m: [f32; 12], fov: f32, fov_axis: FovAxis) -> Self {
        let rotation = Mat3::from_cols_array(&[m[0], m[4], m[8], m[1], m[5], m[9], m[2], m[6], m[10]]);
        Self { rotation, translation: Vec3::new(m[3], m[7], m[11]), fov, fov_axis, near: 1e-3 }
    }

    /// The row-major 3×4 world→camera matrix `[R | t]`.
    pub fn matrix(&self) -> [f32; 12] {
        let r = self.rotation;
        let t = self.translation;
        [
            r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x, r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y, r.x_axis.z,
            r.y_axis.z, r.z_axis.z, t.z,
        ]
    }

    /// The camera's position in world space, `−R⁻¹ t`.
    pub fn position(&self) -> Vec3 {
        -(self.rotation.inverse() * self.translation)
    }

    /// `(tx, ty)`: the half extents of the image plane at distance 1.
    pub fn tan_half(&self, width: usize, height: usize) -> (f32, f32) {
        let t = (self.fov * 0.5).tan();
        let aspect = width as f32 / height as f32;
        match self.fov_axis {
            FovAxis::X => (t, t / aspect),
            FovAxis::Y => (t * aspect, t),
        }
    }

    /// World points → pixel positions on `plane`, as the renderer projects.
    pub fn projector(&self, plane: ImagePlane) -> Projector {
        let (tx, ty) = self.tan_half(plane.full_width, plane.full_height);
        Projector {
            rotation: self.rotation,
            translation: self.translation,
            tx,
            ty,
            width: plane.full_width as f32,
            height: plane.full_height as f32,
            offset_x: plane.x as f32,
            offset_y: plane.y as f32,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), RenderError> {
        let finite =
            self.matrix().iter().all(|v| v.is_finite()) && self.fov.is_finite() && self.near.is_finite();
        if !finite || self.rotation.determinant().abs() < 1e-12 || !(self.fov > 0.0 && self.fov < 3.1) {
            return Err(RenderError::Camera(format!(
                "camera needs a finite invertible rotation and 0 < fov < π (fov = {})",
                self.fov
            )));
        }
        Ok(())
    }
}

/// A camera's projection onto an [`ImagePlane`] ([`Camera::projector`]): `c = R p + t`,
/// `x = W (c.x / (c.z tx) + 1) / 2 − x₀`, `y = H (1 − c.y / (c.z ty)) / 2 − y₀` with `W × H` the
/// full frame and `(x₀, y₀)` the window's corner in it.
#[derive(Debug, Clone, Copy)]
pub struct Projector {
    rotation: Mat3,
    translation: Vec3,
    tx: f32,
    ty: f32,
    width: f32,
    height: f32,
    offset_x: f32,
    offset_y: f32,
}

impl Projector {
    /// Screen position of world point `p` (pixels, row 0 at the top; pixel `(i, j)` spans
    /// `[i, i + 1) × [j, j + 1)`) and its camera-space depth.
    #[inline]
    pub fn project(&self, p: Vec3) -> Vec3 {
        let c = self.rotation * p + self.translation;
        // The offsets are integers, so a window's positions are the full frame's shifted
        // exactly, and it rasterizes to the same pixels.
        Vec3::new(
            self.width * (c.x / (c.z * self.tx) + 1.0) * 0.5 - self.offset_x,
            self.height * (1.0 - c.y / (c.z * self.ty)) * 0.5 - self.offset_y,
            c.z,
        )
    }
}

/// The pixel grid a camera draws onto: a window of `full_width × full_height` pixels' frame
/// whose top-left pixel is `(x, y)` of that frame (the whole frame when `x = y = 0` and the
/// window is the frame's size). The field of view and aspect refer to the full frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImagePlane {
    /// Full frame width, pixels.
    pub full_width: usize,
    /// Full frame height, pixels.
    pub full_height: usize,
    /// The window's left column in the full frame.
    pub x: i64,
    /// The window's top row in the full frame.
    pub y: i64,
}

impl ImagePlane {
    /// A whole `width × height` image.
    pub fn full(width: usize, height: usize) -> Self {
        Self { full_width: width, full_height: height, x: 0, y: 0 }
    }

    /// What `settings` draw, in output pixels (the crop's window, or the whole image).
    pub fn of(settings: &RenderSettings) -> Self {
        Self::sampled(settings, 1)
    }

    /// What `settings` draw at `s × s` samples per output pixel.
    pub(crate) fn sampled(settings: &RenderSettings, s: usize) -> Self {
        match settings.crop {
            None => Self::full(settings.width * s, settings.height * s),
            Some(c) => Self {
                full_width: c.full_width * s,
                full_height: c.full_height * s,
                x: c.x * s as i64,
                y: c.y * s as i64,
            },
        }
    }
}

/// A window of a larger virtual frame (Mitsuba's film crop): the renderer draws the
/// `width × height` output pixels whose top-left corner is pixel `(x, y)` of a
/// `full_width × full_height` frame, as a camera with its principal point moved and its focal
/// length scaled by `full_width / width` would. Only the window is rasterized and shaded, and
/// its pixels are the full frame's pixels there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Crop {
    /// Width of the virtual full frame, output pixels.
    pub full_width: usize,
    /// Height of the virtual full frame, output pixels.
    pub full_height: usize,
    /// The full frame's column at the window's left edge (may lie outside the frame).
    pub x: i64,
    /// The full frame's row at the window's top edge.
    pub y: i64,
}

impl Crop {
    /// The largest full-frame side and offset: pixel positions stay exact in `f32` at any
    /// supersampling.
    pub const MAX_SIDE: usize = 1 << 16;

    /// The `width × height` window that shows the box `[x0, x1] × [y0, y1]` (fractions of the
    /// frame, y down) of a frame of aspect `aspect` (width / height) as large as it fits,
    /// centred: the full frame is the largest whose box still fits the window.
    pub fn covering(bounds: [f32; 4], aspect: f32, width: usize, height: usize) -> Result<Self, RenderError> {
        let [x0, y0, x1, y1] = bounds;
        if !(bounds.iter().all(|v| v.is_finite()) && x1 > x0 && y1 > y0 && aspect.is_finite() && aspect > 0.0)
        {
            return Err(RenderError::Camera(format!(
                "crop box {bounds:?} of a frame of aspect {aspect} is empty"
            )));
        }
        // Full frame height H (width H · aspect): the box spans (x1 − x0) H aspect × (y1 − y0) H.
        let full_height = (width as f32 / ((x1 - x0) * aspect)).min(height as f32 / (y1 - y0)).floor();
        let full_height = (full_height as usize).clamp(1, Self::MAX_SIDE);
        let full_width = ((full_height as f32 * aspect).round() as usize).clamp(1, Self::MAX_SIDE);
        let centre = |lo: f32, hi: f32, full: usize, side: usize| {
            ((lo + hi) * 0.5 * full as f32 - side as f32 * 0.5).round() as i64
        };
        let crop = Self {
            full_width,
            full_height,
            x: centre(x0, x1, full_width, width),
            y: centre(y0, y1, full_height, height),
        };
        crop.validate()?;
        Ok(crop)
    }

    pub(crate) fn validate(&self) -> Result<(), RenderError> {
        let side = 1..=Self::MAX_SIDE;
        let offset = -(Self::MAX_SIDE as i64)..=Self::MAX_SIDE as i64;
        if !(side.contains(&self.full_width)
            && side.contains(&self.full_height)
            && offset.contains(&self.x)
            && offset.contains(&self.y))
        {
            return Err(RenderError::Camera(format!(
                "crop of a {}×{} frame at ({}, {}) is past the limits (sides 1 to {}, offsets within ±{})",
                self.full_width,
                self.full_height,
                self.x,
                self.y,
                Self::MAX_SIDE,
                Self::MAX_SIDE
            )));
        }
        Ok(())
    }
}

/// Where the mesh sits in the world: `world = position + scale · model`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelTransform {
    /// Translation, world units.
    pub position: Vec3,
    /// Uniform scale.
    pub scale: f32,
}

impl Default for ModelTransform {
    fn default() -> Self {
        Self { position: Vec3::ZERO, scale: 1.0 }
    }
}

/// One point light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointLight {
    /// World position.
    pub position: Vec3,
    /// RGB intensity.
    pub intensity: Vec3,
    /// Divide by the squared distance (physically based); PyTorch3D's Phong, which the paper
    /// used, does not.
    pub falloff: bool,
}

/// How a surface point is lit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shading {
    /// PyTorch3D's Phong: `albedo · (ambient + diffuse · I · relu(n·l)) + specular · I ·
    /// relu(v·r)^shininess` (specular only where `n·l > 0`), times `1/r²` when the light falls off.
    Phong,
    /// Physically based diffuse: `albedo / π · I · max(0, n·l) / r²`, no ambient (Mitsuba's
    /// `diffuse` BSDF under a `point` emitter).
    Diffuse,
}

/// A Phong material in PyTorch3D's terms: `albedo · (ambient + diffuse · I · relu(n·l)) +
/// specular · I · relu(v·r)^shininess`, where the albedo is the texture's (or `albedo`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Surface colour where there is no texture (PyTorch3D's white texels); the reflectance of
    /// [`Shading::Diffuse`].
    pub albedo: Vec3,
    /// Ambient factor (RGB).
    pub ambient: Vec3,
    /// Diffuse factor (RGB).
    pub diffuse: Vec3,
    /// Specular reflectance (RGB).
    pub specular: Vec3,
    /// Phong exponent.
    pub shininess: f32,
}

impl Default for Material {
    fn default() -> Self {
        // PyTorch3D's defaults.
        Self {
            albedo: Vec3::ONE,
            ambient: Vec3::splat(0.5),
            diffuse: Vec3::splat(0.3),
            specular: Vec3::splat(0.2),
            shininess: 64.0,
        }
    }
}

/// A linear RGB texture. `sample(u, v)` has `v = 0` at the top row, texel centres at
/// `(c + 0.5) / W`, bilinear filtering and repeat wrapping (Mitsuba's bitmap defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    /// Width in texels.
    pub width: usize,
    /// Height in texels.
    pub height: usize,
    /// Row-major texels, row 0 at the top.
    pub texels: Vec<Vec3>,
}

/// The four texels and weights a bilinear lookup blends.
pub(crate) struct Taps {
    pub index: [usize; 4],
    pub weight: [f32; 4],
    /// d(weights)/du and d(weights)/dv.
    pub dweight: [[f32; 4]; 2],
}

impl Texture {
    /// Checks the texel count and values.
    pub fn new(width: usize, height: usize, texels: Vec<Vec3>) -> Result<Self, RenderError> {
        if width == 0 || height == 0 || texels.len() != width * height {
            return Err(RenderError::Texture(format!("{} texels for {width}×{height}", texels.len())));
        }
        if texels.iter().any(|t| !t.is_finite()) {
            return Err(RenderError::Texture("non-finite texel".into()));
        }
        Ok(Self { width, height, texels })
    }

    pub(crate) fn taps(&self, u: f32, v: f32) -> Taps {
        let (w, h) = (self.width as f32, self.height as f32);
        let x = u * w - 0.5;
        let y = v * h - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let wrap = |i: f32, n: usize| (i as i64).rem_euclid(n as i64) as usize;
        let (x0i, x1i) = (wrap(x0, self.width), wrap(x0 + 1.0, self.width));
        let (y0i, y1i) = (wrap(y0, self.height), wrap(y0 + 1.0, self.height));
        Taps {
            index: [
                y0i * self.width + x0i,
                y0i * self.width + x1i,
                y1i * self.width + x0i,
                y1i * self.width + x1i,
            ],
            weight: [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy],
            dweight: [
                [-(1.0 - fy) * w, (1.0 - fy) * w, -fy * w, fy * w],
                [-(1.0 - fx) * h, -fx * h, (1.0 - fx) * h, fx * h],
            ],
        }
    }

    /// Bilinear lookup at `(u, v)`.
    pub fn sample(&self, u: f32, v: f32) -> Vec3 {
        let taps = self.taps(u, v);
        (0..4).map(|k| self.texels[taps.index[k]] * taps.weight[k]).sum()
    }
}

/// Texture coordinates of a mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UvLayout<'a> {
    /// One coordinate per vertex.
    PerVertex(&'a [[f32; 2]]),
    /// Per triangle corner: `coords[triangles[t][k]]` for corner `k` of triangle `t`.
    PerCorner { coords: &'a [[f32; 2]], triangles: &'a [[u32; 3]] },
}

/// Whether `v = 0` is the top or the bottom row of the texture in the mesh's coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum UvOrigin {
    /// `v = 0` at the top row (PLY as Mitsuba reads it).
    Top,
    /// `v = 0` at the bottom row (OBJ files); flipped on lookup.
    #[default]
    Bottom,
}

/// A triangle mesh to draw, borrowed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mesh<'a> {
    /// Model-space positions.
    pub positions: &'a [[f32; 3]],
    /// Counter-clockwise triangles (front faces).
    pub triangles: &'a [[u32; 3]],
    /// Optional texture coordinates (used when the scene has a texture).
    pub uvs: Option<UvLayout<'a>>,
    /// Convention of `uvs`.
    pub uv_origin: UvOrigin,
}

impl<'a> Mesh<'a> {
    /// A mesh without texture coordinates.
    pub fn new(positions: &'a [[f32; 3]], triangles: &'a [[u32; 3]]) -> Self {
        Self { positions, triangles, uvs: None, uv_origin: UvOrigin::Bottom }
    }
}

/// Everything but the mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The camera.
    pub camera: Camera,
    /// Model placement.
    pub model: ModelTransform,
    /// The light.
    pub light: PointLight,
    /// Surface reflectance.
    pub material: Material,
    /// Lighting model.
    pub shading: Shading,
    /// Optional albedo texture (needs mesh UVs).
    pub texture: Option<Texture>,
    /// Colour where nothing is drawn.
    pub background: Vec3,
}

/// One render's size and switches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderSettings {
    /// Output width.
    pub width: usize,
    /// Output height.
    pub height: usize,
    /// Cast shadow rays to the light.
    pub shadows: bool,
    /// How shadow rays find occluders (both answer the same).
    pub shadow_rays: ShadowRays,
    /// Render at `supersample²` samples per pixel and box-filter down.
    pub supersample: usize,
    /// Skip triangles facing away from the camera.
    pub cull_backfaces: bool,
    /// Shadow-ray origin offset along the normal, in world units.
    pub shadow_bias: f32,
    /// Draw a window of a larger frame instead of the whole frame (`None`: the whole frame).
    pub crop: Option<Crop>,
}

impl RenderSettings {
    /// `width × height`, shadows on, no supersampling, back faces culled.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            shadows: true,
            shadow_rays: ShadowRays::LightGrid,
            supersample: 1,
            cull_backfaces: true,
            shadow_bias: 1e-4,
            crop: None,
        }
    }
}

/// How shadow rays find their occluders. Both run the same ray–triangle test on candidates
/// that include every triangle that can block, so they answer the same.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ShadowRays {
    /// Bin triangles by their projection from the light (a segment to the light is one point
    /// there) and test one cell's triangles nearer the light than the ray's origin. Rebuilt
    /// every frame; falls back to the BVH when the light sits inside the mesh's bounds.
    #[default]
    LightGrid,
    /// Traverse an obvhs BVH2 (`ray_traverse_miss`), refitted when only vertices move.
    Bvh,
}

/// The paper's rendering parameters `p ∈ R^19`: camera 3×4 (12), model position (3), scale (1),
/// light position (3). Source and target renders share camera and light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderParams {
    /// Row-major world→camera `[R | t]`.
    pub camera: [f32; 12],
    /// Model position.
    pub model_position: [f32; 3],
    /// Model scale.
    pub model_scale: f32,
    /// Light position.
    pub light_position: [f32; 3],
}

/// How far [`RenderParams::jittered`] may move each part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jitter {
    /// Camera rotation about the look-at target, radians (yaw and pitch).
    pub camera_angle: f32,
    /// Model position offset, world units per axis.
    pub model_offset: f32,
    /// Relative scale change (`scale · (1 ± s)`).
    pub model_scale: f32,
    /// Light position offset, world units per axis.
    pub light_offset: f32,
}

impl Default for Jitter {
    fn default() -> Self {
        Self { camera_angle: 0.08, model_offset: 0.3, model_scale: 0.05, light_offset: 5.0 }
    }
}

impl RenderParams {
    /// The parameters of a scene.
    pub fn from_scene(scene: &Scene) -> Self {
        Self {
            camera: scene.camera.matrix(),
            model_position: scene.model.position.into(),
            model_scale: scene.model.scale,
            light_position: scene.light.position.into(),
        }
    }

    /// Writes these parameters into `scene` (fov, light intensity and material are kept).
    pub fn apply(&self, scene: &mut Scene) {
        let camera = Camera::from_matrix(self.camera, scene.camera.fov, scene.camera.fov_axis);
        scene.camera = Camera { near: scene.camera.near, ..camera };
        scene.model = ModelTransform { position: self.model_position.into(), scale: self.model_scale };
        scene.light.position = self.light_position.into();
    }

    /// The 19 values in the paper's order.
    pub fn to_array(&self) -> [f32; 19] {
        let mut out = [0.0; 19];
        out[..12].copy_from_slice(&self.camera);
        out[12..15].copy_from_slice(&self.model_position);
        out[15] = self.model_scale;
        out[16..].copy_from_slice(&self.light_position);
        out
    }

    /// From the 19 values in the paper's order.
    pub fn from_array(p: [f32; 19]) -> Self {
        let mut camera = [0.0; 12];
        camera.copy_from_slice(&p[..12]);
        Self {
            camera,
            model_position: [p[12], p[13], p[14]],
            model_scale: p[15],
            light_position: [p[16], p[17], p[18]],
        }
    }

    /// A seeded random variation for frame `index` of a dataset: the camera orbits its
    /// look-at point at `target` (yaw, pitch), the model moves and scales, the light moves.
    /// The same `(seed, index)` gives the same parameters, so source and target datasets
    /// rendered with one seed share camera and light per frame.
    pub fn jittered(&self, target: Vec3, jitter: &Jitter, seed: u64, index: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut sym = |amount: f32| (rng.random::<f32>() * 2.0 - 1.0) * amount;
        let (yaw, pitch) = (sym(jitter.camera_angle), sym(jitter.camera_angle));
        let dm = Vec3::new(sym(jitter.model_offset), sym(jitter.model_offset), sym(jitter.model_offset));
        let ds = sym(jitter.model_scale);
        let dl = Vec3::new(sym(jitter.light_offset), sym(jitter.light_offset), sym(jitter.light_offset));
        let camera = Camera::from_matrix(self.camera, 1.0, FovAxis::Y);
        let origin = camera.position();
        let up = camera.rotation.row(1);
        let orbit =
            glam::Quat::from_axis_angle(up, yaw) * glam::Quat::from_axis_angle(camera.rotation.row(0), pitch);
        let new_origin = target + orbit * (origin - target);
        let moved = Camera::look_at(new_origin, target, orbit * up, 1.0, FovAxis::Y);
        Self {
            camera: moved.matrix(),
            model_position: (Vec3::from(self.model_position) + dm).into(),
            model_scale: self.model_scale * (1.0 + ds),
            light_position: (Vec3::from(self.light_position) + dl).into(),
        }
    }
}
