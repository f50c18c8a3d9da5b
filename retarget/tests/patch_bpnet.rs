//! BPNet reading a region's patch beside the whole face: its rendering loss through the crop
//! camera against finite differences, training only on patches of its own frames, and
//! retargeting through ReenactNet's patch branch.

use blendshape::procedural::BuiltinRig;
use retarget::dataset::{build, Dataset, DatasetSpec, FrameSource};
use retarget::recipe::Recipe;
use retarget::render_loss::RasterRenderingLoss;
use retarget::retargeter::NetworkRetargeter;
use retarget::train::{
    patch_reconstructions, reconstructions, train_bpnet, train_reenact, Images, RunOptions,
};
use retarget::view::View;
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-patch-bpnet-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn make(rig: &BuiltinRig, view: View, frames: usize, seed: u64, name: &str) -> (Dataset, PathBuf) {
    let dir = temp_dir(name);
    let spec = DatasetSpec { frames, seed, view };
    build(&rig.rig, &FrameSource::Sampled(rig.expression_space()), &spec, &dir, None, |_, _| {}).unwrap();
    (Dataset::open(&dir).unwrap(), dir)
}

/// The lower half of the frame, where ada's and ben's mouths are.
const MOUTH: [f32; 4] = [0.2, 0.5, 0.8, 1.0];

/// Whether the render at `weights` covers each pixel with the base render's surface: the same
/// triangle or one sharing a corner with it (the surface is continuous across its interior
/// edges), lit or shadowed alike. Where it does not, an occlusion or shadow edge crossed a
/// pixel, which the hard rasterizer's backward pass holds fixed.
fn same_surface(
    renderer: &mut raster::Renderer,
    view: &retarget::view::RigView,
    params: &raster::RenderParams,
    weights: &[f32],
    base: &(Vec<u32>, Vec<bool>),
) -> bool {
    let rig = view.rig();
    let positions = rig.evaluate(weights).unwrap();
    renderer
        .render(&raster::Mesh::new(&positions, rig.triangles()), &view.scene(Some(params)), view.settings())
        .unwrap();
    let corners = |t: u32| rig.triangles().get(t as usize).copied();
    let lit = renderer.shadow_mask() == base.1.as_slice();
    lit && renderer.visibility().iter().zip(&base.0).all(|(f, &t)| {
        f.triangle == t
            || matches!((corners(f.triangle), corners(t)), (Some(a), Some(b)) if a.iter().any(|v| b.contains(v)))
    })
}

#[test]
fn the_patch_rendering_loss_gradient_matches_finite_differences() {
    // `L_r` on a patch through its crop camera (with a frame's jitter), differentiated by the
    // rasterizer's backward pass and the rig's adjoint, against central differences of the
    // forward loss with visibility and shadows held fixed, as `raster`'s own gradient tests.
    let ada = blendshape::procedural::builtin("ada").unwrap();
    let view = View::new(24, true).with_jitter(Default::default()).windowed(MOUTH, 32);
    let (patches, dir) = make(&ada, view, 2, 11, "fd");
    let loss = RasterRenderingLoss::new(&ada.rig, &patches).unwrap();
    let on = patches.view().on(&ada.rig);
    let params = patches.params(0).unwrap();
    let k = ada.rig.shape_count();
    // Another frame's pose, pulled into the interior of [0, 1] so both sides can be stepped.
    let other = bpnet::LabelledImages::weights(&patches, 1).unwrap();
    let w: Vec<f32> = other.iter().map(|v| 0.15 + 0.7 * v).collect();
    let (base_loss, analytic) = loss.evaluate(0, &w).unwrap();
    assert!(base_loss > 0.005, "the render differs from the sample's patch ({base_loss})");
    let mut renderer = raster::Renderer::new();
    let positions = ada.rig.evaluate(&w).unwrap();
    renderer
        .render(&raster::Mesh::new(&positions, ada.rig.triangles()), &on.scene(Some(&params)), on.settings())
        .unwrap();
    let base = (
        renderer.visibility().iter().map(|f| f.triangle).collect::<Vec<_>>(),
        renderer.shadow_mask().to_vec(),
    );
    let scale = analytic.iter().fold(0f32, |a, g| a.max(g.abs())) as f64;
    let (mut checked, mut moving, mut edges) = (0, 0, 0);
    for (i, &a) in analytic.iter().enumerate() {
        let stepped = |h: f32| {
            let (mut p, mut m) = (w.clone(), w.clone());
            p[i] += h;
            m[i] -= h;
            (p, m)
        };
        let (coarse, fine) = (stepped(4e-3), stepped(2e-3));
        let fixed =
            [&coarse.0, &coarse.1].iter().all(|x| same_surface(&mut renderer, &on, &params, x, &base));
        if !fixed {
            edges += 1;
            continue;
        }
        let fd = |(p, m): &(Vec<f32>, Vec<f32>), h: f64| {
            (loss.evaluate(0, p).unwrap().0 - loss.evaluate(0, m).unwrap().0) / (2.0 * h)
        };
        let (c, f) = (fd(&coarse, 4e-3), fd(&fine, 2e-3));
        // Where the two steps disagree a pixel crossed its target value (L1's kink) within the step.
        if (c - f).abs() > 0.05 * c.abs().max(f.abs()) + 2e-5 {
            continue;
        }
        let err = (a as f64 - f).abs();
        assert!(
            err <= 0.03 * f.abs() + 0.01 * scale + 2e-5,
            "shape {i}: analytic {a}, finite difference {f}"
        );
        checked += 1;
        moving += (f.abs() > 0.05 * scale) as usize;
    }
    eprintln!("{checked} of {k} weights checked ({edges} move an occlusion or shadow edge), {moving} moving the patch");
    assert!(checked * 2 >= k, "{checked} of {k} weights checked");
    assert!(moving >= 3, "only {moving} checked weights move the patch");
    let _ = std::fs::remove_dir_all(dir);
}

/// The recipe's ReenactNet settings, trained as the paper does (no registration of the source).
fn unaligned(recipe: &Recipe) -> autoenc::ReenactTrainConfig {
    autoenc::ReenactTrainConfig { align_source: false, ..recipe.reenact_config().unwrap() }
}

#[test]
fn a_bpnet_with_a_patch_tower_trains_on_its_frames_patches_and_retargets_through_the_patch_branch() {
    let (ada, ben) =
        (blendshape::procedural::builtin("ada").unwrap(), blendshape::procedural::builtin("ben").unwrap());
    let recipe = Recipe::reenactnet().at_test_scale();
    let still = View::new(recipe.size, true);
    let jittered = still.with_jitter(Default::default());
    let (frames, seed) = (24, 3);
    let (whole_a, d1) = make(&ada, still, frames, seed, "whole-a");
    let (whole_b, d2) = make(&ben, still, frames, seed, "whole-b");
    let (patch_a, d3) = make(&ada, still.windowed(MOUTH, 16), frames, seed, "patch-a");
    let (patch_b, d4) = make(&ben, still.windowed(MOUTH, 16), frames, seed, "patch-b");
    let (train_b, d5) = make(&ben, jittered, frames, seed, "train-b");
    let (train_patch_b, d6) = make(&ben, jittered.windowed(MOUTH, 16), frames, seed, "train-patch-b");
    let (other_box, d7) = make(&ben, jittered.windowed([0.1, 0.4, 0.9, 1.0], 16), frames, seed, "other-box");
    let run = RunOptions::default();
    let (reenact_dir, bpnet_dir, other_dir) = (temp_dir("reenact"), temp_dir("bpnet"), temp_dir("other"));
    let (a, b) = (Images::with_patch(&whole_a, &patch_a), Images::with_patch(&whole_b, &patch_b));
    let summary = train_reenact(a, b, unaligned(&recipe), 2, &reenact_dir, &run).unwrap();
    assert_eq!(summary.steps, 2);
    let recorded = trainkit::Checkpoint::read(&reenact_dir.join("checkpoint.ckpt")).unwrap();
    assert_eq!(recorded.meta.config["train"]["network"]["patch_size"], 16, "the patches' side");

    let config = bpnet::BpTrainConfig { mode: bpnet::LossMode::Both, ..recipe.bpnet_config(&ben.rig) };
    let train = |patches: &Dataset, dir: &PathBuf| {
        train_bpnet(&ben.rig, &[Images::with_patch(&train_b, patches)], config.clone(), 2, dir, &run)
    };
    // Patches without the training frames' jitter are not windows of those frames.
    let err = train(&patch_b, &bpnet_dir).unwrap_err();
    assert!(matches!(err, retarget::Error::Mismatch(_)), "{err}");
    assert!(err.to_string().contains("not windows of the dataset's frames"), "{err}");
    let err = train(&train_b, &bpnet_dir).unwrap_err();
    assert!(err.to_string().contains("not a patch of the frame"), "{err}");
    assert!(!bpnet_dir.join("checkpoint.ckpt").exists());
    // Both loss terms, on the image and on the patch.
    assert_eq!(train(&train_patch_b, &bpnet_dir).unwrap().steps, 2);
    assert_eq!(train(&other_box, &other_dir).unwrap().steps, 2);

    // What the patch BPNet will read, with known weights: the patch branch's reconstructions of
    // the target's frames, exactly as the network draws them, and only in the box it draws.
    let reenact = reenact_dir.join("checkpoint.ckpt");
    let (recon_dir, recon_patch_dir, mix_dir) = (temp_dir("recon"), temp_dir("recon-patch"), temp_dir("mix"));
    let (bad_recon, crossed_dir) = (temp_dir("bad-recon"), temp_dir("crossed"));
    let recon = reconstructions(&reenact, &whole_b, &recon_dir, &run).unwrap();
    let recon_patches = patch_reconstructions(&reenact, &whole_b, &patch_b, &recon_patch_dir, &run).unwrap();
    assert_eq!(recon_patches.view(), patch_b.view());
    let net = autoenc::Reenactor::load(&reenact, &trainkit::cpu_device()).unwrap();
    let images: Vec<Vec<u8>> = (0..frames).map(|i| whole_b.image(i).unwrap()).collect();
    let drawn = net.reconstruct_patch_rgb(&images, autoenc::Identity::Target).unwrap();
    for i in [0, frames - 1] {
        assert_eq!(recon_patches.image(i).unwrap(), drawn[i], "frame {i}");
        assert_eq!(
            bpnet::LabelledImages::weights(&recon_patches, i).unwrap(),
            bpnet::LabelledImages::weights(&whole_b, i).unwrap()
        );
    }
    let err = patch_reconstructions(&reenact, &whole_b, &other_box, &bad_recon, &run).unwrap_err();
    assert!(err.to_string().contains("draws the patch"), "{err}");
    // BPNet on renders and reconstructions together, the weight loss only.
    let mut l_w = config.clone();
    l_w.mode = bpnet::LossMode::Weights;
    let parts = [Images::with_patch(&train_b, &train_patch_b), Images::with_patch(&recon, &recon_patches)];
    assert_eq!(train_bpnet(&ben.rig, &parts, l_w.clone(), 2, &mix_dir, &run).unwrap().steps, 2);
    let err = train_bpnet(&ben.rig, &parts, config.clone(), 2, &mix_dir, &run).unwrap_err();
    assert!(err.to_string().contains("weight loss only"), "{err}");
    let unpatched = [Images::with_patch(&train_b, &train_patch_b), Images::whole(&recon)];
    let err = train_bpnet(&ben.rig, &unpatched, l_w.clone(), 2, &crossed_dir, &run).unwrap_err();
    assert!(err.to_string().contains("needs its patches"), "{err}");
    let crossed = [Images::with_patch(&train_b, &train_patch_b), Images::with_patch(&recon, &other_box)];
    let err = train_bpnet(&ben.rig, &crossed, l_w, 2, &crossed_dir, &run).unwrap_err();
    assert!(err.to_string().contains("not windows of the dataset's frames"), "{err}");

    // Retargeting reads the patch branch's patches; a BPNet of another box is refused.
    let load = |bpnet: &PathBuf| {
        NetworkRetargeter::load(
            &ada.rig,
            &ben.rig,
            Some(&reenact_dir.join("checkpoint.ckpt")),
            &bpnet.join("checkpoint.ckpt"),
            None,
            None,
        )
    };
    let err = load(&other_dir).err().unwrap();
    assert!(matches!(err, retarget::Error::Mismatch(_)), "{err}");
    assert!(err.to_string().contains("the ReenactNet") && err.to_string().contains("draws"), "{err}");
    let nets = load(&bpnet_dir).unwrap();
    let sampled = ada.expression_space().sample_animation(9, 30.0, Default::default(), 5).unwrap();
    let take = retarget::SourceTake::on_rig(sampled, &ada.rig).unwrap();
    let result = nets.run(&take).unwrap();
    assert_eq!(result.animation.frame_count(), 9);
    let patches = result.reenacted_patches.as_ref().expect("the patch branch's patches");
    assert_eq!(patches.len(), 9);
    assert!(patches.iter().all(|p| p.len() == 3 * 16 * 16));
    assert!(result.animation.values().iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
    // The preview strip shows the reenacted patch beside the images: four cells a row.
    let strip = reenact_dir.join("strip.png");
    nets.write_preview(&take, &result, &strip).unwrap();
    let (width, height) = image::image_dimensions(&strip).unwrap();
    assert_eq!(width, 4 * (32 + 2) + 2, "{width} × {height}: 32² cells, 2-pixel gaps");
    // The bound reads the truth's own patches; the neutral check reads both neutral patches.
    let names = ben.rig.shape_names().map(str::to_string).collect();
    let truth = blendshape::Animation::new(names, 30.0, vec![0.1; 9 * ben.rig.shape_count()]).unwrap();
    let renders = nets.render_target(&truth).unwrap();
    let bound = nets.predict_from_target_renders(&renders, &truth).unwrap();
    assert_eq!(bound.frame_count(), 9);
    assert_eq!(nets.neutral_check().unwrap().ours_weights.len(), ben.rig.shape_count());
    for dir in
        [d1, d2, d3, d4, d5, d6, d7, reenact_dir, bpnet_dir, other_dir, recon_dir, recon_patch_dir, mix_dir]
    {
        let _ = std::fs::remove_dir_all(dir);
    }
}
