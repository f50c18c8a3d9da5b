//! Hostile but fair input through the binary: each case gives a clear error naming what is at
//! fault, or the right result, and never replaces an input.

use std::path::{Path, PathBuf};
use std::process::Output;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-hostile-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget")).args(args).output().unwrap()
}

fn fails_with(output: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "expected a failure mentioning {needle:?}");
    assert!(stderr.contains(needle), "expected {needle:?} in:\n{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

fn succeeds(output: &Output) {
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn sampling_edge_cases() {
    let dir = temp_dir("sample");
    let out = dir.join("one.csv");
    succeeds(&run(&["sample", "--rig", "builtin:ben", "--frames", "1", "--out", s(&out)]));
    let take = blendshape::Animation::read(&out, 30.0).unwrap();
    assert_eq!(take.frame_count(), 1);
    for fps in ["0", "-1", "NaN"] {
        fails_with(
            &run(&[
                "sample",
                "--rig",
                "builtin:ben",
                &format!("--fps={fps}"),
                "--out",
                s(&dir.join("x.csv")),
            ]),
            "frame rate must be positive",
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn datasets_refuse_empty_takes_and_absurd_jitter() {
    let dir = temp_dir("dataset");
    let header_only = dir.join("header.csv");
    std::fs::write(&header_only, "Timecode,BlendShapeCount,JawOpen\n").unwrap();
    let out = dir.join("data");
    fails_with(
        &run(&[
            "dataset",
            "--rig",
            "builtin:ada",
            "--animation",
            s(&header_only),
            "--frames",
            "4",
            "--out",
            s(&out),
        ]),
        "no frames",
    );
    fails_with(
        &run(&["dataset", "--rig", "builtin:ada", "--jitter", "1e30", "--out", s(&out)]),
        "--jitter must be",
    );
    // A folder holding a stray images.u8 and no manifest is not truncated.
    let stray = dir.join("stray");
    std::fs::create_dir_all(&stray).unwrap();
    std::fs::write(stray.join("images.u8"), b"precious").unwrap();
    fails_with(
        &run(&["dataset", "--rig", "builtin:ben", "--frames", "2", "--size", "16", "--out", s(&stray)]),
        "no manifest.json",
    );
    assert_eq!(std::fs::read(stray.join("images.u8")).unwrap(), b"precious");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn sizes_past_the_limits_are_refused() {
    let dir = temp_dir("sizes");
    let png = dir.join("x.png");
    fails_with(
        &run(&["render", "--rig", "builtin:ben", "--size", "100000", "--out", s(&png)]),
        "past the limits",
    );
    fails_with(
        &run(&["render", "--rig", "builtin:ben", "--supersample", "3000", "--out", s(&png)]),
        "past the limits",
    );
    fails_with(
        &run(&[
            "eval",
            "--source",
            "builtin:ada",
            "--target",
            "builtin:ben",
            "--rbf-poses",
            "100000",
            "--out",
            s(&dir.join("e")),
        ]),
        "2 to 2048 paired poses",
    );
    fails_with(
        &run(&["dataset", "--rig", "builtin:ben", "--size", "100000", "--out", s(&dir.join("d"))]),
        "past the limits",
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn unbounded_and_overflowing_inputs_are_refused() {
    let dir = temp_dir("unbounded");
    // Reading a file with no end stops at the input limit.
    fails_with(&run(&["inspect", "/dev/zero"]), "limit");
    // So is a checkpoint that is not a regular file (its size cannot be checked first).
    let take = dir.join("take.csv");
    succeeds(&run(&["sample", "--rig", "builtin:ada", "--frames", "2", "--out", s(&take)]));
    fails_with(
        &run(&[
            "retarget",
            "--animation",
            s(&take),
            "--source",
            "builtin:ada",
            "--target",
            "builtin:ben",
            "--reenact",
            "/dev/zero",
            "--bpnet",
            "/dev/zero",
            "--out",
            s(&dir.join("out.csv")),
        ]),
        "not a regular file",
    );
    // A manifest whose scale overflows every position to infinity.
    std::fs::write(dir.join("neutral.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    std::fs::create_dir_all(dir.join("shapes")).unwrap();
    std::fs::write(dir.join("shapes/up.obj"), "v 0 0 1\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let manifest = dir.join("rig.toml");
    let text = |scale: &str| {
        format!("scale = {scale}\n[mesh]\nobj = \"neutral.obj\"\n[[shapes]]\nformat = \"obj\"\ndir = \"shapes\"\n")
    };
    std::fs::write(&manifest, text("2.0")).unwrap();
    succeeds(&run(&["inspect", s(&manifest)]));
    std::fs::write(&manifest, text("1e37")).unwrap();
    fails_with(&run(&["inspect", s(&manifest)]), "overflow");
    // A rename key that names no file is a typo, not a no-op.
    std::fs::write(&manifest, text("1.0") + "rename = { \"upp\" = \"raise\" }\n").unwrap();
    fails_with(&run(&["inspect", s(&manifest)]), "rename key `upp`");
    std::fs::write(&manifest, text("1.0") + "rename = { \"up\" = \"raise\" }\n").unwrap();
    let out = run(&["inspect", s(&manifest)]);
    succeeds(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("raise"));
    // `a.target` beside `a.target.gz`: which one is meant cannot be guessed.
    std::fs::create_dir_all(dir.join("targets")).unwrap();
    std::fs::write(dir.join("targets/lift.target"), "0 0 0 0.5\n").unwrap();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut gz, b"0 0 0 0.25\n").unwrap();
    std::fs::write(dir.join("targets/lift.target.gz"), gz.finish().unwrap()).unwrap();
    let target_manifest = dir.join("mh.toml");
    std::fs::write(
        &target_manifest,
        "[mesh]\nobj = \"neutral.obj\"\n[[shapes]]\nformat = \"target\"\ndir = \"targets\"\n",
    )
    .unwrap();
    fails_with(&run(&["inspect", s(&target_manifest)]), "has two files");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn outputs_never_replace_inputs() {
    let dir = temp_dir("inputs");
    let take = dir.join("take.csv");
    succeeds(&run(&["sample", "--rig", "builtin:ada", "--frames", "5", "--out", s(&take)]));
    let before = std::fs::read(&take).unwrap();
    fails_with(
        &run(&["map", "--animation", s(&take), "--rig", "builtin:ben", "--out", s(&take)]),
        "is an input",
    );
    // The same file by another spelling of its path.
    let other = dir.join(".").join("take.csv");
    fails_with(
        &run(&["retarget", "--animation", s(&take), "--target", "builtin:ben", "--out", s(&other)]),
        "is an input",
    );
    fails_with(
        &run(&["render", "--rig", "builtin:ada", "--animation", s(&take), "--out", s(&take)]),
        "is an input",
    );
    assert_eq!(std::fs::read(&take).unwrap(), before, "the input was touched");
    // Two outputs of one command that are one file: refused before anything is written.
    let gif = dir.join("o.gif");
    let both = ["retarget", "--animation", s(&take), "--target", "builtin:ben", "--out", s(&gif)];
    fails_with(&run(&[&both[..], &["--preview", s(&gif)]].concat()), "--preview");
    assert!(!gif.exists(), "nothing was written");
    // An output that cannot be written is found before the work, not after it.
    let nowhere = dir.join("missing-folder/p.gif");
    let csv = dir.join("o.csv");
    let to_csv = ["retarget", "--animation", s(&take), "--target", "builtin:ben", "--out", s(&csv)];
    fails_with(&run(&[&to_csv[..], &["--preview", s(&nowhere)]].concat()), "cannot write");
    assert!(!csv.exists(), "nothing was written");
    // A take with a header and no frames is named, not retargeted (a preview of it panicked).
    let header_only = dir.join("header.csv");
    std::fs::write(&header_only, "Timecode,BlendShapeCount,JawOpen\n").unwrap();
    let mp4 = dir.join("o.mp4");
    let empty =
        ["retarget", "--animation", s(&header_only), "--target", "builtin:ben", "--source", "builtin:ada"];
    fails_with(
        &run(&[&empty[..], &["--out", s(&dir.join("e.csv")), "--preview", s(&mp4)]].concat()),
        "no frames",
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn existing_outputs_are_replaced_only_with_force_and_folders_whole() {
    let dir = temp_dir("force");
    let take = dir.join("take.csv");
    succeeds(&run(&["sample", "--rig", "builtin:ada", "--frames", "5", "--seed", "1", "--out", s(&take)]));
    let first = std::fs::read(&take).unwrap();
    let again = ["sample", "--rig", "builtin:ada", "--frames", "5", "--seed", "2", "--out", s(&take)];
    fails_with(&run(&again), "pass --force");
    assert_eq!(std::fs::read(&take).unwrap(), first, "refused, so untouched");
    succeeds(&run(&[&again[..], &["--force"]].concat()));
    assert_ne!(std::fs::read(&take).unwrap(), first, "replaced with --force");
    let mapped = dir.join("mapped.csv");
    let map = ["map", "--animation", s(&take), "--rig", "builtin:ben", "--out", s(&mapped)];
    succeeds(&run(&map));
    fails_with(&run(&map), "pass --force");
    let retargeted = dir.join("retargeted.csv");
    let retarget = ["retarget", "--animation", s(&take), "--target", "builtin:ben", "--out", s(&retargeted)];
    succeeds(&run(&retarget));
    fails_with(&run(&retarget), "pass --force");

    // A report folder: refused when it holds files, replaced whole with --force (an earlier
    // run's stray file is gone, no staging folder is left), kept as it was when the run fails.
    let report = dir.join("report");
    std::fs::create_dir_all(&report).unwrap();
    std::fs::write(report.join("stale.txt"), "from before").unwrap();
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "--source", "builtin:ada", "--target", "builtin:ben", "--frames", "60"];
        args.extend_from_slice(&["--out", s(&report)]);
        args.extend_from_slice(extra);
        run(&args)
    };
    fails_with(&eval(&[]), "pass --force");
    fails_with(&eval(&["--force", "--reenact", "missing.ckpt", "--bpnet", "missing.ckpt"]), "missing.ckpt");
    assert!(report.join("stale.txt").is_file(), "a failed run leaves the old folder as it was");
    succeeds(&eval(&["--force"]));
    assert!(report.join("report.md").is_file() && !report.join("stale.txt").exists());
    let leftovers: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "staging folders left: {leftovers:?}");
    // An input inside the folder to be replaced is refused, not deleted.
    let inside = report.join("source.csv");
    fails_with(&eval(&["--force", "--animation", s(&inside)]), "an input of this command");
    assert!(inside.is_file());
    let meshes = dir.join("meshes");
    let export = [
        "export",
        "--rig",
        "builtin:ben",
        "--animation",
        s(&retargeted),
        "--every",
        "2",
        "--out",
        s(&meshes),
    ];
    succeeds(&run(&export));
    fails_with(&run(&export), "pass --force");
    succeeds(&run(&[&export[..], &["--force"]].concat()));
    assert_eq!(std::fs::read_dir(&meshes).unwrap().count(), 3, "frames 0, 2, 4");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn channels_with_commas_survive_a_csv_round_trip() {
    let dir = temp_dir("quotes");
    let json = dir.join("take.json");
    std::fs::write(
        &json,
        r#"{"frame_rate": 30, "channels": ["jawOpen", "jaw,Open", "say \"hi\""], "frames": [[0.5, 0.25, 1]], "timecodes": ["00:00:01,5"]}"#,
    )
    .unwrap();
    let take = blendshape::Animation::read(&json, 30.0).unwrap();
    let csv = dir.join("take.csv");
    take.write_csv(&csv).unwrap();
    assert_eq!(blendshape::Animation::read(&csv, 30.0).unwrap(), take);
    // `map` reads it and writes the mapped take, which reads back too.
    let mapped = dir.join("mapped.csv");
    succeeds(&run(&["map", "--animation", s(&csv), "--rig", "builtin:ada", "--out", s(&mapped)]));
    let back = blendshape::Animation::read(&mapped, 30.0).unwrap();
    assert_eq!(back.frame(0)[back.channel_index("jawOpen").unwrap()], 0.5);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn training_and_evaluation_refuse_meaningless_settings() {
    let dir = temp_dir("train");
    let data = dir.join("data");
    succeeds(&run(&["dataset", "--rig", "builtin:ben", "--frames", "4", "--size", "32", "--out", s(&data)]));
    let train = |extra: &[&str]| {
        let mut args =
            vec!["train", "bpnet", "--rig", "builtin:ben", "--dataset", s(&data), "--quality", "tiny"];
        args.extend_from_slice(extra);
        run(&args)
    };
    fails_with(&train(&["--steps", "0", "--out", s(&dir.join("bp0"))]), "at least one step");
    assert!(!dir.join("bp0/checkpoint.ckpt").exists());
    fails_with(
        &train(&["--steps", "2", "--lambda-r=-1e9", "--out", s(&dir.join("bp1"))]),
        "lambda_r must be",
    );
    // A take none of whose channels the source has: an error, not perfect scores.
    let take = dir.join("angles.csv");
    std::fs::write(&take, "Timecode,BlendShapeCount,HeadYaw\n00:00:00:00.000,1,0.3\n").unwrap();
    fails_with(
        &run(&[
            "eval",
            "--source",
            "builtin:ada",
            "--target",
            "builtin:ben",
            "--animation",
            s(&take),
            "--out",
            s(&dir.join("eval")),
        ]),
        "none of its channels",
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn endless_configs_huge_takes_and_overflowing_epochs_are_named() {
    let dir = temp_dir("limits");
    std::fs::create_dir_all(&dir).unwrap();
    // A config read from an endless file stops at its limit.
    fails_with(&run(&["--config", "/dev/zero", "sample", "--rig", "builtin:ada", "--out", "x.csv"]), "limit");
    // A generated take of a hundred million frames is a typo, refused before it is allocated.
    for command in [&["sample", "--rig", "builtin:ada"][..], &["demo", "--no-networks"][..]] {
        let out = dir.join("huge");
        fails_with(&run(&[command, &["--frames", "100000000", "--out", s(&out)]].concat()), "at most");
    }
    // Epochs whose steps do not fit a count are refused, not wrapped around.
    let data = dir.join("data");
    succeeds(&run(&["dataset", "--rig", "builtin:ben", "--frames", "2", "--size", "16", "--out", s(&data)]));
    let train = ["train", "bpnet", "--rig", "builtin:ben", "--dataset", s(&data), "--quality", "tiny"];
    let out = dir.join("bp");
    fails_with(
        &run(&[&train[..], &["--batch", "1", "--epochs", &u64::MAX.to_string(), "--out", s(&out)]].concat()),
        "more steps than can be counted",
    );
    assert!(!out.join("checkpoint.ckpt").exists());
    // A dataset of a take none of whose channels the rig has would be a dataset of neutral faces.
    let take = dir.join("other.csv");
    std::fs::write(&take, "Timecode,BlendShapeCount,NotAShape\n00:00:00:00.000,1,0.5\n").unwrap();
    fails_with(
        &run(&[
            "dataset",
            "--rig",
            "builtin:ben",
            "--animation",
            s(&take),
            "--size",
            "16",
            "--out",
            s(&dir.join("d2")),
        ]),
        "none of its channels",
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_take_that_matches_no_target_name_is_refused_not_written_as_zeros() {
    let dir = temp_dir("nonames");
    let take = dir.join("take.csv");
    succeeds(&run(&["sample", "--rig", "builtin:ada", "--frames", "5", "--out", s(&take)]));
    // A character whose file names none of its morph targets reads them as `target_N`.
    let ben = blendshape::procedural::builtin("ben").unwrap().rig;
    let shapes = ben
        .shapes()
        .iter()
        .enumerate()
        .map(|(i, shape)| blendshape::Shape { name: format!("target_{i}"), delta: shape.delta.clone() })
        .collect();
    let unnamed =
        blendshape::Rig::new("unnamed", ben.neutral().to_vec(), ben.triangles().to_vec(), shapes).unwrap();
    let glb = dir.join("unnamed.glb");
    blendshape::gltf::write_glb(&unnamed, None, &glb).unwrap();
    let out = dir.join("out.csv");
    fails_with(
        &run(&["retarget", "--animation", s(&take), "--target", s(&glb), "--out", s(&out)]),
        "matches a shape of the rig unnamed by name (target_0",
    );
    fails_with(&run(&["map", "--animation", s(&take), "--rig", s(&glb), "--out", s(&out)]), "take.csv");
    assert!(!out.exists(), "nothing was written");
    let _ = std::fs::remove_dir_all(dir);
}

/// Every file a command reads through a bundle, a manifest or a glTF's buffers is an input
/// too: an output that is one of them, or a folder holding one, is refused, `--force` or not,
/// and the file is left as it was.
#[test]
fn outputs_never_replace_what_bundles_manifests_and_gltf_buffers_read() {
    let dir = temp_dir("indirect-inputs");
    let take = dir.join("take.csv");
    succeeds(&run(&["sample", "--rig", "builtin:ada", "--frames", "4", "--out", s(&take)]));
    // A character GLB in a folder of its own, and a bundle fitted onto it.
    let character_dir = dir.join("character");
    std::fs::create_dir_all(&character_dir).unwrap();
    let ben_glb = character_dir.join("ben.glb");
    succeeds(&run(&["export", "--rig", "builtin:ben", "--out", s(&ben_glb)]));
    let bundle = dir.join("bundle");
    succeeds(&run(&[
        "fit",
        "--source",
        "builtin:ada",
        "--target",
        s(&ben_glb),
        "--quality",
        "tiny",
        "--out",
        s(&bundle),
    ]));
    let kept: Vec<(PathBuf, Vec<u8>)> = [bundle.join("retargeter.json"), ben_glb.clone()]
        .into_iter()
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect();
    let retarget = ["retarget", "--model", s(&bundle), "--animation", s(&take), "--force", "--out"];
    let bundle_file = bundle.join("retargeter.json");
    fails_with(&run(&[&retarget[..], &[s(&bundle_file)]].concat()), "an input of this command");
    fails_with(&run(&[&retarget[..], &[s(&ben_glb)]].concat()), "is an input");
    fails_with(
        &run(&["eval", "--model", s(&bundle), "--frames", "4", "--force", "--out", s(&character_dir)]),
        "an input of this command",
    );
    fails_with(
        &run(&[
            "eval",
            "--model",
            s(&bundle),
            "--frames",
            "4",
            "--force",
            "--out",
            s(&bundle.join("report")),
        ]),
        "an input of this command",
    );
    for (path, bytes) in &kept {
        assert_eq!(&std::fs::read(path).unwrap(), bytes, "{} was touched", path.display());
    }

    // A manifest's meshes and shape files, and its root folder.
    let rig_dir = dir.join("rig");
    std::fs::create_dir_all(rig_dir.join("shapes")).unwrap();
    let ben = blendshape::procedural::builtin("ben").unwrap().rig;
    let neutral = rig_dir.join("neutral.obj");
    blendshape::obj::write_obj(&neutral, ben.neutral(), ben.triangles(), None).unwrap();
    let mut one = vec![0.0; ben.shape_count()];
    one[ben.shape_index("jawOpen").unwrap()] = 1.0;
    let jaw = rig_dir.join("shapes/jawOpen.obj");
    blendshape::obj::write_obj(&jaw, &ben.evaluate(&one).unwrap(), ben.triangles(), None).unwrap();
    let manifest = rig_dir.join("r.toml");
    std::fs::write(
        &manifest,
        "[mesh]\nobj = \"neutral.obj\"\n\n[[shapes]]\nformat = \"obj\"\ndir = \"shapes\"\n",
    )
    .unwrap();
    let before = (std::fs::read(&neutral).unwrap(), std::fs::read(&jaw).unwrap());
    for out in [&neutral, &jaw] {
        fails_with(
            &run(&["map", "--animation", s(&take), "--rig", s(&manifest), "--force", "--out", s(out)]),
            "is an input",
        );
    }
    fails_with(
        &run(&[
            "eval",
            "--source",
            s(&manifest),
            "--target",
            "builtin:ben",
            "--frames",
            "4",
            "--force",
            "--out",
            s(&rig_dir),
        ]),
        "an input of this command",
    );
    assert_eq!((std::fs::read(&neutral).unwrap(), std::fs::read(&jaw).unwrap()), before);

    // A .gltf's buffer in a file beside it.
    let (json, bin) = {
        let bytes = std::fs::read(&ben_glb).unwrap();
        let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let json: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
        (json, bytes[28 + json_len..].to_vec())
    };
    let mut json = json;
    json["buffers"][0]["uri"] = serde_json::json!("ben.bin");
    let gltf = dir.join("ben.gltf");
    let buffer = dir.join("ben.bin");
    std::fs::write(&gltf, serde_json::to_vec(&json).unwrap()).unwrap();
    std::fs::write(&buffer, &bin[..json["buffers"][0]["byteLength"].as_u64().unwrap() as usize]).unwrap();
    succeeds(&run(&["inspect", s(&gltf)]));
    let before = std::fs::read(&buffer).unwrap();
    fails_with(
        &run(&["sample", "--rig", s(&gltf), "--frames", "3", "--force", "--out", s(&buffer)]),
        "is an input",
    );
    assert_eq!(std::fs::read(&buffer).unwrap(), before);

    // The same file by a hard link.
    let link = dir.join("link.csv");
    std::fs::hard_link(&take, &link).unwrap();
    let before = std::fs::read(&take).unwrap();
    fails_with(
        &run(&["map", "--animation", s(&take), "--rig", "builtin:ben", "--force", "--out", s(&link)]),
        "is an input",
    );
    assert_eq!(std::fs::read(&take).unwrap(), before);
    let _ = std::fs::remove_dir_all(dir);
}

/// Runs the binary with `args` under an address-space limit of `mib` MiB (`prlimit`, as a
/// small machine would): a run that aborts or is killed for memory fails the test.
fn run_limited(mib: u64, args: &[&str]) -> Output {
    let output = std::process::Command::new("prlimit")
        .arg(format!("--as={}", mib << 20))
        .arg("--")
        .arg(env!("CARGO_BIN_EXE_faceretarget"))
        .args(args)
        .output()
        .expect("prlimit (util-linux) runs the command under the limit");
    assert!(
        output.status.code().is_some(),
        "`{}` was killed ({}) under {mib} MiB: {}",
        args.join(" "),
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// What a file holds, not what it could hold, sizes the memory a take costs: blank lines and a
/// line of commas are not records to keep, and a long take is written back as it streams.
#[test]
fn large_and_degenerate_takes_stay_within_a_small_memory() {
    let dir = temp_dir("memory");
    let blank = dir.join("blank.csv");
    std::fs::write(&blank, format!("Timecode,BlendShapeCount,JawOpen\n{}", "\n".repeat(32 << 20))).unwrap();
    let commas = dir.join("commas.csv");
    std::fs::write(&commas, format!("Timecode,BlendShapeCount,JawOpen\n{}", ",".repeat(40 << 20))).unwrap();
    let long = dir.join("long.json");
    let frames = vec!["[0.5]"; 2_000_000].join(",");
    std::fs::write(&long, format!("{{\"channels\":[\"jawOpen\"],\"frame_rate\":60,\"frames\":[{frames}]}}"))
        .unwrap();
    let map = |take: &Path, out: &Path| {
        run_limited(1024, &["map", "--animation", s(take), "--rig", "builtin:ben", "--out", s(out)])
    };
    let out = map(&blank, &dir.join("blank-out.csv"));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
    fails_with(&map(&commas, &dir.join("commas-out.csv")), "fields in one record");
    succeeds(&map(&long, &dir.join("long-out.json")));
    succeeds(&map(&long, &dir.join("long-out.csv")));
    let back = blendshape::Animation::read(&dir.join("long-out.csv"), 60.0).unwrap();
    assert_eq!(back.frame_count(), 2_000_000);
    let _ = std::fs::remove_dir_all(dir);
}

/// A dataset's image side sizes a training step: one too large for the process's memory is
/// refused before the network is built, naming what it needs, instead of aborting mid-step.
#[test]
fn training_steps_larger_than_the_memory_limit_are_refused_up_front() {
    let dir = temp_dir("step-memory");
    let (data, out) = (dir.join("d1024"), dir.join("bp"));
    succeeds(&run(&[
        "dataset",
        "--rig",
        "builtin:ben",
        "--size",
        "1024",
        "--frames",
        "1",
        "--out",
        s(&data),
    ]));
    let output = run_limited(
        1536,
        &["train", "bpnet", "--rig", "builtin:ben", "--dataset", s(&data), "--steps", "1", "--out", s(&out)],
    );
    fails_with(&output, "needs about 7.7 GiB, past the 1.1 GiB this process may use");
    assert!(!out.join("checkpoint.ckpt").exists());
    let _ = std::fs::remove_dir_all(dir);
}
