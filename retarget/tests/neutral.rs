//! Both chains at small scale on built-in rigs. ReenactNet + BPNet at the smallest scale where
//! it reliably works (32², 400
//! performance-like poses per rig, 800 steps of each network, the source aligned as `fit` does):
//! neutral in, neutral out — the target BPNet reads the target's neutral render as weights near
//! 0, ReenactNet maps the source's neutral render near the target's, the whole chain gives
//! near-0 weights for the source's neutral frame (trained on dense poses alone, BPNet reads
//! expression into the neutral face and this fails) — and on a held-out take the chain removes
//! a good share of the neutral pose's vertex error against the exact ground truth (52–61% over
//! four seeds; 12% with 500 ReenactNet and 600 BPNet steps, 0% with 300 and 500: the test fails
//! when the chain stops carrying the expression). The default motion chain at the same poses
//! and BPNet steps (seconds: no ReenactNet) the same way.

use blendshape::PoseMixture;
use retarget::dataset::{build, Dataset, DatasetSpec, FrameSource};
use retarget::eval::{EvalSpec, GroundTruth};
use retarget::recipe::Recipe;
use retarget::retargeter::{NetworkRetargeter, TrainedModels};
use retarget::train::{train_bpnet, train_reenact, Images, RunOptions};
use retarget::view::View;
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-neutral-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn neutral_in_neutral_out_and_the_chain_beats_the_neutral() {
    let (ada, ben) =
        (blendshape::procedural::builtin("ada").unwrap(), blendshape::procedural::builtin("ben").unwrap());
    let out = temp_dir("chain");
    let recipe = Recipe::reenactnet().at_test_scale();
    let spec = DatasetSpec { frames: 400, seed: 3, view: View::new(recipe.size, true) };
    let make = |built: &blendshape::procedural::BuiltinRig, name: &str| {
        let dir = out.join(name);
        let source = FrameSource::Mixture(built.expression_space(), PoseMixture::performance());
        build(&built.rig, &source, &spec, &dir, None, |_, _| {}).unwrap();
        Dataset::open(&dir).unwrap()
    };
    let (source_data, target_data) = (make(&ada, "ada"), make(&ben, "ben"));
    let run = RunOptions::default();

    let recipe = Recipe { seed: 5, ..recipe };
    let mut bp = recipe.bpnet_config(&ben.rig);
    bp.weight_loss = "l2".parse().unwrap();
    bp.batch = 16;
    train_bpnet(&ben.rig, &[Images::whole(&target_data)], bp, 800, &out.join("bp"), &run).unwrap();
    let mut reenact = recipe.reenact_config().unwrap();
    reenact.batch = 16;
    assert!(reenact.align_source, "registered onto the target's layout, as the recipes train");
    let (source_images, target_images) = (Images::whole(&source_data), Images::whole(&target_data));
    train_reenact(source_images, target_images, reenact, 800, &out.join("reenact"), &run).unwrap();

    let nets = NetworkRetargeter::load(
        &ada.rig,
        &ben.rig,
        Some(&out.join("reenact/checkpoint.ckpt")),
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

    // And the chain carries the expression: on a held-out take, ours is nearer the exact
    // ground truth than the face that does not move.
    let models = TrainedModels {
        reenact: Some(out.join("reenact/checkpoint.ckpt")),
        target_bpnet: out.join("bp/checkpoint.ckpt"),
        ..TrainedModels::default()
    };
    assert_removes_over_a_third(&ada, &ben, &models);
    let _ = std::fs::remove_dir_all(out);
}

/// On a held-out take, `models` are nearer the exact ground truth than the face that does not
/// move, by over a third of the neutral's vertex error.
fn assert_removes_over_a_third(
    ada: &blendshape::procedural::BuiltinRig,
    ben: &blendshape::procedural::BuiltinRig,
    models: &TrainedModels,
) {
    let space = ada.expression_space();
    let sampled = space.sample_animation(90, 30.0, Default::default(), 11).unwrap();
    let take = retarget::SourceTake::on_rig(sampled, &ada.rig).unwrap();
    let truth = GroundTruth::builtin(ada, ben);
    let spec = EvalSpec {
        truth: Some(&truth),
        rbf_poses: Vec::new(),
        models: Some(models),
        ..EvalSpec::new("the chain against the neutral", &ada.rig, &ben.rig, &take, &space)
    };
    let evaluation = retarget::eval::evaluate(&spec).unwrap();
    let error = |method: retarget::eval::Method| {
        evaluation.scores.iter().find(|s| s.method == method).map(|s| s.mean_vertex_error).unwrap()
    };
    let removed = 1.0 - error(retarget::OURS) / error(retarget::eval::NEUTRAL);
    eprintln!("ours removes {:.1}% of the neutral's vertex error", 100.0 * removed);
    assert!(removed > 0.3, "the chain removes {:.1}% of the neutral's error", 100.0 * removed);
}

/// The default chain — no ReenactNet, the target's BPNet reading the source's motion images
/// registered onto its layout — at the same small scale through [`retarget::fit::fit`]: neutral
/// in, neutral out, and on a held-out take against the exact ground truth it removes a good
/// share of the neutral pose's vertex error.
#[test]
fn the_motion_chain_reads_the_neutral_as_neutral_and_beats_the_neutral() {
    use retarget::fit::{fit, FitRig};
    use retarget::recipe::{BpNetPlan, Poses};
    use retarget::{Pair, RigSpec};
    let out = temp_dir("motion");
    let tiny = Recipe::tiny();
    let recipe = Recipe {
        seed: 5,
        bpnet: BpNetPlan { poses: Poses { frames: 400, ..tiny.bpnet.poses }, steps: 800, ..tiny.bpnet },
        ..tiny
    };
    assert!(recipe.reenact.is_none() && recipe.patch.is_none(), "the default chain");
    let (ada_spec, ben_spec) = (RigSpec::Builtin("ada".into()), RigSpec::Builtin("ben".into()));
    let (ada, ben) =
        (blendshape::procedural::builtin("ada").unwrap(), blendshape::procedural::builtin("ben").unwrap());
    let rigs = Pair {
        source: FitRig { spec: &ada_spec, rig: &ada.rig },
        target: FitRig { spec: &ben_spec, rig: &ben.rig },
    };
    let bundle = fit(rigs, &recipe, &out, &RunOptions::default(), |_| {}).unwrap();
    let nets = bundle.retargeter(Pair { source: &ada.rig, target: &ben.rig }, Default::default()).unwrap();
    let check = nets.neutral_check().unwrap();
    eprintln!("{check:?}");
    // Both rigs at rest move nowhere: the two neutral motion images are the same image.
    assert_eq!(check.reenacted_mae, 0.0, "{check:?}");
    assert!(check.bpnet_max.0 < 0.15 && check.ours_max.0 < 0.15, "the neutral read as neutral: {check:?}");
    assert_removes_over_a_third(&ada, &ben, &bundle.models());
    let _ = std::fs::remove_dir_all(out);
}
