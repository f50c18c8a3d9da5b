//! The real heads as the retargeting networks see them, from the front with the mouth open: no
//! pixel inside the silhouette may show the background. ICT-FaceKit's face region alone
//! (`rigs/ict-face.toml`) has holes at the eyes and the open mouth, which render as the
//! background; `rigs/ict-face-mouth.toml` adds the mouth socket, gums, tongue, teeth and eyeballs
//! and must close them, as MakeHuman's head (skin plus teeth and tongue helpers) is closed.
//! Skips when `../shared/data` is missing (fails with `CI=true`).

use glam::Vec3;
use raster::visibility::NO_TRIANGLE;
use raster::{Mesh, RenderSettings, Renderer, Scene};
use std::path::{Path, PathBuf};

fn rigs_dir() -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    if root.join("../shared/data").is_dir() {
        return Some(root.join("rigs"));
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("CI=true but ../shared/data is missing");
    }
    eprintln!("skipping: ../shared/data not found");
    None
}

/// Background pixels the border's background cannot reach through 4-connected background: the
/// places where the scene behind shows through the mesh.
fn enclosed_background(covered: &[bool], size: usize) -> usize {
    let mut outside = vec![false; covered.len()];
    let mut stack: Vec<usize> = (0..size)
        .flat_map(|i| [i, (size - 1) * size + i, i * size, i * size + size - 1])
        .filter(|&p| !covered[p])
        .collect();
    while let Some(p) = stack.pop() {
        if outside[p] || covered[p] {
            continue;
        }
        outside[p] = true;
        let (x, y) = (p % size, p / size);
        if x > 0 {
            stack.push(p - 1);
        }
        if x + 1 < size {
            stack.push(p + 1);
        }
        if y > 0 {
            stack.push(p - size);
        }
        if y + 1 < size {
            stack.push(p + size);
        }
    }
    covered.iter().zip(&outside).filter(|(c, o)| !**c && !**o).count()
}

/// Enclosed background pixels of `manifest` rendered from the front at 128² with the jaw open
/// (`jawOpen` = 1) and the eyes open.
fn holes_with_open_mouth(dir: &Path, manifest: &str) -> usize {
    let rig = blendshape::Manifest::load(&dir.join(manifest)).unwrap_or_else(|e| panic!("{manifest}: {e}"));
    let mut weights = vec![0.0; rig.shape_count()];
    weights[rig.shape_index("jawOpen").expect("a jawOpen shape")] = 1.0;
    let positions = rig.evaluate(&weights).unwrap();
    let (lo, hi) = rig.bounds();
    let scene = Scene::framing(Vec3::from(lo), Vec3::from(hi), 0.5);
    let size = 128;
    let mut renderer = Renderer::new();
    renderer
        .render(&Mesh::new(&positions, rig.triangles()), &scene, &RenderSettings::new(size, size))
        .unwrap();
    let covered: Vec<bool> = renderer.visibility().iter().map(|f| f.triangle != NO_TRIANGLE).collect();
    assert!(covered.iter().filter(|&&c| c).count() > size * size / 8, "{manifest}: the head is not in view");
    enclosed_background(&covered, size)
}

#[test]
fn the_flood_fill_finds_a_ring_hole() {
    let size = 9;
    let ring: Vec<bool> = (0..size * size)
        .map(|p| {
            let (x, y) = ((p % size) as i32 - 4, (p / size) as i32 - 4);
            (2..=3).contains(&x.abs().max(y.abs()))
        })
        .collect();
    // The 3 × 3 inside of a ring two pixels thick; a ring with a gap leaks out.
    assert_eq!(enclosed_background(&ring, size), 9);
    let mut open = ring.clone();
    open[4 * size + 6] = false;
    open[4 * size + 7] = false;
    assert_eq!(enclosed_background(&open, size), 0);
}

#[test]
fn open_mouths_show_no_background_once_the_mouth_interior_is_kept() {
    let Some(dir) = rigs_dir() else { return };
    let face_only = holes_with_open_mouth(&dir, "ict-face.toml");
    // The face region alone: eyes and mouth are see-through (a test that could not fail without
    // the interior would prove nothing about it).
    assert!(face_only > 30, "ict-face shows only {face_only} enclosed background pixels");
    eprintln!("ict-face: {face_only} enclosed background pixels at 128² with the jaw open");
    assert_eq!(holes_with_open_mouth(&dir, "ict-face-mouth.toml"), 0, "ict-face-mouth");
    assert_eq!(holes_with_open_mouth(&dir, "makehuman-arkit.toml"), 0, "makehuman-arkit");
}
