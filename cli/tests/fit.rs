//! `fit` and its bundle end to end at tiny scale: the recipe's folder, resuming, `retarget
//! --model` and `eval --model`, and a bundle used with the wrong rig, in the wrong view, or
//! tampered with.

use blendshape::Animation;
use retarget::fit::{fit, Bundle, FitRig, Role, BUNDLE_FILE};
use retarget::recipe::Recipe;
use retarget::train::RunOptions;
use retarget::Pair;
use retarget::RigSpec;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-fit-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn bin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_faceretarget")).args(args).output().unwrap()
}

fn ok(run: &Output) -> String {
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    stdout
}

fn failure(run: &Output) -> String {
    assert!(!run.status.success(), "expected a failure: {}", String::from_utf8_lossy(&run.stdout));
    String::from_utf8_lossy(&run.stderr).into_owned()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &to.join(entry.file_name()));
        } else {
            std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
        }
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `fit` of the built-in pair at tiny scale into `dir`, with `extra` flags.
fn fit_tiny(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["fit", "--source", "builtin:ada", "--target", "builtin:ben", "--quality", "tiny"];
    args.extend_from_slice(extra);
    args.extend(["--out", s(dir)]);
    bin(&args)
}

#[test]
fn fit_writes_a_bundle_that_retarget_and_eval_use_and_check() {
    let root = temp_dir("bundle");
    let dir = root.join("ada-ben");
    let run = bin(&["fit", "--source", "builtin:ada", "--target", "builtin:ben", "--quality", "tiny"]);
    assert!(failure(&run).contains("--out"), "the folder is required");
    let fit_tiny = || fit_tiny(&dir, &[]);
    let stdout = ok(&fit_tiny());
    for stage in 1..=7 {
        assert!(stdout.contains(&format!("[{stage}/7]")), "{stdout}");
    }
    assert!(stdout.contains("[3/7] registering the source's motion"), "{stdout}");
    assert!(stdout.contains("[7/7] BPNet of the target rig (reader 2 of 2)"), "{stdout}");
    assert!(stdout.contains("retarget --model"), "{stdout}");

    // The folder: each rig's BPNet set of the recipe's size and motion view (the target's
    // second reader's its own), the BPNets of its length, and no ReenactNet.
    let recipe = Recipe::tiny().without_patch();
    assert_eq!(recipe.bpnet.target_readers, 2);
    for name in ["bpnet-source", "bpnet-target", "bpnet-target-2"] {
        let data = retarget::dataset::Dataset::open(&dir.join("data").join(name)).unwrap();
        assert_eq!((data.manifest.frames, data.manifest.view.size), (recipe.bpnet.poses.frames, recipe.size));
        assert_eq!(data.manifest.view.jitter.camera_angle, 0.08, "{name}");
        assert_eq!(data.view().unjittered(), recipe.view(), "{name}");
        assert!(data.manifest.source.contains("poses neutral=0.1"), "performance-like poses: {name}");
    }
    assert!(!dir.join("models/reenactnet").exists() && !dir.join("data/reenact-source").exists());
    assert!(!dir.join("models/bpnet-target-brows").exists(), "no brow reader by default");
    let open = |name: &str| retarget::dataset::Dataset::open(&dir.join("data").join(name)).unwrap();
    let (first, second) = (open("bpnet-target"), open("bpnet-target-2"));
    assert_eq!((first.manifest.seed, second.manifest.seed), (recipe.seed, recipe.seed + 1));
    assert_ne!(
        first.weights(0).unwrap(),
        second.weights(0).unwrap(),
        "each reader learns its own draw of poses"
    );
    for (model, seed) in
        [("bpnet-target", recipe.seed), ("bpnet-target-2", recipe.seed + 1), ("bpnet-source", recipe.seed)]
    {
        let ckpt =
            trainkit::Checkpoint::read(&dir.join("models").join(model).join("checkpoint.ckpt")).unwrap();
        assert_eq!(ckpt.meta.step, recipe.bpnet.steps, "{model}");
        let train = &ckpt.meta.config["train"];
        assert_eq!(
            (train["mode"].as_str(), train["weight_loss"].as_str()),
            (Some("weights"), Some("vertex"))
        );
        assert_eq!(train["seed"].as_u64(), Some(seed), "{model}");
    }
    let bundle = Bundle::open(&dir).unwrap();
    assert_eq!(
        (bundle.file.source.spec.as_str(), bundle.file.target.spec.as_str()),
        ("builtin:ada", "builtin:ben")
    );
    assert_eq!(bundle.recipe().view().to_string(), "32² images, shadows, framing v2, motion");
    assert_eq!(bundle.recipe(), &recipe, "the bundle records the recipe whole");
    assert_eq!(bundle.file.reenact, None);
    assert_eq!(bundle.file.more_target_bpnets, [Path::new("models/bpnet-target-2/checkpoint.ckpt")]);
    // The source's motion is registered onto the target's layout by their datasets' activity,
    // and the target's BPNet reads the source's images so registered.
    let alignment = autoenc::align::register(&open("bpnet-source"), &open("bpnet-target")).unwrap();
    assert_eq!(bundle.file.source_alignment, Some(alignment));
    let (ada, ben) =
        (RigSpec::Builtin("ada".into()).load().unwrap(), RigSpec::Builtin("ben".into()).load().unwrap());
    let nets = bundle.retargeter(Pair { source: &ada, target: &ben }, Default::default()).unwrap();
    let sampled = blendshape::procedural::builtin("ada").unwrap().expression_space();
    let sampled = sampled.sample_animation(5, 30.0, Default::default(), 2).unwrap();
    let result = nets.run(&retarget::SourceTake::on_rig(sampled.clone(), &ada).unwrap()).unwrap();
    for (read, rendered) in result.reenacted.iter().zip(&result.source_images) {
        assert_eq!(read, &retarget::view::align_motion(rendered, recipe.size, &alignment));
    }
    // A take's weights are the mean of the two readers' (which differ, so this can fail).
    assert_eq!(nets.more_target_bpnets.len(), 1);
    let k = ben.shape_count();
    let first = nets.target_bpnet.predict_rgb(&result.reenacted, None).unwrap();
    let second = nets.more_target_bpnets[0].predict_rgb(&result.reenacted, None).unwrap();
    assert!(first.iter().zip(&second).any(|(a, b)| a != b), "the readers differ");
    let read = result.uncalibrated.values();
    for (f, (a, b)) in first.iter().zip(&second).enumerate() {
        for c in 0..k {
            assert_eq!(read[f * k + c], (a[c] + b[c]) / 2.0, "frame {f}, channel {c}");
        }
    }
    // The brow fit (`brow_fit`, off in this recipe) changes the brows' channels and no other,
    // after the same readers and mouth fit.
    assert!(recipe.mouth_fit && !recipe.brow_fit && !bundle.models().brow_fit);
    let with_brows = retarget::retargeter::TrainedModels { brow_fit: true, ..bundle.models() };
    let fitted = retarget::retargeter::NetworkRetargeter::from_models(&ada, &ben, &with_brows)
        .unwrap()
        .run(&retarget::SourceTake::on_rig(sampled.clone(), &ada).unwrap())
        .unwrap();
    let brows = retarget::retargeter::brow_channels(&ben).unwrap();
    let (before, after) = (result.unsmoothed.values(), fitted.unsmoothed.values());
    assert_eq!(fitted.uncalibrated.values(), read, "the same readers");
    let mut moved = 0;
    for (i, (b, a)) in before.iter().zip(after).enumerate() {
        match brows.contains(&(i % k)) {
            true => moved += usize::from(a != b),
            false => assert_eq!(a, b, "frame {}, channel {} is not a brow's", i / k, i % k),
        }
    }
    assert!(moved > 0, "the brow fit moves the brows of a sampled take");
    let bundle_bytes = std::fs::read(dir.join(BUNDLE_FILE)).unwrap();

    // A symlink in a bundle leading out of it is refused; one inside it is followed.
    #[cfg(unix)]
    {
        let linked = root.join("linked");
        copy_dir(&dir.join("models"), &linked.join("models"));
        std::fs::write(linked.join(BUNDLE_FILE), &bundle_bytes).unwrap();
        let inner = linked.join("models/bpnet-source/checkpoint.ckpt");
        std::fs::remove_file(&inner).unwrap();
        std::os::unix::fs::symlink(linked.join("models/bpnet-target/checkpoint.ckpt"), &inner).unwrap();
        Bundle::open(&linked).unwrap();
        std::fs::remove_file(&inner).unwrap();
        std::os::unix::fs::symlink(dir.join("models/bpnet-source/checkpoint.ckpt"), &inner).unwrap();
        let err = Bundle::open(&linked).unwrap_err().chain();
        assert!(err.contains("leads out of the bundle"), "{err}");
    }

    // A recipe of one's own: `recipe` prints a preset, `fit --recipe` trains the edited file and
    // the bundle records it whole.
    let toml = ok(&bin(&["recipe", "tiny"]));
    let custom = root.join("custom.toml");
    std::fs::write(
        &custom,
        toml.replace("name = \"tiny\"", "name = \"mine\"")
            .replace("steps = 6", "steps = 3")
            .replace("brow_reader = false", "brow_reader = true")
            .replace("registration = \"activity\"", "registration = \"shapes\""),
    )
    .unwrap();
    let custom_dir = root.join("custom");
    let args = ["fit", "--source", "builtin:ada", "--target", "builtin:ben"];
    let stdout = ok(&bin(&[&args[..], &["--recipe", s(&custom), "--out", s(&custom_dir)]].concat()));
    assert!(stdout.contains("mine recipe"), "{stdout}");
    let mine = Bundle::open(&custom_dir).unwrap();
    assert_eq!((mine.recipe().name.as_str(), mine.recipe().bpnet.steps), ("mine", 3));
    // Registered by the rigs' shapes, as the recipe asks.
    let view = mine.recipe().view();
    let by_shapes = retarget::registration::register_by_shapes(&view.on(&ada), &view.on(&ben)).unwrap();
    assert_eq!(mine.file.source_alignment, Some(by_shapes));
    assert_ne!(by_shapes, alignment, "the two registrations differ, so the check can fail");
    let ckpt = trainkit::Checkpoint::read(&custom_dir.join("models/bpnet-target/checkpoint.ckpt")).unwrap();
    assert_eq!(ckpt.meta.step, 3);
    // With `brow_reader`, a last stage trains the brow reader; the brows' channels are its
    // reading, every other channel the mean of the target's readers'.
    assert!(stdout.contains("[8/8] BPNet of the target rig's brows"), "{stdout}");
    let brow_ckpt =
        trainkit::Checkpoint::read(&custom_dir.join("models/bpnet-target-brows/checkpoint.ckpt")).unwrap();
    assert_eq!(brow_ckpt.meta.config["train"]["weight_loss"].as_str(), Some("brow_vertex"));
    assert_eq!(
        mine.file.target_brow_bpnet.as_deref(),
        Some(std::path::Path::new("models/bpnet-target-brows/checkpoint.ckpt"))
    );
    let nets = mine.retargeter(Pair { source: &ada, target: &ben }, Default::default()).unwrap();
    let result = nets.run(&retarget::SourceTake::on_rig(sampled.clone(), &ada).unwrap()).unwrap();
    let brows = nets.brow_reader.as_ref().expect("ben's brows are parts of their own");
    assert!(!brows.channels.is_empty() && brows.channels.len() < k, "{:?}", brows.channels);
    let first = nets.target_bpnet.predict_rgb(&result.reenacted, None).unwrap();
    let second = nets.more_target_bpnets[0].predict_rgb(&result.reenacted, None).unwrap();
    let main: Vec<Vec<f32>> = first
        .iter()
        .zip(&second)
        .map(|(a, b)| a.iter().zip(b).map(|(a, b)| (a + b) / 2.0).collect())
        .collect();
    let brow = brows.bpnet.predict_rgb(&result.reenacted, None).unwrap();
    let read = result.uncalibrated.values();
    for (f, (m, b)) in main.iter().zip(&brow).enumerate() {
        for c in 0..k {
            assert_eq!(
                read[f * k + c],
                if brows.channels.contains(&c) { b[c] } else { m[c] },
                "frame {f}, {c}"
            );
        }
    }
    assert!(
        main.iter().zip(&brow).any(|(m, b)| brows.channels.iter().any(|&c| m[c] != b[c])),
        "the two readers read the brows differently"
    );
    std::fs::write(&custom, "name = \"broken\"\n").unwrap();
    let stderr = failure(&bin(&[&args[..], &["--recipe", s(&custom), "--out", s(&custom_dir)]].concat()));
    assert!(stderr.contains("custom.toml"), "{stderr}");

    // The same command again finds everything done and changes nothing.
    let checkpoint = dir.join("models/bpnet-target/checkpoint.ckpt");
    let before = std::fs::read(&checkpoint).unwrap();
    ok(&fit_tiny());
    assert_eq!(std::fs::read(&checkpoint).unwrap(), before);
    assert_eq!(std::fs::read(dir.join(BUNDLE_FILE)).unwrap(), bundle_bytes);

    // `retarget --model` alone (rigs from the bundle).
    let take = root.join("take.csv");
    ok(&bin(&["sample", "--rig", "builtin:ada", "--frames", "12", "--seed", "3", "--out", s(&take)]));
    let by_model = root.join("by-model.csv");
    ok(&bin(&["retarget", "--model", s(&dir), "--animation", s(&take), "--out", s(&by_model)]));
    let result = Animation::read(&by_model, 30.0).unwrap();
    let ben = blendshape::procedural::builtin("ben").unwrap().rig;
    assert_eq!((result.frame_count(), result.channels().len()), (12, ben.shape_count()));

    // A bundle moved elsewhere still works: its checkpoints are named relative to it.
    let moved = root.join("moved");
    std::fs::rename(&dir, &moved).unwrap();
    let again = root.join("moved.csv");
    ok(&bin(&["retarget", "--model", s(&moved), "--animation", s(&take), "--out", s(&again)]));
    assert_eq!(Animation::read(&again, 30.0).unwrap(), result);
    std::fs::rename(&moved, &dir).unwrap();

    // `eval --model`: the rigs and both BPNets from the bundle, so the cycle is measured.
    let report = root.join("eval");
    let stdout = ok(&bin(&["eval", "--model", s(&dir), "--animation", s(&take), "--out", s(&report)]));
    assert!(stdout.contains("cycle consistency"), "{stdout}");
    let scores: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("scores.json")).unwrap()).unwrap();
    assert!(
        scores["scores"].as_array().unwrap().iter().any(|r| r["method"] == retarget::OURS.label()),
        "{scores}"
    );
    assert!(scores["networks"]["cycle"]["mae"].as_f64().unwrap() > 0.0, "{scores}");

    // Used with another rig than it was fitted for: refused, naming both rigs.
    for (command, flag) in [("retarget", "--target"), ("eval", "--source")] {
        let out = root.join(format!("wrong-{command}"));
        let stderr = failure(&bin(&[
            command,
            "--model",
            s(&dir),
            flag,
            "builtin:cleo",
            "--animation",
            s(&take),
            "--out",
            s(&out),
        ]));
        let fitted = if flag == "--target" { "target rig ben@" } else { "source rig ada@" };
        assert!(stderr.contains(fitted) && stderr.contains("not for cleo@"), "{stderr}");
        assert!(!out.exists(), "nothing written for a refused run");
    }
    // The given rigs, when they are the fitted ones, are accepted.
    let cleo = blendshape::procedural::builtin("cleo").unwrap().rig;
    assert!(bundle.check_rig(Role::Target, &ben).is_ok() && bundle.check_rig(Role::Target, &cleo).is_err());
    // Rendering in another view than the networks were trained in: refused, naming both.
    let stderr = failure(&bin(&[
        "eval",
        "--model",
        s(&dir),
        "--no-shadows",
        "--animation",
        s(&take),
        "--out",
        s(&root.join("eval-unshadowed")),
    ]));
    assert!(stderr.contains("32² images, shadows") && stderr.contains("32² images, no shadows"), "{stderr}");
    // The same folder fitted at another quality: its datasets disagree, and the first is named.
    let stderr =
        failure(&bin(&["fit", "--source", "builtin:ada", "--target", "builtin:ben", "--out", s(&dir)]));
    assert!(stderr.contains("bpnet-source") && stderr.contains("other settings"), "{stderr}");
    assert_eq!(std::fs::read(dir.join(BUNDLE_FILE)).unwrap(), bundle_bytes, "the bundle is left as it was");

    // A tampered bundle: every way is a clear error naming the file.
    let tampered = root.join("tampered");
    std::fs::create_dir_all(&tampered).unwrap();
    let stderr =
        failure(&bin(&["retarget", "--model", s(&tampered), "--animation", s(&take), "--out", "x.csv"]));
    assert!(stderr.contains("not a fitted retargeter"), "{stderr}");
    copy_dir(&dir.join("models"), &tampered.join("models"));
    std::fs::write(tampered.join(BUNDLE_FILE), &bundle_bytes).unwrap();
    ok(&bin(&[
        "retarget",
        "--model",
        s(&tampered),
        "--animation",
        s(&take),
        "--out",
        s(&root.join("copy.csv")),
    ]));
    let original: serde_json::Value = serde_json::from_slice(&bundle_bytes).unwrap();
    let stretch = |scale: f64| serde_json::json!({"rows": {"scale": scale, "offset": 0.0}, "columns": {"scale": 1.0, "offset": 0.0}});
    let cases: [(&str, serde_json::Value, &str); 8] = [
        ("reenact", "models/bpnet-target/checkpoint.ckpt".into(), "trains no ReenactNet"),
        ("more_target_bpnets", serde_json::json!([]), "trains 2 target readers, the bundle names 1"),
        ("more_target_bpnets", serde_json::json!(["../x.ckpt"]), "inside the bundle's folder"),
        ("source_alignment", stretch(-1.0), "not a stretch and shift"),
        ("target_bpnet", "/etc/passwd".into(), "inside the bundle's folder"),
        ("source_bpnet", "models/none.ckpt".into(), "missing"),
        ("version", 99.into(), "version 99"),
        ("extra", true.into(), "unknown field"),
    ];
    for (key, value, needle) in cases {
        let mut file = original.clone();
        file[key] = value;
        std::fs::write(tampered.join(BUNDLE_FILE), file.to_string()).unwrap();
        let stderr =
            failure(&bin(&["retarget", "--model", s(&tampered), "--animation", s(&take), "--out", "x.csv"]));
        assert!(stderr.contains(BUNDLE_FILE) && stderr.contains(needle), "{key}: {stderr}");
    }
    std::fs::write(tampered.join(BUNDLE_FILE), vec![b' '; 2 << 20]).unwrap();
    let stderr =
        failure(&bin(&["retarget", "--model", s(&tampered), "--animation", s(&take), "--out", "x.csv"]));
    assert!(stderr.contains("at most"), "{stderr}");
    let _ = std::fs::remove_dir_all(root);
}

#[test]
fn a_reenactnet_fit_is_read_by_its_checkpoints_and_as_a_version_1_bundle() {
    let root = temp_dir("reenactnet");
    let dir = root.join("ada-ben");
    std::fs::create_dir_all(&root).unwrap();
    let recipe =
        Recipe { name: "tiny-reenactnet".into(), ..Recipe::reenactnet().at_test_scale().without_patch() };
    let file = root.join("recipe.toml");
    std::fs::write(&file, recipe.to_toml().unwrap()).unwrap();
    let args = ["fit", "--source", "builtin:ada", "--target", "builtin:ben", "--recipe", s(&file)];
    let stdout = ok(&bin(&[&args[..], &["--out", s(&dir)]].concat()));
    for stage in 1..=7 {
        assert!(stdout.contains(&format!("[{stage}/7]")), "{stdout}");
    }
    // Four datasets of the recipe's size and shaded view, three checkpoints of its length.
    let plan = recipe.reenact.clone().unwrap();
    let sets =
        [("reenact-source", 0.0), ("reenact-target", 0.0), ("bpnet-source", 0.08), ("bpnet-target", 0.08)];
    for (name, jitter) in sets {
        let data = retarget::dataset::Dataset::open(&dir.join("data").join(name)).unwrap();
        let frames = if name.starts_with("reenact") { plan.poses.frames } else { recipe.bpnet.poses.frames };
        assert_eq!((data.manifest.frames, data.manifest.view.size), (frames, recipe.size), "{name}");
        assert_eq!(data.manifest.view.jitter.camera_angle, jitter, "{name}");
        assert_eq!(data.view().unjittered(), recipe.view(), "{name}");
    }
    for (model, steps) in [
        ("reenactnet", plan.steps),
        ("bpnet-target", recipe.bpnet.steps),
        ("bpnet-source", recipe.bpnet.steps),
    ] {
        let ckpt =
            trainkit::Checkpoint::read(&dir.join("models").join(model).join("checkpoint.ckpt")).unwrap();
        assert_eq!(ckpt.meta.step, steps, "{model}");
        if model == "reenactnet" {
            assert!(ckpt.meta.config["train"]["align_source"].as_bool().unwrap(), "{:?}", ckpt.meta.config);
        }
    }
    let bundle = Bundle::open(&dir).unwrap();
    assert_eq!(bundle.recipe().view().to_string(), "32² images, shadows, framing v2");
    assert_eq!(bundle.recipe(), &recipe, "the bundle records the recipe whole");
    let bundle_bytes = std::fs::read(dir.join(BUNDLE_FILE)).unwrap();

    // A version 1 bundle (the recipe by preset name, seed and view beside it; every one was
    // fitted with ReenactNet) opens as that chain's recipe; one whose view is not its preset's
    // is refused.
    let v2: serde_json::Value = serde_json::from_slice(&bundle_bytes).unwrap();
    let v1_dir = root.join("v1");
    copy_dir(&dir.join("models"), &v1_dir.join("models"));
    let mut v1 = v2.clone();
    v1["version"] = 1.into();
    v1["recipe"] = "tiny".into();
    v1["seed"] = 1.into();
    v1["view"] = "32² images, shadows, framing v2".into();
    std::fs::write(v1_dir.join(BUNDLE_FILE), v1.to_string()).unwrap();
    let upgraded = Recipe { name: "tiny".into(), ..recipe.clone() };
    assert_eq!(Bundle::open(&v1_dir).unwrap().recipe(), &upgraded, "v1 upgraded");
    v1["view"] = "64² images, shadows, framing v2".into();
    std::fs::write(v1_dir.join(BUNDLE_FILE), v1.to_string()).unwrap();
    let err = Bundle::open(&v1_dir).unwrap_err().chain();
    assert!(err.contains("64² images") && err.contains("tiny"), "{err}");

    // `retarget --model` gives exactly what the separate checkpoints give.
    let take = root.join("take.csv");
    ok(&bin(&["sample", "--rig", "builtin:ada", "--frames", "12", "--seed", "3", "--out", s(&take)]));
    let by_model = root.join("by-model.csv");
    ok(&bin(&["retarget", "--model", s(&dir), "--animation", s(&take), "--out", s(&by_model)]));
    let by_flags = root.join("by-flags.csv");
    let m = |name: &str| dir.join("models").join(name).join("checkpoint.ckpt");
    ok(&bin(&[
        "retarget",
        "--source",
        "builtin:ada",
        "--target",
        "builtin:ben",
        "--reenact",
        s(&m("reenactnet")),
        "--bpnet",
        s(&m("bpnet-target")),
        "--animation",
        s(&take),
        "--out",
        s(&by_flags),
    ]));
    assert_eq!(Animation::read(&by_model, 30.0).unwrap(), Animation::read(&by_flags, 30.0).unwrap());
    let _ = std::fs::remove_dir_all(root);
}

#[test]
fn a_glb_character_is_fitted_and_gets_the_take_as_its_animation() {
    let root = temp_dir("glb");
    std::fs::create_dir_all(&root).unwrap();
    let character = root.join("ben.glb");
    ok(&bin(&["export", "--rig", "builtin:ben", "--out", s(&character)]));
    let dir = root.join("ada-glb");
    ok(&bin(&[
        "fit",
        "--source",
        "builtin:ada",
        "--target",
        s(&character),
        "--quality",
        "tiny",
        "--out",
        s(&dir),
    ]));
    let bundle = Bundle::open(&dir).unwrap();
    assert_eq!(Path::new(&bundle.file.target.spec), character.canonicalize().unwrap());
    let take = root.join("take.csv");
    ok(&bin(&["sample", "--rig", "builtin:ada", "--frames", "8", "--out", s(&take)]));
    let animated = root.join("take.glb");
    ok(&bin(&["retarget", "--model", s(&dir), "--animation", s(&take), "--out", s(&animated)]));
    let rig = blendshape::gltf::load_gltf(&animated, None).unwrap();
    assert_eq!(retarget::dataset::rig_hash(&rig), bundle.file.target.hash, "the character itself, animated");
    let bytes = std::fs::read(&animated).unwrap();
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let json: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let keys = json["animations"][0]["samplers"][0]["input"].as_u64().unwrap() as usize;
    assert_eq!(json["accessors"][keys]["count"], 8, "one key per frame");
    let _ = std::fs::remove_dir_all(root);
}

#[test]
fn an_interrupted_fit_resumes_to_what_an_uninterrupted_one_gives() {
    let root = temp_dir("resume");
    let (ada, ben) = (RigSpec::Builtin("ada".into()), RigSpec::Builtin("ben".into()));
    let (ada_rig, ben_rig) = (ada.load().unwrap(), ben.load().unwrap());
    let rigs =
        Pair { source: FitRig { spec: &ada, rig: &ada_rig }, target: FitRig { spec: &ben, rig: &ben_rig } };
    let recipe = Recipe { seed: 5, ..Recipe::tiny() };
    let quiet = RunOptions::default();
    let whole = fit(rigs, &recipe, &root.join("whole"), &quiet, |_| {}).unwrap();

    // Stopped in a dataset, then in a training run: each time an error saying so, no bundle.
    let dir = root.join("stopped");
    assert!(recipe.reenact.is_none() && recipe.patch.is_none(), "the default recipe");
    for (stop_at, expected) in [
        ("target dataset for its BPNet", "stopped after 0 of"),
        ("BPNet of the target rig", "interrupted at step 0"),
    ] {
        let stop = Arc::new(AtomicBool::new(false));
        let run = RunOptions { stop: Some(stop.clone()), ..RunOptions::default() };
        let err = fit(rigs, &recipe, &dir, &run, |stage| {
            if stage.name == stop_at {
                stop.store(true, Ordering::SeqCst);
            }
        })
        .unwrap_err();
        let msg = err.chain();
        assert!(msg.contains(expected), "stage {stop_at}: {msg}");
        assert!(!dir.join(BUNDLE_FILE).exists());
    }
    let resumed = fit(rigs, &recipe, &dir, &quiet, |_| {}).unwrap();
    assert_eq!(resumed.file, whole.file);
    for model in [&whole, &resumed].map(|b| b.models()) {
        assert!(model.target_bpnet.is_file() && model.source_bpnet.as_ref().unwrap().is_file());
    }
    let take = ada_rig.shape_names().map(str::to_string).collect::<Vec<_>>();
    let frames: Vec<f32> = (0..4 * take.len()).map(|i| ((i * 7) % 10) as f32 / 10.0).collect();
    let take = retarget::SourceTake::on_rig(Animation::new(take, 30.0, frames).unwrap(), &ada_rig).unwrap();
    let retarget = |bundle: &Bundle| {
        let models = bundle.models();
        assert!(models.source_alignment.is_some(), "fitted with the source's motion registered");
        let nets = retarget::retargeter::NetworkRetargeter::from_models(&ada_rig, &ben_rig, &models).unwrap();
        nets.run(&take).unwrap().animation
    };
    assert_eq!(retarget(&resumed), retarget(&whole), "resuming gives the uninterrupted networks");
    // The networks read weights in the source rig's order: the same channels in another order
    // make no take of the rig, so they cannot be read as the wrong shapes.
    let mut reversed = take.weights().channels().to_vec();
    reversed.reverse();
    let shuffled = Animation::new(reversed, 30.0, take.weights().values().to_vec()).unwrap();
    let err = retarget::SourceTake::on_rig(shuffled, &ada_rig).expect_err("refused");
    assert_eq!(err.kind(), retarget::ErrorKind::Mismatch, "{err}");
    assert!(err.to_string().contains("channel 0"), "{err}");
    let nets = resumed.retargeter(Pair { source: &ada_rig, target: &ben_rig }, Default::default()).unwrap();
    assert_eq!(
        nets.run(&take).unwrap().animation,
        retarget(&resumed),
        "the bundle's retargeter is the same networks"
    );
    // And a bundle's networks are only handed out for the rigs it was fitted for.
    let err =
        resumed.retargeter(Pair { source: &ben_rig, target: &ben_rig }, Default::default()).err().unwrap();
    assert_eq!(err.kind(), retarget::ErrorKind::Mismatch, "{err}");
    let _ = std::fs::remove_dir_all(root);
}

#[test]
fn a_patch_fit_trains_the_region_and_retarget_and_eval_read_it() {
    use retarget::regions::FacialPart;
    use retarget::regions::PatchRecipe;
    let root = temp_dir("patch");
    let dir = root.join("ada-ben");
    // The paper's chain, where the patch is ReenactNet's patch branch.
    let recipe = Recipe { name: "tiny-reenactnet".into(), ..Recipe::reenactnet().at_test_scale() };
    std::fs::create_dir_all(&root).unwrap();
    let file = root.join("recipe.toml");
    let fit_patch = |toml: &str| {
        std::fs::write(&file, toml).unwrap();
        bin(&[
            "fit",
            "--source",
            "builtin:ada",
            "--target",
            "builtin:ben",
            "--recipe",
            s(&file),
            "--out",
            s(&dir),
        ])
    };
    let toml = recipe.to_toml().unwrap();
    assert!(toml.contains("part = \"mouth\""), "{toml}");
    let stderr = failure(&fit_patch(&toml.replace("part = \"mouth\"", "part = \"nose\"")));
    assert!(stderr.contains("nose") && stderr.contains("mouth"), "an unknown part is refused: {stderr}");
    // The mouth's patch is the chain's default.
    let stdout = ok(&fit_patch(&toml));
    for stage in 1..=12 {
        assert!(stdout.contains(&format!("[{stage}/12]")), "{stdout}");
    }
    assert!(stdout.contains("tiny-reenactnet recipe, the mouth read at 32²"), "{stdout}");
    let bundle = Bundle::open(&dir).unwrap();
    assert_eq!(bundle.recipe().patch, Some(PatchRecipe { part: FacialPart::Mouth, side: recipe.size }));
    assert_eq!(bundle.recipe(), &recipe);
    let regions = image::open(dir.join("regions.png")).unwrap();
    assert_eq!((regions.width(), regions.height()), (512, 256), "both rigs' neutral renders, regions drawn");

    // Each patch dataset holds the frames of its whole-face dataset, seen through the region's
    // box, with that dataset's jitter.
    let open = |name: &str| retarget::dataset::Dataset::open(&dir.join("data").join(name)).unwrap();
    for (patch, whole) in [
        ("reenact-source-patch", "reenact-source"),
        ("reenact-target-patch", "reenact-target"),
        ("bpnet-target-patch", "bpnet-target"),
        ("reenact-target-recon", "reenact-target"),
        ("reenact-target-patch-recon", "reenact-target"),
    ] {
        let (patch, whole_data) = (open(patch), open(whole));
        assert_eq!(patch.manifest.frames, whole_data.manifest.frames);
        let last = whole_data.manifest.frames - 1;
        for i in [0, last] {
            assert_eq!(patch.weights(i).unwrap(), whole_data.weights(i).unwrap(), "{whole}");
        }
        assert_eq!(patch.view().jitter, whole_data.view().jitter, "{whole}");
    }
    let (source_patch, target_patch) =
        (open("reenact-source-patch").view(), open("reenact-target-patch").view());
    assert!(source_patch.window.is_some() && target_patch.window.is_some());
    assert_ne!(source_patch.window, target_patch.window, "each rig's own box");

    // ReenactNet draws the region, and the target's BPNet reads it: retarget and eval run the
    // patch branch.
    let models = bundle.models();
    let reenact = trainkit::Checkpoint::read(models.reenact.as_ref().unwrap()).unwrap();
    assert_eq!(reenact.meta.config["train"]["network"]["patch_size"], recipe.size);
    let (ada, ben) = (
        blendshape::procedural::builtin("ada").unwrap().rig,
        blendshape::procedural::builtin("ben").unwrap().rig,
    );
    let nets = retarget::retargeter::NetworkRetargeter::load(
        &ada,
        &ben,
        models.reenact.as_deref(),
        &models.target_bpnet,
        models.source_bpnet.as_deref(),
        None,
    )
    .unwrap();
    assert_eq!(nets.target_patch_view(), Some(&target_patch));
    let take = root.join("take.csv");
    ok(&bin(&["sample", "--rig", "builtin:ada", "--frames", "6", "--seed", "3", "--out", s(&take)]));
    let animation = retarget::read_take(&take, 30.0, &ada).unwrap().on_rig;
    let result = nets.run(&animation).unwrap();
    // The cycle is scored in the source's box too: against the take rendered through the
    // source's patch dataset's view, independently of the retargeter.
    let (cycle, reference) = (
        nets.cycle(&animation, &result).unwrap(),
        nets.cycle_neutral_reference(&animation, &result).unwrap(),
    );
    let mut renderer = raster::Renderer::new();
    let source_view = source_patch.on(&ada);
    let mut render = |w: &[f32]| source_view.render(&mut renderer, w, None).unwrap();
    let truth: Vec<Vec<u8>> = (0..6).map(|f| render(animation.weights().frame(f))).collect();
    let neutral = vec![render(&vec![0.0; ada.shape_count()]); 6];
    use autoenc::Identity::Source;
    let direct = retarget::eval::image_agreement(&truth, &neutral, source_patch.size, None).unwrap();
    let (Some(patch), Some(patch_reference)) = (cycle.patch, reference.patch) else {
        panic!("a patch model's cycle is scored on the patch: {cycle:?}")
    };
    assert_eq!((patch_reference.mae, patch_reference.ssim), (direct.mae, direct.ssim));
    assert!(patch_reference.region_mae.unwrap() > 0.0, "the take moves the source's mouth");
    // The cycle's patch figures recomputed step by step: the target's renders of the result,
    // back through D_s(E(·)), read by the source's BPNet, rendered in the source's box.
    let back = nets
        .reenactor
        .as_ref()
        .unwrap()
        .translate_rgb(&nets.render_target(&result.animation).unwrap(), Source)
        .unwrap();
    let weights = nets.source_bpnet.as_ref().unwrap().predict_rgb(&back, None).unwrap();
    let returned: Vec<Vec<u8>> = weights.iter().map(|w| render(w)).collect();
    let naive = retarget::eval::image_agreement(&truth, &returned, source_patch.size, None).unwrap();
    assert_eq!((patch.mae, patch.ssim), (naive.mae, naive.ssim), "the cycle in the source's box");
    assert!(patch.region_mae.is_some());
    assert_ne!(patch.mae, cycle.whole.mae, "the patch is its own view");
    assert_eq!(result.reenacted_patches.map(|p| p.len()), Some(6));
    let retargeted = root.join("retargeted.csv");
    ok(&bin(&["retarget", "--model", s(&dir), "--animation", s(&take), "--out", s(&retargeted)]));
    assert_eq!(Animation::read(&retargeted, 30.0).unwrap().frame_count(), 6);
    let report = root.join("eval");
    ok(&bin(&["eval", "--model", s(&dir), "--animation", s(&take), "--out", s(&report)]));
    let scores: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("scores.json")).unwrap()).unwrap();
    assert_eq!(scores["networks"]["patch"]["view"], target_patch.to_string(), "{scores}");
    let reported = scores["networks"]["patch"]["cycle"][1]["mae"].as_f64().unwrap();
    assert!((reported - patch_reference.mae).abs() < 1e-12, "{reported} vs {patch_reference:?}");

    // Step by step: `dataset --patch` renders fit's target patches byte for byte, and a BPNet
    // trained on them with `L_r` through the crop camera is scored on held-out frames' patches
    // rendered from the held-out dataset (as a patch dataset of those frames holds them).
    let patches = root.join("target-patch");
    let size = recipe.size.to_string();
    let dataset = |seed: &str, frames: &str, extra: &[&str], out: &Path| {
        let mut args =
            vec!["dataset", "--rig", "builtin:ben", "--size", &size, "--seed", seed, "--frames", frames];
        args.extend_from_slice(extra);
        args.extend(["--out", s(out)]);
        ok(&bin(&args))
    };
    dataset("1", "64", &["--patch", "mouth"], &patches);
    let fitted = dir.join("data/bpnet-target-patch");
    assert_eq!(open("bpnet-target-patch").view(), retarget::dataset::Dataset::open(&patches).unwrap().view());
    for file in ["images.u8", "weights.f32", "params.f32"] {
        assert!(
            std::fs::read(patches.join(file)).unwrap() == std::fs::read(fitted.join(file)).unwrap(),
            "{file}"
        );
    }
    let held_out = root.join("held-out");
    dataset("9", "6", &[], &held_out);
    let rendered = retarget::train::patches_of(
        &ben,
        &retarget::dataset::Dataset::open(&dir.join("data/bpnet-target")).unwrap(),
        &target_patch,
    )
    .unwrap();
    let fitted = retarget::dataset::Dataset::open(&fitted).unwrap();
    assert_eq!(rendered.len(), 64);
    assert!(
        (0..64).step_by(21).all(|i| rendered[i] == fitted.image(i).unwrap()),
        "patches_of = the patch dataset"
    );
    let err = retarget::train::patches_of(&ben, &fitted, &target_patch).unwrap_err();
    assert!(err.to_string().contains("not a window"), "{err}");
    let bp = root.join("bp-both");
    let train = |extra: &[&str]| {
        let target_data = dir.join("data/bpnet-target");
        let mut args = vec!["train", "bpnet", "--rig", "builtin:ben", "--dataset", s(&target_data)];
        args.extend_from_slice(&["--loss", "both", "--quality", "tiny", "--steps", "3"]);
        args.extend_from_slice(extra);
        args.extend(["--test-data", s(&held_out), "--out", s(&bp)]);
        bin(&args)
    };
    let stderr = failure(&train(&["--patches", s(&held_out)]));
    assert!(stderr.contains("not windows") || stderr.contains("not a patch"), "{stderr}");
    let stdout = ok(&train(&["--patches", s(&patches)]));
    assert!(stdout.contains("held-out weight MAE on 6 images"), "{stdout}");
    let ablation = root.join("ablation");
    let checkpoint = bp.join("checkpoint.ckpt");
    // Beside a BPNet of the whole face, which is scored in the patch BPNet's view too.
    let whole_face = root.join("bp-whole");
    let target_data = dir.join("data/bpnet-target");
    let mut args = vec!["train", "bpnet", "--rig", "builtin:ben", "--dataset", s(&target_data)];
    args.extend(["--quality", "tiny", "--steps", "3", "--out", s(&whole_face)]);
    ok(&bin(&args));
    let whole_face = whole_face.join("checkpoint.ckpt");
    let mut args = vec!["eval", "--model", s(&dir), "--animation", s(&take), "--ablation", s(&checkpoint)];
    args.extend(["--ablation", s(&whole_face), "--test-data", s(&held_out), "--out", s(&ablation)]);
    let stdout = ok(&bin(&args));
    assert!(stdout.contains("in the patch PSNR"), "{stdout}");
    let scores: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ablation.join("scores.json")).unwrap()).unwrap();
    let rows = &scores["networks"]["ablation"];
    assert_eq!((&rows[0]["loss"], &rows[0]["reads_patch"]), (&"both".into(), &true.into()), "{rows}");
    let (whole, patch) =
        (rows[0]["renders"]["psnr"].as_f64().unwrap(), rows[0]["patch"]["psnr"].as_f64().unwrap());
    // Renders at a trained BPNet's weights are far nearer the held-out frames than a blank
    // image is (under 10 dB), in the face and in the patch, for both rows.
    assert!(whole > 15.0 && patch > 15.0 && whole != patch, "{rows}");
    assert!(rows[1]["patch"]["psnr"].as_f64().unwrap() > 15.0, "{rows}");

    // Again: everything is found done. Without the patch: the ReenactNet's
    // settings disagree, and the bundle is left as it was.
    let bundle_bytes = std::fs::read(dir.join(BUNDLE_FILE)).unwrap();
    ok(&fit_patch(&toml));
    assert_eq!(std::fs::read(dir.join(BUNDLE_FILE)).unwrap(), bundle_bytes);
    let stderr = failure(&fit_patch(&recipe.clone().without_patch().to_toml().unwrap()));
    assert!(stderr.contains("reenactnet"), "{stderr}");
    assert_eq!(std::fs::read(dir.join(BUNDLE_FILE)).unwrap(), bundle_bytes);
    let _ = std::fs::remove_dir_all(root);
}
