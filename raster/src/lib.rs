//! A tile-based differentiable CPU rasterizer: the renderer `I = R(V, M, p)` of the paper and its
//! backward pass `dL/dI → dL/dV`, with no knowledge of blendshapes.
//!
//! The main types:
//! - [`Scene`]: [`Camera`] (look-at or a 3×4 world→camera matrix, horizontal or vertical fov),
//!   [`ModelTransform`], [`PointLight`], [`Material`], optional [`Texture`], background; with
//!   [`RenderParams`], the paper's 19-value parameter vector, and its seeded jitter.
//! - [`Mesh`]: borrowed positions, counter-clockwise triangles and optional per-vertex or
//!   per-corner UVs.
//! - [`Renderer`]: reusable buffers and BVH. [`Renderer::render`] projects, culls back faces,
//!   bins triangles into 16×16 tiles, rasterizes tiles in parallel (edge functions, top-left
//!   rule, depth test; on one thread, triangles in index order without tiles, the same buffer)
//!   into a visibility buffer, shades (interpolated normals, Phong or
//!   physically based diffuse, texture) and casts shadow rays, by default through a
//!   light-space grid (a segment to a point light is one point in the light's view), or through
//!   an obvhs BVH ([`ShadowRays`]); both answer the same.
//!   [`Renderer::render_differentiable`] also returns a [`Tape`] (the scene, the visibility
//!   buffer and shadow mask, world positions and normals) whose [`Tape::backward`] gives
//!   [`Gradients`] with visibility and shadows held fixed (PyTorch3D's hard rasterizer with
//!   blur 0), bit-identical for any thread count, and refuses any mesh but the one rendered.
//! - [`Renderer::render_motion`]: a [`MotionFrame`], where each visible surface point of a posed
//!   mesh moved on screen from its place on the same mesh at rest (image units, depth beside).
//! - [`Frame`]: linear RGB + coverage, written as PNG ([`write_png`]) or EXR ([`write_exr`]; [`write_image`] picks by extension).
//!
//! ```
//! use glam::Vec3;
//! use raster::{Camera, FovAxis, Mesh, RenderSettings, Renderer, Scene};
//!
//! let positions = [[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]];
//! let triangles = [[0, 1, 2]];
//! let mesh = Mesh::new(&positions, &triangles);
//! let scene = Scene::new(Camera::look_at(Vec3::new(0.0, 0.0, 5.0), Vec3::ZERO, Vec3::Y, 0.6, FovAxis::Y));
//! let mut renderer = Renderer::new();
//! let settings = RenderSettings::new(32, 32);
//! let (frame, tape) = renderer.render_differentiable(&mesh, &scene, &settings).unwrap();
//! assert!(frame.alpha[16 * 32 + 16] == 1.0 && frame.alpha[0] == 0.0);
//! // dL/dV for L = Σ I (every pixel's gradient is (1, 1, 1)).
//! let grad = tape.backward(&mesh, &vec![Vec3::ONE; 32 * 32]).unwrap();
//! assert_eq!(grad.positions.len(), 3);
//! // Another mesh than the one rendered is refused.
//! let moved = [[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 0.9, 0.0]];
//! assert!(tape.backward(&Mesh::new(&moved, &triangles), &vec![Vec3::ONE; 32 * 32]).is_err());
//! renderer.recycle(tape);
//! ```
//!
//! Conventions: camera space looks down +z with +y up and image row 0 at the top (Mitsuba's);
//! vertex normals are area-weighted (`vertex_normals`) and differentiated in the backward pass.

mod image_io;
mod motion;
mod render;
mod scene;
mod shadow;
pub mod visibility;

pub use image_io::{
    gif_stride, write_exr, write_image, write_png, ColorEncoding, GifWriter, Mp4Writer, MAX_GIF_FPS,
};
pub use motion::MotionFrame;
pub use render::{
    naive_visibility, ray_visibility, vertex_normals, vertex_normals_backward, Frame, Gradients, Renderer,
    Tape,
};
pub use scene::{
    Camera, Crop, FovAxis, ImagePlane, Jitter, Material, Mesh, ModelTransform, PointLight, Projector,
    RenderParams, RenderSettings, Scene, Shading, ShadowRays, Texture, UvLayout, UvOrigin,
};

/// The largest image side a render takes, in output pixels.
pub const MAX_IMAGE_SIDE: usize = 8192;
/// The largest supersampling factor (samples per pixel are its square).
pub const MAX_SUPERSAMPLE: usize = 16;
/// The most samples (pixels × supersample²) one render allocates buffers for.
pub const MAX_SAMPLES: usize = 1 << 26;

/// Errors from bad render inputs. Degenerate triangles, meshes behind the camera and empty
/// meshes are not errors: they draw nothing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    #[error("image size {width}×{height} (supersample {supersample}) has no pixel")]
    EmptyImage { width: usize, height: usize, supersample: usize },
    #[error(
        "image size {width}×{height} at supersample {supersample} is past the limits (sides up to \
         {MAX_IMAGE_SIDE}, supersampling up to {MAX_SUPERSAMPLE}, up to {MAX_SAMPLES} samples)"
    )]
    ImageTooLarge { width: usize, height: usize, supersample: usize },
    #[error("vertex {0} is not finite")]
    NonFiniteVertex(usize),
    #[error("triangle {triangle} refers to vertex {index}, but the mesh has {count} vertices")]
    TriangleIndex { triangle: usize, index: u32, count: usize },
    #[error("camera: {0}")]
    Camera(String),
    #[error("scene: {0}")]
    Scene(String),
    #[error("texture: {0}")]
    Texture(String),
    #[error("texture coordinates: {0}")]
    Uv(String),
    #[error("backward of another mesh than the tape's render: {0}")]
    TapeMismatch(String),
    #[error("image gradient has {found} pixels, the image {expected}")]
    GradientSize { expected: usize, found: usize },
    #[error("{path}: {message}")]
    Write { path: std::path::PathBuf, message: String },
}

impl Scene {
    /// A scene that frames the axis-aligned box `[lo, hi]` seen from +z (the front of a face
    /// rig), with a vertical field of view of `fov` and the light up, left and in front.
    pub fn framing(lo: glam::Vec3, hi: glam::Vec3, fov: f32) -> Self {
        let centre = (lo + hi) * 0.5;
        let size = (hi - lo).max_element().max(f32::MIN_POSITIVE);
        let distance = 0.62 * size / (fov * 0.5).tan() + (hi.z - lo.z) * 0.5;
        let eye = centre + glam::Vec3::new(0.0, 0.0, distance);
        let mut scene = Self::new(Camera::look_at(eye, centre, glam::Vec3::Y, fov, FovAxis::Y));
        scene.light.position = centre + glam::Vec3::new(-0.6, 0.8, 1.0) * distance;
        scene
    }

    /// A scene with `camera`, the model at the origin, a white light above and behind the
    /// camera, PyTorch3D's default Phong material, no texture and a black background.
    pub fn new(camera: Camera) -> Self {
        let eye = camera.position();
        Self {
            camera,
            model: ModelTransform::default(),
            light: PointLight {
                position: eye + glam::Vec3::new(0.3, 0.6, 0.2) * eye.length().max(1.0),
                intensity: glam::Vec3::ONE,
                falloff: false,
            },
            material: Material::default(),
            shading: Shading::Phong,
            texture: None,
            background: glam::Vec3::ZERO,
        }
    }
}
