//! The paper's Phong mode, which Mitsuba cannot check: against an analytic sphere at pixel
//! centres, and each term against PyTorch3D's formula on the rasterizer's own fragments.

use glam::{Vec3, Vec3A};
use raster::visibility::{pixel_ray, NO_TRIANGLE};
use raster::{vertex_normals, Camera, FovAxis, Mesh, RenderSettings, Renderer, Scene};

/// A UV sphere of radius 1 at the origin, outward counter-clockwise triangles.
fn sphere(rings: usize, segments: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut positions = Vec::new();
    for r in 0..=rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..=segments {
            let phi = std::f32::consts::TAU * s as f32 / segments as f32;
            positions.push([theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin()]);
        }
    }
    let w = (segments + 1) as u32;
    let mut triangles = Vec::new();
    for r in 0..rings as u32 {
        for s in 0..segments as u32 {
            let (a, b, c, d) = (r * w + s, r * w + s + 1, (r + 1) * w + s + 1, (r + 1) * w + s);
            if r != 0 {
                triangles.push([a, b, d]);
            }
            if r != rings as u32 - 1 {
                triangles.push([b, c, d]);
            }
        }
    }
    (positions, triangles)
}

/// PyTorch3D's Phong at one point: (ambient + diffuse · relu(n·l)) · albedo + specular ·
/// relu(v·r)^shininess · [n·l > 0], light colour 1, no falloff.
fn phong(scene: &Scene, point: Vec3, normal: Vec3, eye: Vec3) -> Vec3 {
    let m = &scene.material;
    let l = (scene.light.position - point).normalize();
    let v = (eye - point).normalize();
    let ndl = normal.dot(l);
    let r = 2.0 * ndl * normal - l;
    let spec = if ndl > 0.0 { r.dot(v).max(0.0).powf(m.shininess) } else { 0.0 };
    m.albedo * (m.ambient + m.diffuse * ndl.max(0.0)) + m.specular * spec
}

fn scene() -> Scene {
    let mut scene =
        Scene::new(Camera::look_at(Vec3::new(0.4, 0.3, 4.0), Vec3::ZERO, Vec3::Y, 0.6, FovAxis::Y));
    scene.light.position = Vec3::new(2.0, 3.0, 4.0);
    scene.material.albedo = Vec3::new(0.9, 0.7, 0.5);
    scene.material.shininess = 20.0;
    scene.material.specular = Vec3::splat(0.6);
    scene
}

#[test]
fn phong_sphere_matches_the_analytic_sphere() {
    let (positions, triangles) = sphere(160, 320);
    let scene = scene();
    let (w, h) = (64, 64);
    let settings = RenderSettings { shadows: false, ..RenderSettings::new(w, h) };
    let mut renderer = Renderer::new();
    let frame = renderer.render(&Mesh::new(&positions, &triangles), &scene, &settings).unwrap();
    let eye = scene.camera.position();
    let (mut checked, mut worst) = (0, 0.0f32);
    for y in 0..h {
        for x in 0..w {
            let (o, d) = pixel_ray(&scene.camera, w, h, x as f32 + 0.5, y as f32 + 0.5);
            let d = d.normalize();
            // Ray–sphere: |o + t d| = 1.
            let b = o.dot(d);
            let disc = b * b - (o.length_squared() - 1.0);
            let covered = frame.alpha[y * w + x] > 0.0;
            if disc < 0.05 {
                // Near or beyond the silhouette the tessellation decides coverage.
                if disc < -0.05 {
                    assert!(!covered, "pixel ({x}, {y}) drawn off the sphere");
                }
                continue;
            }
            assert!(covered, "pixel ({x}, {y}) on the sphere not drawn");
            let point = o + d * (-b - disc.sqrt());
            let expected = phong(&scene, point, point.normalize(), eye);
            let ours = frame.color[y * w + x];
            // The 160 × 320 tessellation is within ~1e-4 of the sphere; the specular
            // exponent amplifies normal differences, hence the tolerance.
            let error = (ours - expected).abs().max_element() / expected.max_element();
            worst = worst.max(error);
            assert!(error < 5e-3, "pixel ({x}, {y}): ours {ours} analytic {expected}");
            checked += 1;
        }
    }
    assert!(checked > 1000, "{checked} pixels checked");
    eprintln!("{checked} sphere pixels within {worst:.2e} of the analytic sphere");
}

#[test]
fn phong_terms_match_the_formula_on_fragments() {
    // A coarse sphere: the formula is evaluated on exactly the point and interpolated normal
    // the renderer used, so the only differences are float rounding.
    let (positions, triangles) = sphere(12, 24);
    let world: Vec<Vec3A> = positions.iter().map(|p| Vec3A::from(*p)).collect();
    let (normals, _) = vertex_normals(&world, &triangles);
    let (w, h) = (48, 40);
    let settings = RenderSettings { shadows: false, ..RenderSettings::new(w, h) };
    for (ambient, diffuse, specular) in [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.5, 0.3, 0.2)] {
        let mut scene = scene();
        scene.material.ambient = Vec3::splat(ambient);
        scene.material.diffuse = Vec3::splat(diffuse);
        scene.material.specular = Vec3::splat(specular);
        let mut renderer = Renderer::new();
        let frame = renderer.render(&Mesh::new(&positions, &triangles), &scene, &settings).unwrap();
        let eye = scene.camera.position();
        let mut checked = 0;
        for (p, frag) in renderer.visibility().iter().enumerate() {
            if frag.triangle == NO_TRIANGLE {
                continue;
            }
            let t = triangles[frag.triangle as usize];
            let [b1, b2] = frag.barycentric;
            let b = [1.0 - b1 - b2, b1, b2];
            let point: Vec3 = (0..3).map(|k| Vec3::from(positions[t[k] as usize]) * b[k]).sum();
            let normal: Vec3 =
                (0..3).map(|k| Vec3::from(normals[t[k] as usize]) * b[k]).sum::<Vec3>().normalize();
            let expected = phong(&scene, point, normal, eye);
            let ours = frame.color[p];
            assert!(
                (ours - expected).abs().max_element() <= 2e-4 * expected.max_element().max(1e-2),
                "({ambient}, {diffuse}, {specular}) pixel {p}: ours {ours} formula {expected}"
            );
            checked += 1;
        }
        assert!(checked > 300);
    }
}
