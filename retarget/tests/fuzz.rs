//! The dataset manifest and the checkpoint readers against arbitrary bytes and structured
//! mutations of valid files: each returns a typed error or a value, never panics, and never
//! allocates what a file merely claims. Mutated checkpoints are re-checksummed (a checksum is not
//! a signature), so the metadata and model parsers behind the checksum are reached too. Cases:
//! `PROPTEST_CASES` (default 64 here: each case loads networks), seed `FUZZ_SEED`; `cargo xtask
//! fuzz --minutes N` runs them long.

use proptest::prelude::*;
use retarget::dataset::{build, Dataset, DatasetSpec, FrameSource};
use retarget::recipe::Recipe;
use retarget::train::{train_bpnet, train_reenact, Images, RunOptions};
use retarget::view::View;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use support::{mutate_bytes, Mutation};

#[path = "../../blendshape/tests/support/mod.rs"]
mod support;

fn config() -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(64);
    let seed = std::env::var("FUZZ_SEED").ok().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    ProptestConfig {
        rng_seed: proptest::test_runner::RngSeed::Fixed(0xda7a ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)),
        failure_persistence: None,
        ..ProptestConfig::with_cases(cases)
    }
}

/// A real dataset and real checkpoints of both networks, made once (tiny).
struct Seeds {
    dir: PathBuf,
    manifest: String,
    reenact: Vec<u8>,
    bpnet: Vec<u8>,
}

fn seeds() -> &'static Seeds {
    static SEEDS: OnceLock<Seeds> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("faceretarget-fuzz-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let ben = blendshape::procedural::builtin("ben").unwrap();
        let ada = blendshape::procedural::builtin("ada").unwrap();
        let spec =
            DatasetSpec { frames: 4, seed: 1, view: View::new(32, true).with_jitter(Default::default()) };
        for (rig, name) in [(&ben, "ben"), (&ada, "ada")] {
            build(
                &rig.rig,
                &FrameSource::Sampled(rig.expression_space()),
                &spec,
                &dir.join(name),
                None,
                |_, _| {},
            )
            .unwrap();
        }
        let (ben_data, ada_data) =
            (Dataset::open(&dir.join("ben")).unwrap(), Dataset::open(&dir.join("ada")).unwrap());
        let recipe = Recipe::reenactnet().at_test_scale();
        let run = RunOptions::default();
        let bp = recipe.bpnet_config(&ben.rig);
        train_bpnet(&ben.rig, &[Images::whole(&ben_data)], bp, 1, &dir.join("bp"), &run).unwrap();
        let (ada_images, ben_images) = (Images::whole(&ada_data), Images::whole(&ben_data));
        let config = autoenc::ReenactTrainConfig { align_source: false, ..recipe.reenact_config().unwrap() };
        train_reenact(ada_images, ben_images, config, 1, &dir.join("re"), &run).unwrap();
        Seeds {
            manifest: std::fs::read_to_string(dir.join("ben/manifest.json")).unwrap(),
            reenact: std::fs::read(dir.join("re/checkpoint.ckpt")).unwrap(),
            bpnet: std::fs::read(dir.join("bp/checkpoint.ckpt")).unwrap(),
            dir,
        }
    })
}

fn mutation() -> impl Strategy<Value = Mutation> {
    support::mutation(vec![
        "0",
        "-1",
        "1e30",
        "99999999999999999999",
        "4294967296",
        "null",
        "true",
        "\"\"",
        "[]",
        "{}",
        ",",
        ":",
        "\"",
        "]",
        "}",
        "NaN",
        "é",
    ])
}

/// A mutated dataset manifest beside the real image, weight and parameter files: it opens or
/// is refused, and whatever opens reads its records or errors.
fn open_dataset(manifest: &[u8]) {
    let s = seeds();
    let dir = s.dir.join(format!("data-{:?}", std::thread::current().id()).replace(['(', ')'], ""));
    std::fs::create_dir_all(&dir).unwrap();
    for file in ["images.u8", "weights.f32", "params.f32"] {
        let _ = std::fs::copy(s.dir.join("ben").join(file), dir.join(file));
    }
    std::fs::write(dir.join("manifest.json"), manifest).unwrap();
    if let Ok(data) = Dataset::open(&dir) {
        for i in [0, 1, 3, 4, usize::MAX] {
            let _ = data.image(i);
            let _ = data.weights(i);
            let _ = data.params(i);
        }
    }
}

/// Checkpoint bytes with their checksum made valid again, laid out as `trainkit` writes them:
/// magic, three length-prefixed sections, FNV-1a of all before it.
fn rechecksummed(meta: &[u8], model: &[u8], optimizer: &[u8]) -> Vec<u8> {
    let mut out = b"FRCKPT01".to_vec();
    for section in [meta, model, optimizer] {
        out.extend_from_slice(&(section.len() as u64).to_le_bytes());
        out.extend_from_slice(section);
    }
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in &out {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    out.extend_from_slice(&h.to_le_bytes());
    out
}

fn sections(bytes: &[u8]) -> [Vec<u8>; 3] {
    let ckpt = trainkit::Checkpoint::from_bytes(bytes, Path::new("seed.ckpt")).unwrap();
    [serde_json::to_vec(&ckpt.meta).unwrap(), ckpt.model, ckpt.optimizer]
}

/// Every reader of a checkpoint file: none may panic.
fn load_checkpoint(bytes: &[u8]) {
    let path =
        seeds().dir.join(format!("fuzz-{:?}.ckpt", std::thread::current().id()).replace(['(', ')'], ""));
    std::fs::write(&path, bytes).unwrap();
    let device = trainkit::cpu_device();
    let _ = trainkit::Checkpoint::read(&path);
    if let Ok(p) = bpnet::WeightPredictor::load(&path, &device) {
        let _ = p.predict_rgb(&[vec![128u8; 3 * p.image_size() * p.image_size()]], None);
    }
    if let Ok(r) = autoenc::Reenactor::load(&path, &device) {
        let _ = r.reenact_rgb(&[vec![128u8; 3 * r.image_size() * r.image_size()]]);
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn dataset_manifests_never_panic(
        edits in proptest::collection::vec(mutation(), 1..6),
        bytes in proptest::collection::vec(any::<u8>(), 0..256),
        arbitrary in any::<bool>(),
    ) {
        let input = if arbitrary { bytes } else { mutate_bytes(seeds().manifest.as_bytes(), &edits) };
        open_dataset(&input);
    }

    #[test]
    fn checkpoints_never_panic(
        which in 0usize..2,
        section in 0usize..4,
        edits in proptest::collection::vec(mutation(), 1..4),
    ) {
        let s = seeds();
        let valid = [&s.reenact, &s.bpnet][which];
        let input = if section == 3 {
            // The file itself (its checksum then mostly fails).
            mutate_bytes(valid, &edits)
        } else {
            let mut parts = sections(valid);
            parts[section] = mutate_bytes(&parts[section], &edits);
            rechecksummed(&parts[0], &parts[1], &parts[2])
        };
        load_checkpoint(&input);
    }
}

#[test]
fn found_by_fuzzing() {
    // Round 23 of the long run (FUZZ_SEED=1023): a checkpoint whose configuration asks for
    // layers of millions of channels made burn allocate 16 TB and abort. Sizes are now bounded
    // before anything is built, for both networks.
    let s = seeds();
    let device = trainkit::cpu_device();
    for (bytes, key) in [(&s.bpnet, "channels"), (&s.reenact, "channels")] {
        let [meta, model, optimizer] = sections(bytes);
        let mut meta: serde_json::Value = serde_json::from_slice(&meta).unwrap();
        meta["config"]["train"]["network"][key] = serde_json::json!([2_000_000, 2_000_000]);
        let path = s.dir.join("huge.ckpt");
        std::fs::write(&path, rechecksummed(&serde_json::to_vec(&meta).unwrap(), &model, &optimizer))
            .unwrap();
        let err = match meta["kind"].as_str() {
            Some("bpnet") => bpnet::WeightPredictor::load(&path, &device).err().map(|e| e.to_string()),
            _ => autoenc::Reenactor::load(&path, &device).err().map(|e| e.to_string()),
        };
        assert!(err.as_deref().is_some_and(|e| e.contains("past the limits")), "{err:?}");
    }
}

#[test]
fn the_seeds_are_valid_and_rechecksumming_is_faithful() {
    let s = seeds();
    open_dataset(s.manifest.as_bytes());
    assert!(Dataset::open(&s.dir.join("ben")).is_ok());
    for bytes in [&s.reenact, &s.bpnet] {
        let [meta, model, optimizer] = sections(bytes);
        let again = rechecksummed(&meta, &model, &optimizer);
        let back = trainkit::Checkpoint::from_bytes(&again, Path::new("x.ckpt")).unwrap();
        assert_eq!(serde_json::to_vec(&back.meta).unwrap(), meta);
    }
    let device = trainkit::cpu_device();
    let path = s.dir.join("valid.ckpt");
    std::fs::write(&path, rechecksummed(&sections(&s.bpnet)[0], &sections(&s.bpnet)[1], &[])).unwrap();
    assert!(bpnet::WeightPredictor::load(&path, &device).is_ok(), "a rewritten valid checkpoint loads");
}
