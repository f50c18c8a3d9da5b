//! three.js and three-vrm (npm), the VRM runtime our avatars and VRM Animations are read by;
//! shared by `blendshape/tests/gltf.rs` and `cli/tests/gltf.rs`.
#![allow(dead_code)]

use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// three.js and three-vrm installed under `target/three-vrm` on first use, and our script that
/// reads a VRM with them (`three-vrm.mjs`) written beside them (ES modules resolve packages from
/// the script's folder). Returns the folder and the script.
pub fn three_vrm() -> (PathBuf, PathBuf) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let prefix = root.join("target/three-vrm");
    if !prefix.join("node_modules/@pixiv/three-vrm-animation").is_dir() {
        let status = std::process::Command::new("npm")
            .args(["install", "--no-audit", "--no-fund", "--prefix"])
            .arg(&prefix)
            .args(["three@0.182.0", "@pixiv/three-vrm@3.5.5", "@pixiv/three-vrm-animation@3.5.5"])
            .status()
            .expect("the VRM check needs Node.js and npm; `npm` did not run");
        assert!(status.success(), "npm install three @pixiv/three-vrm @pixiv/three-vrm-animation failed");
    }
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
