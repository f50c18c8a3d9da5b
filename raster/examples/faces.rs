//! Renders the built-in faces, the ICT-FaceKit face region and the MakeHuman head (when
//! `../shared/data` is present) with shadows and a UV-grid texture, to `out/raster-examples/`.
//!
//! `cargo run --release -p raster --example faces [-- SIZE]`

use blendshape::{Manifest, Rig};
use glam::Vec3;
use raster::{write_png, ColorEncoding, Mesh, RenderSettings, Renderer, Scene, Texture, UvLayout, UvOrigin};
use std::path::Path;

fn framed_scene(rig: &Rig) -> Scene {
    let (lo, hi) = rig.bounds();
    Scene::framing(Vec3::from(lo), Vec3::from(hi), 0.5)
}

/// A UV grid: dark lines every 1/16, tinted by u and v.
fn uv_grid(size: usize) -> Texture {
    let texels = (0..size * size)
        .map(|i| {
            let (x, y) = (i % size, i / size);
            let line = x % (size / 16) == 0 || y % (size / 16) == 0;
            let base =
                Vec3::new(0.9, 0.75 + 0.2 * x as f32 / size as f32, 0.7 + 0.25 * y as f32 / size as f32);
            if line {
                base * 0.35
            } else {
                base
            }
        })
        .collect();
    Texture::new(size, size, texels).unwrap()
}

fn render(rig: &Rig, weights: &[f32], size: usize, textured: bool, out: &Path) {
    let positions = rig.evaluate(weights).unwrap();
    let mut mesh = Mesh::new(&positions, rig.triangles());
    let mut scene = framed_scene(rig);
    if let (true, Some(uvs)) = (textured, rig.uvs()) {
        mesh.uvs = Some(UvLayout::PerCorner { coords: &uvs.coords, triangles: &uvs.triangles });
        mesh.uv_origin = UvOrigin::Bottom;
        scene.texture = Some(uv_grid(256));
    }
    let settings = RenderSettings { supersample: 2, ..RenderSettings::new(size, size) };
    let frame = Renderer::new().render(&mesh, &scene, &settings).unwrap();
    write_png(&frame, out, ColorEncoding::Srgb).unwrap();
    println!("wrote {}", out.display());
}

fn main() {
    let size: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let out = Path::new("out/raster-examples");
    std::fs::create_dir_all(out).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut rigs: Vec<(Rig, &str)> = blendshape::procedural::BUILTIN_NAMES
        .iter()
        .map(|n| (blendshape::procedural::builtin(n).unwrap().rig, "jawOpen|mouth-open"))
        .collect();
    for manifest in ["ict-face.toml", "makehuman-arkit.toml"] {
        match Manifest::load(&root.join("rigs").join(manifest)) {
            Ok(rig) => rigs.push((rig, "jawOpen")),
            Err(e) => eprintln!("skipping {manifest}: {e}"),
        }
    }
    for (rig, expression) in &rigs {
        let neutral = vec![0.0; rig.shape_count()];
        render(rig, &neutral, size, false, &out.join(format!("{}-neutral.png", rig.name())));
        render(rig, &neutral, size, true, &out.join(format!("{}-textured.png", rig.name())));
        let mut w = neutral.clone();
        for name in expression.split('|') {
            if let Some(k) = rig.shape_index(name) {
                w[k] = 0.7;
            }
        }
        if let Some(k) =
            rig.shape_names().position(|n| n.to_lowercase().contains("smile") || n.contains("corner-puller"))
        {
            w[k] = 1.0;
        }
        render(rig, &w, size, false, &out.join(format!("{}-expression.png", rig.name())));
    }
}
