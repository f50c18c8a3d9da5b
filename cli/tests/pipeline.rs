//! The learned pipeline across crates: BPNet's rendering-loss gradient against finite
//! differences, and the whole chain end to end on tiny built-in rigs.

use cli::dataset::{build, Dataset, DatasetSpec, FrameSource};
use cli::pipeline::RasterRenderingLoss;
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-pipeline-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn rendering_loss_gradient_matches_finite_differences() {
    let ben = blendshape::procedural::builtin("ben").unwrap();
    let dir = temp_dir("fd");
    let spec = DatasetSpec { frames: 3, size: 48, seed: 11, shadows: true, jitter: Default::default() };
    build(&ben.rig, &FrameSource::Sampled(ben.expression_space()), &spec, &dir, |_, _| {}).unwrap();
    let data = Dataset::open(&dir).unwrap();
    let loss = RasterRenderingLoss::new(&ben.rig, &data).unwrap();
    let k = ben.rig.shape_count();
    // A prediction away from the sample's own weights, so the image residual is not zero.
    let truth = data.weights(1).unwrap();
    let w: Vec<f32> = (0..k).map(|j| (truth[j] * 0.5 + 0.15 + 0.02 * j as f32).min(0.9)).collect();
    let (value, grad) = loss.evaluate(1, &w).unwrap();
    assert!(value > 1e-3, "residual {value}");
    let h = 2e-3;
    let fd: Vec<f32> = (0..k)
        .map(|j| {
            let (mut a, mut b) = (w.clone(), w.clone());
            a[j] += h;
            b[j] -= h;
            ((loss.evaluate(1, &a).unwrap().0 - loss.evaluate(1, &b).unwrap().0) / (2.0 * h as f64)) as f32
        })
        .collect();
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let diff: Vec<f32> = grad.iter().zip(&fd).map(|(a, b)| a - b).collect();
    let relative = norm(&diff) / norm(&fd);
    let cosine = grad.iter().zip(&fd).map(|(a, b)| a * b).sum::<f32>() / (norm(&grad) * norm(&fd));
    for j in 0..k {
        eprintln!("{:>14} analytic {:+.5} fd {:+.5}", ben.rig.shape_names().nth(j).unwrap(), grad[j], fd[j]);
    }
    eprintln!("relative error {relative:.4}, cosine {cosine:.5}");
    // Finite differences also see pixels change coverage at the silhouette, which the gradient
    // (visibility held fixed, as in the paper's renderer) does not.
    assert!(relative < 0.03 && cosine > 0.999, "relative {relative}, cosine {cosine}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_whole_chain_runs_end_to_end_on_tiny_rigs() {
    use blendshape::Animation;
    use cli::pipeline::{NetworkRetargeter, RunOptions, Scale};
    let out = temp_dir("e2e");
    let options = cli::DemoOptions {
        frames: 24,
        out: out.clone(),
        networks: Some(Scale::tiny()),
        ..cli::DemoOptions::default()
    };
    let report = cli::demo(&options).unwrap();
    let ours = report.scores.iter().find(|s| s.method == cli::OURS).expect("the networks' row");
    assert!(ours.weight_mae.is_finite() && ours.render_ssim.is_finite(), "{ours:?}");
    let figures = report.networks.as_ref().unwrap();
    assert!(figures.cycle_mae > 0.0 && figures.cycle_mae < 1.0 && figures.cycle_ssim <= 1.0, "{figures:?}");
    assert_eq!(figures.ablation.len(), 3);
    assert!(figures.ablation.iter().all(|(_, psnr, ssim)| psnr.is_finite() && *ssim > 0.0), "{figures:?}");
    for file in &report.files {
        assert!(file.is_file(), "{} missing", file.display());
    }
    let text = |p: &str| std::fs::read_to_string(out.join(p)).unwrap();
    let ours_csv =
        Animation::parse_csv(&text("target-ours.csv"), &out.join("target-ours.csv"), 30.0).unwrap();
    assert_eq!(ours_csv.frame_count(), 24);
    let ben = blendshape::procedural::builtin("ben").unwrap();
    let ada = blendshape::procedural::builtin("ada").unwrap();
    assert_eq!(ours_csv.channels().len(), ben.rig.shape_count());
    let json: serde_json::Value = serde_json::from_str(&text("networks.json")).unwrap();
    assert_eq!(json["scale"]["name"], "tiny");
    let md = text("report.md");
    assert!(
        md.contains(cli::OURS) && md.contains("BPNet loss ablation") && md.contains("Cycle consistency"),
        "{md}"
    );
    let grid = image::open(out.join("networks.png")).unwrap();
    assert_eq!((grid.width(), grid.height()), (4 * 34 + 2, 6 * 34 + 2));
    for model in
        ["reenactnet", "bpnet-target-both", "bpnet-source-both", "bpnet-target-l_w", "bpnet-target-l_r"]
    {
        let dir = out.join("models").join(model);
        let ckpt = trainkit::Checkpoint::read(&dir.join("checkpoint.ckpt")).unwrap();
        assert_eq!(ckpt.meta.step, 6, "{model}");
        assert_eq!(std::fs::read_to_string(dir.join("loss.csv")).unwrap().lines().count(), 7, "{model}");
        image::open(dir.join("loss.png")).unwrap();
    }

    // Bad input: models that do not fit the rigs, and a missing model, are named.
    let models = out.join("models");
    let reenact = models.join("reenactnet/checkpoint.ckpt");
    let target_bp = models.join("bpnet-target-both/checkpoint.ckpt");
    let err = NetworkRetargeter::load(&ben.rig, &ada.rig, &reenact, &target_bp, None, true).err().unwrap();
    let msg = format!("{err:#}");
    assert!(msg.contains("bpnet-target-both") && msg.contains("predicts 20 weights"), "{msg}");
    let err = NetworkRetargeter::load(&ada.rig, &ben.rig, &models.join("nope.ckpt"), &target_bp, None, true)
        .err()
        .unwrap();
    assert!(format!("{err:#}").contains("nope.ckpt"), "{err:#}");

    // An animation with a channel no rig has: reported, the rest retargeted.
    let mut names: Vec<String> = ada.rig.shape_names().map(str::to_string).collect();
    names.push("notAShape".into());
    let take = Animation::new(names, 30.0, vec![0.3; 2 * (ada.rig.shape_count() + 1)]).unwrap();
    let source_names: Vec<&str> = ada.rig.shape_names().collect();
    let map = blendshape::ChannelMap::by_name(take.channels(), &source_names);
    assert!(map.report.to_string().contains("notAShape"), "{}", map.report);
    let on_source = take.map_to_rig(&map, &ada.rig, (0.0, 1.0), blendshape::WeightPolicy::Clamp).unwrap();
    let nets = NetworkRetargeter::load(&ada.rig, &ben.rig, &reenact, &target_bp, None, true).unwrap();
    assert_eq!(nets.retarget(&on_source).unwrap().animation.frame_count(), 2);

    // An interrupted training run leaves a checkpoint, and resuming finishes it.
    let source = Dataset::open(&out.join("data/source")).unwrap();
    let target = Dataset::open(&out.join("data/target")).unwrap();
    let dir = out.join("interrupted");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let run = RunOptions { resume: false, progress: false, stop: Some(stop.clone()) };
    let config = Scale::tiny().reenact_config(1);
    let err = cli::pipeline::train_reenact(&source, &target, config.clone(), 4, &dir, &run).unwrap_err();
    assert!(format!("{err:#}").contains("interrupted at step 0 of 4"), "{err:#}");
    stop.store(false, std::sync::atomic::Ordering::SeqCst);
    let done =
        cli::pipeline::train_reenact(&source, &target, config, 4, &dir, &RunOptions { resume: true, ..run })
            .unwrap();
    assert_eq!((done.start_step, done.steps), (0, 4));
    let _ = std::fs::remove_dir_all(out);
}
