//! `cargo xtask <task>`: developer automation that needs tools the tests must not.
//!
//! - `fixtures`: metric fixtures from the reference Python implementations
//!   (scikit-image, pytorch-msssim, numpy) into `metrics/tests/fixtures/metrics.json`. Makes its
//!   own venv under `target/xtask/venv` from `xtask/python/requirements-fixtures.txt` (pinned;
//!   the PyPI `torch` wheel is the CUDA build, ~3 GB with its NVIDIA packages, and runs on CPU).
//!
//! - `golden`: Mitsuba 3 golden images for the renderer's physically based diffuse mode into
//!   `raster/tests/golden/` (scenes from `golden.rs`, rendered by `xtask/python/golden.py` at
//!   exact pixel centres with the `direct` integrator, `scalar_rgb`), in `target/xtask/venv-golden`.
//!
//! - `bench-reenact`: ReenactNet's training step (also with a patch branch) and inference, ours (criterion,
//!   `autoenc/benches/step.rs`) and PyTorch's on the same architecture
//!   (`xtask/python/reenactnet_peer.py`, `torch.set_num_threads` = ours) before and after ours in
//!   one run, then a table of medians and ratios against the faster PyTorch run (also written to
//!   `target/xtask/bench-reenact.md`). Uses the `fixtures` venv (it pins torch).
//!
//! - `bench-live --model DIR [--minutes N]`: `faceretarget live` fed the recorded Live Link
//!   Face packets at 60 fps over loopback, then an N-minute stream (default 10): latency p50 /
//!   p99 / max from arrival to send, frames back, CPU share, memory after a minute and at the
//!   end (`bench_live.rs`; also written to `target/xtask/bench-live.md`).
//!
//! - `rescore-smoothing TARGET SUITE_DIR SETTING…`: other `--smooth` settings on a suite `eval`
//!   already ran (each take folder's unsmoothed output, scored as the suite scores it, per part
//!   and over the mesh, with the jitter and the lag in frames), without running the networks
//!   again (`rescore_smoothing.rs`; also written to `target/xtask/rescore-smoothing.md`).
//!
//! - `blender`: Blender (Debian's `blender`) as a client of our GLBs (`xtask/blender_check.py`):
//!   it imports them with our shape key names and their animation's keys equal to the take's to
//!   1e-4, and a GLB Blender exports from one reads back into a rig whose `V(w)` equals ours to
//!   1e-5 m; a character Blender builds as rigged avatars are (`xtask/blender_character.py`: a
//!   head and a teeth mesh with shape keys of its own, skinned under a scaled, moved armature)
//!   reads back at the positions Blender shows (1e-5 m), with the same target names when they are
//!   moved to its primitives' extras (where UniVRM writes them), and a take added to it animates both
//!   meshes as Blender imports them, as does a take on its expressions baked into it made a VRM
//!   avatar (each mesh's shape keys the expressions' mix); with `../shared/data`, the MakeHuman head too, and Blender's export of it becomes
//!   `fit`'s target (tiny scale), `dao.csv` is retargeted into it, and Blender and the Khronos
//!   validator read the result.
//! - `fuzz [--minutes N]`: the readers' fuzz properties (`blendshape/tests/fuzz.rs`: arbitrary
//!   bytes and mutations of valid CSV, JSON, OBJ, `.target`(`.gz`), rig manifest and profile
//!   files; `retarget/tests/fuzz.rs`: dataset manifests and both networks' checkpoints, re-checksummed
//!   after mutation) in release, round after round with a fresh seed (`FUZZ_TARGETS` gives the
//!   cases per property), until N minutes (default 10) have passed; prints the inputs run per
//!   target. The test suite runs the same properties with a few cases and a fixed seed. Each
//!   round also runs the `commands` target (`fuzz_commands.rs`): the release binary's commands on
//!   mutated bundles, manifests, GLBs, takes, profiles and configs under a 4 GiB address-space
//!   limit and a time limit, each run a result or a typed error with every input unchanged.
//!
//! - `gltf-fixtures`: gltfpack's (npm) meshopt-compressed copies of the built-in `ben`
//!   (lossless, quantized, exponential-filtered floats) into `blendshape/tests/fixtures`.
//!
//! - `vrm-accuracy [--seeds 1,2,3]`: an ARKit performance fitted onto a VRM avatar's expressions
//!   (the MakeHuman ARKit head with eighteen presets made of its ARKit shapes; `fit` per seed), every
//!   suite take scored against the mesh the take gives the same head by names, beside the neutral,
//!   RBF and the best expression weights (`vrm_accuracy.rs`; also written to
//!   `target/xtask/vrm-accuracy/vrm-accuracy.md`).
//!
//! - `vendor-three`: three.js from npm (`webview::assets::THREE_VERSION`) into
//!   `webview/assets/vendor/three`, which the view's page is built with.
//!
//! Tests read the committed fixtures and goldens and never run Python.

mod bench_live;
mod fuzz_commands;
mod golden;
mod rescore_smoothing;
mod vrm_accuracy;

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask lives in the workspace").to_path_buf()
}

fn run(command: &mut Command) -> Result<()> {
    eprintln!("+ {command:?}");
    let status = command.status().with_context(|| format!("starting {command:?}"))?;
    if !status.success() {
        bail!("{command:?} failed with {status}");
    }
    Ok(())
}

/// Creates (once) the venv `target/xtask/NAME` with `requirements` installed; returns its python.
fn venv(name: &str, requirements: &Path) -> Result<PathBuf> {
    let dir = root().join("target/xtask").join(name);
    let python = dir.join("bin/python");
    let stamp = dir.join("installed-requirements.txt");
    let wanted = std::fs::read_to_string(requirements)
        .with_context(|| format!("reading {}", requirements.display()))?;
    if !python.exists() {
        run(Command::new("python3").args(["-m", "venv"]).arg(&dir))?;
    }
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) {
        run(Command::new(&python).args(["-m", "pip", "install", "--quiet", "-r"]).arg(requirements))?;
        std::fs::write(&stamp, wanted)?;
    }
    Ok(python)
}

fn fixtures() -> Result<()> {
    let root = root();
    let python = venv("venv", &root.join("xtask/python/requirements-fixtures.txt"))?;
    let out = root.join("metrics/tests/fixtures/metrics.json");
    run(Command::new(python).arg(root.join("xtask/python/metric_fixtures.py")).arg(&out))?;
    Ok(())
}

fn golden() -> Result<()> {
    let root = root();
    let python = venv("venv-golden", &root.join("xtask/python/requirements-golden.txt"))?;
    let golden = root.join("raster/tests/golden");
    let scenes = golden::write_scenes(&root, &golden, &root.join("target/xtask/golden"))?;
    let mut command = Command::new(python);
    // drjit keeps its kernel cache under $HOME/.drjit: keep it inside the venv folder.
    command.env("HOME", root.join("target/xtask/venv-golden")).current_dir(&root);
    run(command.arg(root.join("xtask/python/golden.py")).args(&scenes))?;
    Ok(())
}

/// Median of a criterion benchmark, seconds.
fn criterion_median(group: &str, id: &str) -> Result<f64> {
    let path = root().join("target/criterion").join(group).join(id).join("new/estimates.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let json: serde_json::Value = serde_json::from_str(&text)?;
    json["median"]["point_estimate"].as_f64().map(|ns| ns * 1e-9).context("no median in estimates.json")
}

fn bench_reenact() -> Result<()> {
    let root = root();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2);
    // The fixtures venv already pins torch; the peer needs nothing else.
    let python = venv("venv", &root.join("xtask/python/requirements-fixtures.txt"))?;
    // The peer runs before and after ours and the faster of its two medians is kept: on this
    // shared machine one PyTorch run's 64² step ranged 97–201 ms, and the comparison should not
    // flatter us with a slow one.
    let run_peer = || -> Result<serde_json::Value> {
        let output = Command::new(&python)
            .arg(root.join("xtask/python/reenactnet_peer.py"))
            .arg(threads.to_string())
            .output()
            .context("running the PyTorch peer")?;
        if !output.status.success() {
            bail!("PyTorch peer failed: {}", String::from_utf8_lossy(&output.stderr));
        }
        serde_json::from_slice(&output.stdout).context("peer output is not JSON")
    };
    let before = run_peer()?;
    run(Command::new("cargo")
        .current_dir(&root)
        .args(["bench", "-p", "autoenc", "--bench", "step", "--", "--noplot"]))?;
    let after = run_peer()?;
    let rows = [
        ("train step 64² (16 + 16 images)", "reenactnet_train_step", "64", "train_step_64"),
        ("train step 128² (16 + 16 images)", "reenactnet_train_step", "128", "train_step_128"),
        ("train step 64² + 64² patch branch", "reenactnet_train_step", "64_patch64", "train_step_64_patch64"),
        ("inference 64², batch 1", "reenactnet_inference", "64_batch1", "inference_64_batch1"),
        ("inference 64², batch 16", "reenactnet_inference", "64_batch16", "inference_64_batch16"),
    ];
    let mut table = format!(
        "| ReenactNet ({threads} threads) | burn flex (ms) | PyTorch {} (ms): faster of (before / after) | ratio |\n|---|---|---|---|\n",
        before["torch"].as_str().unwrap_or("?")
    );
    for (label, group, id, key) in rows {
        let ours = criterion_median(group, id)?;
        let (first, second) =
            (before[key].as_f64().context("peer value")?, after[key].as_f64().context("peer value")?);
        let theirs = first.min(second);
        table.push_str(&format!(
            "| {label} | {:.1} | {:.1} ({:.1} / {:.1}) | {:.2} |\n",
            ours * 1e3,
            theirs * 1e3,
            first * 1e3,
            second * 1e3,
            ours / theirs
        ));
    }
    print!("{table}");
    std::fs::write(root.join("target/xtask/bench-reenact.md"), &table)?;
    Ok(())
}

/// The fuzz targets: package, test file, its properties, and cases of each per round.
const FUZZ_TARGETS: [(&str, &str, u64, u64); 2] = [
    // CSV, JSON, OBJ, `.target`(`.gz`), rig manifest, calibration profile, glTF, meshopt glTF.
    ("blendshape", "fuzz", 5, 5000),
    // Dataset manifest, ReenactNet and BPNet checkpoints (each case loads networks).
    ("retarget", "fuzz", 2, 2000),
];

/// Mutated command runs of the `commands` target per round.
const COMMAND_RUNS_PER_ROUND: usize = 40;

fn fuzz() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(2).collect();
    let minutes: f64 = match args.as_slice() {
        [] => 10.0,
        [flag, n] if flag == "--minutes" => n.parse().with_context(|| format!("--minutes {n}"))?,
        _ => bail!("usage: cargo xtask fuzz [--minutes N]"),
    };
    run(Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["build", "--release", "-p", "cli"])
        .current_dir(root()))?;
    let started = std::time::Instant::now();
    let mut inputs = [0u64; FUZZ_TARGETS.len()];
    let mut commands: std::collections::BTreeMap<&str, (u64, u64)> = Default::default();
    let mut round = 0u64;
    while started.elapsed().as_secs_f64() < minutes * 60.0 {
        round += 1;
        let found = fuzz_commands::round(&root(), round, COMMAND_RUNS_PER_ROUND)?;
        for (case, (results, errors)) in found.outcomes {
            let total = commands.entry(case).or_default();
            total.0 += results;
            total.1 += errors;
        }
        if !found.failures.is_empty() {
            bail!("fuzz round {round} of the commands found failures:\n{}", found.failures.join("\n"));
        }
        for (i, (package, test, properties, cases)) in FUZZ_TARGETS.iter().enumerate() {
            let mut command = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
            command
                .args(["test", "--release", "-p", package, "--test", test, "--quiet"])
                .env("PROPTEST_CASES", cases.to_string())
                .env("FUZZ_SEED", round.to_string())
                .current_dir(root());
            run(&mut command).with_context(|| {
                format!("fuzz round {round} of {package}/tests/{test}.rs (FUZZ_SEED={round}) found a failure")
            })?;
            inputs[i] += properties * cases;
        }
        eprintln!(
            "round {round}: {inputs:?} inputs so far, {:.1} min",
            started.elapsed().as_secs_f64() / 60.0
        );
    }
    for (case, (results, errors)) in &commands {
        println!("fuzz commands `{case}`: {results} results and {errors} typed errors, no failure");
    }
    for ((package, test, properties, cases), n) in FUZZ_TARGETS.iter().zip(inputs) {
        println!(
            "fuzz {package}/tests/{test}.rs: {round} rounds, {n} inputs ({properties} properties × {cases} cases \
             × {round}), no failure"
        );
    }
    Ok(())
}

/// Blender (Debian's `blender`, 3.4) as a real client of our GLBs: it imports them with their
/// shape key names and animation, and a GLB it exports reads back into the same rig.
fn blender() -> Result<()> {
    use blendshape::{gltf, procedural, ExpressionSpace, Manifest, Rig};
    let dir = root().join("target/xtask/blender");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    // The built-in faces, and the MakeHuman head (the character the retargeting check below
    // uses) when the shared data is beside the checkout.
    let mut rigs: Vec<(&str, Rig, ExpressionSpace)> = ["ben", "ada"]
        .into_iter()
        .map(|name| {
            let built = procedural::builtin(name).expect("built-in rig");
            let space = built.expression_space();
            (name, built.rig, space)
        })
        .collect();
    let makehuman = root().join("rigs/makehuman-arkit.toml");
    let shared = root().join("../shared/data").is_dir();
    if shared {
        let rig = Manifest::load(&makehuman)?;
        let names: Vec<&str> = rig.shape_names().collect();
        let space = ExpressionSpace::for_names(&names).with_face_regions(&rig);
        rigs.push(("makehuman", rig, space));
    } else {
        println!("blender: ../shared/data is missing: the MakeHuman character check is skipped");
    }
    for (name, rig, space) in &rigs {
        let take = space.sample_animation(24, 30.0, Default::default(), 1)?;
        gltf::write_glb(rig, Some(&take), &dir.join(format!("{name}-take.glb")))?;
        gltf::write_glb(rig, None, &dir.join(format!("{name}.glb")))?;
        write_expected(&take, &dir.join(format!("{name}-take.json")))?;
    }
    let names: Vec<&str> = rigs.iter().map(|(name, ..)| *name).collect();
    run_blender_check(&dir, &names)?;
    // Blender's GLB (its own vertex order and splits) against ours: vertices matched by neutral
    // position, then V(w) compared for sampled poses.
    for (name, rig, space) in &rigs {
        let ours = rig.clone().scaled(rig.units().meters().unwrap_or(1.0));
        let theirs = gltf::load_gltf(&dir.join(format!("{name}-blender.glb")), None)?;
        let our_names: Vec<&str> = ours.shape_names().collect();
        let their_names: Vec<&str> = theirs.shape_names().collect();
        if our_names != their_names {
            bail!("{name}: Blender's GLB has shapes {their_names:?}, ours {our_names:?}");
        }
        // Vertices that coincide at rest (the lips' two sides) may move apart: a vertex of
        // Blender's is matched to the coinciding vertex of ours that it follows best.
        let poses: Vec<Vec<f32>> =
            space.sample_poses(8, 11).chunks(ours.shape_count()).map(<[f32]>::to_vec).collect();
        let posed_ours: Vec<Vec<[f32; 3]>> =
            poses.iter().map(|w| ours.evaluate(w)).collect::<Result<_, _>>()?;
        let posed_theirs: Vec<Vec<[f32; 3]>> =
            poses.iter().map(|w| theirs.evaluate(w)).collect::<Result<_, _>>()?;
        let gap = |p: &[f32; 3], q: &[f32; 3]| (0..3).map(|c| (p[c] - q[c]).abs()).fold(0.0f32, f32::max);
        let mut worst = 0.0f32;
        for (v, p) in theirs.neutral().iter().enumerate() {
            let closest = ours.neutral().iter().map(|q| gap(p, q)).fold(f32::INFINITY, f32::min);
            let best = (0..ours.vertex_count())
                .filter(|&o| gap(p, &ours.neutral()[o]) <= closest + 1e-7)
                .map(|o| {
                    posed_ours
                        .iter()
                        .zip(&posed_theirs)
                        .map(|(a, b)| gap(&a[o], &b[v]))
                        .fold(0.0f32, f32::max)
                })
                .fold(f32::INFINITY, f32::min);
            worst = worst.max(best);
        }
        println!(
            "{name}: Blender's GLB ({} vertices, ours {}) reads back with V(w) within {worst:.2e} m of ours",
            theirs.vertex_count(),
            ours.vertex_count()
        );
        if worst > 1e-5 {
            bail!("{name}: Blender's GLB differs from ours by {worst} m");
        }
    }
    println!("blender: imports keep names and animation, and Blender's export reads back equal");
    blender_character(&dir)?;
    if shared {
        retarget_onto_blender_character(&dir)?;
    }
    Ok(())
}

/// Runs `blender_character.py` in `mode` on `dir`; returns its JSON report line.
fn run_blender_character(mode: &str, dir: &Path, file: Option<&str>) -> Result<serde_json::Value> {
    let output = Command::new("blender")
        .args(["--background", "--factory-startup", "--python"])
        .arg(root().join("xtask/blender_character.py"))
        .args(["--", mode])
        .arg(dir)
        .args(file)
        .output()
        .context("running blender (Debian: apt-get install blender)")?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    let line = stdout.lines().find(|l| l.starts_with("{\"check\"")).filter(|_| output.status.success());
    let Some(line) = line else {
        bail!("blender_character.py {mode} failed:\n{stdout}\n{}", String::from_utf8_lossy(&output.stderr))
    };
    Ok(serde_json::from_str(line)?)
}

/// A character made as rigged avatars are — the head and a teeth mesh with shape keys of its
/// own, skinned under a scaled, moved armature — by Blender: each mesh reads back at the
/// positions Blender shows it at (within 1e-5 m, whatever vertex splits its exporter makes), so
/// does the whole face (both meshes, as one rig), and a take added to it animates the teeth by
/// name, as Blender imports it.
fn blender_character(dir: &Path) -> Result<()> {
    use blendshape::gltf;
    run_blender_character("build", dir, None)?;
    let world: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("avatar-blender.json"))?)?;
    let avatar = dir.join("avatar.glb");
    let gap = |p: &[f32; 3], q: &[f32; 3]| (0..3).map(|c| (p[c] - q[c]).abs()).fold(0.0f32, f32::max);
    // Each mesh by name, and the character as `fit` reads it: the head with the teeth, which
    // share its shape names.
    let both = |mesh: &str| -> Result<Vec<[f32; 3]>> { Ok(serde_json::from_value(world[mesh].clone())?) };
    let whole: Vec<[f32; 3]> = [both("Head")?, both("Teeth")?].concat();
    for (mesh, wanted, blender) in [
        ("Head", Some("Head"), both("Head")?),
        ("Teeth", Some("Teeth"), both("Teeth")?),
        ("Head", None, whole),
    ] {
        let rig = gltf::load_gltf(&avatar, wanted)?;
        if rig.name() != mesh {
            bail!("avatar.glb: read mesh {} where {mesh} was meant", rig.name());
        }
        let mesh = if wanted.is_some() { mesh } else { "Head and Teeth" };
        let nearest =
            |p: &[f32; 3], among: &[[f32; 3]]| among.iter().map(|q| gap(p, q)).fold(f32::INFINITY, f32::min);
        let ours_to_blender = rig.neutral().iter().map(|p| nearest(p, &blender)).fold(0.0f32, f32::max);
        let blender_to_ours = blender.iter().map(|p| nearest(p, rig.neutral())).fold(0.0f32, f32::max);
        println!(
            "avatar.glb: {mesh} ({} vertices read, {} in Blender) within {:.2e} m of Blender's skinned \
             positions both ways",
            rig.vertex_count(),
            blender.len(),
            ours_to_blender.max(blender_to_ours)
        );
        if ours_to_blender.max(blender_to_ours) > 1e-5 {
            bail!("avatar.glb: {mesh} is read {ours_to_blender} / {blender_to_ours} m from where Blender shows it");
        }
    }
    // Blender writes the target names in each mesh's extras; UniVRM and other exporters write
    // them in each primitive's. The same character with its names moved there reads the same.
    let (mut json, bin) = vrm_accuracy::glb_chunks(&std::fs::read(&avatar)?)?;
    for mesh in json["meshes"].as_array_mut().context("avatar.glb has meshes")? {
        let names = mesh["extras"]["targetNames"].take();
        if names.is_null() {
            continue;
        }
        mesh["extras"].as_object_mut().context("mesh extras")?.remove("targetNames");
        for primitive in mesh["primitives"].as_array_mut().context("a mesh's primitives")? {
            primitive["extras"] = serde_json::json!({ "targetNames": names.clone() });
        }
    }
    let moved = dir.join("avatar-primitive-names.glb");
    std::fs::write(&moved, gltf::glb_bytes(&json, &bin))?;
    for mesh in ["Head", "Teeth"] {
        let blender: Vec<String> =
            gltf::load_gltf(&avatar, Some(mesh))?.shape_names().map(str::to_string).collect();
        let primitive: Vec<String> =
            gltf::load_gltf(&moved, Some(mesh))?.shape_names().map(str::to_string).collect();
        if blender != primitive || blender.iter().any(|n| n.starts_with("target_")) {
            bail!("{mesh}: names {primitive:?} from the primitives' extras, {blender:?} from the mesh's");
        }
        println!(
            "avatar-primitive-names.glb: {mesh}'s {} target names read from its primitives' extras",
            primitive.len()
        );
    }
    let ben = blendshape::procedural::builtin("ben").expect("built-in rig");
    // Every channel moving, the teeth's two among them.
    let channels: Vec<String> = ben.rig.shape_names().map(str::to_string).collect();
    let values = (0..12 * channels.len()).map(|i| ((i % 7) as f32) / 7.0).collect();
    let take = blendshape::Animation::new(channels, 30.0, values)?;
    gltf::add_animation_to_glb(
        &avatar,
        None,
        &take,
        "take",
        &Default::default(),
        &dir.join("avatar-take.glb"),
    )?;
    let read = run_blender_character("read", dir, None)?;
    let mut worst = 0.0f32;
    for (mesh, shapes) in
        [("Head", take.channels().to_vec()), ("Teeth", vec!["jawOpen".into(), "mouthSmile".into()])]
    {
        for shape in &shapes {
            let column = take.channel_index(shape).context("a take channel")?;
            let keys: Vec<f32> = serde_json::from_value(read["animated"][mesh][shape].clone())
                .with_context(|| format!("Blender finds no animation of {mesh}'s {shape}: {read}"))?;
            if keys.len() != take.frame_count() {
                bail!("{mesh}'s {shape}: Blender imports {} keys of {}", keys.len(), take.frame_count());
            }
            for (f, key) in keys.iter().enumerate() {
                worst = worst.max((key - take.frame(f)[column]).abs());
            }
        }
    }
    println!("avatar-take.glb: Blender imports the head's and the teeth's shape keys animated, within {worst:.1e} of the take");
    if worst > 1e-4 {
        bail!("avatar-take.glb: Blender's keys differ from the take by {worst}");
    }
    blender_vrm(dir, &avatar)
}

/// The Blender-made character as a VRM 1.0 avatar (`aa` opens both meshes' jaws, `happy` smiles
/// with the head and half as much with the teeth, `blink` blinks), a take on its expressions
/// baked into it as `retarget --out take.vrm` writes it: Blender imports both meshes' shape keys
/// animated with the morph weights the expressions mix to.
fn blender_vrm(dir: &Path, avatar: &Path) -> Result<()> {
    use blendshape::gltf;
    let (mut json, bin) = vrm_accuracy::glb_chunks(&std::fs::read(avatar)?)?;
    let node_of = |json: &serde_json::Value, mesh: &str| -> Result<(usize, Vec<String>)> {
        let meshes = json["meshes"].as_array().context("meshes")?;
        let index =
            meshes.iter().position(|m| m["name"] == mesh).with_context(|| format!("no mesh {mesh}"))?;
        let node = json["nodes"]
            .as_array()
            .context("nodes")?
            .iter()
            .position(|n| n["mesh"] == index)
            .with_context(|| format!("no node shows {mesh}"))?;
        Ok((node, serde_json::from_value(meshes[index]["extras"]["targetNames"].clone())?))
    };
    let (head, head_names) = node_of(&json, "Head")?;
    let (teeth, teeth_names) = node_of(&json, "Teeth")?;
    let bind = |node: usize, names: &[String], shape: &str, weight: f32| -> Result<serde_json::Value> {
        let index = names.iter().position(|n| n == shape).with_context(|| format!("no {shape}"))?;
        Ok(serde_json::json!({ "node": node, "index": index, "weight": weight }))
    };
    json["extensionsUsed"] = serde_json::json!(["VRMC_vrm"]);
    json["extensions"] = serde_json::json!({ "VRMC_vrm": {
        "specVersion": "1.0",
        "meta": { "name": "Blender's character", "licenseUrl": "https://vrm.dev/licenses/1.0/", "authors": ["xtask"] },
        "humanoid": { "humanBones": {} },
        "expressions": { "preset": {
            "aa": { "morphTargetBinds": [bind(head, &head_names, "jawOpen", 1.0)?, bind(teeth, &teeth_names, "jawOpen", 1.0)?] },
            "happy": { "morphTargetBinds": [bind(head, &head_names, "mouthSmile", 1.0)?, bind(teeth, &teeth_names, "mouthSmile", 0.5)?] },
            "blink": { "morphTargetBinds": [bind(head, &head_names, "eyeBlink", 1.0)?] },
        } },
    } });
    let vrm = dir.join("avatar.vrm");
    std::fs::write(&vrm, gltf::glb_bytes(&json, &bin))?;
    let expressions = ["aa", "blink", "happy"].map(String::from).to_vec();
    let values = (0..12 * 3).map(|i| ((i % 5) as f32) / 5.0).collect();
    let take = blendshape::Animation::new(expressions, 30.0, values)?;
    gltf::add_animation_to_glb(&vrm, None, &take, "take", &Default::default(), &dir.join("avatar-take.vrm"))?;
    let read = run_blender_character("read", dir, Some("avatar-take.vrm"))?;
    let at = |f: usize, e: &str| take.frame(f)[take.channel_index(e).expect("an expression")];
    let expected: [(&str, &str, f32, &str); 5] = [
        ("Head", "jawOpen", 1.0, "aa"),
        ("Head", "mouthSmile", 1.0, "happy"),
        ("Head", "eyeBlink", 1.0, "blink"),
        ("Teeth", "jawOpen", 1.0, "aa"),
        ("Teeth", "mouthSmile", 0.5, "happy"),
    ];
    let mut worst = 0.0f32;
    for (mesh, shape, weight, expression) in expected {
        let keys: Vec<f32> = serde_json::from_value(read["animated"][mesh][shape].clone())
            .with_context(|| format!("Blender finds no animation of {mesh}'s {shape}: {read}"))?;
        if keys.len() != take.frame_count() {
            bail!("{mesh}'s {shape}: Blender imports {} keys of {}", keys.len(), take.frame_count());
        }
        for (f, key) in keys.iter().enumerate() {
            worst = worst.max((key - weight * at(f, expression)).abs());
        }
    }
    println!("avatar-take.vrm: Blender imports the VRM avatar's baked take, both meshes' shape keys within {worst:.1e} of the expressions' mix");
    if worst > 1e-4 {
        bail!("avatar-take.vrm: Blender's keys differ from the expressions' mix by {worst}");
    }
    Ok(())
}

/// A take's shape names and weights per frame, for `blender_check.py` to compare.
fn write_expected(take: &blendshape::Animation, path: &Path) -> Result<()> {
    let weights: Vec<&[f32]> = (0..take.frame_count()).map(|f| take.frame(f)).collect();
    let expected = serde_json::json!({ "names": take.channels(), "weights": weights });
    Ok(std::fs::write(path, serde_json::to_vec(&expected)?)?)
}

/// Runs `blender_check.py` on `names` in `dir`: each `NAME-take.glb` imported and compared with
/// `NAME-take.json`, each `NAME.glb` exported again by Blender as `NAME-blender.glb`.
fn run_blender_check(dir: &Path, names: &[&str]) -> Result<()> {
    let output = Command::new("blender")
        .args(["--background", "--factory-startup", "--python"])
        .arg(root().join("xtask/blender_check.py"))
        .arg("--")
        .arg(dir)
        .args(names)
        .output()
        .context("running blender (Debian: apt-get install blender)")?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    let reports: Vec<&str> = stdout.lines().filter(|l| l.starts_with("{\"check\"")).collect();
    for line in &reports {
        println!("{line}");
    }
    if !output.status.success() || reports.len() != 2 * names.len() {
        bail!("the Blender checks failed:\n{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    }
    Ok(())
}

/// The GLB character workflow end to end on a file no code of ours wrote: the MakeHuman head as
/// Blender exported it is `fit`'s target (at tiny scale: this checks the workflow, not the
/// quality), `dao.csv` is retargeted into a copy of it, and Blender and the Khronos validator
/// read the result.
fn retarget_onto_blender_character(dir: &Path) -> Result<()> {
    use retarget::fit::{fit, FitRig};
    use retarget::recipe::Recipe;
    use retarget::train::RunOptions;
    use retarget::{Pair, RigSpec};
    let source = RigSpec::Manifest(root().join("rigs/ict-face-mouth.toml"));
    let character = dir.join("character.glb");
    std::fs::copy(dir.join("makehuman-blender.glb"), &character)?;
    let target = RigSpec::Manifest(character.clone());
    let (source_rig, target_rig) = (source.load()?, target.load()?);
    let rigs = Pair {
        source: FitRig { spec: &source, rig: &source_rig },
        target: FitRig { spec: &target, rig: &target_rig },
    };
    let bundle = fit(rigs, &Recipe::tiny(), &dir.join("fit"), &RunOptions::default(), |_| {})?;
    let take = retarget::read_take(&root().join("../shared/data/livelink/dao.csv"), 60.0, &source_rig)?;
    let nets = bundle.retargeter(Pair { source: &source_rig, target: &target_rig }, Default::default())?;
    let result = nets.run(&take.on_rig)?.animation;
    let animated = dir.join("character-take.glb");
    retarget::write_take(&result, "dao", &target, &target_rig, &Default::default(), &animated)?;
    write_expected(&result, &dir.join("character-take.json"))?;
    run_blender_check(dir, &["character"])?;
    let modules = root().join("target/gltf-validator/node_modules");
    if !modules.join("gltf-validator").is_dir() {
        bail!("the Khronos validator is not installed under {} (`cargo test -p blendshape --test gltf` or .ci/run installs it)", modules.display());
    }
    let output = Command::new("node")
        .arg(root().join("blendshape/tests/validate-gltf.js"))
        .arg(&animated)
        .env("NODE_PATH", &modules)
        .output()
        .context("running node")?;
    let report = String::from_utf8_lossy(&output.stdout);
    let parsed: serde_json::Value = serde_json::from_str(report.trim()).context("the validator's report")?;
    if !output.status.success() || parsed["numErrors"] != 0 || parsed["numWarnings"] != 0 {
        bail!("the validator flags {}: {report}", animated.display());
    }
    println!(
        "blender: dao.csv retargeted by `fit` onto Blender's MakeHuman export ({} frames, {} shapes) imports \
         with its keys, and the validator finds no error or warning in {}",
        result.frame_count(),
        target_rig.shape_count(),
        animated.display()
    );
    Ok(())
}

/// gltfpack's (npm) meshopt-compressed copies of the built-in `ben` into
/// `blendshape/tests/fixtures`, which the glTF tests read back against the original.
fn gltf_fixtures() -> Result<()> {
    const GLTFPACK: &str = "gltfpack@1.3.0";
    let work = root().join("target/xtask/gltf-fixtures");
    std::fs::create_dir_all(&work)?;
    run(Command::new("npm")
        .args(["install", "--no-audit", "--no-fund", "--prefix"])
        .arg(&work)
        .arg(GLTFPACK))?;
    let original = work.join("ben.glb");
    blendshape::gltf::write_glb(
        &blendshape::procedural::builtin("ben").expect("built-in rig").rig,
        None,
        &original,
    )?;
    let out = root().join("blendshape/tests/fixtures");
    std::fs::create_dir_all(&out)?;
    for (file, flags) in [
        ("ben-meshopt.glb", &["-cc", "-noq"][..]),
        ("ben-meshopt-quantized.glb", &["-cc"][..]),
        ("ben-meshopt-float.glb", &["-cc", "-vpf"][..]),
    ] {
        run(Command::new(work.join("node_modules/.bin/gltfpack"))
            .arg("-i")
            .arg(&original)
            .arg("-o")
            .arg(out.join(file))
            .args(flags))?;
    }
    println!("gltf-fixtures: {GLTFPACK}'s copies of ben in {}", out.display());
    Ok(())
}

/// Vendors three.js from npm into `webview/assets/vendor/three` (its module build, the core
/// it imports, and its licence) at the version `webview::assets::THREE_VERSION` names; the
/// page's binary embeds these files, so nothing is fetched when it runs.
fn vendor_three() -> Result<()> {
    let version = webview::assets::THREE_VERSION;
    let prefix = root().join("target/xtask/vendor-three");
    let status = Command::new("npm")
        .args(["install", "--no-audit", "--no-fund", "--prefix"])
        .arg(&prefix)
        .arg(format!("three@{version}"))
        .status()
        .context("running npm (Node.js is needed)")?;
    if !status.success() {
        bail!("npm install three@{version} failed");
    }
    let package = prefix.join("node_modules/three");
    let manifest: serde_json::Value = serde_json::from_slice(&std::fs::read(package.join("package.json"))?)?;
    if manifest["version"] != version {
        bail!("npm installed three {} where {version} was asked for", manifest["version"]);
    }
    let out = root().join("webview/assets/vendor/three");
    std::fs::create_dir_all(&out)?;
    for (from, to) in [
        ("build/three.module.min.js", "three.module.min.js"),
        ("build/three.core.min.js", "three.core.min.js"),
        ("LICENSE", "LICENSE"),
    ] {
        std::fs::copy(package.join(from), out.join(to)).with_context(|| format!("copying {from}"))?;
    }
    println!("vendor-three: three {version} in {}", out.display());
    Ok(())
}

fn main() -> Result<()> {
    let task = std::env::args().nth(1);
    match task.as_deref() {
        Some("fixtures") => fixtures(),
        Some("golden") => golden(),
        Some("bench-reenact") => bench_reenact(),
        Some("bench-live") => bench_live::bench_live(&root()),
        Some("rescore-smoothing") => rescore_smoothing::rescore_smoothing(&root()),
        Some("fuzz") => fuzz(),
        Some("blender") => blender(),
        Some("vendor-three") => vendor_three(),
        Some("gltf-fixtures") => gltf_fixtures(),
        Some("vrm-accuracy") => vrm_accuracy::vrm_accuracy(&root()),
        _ => bail!(
            "usage: cargo xtask fixtures|golden|bench-reenact|bench-live --model DIR [--minutes N]|\
             rescore-smoothing TARGET SUITE_DIR SETTING…|fuzz [--minutes N]|blender|vendor-three|gltf-fixtures|\
             vrm-accuracy [--seeds 1,2,3]"
        ),
    }
}
