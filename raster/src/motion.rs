//! Motion images: where each visible surface point of a posed mesh moved from its place on the
//! mesh at rest, on screen — an image that measures a face against its own neutral, so two heads
//! of different shape making the same expression give similar images.

use crate::render::{check_inputs, rasterize, world_positions, Renderer};
use crate::scene::{ImagePlane, Mesh, RenderSettings, Scene};
use crate::visibility::NO_TRIANGLE;
use crate::RenderError;
use glam::{Vec3, Vec3A};

/// A rendered motion image, row-major, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionFrame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Per pixel, how far the surface point seen there moved from its rest position, in units
    /// of the image's own width (x right) and height (y down), and its depth change (away from
    /// the camera) in the scale of x at the rest point's depth; the mean over the pixel's
    /// samples, uncovered samples counting as still.
    pub motion: Vec<Vec3>,
    /// Fraction of the pixel covered by the mesh.
    pub alpha: Vec<f32>,
}

impl Renderer {
    /// The motion image of `mesh` against `rest` (the same mesh's vertices at rest, one per
    /// vertex): the posed mesh is rasterized as [`Renderer::render`] does, and each sample's
    /// surface point (the same barycentrics on the same triangle) is projected at rest too.
    /// Shading, light and shadows play no part.
    pub fn render_motion(
        &mut self,
        mesh: &Mesh,
        rest: &[[f32; 3]],
        scene: &Scene,
        settings: &RenderSettings,
    ) -> Result<MotionFrame, RenderError> {
        check_inputs(mesh, scene, settings)?;
        if rest.len() != mesh.positions.len() {
            return Err(RenderError::Scene(format!(
                "the rest pose has {} vertices, the mesh {}",
                rest.len(),
                mesh.positions.len()
            )));
        }
        if let Some(v) = rest.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(RenderError::NonFiniteVertex(v));
        }
        let s = settings.supersample;
        let (w, h) = (settings.width * s, settings.height * s);
        let world = world_positions(mesh, scene);
        let rest_world = world_positions(&Mesh::new(rest, mesh.triangles), scene);
        rasterize(&world, mesh.triangles, scene, settings, &mut self.frags);
        let plane = ImagePlane::sampled(settings, s);
        let projector = scene.camera.projector(plane);
        let (tx, _) = scene.camera.tan_half(plane.full_width, plane.full_height);
        // A world length at depth z spans `full_width / (2 z tx)` samples.
        let depth_scale = plane.full_width as f32 / (2.0 * tx * w as f32);
        let point = |positions: &[Vec3A], corners: [u32; 3], b: [f32; 2]| -> Vec3 {
            let [a, p, q] = corners.map(|i| positions[i as usize]);
            Vec3::from(a * (1.0 - b[0] - b[1]) + p * b[0] + q * b[1])
        };
        let samples: Vec<(Vec3, f32)> = self
            .frags
            .iter()
            .map(|f| {
                if f.triangle == NO_TRIANGLE {
                    return (Vec3::ZERO, 0.0);
                }
                let corners = mesh.triangles[f.triangle as usize];
                let (now, then) = (
                    projector.project(point(&world, corners, f.barycentric)),
                    projector.project(point(&rest_world, corners, f.barycentric)),
                );
                let depth = if then.z > 0.0 { (now.z - then.z) * depth_scale / then.z } else { 0.0 };
                (Vec3::new((now.x - then.x) / w as f32, (now.y - then.y) / h as f32, depth), 1.0)
            })
            .collect();
        let (width, height) = (settings.width, settings.height);
        let k = 1.0 / (s * s) as f32;
        let mut frame = MotionFrame {
            width,
            height,
            motion: vec![Vec3::ZERO; width * height],
            alpha: vec![0.0; width * height],
        };
        for y in 0..height {
            for x in 0..width {
                let (mut m, mut a) = (Vec3::ZERO, 0.0);
                for j in 0..s {
                    for i in 0..s {
                        let (sm, sa) = samples[(y * s + j) * w + x * s + i];
                        m += sm;
                        a += sa;
                    }
                }
                frame.motion[y * width + x] = m * k;
                frame.alpha[y * width + x] = a * k;
            }
        }
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Camera, FovAxis};

    fn quad() -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        (
            vec![[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]],
            vec![[0, 1, 2], [0, 2, 3]],
        )
    }

    fn scene() -> Scene {
        Scene::new(Camera::look_at(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y, 0.9, FovAxis::Y))
    }

    #[test]
    fn a_mesh_at_rest_does_not_move() {
        let (positions, triangles) = quad();
        let settings = RenderSettings::new(24, 24);
        let frame = Renderer::new()
            .render_motion(&Mesh::new(&positions, &triangles), &positions, &scene(), &settings)
            .unwrap();
        assert!(frame.alpha.iter().filter(|&&a| a == 1.0).count() > 100);
        assert!(frame.motion.iter().all(|m| *m == Vec3::ZERO));
    }

    #[test]
    fn a_sideways_shift_moves_every_covered_pixel_by_its_projection() {
        // Moving a plane facing the camera sideways moves its image by the same amount
        // everywhere: d · full_width / (2 z tx) pixels, in image widths.
        let (rest, triangles) = quad();
        let moved: Vec<[f32; 3]> = rest.iter().map(|p| [p[0] + 0.1, p[1] - 0.05, p[2]]).collect();
        let scene = scene();
        let settings = RenderSettings::new(32, 32);
        let frame =
            Renderer::new().render_motion(&Mesh::new(&moved, &triangles), &rest, &scene, &settings).unwrap();
        let (tx, ty) = scene.camera.tan_half(32, 32);
        let expected = Vec3::new(0.1 / (2.0 * 4.0 * tx), 0.05 / (2.0 * 4.0 * ty), 0.0);
        let covered: Vec<&Vec3> =
            frame.motion.iter().zip(&frame.alpha).filter(|(_, &a)| a == 1.0).map(|(m, _)| m).collect();
        assert!(covered.len() > 100);
        for m in covered {
            assert!((*m - expected).abs().max_element() < 1e-5, "{m} against {expected}");
        }
    }

    #[test]
    fn a_move_towards_the_camera_is_negative_depth_in_units_of_width() {
        let (rest, triangles) = quad();
        let moved: Vec<[f32; 3]> = rest.iter().map(|p| [p[0] * 0.5, p[1] * 0.5, p[2] + 0.2]).collect();
        let scene = scene();
        let settings = RenderSettings::new(32, 32);
        let frame =
            Renderer::new().render_motion(&Mesh::new(&moved, &triangles), &rest, &scene, &settings).unwrap();
        let (tx, _) = scene.camera.tan_half(32, 32);
        let centre = frame.motion[16 * 32 + 16];
        // The rest point behind the centre pixel is at depth 4; the plane came 0.2 closer.
        assert!((centre.z - (-0.2 / (2.0 * 4.0 * tx))).abs() < 1e-3, "{centre}");
    }

    #[test]
    fn small_motions_match_finite_differences_of_projected_positions() {
        // A bumpy grid under a model transform, every vertex nudged by ε δ_i: the motion at each
        // pixel is, to first order in ε, the finite difference of the projection of the rest
        // surface point seen there along the same barycentric blend of the δ_i.
        let n = 12;
        let mut rest = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f32 / n as f32 * 2.0 - 1.0, j as f32 / n as f32 * 2.0 - 1.0);
                rest.push([x, y, 0.3 * (2.0 * x).sin() * (1.5 * y).cos()]);
            }
        }
        let mut triangles = Vec::new();
        for j in 0..n as u32 {
            for i in 0..n as u32 {
                let v = j * (n as u32 + 1) + i;
                triangles.push([v, v + 1, v + n as u32 + 2]);
                triangles.push([v, v + n as u32 + 2, v + n as u32 + 1]);
            }
        }
        let mut state = 7u64;
        let mut random = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        };
        let delta: Vec<Vec3> = rest.iter().map(|_| Vec3::new(random(), random(), random())).collect();
        let epsilon = 1e-3;
        let posed: Vec<[f32; 3]> =
            rest.iter().zip(&delta).map(|(r, d)| (Vec3::from(*r) + *d * epsilon).to_array()).collect();
        let mut scene = scene();
        scene.model.position = Vec3::new(0.1, -0.2, 0.3);
        scene.model.scale = 0.8;
        let side = 64;
        let settings = RenderSettings::new(side, side);
        let mut renderer = Renderer::new();
        let frame = renderer.render_motion(&Mesh::new(&posed, &triangles), &rest, &scene, &settings).unwrap();
        let projector = scene.camera.projector(ImagePlane::of(&settings));
        let (tx, _) = scene.camera.tan_half(side, side);
        let world = |p: Vec3| scene.model.position + p * scene.model.scale;
        let mut checked = 0;
        for (pixel, f) in renderer.visibility().iter().enumerate() {
            if f.triangle == NO_TRIANGLE {
                continue;
            }
            let [a, b, c] = triangles[f.triangle as usize].map(|i| i as usize);
            let blend = |v: &dyn Fn(usize) -> Vec3| {
                v(a) * (1.0 - f.barycentric[0] - f.barycentric[1])
                    + v(b) * f.barycentric[0]
                    + v(c) * f.barycentric[1]
            };
            let q = world(blend(&|i| Vec3::from(rest[i])));
            let d = blend(&|i| delta[i]) * scene.model.scale;
            let h = 1e-2;
            let (ahead, behind) = (projector.project(q + d * h), projector.project(q - d * h));
            let derivative = (ahead - behind) / (2.0 * h);
            let depth = derivative.z / (2.0 * tx * projector.project(q).z);
            let expected = Vec3::new(derivative.x / side as f32, derivative.y / side as f32, depth) * epsilon;
            let got = frame.motion[pixel];
            let tolerance = 2e-2 * expected.abs().max_element() + 1e-6;
            assert!(
                (got - expected).abs().max_element() < tolerance,
                "pixel {pixel}: {got} against {expected}"
            );
            checked += 1;
        }
        assert!(checked > 600, "only {checked} pixels checked");
    }

    #[test]
    fn rest_poses_that_do_not_fit_are_refused() {
        let (positions, triangles) = quad();
        let settings = RenderSettings::new(8, 8);
        let mesh = Mesh::new(&positions, &triangles);
        let short = &positions[..3];
        assert!(matches!(
            Renderer::new().render_motion(&mesh, short, &scene(), &settings),
            Err(RenderError::Scene(_))
        ));
        let mut nan = positions.clone();
        nan[2][1] = f32::NAN;
        assert_eq!(
            Renderer::new().render_motion(&mesh, &nan, &scene(), &settings),
            Err(RenderError::NonFiniteVertex(2))
        );
    }
}
