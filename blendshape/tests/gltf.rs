//! glTF 2.0 in and out: rigs round-trip through GLB (dense and sparse morph targets, UVs, node
//! transforms), takes become morph-weight animations, a take added to a GLB keeps the rest of it,
//! bad files are errors naming the file, mesh and accessor, and the Khronos glTF-Validator finds
//! no error in anything written.

use blendshape::gltf::{add_animation_to_glb, list_meshes, load_gltf, write_glb};
use blendshape::{procedural, Animation, Rig};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

#[path = "support/npm.rs"]
mod npm;
mod support;
use npm::{add_required_skeleton, npm_installed, play_vrma, three_vrm};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("blendshape-gltf-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The JSON and binary chunks of a GLB.
fn chunks(path: &Path) -> (Value, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..4], b"glTF");
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let json: Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let bin = if bytes.len() > 20 + json_len { bytes[28 + json_len..].to_vec() } else { Vec::new() };
    (json, bin)
}

/// A GLB from JSON and a binary chunk.
fn pack(json: &Value, bin: &[u8]) -> Vec<u8> {
    support::glb(&serde_json::to_vec(json).unwrap(), bin)
}

fn floats(bin: &[u8], json: &Value, accessor: usize) -> Vec<f32> {
    let a = &json["accessors"][accessor];
    let view = &json["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
    let start =
        view["byteOffset"].as_u64().unwrap_or(0) as usize + a["byteOffset"].as_u64().unwrap_or(0) as usize;
    let per = match a["type"].as_str().unwrap() {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        t => panic!("{t}"),
    };
    let n = a["count"].as_u64().unwrap() as usize * per;
    bin[start..start + 4 * n].chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

/// For random weights, every triangle corner of `a` and `b` (same triangle order) lands in the
/// same place: equality of `V(w)` up to the vertex splits a GLB's per-vertex UVs need.
fn assert_same_geometry(a: &Rig, b: &Rig, tolerance: f32) {
    assert_eq!(a.triangles().len(), b.triangles().len());
    assert_eq!(a.shape_names().collect::<Vec<_>>(), b.shape_names().collect::<Vec<_>>());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for _ in 0..4 {
        let w: Vec<f32> = (0..a.shape_count()).map(|_| rng.random::<f32>()).collect();
        let (va, vb) = (a.evaluate(&w).unwrap(), b.evaluate(&w).unwrap());
        for (ta, tb) in a.triangles().iter().zip(b.triangles()) {
            for c in 0..3 {
                let (p, q) = (va[ta[c] as usize], vb[tb[c] as usize]);
                let d = (0..3).map(|i| (p[i] - q[i]).abs()).fold(0.0, f32::max);
                assert!(d <= tolerance, "corner off by {d}");
            }
        }
    }
}

#[test]
fn rigs_round_trip_through_glb() {
    let dir = temp_dir("round-trip");
    for name in ["ben", "ada"] {
        let rig = procedural::builtin(name).unwrap().rig;
        let path = dir.join(format!("{name}.glb"));
        write_glb(&rig, None, &path).unwrap();
        let back = load_gltf(&path, None).unwrap();
        assert_eq!((back.name(), back.units()), (name, blendshape::Units::Meters));
        // Written in metres: the built-in faces are in centimetres.
        let in_meters = rig.clone().scaled(rig.units().meters().unwrap());
        assert_same_geometry(&in_meters, &back, 1e-6);
        // UVs per corner survive (v flipped into glTF's top-down convention and back).
        let (ua, ub) = (rig.uvs().unwrap(), back.uvs().unwrap());
        for (t, (ta, tb)) in ua.triangles.iter().zip(&ub.triangles).enumerate() {
            for c in 0..3 {
                let (p, q) = (ua.coords[ta[c] as usize], ub.coords[tb[c] as usize]);
                assert!(
                    (p[0] - q[0]).abs() < 1e-6 && (p[1] - q[1]).abs() < 1e-6,
                    "triangle {t}: {p:?} vs {q:?}"
                );
            }
        }
        let (json, _) = chunks(&path);
        let targets = json["meshes"][0]["primitives"][0]["targets"].as_array().unwrap();
        let sparse = targets
            .iter()
            .filter(|t| json["accessors"][t["POSITION"].as_u64().unwrap() as usize]["sparse"].is_object())
            .count();
        assert_eq!(targets.len(), rig.shape_count());
        assert!(
            sparse > 0
                && sparse
                    == rig
                        .shapes()
                        .iter()
                        .filter(|s| matches!(s.delta, blendshape::Delta::Sparse { .. }))
                        .count(),
            "{sparse} sparse"
        );
        let listed = list_meshes(&path).unwrap();
        assert_eq!((listed.len(), listed[0].targets.len()), (1, rig.shape_count()));
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_morph_animation_that_cannot_be_read_as_a_take_is_refused_with_the_reason() {
    use blendshape::gltf::read_morph_animation;
    let dir = temp_dir("bad-animation");
    let ben = procedural::builtin("ben").unwrap();
    let take = ben.expression_space().sample_animation(12, 30.0, Default::default(), 3).unwrap();
    let path = dir.join("take.glb");
    write_glb(&ben.rig, Some(&take), &path).unwrap();
    let (json, bin) = chunks(&path);
    let variant = |name: &str, edit: &dyn Fn(&mut Value, &mut Vec<u8>)| -> String {
        let (mut json, mut bin) = (json.clone(), bin.clone());
        edit(&mut json, &mut bin);
        let file = dir.join(format!("{name}.glb"));
        std::fs::write(&file, pack(&json, &bin)).unwrap();
        read_morph_animation(&file, None).map(|_| String::new()).unwrap_or_else(|e| e.to_string())
    };
    let output_at = |json: &Value| -> usize {
        let a = &json["accessors"][json["animations"][0]["samplers"][0]["output"].as_u64().unwrap() as usize];
        let view = &json["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
        view["byteOffset"].as_u64().unwrap_or(0) as usize + a["byteOffset"].as_u64().unwrap_or(0) as usize
    };
    // The key times as the weights: one value per key, not one per key and target.
    let short = variant("short", &|json, _| {
        json["animations"][0]["samplers"][0]["output"] =
            json["animations"][0]["samplers"][0]["input"].clone();
    });
    assert!(
        short.contains("short.glb") && short.contains("12 weights for 12 keys of 20 morph targets"),
        "{short}"
    );
    let nan = variant("nan", &|json, bin| {
        let at = output_at(json);
        bin[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    });
    assert!(nan.contains("weight 0 is not finite"), "{nan}");
    let backwards = variant("backwards", &|json, bin| {
        let a = &json["accessors"][json["animations"][0]["samplers"][0]["input"].as_u64().unwrap() as usize];
        let view = &json["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
        let at = view["byteOffset"].as_u64().unwrap_or(0) as usize + 4;
        bin[at..at + 4].copy_from_slice(&(-1.0f32).to_le_bytes());
    });
    assert!(backwards.contains("not finite and increasing"), "{backwards}");
    // Step keys hold each value until the next key.
    let step = dir.join("step.glb");
    let mut stepped = json.clone();
    stepped["animations"][0]["samplers"][0]["interpolation"] = json!("STEP");
    std::fs::write(&step, pack(&stepped, &bin)).unwrap();
    let back = read_morph_animation(&step, None).unwrap();
    assert!(back.values().iter().zip(take.values()).all(|(a, b)| (a - b).abs() < 1e-6));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn takes_become_morph_weight_animations_and_join_an_existing_glb() {
    let dir = temp_dir("animation");
    let ben = procedural::builtin("ben").unwrap();
    let take = ben.expression_space().sample_animation(12, 30.0, Default::default(), 3).unwrap();
    let path = dir.join("take.glb");
    write_glb(&ben.rig, Some(&take), &path).unwrap();
    let (json, bin) = chunks(&path);
    let sampler = &json["animations"][0]["samplers"][0];
    assert_eq!(sampler["interpolation"], "LINEAR");
    let times = floats(&bin, &json, sampler["input"].as_u64().unwrap() as usize);
    assert_eq!(times.len(), 12);
    assert!((times[11] - 11.0 / 30.0).abs() < 1e-6);
    let weights = floats(&bin, &json, sampler["output"].as_u64().unwrap() as usize);
    let k = ben.rig.shape_count();
    for f in 0..12 {
        assert_eq!(&weights[f * k..(f + 1) * k], take.frame(f), "frame {f}");
    }
    // Read back as a take (`view take.glb`): the same frames, rate and channels.
    let back = blendshape::gltf::read_morph_animation(&path, None).unwrap();
    assert_eq!(back.channels(), take.channels());
    assert_eq!(back.frame_rate(), 30.0);
    assert_eq!(back.frame_count(), 12);
    for (a, b) in back.values().iter().zip(take.values()) {
        assert!((a - b).abs() < 1e-5, "{a} read back as {b}");
    }

    // Added to a GLB that has more in it (another node, a material): all of that stays, the
    // new animation drives the mesh's node, and the rig reads back the same.
    let (mut original, original_bin) = chunks(&dir.join("take.glb"));
    original.as_object_mut().unwrap().remove("animations");
    original["materials"] =
        json!([{ "name": "skin", "pbrMetallicRoughness": { "baseColorFactor": [0.8, 0.6, 0.5, 1.0] } }]);
    original["meshes"][0]["primitives"][0]["material"] = json!(0);
    original["nodes"] = json!([{ "name": "root", "children": [1], "translation": [0.0, 1.5, 0.0] }, { "name": "head", "mesh": 0 }]);
    original["scenes"] = json!([{ "nodes": [0] }]);
    let character = dir.join("character.glb");
    std::fs::write(&character, pack(&original, &original_bin)).unwrap();
    let out = dir.join("character-take.glb");
    let mut scaled = take.clone();
    scaled = scaled.with_values(scaled.values().iter().map(|v| v * 0.5).collect()).unwrap();
    add_animation_to_glb(&character, None, &scaled, "take", &Default::default(), &out).unwrap();
    let (json, bin) = chunks(&out);
    for key in ["materials", "nodes", "scenes", "meshes", "asset"] {
        assert_eq!(json[key], original[key], "{key} kept");
    }
    let old_accessors = original["accessors"].as_array().unwrap();
    assert_eq!(&json["accessors"].as_array().unwrap()[..old_accessors.len()], &old_accessors[..]);
    assert_eq!(&bin[..original_bin.len()], &original_bin[..], "the binary chunk is only appended to");
    let channel = &json["animations"][0]["channels"][0];
    assert_eq!(channel["target"], json!({ "node": 1, "path": "weights" }));
    let output = json["animations"][0]["samplers"][0]["output"].as_u64().unwrap() as usize;
    assert_eq!(&floats(&bin, &json, output)[..k], scaled.frame(0));
    let back = blendshape::gltf::read_morph_animation(&out, None).unwrap();
    assert_eq!(back.frame_count(), scaled.frame_count());
    assert!(back.values().iter().zip(scaled.values()).all(|(a, b)| (a - b).abs() < 1e-5));
    let still = blendshape::gltf::read_morph_animation(&character, None).unwrap_err().to_string();
    assert!(still.contains("character.glb") && still.contains("no animation moves"), "{still}");
    // The node's world transform (the parent's translation) is applied to the rig read back.
    let moved = load_gltf(&out, Some("ben")).unwrap();
    let d = moved.neutral()[0][1] - load_gltf(&path, None).unwrap().neutral()[0][1];
    assert!((d - 1.5).abs() < 1e-5, "translated by {d}");
    // Into its own output again: another take adds a second animation, named after it; the same
    // take's name again replaces that one instead of adding a namesake.
    let twice = dir.join("character-two.glb");
    add_animation_to_glb(&out, None, &take, "other", &Default::default(), &twice).unwrap();
    let again = dir.join("character-again.glb");
    add_animation_to_glb(&twice, None, &take, "take", &Default::default(), &again).unwrap();
    let names = |path: &Path| -> Vec<String> {
        let (json, _) = chunks(path);
        json["animations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["name"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(names(&twice), ["take", "other"]);
    assert_eq!(names(&again), ["other", "take"]);
    let (json, bin) = chunks(&again);
    let output = json["animations"][1]["samplers"][0]["output"].as_u64().unwrap() as usize;
    assert_eq!(&floats(&bin, &json, output)[..k], take.frame(0), "the new take, not the replaced one");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn head_and_eye_angles_turn_the_nodes_a_profile_names() {
    let dir = temp_dir("rotations");
    let ben = procedural::builtin("ben").unwrap();
    let path = dir.join("ben.glb");
    write_glb(&ben.rig, None, &path).unwrap();
    // A character whose head node has a rest rotation of its own.
    let (mut json, bin) = chunks(&path);
    let rest = glam::Quat::from_rotation_x(0.3);
    json["nodes"] = json!([{ "name": "Head", "mesh": 0, "rotation": rest.to_array() }]);
    let character = dir.join("character.glb");
    std::fs::write(&character, pack(&json, &bin)).unwrap();
    let names: Vec<String> = ben
        .rig
        .shape_names()
        .map(str::to_string)
        .chain(["HeadYaw", "HeadPitch", "HeadRoll"].map(String::from))
        .collect();
    let k = names.len();
    let values: Vec<f32> = (0..6)
        .flat_map(|f| {
            (0..k).map(move |c| if c >= k - 3 { 0.1 * (f as f32 + 1.0) * (c as f32 - 18.0) } else { 0.0 })
        })
        .collect();
    let take = Animation::new(names, 30.0, values).unwrap();
    let nodes = blendshape::RotationNodes { head: Some("Head".into()), ..Default::default() };
    let out = dir.join("turned.glb");
    add_animation_to_glb(&character, None, &take, "take", &nodes, &out).unwrap();
    let (json, bin) = chunks(&out);
    let animation = &json["animations"][0];
    let channel =
        animation["channels"].as_array().unwrap().iter().find(|c| c["target"]["path"] == "rotation").unwrap();
    assert_eq!(channel["target"]["node"], 0);
    let sampler = &animation["samplers"][channel["sampler"].as_u64().unwrap() as usize];
    let a = &json["accessors"][sampler["output"].as_u64().unwrap() as usize];
    let view = &json["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
    let start = view["byteOffset"].as_u64().unwrap() as usize;
    let q: Vec<f32> = bin[start..start + 6 * 16]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    for f in 0..6 {
        let angle = |c: usize| take.frame(f)[k - 3 + c];
        let expected = rest
            * glam::Quat::from_rotation_y(angle(0))
            * glam::Quat::from_rotation_x(angle(1))
            * glam::Quat::from_rotation_z(angle(2));
        let got = glam::Quat::from_slice(&q[4 * f..4 * f + 4]);
        assert!(got.abs_diff_eq(expected, 1e-6), "frame {f}: {got:?} vs {expected:?}");
    }
    // A node the file lacks, or a take without the angles, is named.
    let missing = blendshape::RotationNodes { left_eye: Some("EyeL".into()), ..Default::default() };
    let e = add_animation_to_glb(&character, None, &take, "take", &missing, &out).unwrap_err().to_string();
    assert!(e.contains("EyeL") && e.contains("nodes: Head"), "{e}");
    let still = Animation::new(
        ben.rig.shape_names().map(str::to_string).collect(),
        30.0,
        vec![0.0; ben.rig.shape_count()],
    )
    .unwrap();
    let e = add_animation_to_glb(&character, None, &still, "take", &nodes, &out).unwrap_err().to_string();
    assert!(e.contains("HeadYaw"), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn bad_files_name_the_file_mesh_and_accessor() {
    let dir = temp_dir("bad");
    let ben = procedural::builtin("ben").unwrap().rig;
    let good = dir.join("good.glb");
    write_glb(&ben, None, &good).unwrap();
    let (json, bin) = chunks(&good);
    let broken = |name: &str, edit: &dyn Fn(&mut Value, &mut Vec<u8>)| -> String {
        let (mut j, mut b) = (json.clone(), bin.clone());
        edit(&mut j, &mut b);
        let path = dir.join(format!("{name}.glb"));
        std::fs::write(&path, pack(&j, &b)).unwrap();
        let message = load_gltf(&path, None).unwrap_err().to_string();
        assert!(message.contains(&format!("{name}.glb")), "{message}");
        message
    };
    let m = broken("accessor-range", &|j, _| j["accessors"][0]["count"] = json!(1_000_000));
    assert!(m.contains("accessor 0") && m.contains("POSITION") && m.contains("mesh `ben`"), "{m}");
    let m = broken("mode", &|j, _| j["meshes"][0]["primitives"][0]["mode"] = json!(1));
    assert!(m.contains("only triangles") && m.contains("primitive 0"), "{m}");
    let m = broken("targets", &|j, _| {
        let mut second = j["meshes"][0]["primitives"][0].clone();
        second["targets"].as_array_mut().unwrap().pop();
        j["meshes"][0]["primitives"].as_array_mut().unwrap().push(second);
    });
    assert!(m.contains("primitive 1") && m.contains("morph targets"), "{m}");
    let m = broken("nan", &|_, b| b[0..4].copy_from_slice(&f32::NAN.to_le_bytes()));
    assert!(m.contains("not finite") && m.contains("accessor 0"), "{m}");
    // Sparse indices out of range, repeated or out of order would move the wrong vertices.
    let sparse = json["accessors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["sparse"]["count"].as_u64().is_some_and(|n| n >= 2))
        .expect("ben's GLB holds a sparse target")
        .clone();
    let indices = &sparse["sparse"]["indices"];
    let size = match indices["componentType"].as_u64().unwrap() {
        5121 => 1,
        5123 => 2,
        _ => 4,
    };
    let view = &json["bufferViews"][indices["bufferView"].as_u64().unwrap() as usize];
    let start = view["byteOffset"].as_u64().unwrap_or(0) as usize
        + indices["byteOffset"].as_u64().unwrap_or(0) as usize;
    let read = |b: &[u8], i: usize| {
        b[start + i * size..start + (i + 1) * size].iter().rev().fold(0u64, |v, &x| (v << 8) | x as u64)
    };
    let write = |b: &mut Vec<u8>, i: usize, value: u64| {
        b[start + i * size..start + (i + 1) * size].copy_from_slice(&value.to_le_bytes()[..size]);
    };
    let count = sparse["count"].as_u64().unwrap();
    let m = broken("sparse-range", &|_, b| write(b, 1, count.min((1u64 << (8 * size)) - 1)));
    assert!(m.contains("sparse index 1") && m.contains("past its"), "{m}");
    let m = broken("sparse-repeated", &|_, b| {
        let first = read(b, 0);
        write(b, 1, first)
    });
    assert!(m.contains("sparse index 1") && m.contains("increase strictly"), "{m}");
    let m = broken("sparse-order", &|_, b| {
        let (first, second) = (read(b, 0), read(b, 1));
        write(b, 0, second);
        write(b, 1, first);
    });
    assert!(m.contains("sparse index 1") && m.contains("increase strictly"), "{m}");
    // Target names where some exporters put them, and a list that does not name every target.
    let names: Vec<&str> = ben.shape_names().collect();
    let moved = dir.join("primitive-names.glb");
    let mut j = json.clone();
    let listed = j["meshes"][0]["extras"]["targetNames"].take();
    j["meshes"][0]["extras"] = json!({});
    j["meshes"][0]["primitives"][0]["extras"] = json!({ "targetNames": listed });
    std::fs::write(&moved, pack(&j, &bin)).unwrap();
    let read = load_gltf(&moved, None).unwrap();
    assert_eq!(read.shape_names().collect::<Vec<_>>(), names);
    let m = broken("short-names", &|j, _| {
        j["meshes"][0]["extras"]["targetNames"].as_array_mut().unwrap().pop();
    });
    assert!(
        m.contains("mesh `ben`") && m.contains(&format!("names {} morph targets", names.len() - 1)),
        "{m}"
    );
    let m = broken("number-names", &|j, _| j["meshes"][0]["extras"]["targetNames"][0] = json!(7));
    assert!(m.contains("not a list of names"), "{m}");
    // Positions with no bufferView (sparse values over zeros) are refused: the mesh's size
    // would be a count the file does not hold.
    let position = json["meshes"][0]["primitives"][0]["attributes"]["POSITION"].as_u64().unwrap() as usize;
    let m = broken("unstored-positions", &|j, _| {
        let accessor = j["accessors"][position].as_object_mut().unwrap();
        accessor.remove("bufferView");
        let mut values = sparse["sparse"].clone();
        values["count"] = json!(1);
        accessor.insert("sparse".into(), values);
    });
    assert!(m.contains("must be stored"), "{m}");
    // A morph target whose accessor has neither a view nor sparse values is all zeros, as the
    // spec says (the validator accepts it): that shape moves nothing, the others are as written.
    let (mut j, b) = (json.clone(), bin.clone());
    let target = j["meshes"][0]["primitives"][0]["targets"][0]["POSITION"].as_u64().unwrap() as usize;
    let accessor = j["accessors"][target].as_object_mut().unwrap();
    for key in ["bufferView", "byteOffset", "sparse"] {
        accessor.remove(key);
    }
    let zeros = dir.join("zero-target.glb");
    std::fs::write(&zeros, pack(&j, &b)).unwrap();
    assert_eq!(validator_report(&zeros)["numErrors"], 0);
    let read = load_gltf(&zeros, None).unwrap();
    let original = load_gltf(&good, None).unwrap();
    let mut w = vec![0.0; read.shape_count()];
    w[0] = 1.0;
    assert_eq!(read.evaluate(&w).unwrap(), read.neutral(), "the zero target moves nothing");
    w.fill(0.5);
    w[0] = 0.0;
    assert_eq!(read.evaluate(&w).unwrap(), original.evaluate(&w).unwrap(), "the others as written");
    let m = broken("truncated", &|_, b| b.truncate(64));
    assert!(m.contains("buffer 0") || m.contains("truncated"), "{m}");
    assert!(load_gltf(&good, Some("nobody")).unwrap_err().to_string().contains("meshes: ben"));
    // A .gltf whose buffer file is missing.
    let mut j = json.clone();
    j["buffers"][0]["uri"] = json!("missing.bin");
    std::fs::write(dir.join("external.gltf"), serde_json::to_vec(&j).unwrap()).unwrap();
    let m = load_gltf(&dir.join("external.gltf"), None).unwrap_err().to_string();
    assert!(m.contains("missing.bin"), "{m}");
    // The same with the buffer beside it reads like the GLB.
    std::fs::write(dir.join("missing.bin"), &bin).unwrap();
    assert_same_geometry(
        &load_gltf(&good, None).unwrap(),
        &load_gltf(&dir.join("external.gltf"), None).unwrap(),
        0.0,
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// The Khronos validator's report on one file (its JSON line).
fn validator_report(path: &Path) -> Value {
    let (modules, script) = validator();
    let run = std::process::Command::new("node")
        .arg(&script)
        .arg(path)
        .env("NODE_PATH", &modules)
        .output()
        .unwrap();
    serde_json::from_slice(&run.stdout).unwrap_or_else(|e| {
        panic!("{e}: {}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr))
    })
}

/// glTF-Transform (npm, with meshoptimizer's decoder), installed under `target/gltf-transform`
/// on first use, reading `paths`: our script's JSON summary of each, keyed by path.
fn gltf_transform(paths: &[&Path]) -> Value {
    let prefix = npm_installed(
        "gltf-transform",
        &["@gltf-transform/core@4.5.1", "@gltf-transform/extensions@4.5.1", "meshoptimizer@0.25.0"],
    );
    let script = prefix.join("gltf-transform.mjs");
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/gltf-transform.mjs"), &script).unwrap();
    let run =
        std::process::Command::new("node").arg(&script).args(paths).current_dir(&prefix).output().unwrap();
    assert!(run.status.success(), "glTF-Transform: {}", String::from_utf8_lossy(&run.stderr));
    serde_json::from_slice(&run.stdout).unwrap()
}

/// glTF-Transform reads what we write as we meant it: the morph targets with their names, the
/// take's keys and weights, into a character copy as into a fresh file; and it decodes
/// gltfpack's meshopt file to the positions our decoder gives.
#[test]
fn gltf_transform_reads_what_we_write_and_decodes_meshopt_as_we_do() {
    let dir = temp_dir("gltf-transform");
    let ben = procedural::builtin("ben").unwrap();
    let take = ben.expression_space().sample_animation(10, 30.0, Default::default(), 5).unwrap();
    let (fresh, head, character) = (dir.join("take.glb"), dir.join("head.glb"), dir.join("character.glb"));
    write_glb(&ben.rig, Some(&take), &fresh).unwrap();
    write_glb(&ben.rig, None, &head).unwrap();
    add_animation_to_glb(&head, None, &take, "take", &Default::default(), &character).unwrap();
    let meshopt = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ben-meshopt.glb");
    let read = gltf_transform(&[&fresh, &character, &meshopt]);
    let names: Vec<&str> = ben.rig.shape_names().collect();
    for path in [&fresh, &character] {
        let file = &read[path.to_str().unwrap()];
        let mesh = &file["meshes"][0];
        assert_eq!(mesh["targetNames"], json!(names), "{}", path.display());
        assert_eq!(mesh["primitives"][0]["targets"], ben.rig.shape_count());
        let channel = &file["animations"][0]["channels"][0];
        assert_eq!((channel["path"].as_str(), channel["keys"].as_u64()), (Some("weights"), Some(10)));
        let output: Vec<f32> =
            channel["output"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        assert_eq!(output, take.values(), "{}", path.display());
    }
    // Meshopt decoded by meshoptimizer's JavaScript decoder: the positions ours gives, vertex
    // for vertex.
    let theirs = &read[meshopt.to_str().unwrap()]["meshes"][0]["primitives"][0];
    assert_eq!(theirs["normalized"], false);
    let theirs: Vec<f32> =
        theirs["position"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
    let ours = load_gltf(&meshopt, None).unwrap();
    assert_eq!(theirs.len(), 3 * ours.vertex_count());
    assert_eq!(theirs, ours.neutral().iter().flatten().copied().collect::<Vec<_>>());
    let _ = std::fs::remove_dir_all(dir);
}

/// The Khronos glTF-Validator, installed under `target/gltf-validator` on first use (npm).
fn validator() -> (PathBuf, PathBuf) {
    let prefix = npm_installed("gltf-validator", &["gltf-validator@2.0.0-dev.3.10"]);
    (prefix.join("node_modules"), Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/validate-gltf.js"))
}

#[test]
fn the_khronos_validator_finds_no_error_in_what_we_write() {
    let dir = temp_dir("validator");
    let ben = procedural::builtin("ben").unwrap();
    let take = ben.expression_space().sample_animation(8, 30.0, Default::default(), 1).unwrap();
    let mut files = Vec::new();
    for name in ["ada", "ben", "cleo"] {
        let path = dir.join(format!("{name}.glb"));
        write_glb(&procedural::builtin(name).unwrap().rig, None, &path).unwrap();
        files.push(path);
    }
    let animated = dir.join("ben-take.glb");
    write_glb(&ben.rig, Some(&take), &animated).unwrap();
    let joined = dir.join("ben-joined.glb");
    add_animation_to_glb(&files[1], None, &take, "take", &Default::default(), &joined).unwrap();
    // With the head's angles turning the node (rotation keys beside the weights).
    let angles: Vec<f32> = (0..8).flat_map(|f| [0.05 * f as f32, -0.02 * f as f32, 0.01]).collect();
    let angles =
        take.with_channels(["HeadYaw", "HeadPitch", "HeadRoll"].map(String::from).to_vec(), angles).unwrap();
    let turned = dir.join("ben-turned.glb");
    let nodes = blendshape::RotationNodes { head: Some("ben".into()), ..Default::default() };
    add_animation_to_glb(&files[1], None, &take.appended(&angles).unwrap(), "take", &nodes, &turned).unwrap();
    files.extend([animated, joined, turned]);
    let (modules, script) = validator();
    let run = std::process::Command::new("node")
        .arg(&script)
        .args(&files)
        .env("NODE_PATH", &modules)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    for line in stdout.lines() {
        let report: Value = serde_json::from_str(line).unwrap();
        assert_eq!(report["numErrors"], 0, "{line}");
        assert_eq!(report["numWarnings"], 0, "{line}");
    }
    assert_eq!(stdout.lines().count(), files.len());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_take_with_no_matching_channel_is_an_error() {
    let dir = temp_dir("no-match");
    let ben = procedural::builtin("ben").unwrap().rig;
    let take = Animation::new(vec!["HeadYaw".into()], 30.0, vec![0.1, 0.2]).unwrap();
    let err = write_glb(&ben, Some(&take), &dir.join("x.glb")).unwrap_err().to_string();
    assert!(err.contains("none of the mesh's morph targets"), "{err}");
    assert!(!dir.join("x.glb").exists());
    let _ = std::fs::remove_dir_all(dir);
}

/// `rig` as gltfpack writes characters (`KHR_mesh_quantization`): positions as unnormalized
/// 16-bit integers on a grid, offsets as signed 16-bit integers on the same grid, the node's
/// translation and scale turning the grid back into the rig's units. Returns the GLB and the
/// grid's step.
fn quantized_glb(rig: &Rig) -> (Vec<u8>, f32) {
    let neutral = rig.neutral();
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in neutral {
        for i in 0..3 {
            (lo[i], hi[i]) = (lo[i].min(p[i]), hi[i].max(p[i]));
        }
    }
    let step = (0..3).map(|i| hi[i] - lo[i]).fold(0.0, f32::max) / 65535.0;
    let mut bin = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    // Three 16-bit components padded to 8 bytes: vertex attributes align to 4.
    let mut vec3_i16 = |bin: &mut Vec<u8>, values: Vec<[i32; 3]>, unsigned: bool| {
        let offset = bin.len();
        for v in &values {
            for c in v {
                bin.extend_from_slice(&if unsigned {
                    (*c as u16).to_le_bytes()
                } else {
                    (*c as i16).to_le_bytes()
                });
            }
            bin.extend_from_slice(&[0, 0]);
        }
        views.push(json!({ "buffer": 0, "byteOffset": offset, "byteLength": 8 * values.len(), "byteStride": 8, "target": 34962 }));
        let (min, max) = (0..3).fold((vec![i32::MAX; 3], vec![i32::MIN; 3]), |(mut mn, mut mx), i| {
            for v in &values {
                (mn[i], mx[i]) = (mn[i].min(v[i]), mx[i].max(v[i]));
            }
            (mn, mx)
        });
        accessors.push(json!({
            "bufferView": views.len() - 1, "componentType": if unsigned { 5123 } else { 5122 },
            "count": values.len(), "type": "VEC3", "min": min, "max": max,
        }));
        accessors.len() - 1
    };
    let grid: Vec<[i32; 3]> =
        neutral.iter().map(|p| std::array::from_fn(|i| ((p[i] - lo[i]) / step).round() as i32)).collect();
    let position = vec3_i16(&mut bin, grid, true);
    let mut targets = Vec::new();
    for shape in rig.shapes() {
        let deltas: Vec<[i32; 3]> = shape
            .delta
            .to_dense(rig.vertex_count())
            .iter()
            .map(|d| std::array::from_fn(|i| (d[i] / step).round() as i32))
            .collect();
        assert!(deltas.iter().flatten().all(|&c| c.abs() < 32768), "the offsets fit 16 bits");
        targets.push(json!({ "POSITION": vec3_i16(&mut bin, deltas, false) }));
    }
    let offset = bin.len();
    for t in rig.triangles() {
        for i in t {
            bin.extend_from_slice(&i.to_le_bytes());
        }
    }
    views.push(
        json!({ "buffer": 0, "byteOffset": offset, "byteLength": bin.len() - offset, "target": 34963 }),
    );
    accessors.push(json!({
        "bufferView": views.len() - 1, "componentType": 5125, "count": 3 * rig.triangles().len(), "type": "SCALAR",
    }));
    let names: Vec<&str> = rig.shape_names().collect();
    let json = json!({
        "asset": { "version": "2.0" },
        "extensionsUsed": ["KHR_mesh_quantization"],
        "extensionsRequired": ["KHR_mesh_quantization"],
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "mesh": 0, "name": "head", "translation": lo, "scale": [step, step, step] }],
        "meshes": [{
            "name": "head",
            "primitives": [{ "attributes": { "POSITION": position }, "indices": accessors.len() - 1, "targets": targets }],
            "weights": vec![0.0; names.len()],
            "extras": { "targetNames": names },
        }],
        "buffers": [{ "byteLength": bin.len() }],
        "bufferViews": views,
        "accessors": accessors,
    });
    (pack(&json, &bin), step)
}

#[test]
fn a_quantized_character_reads_as_its_float_original_and_compressed_ones_are_refused_by_name() {
    let dir = temp_dir("quantized");
    let ada = procedural::builtin("ada").unwrap().rig;
    let (bytes, step) = quantized_glb(&ada);
    let path = dir.join("ada-quantized.glb");
    std::fs::write(&path, &bytes).unwrap();
    // The file is what the extension allows, as the Khronos validator reads it.
    let report = validator_report(&path);
    assert_eq!(
        (report["numErrors"].as_u64(), report["numWarnings"].as_u64()),
        (Some(0), Some(0)),
        "{report}"
    );
    let read = load_gltf(&path, None).unwrap();
    assert_eq!(read.vertex_count(), ada.vertex_count());
    assert_eq!(read.shape_names().collect::<Vec<_>>(), ada.shape_names().collect::<Vec<_>>());
    // Each coordinate is off by at most half a grid step, each offset too.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for _ in 0..3 {
        let w: Vec<f32> = (0..ada.shape_count()).map(|_| rng.random::<f32>()).collect();
        let bound = 0.5 * step * (1.0 + w.iter().sum::<f32>()) * 1.001;
        let (a, b) = (ada.evaluate(&w).unwrap(), read.evaluate(&w).unwrap());
        let worst =
            a.iter().zip(&b).flat_map(|(p, q)| (0..3).map(move |i| (p[i] - q[i]).abs())).fold(0.0, f32::max);
        assert!(worst <= bound, "off by {worst}, the grid allows {bound}");
        assert!(worst > 0.0, "the grid rounds: an exact match would mean the float file was read");
    }
    // Draco, which the reader does not decode, is named before any accessor's missing data,
    // with the way to a file it reads.
    let (mut json, bin) = chunks(&path);
    let compression = "KHR_draco_mesh_compression";
    json["extensionsUsed"] = json!(["KHR_mesh_quantization", compression]);
    json["extensionsRequired"] = json!(["KHR_mesh_quantization", compression]);
    let compressed = dir.join(format!("{compression}.glb"));
    std::fs::write(&compressed, pack(&json, &bin)).unwrap();
    let message = load_gltf(&compressed, None).unwrap_err().to_string();
    assert!(message.contains(compression) && message.contains("does not decode"), "{message}");
    assert!(message.contains("gltf-transform") && message.contains("meshopt"), "{message}");
    assert!(message.contains(&format!("{compression}.glb")), "names the file: {message}");
    // A file that stores integer positions without requiring the extension is not valid glTF.
    json["extensionsUsed"] = json!([]);
    json["extensionsRequired"] = json!([]);
    let undeclared = dir.join("undeclared.glb");
    std::fs::write(&undeclared, pack(&json, &bin)).unwrap();
    let message = load_gltf(&undeclared, None).unwrap_err().to_string();
    assert!(message.contains("POSITION") && message.contains("U16"), "{message}");
    let _ = std::fs::remove_dir_all(dir);
}

/// gltfpack's meshopt-compressed copies of the built-in `ben` (`cargo xtask gltf-fixtures`):
/// lossless floats (`-cc -noq`), quantized (`-cc`, with `KHR_mesh_quantization`) and
/// floats through the exponential filter (`-cc -vpf`). gltfpack reorders and welds vertices,
/// so each vertex read is matched to the original's nearest one; its position and every
/// shape's offset there must agree within the variant's quantization step.
#[test]
fn meshopt_compressed_characters_read_as_their_originals() {
    // The original as the fixtures were made from it (GLBs are in metres).
    let dir = temp_dir("meshopt");
    let original = dir.join("ben.glb");
    write_glb(&procedural::builtin("ben").unwrap().rig, None, &original).unwrap();
    let ben = load_gltf(&original, None).unwrap();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let (lo, hi) = ben.bounds();
    let extent = (0..3).map(|i| hi[i] - lo[i]).fold(0.0, f32::max);
    for (file, tolerance) in [
        ("ben-meshopt.glb", 1e-7),
        ("ben-meshopt-quantized.glb", extent / 8192.0),
        ("ben-meshopt-float.glb", extent / 8192.0),
    ] {
        let read = load_gltf(&fixtures.join(file), None).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(read.shape_names().collect::<Vec<_>>(), ben.shape_names().collect::<Vec<_>>(), "{file}");
        assert!(
            read.vertex_count() > ben.vertex_count() * 9 / 10,
            "{file}: {} vertices",
            read.vertex_count()
        );
        assert_eq!(read.triangles().len(), ben.triangles().len(), "{file}");
        let dense: Vec<Vec<[f32; 3]>> =
            ben.shapes().iter().map(|s| s.delta.to_dense(ben.vertex_count())).collect();
        let dense_read: Vec<Vec<[f32; 3]>> =
            read.shapes().iter().map(|s| s.delta.to_dense(read.vertex_count())).collect();
        let distance = |a: [f32; 3], b: [f32; 3]| (0..3).map(|i| (a[i] - b[i]).abs()).fold(0.0, f32::max);
        let mut worst = (0.0f32, 0.0f32);
        // Closed lips put vertices at one position that move apart: among the nearest, the
        // one whose offsets agree.
        let offsets_off = |u: usize, v: usize| {
            (0..ben.shape_count()).map(|k| distance(dense[k][u], dense_read[k][v])).fold(0.0, f32::max)
        };
        for (v, p) in read.neutral().iter().enumerate() {
            let nearest =
                (0..ben.vertex_count()).map(|u| distance(ben.neutral()[u], *p)).fold(f32::INFINITY, f32::min);
            let u = (0..ben.vertex_count())
                .filter(|&u| distance(ben.neutral()[u], *p) <= nearest + tolerance)
                .min_by(|&a, &b| offsets_off(a, v).total_cmp(&offsets_off(b, v)))
                .unwrap();
            worst.0 = worst.0.max(distance(ben.neutral()[u], *p));
            worst.1 = worst.1.max(offsets_off(u, v));
        }
        assert!(
            worst.0 <= tolerance && worst.1 <= tolerance,
            "{file}: positions off by {}, offsets by {}",
            worst.0,
            worst.1
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// Compressed views that would make meshoptimizer write past its output, read past its input,
/// or decode to more than a file may claim are refused, naming the view.
#[test]
fn meshopt_views_that_do_not_fit_are_refused_before_decoding() {
    let dir = temp_dir("meshopt-hostile");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ben-meshopt.glb");
    let (json, bin) = chunks(&fixture);
    /// A case's name, its edit of the file's JSON, and what the error must say.
    type Case<'a> = (&'a str, &'a dyn Fn(&mut Value), &'a str);
    let cases: [Case; 6] = [
        (
            "stride",
            &|j| j["bufferViews"][0]["extensions"]["EXT_meshopt_compression"]["byteStride"] = json!(13),
            "byte stride 13",
        ),
        (
            "count",
            &|j| j["bufferViews"][0]["extensions"]["EXT_meshopt_compression"]["count"] = json!(1u64 << 40),
            "more than",
        ),
        (
            "source",
            &|j| {
                j["bufferViews"][0]["extensions"]["EXT_meshopt_compression"]["byteLength"] = json!(1u64 << 33)
            },
            "run past buffer 0",
        ),
        (
            "mode",
            &|j| j["bufferViews"][0]["extensions"]["EXT_meshopt_compression"]["mode"] = json!("ZIP"),
            "mode",
        ),
        (
            "filter",
            &|j| j["bufferViews"][1]["extensions"]["EXT_meshopt_compression"]["filter"] = json!("OCTAHEDRAL"),
            "filter",
        ),
        ("length", &|j| j["bufferViews"][0]["byteLength"] = json!(12), "decodes to"),
    ];
    for (name, edit, expected) in cases {
        let mut broken = json.clone();
        edit(&mut broken);
        let path = dir.join(format!("{name}.glb"));
        std::fs::write(&path, pack(&broken, &bin)).unwrap();
        let message = load_gltf(&path, None).unwrap_err().to_string();
        assert!(message.contains(expected) && message.contains("buffer view"), "{name}: {message}");
        assert!(message.contains(&format!("{name}.glb")), "{name}: {message}");
    }
    // Corrupt compressed bytes: the decoder's own error, not garbage read as a face.
    let mut corrupt = bin.clone();
    for b in corrupt.iter_mut().take(64) {
        *b = 0xff;
    }
    let path = dir.join("corrupt.glb");
    std::fs::write(&path, pack(&json, &corrupt)).unwrap();
    let message = load_gltf(&path, None).unwrap_err().to_string();
    assert!(message.contains("could not decode"), "{message}");
    let _ = std::fs::remove_dir_all(dir);
}

/// `rig` skinned as rigged avatars are: its mesh node under a scaled armature, with a transform
/// of its own (both of which the spec says a skinned mesh ignores), and two joints — a root bone
/// and a jaw bone above it — whose inverse bind matrices were taken with the jaw at `bind_y`,
/// while the scene holds it at `pose_y`. Each vertex weighs the jaw by its height in the mesh
/// (0 at the bottom, 1 at the top). Returns the GLB and each vertex's jaw weight.
fn skinned_glb(rig: &Rig, bind_y: f32, pose_y: f32) -> (Vec<u8>, Vec<f32>) {
    use glam::{Mat4, Vec3};
    let neutral = rig.neutral();
    let (lo, hi) = neutral.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| (lo.min(p[1]), hi.max(p[1])));
    let jaw: Vec<f32> = neutral.iter().map(|p| ((p[1] - lo) / (hi - lo)).clamp(0.0, 1.0)).collect();
    let mut bin: Vec<u8> = Vec::new();
    let (mut views, mut accessors) = (Vec::new(), Vec::new());
    let mut add = |bin: &mut Vec<u8>, bytes: Vec<u8>, accessor: Value, target: Option<u32>| {
        let offset = bin.len();
        bin.extend_from_slice(&bytes);
        let mut view = json!({ "buffer": 0, "byteOffset": offset, "byteLength": bytes.len() });
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        views.push(view);
        let mut accessor = accessor;
        accessor["bufferView"] = json!(views.len() - 1);
        accessors.push(accessor);
        accessors.len() - 1
    };
    let f32s = |values: &mut dyn Iterator<Item = f32>| values.flat_map(f32::to_le_bytes).collect::<Vec<u8>>();
    let bounds = |points: &[[f32; 3]]| {
        let min: Vec<f32> = (0..3).map(|i| points.iter().map(|p| p[i]).fold(f32::MAX, f32::min)).collect();
        let max: Vec<f32> = (0..3).map(|i| points.iter().map(|p| p[i]).fold(f32::MIN, f32::max)).collect();
        (min, max)
    };
    let n = neutral.len();
    let (min, max) = bounds(neutral);
    let position = add(
        &mut bin,
        f32s(&mut neutral.iter().flatten().copied()),
        json!({ "componentType": 5126, "count": n, "type": "VEC3", "min": min, "max": max }),
        Some(34962),
    );
    let joints = add(
        &mut bin,
        (0..n).flat_map(|_| [0u8, 1, 0, 0]).collect(),
        json!({ "componentType": 5121, "count": n, "type": "VEC4" }),
        Some(34962),
    );
    let weights = add(
        &mut bin,
        f32s(&mut jaw.iter().flat_map(|&w| [1.0 - w, w, 0.0, 0.0])),
        json!({ "componentType": 5126, "count": n, "type": "VEC4" }),
        Some(34962),
    );
    let mut targets = Vec::new();
    for shape in rig.shapes() {
        let deltas = shape.delta.to_dense(n);
        let (min, max) = bounds(&deltas);
        targets.push(json!({ "POSITION": add(
            &mut bin,
            f32s(&mut deltas.iter().flatten().copied()),
            json!({ "componentType": 5126, "count": n, "type": "VEC3", "min": min, "max": max }),
            Some(34962),
        ) }));
    }
    let indices = add(
        &mut bin,
        rig.triangles().iter().flatten().flat_map(|i| i.to_le_bytes()).collect(),
        json!({ "componentType": 5125, "count": 3 * rig.triangles().len(), "type": "SCALAR" }),
        Some(34963),
    );
    // The armature scales by a half; the bones' world transforms at bind time, inverted.
    let armature = Mat4::from_scale(Vec3::splat(0.5));
    let root_bind = armature;
    let jaw_bind = armature * Mat4::from_translation(Vec3::new(0.0, bind_y, 0.0));
    let inverse_binds = add(
        &mut bin,
        f32s(&mut [root_bind.inverse(), jaw_bind.inverse()].iter().flat_map(|m| m.to_cols_array())),
        json!({ "componentType": 5126, "count": 2, "type": "MAT4" }),
        None,
    );
    let names: Vec<&str> = rig.shape_names().collect();
    let json = json!({
        "asset": { "version": "2.0" },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [
            { "name": "armature", "scale": [0.5, 0.5, 0.5], "children": [1, 2] },
            { "name": "head", "mesh": 0, "skin": 0, "scale": [3.0, 3.0, 3.0] },
            { "name": "root", "children": [3] },
            { "name": "jaw", "translation": [0.0, pose_y, 0.0] },
        ],
        "skins": [{ "joints": [2, 3], "inverseBindMatrices": inverse_binds, "skeleton": 2 }],
        "meshes": [{
            "name": "head",
            "primitives": [{
                "attributes": { "POSITION": position, "JOINTS_0": joints, "WEIGHTS_0": weights },
                "indices": indices,
                "targets": targets,
            }],
            "weights": vec![0.0; names.len()],
            "extras": { "targetNames": names },
        }],
        "buffers": [{ "byteLength": bin.len() }],
        "bufferViews": views,
        "accessors": accessors,
    });
    (pack(&json, &bin), jaw)
}

#[test]
fn a_skinned_characters_head_and_eye_joints_turn_with_the_take_without_a_profile() {
    let dir = temp_dir("skeleton-turns");
    let ben = procedural::builtin("ben").unwrap().rig;
    let (glb, _) = skinned_glb(&ben, 0.2, 0.2);
    let (mut json, bin) = {
        let path = dir.join("rest.glb");
        std::fs::write(&path, &glb).unwrap();
        chunks(&path)
    };
    // Mixamo's names for the head; two eye joints named as Blender's rigs name them.
    json["nodes"][3]["name"] = json!("mixamorig:Head");
    let eyes = json["nodes"].as_array().unwrap().len();
    json["nodes"].as_array_mut().unwrap().extend([json!({ "name": "eye.L" }), json!({ "name": "eye.R" })]);
    json["nodes"][3]["children"] = json!([eyes, eyes + 1]);
    json["skins"][0]["joints"] = json!([2, 3, eyes, eyes + 1]);
    let inverse_binds = json["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize;
    let view = json["accessors"][inverse_binds]["bufferView"].as_u64().unwrap() as usize;
    let mut bin = bin;
    let offset = bin.len();
    let identity = glam::Mat4::IDENTITY.to_cols_array();
    let mut matrices: Vec<u8> =
        bin[json["bufferViews"][view]["byteOffset"].as_u64().unwrap() as usize..][..128].to_vec();
    matrices.extend(identity.iter().chain(&identity).flat_map(|f| f.to_le_bytes()));
    bin.extend_from_slice(&matrices);
    json["bufferViews"][view]["byteOffset"] = json!(offset);
    json["bufferViews"][view]["byteLength"] = json!(matrices.len());
    json["accessors"][inverse_binds]["count"] = json!(4);
    json["buffers"][0]["byteLength"] = json!(bin.len());
    let character = dir.join("character.glb");
    std::fs::write(&character, pack(&json, &bin)).unwrap();
    let angles = ["HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll"];
    let mut channels = vec!["jawOpen".to_string()];
    channels.extend(angles.iter().map(|c| c.to_string()));
    let take = Animation::new(channels, 30.0, vec![0.5, 0.2, -0.1, 0.0, 0.3, 0.0, 0.0]).unwrap();
    let out = dir.join("turned.glb");
    add_animation_to_glb(&character, None, &take, "take", &Default::default(), &out).unwrap();
    let (written, _) = chunks(&out);
    let turned: Vec<u64> = written["animations"][0]["channels"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["target"]["path"] == "rotation")
        .map(|c| c["target"]["node"].as_u64().unwrap())
        .collect();
    // The head and the left eye, whose angles the take has; not the right eye, whose it lacks.
    assert_eq!(turned, [3, eyes as u64], "{}", written["animations"][0]);
    assert_eq!(validator_report(&out)["numErrors"], 0);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_skinned_head_is_read_at_its_skins_pose_not_its_nodes_transform() {
    let dir = temp_dir("skinned");
    let ben = procedural::builtin("ben").unwrap().rig;
    let (rest, _) = skinned_glb(&ben, 0.2, 0.2);
    let (posed, jaw) = skinned_glb(&ben, 0.2, 0.3);
    let (rest_path, posed_path) = (dir.join("rest.glb"), dir.join("posed.glb"));
    std::fs::write(&rest_path, &rest).unwrap();
    std::fs::write(&posed_path, &posed).unwrap();
    let (modules, script) = validator();
    let run = std::process::Command::new("node")
        .arg(&script)
        .args([&rest_path, &posed_path])
        .env("NODE_PATH", &modules)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert_eq!(stdout.lines().count(), 2, "{stdout}{}", String::from_utf8_lossy(&run.stderr));
    for line in stdout.lines() {
        let report: Value = serde_json::from_str(line).unwrap();
        assert_eq!(report["numErrors"], 0, "{line}");
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let w: Vec<f32> = (0..ben.shape_count()).map(|_| rng.random::<f32>()).collect();
    let truth = ben.evaluate(&w).unwrap();
    // At the bind pose the skin gives the mesh as stored: the armature's half and the node's
    // threefold scale do not apply.
    let at_rest = load_gltf(&rest_path, None).unwrap().evaluate(&w).unwrap();
    for (v, (p, q)) in truth.iter().zip(&at_rest).enumerate() {
        assert!((0..3).all(|i| (p[i] - q[i]).abs() < 1e-5), "vertex {v}: {q:?}, stored {p:?}");
    }
    // The jaw raised by 0.1 under the half-scale armature moves each vertex by 0.05 times its
    // jaw weight, and the offsets with it (blends of translations leave vectors as they are).
    let raised = load_gltf(&posed_path, None).unwrap().evaluate(&w).unwrap();
    for (v, (p, q)) in truth.iter().zip(&raised).enumerate() {
        let expected = [p[0], p[1] + 0.05 * jaw[v], p[2]];
        assert!(
            (0..3).all(|i| (expected[i] - q[i]).abs() < 1e-5),
            "vertex {v}: {q:?}, expected {expected:?}"
        );
    }
    assert!(jaw.iter().any(|&j| j > 0.5), "some vertices follow the jaw");
    // A skin naming a joint it does not have is an error naming the primitive.
    let (mut json, bin) = chunks(&posed_path);
    json["skins"][0]["joints"] = json!([2]);
    let inverse_binds = json["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize;
    json["accessors"][inverse_binds]["count"] = json!(1);
    let bad = dir.join("bad.glb");
    std::fs::write(&bad, pack(&json, &bin)).unwrap();
    let message = load_gltf(&bad, None).unwrap_err().to_string();
    assert!(message.contains("JOINTS_0") && message.contains("joint 1 of 1"), "{message}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_characters_other_meshes_follow_the_take_by_their_shape_names() {
    let dir = temp_dir("meshes");
    let ben = procedural::builtin("ben").unwrap();
    let take = ben.expression_space().sample_animation(6, 30.0, Default::default(), 4).unwrap();
    let head = dir.join("head.glb");
    write_glb(&ben.rig, None, &head).unwrap();
    // A teeth mesh beside the head (sharing its accessors, as valid glTF allows) whose targets
    // are `jawOpen`, which the take drives, and `tongueOut`, which it does not; and a mesh of
    // one target no channel names, which gets no channel.
    let (mut json, bin) = chunks(&head);
    let jaw = ben.rig.shape_index("jawOpen").unwrap();
    let mut teeth = json["meshes"][0].clone();
    teeth["name"] = json!("teeth");
    let jaw_target = teeth["primitives"][0]["targets"][jaw].clone();
    teeth["primitives"][0]["targets"] = json!([jaw_target, jaw_target]);
    teeth["weights"] = json!([0.0, 0.0]);
    teeth["extras"] = json!({ "targetNames": ["jawOpen", "tongueOut"] });
    let mut lashes = teeth.clone();
    lashes["name"] = json!("lashes");
    lashes["primitives"][0]["targets"] = json!([jaw_target]);
    lashes["weights"] = json!([0.0]);
    lashes["extras"] = json!({ "targetNames": ["lashCurl"] });
    json["meshes"].as_array_mut().unwrap().extend([teeth, lashes]);
    json["nodes"]
        .as_array_mut()
        .unwrap()
        .extend([json!({ "name": "teeth", "mesh": 1 }), json!({ "name": "lashes", "mesh": 2 })]);
    json["scenes"][0]["nodes"].as_array_mut().unwrap().extend([json!(1), json!(2)]);
    let character = dir.join("character.glb");
    std::fs::write(&character, pack(&json, &bin)).unwrap();
    // The rig is the head with the teeth, which share a shape name with it; the lashes, which
    // share none, are no part of the face. `jawOpen` moves both meshes, `tongueOut` the teeth.
    let rig = load_gltf(&character, None).unwrap();
    let head_alone = load_gltf(&character, Some(ben.rig.name())).unwrap();
    assert_eq!(head_alone.shape_count(), ben.rig.shape_count(), "a mesh named is read alone");
    let n = head_alone.vertex_count();
    assert_eq!(rig.vertex_count(), 2 * n, "the head and the teeth");
    assert_eq!(rig.shape_count(), ben.rig.shape_count() + 1);
    assert_eq!(rig.shape_names().last(), Some("tongueOut"));
    let in_rig: Vec<(String, bool)> =
        list_meshes(&character).unwrap().into_iter().map(|m| (m.name, m.in_rig)).collect();
    assert_eq!(in_rig[1..], [("teeth".into(), true), ("lashes".into(), false)], "{in_rig:?}");
    let mut w = vec![0.0; rig.shape_count()];
    w[rig.shape_index("jawOpen").unwrap()] = 1.0;
    let opened = rig.evaluate(&w).unwrap();
    let mut alone = vec![0.0; ben.rig.shape_count()];
    alone[jaw] = 1.0;
    let head_opened = head_alone.evaluate(&alone).unwrap();
    for (v, p) in opened.iter().enumerate() {
        let q = head_opened[v % n];
        assert!((0..3).all(|i| (p[i] - q[i]).abs() < 1e-6), "vertex {v}: {p:?}, the head's jaw {q:?}");
    }
    w.fill(0.0);
    w[rig.shape_index("tongueOut").unwrap()] = 1.0;
    let tongue = rig.evaluate(&w).unwrap();
    assert!(tongue[..n].iter().zip(rig.neutral()).all(|(p, q)| p == q), "the tongue moves no head vertex");
    assert!(tongue[n..].iter().zip(&rig.neutral()[n..]).any(|(p, q)| p != q), "it moves the teeth");
    // Unnamed targets (`target_0` …) say nothing of what they do: no mesh joins the head by them.
    let (mut unnamed, unnamed_bin) = chunks(&character);
    for mesh in unnamed["meshes"].as_array_mut().unwrap() {
        mesh.as_object_mut().unwrap().remove("extras");
    }
    let unnamed_path = dir.join("unnamed.glb");
    std::fs::write(&unnamed_path, pack(&unnamed, &unnamed_bin)).unwrap();
    assert_eq!(load_gltf(&unnamed_path, None).unwrap().vertex_count(), n, "the head alone");
    let out = dir.join("character-take.glb");
    add_animation_to_glb(&character, None, &take, "take", &Default::default(), &out).unwrap();
    let (json, bin) = chunks(&out);
    let animation = &json["animations"][0];
    let channel_of =
        |node: u64| animation["channels"].as_array().unwrap().iter().find(|c| c["target"]["node"] == node);
    assert!(channel_of(2).is_none(), "no channel names the lashes' shape");
    let teeth = channel_of(1).expect("the teeth follow the take");
    assert_eq!(teeth["target"]["path"], "weights");
    let sampler = &animation["samplers"][teeth["sampler"].as_u64().unwrap() as usize];
    assert_eq!(sampler["input"], animation["samplers"][0]["input"], "on the head's times");
    let values = floats(&bin, &json, sampler["output"].as_u64().unwrap() as usize);
    assert_eq!(values.len(), 2 * 6);
    for f in 0..6 {
        assert_eq!(
            values[2 * f..2 * f + 2],
            [take.frame(f)[jaw], 0.0],
            "frame {f}: jawOpen, and tongueOut at 0"
        );
    }
    let report = validator_report(&out);
    assert_eq!(report["numErrors"], 0, "{report}");
    // As a VRM avatar the meshes its expressions bind are its face: `aa` opens the head's jaw
    // and the teeth's half as far, `curl` moves only the lashes.
    let (mut json, bin) = chunks(&character);
    json["extensionsUsed"] = json!(["VRMC_vrm"]);
    json["extensions"] = json!({ "VRMC_vrm": { "specVersion": "1.0", "expressions": { "custom": {
        "aa": { "morphTargetBinds": [{ "node": 0, "index": jaw, "weight": 1.0 }, { "node": 1, "index": 0, "weight": 0.5 }] },
        "curl": { "morphTargetBinds": [{ "node": 2, "index": 0, "weight": 1.0 }] },
    } } } });
    let avatar = dir.join("character.vrm");
    std::fs::write(&avatar, pack(&json, &bin)).unwrap();
    let rig = load_gltf(&avatar, None).unwrap();
    assert_eq!(rig.vertex_count(), 3 * n, "the head, the teeth and the lashes");
    assert_eq!(rig.shape_names().collect::<Vec<_>>(), ["aa", "curl"]);
    let posed = |w: [f32; 2]| rig.evaluate(&w).unwrap();
    let (aa, curl) = (posed([1.0, 0.0]), posed([0.0, 1.0]));
    for v in 0..n {
        let (rest, open) = (head_alone.neutral()[v], head_opened[v]);
        for i in 0..3 {
            assert!((aa[v][i] - open[i]).abs() < 1e-6, "head vertex {v}");
            assert!((aa[n + v][i] - (rest[i] + 0.5 * (open[i] - rest[i]))).abs() < 1e-6, "teeth vertex {v}");
            assert!((aa[2 * n + v][i] - rest[i]).abs() < 1e-6, "lashes vertex {v} stays");
            assert!((curl[v][i] - rest[i]).abs() < 1e-6 && (curl[2 * n + v][i] - open[i]).abs() < 1e-6);
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_vrm_avatars_shapes_are_its_expressions_and_a_take_on_them_drives_its_morph_targets() {
    let dir = temp_dir("vrm");
    let ben = procedural::builtin("ben").unwrap().rig;
    let head = dir.join("head.glb");
    write_glb(&ben, None, &head).unwrap();
    let (jaw, blink) = (ben.shape_index("jawOpen").unwrap(), ben.shape_index("eyeBlink").unwrap());
    let other = (0..ben.shape_count()).find(|&i| i != jaw && i != blink).unwrap();
    // A VRM 1.0 avatar: `aa` opens the jaw, `blink` blinks, `happy` moves another shape and
    // blends the mouth out while it shows, `neutral` moves nothing; custom `yawn` is half a jaw.
    let (mut json, bin) = chunks(&head);
    json["extensionsUsed"] = json!(["VRMC_vrm"]);
    json["extensions"] = json!({ "VRMC_vrm": {
        "specVersion": "1.0",
        "meta": { "name": "ben", "licenseUrl": "https://vrm.dev/licenses/1.0/", "authors": ["test"] },
        "humanoid": { "humanBones": {} },
        "expressions": {
            "preset": {
                "aa": { "morphTargetBinds": [{ "node": 0, "index": jaw, "weight": 1.0 }] },
                "blink": { "morphTargetBinds": [{ "node": 0, "index": blink, "weight": 1.0 }] },
                "happy": { "morphTargetBinds": [{ "node": 0, "index": other, "weight": 0.8 }], "overrideMouth": "blend" },
                "neutral": {},
            },
            "custom": { "yawn": { "morphTargetBinds": [{ "node": 0, "index": jaw, "weight": 0.5 }] } },
        },
    } });
    add_required_skeleton(&mut json);
    let avatar = dir.join("ben.vrm");
    std::fs::write(&avatar, pack(&json, &bin)).unwrap();
    let rig = load_gltf(&avatar, None).unwrap();
    assert_eq!(
        rig.shape_names().collect::<Vec<_>>(),
        ["aa", "blink", "happy", "yawn"],
        "`neutral` moves nothing"
    );
    let on = |rig: &Rig, i: usize, w: f32| {
        let mut weights = vec![0.0; rig.shape_count()];
        weights[i] = w;
        rig.evaluate(&weights).unwrap()
    };
    // Against the same GLB read without its expressions (in metres, its vertices split by UVs).
    let plain = load_gltf(&head, None).unwrap();
    for (expression, shape, weight) in [(0, jaw, 1.0), (2, other, 0.8), (3, jaw, 0.5)] {
        let (a, b) = (on(&rig, expression, 1.0), on(&plain, shape, weight));
        assert!(
            a.iter().zip(&b).all(|(p, q)| (0..3).all(|i| (p[i] - q[i]).abs() < 1e-7)),
            "expression {expression}"
        );
    }
    // A take on the expressions becomes morph weights as a VRM runtime mixes them.
    let take = Animation::new(
        ["aa", "blink", "happy", "yawn"].map(String::from).to_vec(),
        30.0,
        vec![0.5, 1.0, 0.0, 0.0, /* frame 1 */ 0.5, 0.0, 0.3, 0.4],
    )
    .unwrap();
    let out = dir.join("ben-take.vrm");
    add_animation_to_glb(&avatar, None, &take, "take", &Default::default(), &out).unwrap();
    let (written, bin) = chunks(&out);
    assert_eq!(written["extensions"], json["extensions"], "the avatar stays a VRM");
    let sampler = &written["animations"][0]["samplers"][0];
    let weights = floats(&bin, &written, sampler["output"].as_u64().unwrap() as usize);
    let k = ben.shape_count();
    let frame = |f: usize| &weights[f * k..(f + 1) * k];
    assert_eq!((frame(0)[jaw], frame(0)[blink], frame(0)[other]), (0.5, 1.0, 0.0));
    // Frame 1: happy at 0.3 blends `aa` to 0.7 of 0.5; `yawn` adds half of 0.4 (no override).
    let expected_jaw = 0.5 * 0.7 + 0.5 * 0.4;
    assert!((frame(1)[jaw] - expected_jaw).abs() < 1e-6, "{} vs {expected_jaw}", frame(1)[jaw]);
    assert!((frame(1)[other] - 0.24).abs() < 1e-6 && frame(1)[blink] == 0.0);
    let report = validator_report(&out);
    assert_eq!(report["numErrors"], 0, "{report}");
    // three-vrm, as a browser app runs it, reads the avatar we wrote with the same expressions
    // and mixes each frame's expression weights into the morph weights our animation holds.
    let (prefix, script) = three_vrm();
    for f in 0..2 {
        let values: serde_json::Map<String, Value> =
            take.channels().iter().zip(take.frame(f)).map(|(c, &v)| (c.clone(), json!(v))).collect();
        let run = std::process::Command::new("node")
            .arg(&script)
            .arg(&out)
            .arg(Value::Object(values).to_string())
            .current_dir(&prefix)
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let read: Value = serde_json::from_slice(&run.stdout).unwrap();
        let mut expressions: Vec<&str> =
            read["expressions"].as_array().unwrap().iter().filter_map(Value::as_str).collect();
        expressions.sort();
        assert_eq!(expressions, ["aa", "blink", "happy", "neutral", "yawn"]);
        let influences: Vec<f32> =
            read["meshes"]["ben"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        assert_eq!(influences.len(), k);
        for (t, (ours, theirs)) in frame(f).iter().zip(&influences).enumerate() {
            assert!((ours - theirs).abs() < 1e-6, "frame {f}, target {t}: ours {ours}, three-vrm {theirs}");
        }
    }
    // As a VRM Animation, the take plays on the avatar in three-vrm with the take's weights.
    let vrma = dir.join("take.vrma");
    blendshape::gltf::write_vrma(&take, &vrma).unwrap();
    let report = validator_report(&vrma);
    assert_eq!(report["numErrors"], 0, "{report}");
    // glTF-Transform reads both: the baked avatar's weights are ours, the animation's keys the
    // take's frames.
    let read = gltf_transform(&[&out, &vrma]);
    let baked = &read[out.to_str().unwrap()]["animations"][0]["channels"][0];
    let baked: Vec<f32> =
        baked["output"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
    assert_eq!(baked, weights);
    let channels = read[vrma.to_str().unwrap()]["animations"][0]["channels"].as_array().unwrap();
    assert!(!channels.is_empty() && channels.iter().all(|c| c["keys"] == 2), "{channels:?}");
    let played = play_vrma(&avatar, &vrma, &[0.0, 1.0 / 30.0]);
    assert_eq!(played.len(), 2);
    for (f, frame) in played.iter().enumerate() {
        for (c, name) in take.channels().iter().enumerate() {
            let theirs = frame[name].as_f64().unwrap() as f32;
            assert!(
                (theirs - take.frame(f)[c]).abs() < 1e-5,
                "frame {f}, {name}: three-vrm {theirs}, take {}",
                take.frame(f)[c]
            );
        }
    }
    // The humanoid's head bone turns with the take's head angles, with no profile naming it.
    let channels = ["aa", "HeadYaw", "HeadPitch", "HeadRoll"].map(String::from).to_vec();
    let turning = Animation::new(channels, 30.0, vec![0.2, 0.3, 0.0, 0.0, 0.2, -0.3, 0.1, 0.0]).unwrap();
    let turned = dir.join("ben-turned.vrm");
    add_animation_to_glb(&avatar, None, &turning, "take", &Default::default(), &turned).unwrap();
    let (written, bin) = chunks(&turned);
    let head = written["nodes"].as_array().unwrap().iter().position(|n| n["name"] == "head").unwrap();
    let animation = &written["animations"][0];
    let channel = animation["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["target"] == json!({ "node": head, "path": "rotation" }))
        .expect("the head bone turns");
    let sampler = &animation["samplers"][channel["sampler"].as_u64().unwrap() as usize];
    let quaternions = floats(&bin, &written, sampler["output"].as_u64().unwrap() as usize);
    let expected = blendshape::gltf::rotation_of(-0.3, 0.1, 0.0).to_array();
    assert!(quaternions[4..8].iter().zip(expected).all(|(q, e)| (q - e).abs() < 1e-6), "{quaternions:?}");
    // A bind to a target the mesh lacks is an error naming the expression.
    json["extensions"]["VRMC_vrm"]["expressions"]["preset"]["aa"]["morphTargetBinds"][0]["index"] =
        json!(999);
    std::fs::write(&avatar, pack(&json, &bin)).unwrap();
    let message = load_gltf(&avatar, None).unwrap_err().to_string();
    assert!(message.contains("`aa`") && message.contains("999"), "{message}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_gltf_character_becomes_a_self_contained_glb_with_the_take_and_everything_it_had() {
    let dir = temp_dir("gltf-target");
    let ben = procedural::builtin("ben").unwrap();
    let take = ben.expression_space().sample_animation(5, 30.0, Default::default(), 6).unwrap();
    let glb = dir.join("ben.glb");
    write_glb(&ben.rig, None, &glb).unwrap();
    // As exporters write .gltf: the buffer in a .bin beside it, a texture in a PNG beside it, a
    // material, a parent node's transform and an animation of its own.
    let (mut json, bin) = chunks(&glb);
    std::fs::write(dir.join("ben.bin"), &bin).unwrap();
    json["buffers"] = json!([{ "uri": "ben.bin", "byteLength": bin.len() }]);
    let png = {
        use base64::Engine;
        // A 1×1 PNG.
        let text = "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNkYPhfDwAChwGA60e6kgAAAABJRU5ErkJggg==";
        base64::engine::general_purpose::STANDARD.decode(text).unwrap()
    };
    std::fs::write(dir.join("skin.png"), &png).unwrap();
    json["images"] = json!([{ "uri": "skin.png" }]);
    json["textures"] = json!([{ "source": 0 }]);
    json["materials"] =
        json!([{ "name": "skin", "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 } } }]);
    json["meshes"][0]["primitives"][0]["material"] = json!(0);
    json["nodes"] = json!([{ "name": "root", "children": [1], "translation": [0.0, 1.5, 0.0] }, { "name": "ben", "mesh": 0 }]);
    json["scenes"] = json!([{ "nodes": [0] }]);
    let character = dir.join("ben.gltf");
    std::fs::write(&character, serde_json::to_vec_pretty(&json).unwrap()).unwrap();
    let first = dir.join("first.glb");
    add_animation_to_glb(&character, None, &take, "idle", &Default::default(), &first).unwrap();
    let out = dir.join("ben-take.glb");
    add_animation_to_glb(&first, None, &take, "take", &Default::default(), &out).unwrap();
    let (written, chunk) = chunks(&out);
    for key in ["materials", "textures", "nodes", "scenes", "meshes"] {
        assert_eq!(written[key], json[key], "{key} kept");
    }
    let names: Vec<&str> =
        written["animations"].as_array().unwrap().iter().filter_map(|a| a["name"].as_str()).collect();
    assert_eq!(names, ["idle", "take"], "the earlier animation kept");
    // The texture is in the binary chunk now, byte for byte, and nothing points outside the file.
    let image = &written["images"][0];
    assert!(image.get("uri").is_none() && image["mimeType"] == "image/png", "{image}");
    let view = &written["bufferViews"][image["bufferView"].as_u64().unwrap() as usize];
    let start = view["byteOffset"].as_u64().unwrap() as usize;
    assert_eq!(&chunk[start..start + png.len()], &png[..]);
    assert!(written["buffers"][0].get("uri").is_none());
    std::fs::remove_file(dir.join("ben.bin")).unwrap();
    std::fs::remove_file(dir.join("skin.png")).unwrap();
    // It reads back as the character did, moved by its parent node, and the validator passes it.
    let (a, b) = (load_gltf(&out, None).unwrap(), load_gltf(&glb, None).unwrap());
    assert!(a
        .neutral()
        .iter()
        .zip(b.neutral())
        .all(|(p, q)| (p[1] - q[1] - 1.5).abs() < 1e-5 && p[0] == q[0]));
    let report = validator_report(&out);
    assert_eq!(report["numErrors"], 0, "{report}");
    let _ = std::fs::remove_dir_all(dir);
}
