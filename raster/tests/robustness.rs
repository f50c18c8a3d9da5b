//! Determinism across thread counts and behaviour on bad input.

use glam::Vec3;
use raster::{Camera, FovAxis, Mesh, RenderError, RenderSettings, Renderer};
use std::path::Path;

mod common;
use common::scene_for;

fn ada() -> blendshape::Rig {
    blendshape::procedural::builtin("ada").unwrap().rig
}

#[test]
fn backward_is_bit_identical_for_one_and_two_threads() {
    let rig = ada();
    let scene = scene_for(&rig);
    let mesh = Mesh::new(rig.neutral(), rig.triangles());
    let settings = RenderSettings { supersample: 2, ..RenderSettings::new(48, 48) };
    let grad: Vec<Vec3> =
        (0..48 * 48).map(|i| Vec3::new((i % 7) as f32 - 3.0, 0.5, ((i * 13) % 11) as f32 * 0.1)).collect();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut r = Renderer::new();
            let (frame, tape) = r.render_differentiable(&mesh, &scene, &settings).unwrap();
            (frame, tape.backward(&mesh, &grad).unwrap())
        })
    };
    let (frame1, grad1) = run(1);
    let (frame2, grad2) = run(2);
    assert_eq!(frame1, frame2);
    let bits = |g: &raster::Gradients| g.positions.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&grad1), bits(&grad2));
    assert_eq!(
        grad1.light_position.to_array().map(f32::to_bits),
        grad2.light_position.to_array().map(f32::to_bits)
    );
    assert!(grad1.positions.iter().flatten().any(|&v| v != 0.0));
}

#[test]
fn shadows_darken_and_supersampling_antialiases() {
    let rig = ada();
    let mut scene = scene_for(&rig);
    // Light from the side: the nose shadows the cheek.
    let (lo, hi) = rig.bounds();
    let centre = (Vec3::from(lo) + Vec3::from(hi)) * 0.5;
    scene.light.position = centre + Vec3::new(40.0, 5.0, 12.0);
    let mesh = Mesh::new(rig.neutral(), rig.triangles());
    let mut r = Renderer::new();
    let lit =
        r.render(&mesh, &scene, &RenderSettings { shadows: false, ..RenderSettings::new(64, 64) }).unwrap();
    let shadowed = r.render(&mesh, &scene, &RenderSettings::new(64, 64)).unwrap();
    let darker = lit.color.iter().zip(&shadowed.color).filter(|(a, b)| b.x < a.x - 1e-3).count();
    let brighter = lit.color.iter().zip(&shadowed.color).filter(|(a, b)| b.x > a.x + 1e-6).count();
    assert!(darker > 20, "{darker} shadowed pixels");
    assert_eq!(brighter, 0);
    let smooth =
        r.render(&mesh, &scene, &RenderSettings { supersample: 3, ..RenderSettings::new(64, 64) }).unwrap();
    let partial = smooth.alpha.iter().filter(|&&a| a > 0.0 && a < 1.0).count();
    assert!(partial > 50, "{partial} edge pixels");
    assert!(shadowed.alpha.iter().all(|&a| a == 0.0 || a == 1.0));
}

#[test]
fn bad_input_is_an_error_or_a_defined_image() {
    let rig = ada();
    let scene = scene_for(&rig);
    let mut r = Renderer::new();
    let settings = RenderSettings::new(32, 32);
    // NaN vertex.
    let mut bad = rig.neutral().to_vec();
    bad[7][1] = f32::NAN;
    assert_eq!(
        r.render(&Mesh::new(&bad, rig.triangles()), &scene, &settings),
        Err(RenderError::NonFiniteVertex(7))
    );
    // Out-of-range index.
    let tris = [[0, 1, 99_999]];
    assert!(matches!(
        r.render(&Mesh::new(rig.neutral(), &tris), &scene, &settings),
        Err(RenderError::TriangleIndex { .. })
    ));
    // Zero-size image.
    let zero = RenderSettings::new(0, 32);
    assert!(matches!(
        r.render(&Mesh::new(rig.neutral(), rig.triangles()), &scene, &zero),
        Err(RenderError::EmptyImage { .. })
    ));
    // Sizes past the limits are refused before anything is allocated.
    for (w, h, ss) in [(100_000, 32, 1), (32, 32, 3000), (8192, 8192, 2)] {
        let huge = RenderSettings { supersample: ss, ..RenderSettings::new(w, h) };
        let err = r.render(&Mesh::new(rig.neutral(), rig.triangles()), &scene, &huge).unwrap_err();
        assert!(matches!(err, RenderError::ImageTooLarge { .. }), "{err}");
        assert!(err.to_string().contains(&raster::MAX_IMAGE_SIDE.to_string()), "{err}");
    }
    // Empty mesh: the background.
    let empty = r.render(&Mesh::new(&[], &[]), &scene, &settings).unwrap();
    assert!(empty.color.iter().all(|c| *c == scene.background) && empty.alpha.iter().all(|&a| a == 0.0));
    // Degenerate triangles draw nothing.
    let flat = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]];
    let one = [[0, 1, 2]];
    let frame = r.render(&Mesh::new(&flat, &one), &scene, &settings).unwrap();
    assert!(frame.alpha.iter().all(|&a| a == 0.0));
    // Camera inside the mesh: triangles behind or crossing the near plane are dropped.
    let (lo, hi) = rig.bounds();
    let inside = (Vec3::from(lo) + Vec3::from(hi)) * 0.5;
    let mut scene_inside = scene.clone();
    scene_inside.camera = Camera::look_at(inside, inside + Vec3::Z, Vec3::Y, 1.2, FovAxis::Y);
    let frame = r.render(&Mesh::new(rig.neutral(), rig.triangles()), &scene_inside, &settings).unwrap();
    assert!(frame.color.iter().all(|c| c.is_finite()));
    // A NaN camera.
    let mut broken = scene.clone();
    broken.camera.fov = f32::NAN;
    assert!(matches!(
        r.render(&Mesh::new(rig.neutral(), rig.triangles()), &broken, &settings),
        Err(RenderError::Camera(_))
    ));
    // Backward of another mesh than the tape's (moved vertices, other triangles, fewer
    // vertices), and with a wrong gradient size.
    let neutral = Mesh::new(rig.neutral(), rig.triangles());
    let (_, tape) = r.render_differentiable(&neutral, &scene, &settings).unwrap();
    let mut moved = rig.neutral().to_vec();
    moved[100][1] += 1e-4;
    let mut flipped = rig.triangles().to_vec();
    flipped[7].swap(0, 1);
    for (mesh, needle) in [
        (Mesh::new(&moved, rig.triangles()), "vertex 100"),
        (Mesh::new(rig.neutral(), &flipped), "other triangles"),
        (Mesh::new(&rig.neutral()[..10], &rig.triangles()[..0]), "has 10 and 0"),
    ] {
        match tape.backward(&mesh, &vec![Vec3::ONE; 32 * 32]) {
            Err(RenderError::TapeMismatch(why)) => assert!(why.contains(needle), "{why}"),
            other => panic!("expected a tape mismatch ({needle}), got {other:?}"),
        }
    }
    assert!(matches!(tape.backward(&neutral, &[Vec3::ONE; 3]), Err(RenderError::GradientSize { .. })));
    // A later render does not change what an earlier tape differentiates.
    let grad = vec![Vec3::new(0.2, -0.1, 0.4); 32 * 32];
    let before = tape.backward(&neutral, &grad).unwrap();
    r.render(&Mesh::new(&moved, rig.triangles()), &scene, &settings).unwrap();
    assert_eq!(tape.backward(&neutral, &grad).unwrap(), before);
    r.recycle(tape);
    // A texture without UVs.
    let mut textured = scene.clone();
    textured.texture = Some(raster::Texture::new(1, 1, vec![Vec3::ONE]).unwrap());
    assert!(matches!(
        r.render(&Mesh::new(rig.neutral(), rig.triangles()), &textured, &settings),
        Err(RenderError::Uv(_))
    ));
}

#[test]
fn params_round_trip_and_jitter_is_seeded() {
    let rig = ada();
    let mut scene = scene_for(&rig);
    let p = raster::RenderParams::from_scene(&scene);
    assert_eq!(raster::RenderParams::from_array(p.to_array()), p);
    let target = Vec3::ZERO;
    let a = p.jittered(target, &raster::Jitter::default(), 9, 3);
    assert_eq!(a, p.jittered(target, &raster::Jitter::default(), 9, 3));
    assert_ne!(a, p.jittered(target, &raster::Jitter::default(), 9, 4));
    a.apply(&mut scene);
    assert_eq!(
        raster::RenderParams::from_scene(&scene).to_array().map(|v| (v * 1e4).round()),
        a.to_array().map(|v| (v * 1e4).round())
    );
    // The jittered camera still looks at the target, from the same distance.
    let cam = Camera::from_matrix(a.camera, 0.5, FovAxis::Y);
    let original = Camera::from_matrix(p.camera, 0.5, FovAxis::Y);
    assert!((cam.position().length() - original.position().length()).abs() < 1e-3);
    let forward = cam.rotation.row(2);
    assert!(forward.dot(-cam.position().normalize()) > 0.9999);
}

#[test]
fn png_and_exr_round_trip() {
    let rig = ada();
    let scene = scene_for(&rig);
    let frame = Renderer::new()
        .render(&Mesh::new(rig.neutral(), rig.triangles()), &scene, &RenderSettings::new(24, 20))
        .unwrap();
    let dir = std::env::temp_dir().join(format!("raster-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exr_path = dir.join("frame.exr");
    raster::write_exr(&frame, &exr_path).unwrap();
    let image = exr::prelude::read_first_rgba_layer_from_file(
        &exr_path,
        |size, _| vec![[0.0f32; 4]; size.width() * size.height()],
        |pixels, pos, (r, g, b, a): (f32, f32, f32, f32)| pixels[pos.y() * 24 + pos.x()] = [r, g, b, a],
    )
    .unwrap();
    let pixels = &image.layer_data.channel_data.pixels;
    for (p, (c, a)) in pixels.iter().zip(frame.color.iter().zip(&frame.alpha)) {
        assert_eq!(*p, [c.x, c.y, c.z, *a], "EXR stores linear floats exactly");
    }
    let png_path = dir.join("frame.png");
    raster::write_png(&frame, &png_path, raster::ColorEncoding::Linear).unwrap();
    let png = image::open(&png_path).unwrap().to_rgba8();
    assert_eq!((png.width(), png.height()), (24, 20));
    for (p, (c, a)) in png.pixels().zip(frame.color.iter().zip(&frame.alpha)) {
        assert_eq!(p.0[0], (c.x.clamp(0.0, 1.0) * 255.0).round() as u8);
        assert_eq!(p.0[3], (a * 255.0).round() as u8);
    }
    // No temp files left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
    assert!(matches!(
        raster::write_png(&frame, Path::new("/nonexistent/dir/x.png"), raster::ColorEncoding::Srgb),
        Err(RenderError::Write { .. })
    ));
}
