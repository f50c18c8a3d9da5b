//! The physically based diffuse mode against Mitsuba 3 golden images (`cargo xtask golden`:
//! `direct` integrator, `scalar_rgb`, one ray per exact pixel centre).
//!
//! Per golden: interior pixels (3×3 neighbourhood covered, lit and on one surface in both
//! images) match to ≤ 1e-4 relative; the background / unlit / lit classification agrees on
//! ≥ 99.9% of pixels. A failure writes `target/golden-diff/NAME-{ours,diff}.exr`.

use glam::Vec3;
use raster::{Camera, FovAxis, Mesh, RenderSettings, Renderer, Scene, Shading, Texture, UvLayout, UvOrigin};
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Deserialize)]
struct Spec {
    name: String,
    width: usize,
    height: usize,
    fov_deg: f32,
    fov_axis: String,
    origin: [f32; 3],
    target: [f32; 3],
    up: [f32; 3],
    light_position: [f32; 3],
    light_intensity: [f32; 3],
    reflectance: [f32; 3],
    texture: Option<String>,
    mesh: MeshSource,
}

#[derive(Deserialize)]
struct MeshSource {
    ply: Option<String>,
    manifest: Option<String>,
}

struct Geometry {
    positions: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    triangles: Vec<[u32; 3]>,
}

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Reads the binary PLY `cargo xtask golden` writes: x y z nx ny nz u v, triangles.
fn read_ply(path: &Path) -> Geometry {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = std::str::from_utf8(&bytes[..end]).unwrap();
    let count = |element: &str| -> usize {
        header.lines().find_map(|l| l.strip_prefix(&format!("element {element} "))).unwrap().parse().unwrap()
    };
    let (nv, nf) = (count("vertex"), count("face"));
    let float = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
    let mut g = Geometry { positions: vec![], uvs: vec![], triangles: vec![] };
    for v in 0..nv {
        let o = end + v * 32;
        g.positions.push([float(o), float(o + 4), float(o + 8)]);
        g.uvs.push([float(o + 24), float(o + 28)]);
    }
    let faces = end + nv * 32;
    for f in 0..nf {
        let o = faces + f * 13;
        assert_eq!(bytes[o], 3);
        let int =
            |k: usize| i32::from_le_bytes(bytes[o + 1 + 4 * k..o + 5 + 4 * k].try_into().unwrap()) as u32;
        g.triangles.push([int(0), int(1), int(2)]);
    }
    g
}

fn read_exr(path: &Path, width: usize) -> Vec<[f32; 4]> {
    let image = exr::prelude::read_first_rgba_layer_from_file(
        path,
        |size, _| vec![[0.0f32; 4]; size.width() * size.height()],
        move |pixels: &mut Vec<[f32; 4]>, pos, (r, g, b, a): (f32, f32, f32, f32)| {
            pixels[pos.y() * width + pos.x()] = [r, g, b, a]
        },
    )
    .unwrap();
    image.layer_data.channel_data.pixels
}

fn geometry(spec: &Spec) -> Option<Geometry> {
    if let Some(ply) = &spec.mesh.ply {
        return Some(read_ply(&golden_dir().join(ply)));
    }
    let manifest = spec.mesh.manifest.as_ref().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    match blendshape::Manifest::load(&root.join(manifest)) {
        Ok(rig) => Some(Geometry {
            positions: rig.neutral().to_vec(),
            uvs: vec![[0.0; 2]; rig.vertex_count()],
            triangles: rig.triangles().to_vec(),
        }),
        Err(e) if std::env::var("CI").is_ok_and(|v| v == "true") => panic!("{}: {e}", spec.name),
        Err(e) => {
            eprintln!("skipping {}: {e}", spec.name);
            None
        }
    }
}

fn check(name: &str) {
    let spec: Spec =
        serde_json::from_str(&std::fs::read_to_string(golden_dir().join(format!("{name}.json"))).unwrap())
            .unwrap();
    let Some(g) = geometry(&spec) else { return };
    let axis = if spec.fov_axis == "x" { FovAxis::X } else { FovAxis::Y };
    let camera = Camera::look_at(
        spec.origin.into(),
        spec.target.into(),
        spec.up.into(),
        spec.fov_deg.to_radians(),
        axis,
    );
    let mut scene = Scene::new(camera);
    scene.shading = Shading::Diffuse;
    scene.light.position = spec.light_position.into();
    scene.light.intensity = spec.light_intensity.into();
    scene.material.albedo = spec.reflectance.into();
    let mut mesh = Mesh::new(&g.positions, &g.triangles);
    if let Some(file) = &spec.texture {
        let png = image::open(golden_dir().join(file)).unwrap().to_rgb8();
        let texels = png.pixels().map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32) / 255.0).collect();
        scene.texture = Some(Texture::new(png.width() as usize, png.height() as usize, texels).unwrap());
        mesh.uvs = Some(UvLayout::PerVertex(&g.uvs));
        mesh.uv_origin = UvOrigin::Top;
    }
    // Mitsuba draws back faces (black, one-sided): do not cull them.
    let settings = RenderSettings { cull_backfaces: false, ..RenderSettings::new(spec.width, spec.height) };
    let mut renderer = Renderer::new();
    let ours = renderer.render(&mesh, &scene, &settings).unwrap();
    let depth: Vec<f32> = renderer.visibility().iter().map(|f| f.depth).collect();
    let golden = read_exr(&golden_dir().join(format!("{name}.exr")), spec.width);
    let (w, h) = (spec.width, spec.height);
    let class = |rgb: [f32; 3], alpha: f32| -> u8 {
        if alpha == 0.0 {
            0
        } else if rgb.iter().all(|&c| c <= 1e-7) {
            1
        } else {
            2
        }
    };
    let ours_class: Vec<u8> = (0..w * h).map(|p| class(ours.color[p].to_array(), ours.alpha[p])).collect();
    let golden_class: Vec<u8> = golden.iter().map(|g| class([g[0], g[1], g[2]], g[3])).collect();
    let agree = ours_class.iter().zip(&golden_class).filter(|(a, b)| a == b).count();
    let (mut interior, mut worst) = (0, 0.0f32);
    let mut failures = Vec::new();
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let p = y * w + x;
            let neighbourhood = (0..9).map(|k| (y + k / 3 - 1) * w + x + k % 3 - 1);
            let one_lit_surface = neighbourhood.clone().all(|q| {
                ours_class[q] == 2 && golden_class[q] == 2 && (depth[q] - depth[p]).abs() <= 0.02 * depth[p]
            });
            if !one_lit_surface {
                continue;
            }
            interior += 1;
            for (c, &b) in golden[p][..3].iter().enumerate() {
                let a = ours.color[p][c];
                // Relative to the value, with a floor far below visible radiance (1e-3).
                let relative = (a - b).abs() / b.abs().max(1e-3);
                worst = worst.max(relative);
                if relative > 1e-4 {
                    failures.push(format!("pixel ({x}, {y}) channel {c}: ours {a} golden {b}"));
                }
            }
        }
    }
    let agreement = agree as f64 / (w * h) as f64;
    let mut confusion = [[0usize; 3]; 3];
    for (a, b) in ours_class.iter().zip(&golden_class) {
        confusion[*a as usize][*b as usize] += 1;
    }
    eprintln!("{name}: confusion (ours × golden: background, unlit, lit) {confusion:?}");
    eprintln!(
        "{name}: {interior} interior pixels, worst relative difference {worst:.2e}; classes agree on {:.3}%",
        100.0 * agreement
    );
    if !failures.is_empty() || agreement < 0.999 || interior < w * h / 20 {
        let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/golden-diff");
        std::fs::create_dir_all(&out).unwrap();
        raster::write_exr(&ours, &out.join(format!("{name}-ours.exr"))).unwrap();
        let diff = raster::Frame {
            width: w,
            height: h,
            color: (0..w * h)
                .map(|p| (ours.color[p] - Vec3::new(golden[p][0], golden[p][1], golden[p][2])).abs())
                .collect(),
            alpha: (0..w * h).map(|p| (ours_class[p] != golden_class[p]) as i32 as f32).collect(),
        };
        raster::write_exr(&diff, &out.join(format!("{name}-diff.exr"))).unwrap();
        panic!(
            "{name}: {} interior mismatches (first: {:?}), class agreement {:.4}%, {interior} interior pixels; see {}",
            failures.len(),
            failures.first(),
            100.0 * agreement,
            out.display()
        );
    }
}

#[test]
fn sphere_on_plane_with_shadow() {
    check("sphere_plane");
}

#[test]
fn non_square_fov_x() {
    check("sphere_plane_wide_fov_x");
}

#[test]
fn non_square_fov_y() {
    check("sphere_plane_tall_fov_y");
}

#[test]
fn jittered_heightfield_self_shadowing() {
    check("heightfield");
}

#[test]
fn textured_heightfield() {
    check("textured");
}

#[test]
fn ict_face_region() {
    check("ict_face");
}

#[test]
fn makehuman_head() {
    check("makehuman_head");
}
