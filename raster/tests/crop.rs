//! The crop camera: a window of a larger virtual frame, rendered directly, is that frame's
//! pixels inside the window — forward bit for bit, backward to rounding.

use glam::Vec3;
use raster::{Crop, Mesh, RenderSettings, Renderer};

mod common;
use common::scene_for;

fn ada_expression() -> (blendshape::Rig, Vec<[f32; 3]>) {
    let rig = blendshape::procedural::builtin("ada").unwrap().rig;
    let mut weights = vec![0.0; rig.shape_count()];
    for (i, w) in weights.iter_mut().enumerate() {
        *w = [0.8, 0.0, 0.4][i % 3];
    }
    let posed = rig.evaluate(&weights).unwrap();
    (rig, posed)
}

/// The window `[x, x + w) × [y, y + h)` of a frame, pixels outside the frame as background.
fn window<T: Copy>(
    full: &[T],
    full_width: usize,
    full_height: usize,
    crop: (i64, i64, usize, usize),
    background: T,
) -> Vec<T> {
    let (x0, y0, w, h) = crop;
    let mut out = Vec::with_capacity(w * h);
    for y in y0..y0 + h as i64 {
        for x in x0..x0 + w as i64 {
            let inside = (0..full_width as i64).contains(&x) && (0..full_height as i64).contains(&y);
            out.push(if inside { full[y as usize * full_width + x as usize] } else { background });
        }
    }
    out
}

#[test]
fn a_crop_at_zoom_s_is_the_s_times_larger_frame_inside_its_window() {
    let (rig, posed) = ada_expression();
    let scene = scene_for(&rig);
    let mesh = Mesh::new(&posed, rig.triangles());
    let mut renderer = Renderer::new();
    let base = 40;
    let mut compared = 0;
    // (zoom, window size, window corner, supersampling): windows over the mouth and an eye, a
    // non-square one, one reaching past the frame's edge, and supersampled ones.
    for (zoom, (w, h), (x, y), supersample) in [
        (3, (40, 40), (35, 70), 1),
        (3, (40, 40), (20, 25), 2),
        (2, (48, 24), (16, 50), 1),
        (4, (64, 64), (-20, 60), 1),
        (5, (37, 29), (71, 93), 2),
    ] {
        let full = base * zoom;
        let large = RenderSettings { supersample, ..RenderSettings::new(full, full) };
        let big = renderer.render(&mesh, &scene, &large).unwrap();
        let crop = Crop { full_width: full, full_height: full, x, y };
        let settings = RenderSettings { supersample, crop: Some(crop), ..RenderSettings::new(w, h) };
        let patch = renderer.render(&mesh, &scene, &settings).unwrap();
        assert_eq!((patch.width, patch.height), (w, h));
        let expected = window(&big.color, full, full, (x, y, w, h), scene.background);
        let differing = patch.color.iter().zip(&expected).filter(|(a, b)| a != b).count();
        assert_eq!(differing, 0, "zoom {zoom}, {w}×{h} at ({x}, {y}): {differing} pixels differ");
        assert_eq!(patch.alpha, window(&big.alpha, full, full, (x, y, w, h), 0.0), "zoom {zoom}");
        let covered = patch.alpha.iter().filter(|&&a| a > 0.0).count();
        assert!(covered > w * h / 10, "zoom {zoom}: the window shows the face ({covered} pixels)");
        compared += w * h;
    }
    assert!(compared > 9_000, "{compared} pixels compared");
}

#[test]
fn a_crops_gradients_are_the_larger_frames_with_the_loss_inside_the_window() {
    let (rig, posed) = ada_expression();
    let scene = scene_for(&rig);
    let mesh = Mesh::new(&posed, rig.triangles());
    let mut renderer = Renderer::new();
    let (full, (x, y), (w, h)) = (96, (30i64, 50i64), (32usize, 24usize));
    let (big, big_tape) =
        renderer.render_differentiable(&mesh, &scene, &RenderSettings::new(full, full)).unwrap();
    let settings = RenderSettings {
        crop: Some(Crop { full_width: full, full_height: full, x, y }),
        ..RenderSettings::new(w, h)
    };
    let (patch, tape) = renderer.render_differentiable(&mesh, &scene, &settings).unwrap();
    // L = Σ g · I over the window, g varying per pixel and channel.
    let g = |i: usize, j: usize| {
        Vec3::new(((i * 7 + j * 3) % 11) as f32 - 5.0, 0.5, ((i + 2 * j) % 5) as f32 * 0.3)
    };
    let patch_grad: Vec<Vec3> = (0..w * h).map(|p| g(p % w, p / w)).collect();
    let mut big_grad = vec![Vec3::ZERO; full * full];
    for j in 0..h {
        for i in 0..w {
            big_grad[(j + y as usize) * full + i + x as usize] = g(i, j);
        }
    }
    assert_eq!(patch.color, window(&big.color, full, full, (x, y, w, h), scene.background));
    let a = tape.backward(&mesh, &patch_grad).unwrap();
    let b = big_tape.backward(&mesh, &big_grad).unwrap();
    let scale = b.positions.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.0);
    let moved = b.positions.iter().filter(|p| p.iter().any(|v| *v != 0.0)).count();
    assert!(moved > 20, "{moved} vertices receive a gradient");
    for (v, (pa, pb)) in a.positions.iter().zip(&b.positions).enumerate() {
        for k in 0..3 {
            assert!((pa[k] - pb[k]).abs() <= 1e-5 * scale, "vertex {v}[{k}]: {} against {}", pa[k], pb[k]);
        }
    }
    assert!(
        (a.light_position - b.light_position).abs().max_element()
            <= 1e-4 * b.light_position.abs().max_element().max(1.0)
    );
}

#[test]
fn covering_fits_the_box_and_bad_crops_are_refused() {
    // A box of a quarter of the frame's width and a fifth of its height, drawn at 64²: the full
    // frame is as large as the box allows (its wider side, 64 / 0.25 = 256 pixels) and the box
    // is inside the window.
    let crop = Crop::covering([0.3, 0.55, 0.55, 0.75], 1.0, 64, 64).unwrap();
    assert_eq!((crop.full_width, crop.full_height), (256, 256));
    let inside = |lo: f32, hi: f32, start: i64, full: usize| {
        lo * full as f32 >= start as f32 - 0.5 && hi * full as f32 <= (start + 64) as f32 + 0.5
    };
    assert!(inside(0.3, 0.55, crop.x, 256) && inside(0.55, 0.75, crop.y, 256), "{crop:?}");
    assert!(Crop::covering([0.5, 0.5, 0.5, 0.6], 1.0, 64, 64).is_err());
    assert!(Crop::covering([0.1, f32::NAN, 0.5, 0.6], 1.0, 64, 64).is_err());
    let (rig, posed) = ada_expression();
    let scene = scene_for(&rig);
    let mesh = Mesh::new(&posed, rig.triangles());
    for crop in [
        Crop { full_width: 0, full_height: 64, x: 0, y: 0 },
        Crop { full_width: Crop::MAX_SIDE + 1, full_height: 64, x: 0, y: 0 },
        Crop { full_width: 64, full_height: 64, x: -(Crop::MAX_SIDE as i64) - 1, y: 0 },
    ] {
        let settings = RenderSettings { crop: Some(crop), ..RenderSettings::new(16, 16) };
        let err = Renderer::new().render(&mesh, &scene, &settings).unwrap_err();
        assert!(err.to_string().contains("crop"), "{err}");
    }
}
