//! The npm readers of what we write (the Khronos validator, glTF-Transform, three.js with
//! three-vrm, Playwright's driver), installed under `target/` on first use; shared by
//! `blendshape/tests/gltf.rs`, `cli/tests/gltf.rs` and `webview/tests/page.rs`.
#![allow(dead_code)]

use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// `packages` (pinned `name@version`, as `.ci/run` installs them) under `target/FOLDER`, installed
/// on first use (when `node_modules/` lacks the last package); returns the folder.
pub fn npm_installed(folder: &str, packages: &[&str]) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let prefix = root.join("target").join(folder);
    let last = packages.last().expect("a package");
    let name = &last[..last[1..].find('@').map_or(last.len(), |at| at + 1)];
    if !prefix.join("node_modules").join(name).is_dir() {
        let status = std::process::Command::new("npm")
            .args(["install", "--no-audit", "--no-fund", "--prefix"])
            .arg(&prefix)
            .args(packages)
            .status()
            .expect("these checks need Node.js and npm (https://nodejs.org); `npm` did not run");
        assert!(status.success(), "npm install {} failed", packages.join(" "));
    }
    prefix
}

/// three.js and three-vrm, and our script that reads a VRM with them (`three-vrm.mjs`) written
/// beside them (ES modules resolve packages from the script's folder). Returns the folder and
/// the script.
pub fn three_vrm() -> (PathBuf, PathBuf) {
    let prefix = npm_installed(
        "three-vrm",
        &["three@0.182.0", "@pixiv/three-vrm@3.5.5", "@pixiv/three-vrm-animation@3.5.5"],
    );
    let script = prefix.join("three-vrm.mjs");
    std::fs::write(&script, include_str!("../three-vrm.mjs")).unwrap();
    (prefix, script)
}

/// Adds the skeleton VRM 1.0 requires to a VRM's JSON, as bare nodes under the hips in the first
/// scene, so three-vrm takes the avatar.
pub fn add_required_skeleton(json: &mut Value) {
    let bones = [
        "hips",
        "spine",
        "head",
        "leftUpperLeg",
        "leftLowerLeg",
        "leftFoot",
        "rightUpperLeg",
        "rightLowerLeg",
        "rightFoot",
        "leftUpperArm",
        "leftLowerArm",
        "leftHand",
        "rightUpperArm",
        "rightLowerArm",
        "rightHand",
    ];
    let first = json["nodes"].as_array().unwrap().len();
    let mut human_bones = serde_json::Map::new();
    for (i, bone) in bones.iter().enumerate() {
        let mut node = json!({ "name": bone });
        if i == 0 {
            node["children"] = json!((first + 1..first + bones.len()).collect::<Vec<_>>());
        }
        json["nodes"].as_array_mut().unwrap().push(node);
        human_bones.insert(bone.to_string(), json!({ "node": first + i }));
    }
    json["scenes"][0]["nodes"].as_array_mut().unwrap().push(json!(first));
    json["extensions"]["VRMC_vrm"]["humanoid"]["humanBones"] = Value::Object(human_bones);
}

/// Every expression's weight three-vrm gives `avatar` playing the VRM Animation `vrma` at each
/// of `times` (seconds): one object per time, expression name → weight.
pub fn play_vrma(avatar: &Path, vrma: &Path, times: &[f32]) -> Vec<serde_json::Map<String, Value>> {
    let (prefix, script) = three_vrm();
    let run = std::process::Command::new("node")
        .arg(&script)
        .arg(avatar)
        .arg("--vrma")
        .arg(vrma)
        .args(times.iter().map(f32::to_string))
        .current_dir(&prefix)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let played: Value = serde_json::from_slice(&run.stdout).unwrap();
    played["frames"].as_array().unwrap().iter().map(|f| f.as_object().unwrap().clone()).collect()
}
