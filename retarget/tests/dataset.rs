//! Datasets: format, determinism, resuming after an interruption, and mismatches.

use retarget::dataset::{build, Dataset, DatasetSpec, FrameSource};
use retarget::view::{ImageEncoding, View};
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-data-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn spec(seed: u64) -> DatasetSpec {
    DatasetSpec { frames: 70, seed, view: View::new(24, true).with_jitter(Default::default()) }
}

fn read_all(dir: &std::path::Path) -> Vec<Vec<u8>> {
    ["images.u8", "weights.f32", "params.f32"].iter().map(|f| std::fs::read(dir.join(f)).unwrap()).collect()
}

#[test]
fn datasets_are_valid_deterministic_and_resumable() {
    let ada = blendshape::procedural::builtin("ada").unwrap();
    let space = ada.expression_space();
    let source = FrameSource::Sampled(space.clone());
    let a = temp_dir("a");
    let mut calls = Vec::new();
    let manifest =
        build(&ada.rig, &source, &spec(5), &a, None, |done, total| calls.push((done, total))).unwrap();
    assert_eq!(manifest.frames_done, 70);
    assert_eq!(calls.last(), Some(&(70, 70)));
    let data = Dataset::open(&a).unwrap();
    data.check_rig(&ada.rig).unwrap();
    let mut distinct_images = std::collections::HashSet::new();
    for i in 0..70 {
        let w = data.weights(i).unwrap();
        assert!(space.is_valid(&w), "frame {i} weights {w:?}");
        let image = data.image(i).unwrap();
        assert_eq!(image.len(), 24 * 24 * 3);
        assert!(image.iter().filter(|&&b| b > 0).count() > 100, "frame {i} is empty");
        distinct_images.insert(image);
        let p = data.params(i).unwrap();
        assert!(p.to_array().iter().all(|v| v.is_finite()));
    }
    assert_eq!(distinct_images.len(), 70);
    // Same settings, same bytes.
    let b = temp_dir("b");
    build(&ada.rig, &source, &spec(5), &b, None, |_, _| {}).unwrap();
    assert_eq!(read_all(&a), read_all(&b));
    // An interrupted run: the manifest says 10 frames, a partial record trails the images.
    let text = std::fs::read_to_string(b.join("manifest.json")).unwrap();
    let mut manifest: serde_json::Value = serde_json::from_str(&text).unwrap();
    manifest["frames_done"] = 10.into();
    std::fs::write(b.join("manifest.json"), manifest.to_string()).unwrap();
    let images = std::fs::read(b.join("images.u8")).unwrap();
    std::fs::write(b.join("images.u8"), &images[..10 * 24 * 24 * 3 + 100]).unwrap();
    assert!(Dataset::open(&b).unwrap_err().to_string().contains("only 10 of 70"));
    let mut resumed_from = None;
    build(&ada.rig, &source, &spec(5), &b, None, |done, _| {
        resumed_from.get_or_insert(done);
    })
    .unwrap();
    assert_eq!(resumed_from, Some(10));
    assert_eq!(read_all(&a), read_all(&b), "a resumed dataset equals an uninterrupted one");
    // Other settings in the same folder, or another rig, are clear errors.
    let err = build(&ada.rig, &source, &spec(6), &b, None, |_, _| {}).unwrap_err().to_string();
    assert!(err.contains("other settings"), "{err}");
    let ben = blendshape::procedural::builtin("ben").unwrap().rig;
    let err = Dataset::open(&a).unwrap().check_rig(&ben).unwrap_err().to_string();
    assert!(err.contains("rendered from rig ada"), "{err}");
    // The source and target rigs share camera and light motion per (seed, frame).
    let c = temp_dir("c");
    build(
        &ben,
        &FrameSource::Sampled(blendshape::procedural::builtin("ben").unwrap().expression_space()),
        &spec(5),
        &c,
        None,
        |_, _| {},
    )
    .unwrap();
    let (pa, pc) =
        (Dataset::open(&a).unwrap().params(3).unwrap(), Dataset::open(&c).unwrap().params(3).unwrap());
    assert_ne!(pa, pc, "different rigs are framed differently");
    let orbit = |p: raster::RenderParams| {
        raster::Camera::from_matrix(p.camera, 0.5, raster::FovAxis::Y).rotation.row(2)
    };
    assert!((orbit(pa) - orbit(pc)).length() < 1e-5, "same camera orbit");
}

#[test]
fn framing_follows_what_the_shapes_move_and_old_datasets_are_refused() {
    use blendshape::{Delta, Rig, Shape};
    use retarget::view::expressive_bounds;
    // A 5 × 5 vertex sheet; one shape lifts the 2 × 2 corner patch, another moves one vertex by
    // rounding noise only.
    let neutral: Vec<[f32; 3]> = (0..25).map(|i| [(i % 5) as f32, (i / 5) as f32, 0.0]).collect();
    let mut triangles = Vec::new();
    for y in 0..4u32 {
        for x in 0..4u32 {
            let i = y * 5 + x;
            triangles.push([i, i + 1, i + 6]);
            triangles.push([i, i + 6, i + 5]);
        }
    }
    let mut lift = vec![[0.0f32; 3]; 25];
    for i in [0, 1, 5, 6] {
        lift[i] = [0.0, 0.0, 1.0];
    }
    let mut noise = vec![[0.0f32; 3]; 25];
    noise[24] = [0.0, 0.0, 1e-6];
    let shapes = vec![
        Shape { name: "lift".into(), delta: Delta::Dense(lift) },
        Shape { name: "noise".into(), delta: Delta::Dense(noise) },
    ];
    let rig = Rig::new("sheet", neutral, triangles, shapes).unwrap();
    let (lo, hi) = expressive_bounds(&rig);
    // The patch spans [0, 1]²; padded by 10% per side, clipped to the rig's own bounds.
    assert_eq!((lo.x, lo.y), (0.0, 0.0));
    assert!((hi.x - 1.1).abs() < 1e-6 && (hi.y - 1.1).abs() < 1e-6, "{hi}");
    // A dataset of the previous format is refused with what to do.
    let dir = temp_dir("v1");
    let ada = blendshape::procedural::builtin("ada").unwrap();
    build(&ada.rig, &FrameSource::Sampled(ada.expression_space()), &spec(1), &dir, None, |_, _| {}).unwrap();
    let manifest = dir.join("manifest.json");
    let text = std::fs::read_to_string(&manifest).unwrap().replace("\"version\": 3", "\"version\": 1");
    std::fs::write(&manifest, text).unwrap();
    let err = format!("{:#}", Dataset::open(&dir).unwrap_err());
    assert!(err.contains("v1") && err.contains("render it again"), "{err}");
}

#[test]
fn without_jitter_every_frame_is_in_the_retargeting_view() {
    let ada = blendshape::procedural::builtin("ada").unwrap();
    let dir = temp_dir("still");
    let still = DatasetSpec { frames: 6, view: spec(3).view.unjittered(), ..spec(3) };
    build(&ada.rig, &FrameSource::Sampled(ada.expression_space()), &still, &dir, None, |_, _| {}).unwrap();
    let data = Dataset::open(&dir).unwrap();
    // The retargeting view: the dataset's without jitter, rendered without per-frame parameters.
    let view = data.view().unjittered();
    let rig_view = view.on(&ada.rig);
    let mut renderer = raster::Renderer::new();
    for i in 0..6 {
        let expected = rig_view.render(&mut renderer, &data.weights(i).unwrap(), None).unwrap();
        let image = data.image(i).unwrap();
        // The zero orbit re-derives the camera, so a silhouette pixel may round the other way.
        let differing = image.iter().zip(&expected).filter(|(a, b)| a.abs_diff(**b) > 1).count();
        assert!(differing <= image.len() / 200, "frame {i}: {differing} of {} bytes differ", image.len());
    }
    // With the default jitter the same poses are framed differently.
    let jittered = temp_dir("moving");
    build(
        &ada.rig,
        &FrameSource::Sampled(ada.expression_space()),
        &DatasetSpec { frames: 6, ..spec(3) },
        &jittered,
        None,
        |_, _| {},
    )
    .unwrap();
    let moving = Dataset::open(&jittered).unwrap();
    assert_eq!(moving.view().unjittered(), view, "jitter is all that differs");
    let expected = rig_view.render(&mut renderer, &moving.weights(0).unwrap(), None).unwrap();
    let differing =
        moving.image(0).unwrap().iter().zip(&expected).filter(|(a, b)| a.abs_diff(**b) > 1).count();
    assert!(differing > expected.len() / 50, "jitter moved only {differing} bytes");
    let _ = std::fs::remove_dir_all(dir);
    let _ = std::fs::remove_dir_all(jittered);
}

#[test]
fn a_view_reads_back_from_its_text_and_old_texts_read_as_they_were_made() {
    let view = View::new(64, true);
    assert_eq!(
        view.to_string(),
        "64² images, shadows, framing v2",
        "the text every checkpoint so far records"
    );
    assert_eq!(view.to_string().parse::<View>().unwrap(), view);
    let other = View { supersample: 2, ..View::new(48, false) };
    assert_eq!(other.to_string(), "48² images, no shadows, framing v2, 2× supersampling");
    assert_eq!(other.to_string().parse::<View>().unwrap(), other);
    let motion =
        View { encoding: ImageEncoding::Motion, ..View::new(64, true).windowed([0.1, 0.2, 0.5, 0.6], 32) };
    assert_eq!(motion.to_string(), "32² images, shadows, framing v2, window 0.1 0.2 0.5 0.6, motion");
    assert_eq!(motion.to_string().parse::<View>().unwrap(), motion);
    // The text carries what a reader must match, not the training jitter.
    let jittered = view.with_jitter(Default::default());
    assert_eq!(jittered.to_string(), view.to_string());
    assert_ne!(jittered, view);
    for bad in [
        "",
        "64 images, shadows, framing v2",
        "64² images, some shadows, framing v2",
        "64² images, shadows, framing v1",
        "0² images, shadows, framing v2",
        "99999999² images, shadows, framing v2",
        "64² images, shadows, framing v2, 0× supersampling",
        "64² images, shadows, framing v2, 2× supersampling, 3× supersampling",
        "64² images, shadows, framing v2, sRGB",
        "64² images, shadows, framing v2, window 0.1 0.2 0.5",
        "64² images, shadows, framing v2, window 0.5 0.2 0.1 0.6",
        "64² images, shadows, framing v2, window 0.1 NaN 0.5 0.6",
        "64² images, shadows, framing v2, window 0.1 0.2 0.5 9",
        "64² images, shadows, framing v2, window 0.1 0.2 0.5 0.6, window 0.1 0.2 0.5 0.6",
        "64² images, shadows, framing v2, window 0.1 0.2 0.5 0.6, 2× supersampling",
        "64² images, shadows, framing v2, motion, motion",
        "64² images, shadows, framing v2, motion, window 0.1 0.2 0.5 0.6",
    ] {
        assert!(bad.parse::<View>().is_err(), "{bad:?} parsed");
    }
}

#[test]
fn a_patch_dataset_is_the_whole_frames_poses_and_jitter_seen_through_its_window() {
    let ada = blendshape::procedural::builtin("ada").unwrap();
    let source = FrameSource::Sampled(ada.expression_space());
    let whole = DatasetSpec { frames: 12, ..spec(5) };
    let bounds = [0.2, 0.4, 0.8, 0.95];
    let patch = DatasetSpec { view: whole.view.windowed(bounds, 32), ..whole.clone() };
    let (a, b) = (temp_dir("whole"), temp_dir("patch"));
    build(&ada.rig, &source, &whole, &a, None, |_, _| {}).unwrap();
    let manifest = build(&ada.rig, &source, &patch, &b, None, |_, _| {}).unwrap();
    assert_eq!(manifest.view.window, Some(bounds));
    let (whole_files, patch_files) = (read_all(&a), read_all(&b));
    assert_eq!(whole_files[1..], patch_files[1..], "the same weights and rendering parameters");
    assert_eq!(patch_files[0].len(), 12 * 32 * 32 * 3);
    // Each patch is the pixels of the whole frame, rendered as large as the crop's frame with the
    // record's own jitter, inside the window.
    let data = Dataset::open(&b).unwrap();
    assert_eq!(data.view(), patch.view);
    let crop = raster::Crop::covering(bounds, 1.0, 32, 32).unwrap();
    let large = View { window: None, size: crop.full_width, ..patch.view }.on(&ada.rig);
    let mut renderer = raster::Renderer::new();
    let mut compared = 0;
    for i in [0, 5, 11] {
        let (weights, params) = (data.weights(i).unwrap(), data.params(i).unwrap());
        let full = large.render(&mut renderer, &weights, Some(&params)).unwrap();
        let image = data.image(i).unwrap();
        let side = crop.full_width as i64;
        for y in 0..32i64 {
            for x in 0..32i64 {
                let (fx, fy) = (x + crop.x, y + crop.y);
                if (0..side).contains(&fx) && (0..side).contains(&fy) {
                    let (p, f) = (((y * 32 + x) * 3) as usize, ((fy * side + fx) * 3) as usize);
                    assert_eq!(image[p..p + 3], full[f..f + 3], "frame {i} pixel ({x}, {y})");
                    compared += 1;
                }
            }
        }
    }
    assert!(compared > 2000, "{compared} pixels compared");
    // A window in a manifest is checked before anything renders.
    let path = b.join("manifest.json");
    let mut bad = serde_json::to_value(&manifest).unwrap();
    bad["view"]["window"] = serde_json::json!([0.8, 0.4, 0.2, 0.95]);
    std::fs::write(&path, serde_json::to_string_pretty(&bad).unwrap()).unwrap();
    let err = format!("{:#}", Dataset::open(&b).unwrap_err());
    assert!(err.contains("manifest.json") && err.contains("window"), "{err}");
    // A whole-frame manifest names no window (manifests written before windows read the same).
    assert!(!std::fs::read_to_string(a.join("manifest.json")).unwrap().contains("window"));
    for dir in [a, b] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn a_dataset_written_by_the_previous_format_opens_as_the_same_view() {
    let ada = blendshape::procedural::builtin("ada").unwrap();
    let dir = temp_dir("v2");
    let source = FrameSource::Sampled(ada.expression_space());
    let spec = DatasetSpec { frames: 40, ..spec(4) };
    let manifest = build(&ada.rig, &source, &spec, &dir, None, |_, _| {}).unwrap();
    let before = read_all(&dir);
    // What a v2 build wrote: the view's fields at the top level.
    let path = dir.join("manifest.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let view = json.as_object_mut().unwrap().remove("view").unwrap();
    json["version"] = 2.into();
    json["width"] = view["size"].clone();
    json["height"] = view["size"].clone();
    json["shadows"] = view["shadows"].clone();
    json["jitter"] = view["jitter"].clone();
    std::fs::write(&path, serde_json::to_string_pretty(&json).unwrap()).unwrap();
    let opened = Dataset::open(&dir).unwrap();
    assert_eq!(opened.manifest, manifest);
    // Resuming it renders nothing and rewrites the manifest in the current format.
    build(&ada.rig, &source, &spec, &dir, None, |_, _| {}).unwrap();
    assert_eq!(read_all(&dir), before);
    assert!(std::fs::read_to_string(&path).unwrap().contains("\"view\""));
    // Non-square v2 images, and views this build does not render, are refused naming the file.
    json["height"] = 25.into();
    std::fs::write(&path, serde_json::to_string_pretty(&json).unwrap()).unwrap();
    let err = format!("{:#}", Dataset::open(&dir).unwrap_err());
    assert!(err.contains("manifest.json") && err.contains("square"), "{err}");
    let cases = [
        ("size", serde_json::json!(1u64 << 40), "images are past the limits"),
        ("supersample", 0.into(), "supersampling 0"),
        ("framing", 1.into(), "framing v1"),
    ];
    for (key, value, says) in cases {
        let mut bad = serde_json::to_value(&manifest).unwrap();
        bad["view"][key] = value;
        std::fs::write(&path, serde_json::to_string_pretty(&bad).unwrap()).unwrap();
        let err = format!("{:#}", Dataset::open(&dir).unwrap_err());
        assert!(err.contains("manifest.json") && err.contains(says), "{key}: {err}");
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn reenactnet_refuses_a_pair_rendered_in_two_views() {
    let (ada, ben) =
        (blendshape::procedural::builtin("ada").unwrap(), blendshape::procedural::builtin("ben").unwrap());
    let (a, b) = (temp_dir("pair-a"), temp_dir("pair-b"));
    let shadowless = DatasetSpec { frames: 4, view: View::new(24, false), ..spec(2) };
    build(&ada.rig, &FrameSource::Sampled(ada.expression_space()), &spec(2), &a, None, |_, _| {}).unwrap();
    build(&ben.rig, &FrameSource::Sampled(ben.expression_space()), &shadowless, &b, None, |_, _| {}).unwrap();
    let (a_data, b_data) = (Dataset::open(&a).unwrap(), Dataset::open(&b).unwrap());
    let config = autoenc::ReenactTrainConfig {
        align_source: false,
        ..retarget::recipe::Recipe::reenactnet().at_test_scale().reenact_config().unwrap()
    };
    let out = temp_dir("pair-out");
    let run = retarget::train::RunOptions::default();
    let whole = retarget::train::Images::whole;
    let err = retarget::train::train_reenact(whole(&a_data), whole(&b_data), config.clone(), 2, &out, &run)
        .unwrap_err();
    assert!(matches!(err, retarget::Error::Mismatch(_)), "{err}");
    assert!(
        err.to_string().contains("24² images, shadows") && err.to_string().contains("no shadows"),
        "{err}"
    );
    assert!(!out.join("checkpoint.ckpt").exists());
    // Patches pair a box of each rig; a patch does not pair with a whole frame.
    let (pa, pb) = (temp_dir("pair-patch-a"), temp_dir("pair-patch-b"));
    let patch = |bounds| DatasetSpec { frames: 4, view: View::new(24, true).windowed(bounds, 32), ..spec(2) };
    build(
        &ada.rig,
        &FrameSource::Sampled(ada.expression_space()),
        &patch([0.2, 0.5, 0.8, 0.9]),
        &pa,
        None,
        |_, _| {},
    )
    .unwrap();
    build(
        &ben.rig,
        &FrameSource::Sampled(ben.expression_space()),
        &patch([0.1, 0.4, 0.9, 0.95]),
        &pb,
        None,
        |_, _| {},
    )
    .unwrap();
    let (pa_data, pb_data) = (Dataset::open(&pa).unwrap(), Dataset::open(&pb).unwrap());
    let err = retarget::train::train_reenact(whole(&a_data), whole(&pb_data), config.clone(), 2, &out, &run)
        .unwrap_err();
    assert!(matches!(err, retarget::Error::Mismatch(_)) && err.to_string().contains("window"), "{err}");
    let summary =
        retarget::train::train_reenact(whole(&pa_data), whole(&pb_data), config, 2, &out, &run).unwrap();
    assert_eq!(summary.steps, 2);
    for dir in [a, b, out, pa, pb] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn derived_datasets_keep_the_frames_and_resume() {
    let ada = blendshape::procedural::builtin("ada").unwrap();
    let (from, to) = (temp_dir("derive-from"), temp_dir("derive-to"));
    let source = FrameSource::Sampled(ada.expression_space());
    build(&ada.rig, &source, &DatasetSpec { frames: 300, ..spec(6) }, &from, None, |_, _| {}).unwrap();
    let original = Dataset::open(&from).unwrap();
    let invert = |_: &[usize], images: &[Vec<u8>]| -> retarget::Result<Vec<Vec<u8>>> {
        Ok(images.iter().map(|i| i.iter().map(|b| 255 - b).collect()).collect())
    };
    let mut indices = Vec::new();
    let recording = |chunk: &[usize], images: &[Vec<u8>]| {
        indices.extend_from_slice(chunk);
        invert(chunk, images)
    };
    let mut calls = 0;
    let manifest =
        retarget::dataset::derive(&original, "inverted", &to, None, |_, _| calls += 1, recording).unwrap();
    assert!(calls >= 2, "progress after each chunk");
    assert_eq!(indices, (0..300).collect::<Vec<_>>(), "each chunk's frame indices, in order");
    assert!(manifest.source.starts_with("inverted of ("), "{}", manifest.source);
    let derived = Dataset::open(&to).unwrap();
    assert_eq!((derived.manifest.frames, derived.view()), (300, original.view()));
    for i in [0, 150, 299] {
        let (a, b) = (original.image(i).unwrap(), derived.image(i).unwrap());
        assert!(a.iter().zip(&b).all(|(x, y)| *x == 255 - *y), "frame {i}");
        assert_eq!(original.weights(i).unwrap(), derived.weights(i).unwrap());
        assert_eq!(original.params(i).unwrap().to_array(), derived.params(i).unwrap().to_array());
    }
    // The same call again finds it done; another transform into the folder is refused.
    let before = read_all(&to);
    retarget::dataset::derive(&original, "inverted", &to, None, |_, _| {}, |_, _| panic!("nothing to redo"))
        .unwrap();
    assert_eq!(read_all(&to), before);
    let err = retarget::dataset::derive(&original, "blurred", &to, None, |_, _| {}, invert).unwrap_err();
    assert!(matches!(err, retarget::Error::Mismatch(_)), "{err}");
    // A transform that loses images is an error, not a short dataset.
    let short = temp_dir("derive-short");
    let err = retarget::dataset::derive(
        &original,
        "short",
        &short,
        None,
        |_, _| {},
        |_, images| Ok(images[1..].to_vec()),
    )
    .unwrap_err();
    assert!(err.to_string().contains("images for"), "{err}");
    for dir in [from, to, short] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn a_mixture_reads_its_parts_in_order_and_only_of_one_rig_and_view() {
    use trainkit::ImageSet;
    let (ada, ben) =
        (blendshape::procedural::builtin("ada").unwrap(), blendshape::procedural::builtin("ben").unwrap());
    let dirs: Vec<PathBuf> = ["mix-a", "mix-b", "mix-ben", "mix-small"].iter().map(|n| temp_dir(n)).collect();
    let ada_source = FrameSource::Sampled(ada.expression_space());
    build(&ada.rig, &ada_source, &DatasetSpec { frames: 5, ..spec(1) }, &dirs[0], None, |_, _| {}).unwrap();
    let still = DatasetSpec { frames: 7, view: spec(2).view.unjittered(), ..spec(2) };
    build(&ada.rig, &ada_source, &still, &dirs[1], None, |_, _| {}).unwrap();
    build(
        &ben.rig,
        &FrameSource::Sampled(ben.expression_space()),
        &DatasetSpec { frames: 3, ..spec(1) },
        &dirs[2],
        None,
        |_, _| {},
    )
    .unwrap();
    let small = DatasetSpec { frames: 3, view: View::new(16, true), ..spec(1) };
    build(&ada.rig, &ada_source, &small, &dirs[3], None, |_, _| {}).unwrap();
    let open: Vec<Dataset> = dirs.iter().map(|d| Dataset::open(d).unwrap()).collect();
    // Jitter differs between the parts: still one view.
    let mix = retarget::train::DatasetMix::new(&[&open[0], &open[1]]).unwrap();
    assert_eq!(mix.len(), 12);
    assert_eq!(mix.read_rgb(4).unwrap(), open[0].image(4).unwrap());
    assert_eq!(mix.read_rgb(5).unwrap(), open[1].image(0).unwrap());
    assert_eq!(bpnet::LabelledImages::weights(&mix, 11).unwrap(), open[1].weights(6).unwrap());
    for other in [&open[2], &open[3]] {
        let err = retarget::train::DatasetMix::new(&[&open[0], other]).err().expect("refused");
        assert!(matches!(err, retarget::Error::Mismatch(_)), "{err}");
    }
    // The rendering loss needs renders: a mixture trains with the weight loss only.
    let config = bpnet::BpTrainConfig {
        mode: bpnet::LossMode::Both,
        ..retarget::recipe::Recipe::tiny().bpnet_config(&ada.rig)
    };
    let out = temp_dir("mix-out");
    let parts = [retarget::train::Images::whole(&open[0]), retarget::train::Images::whole(&open[1])];
    let err =
        retarget::train::train_bpnet(&ada.rig, &parts, config, 2, &out, &Default::default()).unwrap_err();
    assert!(matches!(err, retarget::Error::Settings(_)), "{err}");
    for dir in dirs.into_iter().chain([out]) {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn the_patch_branch_trains_only_on_patches_of_the_whole_datasets_frames() {
    let (ada, ben) =
        (blendshape::procedural::builtin("ada").unwrap(), blendshape::procedural::builtin("ben").unwrap());
    let still = View::new(32, true);
    let make = |rig: &blendshape::procedural::BuiltinRig, view: View, seed: u64, name: &str| {
        let dir = temp_dir(name);
        let spec = DatasetSpec { frames: 6, seed, view };
        build(&rig.rig, &FrameSource::Sampled(rig.expression_space()), &spec, &dir, None, |_, _| {}).unwrap();
        (Dataset::open(&dir).unwrap(), dir)
    };
    let (whole_a, da) = make(&ada, still, 3, "branch-a");
    let (whole_b, db) = make(&ben, still, 3, "branch-b");
    let (patch_a, dpa) = make(&ada, still.windowed([0.2, 0.5, 0.8, 1.0], 16), 3, "branch-pa");
    let (patch_b, dpb) = make(&ben, still.windowed([0.1, 0.4, 0.9, 1.0], 16), 3, "branch-pb");
    let (other_b, dob) = make(&ben, still.windowed([0.1, 0.4, 0.9, 1.0], 16), 4, "branch-ob");
    let config = autoenc::ReenactTrainConfig {
        align_source: false,
        ..retarget::recipe::Recipe::reenactnet().at_test_scale().reenact_config().unwrap()
    };
    let run = retarget::train::RunOptions::default();
    let out = temp_dir("branch-out");
    let train = |patches: [&Dataset; 2]| {
        let with_patch = retarget::train::Images::with_patch;
        let (a, b) = (with_patch(&whole_a, patches[0]), with_patch(&whole_b, patches[1]));
        retarget::train::train_reenact(a, b, config.clone(), 2, &out, &run)
    };
    // Another seed's patches are other poses: refused before anything trains.
    let err = train([&patch_a, &other_b]).unwrap_err();
    assert!(matches!(err, retarget::Error::Mismatch(_)), "{err}");
    assert!(err.to_string().contains("target patches") && err.to_string().contains("seed 4"), "{err}");
    let err = train([&patch_a, &whole_b]).unwrap_err();
    assert!(err.to_string().contains("not a patch of the frame"), "{err}");
    assert!(!out.join("checkpoint.ckpt").exists());
    assert_eq!(train([&patch_a, &patch_b]).unwrap().steps, 2);
    // The checkpoint records the patch views it was trained on.
    let net = autoenc::Reenactor::load(&out.join("checkpoint.ckpt"), &trainkit::cpu_device()).unwrap();
    let target_patch = net.trained_patch_view(autoenc::Identity::Target);
    assert_eq!(target_patch.unwrap().parse::<View>().unwrap(), patch_b.view());
    // A checkpoint whose rig record was taken out (checksum recomputed) is refused for every
    // pair, not accepted for any: a missing record fails the check.
    for key in ["source_rig", "target_rig"] {
        let mut ckpt = trainkit::Checkpoint::read(&out.join("checkpoint.ckpt")).unwrap();
        ckpt.meta.config.as_object_mut().unwrap().remove(key);
        let stripped = out.join(format!("no-{key}.ckpt"));
        ckpt.write(&stripped).unwrap();
        let missing = out.join("no-bpnet.ckpt");
        let err = retarget::retargeter::NetworkRetargeter::load(
            &ada.rig,
            &ben.rig,
            Some(&stripped),
            &missing,
            None,
            None,
        )
        .err()
        .expect("refused");
        let what = key.trim_end_matches("_rig");
        assert!(matches!(err, retarget::Error::Mismatch(_)), "{err}");
        assert!(err.to_string().contains(&format!("does not record the {what} rig")), "{err}");
    }
    for dir in [da, db, dpa, dpb, dob, out] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn a_motion_view_shows_each_rig_against_its_own_neutral() {
    let view = View { encoding: ImageEncoding::Motion, ..View::new(48, true) };
    for name in ["ada", "ben"] {
        let rig = blendshape::procedural::builtin(name).unwrap().rig;
        let on = view.on(&rig);
        let mut renderer = raster::Renderer::new();
        let mut weights = vec![0.0; rig.shape_count()];
        let neutral = on.render(&mut renderer, &weights, None).unwrap();
        assert_eq!(neutral.len(), view.image_bytes());
        assert!(neutral.iter().all(|&b| b == 128), "{name}: the neutral moves nowhere");
        weights[rig.shape_index("jawOpen").unwrap()] = 1.0;
        let open = on.render(&mut renderer, &weights, None).unwrap();
        // The chin goes down (y grows downward): the lower half's pixels move down, the upper
        // half's stay.
        let down = |rows: std::ops::Range<usize>| {
            rows.flat_map(|y| (0..48).map(move |x| (y * 48 + x) * 3 + 1)).filter(|&i| open[i] > 140).count()
        };
        let (upper, lower) = (down(0..16), down(32..48));
        assert!(
            lower > 100 && upper < lower / 10,
            "{name}: {upper} pixels move down in the upper third, {lower} in the lower"
        );
        // Shading plays no part: a shadowless view gives the same image.
        let flat = View { shadows: false, ..view }.on(&rig).render(&mut renderer, &weights, None).unwrap();
        assert_eq!(flat, open);
    }
}

#[test]
fn aligning_a_motion_image_moves_its_pixels_and_rescales_its_motion() {
    use autoenc::align::{Alignment, AxisMap};
    use retarget::view::{align_motion, decode_motion, encode_motion};
    // Every byte decodes to the motion it encodes (to the byte's precision).
    for byte in 0..=255u8 {
        assert_eq!(encode_motion(decode_motion(byte)), byte);
    }
    let side = 16;
    let mut image = vec![128u8; side * side * 3];
    let at = |x: usize, y: usize, c: usize| (y * side + x) * 3 + c;
    // One pixel moving right and down.
    let (mx, my) = (0.01, 0.04);
    image[at(5, 7, 0)] = encode_motion(mx);
    image[at(5, 7, 1)] = encode_motion(my);
    assert_eq!(align_motion(&image, side, &Alignment::default()), image, "the identity keeps the image");
    // A shift of two pixels right and one up: the pixel lands there, its motion unchanged.
    let shifted = Alignment {
        columns: AxisMap { scale: 1.0, offset: -2.0 },
        rows: AxisMap { scale: 1.0, offset: 1.0 },
    };
    let out = align_motion(&image, side, &shifted);
    assert_eq!((out[at(7, 6, 0)], out[at(7, 6, 1)]), (image[at(5, 7, 0)], image[at(5, 7, 1)]));
    assert_eq!(out.iter().filter(|&&b| b != 128).count(), 2, "nothing else moves");
    // Stretched twice as wide (aligned column u samples original column u / 2): a motion of a
    // share of the original's width is twice that share of the aligned image's (to the output
    // byte's precision).
    let wide = Alignment { columns: AxisMap { scale: 0.5, offset: 0.25 }, rows: AxisMap::IDENTITY };
    let out = align_motion(&image, side, &wide);
    let x = decode_motion(out[at(10, 7, 0)]);
    assert!((x - 2.0 * decode_motion(image[at(5, 7, 0)])).abs() < 1e-3, "{x}");
    assert!((decode_motion(out[at(10, 7, 1)]) - decode_motion(image[at(5, 7, 1)])).abs() < 1e-3);
    // Half-way between two original pixels, half the motion.
    assert!((decode_motion(out[at(11, 7, 1)]) - decode_motion(image[at(5, 7, 1)]) / 2.0).abs() < 1e-3);
}
