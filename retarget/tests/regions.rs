//! Regions found from the rigs themselves (issue #18's first step).

use blendshape::{Delta, Rig, Shape};
use retarget::regions::{find_regions, pair_regions, write_regions_picture, FacialPart, Region};
use retarget::view::View;

fn shape(rig: &Rig, name: &str) -> usize {
    rig.shape_names().position(|n| n == name).unwrap_or_else(|| panic!("{} has no {name}", rig.name()))
}

fn region_of(regions: &[Region], shape: usize) -> usize {
    regions.iter().position(|r| r.shapes.contains(&shape)).expect("every moving shape has a region")
}

/// `rig` mirrored left to right (x → −x, triangles turned to keep their facing).
fn mirrored(rig: &Rig) -> Rig {
    let flip = |p: &[f32; 3]| [-p[0], p[1], p[2]];
    let neutral = rig.neutral().iter().map(flip).collect();
    let triangles = rig.triangles().iter().map(|t| [t[0], t[2], t[1]]).collect();
    let shapes = rig
        .shapes()
        .iter()
        .map(|s| {
            let delta = match &s.delta {
                Delta::Dense(d) => Delta::Dense(d.iter().map(flip).collect()),
                Delta::Sparse { indices, offsets } => {
                    Delta::Sparse { indices: indices.clone(), offsets: offsets.iter().map(flip).collect() }
                }
            };
            Shape { name: s.name.clone(), delta }
        })
        .collect();
    Rig::new(format!("{}-mirrored", rig.name()), neutral, triangles, shapes).unwrap()
}

#[test]
fn the_mouth_region_holds_the_jaw_and_the_eyes_are_apart() {
    let ada = blendshape::procedural::builtin("ada").unwrap().rig;
    let view = View::new(64, true);
    let regions = find_regions(&ada, &view, 3).unwrap();
    assert_eq!(regions.len(), 3);
    let jaw = shape(&ada, "jawOpen");
    let mouth = region_of(&regions, jaw);
    let (left, right) =
        (region_of(&regions, shape(&ada, "eyeBlinkLeft")), region_of(&regions, shape(&ada, "eyeBlinkRight")));
    assert!(left != right && left != mouth && right != mouth, "{regions:?}");
    // The mouth region is below both eyes' (y grows downwards).
    assert!(regions[mouth].centre[1] > regions[left].centre[1].max(regions[right].centre[1]));
    // Found again by layout alone: the face's left eye lies on the image's right.
    let part = |name: &str| name.parse::<FacialPart>().unwrap().find(&regions).unwrap();
    assert_eq!([part("mouth"), part("left-eye"), part("right-eye")], [mouth, left, right]);
    assert!("nose".parse::<FacialPart>().is_err() && FacialPart::Mouth.find(&regions[..2]).is_err());
    // One spelling everywhere: the command line's, the printed one and the bundle's.
    for (part, name) in FacialPart::NAMES {
        assert_eq!((name.parse::<FacialPart>().unwrap(), part.to_string()), (part, name.to_string()));
        let json = serde_json::to_string(&part).unwrap();
        assert_eq!(
            (json.as_str(), serde_json::from_str::<FacialPart>(&json).unwrap()),
            (&*format!("\"{name}\""), part)
        );
    }
    let err = serde_json::from_str::<FacialPart>("\"nose\"").unwrap_err().to_string();
    assert!(err.contains("nose") && err.contains("mouth"), "{err}");
    // Every vertex the jaw moves projects into the mouth region's box, at rest and fully open.
    let on_rig = view.on(&ada);
    let scene = on_rig.scene(None);
    let projector = scene.camera.projector(raster::ImagePlane::full(1, 1));
    let place = |p: [f32; 3]| scene.model.position + scene.model.scale * glam::Vec3::from(p);
    let open = ada
        .evaluate(&{
            let mut w = vec![0.0; ada.shape_count()];
            w[jaw] = 1.0;
            w
        })
        .unwrap();
    // The jaw's moving vertices: those it moves by a tenth of its largest displacement or more.
    let displacement = |v: usize| (glam::Vec3::from(ada.neutral()[v]) - glam::Vec3::from(open[v])).length();
    let largest = (0..ada.vertex_count()).map(displacement).fold(0.0f32, f32::max);
    let moved: Vec<usize> = (0..ada.vertex_count()).filter(|&v| displacement(v) >= 0.1 * largest).collect();
    assert!(moved.len() > 20, "the jaw moves {} vertices", moved.len());
    for &v in &moved {
        for p in [ada.neutral()[v], open[v]] {
            let s = projector.project(place(p));
            assert!(
                regions[mouth].contains(s.x, s.y),
                "vertex {v} at {s} outside {:?}",
                regions[mouth].bounds
            );
        }
    }
    // Boxes are squares inside the frame; the same rig gives the same regions.
    for r in &regions {
        let [x0, y0, x1, y1] = r.bounds;
        assert!(0.0 <= x0 && x0 < x1 && x1 <= 1.0 && 0.0 <= y0 && y0 < y1 && y1 <= 1.0, "{r:?}");
        assert!(((x1 - x0) - (y1 - y0)).abs() < 1e-5, "{r:?}");
    }
    assert_eq!(find_regions(&ada, &view, 3).unwrap(), regions);
    assert!(find_regions(&ada, &view, 0).is_err() && find_regions(&ada, &view, 7).is_err());
}

#[test]
fn regions_pair_by_layout_not_by_name() {
    let ada = blendshape::procedural::builtin("ada").unwrap().rig;
    let mirror = mirrored(&ada);
    let view = View::new(64, true);
    let (a, b) = (find_regions(&ada, &view, 3).unwrap(), find_regions(&mirror, &view, 3).unwrap());
    let pairs = pair_regions(&a, &b).unwrap();
    // In the mirror the shape named for the left eye moves the eye on the other side of the
    // image: the region that sits where ada's left-eye region sits holds the mirror's *right* eye.
    let left = region_of(&a, shape(&ada, "eyeBlinkLeft"));
    assert_eq!(pairs[left], region_of(&b, shape(&mirror, "eyeBlinkRight")), "{a:?}\n{b:?}");
    let right = region_of(&a, shape(&ada, "eyeBlinkRight"));
    assert_eq!(pairs[right], region_of(&b, shape(&mirror, "eyeBlinkLeft")));
    let jaw = shape(&ada, "jawOpen");
    assert_eq!(pairs[region_of(&a, jaw)], region_of(&b, jaw));
    // Another rig, with other proportions and bilateral shapes, pairs by side too.
    let ben = blendshape::procedural::builtin("ben").unwrap().rig;
    let c = find_regions(&ben, &view, 3).unwrap();
    let to_ben = pair_regions(&a, &c).unwrap();
    // Each rig's layout about its regions' mean centre: upper regions by side, the lower one.
    let layout = |regions: &[Region], r: usize| {
        let n = regions.len() as f32;
        let mean = |k: usize| regions.iter().map(|r| r.centre[k]).sum::<f32>() / n;
        let upper = regions[r].centre[1] < mean(1);
        (upper, upper && regions[r].centre[0] < mean(0))
    };
    for (i, &j) in to_ben.iter().enumerate() {
        assert_eq!(layout(&a, i), layout(&c, j), "{a:?}\n{c:?}");
    }
    assert_eq!((0..3).map(|i| layout(&a, i)).collect::<std::collections::HashSet<_>>().len(), 3);
    // ben's blink is one shape for both eyes: it belongs to both eye regions.
    let blink = shape(&ben, "eyeBlink");
    assert_eq!(c.iter().filter(|r| r.shapes.contains(&blink)).count(), 2, "{c:?}");
    assert!(pair_regions(&a, &c[..2]).is_err());
    let path = std::env::temp_dir().join(format!("faceretarget-regions-{}.png", std::process::id()));
    write_regions_picture([&ada, &mirror], [&a, &b], &pairs, &view, &path).unwrap();
    let picture = image::open(&path).unwrap();
    assert_eq!((picture.width(), picture.height()), (512, 256));
    let _ = std::fs::remove_file(path);
}

#[test]
fn a_regions_patch_is_the_larger_views_pixels_in_its_box() {
    let ada = blendshape::procedural::builtin("ada").unwrap().rig;
    let view = View::new(64, true);
    let regions = find_regions(&ada, &view, 3).unwrap();
    let mut weights = vec![0.0; ada.shape_count()];
    weights[shape(&ada, "jawOpen")] = 0.7;
    weights[shape(&ada, "eyeBlinkLeft")] = 0.5;
    let mut renderer = raster::Renderer::new();
    for region in &regions {
        let patch_view = region.view(&view, 48);
        let crop = raster::Crop::covering(region.bounds, 1.0, 48, 48).unwrap();
        assert_eq!(patch_view.on(&ada).settings().crop, Some(crop));
        // The whole frame at the crop's size, in the same view: the patch is its window.
        let large = View { size: crop.full_width, ..view };
        let full = large.on(&ada).render(&mut renderer, &weights, None).unwrap();
        let patch = patch_view.on(&ada).render(&mut renderer, &weights, None).unwrap();
        assert_eq!(patch.len(), 48 * 48 * 3);
        let side = crop.full_width as i64;
        let mut differing = 0;
        for y in 0..48i64 {
            for x in 0..48i64 {
                let (fx, fy) = (x + crop.x, y + crop.y);
                if (0..side).contains(&fx) && (0..side).contains(&fy) {
                    let (p, f) = (((y * 48 + x) * 3) as usize, ((fy * side + fx) * 3) as usize);
                    differing += (patch[p..p + 3] != full[f..f + 3]) as usize;
                }
            }
        }
        assert_eq!(differing, 0, "{region:?}: {crop:?}");
        // The box is inside the patch, which is the larger frame as the box allows.
        let [x0, y0, x1, y1] = region.bounds;
        let px = |v: f32| v * side as f32;
        assert!(px(x0) >= crop.x as f32 - 1.0 && px(x1) <= (crop.x + 48) as f32 + 1.0, "{region:?} {crop:?}");
        assert!(px(y0) >= crop.y as f32 - 1.0 && px(y1) <= (crop.y + 48) as f32 + 1.0, "{region:?} {crop:?}");
        assert!(crop.full_width > 64, "a region is smaller than the frame: {crop:?}");
        // The patch view's text names its window and reads back.
        let text = patch_view.to_string();
        assert!(text.contains("window"), "{text}");
        assert_eq!(text.parse::<View>().unwrap(), patch_view);
    }
}

#[test]
fn matched_boxes_show_the_same_part_of_each_face() {
    let (ada, ben) = (
        blendshape::procedural::builtin("ada").unwrap().rig,
        blendshape::procedural::builtin("ben").unwrap().rig,
    );
    let view = View::new(64, true);
    let (a, b) = (find_regions(&ada, &view, 3).unwrap(), find_regions(&ben, &view, 3).unwrap());
    let pairs = pair_regions(&a, &b).unwrap();
    let (boxes_a, boxes_b) = retarget::regions::matched_boxes(&a, &b, &pairs).unwrap();
    let spread = |regions: &[Region]| {
        let n = regions.len() as f32;
        let mean = |k: usize| regions.iter().map(|r| r.centre[k]).sum::<f32>() / n;
        (regions
            .iter()
            .map(|r| (r.centre[0] - mean(0)).powi(2) + (r.centre[1] - mean(1)).powi(2))
            .sum::<f32>()
            / n)
            .sqrt()
    };
    let ratio = spread(&b) / spread(&a);
    for (i, &j) in pairs.iter().enumerate() {
        let (ba, bb) = (boxes_a[i], boxes_b[j]);
        // Square, centred on the region's change, holding the region's own box.
        for (bx, r) in [(ba, &a[i]), (bb, &b[j])] {
            assert!(((bx[2] - bx[0]) - (bx[3] - bx[1])).abs() < 1e-5, "{bx:?}");
            assert!(
                ((bx[0] + bx[2]) * 0.5 - r.centre[0]).abs() < 1e-5
                    && ((bx[1] + bx[3]) * 0.5 - r.centre[1]).abs() < 1e-5
            );
            let [x0, y0, x1, y1] = r.bounds;
            assert!(
                bx[0] <= x0 + 1e-6 && bx[1] <= y0 + 1e-6 && bx[2] >= x1 - 1e-6 && bx[3] >= y1 - 1e-6,
                "{bx:?} {r:?}"
            );
        }
        // One size relative to each face.
        assert!(((bb[2] - bb[0]) / (ba[2] - ba[0]) - ratio).abs() < 1e-4, "{ba:?} {bb:?} {ratio}");
    }
    assert!(retarget::regions::matched_boxes(&a, &b, &pairs[..2]).is_err());
}
