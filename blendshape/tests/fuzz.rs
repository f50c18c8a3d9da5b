//! Every reader against arbitrary bytes and against structured mutations of a valid file (bytes
//! flipped, ranges cut or repeated, separators, quotes, signs and huge numbers inserted): it
//! returns a typed error or a value, never panics. The case count is `PROPTEST_CASES` (default
//! 256 per reader here) and the seed `FUZZ_SEED` (default 0); `cargo xtask fuzz --minutes N`
//! runs them long, a new seed each round.

use blendshape::{obj, target, Animation, Manifest, Profile};
use proptest::prelude::*;
use support::{glb, mutate_bytes, Mutation};

mod support;
use std::path::{Path, PathBuf};

const CSV: &str = "Timecode,BlendShapeCount,EyeBlinkLeft,JawOpen,\"jaw,Open\"\n\
                   00:00:00:00.000,3,0.0,0.5,1\n00:00:00:01.000,3,1.0,0.25,0\n";
const JSON: &str = r#"{"frame_rate": 30, "channels": ["a", "b"], "frames": [[0.1, 0.2], [0.3, 0.4]], "timecodes": ["x", "y"]}"#;
const OBJ: &str = "# rig\nv 0 0 0\nv 1 0 0\nv 1 1 0 1\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\ng face\nusemtl skin\nf 1/1 2/2 3/3\nf 1 3 4\n";
const TARGET: &str = "# target\n0 0.1 0 0\n2 -0.5 0.25 1e-3\n";
const MANIFEST: &str =
    "name = \"r\"\nunits = \"cm\"\nscale = 2.0\n[mesh]\nobj = \"n.obj\"\n[region]\nvertices = [\"0..=3\"]\n\
                        [[shapes]]\nformat = \"obj\"\ndir = \"shapes\"\nrename = { up = \"raise\" }\n";

const PROFILE: &str = "neutral_calibration = false\n[channels.jawOpen]\ngain = 1.5\noffset = -0.1\n\
                       [channels.\"eye,Blink\"]\nmin = 0.2\nmax = 0.8\n";

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256)
}

fn config() -> ProptestConfig {
    let seed = std::env::var("FUZZ_SEED").ok().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    ProptestConfig {
        rng_seed: proptest::test_runner::RngSeed::Fixed(0xf022 ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)),
        failure_persistence: None,
        ..ProptestConfig::with_cases(cases())
    }
}

fn mutation() -> impl Strategy<Value = Mutation> {
    support::mutation(vec![
        ",",
        "\"",
        "\n",
        "\r\n",
        " ",
        "-",
        "e",
        "1e39",
        "NaN",
        "inf",
        "-0",
        "99999999999999999999",
        "/",
        "#",
        "[",
        "]",
        "{",
        "}",
        "=",
        "f 1 2",
        "v",
        "..=",
        "\u{feff}",
        "\0",
        "é",
    ])
}

fn mutate(valid: &str, edits: &[Mutation]) -> Vec<u8> {
    mutate_bytes(valid.as_bytes(), edits)
}

/// A small valid GLB (a quad with two morph targets, one sparse), as JSON text and binary chunk.
fn glb_seed() -> &'static (String, Vec<u8>) {
    static SEED: std::sync::OnceLock<(String, Vec<u8>)> = std::sync::OnceLock::new();
    SEED.get_or_init(|| {
        use blendshape::{Delta, Rig, Shape};
        let neutral = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
        let shapes = vec![
            Shape { name: "up".into(), delta: Delta::Dense(vec![[0.0, 0.1, 0.0]; 4]) },
            Shape {
                name: "poke".into(),
                delta: Delta::Sparse { indices: vec![2], offsets: vec![[0.0, 0.0, 0.5]] },
            },
        ];
        let rig = Rig::new("quad", neutral, vec![[0, 1, 2], [0, 2, 3]], shapes).unwrap();
        let path = scratch().join("seed.glb");
        blendshape::gltf::write_glb(&rig, None, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        (String::from_utf8(bytes[20..20 + json_len].to_vec()).unwrap(), bytes[28 + json_len..].to_vec())
    })
}

/// gltfpack's meshopt-compressed `ben` (a committed fixture), as JSON text and binary chunk.
fn meshopt_seed() -> &'static (String, Vec<u8>) {
    static SEED: std::sync::OnceLock<(String, Vec<u8>)> = std::sync::OnceLock::new();
    SEED.get_or_init(|| {
        let bytes = std::fs::read(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ben-meshopt-float.glb"),
        )
        .unwrap();
        let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        (String::from_utf8(bytes[20..20 + json_len].to_vec()).unwrap(), bytes[28 + json_len..].to_vec())
    })
}

fn scratch() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("blendshape-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn written(name: &str, bytes: &[u8]) -> PathBuf {
    let path = scratch().join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

/// All the readers of one input, none of which may panic.
fn read_everything(bytes: &[u8]) {
    let text = String::from_utf8_lossy(bytes);
    let _ = Animation::parse_csv(&text, Path::new("fuzz.csv"), 60.0);
    let _ = Animation::parse_json(&text, Path::new("fuzz.json"));
    let _ = Manifest::parse(&text, Path::new("fuzz.toml"));
    if let Ok(profile) = Profile::parse(&text, Path::new("profile.toml")) {
        let take = Animation::new(vec!["jawOpen".into(), "eye,Blink".into()], 30.0, vec![0.5, 0.5]).unwrap();
        if let Ok(out) = profile.apply(&take) {
            assert!(out.values().iter().all(|v| v.is_finite()), "a profile that reads keeps weights finite");
        }
    }
    let obj_path = written("fuzz.obj", bytes);
    if let Ok(mesh) = obj::read_obj(&obj_path) {
        // A mesh that reads is also a valid neutral for the shape reader.
        let _ = obj::read_positions_matching(&obj_path, &mesh, &obj_path);
    }
    let neutral_path = written("neutral.obj", OBJ.as_bytes());
    let neutral = obj::read_obj(&neutral_path).unwrap();
    let _ = obj::read_positions_matching(&obj_path, &neutral, &neutral_path);
    let _ = target::read_target(&written("fuzz.target", bytes), 4);
    let _ = target::read_target(&written("fuzz.target.gz", bytes), 4);
    // The same bytes gzipped: the text reader behind the decompressor.
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut gz, bytes).unwrap();
    let _ = target::read_target(&written("fuzz2.target.gz", &gz.finish().unwrap()), 4);
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        read_everything(&bytes);
    }

    #[test]
    fn mutated_valid_files_never_panic(
        which in 0usize..6,
        edits in proptest::collection::vec(mutation(), 1..6),
    ) {
        let valid = [CSV, JSON, OBJ, TARGET, MANIFEST, PROFILE][which];
        read_everything(&mutate(valid, &edits));
    }

    #[test]
    fn mutated_gltf_never_panics(
        edits in proptest::collection::vec(mutation(), 1..6),
        raw in any::<bool>(),
    ) {
        // The GLB's JSON chunk edited and the file re-packed (so the parser behind the container
        // is reached), or the file's bytes edited as they are.
        let (json, bin) = glb_seed();
        let bytes = if raw {
            mutate_bytes(&glb(json.as_bytes(), bin), &edits)
        } else {
            glb(&mutate(json, &edits), bin)
        };
        let path = written("fuzz.glb", &bytes);
        if let Ok(rig) = blendshape::gltf::load_gltf(&path, None) {
            prop_assert!(rig.neutral().iter().flatten().all(|c| c.is_finite()));
        }
        let _ = blendshape::gltf::list_meshes(&path);
    }

    #[test]
    fn mutated_meshopt_gltf_never_panics(
        edits in proptest::collection::vec(mutation(), 1..6),
        raw in any::<bool>(),
    ) {
        // gltfpack's meshopt-compressed file: its JSON (the views' extension fields) or its
        // bytes (the compressed streams meshoptimizer decodes) edited.
        let (json, bin) = meshopt_seed();
        let bytes = if raw {
            mutate_bytes(&glb(json.as_bytes(), bin), &edits)
        } else {
            glb(&mutate(json, &edits), bin)
        };
        let path = written("fuzz-meshopt.glb", &bytes);
        if let Ok(rig) = blendshape::gltf::load_gltf(&path, None) {
            prop_assert!(rig.neutral().iter().flatten().all(|c| c.is_finite()));
        }
    }

    #[test]
    fn mutated_takes_that_read_are_well_formed(edits in proptest::collection::vec(mutation(), 1..6)) {
        // Whatever the CSV reader accepts is an animation that writes and reads back equal.
        let bytes = mutate(CSV, &edits);
        if let Ok(take) = Animation::parse_csv(&String::from_utf8_lossy(&bytes), Path::new("m.csv"), 60.0) {
            prop_assert!(take.values().iter().all(|v| v.is_finite()));
            let back = Animation::parse_csv(&take.to_csv(), Path::new("m.csv"), 60.0).unwrap();
            prop_assert_eq!(back, take);
        }
    }
}

#[test]
fn found_by_fuzzing() {
    // `cargo xtask fuzz`, round 5: a take without a Timecode column (here, none of its frames
    // survived) read back with the timecodes the writer had made up.
    let take = Animation::parse_csv("Uimecode,BlendShapeCount,JawOpen\n", Path::new("f.csv"), 60.0).unwrap();
    let back = Animation::parse_csv(&take.to_csv(), Path::new("f.csv"), 60.0).unwrap();
    assert_eq!(back, take);
    let take = Animation::parse_csv("JawOpen\n0.5\n0.25\n", Path::new("g.csv"), 60.0).unwrap();
    assert_eq!(Animation::parse_csv(&take.to_csv(), Path::new("g.csv"), 60.0).unwrap(), take);
}

#[test]
fn the_valid_seeds_are_valid() {
    assert!(Animation::parse_csv(CSV, Path::new("s.csv"), 60.0).is_ok());
    assert!(Animation::parse_json(JSON, Path::new("s.json")).is_ok());
    assert!(obj::read_obj(&written("seed.obj", OBJ.as_bytes())).is_ok());
    assert!(target::read_target(&written("seed.target", TARGET.as_bytes()), 4).is_ok());
    assert!(Manifest::parse(MANIFEST, Path::new("s.toml")).is_ok());
    assert!(Profile::parse(PROFILE, Path::new("s.toml")).is_ok());
    let (json, bin) = glb_seed();
    let rig =
        blendshape::gltf::load_gltf(&written("seed-check.glb", &glb(json.as_bytes(), bin)), None).unwrap();
    assert_eq!(rig.shape_names().collect::<Vec<_>>(), ["up", "poke"]);
}
