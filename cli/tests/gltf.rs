//! glTF characters through the binary: `export` writes a rig as GLB, `inspect` lists it,
//! `retarget --target character.glb --out take.glb` adds the take to the character's own file,
//! and a manifest can point at a glTF mesh.

use std::path::{Path, PathBuf};
use std::process::Output;

#[path = "../../blendshape/tests/support/npm.rs"]
mod npm;
use npm::{add_required_skeleton, play_vrma};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-gltf-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run(args: &[&str]) -> Output {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget")).args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn characters_in_and_out_as_glb() {
    let dir = temp_dir("cli");
    let character = dir.join("ben.glb");
    run(&["export", "--rig", "builtin:ben", "--out", s(&character)]);
    let listed = String::from_utf8(run(&["inspect", s(&character)]).stdout).unwrap();
    assert!(
        listed.contains("mesh `ben`") && listed.contains("20 morph targets") && listed.contains("meters"),
        "{listed}"
    );

    // A take retargeted by name onto the character, written into a copy of its own GLB.
    let take = dir.join("take.csv");
    run(&["sample", "--rig", "builtin:ben", "--frames", "10", "--fps", "30", "--out", s(&take)]);
    let animated = dir.join("ben-take.glb");
    run(&[
        "retarget",
        "--animation",
        s(&take),
        "--fps",
        "30",
        "--target",
        s(&character),
        "--out",
        s(&animated),
    ]);
    let original = blendshape::gltf::load_gltf(&character, None).unwrap();
    let back = blendshape::gltf::load_gltf(&animated, None).unwrap();
    assert_eq!(back.neutral(), original.neutral(), "the character is kept as it was");
    let bytes = std::fs::read(&animated).unwrap();
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let json: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    assert_eq!(json["animations"][0]["channels"][0]["target"]["path"], "weights");
    assert_eq!(
        json["accessors"][json["animations"][0]["samplers"][0]["input"].as_u64().unwrap() as usize]["count"],
        10
    );

    // Live Link's head angles turn the node a profile names; in CSV they pass through.
    let angled = dir.join("angled.csv");
    let mut text = String::from("Timecode,BlendShapeCount,JawOpen,HeadYaw,HeadPitch,HeadRoll\n");
    for f in 0..4 {
        text.push_str(&format!("00:00:00:{f:02}.000,1,0.5,{},0.1,-0.05\n", 0.1 * f as f32));
    }
    std::fs::write(&angled, text).unwrap();
    let profile = dir.join("profile.toml");
    std::fs::write(&profile, "[nodes]\nhead = \"ben\"\n").unwrap();
    let turned = dir.join("turned.glb");
    run(&[
        "retarget",
        "--animation",
        s(&angled),
        "--target",
        s(&character),
        "--profile",
        s(&profile),
        "--out",
        s(&turned),
    ]);
    let bytes = std::fs::read(&turned).unwrap();
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let turned_json: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let paths: Vec<&str> = turned_json["animations"][0]["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["target"]["path"].as_str().unwrap())
        .collect();
    assert_eq!(paths, ["weights", "rotation"]);
    // A rig written whole has no nodes to name.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .args(["retarget", "--animation", s(&angled), "--target", "builtin:ben", "--profile", s(&profile)])
        .args(["--out", s(&dir.join("no-nodes.glb"))])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("[nodes]"));

    // A manifest pointing at the glTF mesh, with a region and a name of its own.
    let manifest = dir.join("character.toml");
    std::fs::write(&manifest, "name = \"hero\"\n[mesh]\ngltf = \"ben.glb\"\nmesh = \"ben\"\n").unwrap();
    let described = String::from_utf8(run(&["inspect", s(&manifest)]).stdout).unwrap();
    assert!(described.starts_with("hero:") && described.contains("20 shapes"), "{described}");
    std::fs::write(&manifest, "[mesh]\ngltf = \"ben.glb\"\n[[shapes]]\nformat = \"obj\"\ndir = \"x\"\n")
        .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .args(["inspect", s(&manifest)])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("may only be"), "{stderr}");
    // The selection keys pick and rename morph targets.
    std::fs::write(
        &manifest,
        "[mesh]\ngltf = \"ben.glb\"\n[[shapes]]\nformat = \"gltf\"\ninclude = [\"eye*\"]\nrename = { eyeBlink = \"blink\" }\n",
    )
    .unwrap();
    let described = String::from_utf8(run(&["inspect", s(&manifest)]).stdout).unwrap();
    assert!(described.contains("7 shapes") && described.contains("shapes: blink, eyeWide"), "{described}");
    let _ = std::fs::remove_dir_all(dir);
}

/// A GLB's JSON and binary chunks.
fn glb_chunks(path: &Path) -> (serde_json::Value, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let json = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let bin = if bytes.len() > 20 + json_len { bytes[28 + json_len..].to_vec() } else { Vec::new() };
    (json, bin)
}

#[test]
fn a_performance_is_fitted_onto_a_vrm_avatars_expressions_and_written_for_vrm_apps() {
    let dir = temp_dir("vrm");
    // `ben` as a VRM 1.0 avatar whose expressions are `aa` (its jaw), `blink` and a custom
    // `smirk` half a blink and half a jaw.
    let head = dir.join("ben.glb");
    run(&["export", "--rig", "builtin:ben", "--out", s(&head)]);
    let (mut json, bin) = glb_chunks(&head);
    let names: Vec<String> =
        serde_json::from_value(json["meshes"][0]["extras"]["targetNames"].clone()).unwrap();
    let index = |name: &str| names.iter().position(|n| n == name).unwrap();
    let (jaw, blink) = (index("jawOpen"), index("eyeBlink"));
    json["extensionsUsed"] = serde_json::json!(["VRMC_vrm"]);
    json["extensions"] = serde_json::json!({ "VRMC_vrm": { "specVersion": "1.0",
        "meta": { "name": "ben", "licenseUrl": "https://vrm.dev/licenses/1.0/", "authors": ["test"] },
        "expressions": {
        "preset": {
            "aa": { "morphTargetBinds": [{ "node": 0, "index": jaw, "weight": 1.0 }] },
            "blink": { "morphTargetBinds": [{ "node": 0, "index": blink, "weight": 1.0 }] },
        },
        "custom": { "smirk": { "morphTargetBinds": [
            { "node": 0, "index": jaw, "weight": 0.5 }, { "node": 0, "index": blink, "weight": 0.5 },
        ] } },
    } } });
    add_required_skeleton(&mut json);
    let avatar = dir.join("ben.vrm");
    std::fs::write(&avatar, blendshape::gltf::glb_bytes(&json, &bin)).unwrap();
    let listed = String::from_utf8(run(&["inspect", s(&avatar)]).stdout).unwrap();
    assert!(listed.contains("aa") && listed.contains("smirk"), "{listed}");
    // ARKit performer → the avatar's expressions: no names, no correspondences.
    let model = dir.join("ada-on-ben-vrm");
    run(&["fit", "--source", "builtin:ada", "--target", s(&avatar), "--quality", "tiny", "--out", s(&model)]);
    let take = dir.join("take.csv");
    run(&["sample", "--rig", "builtin:ada", "--frames", "12", "--fps", "30", "--out", s(&take)]);
    let vrma = dir.join("take.vrma");
    run(&["retarget", "--model", s(&model), "--animation", s(&take), "--out", s(&vrma)]);
    let (animation, _) = glb_chunks(&vrma);
    let expressions = &animation["extensions"]["VRMC_vrm_animation"]["expressions"];
    assert_eq!(expressions["preset"].as_object().unwrap().keys().collect::<Vec<_>>(), ["aa", "blink"]);
    assert!(expressions["custom"]["smirk"]["node"].is_u64(), "{expressions}");
    assert_eq!(animation["accessors"][0]["count"], 12, "every frame");
    // three-vrm plays the VRM Animation on the avatar with the weights `retarget` gives the take.
    let weights = dir.join("take.json");
    run(&["retarget", "--model", s(&model), "--animation", s(&take), "--out", s(&weights)]);
    let weights = blendshape::Animation::read(&weights, 60.0).unwrap();
    assert_eq!(weights.frame_count(), 12);
    // A CSV take carries no frame rate: it is read at `--fps`, 60 by default, and so written.
    let times: Vec<f32> = (0..12).map(|f| f as f32 / weights.frame_rate()).collect();
    let played = play_vrma(&avatar, &vrma, &times);
    for (f, frame) in played.iter().enumerate() {
        for (c, name) in weights.channels().iter().enumerate() {
            let (ours, theirs) = (weights.frame(f)[c], frame[name].as_f64().unwrap() as f32);
            assert!((ours - theirs).abs() < 1e-5, "frame {f}, {name}: retarget {ours}, three-vrm {theirs}");
        }
    }
    // The avatar with the take on its morph targets; a .vrma needs a VRM target.
    let baked = dir.join("take.vrm");
    run(&["retarget", "--model", s(&model), "--animation", s(&take), "--out", s(&baked)]);
    let (baked, _) = glb_chunks(&baked);
    assert_eq!(baked["extensions"], json["extensions"]);
    assert_eq!(baked["animations"][0]["name"], "take");
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .args([
            "retarget",
            "--target",
            "builtin:ben",
            "--animation",
            s(&take),
            "--out",
            s(&dir.join("no.vrma")),
        ])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("not a VRM avatar"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    let _ = std::fs::remove_dir_all(dir);
}
