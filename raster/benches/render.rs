//! Forward (shadows through the light-space grid, through the BVH, and none) and backward at 64², 128² and 256² on the ICT face region
//! and the MakeHuman head (when `../shared/data` is present) and the built-in `ada`, on one
//! thread, each iteration on the next of 16 animation frames so the BVH refit is real work. The
//! timing loop runs on the one-thread pool's worker, so no iteration pays a hop between threads
//! (waking a sleeping worker costs ~0.3 ms at 128², more than some stages).
//!
//! `cargo bench -p raster --bench render`

use blendshape::{ExpressionSpace, Manifest, Rig};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use glam::Vec3;
use raster::{Mesh, RenderSettings, Renderer, Scene, ShadowRays};
use std::path::Path;

fn rigs() -> Vec<Rig> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut rigs = vec![blendshape::procedural::builtin("ada").unwrap().rig];
    for manifest in ["ict-face.toml", "makehuman-arkit.toml"] {
        match Manifest::load(&root.join("rigs").join(manifest)) {
            Ok(rig) => rigs.push(rig),
            Err(e) => eprintln!("skipping {manifest}: {e}"),
        }
    }
    rigs
}

fn framed_scene(rig: &Rig) -> Scene {
    let (lo, hi) = rig.bounds();
    Scene::framing(Vec3::from(lo), Vec3::from(hi), 0.5)
}

fn bench(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    for rig in rigs() {
        let names: Vec<&str> = rig.shape_names().collect();
        let animation =
            ExpressionSpace::for_names(&names).sample_animation(16 * 8, 30.0, Default::default(), 5).unwrap();
        let frames: Vec<Vec<[f32; 3]>> =
            (0..16).map(|f| rig.evaluate(animation.frame(f * 8)).unwrap()).collect();
        let scene = framed_scene(&rig);
        let mut group = c.benchmark_group(format!(
            "{} ({} v, {} tris)",
            rig.name(),
            rig.vertex_count(),
            rig.triangles().len()
        ));
        group.throughput(Throughput::Elements(1));
        for size in [64usize, 128, 256] {
            for (shadows, rays, name) in [
                (true, ShadowRays::LightGrid, "shadows"),
                (true, ShadowRays::Bvh, "shadows (BVH)"),
                (false, ShadowRays::LightGrid, "no shadows"),
            ] {
                let settings =
                    RenderSettings { shadows, shadow_rays: rays, ..RenderSettings::new(size, size) };
                let mut renderer = Renderer::new();
                let mut f = 0;
                let label = format!("forward {size}² {name}");
                group.bench_function(label, |b| {
                    pool.install(|| {
                        b.iter(|| {
                            f = (f + 1) % frames.len();
                            renderer
                                .render(&Mesh::new(&frames[f], rig.triangles()), &scene, &settings)
                                .unwrap()
                        })
                    })
                });
            }
            let settings = RenderSettings::new(size, size);
            let grad = vec![Vec3::new(0.3, -0.2, 0.1); size * size];
            let mut renderer = Renderer::new();
            let mut f = 0;
            group.bench_function(format!("forward+backward {size}² shadows"), |b| {
                pool.install(|| {
                    b.iter(|| {
                        f = (f + 1) % frames.len();
                        let mesh = Mesh::new(&frames[f], rig.triangles());
                        let (_, tape) = renderer.render_differentiable(&mesh, &scene, &settings).unwrap();
                        let grads = tape.backward(&mesh, &grad).unwrap();
                        renderer.recycle(tape);
                        grads
                    })
                })
            });
        }
        group.finish();
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(400)).measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
