//! `cargo xtask golden`: scenes for Mitsuba golden images.
//!
//! Each scene is a mesh (binary PLY with positions, our own vertex normals and uv), a JSON of
//! the camera, light, material and image size, and optionally a texture PNG. Procedural meshes'
//! PLY files are committed beside the goldens so tests can read them; meshes of the shared real
//! rigs are written to `target/` only and rebuilt by the tests from the manifest. Mitsuba then
//! renders each scene at exact pixel centres (`xtask/python/golden.py`).

use anyhow::{Context, Result};
use glam::{Vec3, Vec3A};
use serde_json::json;
use std::path::Path;

/// A triangle mesh in world space with the per-vertex attributes a PLY file carries.
pub struct Mesh {
    pub positions: Vec<[f32; 3]>,
    pub uvs: Vec<[f32; 2]>,
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    fn append(&mut self, other: Mesh) {
        let base = self.positions.len() as u32;
        self.positions.extend(other.positions);
        self.uvs.extend(other.uvs);
        self.triangles.extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }
}

/// A grid over `[-1, 1]²` mapped through `f(u, v) -> position`, uv in `[0, 1]²` (v = 0 at the top
/// row of the texture, as Mitsuba reads PLY uv), counter-clockwise seen from +`facing`.
fn grid(n: usize, mut f: impl FnMut(f32, f32) -> [f32; 3]) -> Mesh {
    let mut mesh = Mesh { positions: vec![], uvs: vec![], triangles: vec![] };
    for j in 0..=n {
        for i in 0..=n {
            let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
            mesh.positions.push(f(u * 2.0 - 1.0, v * 2.0 - 1.0));
            mesh.uvs.push([u, v]);
        }
    }
    let w = (n + 1) as u32;
    for j in 0..n as u32 {
        for i in 0..n as u32 {
            let (a, b, c, d) = (j * w + i, j * w + i + 1, (j + 1) * w + i + 1, (j + 1) * w + i);
            mesh.triangles.push([a, b, c]);
            mesh.triangles.push([a, c, d]);
        }
    }
    mesh
}

/// A smooth UV sphere.
fn sphere(centre: Vec3, radius: f32, rings: usize, segments: usize) -> Mesh {
    let mut mesh = Mesh { positions: vec![], uvs: vec![], triangles: vec![] };
    for r in 0..=rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..=segments {
            let phi = std::f32::consts::TAU * s as f32 / segments as f32;
            let d = Vec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin());
            mesh.positions.push((centre + d * radius).into());
            mesh.uvs.push([s as f32 / segments as f32, r as f32 / rings as f32]);
        }
    }
    let w = (segments + 1) as u32;
    for r in 0..rings as u32 {
        for s in 0..segments as u32 {
            let (a, b, c, d) = (r * w + s, r * w + s + 1, (r + 1) * w + s + 1, (r + 1) * w + s);
            // Outward-facing, counter-clockwise seen from outside.
            if r != 0 {
                mesh.triangles.push([a, b, d]);
            }
            if r != rings as u32 - 1 {
                mesh.triangles.push([b, c, d]);
            }
        }
    }
    mesh
}

/// Binary little-endian PLY with x y z nx ny nz u v and triangle faces. Normals are
/// `raster::vertex_normals` of the positions, so both renderers shade with the same normals.
pub fn write_ply(mesh: &Mesh, path: &Path) -> Result<()> {
    let world: Vec<Vec3A> = mesh.positions.iter().map(|p| Vec3A::from(*p)).collect();
    let (normals, _) = raster::vertex_normals(&world, &mesh.triangles);
    let mut bytes = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nproperty float u\nproperty float v\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.positions.len(),
        mesh.triangles.len()
    )
    .into_bytes();
    for ((p, n), uv) in mesh.positions.iter().zip(&normals).zip(&mesh.uvs) {
        for v in p.iter().chain(n.to_array().iter()).chain(uv.iter()) {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    for t in &mesh.triangles {
        bytes.push(3);
        for i in t {
            bytes.extend_from_slice(&(*i as i32).to_le_bytes());
        }
    }
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn jittered_heightfield(n: usize, seed: u64) -> Mesh {
    let mut state = seed | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % 10_000) as f32 / 10_000.0
    };
    let bumps: Vec<(f32, f32, f32)> =
        (0..6).map(|_| (next() * 1.6 - 0.8, next() * 1.6 - 0.8, next() * 0.5 + 0.1)).collect();
    let jitter: Vec<f32> = (0..(n + 1) * (n + 1)).map(|_| (next() - 0.5) * 0.03).collect();
    let mut k = 0;
    grid(n, |x, z| {
        let h: f32 =
            bumps.iter().map(|&(bx, bz, a)| a * (-((x - bx).powi(2) + (z - bz).powi(2)) * 6.0).exp()).sum();
        k += 1;
        [x * 1.5, h + jitter[k - 1], -z * 1.5]
    })
}

fn sphere_on_plane() -> Mesh {
    let mut mesh = grid(8, |x, z| [x * 3.0, 0.0, -z * 3.0]);
    mesh.append(sphere(Vec3::new(0.0, 1.0, 0.0), 1.0, 24, 48));
    mesh
}

/// A 16 × 16 RGB checker with colour ramps, as 8-bit PNG (read raw, so values are bytes / 255).
fn write_texture(path: &Path) -> Result<()> {
    let mut image = image::RgbImage::new(16, 16);
    for (x, y, p) in image.enumerate_pixels_mut() {
        let check = ((x / 2 + y / 2) % 2) as u8;
        // Triangle-wave ramps: no jump across the repeat seam.
        let ramp = |t: u32| (t.min(16 - t) * 28) as u8;
        *p = image::Rgb([40 + 180 * check, ramp(x), ramp(y)]);
    }
    image.save(path).with_context(|| format!("writing {}", path.display()))
}

struct SceneSpec {
    name: &'static str,
    size: (usize, usize),
    fov_deg: f32,
    fov_axis: &'static str,
    origin: Vec3,
    target: Vec3,
    light: Vec3,
    intensity: f32,
    reflectance: [f32; 3],
    texture: bool,
}

fn scene_json(spec: &SceneSpec, mesh: serde_json::Value) -> serde_json::Value {
    json!({
        "name": spec.name,
        "width": spec.size.0,
        "height": spec.size.1,
        "fov_deg": spec.fov_deg,
        "fov_axis": spec.fov_axis,
        "origin": spec.origin.to_array(),
        "target": spec.target.to_array(),
        "up": [0.0, 1.0, 0.0],
        "light_position": spec.light.to_array(),
        "light_intensity": vec![spec.intensity; 3],
        "reflectance": spec.reflectance,
        "texture": if spec.texture { Some("checker.png") } else { None },
        "mesh": mesh,
        "integrator": "direct",
        "variant": "scalar_rgb",
    })
}

/// Writes every scene into `golden` (committed) and `work` (meshes not committed).
pub fn write_scenes(root: &Path, golden: &Path, work: &Path) -> Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(golden)?;
    std::fs::create_dir_all(work)?;
    write_texture(&golden.join("checker.png"))?;
    let base = |name, size, fov_axis, origin: Vec3, target: Vec3| SceneSpec {
        name,
        size,
        fov_deg: 40.0,
        fov_axis,
        origin,
        target,
        light: Vec3::new(2.5, 5.0, 3.0),
        intensity: 40.0,
        reflectance: [0.8, 0.6, 0.4],
        texture: false,
    };
    let mut scenes: Vec<(SceneSpec, Mesh)> = vec![
        (
            base("sphere_plane", (96, 96), "y", Vec3::new(0.0, 3.0, 6.0), Vec3::new(0.0, 0.7, 0.0)),
            sphere_on_plane(),
        ),
        (
            base(
                "sphere_plane_wide_fov_x",
                (128, 72),
                "x",
                Vec3::new(0.5, 2.5, 6.0),
                Vec3::new(0.0, 0.8, 0.0),
            ),
            sphere_on_plane(),
        ),
        (
            base(
                "sphere_plane_tall_fov_y",
                (72, 128),
                "y",
                Vec3::new(-0.5, 3.5, 5.5),
                Vec3::new(0.0, 0.6, 0.0),
            ),
            sphere_on_plane(),
        ),
        (
            SceneSpec {
                light: Vec3::new(-3.0, 1.6, 1.0),
                intensity: 25.0,
                ..base("heightfield", (96, 96), "y", Vec3::new(0.0, 3.0, 3.5), Vec3::ZERO)
            },
            jittered_heightfield(32, 7),
        ),
        (
            SceneSpec {
                texture: true,
                reflectance: [1.0; 3],
                ..base("textured", (80, 80), "y", Vec3::new(0.3, 3.2, 3.0), Vec3::ZERO)
            },
            jittered_heightfield(24, 11),
        ),
    ];
    let mut written = Vec::new();
    for (spec, mesh) in scenes.drain(..) {
        // The three camera variants of the sphere scene share one mesh file.
        let ply = if spec.name.starts_with("sphere_plane") {
            "sphere_plane.ply".to_string()
        } else {
            format!("{}.ply", spec.name)
        };
        write_ply(&mesh, &golden.join(&ply))?;
        let path = golden.join(format!("{}.json", spec.name));
        std::fs::write(&path, serde_json::to_string_pretty(&scene_json(&spec, json!({ "ply": ply })))?)?;
        written.push(path);
    }
    // Real geometry: the shared rigs' neutrals, framed from the front, light up and to the left.
    for (name, manifest) in
        [("ict_face", "rigs/ict-face.toml"), ("makehuman_head", "rigs/makehuman-arkit.toml")]
    {
        let rig = match blendshape::Manifest::load(&root.join(manifest)) {
            Ok(rig) => rig,
            Err(e) => {
                eprintln!("skipping {name}: {e}");
                continue;
            }
        };
        let (lo, hi) = rig.bounds();
        let framing = raster::Scene::framing(Vec3::from(lo), Vec3::from(hi), 40f32.to_radians());
        let origin = framing.camera.position();
        let target = (Vec3::from(lo) + Vec3::from(hi)) * 0.5;
        let light = framing.light.position;
        let distance = (light - target).length();
        let uvs = vec![[0.0, 0.0]; rig.vertex_count()];
        let mesh = Mesh { positions: rig.neutral().to_vec(), uvs, triangles: rig.triangles().to_vec() };
        let ply = format!("{name}.ply");
        write_ply(&mesh, &work.join(&ply))?;
        let spec = SceneSpec {
            name,
            size: (128, 128),
            fov_deg: 40.0,
            fov_axis: "y",
            origin,
            target,
            light,
            // About unit radiance at the light's distance: I · ρ / π / r² ≈ 0.5.
            intensity: 0.5 * std::f32::consts::PI / 0.7 * distance * distance,
            reflectance: [0.7, 0.55, 0.45],
            texture: false,
        };
        let path = golden.join(format!("{name}.json"));
        let work_ply = work.strip_prefix(root).unwrap_or(work).join(&ply);
        let json = scene_json(&spec, json!({ "manifest": manifest, "work_ply": work_ply }));
        std::fs::write(&path, serde_json::to_string_pretty(&json)?)?;
        written.push(path);
    }
    Ok(written)
}
