//! Neutral in, neutral out, at tiny scale on built-in rigs: trained on performance-like poses
//! (which include rest frames), the target BPNet reads the target's neutral render as weights
//! near 0, ReenactNet maps the source's neutral render near the target's, and the whole chain
//! gives near-0 weights for the source's neutral frame. (Trained the same way on dense poses
//! alone, BPNet reads expression into the neutral face and this test fails.)

use blendshape::PoseMixture;
use retarget::dataset::{build, Dataset, DatasetSpec, FrameSource, View};
use retarget::pipeline::{train_bpnet, train_reenact, NetworkRetargeter, RunOptions, Scale};
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-neutral-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn neutral_in_neutral_out() {
    let (ada, ben) =
        (blendshape::procedural::builtin("ada").unwrap(), blendshape::procedural::builtin("ben").unwrap());
    let out = temp_dir("chain");
    let scale = Scale::tiny();
    let spec = DatasetSpec { frames: 400, seed: 3, view: View::new(scale.size, true) };
    let make = |built: &blendshape::procedural::BuiltinRig, name: &str| {
        let dir = out.join(name);
        let source = FrameSource::Mixture(built.expression_space(), PoseMixture::performance());
        build(&built.rig, &source, &spec, &dir, None, |_, _| {}).unwrap();
        Dataset::open(&dir).unwrap()
    };
    let (source_data, target_data) = (make(&ada, "ada"), make(&ben, "ben"));
    let run = RunOptions::default();

    let mut bp = scale.bpnet_config(&ben.rig, bpnet::LossMode::Weights, 5);
    bp.weight_loss = "l2".parse().unwrap();
    bp.batch = 16;
    train_bpnet(&ben.rig, &target_data, bp, 500, &out.join("bp"), &run).unwrap();
    let mut reenact = scale.reenact_config(5);
    reenact.batch = 16;
    train_reenact(&source_data, &target_data, reenact, 300, &out.join("reenact"), &run).unwrap();

    let nets = NetworkRetargeter::load(
        &ada.rig,
        &ben.rig,
        &out.join("reenact/checkpoint.ckpt"),
        &out.join("bp/checkpoint.ckpt"),
        None,
        None,
    )
    .unwrap();
    let check = nets.neutral_check().unwrap();
    eprintln!("{check:?}");
    // An untrained sigmoid head says 0.5 everywhere; the dataset's mean weight is ~0.1.
    let mean_weight = (0..target_data.manifest.frames)
        .map(|i| target_data.weights(i).unwrap().iter().sum::<f32>())
        .sum::<f32>()
        / (target_data.manifest.frames * ben.rig.shape_count()) as f32;
    eprintln!("mean training weight {mean_weight:.4}");
    assert!(check.bpnet_mean < 0.25 * mean_weight, "BPNet on the neutral: {check:?}");
    assert!(check.bpnet_max.0 < 0.15, "BPNet on the neutral: {check:?}");
    assert!(check.ours_mean < 0.5 * mean_weight, "the chain on the neutral: {check:?}");

    // The reenacted neutral is nearer the target's neutral than the target's own training
    // images are on average.
    let neutral = nets
        .render_target(
            &blendshape::Animation::new(
                ben.rig.shape_names().map(str::to_string).collect(),
                30.0,
                vec![0.0; ben.rig.shape_count()],
            )
            .unwrap(),
        )
        .unwrap()
        .remove(0);
    let spread = (0..target_data.manifest.frames)
        .map(|i| {
            let image = target_data.image(i).unwrap();
            image.iter().zip(&neutral).map(|(&a, &b)| (a as f64 - b as f64).abs()).sum::<f64>()
                / (255.0 * image.len() as f64)
        })
        .sum::<f64>()
        / target_data.manifest.frames as f64;
    eprintln!("training images vs the neutral render: MAE {spread:.4}");
    assert!(
        check.reenacted_mae < 0.6 * spread,
        "reenacted neutral {} vs spread {spread}",
        check.reenacted_mae
    );
    let _ = std::fs::remove_dir_all(out);
}
