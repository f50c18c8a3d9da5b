//! The renderer: vertex normals, the forward pass (visibility → shading → shadows →
//! downsampling) and the backward pass `dL/dI → dL/dV` with visibility held fixed.

use crate::scene::{ImagePlane, Mesh, RenderSettings, Scene, Shading, UvLayout, UvOrigin};
use crate::visibility::{self, Fragment, Projected, TriangleBvh, NO_TRIANGLE, TILE};
use crate::RenderError;
use glam::{Vec2, Vec3, Vec3A};
use rayon::prelude::*;

/// A rendered image: linear RGB and coverage, row-major, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Linear RGB.
    pub color: Vec<Vec3>,
    /// Fraction of the pixel covered by the mesh.
    pub alpha: Vec<f32>,
}

impl Frame {
    /// Interleaved RGB floats (for metrics and networks).
    pub fn rgb(&self) -> Vec<f32> {
        self.color.iter().flat_map(|c| c.to_array()).collect()
    }

    /// Interleaved linear RGB bytes, each value clamped to [0, 1] and rounded: the images the
    /// networks are trained on and read.
    pub fn rgb8(&self) -> Vec<u8> {
        self.color.iter().flat_map(|c| c.to_array()).map(unit_to_u8).collect()
    }
}

/// A value in [0, 1] (clamped) as a byte, rounded to nearest.
pub fn unit_to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Gradients of a scalar loss with respect to the inputs of [`Renderer::render`].
#[derive(Debug, Clone, PartialEq)]
pub struct Gradients {
    /// `dL/dV` for each model-space vertex.
    pub positions: Vec<[f32; 3]>,
    /// `dL/d(light position)`.
    pub light_position: Vec3,
    /// `dL/d(model position)`.
    pub model_position: Vec3,
    /// `dL/d(model scale)`.
    pub model_scale: f32,
    /// `dL/d(texel)` when the scene has a texture.
    pub texture: Option<Vec<Vec3>>,
}

/// Area-weighted unit vertex normals of counter-clockwise triangles (zero where a vertex
/// touches only degenerate triangles). Also returns the unnormalised sums.
pub fn vertex_normals(world: &[Vec3A], triangles: &[[u32; 3]]) -> (Vec<Vec3A>, Vec<Vec3A>) {
    let mut sums = vec![Vec3A::ZERO; world.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| world[i as usize]);
        let n = (b - a).cross(c - a);
        for &i in t {
            sums[i as usize] += n;
        }
    }
    let unit = sums.iter().map(|s| s.normalize_or_zero()).collect();
    (unit, sums)
}

/// Backward of [`vertex_normals`]: adds `dL/dV` to `grad_world` given `dL/d(unit normal)`.
pub fn vertex_normals_backward(
    world: &[Vec3A],
    triangles: &[[u32; 3]],
    sums: &[Vec3A],
    grad_unit: &[Vec3A],
    grad_world: &mut [Vec3A],
) {
    // d(s/|s|) = (I − n nᵀ) / |s|.
    let grad_sum: Vec<Vec3A> = sums
        .iter()
        .zip(grad_unit)
        .map(|(s, g)| {
            let len = s.length();
            if len == 0.0 {
                return Vec3A::ZERO;
            }
            let n = *s / len;
            (*g - n * n.dot(*g)) / len
        })
        .collect();
    for t in triangles {
        let [a, b, c] = t.map(|i| world[i as usize]);
        let g = grad_sum[t[0] as usize] + grad_sum[t[1] as usize] + grad_sum[t[2] as usize];
        let (e1, e2) = (b - a, c - a);
        // n = e1 × e2: dL/de1 = e2 × g, dL/de2 = g × e1.
        let (g1, g2) = (e2.cross(g), g.cross(e1));
        grad_world[t[1] as usize] += g1;
        grad_world[t[2] as usize] += g2;
        grad_world[t[0] as usize] -= g1 + g2;
    }
}

/// Reusable state: buffers and the BVH. One per thread keeps renders allocation-free; the
/// backward pass needs nothing from it but the [`Tape`] its forward returned.
#[derive(Default)]
pub struct Renderer {
    bvh: TriangleBvh,
    shadow_grid: crate::shadow::ShadowGrid,
    pub(crate) frags: Vec<Fragment>,
    lit: Vec<bool>,
}

/// What one [`Renderer::render_differentiable`] recorded for its backward pass: the scene and
/// settings it rendered, the visibility buffer and shadow mask (held fixed by the backward
/// pass), the world positions and normals. [`Tape::backward`] refuses a mesh other than the one
/// recorded, so gradients of different renders cannot mix. Hand it back with
/// [`Renderer::recycle`] to reuse its buffers.
pub struct Tape {
    state: ForwardState,
    frags: Vec<Fragment>,
    lit: Vec<bool>,
    scene: Scene,
    settings: RenderSettings,
    triangles_hash: u64,
}

/// The forward pass's geometry, kept for the backward pass.
struct ForwardState {
    world: Vec<Vec3A>,
    normals: Vec<Vec3A>,
    normal_sums: Vec<Vec3A>,
    rays: visibility::RayGenerator,
    width: usize,
    height: usize,
    vertex_count: usize,
    triangle_count: usize,
}

/// Per-pixel shading inputs shared by the forward and backward passes.
struct PixelGeometry {
    v: [Vec3A; 3],
    n: [Vec3A; 3],
    uv: [Vec2; 3],
    origin: Vec3A,
    direction: Vec3A,
}

/// The surface point a pixel sees: barycentrics, position, interpolated normal and uv.
struct PixelForward {
    u: f32,
    v: f32,
    det: f32,
    point: Vec3A,
    normal_sum: Vec3A,
    uv: Vec2,
}

pub(crate) fn check_inputs(mesh: &Mesh, scene: &Scene, settings: &RenderSettings) -> Result<(), RenderError> {
    if settings.width == 0 || settings.height == 0 || settings.supersample == 0 {
        return Err(RenderError::EmptyImage {
            width: settings.width,
            height: settings.height,
            supersample: settings.supersample,
        });
    }
    let samples = (settings.width.saturating_mul(settings.height))
        .saturating_mul(settings.supersample.saturating_mul(settings.supersample));
    if settings.width > crate::MAX_IMAGE_SIDE
        || settings.height > crate::MAX_IMAGE_SIDE
        || settings.supersample > crate::MAX_SUPERSAMPLE
        || samples > crate::MAX_SAMPLES
    {
        return Err(RenderError::ImageTooLarge {
            width: settings.width,
            height: settings.height,
            supersample: settings.supersample,
        });
    }
    scene.camera.validate()?;
    if let Some(crop) = &settings.crop {
        crop.validate()?;
    }
    if let Some(v) = mesh.positions.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(RenderError::NonFiniteVertex(v));
    }
    let n = mesh.positions.len();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        if let Some(&index) = tri.iter().find(|&&i| i as usize >= n) {
            return Err(RenderError::TriangleIndex { triangle: t, index, count: n });
        }
    }
    let m = &scene.model;
    let l = &scene.light;
    if !(m.position.is_finite() && m.scale.is_finite() && l.position.is_finite() && l.intensity.is_finite()) {
        return Err(RenderError::Scene("non-finite model transform or light".into()));
    }
    if scene.texture.is_some() && mesh.uvs.is_none() {
        return Err(RenderError::Uv(
            "the scene has a texture but the mesh has no texture coordinates".into(),
        ));
    }
    match mesh.uvs {
        Some(UvLayout::PerVertex(uv)) if uv.len() != n => {
            return Err(RenderError::Uv(format!("{} per-vertex uvs for {n} vertices", uv.len())))
        }
        Some(UvLayout::PerCorner { coords, triangles }) => {
            if triangles.len() != mesh.triangles.len() {
                return Err(RenderError::Uv(format!(
                    "{} uv triangles for {} triangles",
                    triangles.len(),
                    mesh.triangles.len()
                )));
            }
            if triangles.iter().flatten().any(|&i| i as usize >= coords.len()) {
                return Err(RenderError::Uv("uv index out of range".into()));
            }
        }
        _ => {}
    }
    Ok(())
}

fn corner_uvs(mesh: &Mesh, t: usize) -> [Vec2; 3] {
    let flip = |uv: [f32; 2]| match mesh.uv_origin {
        UvOrigin::Top => Vec2::from(uv),
        UvOrigin::Bottom => Vec2::new(uv[0], 1.0 - uv[1]),
    };
    match mesh.uvs {
        Some(UvLayout::PerVertex(uv)) => mesh.triangles[t].map(|i| flip(uv[i as usize])),
        Some(UvLayout::PerCorner { coords, triangles }) => triangles[t].map(|i| flip(coords[i as usize])),
        None => [Vec2::ZERO; 3],
    }
}

/// The surface point of a pixel: barycentrics from the exact ray–triangle intersection (the
/// perspective-correct ones), then position, normal and uv interpolated with them.
fn surface(g: &PixelGeometry) -> PixelForward {
    let [v0, v1, v2] = g.v;
    let (e1, e2, tv) = (v1 - v0, v2 - v0, g.origin - v0);
    let pvec = g.direction.cross(e2);
    let det = e1.dot(pvec);
    let u = tv.dot(pvec) / det;
    let v = g.direction.dot(tv.cross(e1)) / det;
    let b0 = 1.0 - u - v;
    let point = v0 * b0 + v1 * u + v2 * v;
    let normal_sum = g.n[0] * b0 + g.n[1] * u + g.n[2] * v;
    let uv = g.uv[0] * b0 + g.uv[1] * u + g.uv[2] * v;
    PixelForward { u, v, det, point, normal_sum, uv }
}

/// The colour of a surface point under a given shadow decision.
fn shade(g: &PixelGeometry, f: &PixelForward, scene: &Scene, lit: bool) -> Vec3 {
    let (point, uv) = (f.point, f.uv);
    let n = f.normal_sum.normalize_or_zero();
    let albedo = match &scene.texture {
        Some(t) => t.sample(uv.x, uv.y),
        None => scene.material.albedo,
    };
    let to_light = Vec3A::from(scene.light.position) - point;
    let r = to_light.length();
    let l = to_light / r;
    let ndl = n.dot(l);
    let lit = lit as i32 as f32;
    let intensity = scene.light.intensity;
    match scene.shading {
        Shading::Phong => {
            let att = if scene.light.falloff { 1.0 / (r * r) } else { 1.0 };
            let m = &scene.material;
            let to_eye = (g.origin - point).normalize();
            let reflect = n * (2.0 * ndl) - l;
            let spec = if ndl > 0.0 { reflect.dot(to_eye).max(0.0).powf(m.shininess) } else { 0.0 };
            albedo * (m.ambient + m.diffuse * intensity * (ndl.max(0.0) * att * lit))
                + m.specular * intensity * (spec * att * lit)
        }
        // One-sided, as Mitsuba's `diffuse`: seen from behind its shading normal it is black.
        Shading::Diffuse if n.dot(g.origin - point) <= 0.0 => Vec3::ZERO,
        Shading::Diffuse => albedo * intensity * (ndl.max(0.0) / (r * r) * lit / std::f32::consts::PI),
    }
}

/// One tile's gradients: the triangles drawn there (increasing), per triangle (corner positions,
/// then corner normals), the light's, and `(texel, gradient)` pairs in pixel order.
type TileGradients = (Vec<u32>, Vec<[Vec3A; 6]>, Vec3A, Vec<(usize, Vec3)>);

/// Gradient contributions of one pixel.
struct PixelBackward {
    grad_v: [Vec3A; 3],
    grad_n: [Vec3A; 3],
    grad_light: Vec3A,
    /// `(texel, dL/dtexel)` for the four bilinear taps.
    grad_texels: Option<[(usize, Vec3); 4]>,
}

fn shade_backward(g: &PixelGeometry, scene: &Scene, lit: bool, grad: Vec3) -> PixelBackward {
    let f = surface(g);
    let [v0, v1, v2] = g.v;
    let (u, v, det) = (f.u, f.v, f.det);
    let b0 = 1.0 - u - v;
    let len = f.normal_sum.length();
    let n = if len > 0.0 { f.normal_sum / len } else { Vec3A::ZERO };
    let (albedo, taps) = match &scene.texture {
        Some(t) => (t.sample(f.uv.x, f.uv.y), Some(t.taps(f.uv.x, f.uv.y))),
        None => (scene.material.albedo, None),
    };
    let to_light = Vec3A::from(scene.light.position) - f.point;
    let r = to_light.length();
    let l = to_light / r;
    let ndl = n.dot(l);
    let litf = lit as i32 as f32;
    let intensity = scene.light.intensity;
    let g_albedo;
    let (mut g_ndl, mut g_att, mut g_to_eye, mut g_n) = (0.0f32, 0.0f32, Vec3A::ZERO, Vec3A::ZERO);
    let mut g_l = Vec3A::ZERO;
    let mut att_is_inverse_square = true;
    let mut to_eye_info = None;
    match scene.shading {
        Shading::Phong => {
            let m = &scene.material;
            att_is_inverse_square = scene.light.falloff;
            let att = if scene.light.falloff { 1.0 / (r * r) } else { 1.0 };
            let to_eye_raw = g.origin - f.point;
            let eye_len = to_eye_raw.length();
            let to_eye = to_eye_raw / eye_len;
            let reflect = n * (2.0 * ndl) - l;
            let rdv = reflect.dot(to_eye);
            let front = ndl > 0.0;
            let spec = if front { rdv.max(0.0).powf(m.shininess) } else { 0.0 };
            let kd = m.diffuse * intensity;
            g_albedo = grad * (m.ambient + kd * (ndl.max(0.0) * att * litf));
            if ndl > 0.0 {
                g_ndl += (grad * albedo).dot(kd) * att * litf;
            }
            g_att += (grad * albedo).dot(kd) * ndl.max(0.0) * litf
                + grad.dot(m.specular * intensity) * spec * litf;
            if front && rdv > 0.0 {
                let g_spec = grad.dot(m.specular * intensity) * att * litf;
                let g_rdv = g_spec * m.shininess * rdv.powf(m.shininess - 1.0);
                let g_reflect = to_eye * g_rdv;
                g_to_eye += reflect * g_rdv;
                g_ndl += 2.0 * g_reflect.dot(n);
                g_n += g_reflect * (2.0 * ndl);
                g_l -= g_reflect;
            }
            to_eye_info = Some((to_eye, eye_len));
        }
        Shading::Diffuse => {
            let k = litf / std::f32::consts::PI;
            let att = 1.0 / (r * r);
            g_albedo = grad * intensity * (ndl.max(0.0) * att * k);
            if ndl > 0.0 {
                g_ndl += (grad * albedo).dot(intensity) * att * k;
            }
            g_att += (grad * albedo).dot(intensity) * ndl.max(0.0) * k;
        }
    }
    g_n += l * g_ndl;
    g_l += n * g_ndl;
    // att = 1 / r² → d att / dr = −2 / r³.
    let g_r = if att_is_inverse_square { -2.0 * g_att / (r * r * r) } else { 0.0 };
    let g_to_light = (g_l - l * l.dot(g_l)) / r + l * g_r;
    let grad_light = g_to_light;
    let mut g_point = -g_to_light;
    if let Some((to_eye, eye_len)) = to_eye_info {
        g_point -= (g_to_eye - to_eye * to_eye.dot(g_to_eye)) / eye_len;
    }
    let g_normal_sum = if len > 0.0 { (g_n - n * n.dot(g_n)) / len } else { Vec3A::ZERO };
    let mut g_uv = Vec2::ZERO;
    let grad_texels = match (&scene.texture, taps) {
        (Some(t), Some(taps)) => {
            let mut out = [(0usize, Vec3::ZERO); 4];
            for (k, slot) in out.iter_mut().enumerate() {
                *slot = (taps.index[k], g_albedo * taps.weight[k]);
                let texel = t.texels[taps.index[k]];
                g_uv.x += taps.dweight[0][k] * texel.dot(g_albedo);
                g_uv.y += taps.dweight[1][k] * texel.dot(g_albedo);
            }
            Some(out)
        }
        _ => None,
    };
    // P, N and uv are b0 X0 + u X1 + v X2.
    let g_u = g_point.dot(v1 - v0) + g_normal_sum.dot(g.n[1] - g.n[0]) + g_uv.dot(g.uv[1] - g.uv[0]);
    let g_v = g_point.dot(v2 - v0) + g_normal_sum.dot(g.n[2] - g.n[0]) + g_uv.dot(g.uv[2] - g.uv[0]);
    let mut grad_v = [g_point * b0, g_point * u, g_point * v];
    let grad_n = [g_normal_sum * b0, g_normal_sum * u, g_normal_sum * v];
    // u = [tv, d, e2] / det, v = [d, tv, e1] / det, det = [e1, d, e2] (triple products).
    let (e1, e2, tv, d) = (v1 - v0, v2 - v0, g.origin - v0, g.direction);
    let (g_unum, g_vnum, g_det) = (g_u / det, g_v / det, -(g_u * u + g_v * v) / det);
    let d_x_e2 = d.cross(e2);
    let g_e1 = d_x_e2 * g_det + d.cross(tv) * g_vnum;
    let g_e2 = e1.cross(d) * g_det + tv.cross(d) * g_unum;
    let g_tv = d_x_e2 * g_unum + e1.cross(d) * g_vnum;
    grad_v[1] += g_e1;
    grad_v[2] += g_e2;
    grad_v[0] -= g_e1 + g_e2 + g_tv;
    PixelBackward { grad_v, grad_n, grad_light, grad_texels }
}

impl Renderer {
    /// A renderer with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Renders `mesh` in `scene`. Triangles crossing the near plane are not drawn; an empty mesh
    /// gives the background.
    pub fn render(
        &mut self,
        mesh: &Mesh,
        scene: &Scene,
        settings: &RenderSettings,
    ) -> Result<Frame, RenderError> {
        Ok(self.forward(mesh, scene, settings)?.0)
    }

    /// [`Renderer::render`], and the [`Tape`] its backward pass takes. The renderer's buffers
    /// move into the tape; [`Renderer::recycle`] returns them.
    pub fn render_differentiable(
        &mut self,
        mesh: &Mesh,
        scene: &Scene,
        settings: &RenderSettings,
    ) -> Result<(Frame, Tape), RenderError> {
        let (frame, state) = self.forward(mesh, scene, settings)?;
        let tape = Tape {
            state,
            frags: std::mem::take(&mut self.frags),
            lit: std::mem::take(&mut self.lit),
            scene: scene.clone(),
            settings: *settings,
            triangles_hash: triangles_hash(mesh.triangles),
        };
        Ok((frame, tape))
    }

    /// Takes back a tape's buffers for the next render.
    pub fn recycle(&mut self, tape: Tape) {
        if tape.frags.capacity() > self.frags.capacity() {
            self.frags = tape.frags;
            self.lit = tape.lit;
        }
    }

    fn forward(
        &mut self,
        mesh: &Mesh,
        scene: &Scene,
        settings: &RenderSettings,
    ) -> Result<(Frame, ForwardState), RenderError> {
        check_inputs(mesh, scene, settings)?;
        let s = settings.supersample;
        let (w, h) = (settings.width * s, settings.height * s);
        let world = world_positions(mesh, scene);
        let (normals, normal_sums) = vertex_normals(&world, mesh.triangles);
        let plane = ImagePlane::sampled(settings, s);
        let mut frags = std::mem::take(&mut self.frags);
        rasterize(&world, mesh.triangles, scene, settings, &mut frags);
        let light = Vec3A::from(scene.light.position);
        // Shadow rays through the light-space grid unless asked for the BVH or the grid declines.
        let use_grid = settings.shadows
            && settings.shadow_rays == crate::ShadowRays::LightGrid
            && self.shadow_grid.build(&world, mesh.triangles, light);
        if settings.shadows && !use_grid {
            self.bvh.update(&world, mesh.triangles);
        }
        let state = ForwardState {
            world,
            normals,
            normal_sums,
            rays: visibility::RayGenerator::new(&scene.camera, plane),
            width: w,
            height: h,
            vertex_count: mesh.positions.len(),
            triangle_count: mesh.triangles.len(),
        };
        let mut lit = std::mem::take(&mut self.lit);
        lit.clear();
        lit.resize(w * h, false);
        let mut color = vec![scene.background; w * h];
        let this = &*self;
        color.par_chunks_mut(w).zip(lit.par_chunks_mut(w)).enumerate().for_each(|(y, (row, lit_row))| {
            for x in 0..w {
                let frag = &frags[y * w + x];
                if frag.triangle == NO_TRIANGLE {
                    continue;
                }
                let g = geometry(&state, mesh, frag, x, y);
                let f = surface(&g);
                // Direct light reaches the point if its shading normal faces the light and, with
                // shadows on, nothing is in the way: neither the point's own triangle (the light
                // behind its plane, on the terminator of smooth normals) nor anything else. The
                // mask marks every shading edge: shadows, the terminator, and where PyTorch3D's
                // Phong switches its specular term off.
                let n = f.normal_sum.normalize_or_zero();
                let geometric = (g.v[1] - g.v[0]).cross(g.v[2] - g.v[0]).normalize_or_zero();
                let (to_light, to_eye) = (light - f.point, state.rays.origin - f.point);
                let light_side = geometric.dot(to_light);
                let one_sided = scene.shading == Shading::Diffuse;
                let visible = n.dot(to_light) > 0.0
                    && (!one_sided || n.dot(to_eye) > 0.0)
                    && (!settings.shadows
                        || light_side * geometric.dot(to_eye) > 0.0 && {
                            // Start on the light's side of the triangle's plane (as Mitsuba does).
                            let origin = f.point + geometric * (settings.shadow_bias * light_side.signum());
                            if use_grid {
                                this.shadow_grid.unoccluded(
                                    &state.world,
                                    mesh.triangles,
                                    origin,
                                    light - origin,
                                    1.0,
                                )
                            } else {
                                this.bvh.unoccluded(origin, light - origin, 1.0)
                            }
                        });
                lit_row[x] = visible;
                row[x] = shade(&g, &f, scene, visible);
            }
        });
        let coverage: Vec<f32> = frags.iter().map(|f| (f.triangle != NO_TRIANGLE) as i32 as f32).collect();
        let frame = downsample(&color, &coverage, settings.width, settings.height, s);
        self.frags = frags;
        self.lit = lit;
        Ok((frame, state))
    }

    /// Which covered pixels of the last [`Renderer::render`] receive direct light: they face
    /// the light and, with shadows on, see it (at the supersampled resolution).
    pub fn shadow_mask(&self) -> &[bool] {
        &self.lit
    }

    /// The visibility buffer of the last [`Renderer::render`] (at the supersampled resolution).
    pub fn visibility(&self) -> &[Fragment] {
        &self.frags
    }
}

fn geometry(state: &ForwardState, mesh: &Mesh, frag: &Fragment, x: usize, y: usize) -> PixelGeometry {
    let t = frag.triangle as usize;
    let corners = mesh.triangles[t];
    let (origin, direction) = state.rays.ray(x as f32 + 0.5, y as f32 + 0.5);
    PixelGeometry {
        v: corners.map(|i| state.world[i as usize]),
        n: corners.map(|i| state.normals[i as usize]),
        uv: corner_uvs(mesh, t),
        origin,
        direction,
    }
}

/// FNV-1a over the triangle indices: a tape's check that backward sees the forward's mesh.
fn triangles_hash(triangles: &[[u32; 3]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for i in triangles.iter().flatten() {
        h = (h ^ *i as u64).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

impl Tape {
    /// Which covered pixels receive direct light (at the supersampled resolution); the backward
    /// pass holds this fixed, as it holds visibility fixed.
    pub fn shadow_mask(&self) -> &[bool] {
        &self.lit
    }

    /// The visibility buffer (at the supersampled resolution).
    pub fn visibility(&self) -> &[Fragment] {
        &self.frags
    }

    /// The scene rendered.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// `dL/d(inputs)` given `dL/dI` (`grad_color`, one RGB per output pixel) for the render
    /// this tape recorded, with visibility and shadows held fixed. `mesh` must be the mesh
    /// rendered (the same positions and triangles; it also supplies the UVs). Bit-identical for
    /// any thread count: pixels accumulate per tile in a fixed order, then tiles are reduced in
    /// tile order.
    pub fn backward(&self, mesh: &Mesh, grad_color: &[Vec3]) -> Result<Gradients, RenderError> {
        let (state, scene, settings) = (&self.state, &self.scene, &self.settings);
        let s = settings.supersample;
        if state.vertex_count != mesh.positions.len()
            || state.triangle_count != mesh.triangles.len()
            || self.triangles_hash != triangles_hash(mesh.triangles)
        {
            return Err(RenderError::TapeMismatch(format!(
                "the tape recorded {} vertices and {} triangles, the mesh has {} and {}{}",
                state.vertex_count,
                state.triangle_count,
                mesh.positions.len(),
                mesh.triangles.len(),
                if state.triangle_count == mesh.triangles.len() { " (other triangles)" } else { "" }
            )));
        }
        if let Some(v) = world_positions(mesh, scene).iter().zip(&state.world).position(|(a, b)| a != b) {
            return Err(RenderError::TapeMismatch(format!(
                "vertex {v} is not where the recorded render had it"
            )));
        }
        if grad_color.len() != settings.width * settings.height {
            return Err(RenderError::GradientSize {
                expected: settings.width * settings.height,
                found: grad_color.len(),
            });
        }
        if grad_color.iter().any(|g| !g.is_finite()) {
            return Err(RenderError::Scene("non-finite image gradient".into()));
        }
        let (w, h) = (state.width, state.height);
        let sub = 1.0 / (s * s) as f32;
        let (tiles_x, tiles_y) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let tile_pixels = |tile: usize| {
            let (tx, ty) = (tile % tiles_x, tile / tiles_x);
            (ty * TILE..((ty + 1) * TILE).min(h))
                .flat_map(move |y| (tx * TILE..((tx + 1) * TILE).min(w)).map(move |x| (x, y)))
        };
        // Per tile: the triangles drawn there (increasing), gradients per triangle (corner
        // positions and normals), light, texels.
        let tiles: Vec<TileGradients> = (0..tiles_x * tiles_y)
            .into_par_iter()
            .map(|tile| {
                let mut list: Vec<u32> = tile_pixels(tile)
                    .map(|(x, y)| self.frags[y * w + x].triangle)
                    .filter(|&t| t != NO_TRIANGLE)
                    .collect();
                list.sort_unstable();
                list.dedup();
                let mut per_triangle = vec![[Vec3A::ZERO; 6]; list.len()];
                let mut light = Vec3A::ZERO;
                let mut texels = Vec::new();
                for (x, y) in tile_pixels(tile) {
                    let frag = &self.frags[y * w + x];
                    if frag.triangle == NO_TRIANGLE {
                        continue;
                    }
                    let grad = grad_color[(y / s) * settings.width + x / s] * sub;
                    if grad == Vec3::ZERO {
                        continue;
                    }
                    let g = geometry(state, mesh, frag, x, y);
                    let b = shade_backward(&g, scene, self.lit[y * w + x], grad);
                    let slot =
                        list.binary_search(&frag.triangle).expect("a drawn triangle is listed in its tile");
                    let acc = &mut per_triangle[slot];
                    for k in 0..3 {
                        acc[k] += b.grad_v[k];
                        acc[k + 3] += b.grad_n[k];
                    }
                    light += b.grad_light;
                    if let Some(t) = b.grad_texels {
                        texels.extend_from_slice(&t);
                    }
                }
                (list, per_triangle, light, texels)
            })
            .collect();
        let n = mesh.positions.len();
        let mut grad_world = vec![Vec3A::ZERO; n];
        let mut grad_normals = vec![Vec3A::ZERO; n];
        let mut grad_light = Vec3A::ZERO;
        let mut grad_texture = scene.texture.as_ref().map(|t| vec![Vec3::ZERO; t.texels.len()]);
        for (list, per_triangle, light, texels) in &tiles {
            for (&t, acc) in list.iter().zip(per_triangle) {
                let corners = mesh.triangles[t as usize];
                for k in 0..3 {
                    grad_world[corners[k] as usize] += acc[k];
                    grad_normals[corners[k] as usize] += acc[k + 3];
                }
            }
            grad_light += *light;
            if let Some(gt) = grad_texture.as_mut() {
                for &(i, g) in texels {
                    gt[i] += g;
                }
            }
        }
        vertex_normals_backward(
            &state.world,
            mesh.triangles,
            &state.normal_sums,
            &grad_normals,
            &mut grad_world,
        );
        let m = &scene.model;
        let positions = grad_world.iter().map(|g| (*g * m.scale).to_array()).collect();
        let model_position = grad_world.iter().fold(Vec3A::ZERO, |a, g| a + *g);
        let model_scale = grad_world.iter().zip(mesh.positions).map(|(g, p)| g.dot(Vec3A::from(*p))).sum();
        Ok(Gradients {
            positions,
            light_position: grad_light.into(),
            model_position: model_position.into(),
            model_scale,
            texture: grad_texture,
        })
    }
}

/// The visibility buffer of `world` (the scene's world positions) at the supersampled
/// resolution of `settings`, into `frags`.
pub(crate) fn rasterize(
    world: &[Vec3A],
    triangles: &[[u32; 3]],
    scene: &Scene,
    settings: &RenderSettings,
    frags: &mut Vec<Fragment>,
) {
    let s = settings.supersample;
    let projected: Projected = visibility::project(
        world,
        triangles,
        &scene.camera,
        ImagePlane::sampled(settings, s),
        (settings.width * s, settings.height * s),
        settings.cull_backfaces,
    );
    // Tiles exist for parallelism: on one thread, drawing in index order into the whole frame
    // gives the same buffer (each pixel sees the same triangles in the same order) without
    // binning.
    if rayon::current_num_threads() > 1 {
        let bins = visibility::bin(&projected, triangles);
        visibility::rasterize_tiled(&projected, triangles, &bins, frags);
    } else {
        visibility::rasterize_in_order(&projected, triangles, frags);
    }
}

pub(crate) fn world_positions(mesh: &Mesh, scene: &Scene) -> Vec<Vec3A> {
    let m = &scene.model;
    mesh.positions.iter().map(|p| Vec3A::from(m.position) + Vec3A::from(*p) * m.scale).collect()
}

/// Reference visibility for tests: every drawable triangle over the whole image in index order,
/// no tiles (what [`Renderer::render`] does on one thread).
pub fn naive_visibility(
    mesh: &Mesh,
    scene: &Scene,
    settings: &RenderSettings,
) -> Result<Vec<Fragment>, RenderError> {
    check_inputs(mesh, scene, settings)?;
    let s = settings.supersample;
    let world = world_positions(mesh, scene);
    let p = visibility::project(
        &world,
        mesh.triangles,
        &scene.camera,
        ImagePlane::sampled(settings, s),
        (settings.width * s, settings.height * s),
        settings.cull_backfaces,
    );
    let mut frags = Vec::new();
    visibility::rasterize_in_order(&p, mesh.triangles, &mut frags);
    Ok(frags)
}

/// Reference visibility for tests: the nearest triangle along each pixel-centre ray, by obvhs
/// ray traversal (two-sided; `None` where the ray misses), with the hit's camera-space depth.
pub fn ray_visibility(
    mesh: &Mesh,
    scene: &Scene,
    settings: &RenderSettings,
) -> Result<Vec<Option<(u32, f32)>>, RenderError> {
    check_inputs(mesh, scene, settings)?;
    let s = settings.supersample;
    let (w, h) = (settings.width * s, settings.height * s);
    let world = world_positions(mesh, scene);
    let mut bvh = TriangleBvh::default();
    bvh.update(&world, mesh.triangles);
    let rays = visibility::RayGenerator::new(&scene.camera, ImagePlane::sampled(settings, s));
    Ok((0..w * h)
        .into_par_iter()
        .map(|p| {
            let (origin, direction) = rays.ray((p % w) as f32 + 0.5, (p / w) as f32 + 0.5);
            // The direction has unit camera-space z, so the ray parameter is the depth.
            bvh.closest(origin, direction)
        })
        .collect())
}

/// Box-filters `s × s` blocks.
fn downsample(color: &[Vec3], coverage: &[f32], width: usize, height: usize, s: usize) -> Frame {
    if s == 1 {
        return Frame { width, height, color: color.to_vec(), alpha: coverage.to_vec() };
    }
    let w = width * s;
    let k = 1.0 / (s * s) as f32;
    let mut out =
        Frame { width, height, color: vec![Vec3::ZERO; width * height], alpha: vec![0.0; width * height] };
    for y in 0..height {
        for x in 0..width {
            let (mut c, mut a) = (Vec3::ZERO, 0.0);
            for j in 0..s {
                for i in 0..s {
                    let p = (y * s + j) * w + x * s + i;
                    c += color[p];
                    a += coverage[p];
                }
            }
            out.color[y * width + x] = c * k;
            out.alpha[y * width + x] = a * k;
        }
    }
    out
}
