//! The learned pipeline across crates: BPNet's rendering-loss gradient against finite
//! differences, and the whole chain end to end on tiny built-in rigs.

use retarget::dataset::{build, Dataset, DatasetSpec, FrameSource};
use retarget::render_loss::RasterRenderingLoss;
use retarget::view::View;
use std::path::{Path, PathBuf};

fn rows_named(scores: &serde_json::Value, method: &str) -> bool {
    scores["scores"].as_array().unwrap().iter().any(|r| r["method"] == method)
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-pipeline-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn rendering_loss_gradient_matches_finite_differences() {
    let ben = blendshape::procedural::builtin("ben").unwrap();
    let dir = temp_dir("fd");
    let spec = DatasetSpec { frames: 3, seed: 11, view: View::new(48, true).with_jitter(Default::default()) };
    build(&ben.rig, &FrameSource::Sampled(ben.expression_space()), &spec, &dir, None, |_, _| {}).unwrap();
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
    for j in 0..k {
        eprintln!("{:>14} analytic {:+.5} fd {:+.5}", ben.rig.shape_names().nth(j).unwrap(), grad[j], fd[j]);
    }
    // Finite differences also see pixels change coverage where the chin slides over the neck
    // and the lips part, which the gradient (visibility held fixed, as in the paper's renderer)
    // does not: the jaw shapes, whose motion is mostly that, are left out of the comparison.
    let keep: Vec<usize> =
        (0..k).filter(|&j| !ben.rig.shape_names().nth(j).unwrap().starts_with("jaw")).collect();
    let (grad, fd): (Vec<f32>, Vec<f32>) = keep.iter().map(|&j| (grad[j], fd[j])).unzip();
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let diff: Vec<f32> = grad.iter().zip(&fd).map(|(a, b)| a - b).collect();
    let relative = norm(&diff) / norm(&fd);
    let cosine = grad.iter().zip(&fd).map(|(a, b)| a * b).sum::<f32>() / (norm(&grad) * norm(&fd));
    eprintln!("relative error {relative:.4}, cosine {cosine:.5} over {} shapes", keep.len());
    assert!(keep.len() == k - 3 && relative < 0.03 && cosine > 0.999, "relative {relative}, cosine {cosine}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_whole_chain_runs_end_to_end_on_tiny_rigs() {
    use blendshape::Animation;
    use retarget::recipe::Recipe;
    use retarget::retargeter::NetworkRetargeter;
    use retarget::train::{Images, RunOptions};
    let out = temp_dir("e2e");
    // ReenactNet's chain with the loss ablation, the whole face alone (the paper's settings at
    // test scale); the patch has its own test below, the default chain `fit`'s tests.
    let recipe = Recipe::paper().at_test_scale();
    assert!(recipe.reenact.is_some() && recipe.patch.is_none());
    let options = retarget::DemoOptions {
        frames: 24,
        out: out.clone(),
        networks: Some(recipe.clone()),
        ..retarget::DemoOptions::default()
    };
    let report = retarget::demo(&options).unwrap();
    let ours = report.scores.iter().find(|s| s.method == retarget::OURS).expect("the networks' row");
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
    assert_eq!(json["recipe"], "paper");
    // The built-in pair's ground truth is known, so ReenactNet alone is scored.
    let (reenacted, neutral) = figures.reenactment_region.expect("ReenactNet-alone scores");
    assert!(reenacted > 0.0 && reenacted < 1.0 && neutral > 0.0 && neutral < 1.0, "{figures:?}");
    assert_eq!(json["reenactment_region"][0].as_f64(), Some(reenacted));
    let md = text("report.md");
    assert!(
        md.contains(&retarget::OURS.label())
            && md.contains("BPNet loss ablation")
            && md.contains("Cycle consistency"),
        "{md}"
    );
    let grid = image::open(out.join("networks.png")).unwrap();
    assert_eq!((grid.width(), grid.height()), (4 * 34 + 2, 6 * 34 + 2));
    // The ablation's `L_w` network would be the reader itself: it is.
    assert!(!out.join("models/ablation-l_w").exists());
    for model in ["reenactnet", "bpnet-target", "bpnet-source", "ablation-both", "ablation-l_r"] {
        let dir = out.join("models").join(model);
        let ckpt = trainkit::Checkpoint::read(&dir.join("checkpoint.ckpt")).unwrap();
        assert_eq!(ckpt.meta.step, 6, "{model}");
        assert_eq!(std::fs::read_to_string(dir.join("loss.csv")).unwrap().lines().count(), 7, "{model}");
        image::open(dir.join("loss.png")).unwrap();
        let train = &ckpt.meta.config["train"];
        if model == "reenactnet" {
            // The demo registers the source onto the target's layout, as `fit` does.
            let config: autoenc::ReenactTrainConfig = serde_json::from_value(train.clone()).unwrap();
            assert!(config.align_source && config.network.source_alignment.is_some(), "{config:?}");
        } else {
            // The BPNets learn from their own performance-pose sets with `L_w`'s L2 form.
            assert_eq!(train["weight_loss"], "l2", "{model}");
            assert_eq!(ckpt.meta.config["images"], recipe.bpnet.poses.frames, "{model}");
        }
    }

    assert!(out.join("error-maps.png").is_file() && out.join("curves/reenactnet.png").is_file());
    let scores: serde_json::Value = serde_json::from_str(&text("scores.json")).unwrap();
    let rows = scores["scores"].as_array().unwrap();
    let [raw_row, ours_row] = [&rows[rows.len() - 2], &rows[rows.len() - 1]];
    assert_eq!(
        (&raw_row["method"], &ours_row["method"]),
        (&retarget::eval::OURS_UNCALIBRATED.label().into(), &retarget::OURS.label().into())
    );
    assert_eq!(ours_row["per_channel"].as_array().unwrap().len(), ben.rig.shape_count());

    // The `eval` command on those models, settings from a config file, a Live Link take with a
    // channel no rig has.
    let take = out.join("take.csv");
    std::fs::write(
        &take,
        "Timecode,BlendShapeCount,JawOpen,EyeBlinkLeft,NotAChannel\n\
         00:00:00:00.000,3,0.1,0.0,1\n00:00:00:01.000,3,0.8,1.0,1\n00:00:00:02.000,3,0.4,0.5,1\n",
    )
    .unwrap();
    let m = |p: &str| out.join("models").join(p).join("checkpoint.ckpt").display().to_string();
    let config = out.join("eval.toml");
    std::fs::write(
        &config,
        format!(
            "[eval]\nreenact = {:?}\nbpnet = {:?}\nsource-bpnet = {:?}\nablation = [{:?}, {:?}]\ntest-data = {:?}\n\
             rbf-poses = \"31,22\"\n",
            m("reenactnet"),
            m("bpnet-target"),
            m("bpnet-source"),
            m("bpnet-target"),
            m("ablation-both"),
            out.join("data/test-target").display().to_string()
        ),
    )
    .unwrap();
    let report_dir = out.join("eval");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .args([
            "eval",
            "--config",
            config.to_str().unwrap(),
            "--source",
            "builtin:ada",
            "--target",
            "builtin:ben",
        ])
        .args(["--animation", take.to_str().unwrap(), "--out", report_dir.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("NotAChannel") && stdout.contains("cycle consistency"), "{stdout}");
    let md = std::fs::read_to_string(report_dir.join("report.md")).unwrap();
    assert!(
        md.contains("| l_w |")
            && md.contains("RBF cross-mapping (k = 22)")
            && md.contains(&retarget::OURS.label()),
        "{md}"
    );
    assert!(md.contains("always returned the neutral pose would score"), "{md}");
    // Ground truth is known for the built-in pair: the translation alone is scored against it,
    // and BPNet on the ground-truth renders bounds the networks.
    assert!(
        md.contains("The translation alone") && md.contains(&retarget::eval::BPNET_ON_TRUTH.label()),
        "{md}"
    );
    let scores: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report_dir.join("scores.json")).unwrap()).unwrap();
    let [reenacted, neutral] =
        [0, 1].map(|i| scores["networks"]["reenactment"][i]["region_mae"].as_f64().unwrap());
    assert!(reenacted > 0.0 && neutral > 0.0 && reenacted < 1.0, "{reenacted} {neutral}");
    let [paired, unpaired] =
        ["paired", "unpaired"].map(|k| scores["networks"]["latent"][k].as_f64().unwrap());
    assert!(paired.is_finite() && unpaired > 0.0 && md.contains("Shared latent"), "{paired} {unpaired}");
    assert!(stdout.contains("the translation alone (the images the target's BPNet reads)"), "{stdout}");
    assert!(stdout.contains("neutral-pose reference"), "{stdout}");
    assert!(
        stdout.contains("where the expression shows") && md.contains("where the source's expression shows"),
        "{stdout}\n{md}"
    );
    let ours = Animation::read(&report_dir.join("target-ours.csv"), 60.0).unwrap();
    assert_eq!((ours.frame_count(), ours.channels().len()), (3, ben.rig.shape_count()));
    assert!(scores["truth_jitter"]["vertices"].as_f64().unwrap() > 0.0, "{scores}");
    assert!(rows_named(&scores, &retarget::eval::OURS_UNSMOOTHED.label()), "the unsmoothed row is scored");
    assert!(report_dir.join("over-time.png").is_file() && report_dir.join("preview.gif").is_file());

    // `retarget` through the networks: head and eye rotations pass through exactly, a profile
    // changes exactly the channels it names, and the whole take is previewed as a GIF.
    let rotating = out.join("rotating.csv");
    let rows: String = (0..12)
        .map(|f| {
            format!(
                "00:00:00:{f:02}.000,2,{:.3},{:.3},{},{}\n",
                f as f32 / 12.0,
                0.5,
                0.1 + f as f32 * 0.0123457,
                -0.0312345
            )
        })
        .collect();
    std::fs::write(
        &rotating,
        format!("Timecode,BlendShapeCount,JawOpen,EyeBlinkLeft,HeadYaw,LeftEyePitch\n{rows}"),
    )
    .unwrap();
    let profile = out.join("profile.toml");
    std::fs::write(
        &profile,
        "[channels.jawOpen]\ngain = 0.5\noffset = 0.1\n[channels.eyeBlink]\nmax = 0.2\n",
    )
    .unwrap();
    let run_retarget = |extra: &[&str], csv: &Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"))
            .args(["retarget", "--source", "builtin:ada", "--target", "builtin:ben"])
            .args(["--reenact", &m("reenactnet"), "--bpnet", &m("ablation-both")])
            .args(["--animation", rotating.to_str().unwrap(), "--out", csv.to_str().unwrap()])
            .args(extra)
            .output()
            .unwrap()
    };
    let retarget = |extra: &[&str], csv: &Path| {
        let run = run_retarget(extra, csv);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        Animation::read(csv, 60.0).unwrap()
    };
    let gif = out.join("take.gif");
    let plain = retarget(&["--preview", gif.to_str().unwrap()], &out.join("plain.csv"));
    let profiled = retarget(&["--profile", profile.to_str().unwrap()], &out.join("profiled.csv"));
    let source = Animation::read(&rotating, 60.0).unwrap();
    assert_eq!(plain.rotations().unwrap(), source.rotations().unwrap(), "rotations bit for bit");
    assert_eq!(plain.timecodes(), source.timecodes());
    for f in 0..12 {
        for (c, name) in plain.channels().iter().enumerate() {
            let (w, p) = (plain.frame(f)[c], profiled.frame(f)[c]);
            let expected = match name.as_str() {
                "jawOpen" => (0.5 * w + 0.1).clamp(0.0, 1.0),
                "eyeBlink" => w.min(0.2),
                _ => w,
            };
            assert_eq!(p, expected, "frame {f}, channel {name}");
        }
    }
    let mut decoder = gif::DecodeOptions::new().read_info(std::fs::File::open(&gif).unwrap()).unwrap();
    // Source | target at 256², under an 18-pixel band of labels, over one of the frame and time.
    assert_eq!((decoder.width(), decoder.height()), (512, 18 + 256 + 18), "source | target at 256²");
    let mut frames = 0;
    while decoder.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    assert_eq!(frames, 6, "12 frames at 60 frames/s play as 6 at 30");
    // A misspelt profile channel is named before any work; so is an unknown preview format.
    std::fs::write(&profile, "[channels.jawOpn]\ngain = 2\n").unwrap();
    for (extra, needle) in
        [(["--profile", profile.to_str().unwrap()], "jawOpn"), (["--preview", "x.jpg"], "x.jpg")]
    {
        let run = run_retarget(&extra, &out.join("bad.csv"));
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success() && stderr.contains(needle), "{stderr}");
    }

    // A config key the command lacks is named with its file.
    std::fs::write(&config, "[eval]\nbogus = 1\n").unwrap();
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .args(["--config", config.to_str().unwrap(), "eval", "--source", "builtin:ada"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("eval.toml") && stderr.contains("`bogus`"), "{stderr}");

    // The suite: the take above in a folder, plus the four generated styles, one report each
    // and a summary over them.
    let suite_dir = out.join("suite-takes");
    std::fs::create_dir_all(&suite_dir).unwrap();
    std::fs::copy(&take, suite_dir.join("take.csv")).unwrap();
    let suite_out = out.join("suite");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .args(["eval", "--source", "builtin:ada", "--target", "builtin:ben", "--reenact", &m("reenactnet")])
        .args(["--bpnet", &m("ablation-both"), "--suite", suite_dir.to_str().unwrap()])
        .args(["--out", suite_out.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(suite_out.join("summary.json")).unwrap()).unwrap();
    let takes = summary["takes"].as_array().unwrap();
    let names: Vec<&str> = takes.iter().map(|t| t["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        ["take", "generated-blinks", "generated-speech", "generated-sparse", "generated-dense"]
    );
    // "Neutral in, neutral out" is a property of the networks, not of the take: every take's
    // report gives the same figures, and its mean is the mean of the weights it lists.
    let neutral_checks: Vec<serde_json::Value> = names
        .iter()
        .map(|name| {
            let text = std::fs::read_to_string(suite_out.join(name).join("scores.json")).unwrap();
            serde_json::from_str::<serde_json::Value>(&text).unwrap()["networks"]["neutral"].clone()
        })
        .collect();
    assert!(neutral_checks.iter().all(|c| c == &neutral_checks[0]), "{neutral_checks:?}");
    let weights: Vec<f64> =
        neutral_checks[0]["bpnet_weights"].as_array().unwrap().iter().map(|w| w.as_f64().unwrap()).collect();
    assert_eq!(weights.len(), ben.rig.shape_count());
    let mean = weights.iter().sum::<f64>() / weights.len() as f64;
    assert!((neutral_checks[0]["bpnet_mean"].as_f64().unwrap() - mean).abs() < 1e-6, "{neutral_checks:?}");
    // The summary is the per-take figures combined: ours' mean and worst take are those of its
    // per-take rows.
    let overall = summary["overall"].as_array().unwrap();
    let ours = overall.iter().find(|m| m["method"] == retarget::OURS.label()).expect("ours in the summary");
    let neutral = overall.iter().find(|m| m["method"] == retarget::eval::NEUTRAL.label()).unwrap();
    assert_eq!(neutral["mean_removed"].as_f64(), Some(0.0));
    let ours_row = |take: &serde_json::Value| -> serde_json::Value {
        let rows = take["scores"].as_array().unwrap();
        rows.iter().find(|s| s["method"] == retarget::OURS.label()).unwrap().clone()
    };
    let per_take: Vec<(String, f64)> = takes
        .iter()
        .map(|t| (t["name"].as_str().unwrap().to_string(), ours_row(t)["removed"].as_f64().unwrap()))
        .collect();
    let mean = per_take.iter().map(|(_, r)| r).sum::<f64>() / per_take.len() as f64;
    let worst = per_take.iter().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    assert!((ours["mean_removed"].as_f64().unwrap() - mean).abs() < 1e-5, "{ours} vs {per_take:?}");
    assert_eq!(ours["worst_take"].as_str(), Some(worst.0.as_str()), "{ours} vs {per_take:?}");
    assert!(overall.iter().any(|m| m["method"] == retarget::eval::BPNET_ON_TRUTH.label()));
    // The headline is the mean over every part of every take that moves it: ours' equals the
    // mean of its per-take part figures that are shares removed (still parts left out).
    let parts = summary["parts"].as_array().expect("the target's face parts");
    assert_eq!(parts.len(), 5, "{parts:?}");
    let part_shares: Vec<f64> = takes
        .iter()
        .flat_map(|t| {
            let parts = ours_row(t)["parts"].as_array().unwrap().clone();
            parts.iter().filter_map(|p| p["figure"]["removed"].as_f64()).collect::<Vec<_>>()
        })
        .collect();
    assert!(!part_shares.is_empty());
    let parts_mean = part_shares.iter().sum::<f64>() / part_shares.len() as f64;
    assert!((ours["mean_removed_over_parts"].as_f64().unwrap() - parts_mean).abs() < 1e-5, "{ours}");
    let md = std::fs::read_to_string(suite_out.join("summary.md")).unwrap();
    assert!(
        md.contains("generated-speech") && md.contains("mean removed") && md.contains("left brow"),
        "{md}"
    );
    image::open(suite_out.join("summary.png")).unwrap();
    image::open(suite_out.join("parts.png")).unwrap();
    assert!(stdout.contains("share of the neutral's error removed") && stdout.contains("L brow"), "{stdout}");
    // A suite needs a ground truth; `--suite` and `--animation` exclude each other.
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .args(["eval", "--source", "builtin:ada", "--target", "builtin:ben", "--truth", "none"])
        .args(["--suite", suite_dir.to_str().unwrap(), "--out", out.join("suite-none").to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("ground truth"), "{stderr}");

    // Performance-like sampled poses, and a BPNet trained on them with the squared weight loss
    // and scored on the demo's held-out renders.
    let bin = || std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"));
    let dense = out.join("data/dense");
    let run = bin()
        .args(["dataset", "--rig", "builtin:ben", "--frames", "24", "--size", "32"])
        .args(["--out", dense.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let manifest = std::fs::read_to_string(dense.join("manifest.json")).unwrap();
    assert!(
        manifest.contains("sampled, poses neutral=0.1,subtle=0.25"),
        "the default is `performance`: {manifest}"
    );
    // `dense` names itself as `--active-shapes 15` did, so datasets made before still resume.
    let old_style = out.join("data/dense-15");
    let run = bin()
        .args(["dataset", "--rig", "builtin:ben", "--frames", "2", "--size", "32", "--poses", "dense"])
        .args(["--out", old_style.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let manifest = std::fs::read_to_string(old_style.join("manifest.json")).unwrap();
    assert!(manifest.contains("\"sampled, 15 active shapes per pose\""), "{manifest}");
    let run = bin()
        .args(["dataset", "--rig", "builtin:ben", "--frames", "2", "--size", "32", "--poses", "grimace=1"])
        .args(["--out", out.join("data/bad-poses").to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("`grimace` is not a regime"), "{stderr}");
    let run = bin()
        .args(["dataset", "--rig", "builtin:ben", "--frames", "2", "--size", "32", "--jitter", "nan"])
        .args(["--out", out.join("data/bad-jitter").to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("--jitter must be"), "{stderr}");
    let bp_dir = out.join("models/bpnet-dense");
    let run = bin()
        .args(["train", "bpnet", "--rig", "builtin:ben", "--dataset", dense.to_str().unwrap()])
        .args(["--test-data", out.join("data/test-target").to_str().unwrap(), "--quality", "demo"])
        .args(["--steps", "3", "--loss", "l_w", "--weight-loss", "l2", "--out", bp_dir.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("held-out weight MAE"), "{stdout}");
    let held: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bp_dir.join("held-out.json")).unwrap()).unwrap();
    assert_eq!(held["per_shape"].as_array().unwrap().len(), ben.rig.shape_count());
    assert!(held["mae"].as_f64().unwrap() > 0.0 && held["zero_mae"].as_f64().unwrap() > 0.0);
    // Resuming on a dataset rendered in another view (no shadows) is refused naming it.
    let unshadowed = out.join("data/unshadowed");
    let run = bin()
        .args(["dataset", "--rig", "builtin:ben", "--frames", "24", "--size", "32", "--no-shadows"])
        .args(["--out", unshadowed.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let run = bin()
        .args(["train", "bpnet", "--rig", "builtin:ben", "--dataset", unshadowed.to_str().unwrap()])
        .args(["--quality", "demo", "--steps", "6", "--loss", "l_w", "--weight-loss", "l2", "--resume"])
        .args(["--out", bp_dir.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("no shadows"), "{stderr}");
    // ReenactNet step by step, with its batch, rate and alignment: the checkpoint records them;
    // the settings that measured no gain are gone from the command.
    let (source_data, target_data) = (out.join("data/reenact-source"), out.join("data/reenact-target"));
    let reenact_dir = out.join("models/reenact-step");
    let reenact = |extra: &[&str], out: &Path| {
        bin()
            .args(["train", "reenact", "--source", source_data.to_str().unwrap()])
            .args(["--target", target_data.to_str().unwrap(), "--quality", "paper", "--steps", "2"])
            .args(["--lr", "0.002", "--batch", "3", "--align-source"])
            .args(extra)
            .args(["--out", out.to_str().unwrap()])
            .output()
            .unwrap()
    };
    let run = reenact(&[], &reenact_dir);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let ckpt = trainkit::Checkpoint::read(&reenact_dir.join("checkpoint.ckpt")).unwrap();
    let config: autoenc::ReenactTrainConfig =
        serde_json::from_value(ckpt.meta.config["train"].clone()).unwrap();
    assert_eq!((config.learning_rate, config.batch), (0.002, 3));
    assert!(config.align_source && config.network.source_alignment.is_some(), "{config:?}");
    let log = std::fs::read_to_string(reenact_dir.join("loss.csv")).unwrap();
    assert!(log.starts_with("step,recon,recon_source,recon_target\n"), "{log}");
    for removed in ["--recon-loss", "--latent-match", "--expression-focus"] {
        let run = reenact(&[removed, "1"], &out.join("models/reenact-removed"));
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success() && stderr.contains(removed), "{stderr}");
    }

    let run = bin()
        .args(["train", "bpnet", "--rig", "builtin:ben", "--dataset", dense.to_str().unwrap()])
        .args(["--weight-loss", "l3", "--out", bp_dir.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("weight loss \"l3\""), "{stderr}");

    // Bad input: models that do not fit the rigs, and a missing model, are named.
    let models = out.join("models");
    let reenact = models.join("reenactnet/checkpoint.ckpt");
    let target_bp = models.join("ablation-both/checkpoint.ckpt");
    // Checkpoints record the rigs their images came from: the ada → ben ReenactNet is refused
    // for another source rig, naming both, and so is the target BPNet for another target.
    let cleo = blendshape::procedural::builtin("cleo").unwrap();
    let err =
        NetworkRetargeter::load(&cleo.rig, &ben.rig, Some(&reenact), &target_bp, None, None).err().unwrap();
    let msg = err.chain();
    assert!(msg.contains("trained on source rig ada@") && msg.contains("not on cleo"), "{msg}");
    let err = retarget::train::load_bpnet(&target_bp, &ada.rig).err().unwrap();
    let msg = err.chain();
    assert!(msg.contains("ablation-both") && msg.contains("ben@") && msg.contains("not on ada"), "{msg}");
    let ckpt = trainkit::Checkpoint::read(&reenact).unwrap();
    assert!(ckpt.meta.config["target_rig"].as_str().unwrap().starts_with("ben@"), "{:?}", ckpt.meta.config);
    // And the view their images were rendered in: retargeting without shadows, for networks
    // trained with them, is refused naming both views.
    let view = ckpt.meta.config["target_view"].as_str().unwrap().to_string();
    assert_eq!(view, "32² images, shadows, framing v2");
    let err = NetworkRetargeter::load(&ada.rig, &ben.rig, Some(&reenact), &target_bp, None, Some(false))
        .err()
        .unwrap();
    let msg = err.chain();
    assert!(msg.contains(&view) && msg.contains("32² images, no shadows, framing v2"), "{msg}");
    let bp = trainkit::Checkpoint::read(&target_bp).unwrap();
    assert_eq!(bp.meta.config["view"].as_str(), Some(view.as_str()));
    let err =
        NetworkRetargeter::load(&ada.rig, &ben.rig, Some(&models.join("nope.ckpt")), &target_bp, None, None)
            .err()
            .unwrap();
    assert!(err.chain().contains("nope.ckpt"), "{}", err.chain());

    // An animation with a channel no rig has: reported, the rest retargeted.
    let mut names: Vec<String> = ada.rig.shape_names().map(str::to_string).collect();
    names.push("notAShape".into());
    let take = Animation::new(names, 30.0, vec![0.3; 2 * (ada.rig.shape_count() + 1)]).unwrap();
    let (on_source, report) = retarget::SourceTake::by_name(&take, &ada.rig).unwrap();
    assert!(report.to_string().contains("notAShape"), "{report}");
    let nets = NetworkRetargeter::load(&ada.rig, &ben.rig, Some(&reenact), &target_bp, None, None).unwrap();
    assert_eq!(nets.run(&on_source).unwrap().animation.frame_count(), 2);
    // A take on another rig is refused, naming both.
    let (on_ben, _) = retarget::SourceTake::by_name(&take, &ben.rig).unwrap();
    let err = nets.run(&on_ben).err().expect("refused");
    assert_eq!(err.kind(), retarget::ErrorKind::Mismatch, "{err}");
    assert!(err.to_string().contains("ben@") && err.to_string().contains("not on ada@"), "{err}");

    // An interrupted training run leaves a checkpoint, and resuming finishes it.
    let source = Dataset::open(&out.join("data/reenact-source")).unwrap();
    let target = Dataset::open(&out.join("data/reenact-target")).unwrap();
    let dir = out.join("interrupted");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let run = RunOptions { resume: false, progress: None, stop: Some(stop.clone()) };
    let config = Recipe::reenactnet().at_test_scale().reenact_config().unwrap();
    let (s, t) = (Images::whole(&source), Images::whole(&target));
    let err = retarget::train::train_reenact(s, t, config.clone(), 4, &dir, &run).unwrap_err();
    assert!(err.chain().contains("interrupted at step 0 of 4"), "{}", err.chain());
    stop.store(false, std::sync::atomic::Ordering::SeqCst);
    let done =
        retarget::train::train_reenact(s, t, config, 4, &dir, &RunOptions { resume: true, ..run }).unwrap();
    assert_eq!((done.start_step, done.steps), (0, 4));
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn the_demo_with_the_mouth_patch_trains_the_patch_branch_and_reads_it() {
    use retarget::recipe::Recipe;
    use retarget::regions::{FacialPart, PatchRecipe};
    let out = temp_dir("demo-patch");
    let tiny = Recipe::reenactnet().at_test_scale();
    assert_eq!(tiny.patch.map(|p| p.part), Some(FacialPart::Mouth), "the chain's default");
    let options = retarget::DemoOptions {
        frames: 24,
        out: out.clone(),
        networks: Some(tiny.clone()),
        ..retarget::DemoOptions::default()
    };
    let report = retarget::demo(&options).unwrap();
    let figures = report.networks.as_ref().unwrap();
    assert_eq!(figures.patch, Some(PatchRecipe { part: FacialPart::Mouth, side: tiny.size }));
    let ours = report.scores.iter().find(|s| s.method == retarget::OURS).expect("the networks' row");
    assert!(ours.mean_vertex_error.is_finite() && ours.render_ssim.is_finite(), "{ours:?}");
    // Both rigs' neutral renders side by side, 256² each, with their regions drawn.
    let regions = out.join("regions.png");
    assert!(report.files.contains(&regions), "{:?}", report.files);
    let picture = image::open(&regions).unwrap();
    assert_eq!((picture.width(), picture.height()), (2 * 256, 256));
    let config = |model: &str| {
        trainkit::Checkpoint::read(&out.join("models").join(model).join("checkpoint.ckpt"))
            .unwrap()
            .meta
            .config
    };
    // ReenactNet draws each rig's own mouth box; every target BPNet reads the target's.
    let reenact = config("reenactnet");
    let [source_box, target_box] =
        ["source_patch_view", "target_patch_view"].map(|k| reenact[k].as_str().unwrap().to_string());
    assert!(source_box.contains("window") && target_box.contains("window") && source_box != target_box);
    for model in ["ablation-l_w", "ablation-l_r", "ablation-both", "bpnet-target"] {
        let bpnet = config(model);
        assert_eq!(bpnet["patch_view"].as_str(), Some(target_box.as_str()), "{model}");
        assert_eq!(bpnet["train"]["network"]["patch_size"], tiny.size, "{model}");
        // The ablation learns from the renders; the reader from them and ReenactNet's
        // reconstructions of its target frames.
        let (bp_frames, reenact_frames) =
            (tiny.bpnet.poses.frames, tiny.reenact.as_ref().unwrap().poses.frames);
        let images = if model == "bpnet-target" { bp_frames + reenact_frames } else { bp_frames };
        assert_eq!(bpnet["images"], images, "{model}");
    }
    assert!(config("bpnet-source")["patch_view"].is_null(), "the cycle's reader reads the face alone");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("The target BPNet reads a patch") && md.contains("mouth also read at a"), "{md}");
    let _ = std::fs::remove_dir_all(out);
}
