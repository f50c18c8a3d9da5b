//! The tiled rasterizer (and the one-thread path without tiles) against its references: a naive
//! full scan (every pixel identical) and obvhs primary rays (same triangle on covered pixels,
//! ties aside).

use glam::Vec3;
use proptest::prelude::*;
use raster::visibility::{Fragment, NO_TRIANGLE};
use raster::{naive_visibility, ray_visibility, Camera, FovAxis, Mesh, RenderSettings, Renderer, Scene};

fn face_scene(rig: &blendshape::Rig) -> Scene {
    let (lo, hi) = rig.bounds();
    let centre = (Vec3::from(lo) + Vec3::from(hi)) * 0.5;
    Scene::new(Camera::look_at(centre + Vec3::new(2.0, 1.0, 45.0), centre, Vec3::Y, 0.5, FovAxis::Y))
}

/// The renderer's visibility with `threads` workers: tiles in parallel for two, triangles in
/// index order without tiles for one.
fn rendered_visibility(
    mesh: &Mesh,
    scene: &Scene,
    settings: &RenderSettings,
    threads: usize,
) -> Vec<Fragment> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let mut renderer = Renderer::new();
    pool.install(|| renderer.render(mesh, scene, settings)).unwrap();
    renderer.visibility().to_vec()
}

fn compare(mesh: &Mesh, scene: &Scene, settings: &RenderSettings) -> (usize, usize) {
    let naive = naive_visibility(mesh, scene, settings).unwrap();
    let tiled = rendered_visibility(mesh, scene, settings, 2);
    let in_order = rendered_visibility(mesh, scene, settings, 1);
    assert_eq!(tiled.len(), naive.len());
    for (p, ((a, b), c)) in tiled.iter().zip(&naive).zip(&in_order).enumerate() {
        let same = |x: &Fragment, y: &Fragment| x == y || (x.depth.is_nan() && y.depth.is_nan());
        assert!(same(a, b), "pixel {p}: tiled {a:?} naive {b:?}");
        assert!(same(c, b), "pixel {p}: one thread {c:?} naive {b:?}");
    }
    let rays = ray_visibility(mesh, scene, settings).unwrap();
    let (mut covered, mut ties) = (0, 0);
    for (a, hit) in tiled.iter().zip(&rays) {
        if a.triangle == NO_TRIANGLE {
            continue;
        }
        covered += 1;
        let (t, depth) = hit.expect("a rasterized pixel's ray hits the mesh");
        if t != a.triangle {
            // Ties: both triangles are at the same depth (a shared edge or vertex).
            assert!(
                (depth - a.depth).abs() <= 1e-4 * depth,
                "triangle {} vs ray {t}: {} vs {depth}",
                a.triangle,
                a.depth
            );
            ties += 1;
        }
    }
    (covered, ties)
}

#[test]
fn built_in_faces_tiled_equals_naive_and_rays() {
    for name in blendshape::procedural::BUILTIN_NAMES {
        let rig = blendshape::procedural::builtin(name).unwrap().rig;
        let scene = face_scene(&rig);
        let mesh = Mesh::new(rig.neutral(), rig.triangles());
        for size in [37, 64, 128] {
            let (covered, ties) = compare(&mesh, &scene, &RenderSettings::new(size, size));
            assert!(covered > size * size / 5, "{name} at {size}: only {covered} pixels covered");
            assert!(ties * 50 < covered, "{name} at {size}: {ties} ties of {covered}");
        }
    }
}

fn random_mesh() -> impl Strategy<Value = (Vec<[f32; 3]>, Vec<[u32; 3]>)> {
    (4usize..30).prop_flat_map(|n| {
        (
            proptest::collection::vec([-1.5f32..1.5, -1.5f32..1.5, -1.5f32..1.5], n),
            proptest::collection::vec([0..n as u32, 0..n as u32, 0..n as u32], 1..40),
        )
    })
}

proptest! {
    // A fixed seed: CI checks the same cases every run.
    #![proptest_config(ProptestConfig { rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed), ..ProptestConfig::with_cases(40) })]

    /// Random triangle soups (overlapping, intersecting, degenerate) from random viewpoints,
    /// with and without back-face culling.
    #[test]
    fn random_soups_tiled_equals_naive((positions, triangles) in random_mesh(), yaw in -3.0f32..3.0, pitch in -1.2f32..1.2, cull in any::<bool>(), size in 8usize..48) {
        let eye = Vec3::new(yaw.sin() * pitch.cos(), pitch.sin(), yaw.cos() * pitch.cos()) * 6.0;
        let scene = Scene::new(Camera::look_at(eye, Vec3::ZERO, Vec3::Y, 0.8, FovAxis::X));
        let mesh = Mesh::new(&positions, &triangles);
        let settings = RenderSettings { cull_backfaces: cull, shadows: false, ..RenderSettings::new(size, size + 5) };
        let naive = naive_visibility(&mesh, &scene, &settings).unwrap();
        prop_assert_eq!(rendered_visibility(&mesh, &scene, &settings, 2), naive);
    }
}

/// The light-space shadow grid against obvhs BVH traversal on whole frames: the built-in
/// faces and (when `../shared/data` is present) the real heads, lights from the front, the
/// sides and grazing, inside the mesh's bounds (the grid falls back to the BVH) and in the
/// animation poses: the shadow mask, and so every pixel, is identical.
#[test]
fn shadow_grid_answers_as_the_bvh() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut rigs: Vec<blendshape::Rig> = blendshape::procedural::BUILTIN_NAMES
        .iter()
        .map(|n| blendshape::procedural::builtin(n).unwrap().rig)
        .collect();
    for manifest in ["ict-face.toml", "makehuman-arkit.toml"] {
        if let Ok(rig) = blendshape::Manifest::load(&root.join("rigs").join(manifest)) {
            rigs.push(rig);
        }
    }
    let mut shadowed = 0;
    for rig in &rigs {
        let (lo, hi) = rig.bounds();
        let (lo, hi) = (Vec3::from(lo), Vec3::from(hi));
        let centre = (lo + hi) * 0.5;
        let size = (hi - lo).length();
        let names: Vec<&str> = rig.shape_names().collect();
        let pose = blendshape::ExpressionSpace::for_names(&names).sample_poses(1, 9);
        let posed = rig.evaluate(&pose).unwrap();
        for (positions, label) in [(rig.neutral().to_vec(), "neutral"), (posed, "posed")] {
            let mesh = Mesh::new(&positions, rig.triangles());
            for light in [
                Vec3::new(0.0, 0.2, 1.5),
                Vec3::new(-1.2, 0.9, 0.8),
                Vec3::new(1.5, -0.3, 0.4),
                Vec3::new(0.3, 1.5, 0.05),
                Vec3::new(0.05, 0.02, 0.1),
            ] {
                let mut scene = Scene::framing(lo, hi, 0.5);
                scene.light.position = centre + light * size;
                let grid_settings = RenderSettings::new(96, 96);
                let bvh_settings = RenderSettings { shadow_rays: raster::ShadowRays::Bvh, ..grid_settings };
                let (mut a, mut b) = (Renderer::new(), Renderer::new());
                let (fa, fb) = (
                    a.render(&mesh, &scene, &grid_settings).unwrap(),
                    b.render(&mesh, &scene, &bvh_settings).unwrap(),
                );
                let differ = a.shadow_mask().iter().zip(b.shadow_mask()).filter(|(x, y)| x != y).count();
                assert_eq!(differ, 0, "{} {label}, light {light}: {differ} pixels differ", rig.name());
                assert_eq!(fa.color, fb.color, "{} {label}, light {light}", rig.name());
                let faces_light = {
                    let mut s = grid_settings;
                    s.shadows = false;
                    let mut r = Renderer::new();
                    r.render(&mesh, &scene, &s).unwrap();
                    r.shadow_mask().iter().filter(|&&l| l).count()
                };
                shadowed += faces_light - a.shadow_mask().iter().filter(|&&l| l).count();
            }
        }
    }
    // The lights do cast shadows (pixels facing the light that the mesh blocks).
    assert!(shadowed > 2000, "only {shadowed} shadowed pixels");
}
