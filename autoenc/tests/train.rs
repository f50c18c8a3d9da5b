//! ReenactNet training on tiny renders of two built-in rigs: the loss falls below the mean image's, checkpoints round
//! trip bit for bit, resume equals an uninterrupted run, bad checkpoints are clear errors.

use autoenc::{ReenactNetConfig, ReenactTrainConfig, ReenactTrainer, Reenactor};
use blendshape::procedural;
use std::path::Path;
use trainkit::{InMemoryImages, LoopOptions, TrainError};

const SIZE: usize = 32;

fn renders(rig_name: &str, frames: usize, seed: u64) -> InMemoryImages {
    let built = procedural::builtin(rig_name).unwrap();
    let rig = &built.rig;
    let poses = built.expression_space().sample_poses(frames, seed);
    let k = rig.shape_count();
    let (lo, hi) = rig.bounds();
    let scene = raster::Scene::framing(lo.into(), hi.into(), 0.5);
    let settings = raster::RenderSettings::new(SIZE, SIZE);
    let mut renderer = raster::Renderer::new();
    let images = (0..frames)
        .map(|f| {
            let positions = rig.evaluate(&poses[f * k..(f + 1) * k]).unwrap();
            let frame =
                renderer.render(&raster::Mesh::new(&positions, rig.triangles()), &scene, &settings).unwrap();
            frame.rgb8()
        })
        .collect();
    InMemoryImages::new(SIZE, images).unwrap()
}

fn tiny_config(seed: u64) -> ReenactTrainConfig {
    ReenactTrainConfig {
        network: ReenactNetConfig {
            image_size: SIZE,
            channels: vec![8, 16, 32],
            latent: 32,
            leaky_slope: 0.05,
            source_alignment: None,
            patch_size: None,
        },
        align_source: false,
        batch: 8,
        learning_rate: 1e-3,
        seed,
    }
}

/// Stand-ins for region patches: each image's centre `side²`, one patch per frame.
fn centre_patches(images: &InMemoryImages, side: usize) -> InMemoryImages {
    use trainkit::ImageSet;
    let offset = (SIZE - side) / 2;
    let patches = (0..images.len())
        .map(|i| {
            let rgb = images.read_rgb(i).unwrap();
            let mut patch = Vec::with_capacity(3 * side * side);
            for y in offset..offset + side {
                patch.extend_from_slice(&rgb[3 * (y * SIZE + offset)..3 * (y * SIZE + offset + side)]);
            }
            patch
        })
        .collect();
    InMemoryImages::new(side, patches).unwrap()
}

fn with_patch_branch(config: ReenactTrainConfig, side: usize) -> ReenactTrainConfig {
    ReenactTrainConfig { network: ReenactNetConfig { patch_size: Some(side), ..config.network }, ..config }
}

fn options(dir: &Path, steps: u64) -> LoopOptions {
    LoopOptions { checkpoint_every: 5, sample_every: 0, ..LoopOptions::new(dir, steps) }
}

#[test]
fn loss_falls_and_checkpoints_reload_bit_for_bit() {
    let (source, target) = (renders("ada", 24, 1), renders("ben", 24, 2));
    let dir = tempfile::tempdir().unwrap();
    let device = trainkit::training_device();
    let mut trainer = ReenactTrainer::new(tiny_config(3), &source, &target, &device).unwrap();
    let summary = trainer.run(&options(dir.path(), 60)).unwrap();
    let first = summary.first_losses.unwrap()[0];
    let last = summary.last_losses[0];
    eprintln!("L1 recon: first {first:.4}, last {last:.4}");
    // The decoders start at their identity's mean image (`with_identity_means`), so the first
    // step's loss is the mean image's: what falls below it is what the latent explains.
    assert!(last < 0.7 * first, "loss fell only from {first} to {last}");
    for file in ["checkpoint.ckpt", "loss.csv", "loss.png", "samples/step-0000060.png"] {
        assert!(dir.path().join(file).exists(), "{file} missing");
    }

    let loaded = Reenactor::load(&dir.path().join("checkpoint.ckpt"), &trainkit::cpu_device()).unwrap();
    let images: Vec<Vec<u8>> = (0..4).map(|i| trainkit::ImageSet::read_rgb(&source, i).unwrap()).collect();
    let from_file = loaded.reenact_rgb(&images).unwrap();
    let set = InMemoryImages::new(SIZE, images).unwrap();
    let batch = trainkit::batch_tensor(&set, &[0, 1, 2, 3], &trainkit::cpu_device()).unwrap();
    use burn::module::Module;
    let live = trainer.model().valid().reenact(batch.clone()).into_data();
    let reloaded = loaded.net.reenact(batch).into_data();
    assert_eq!(live.as_bytes(), reloaded.as_bytes(), "reloaded network differs");
    assert_eq!(from_file.len(), 4);
}

#[test]
fn resume_equals_an_uninterrupted_run() {
    resume_equals_an_uninterrupted_run_with(tiny_config(9));
}

#[test]
fn resume_with_a_patch_branch_equals_an_uninterrupted_run() {
    resume_equals_an_uninterrupted_run_with(with_patch_branch(tiny_config(9), 16));
}

#[test]
fn the_patch_branch_learns_each_rigs_patches_from_the_shared_code() {
    let (source, target) = (renders("ada", 24, 1), renders("ben", 24, 2));
    let (patch_s, patch_t) = (centre_patches(&source, 16), centre_patches(&target, 16));
    let dir = tempfile::tempdir().unwrap();
    let device = trainkit::training_device();
    let config = with_patch_branch(tiny_config(3), 16);
    let mut trainer =
        ReenactTrainer::with_patches(config, &source, &target, [&patch_s, &patch_t], &device).unwrap();
    let summary = trainer.run(&options(dir.path(), 60)).unwrap();
    let (first, last) = (summary.first_losses.unwrap(), summary.last_losses);
    assert_eq!(first.len(), 5, "recon, its source and target terms, then the two patch terms");
    // Each patch decoder starts at its identity's mean patch: what falls below it is what the
    // shared code tells the patch branch.
    for term in [3, 4] {
        eprintln!("patch term {term}: first {:.4}, last {:.4}", first[term], last[term]);
        assert!(
            last[term] < 0.7 * first[term],
            "term {term} fell only from {} to {}",
            first[term],
            last[term]
        );
    }
    let total = last[1] + last[2] + last[3] + last[4];
    assert!((last[0] - total).abs() < 1e-5 * total, "recon {} is not the sum of its terms {total}", last[0]);
    for file in ["samples/step-0000060.png", "samples/step-0000060-patch.png"] {
        assert!(dir.path().join(file).exists(), "{file} missing");
    }

    // Reloaded, it draws the patches the trained network draws, bit for bit.
    let loaded = Reenactor::load(&dir.path().join("checkpoint.ckpt"), &trainkit::cpu_device()).unwrap();
    let images: Vec<Vec<u8>> = (0..4).map(|i| trainkit::ImageSet::read_rgb(&source, i).unwrap()).collect();
    let from_file = loaded.translate_patch_rgb(&images, autoenc::Identity::Target).unwrap();
    use burn::module::Module;
    let net = trainer.model().valid();
    let batch = trainkit::batch_tensor(&source, &[0, 1, 2, 3], &trainkit::cpu_device()).unwrap();
    let code = net.encode(batch, autoenc::Identity::Source);
    let direct = trainkit::tensor_to_rgb(net.decode_patch(code, autoenc::Identity::Target).unwrap());
    assert_eq!(from_file, direct);
    assert!(from_file.iter().all(|p| p.len() == 3 * 16 * 16));
    let own = loaded.reconstruct_patch_rgb(&images, autoenc::Identity::Source).unwrap();
    let code = net.encode(
        trainkit::batch_tensor(&source, &[0, 1, 2, 3], &trainkit::cpu_device()).unwrap(),
        autoenc::Identity::Source,
    );
    assert_eq!(own, trainkit::tensor_to_rgb(net.decode_patch(code, autoenc::Identity::Source).unwrap()));
    // In-memory sets record no views; a plain network has no patch branch to draw with.
    assert_eq!(
        (
            loaded.trained_patch_view(autoenc::Identity::Source),
            loaded.trained_patch_view(autoenc::Identity::Target)
        ),
        (None, None)
    );
    let plain = ReenactTrainer::new(tiny_config(3), &source, &target, &device).unwrap();
    let plain_dir = tempfile::tempdir().unwrap();
    let mut plain = plain;
    plain.run(&options(plain_dir.path(), 1)).unwrap();
    let plain = Reenactor::load(&plain_dir.path().join("checkpoint.ckpt"), &trainkit::cpu_device()).unwrap();
    assert!(plain.translate_patch_rgb(&images, autoenc::Identity::Target).is_err());
}

#[test]
fn a_patch_branch_leaves_the_whole_face_network_as_it_was_drawn() {
    use burn::module::Module;
    let device = trainkit::cpu_device();
    let plain = tiny_config(5).network;
    let patched = ReenactNetConfig { patch_size: Some(16), ..plain.clone() };
    let (a, b) = (
        autoenc::ReenactNet::new(&plain, 5, &device).unwrap(),
        autoenc::ReenactNet::new(&patched, 5, &device).unwrap(),
    );
    // `num_params` also counts the fixed means and priors: four whole images, two patches.
    assert_eq!(a.num_params(), plain.parameter_count() + 4 * 3 * SIZE * SIZE);
    assert_eq!(b.num_params(), patched.parameter_count() + 4 * 3 * SIZE * SIZE + 2 * 3 * 16 * 16);
    assert!(b.num_params() > a.num_params());
    assert!(a
        .decode_patch(burn::tensor::Tensor::zeros([1, 32], &device), autoenc::Identity::Target)
        .is_none());
    let images = trainkit::batch_tensor(&renders("ada", 3, 7), &[0, 1, 2], &device).unwrap();
    let bytes = |net: &autoenc::ReenactNet| net.reenact(images.clone()).into_data().as_bytes().to_vec();
    assert!(bytes(&a) == bytes(&b), "the patch branch changed the whole-face network's initial weights");
    // Its patch decoders output the patch's side.
    let code = b.encode(images.clone(), autoenc::Identity::Source);
    assert_eq!(b.decode_patch(code, autoenc::Identity::Target).unwrap().dims(), [3, 3, 16, 16]);
}

#[test]
fn patches_must_match_the_network_and_their_frames() {
    let (source, target) = (renders("ada", 6, 1), renders("ben", 6, 2));
    let (patch_s, patch_t) = (centre_patches(&source, 16), centre_patches(&target, 16));
    let device = trainkit::training_device();
    let patched = with_patch_branch(tiny_config(1), 16);
    let message = |result: Result<ReenactTrainer, TrainError>| match result {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    };
    let m = message(ReenactTrainer::new(patched.clone(), &source, &target, &device));
    assert!(m.contains("patch branch"), "{m}");
    let m = message(ReenactTrainer::with_patches(
        tiny_config(1),
        &source,
        &target,
        [&patch_s, &patch_t],
        &device,
    ));
    assert!(m.contains("without a patch branch"), "{m}");
    let fewer =
        InMemoryImages::new(16, (0..5).map(|i| trainkit::ImageSet::read_rgb(&patch_t, i).unwrap()).collect())
            .unwrap();
    let m =
        message(ReenactTrainer::with_patches(patched.clone(), &source, &target, [&patch_s, &fewer], &device));
    assert!(m.contains("target patches are 5 images") && m.contains("same frames"), "{m}");
    let wrong = with_patch_branch(tiny_config(1), 8);
    let m = message(ReenactTrainer::with_patches(wrong, &source, &target, [&patch_s, &patch_t], &device));
    assert!(m.contains("16²") && m.contains("8²"), "{m}");
    let m = with_patch_branch(tiny_config(1), 12).network.validate().unwrap_err().to_string();
    assert!(m.contains("patch size 12 is not a multiple of 8"), "{m}");
}

#[test]
fn the_patch_terms_are_the_l1_of_each_identitys_patch_decoder() {
    let device = trainkit::cpu_device();
    let config = with_patch_branch(tiny_config(4), 16);
    let net = autoenc::ReenactNet::new(&config.network, 4, &device).unwrap();
    let (source, target) = (renders("ada", 4, 1), renders("ben", 4, 2));
    let batch = |set: &InMemoryImages| trainkit::batch_tensor(set, &[0, 1, 2, 3], &device).unwrap();
    let (s, t) = (batch(&source), batch(&target));
    let (ps, pt) = (batch(&centre_patches(&source, 16)), batch(&centre_patches(&target, 16)));
    let (total, terms) = autoenc::training_losses(&net, s.clone(), t.clone(), Some([ps.clone(), pt.clone()]));
    let scalar = |x: burn::tensor::Tensor<1>| x.into_scalar::<f32>() as f64;
    let values: Vec<f64> = terms.into_iter().map(scalar).collect();
    use autoenc::Identity::{Source, Target};
    let naive = |images: &burn::tensor::Tensor<4>, from, to, truth: &burn::tensor::Tensor<4>, patch: bool| {
        let z = net.encode(images.clone(), from);
        let drawn = if patch { net.decode_patch(z, to).unwrap() } else { net.decode(z, to) };
        scalar((drawn - truth.clone()).abs().mean())
    };
    let expected = [
        naive(&s, Source, Source, &s, false),
        naive(&t, Target, Target, &t, false),
        naive(&s, Source, Source, &ps, true),
        naive(&t, Target, Target, &pt, true),
    ];
    for (value, want) in values[1..].iter().zip(expected) {
        assert!((value - want).abs() < 1e-6, "{values:?} against {expected:?}");
    }
    assert!((scalar(total) - expected.iter().sum::<f64>()).abs() < 1e-5);
}

fn resume_equals_an_uninterrupted_run_with(config: ReenactTrainConfig) {
    let (source, target) = (renders("ada", 12, 4), renders("cleo", 10, 5));
    let patches =
        config.network.patch_size.map(|side| [centre_patches(&source, side), centre_patches(&target, side)]);
    let device = trainkit::training_device();
    let trainer = || match &patches {
        Some([ps, pt]) => ReenactTrainer::with_patches(config.clone(), &source, &target, [ps, pt], &device),
        None => ReenactTrainer::new(config.clone(), &source, &target, &device),
    };
    let straight = tempfile::tempdir().unwrap();
    trainer().unwrap().run(&options(straight.path(), 14)).unwrap();

    let resumed = tempfile::tempdir().unwrap();
    trainer().unwrap().run(&options(resumed.path(), 7)).unwrap();
    // Without `resume` an existing checkpoint is never overwritten.
    let err = trainer().unwrap().run(&options(resumed.path(), 14)).unwrap_err();
    assert!(err.to_string().contains("resume"), "{err}");
    let summary =
        trainer().unwrap().run(&LoopOptions { resume: true, ..options(resumed.path(), 14) }).unwrap();
    assert_eq!(summary.start_step, 7);

    let a = trainkit::Checkpoint::read(&straight.path().join("checkpoint.ckpt")).unwrap();
    let b = trainkit::Checkpoint::read(&resumed.path().join("checkpoint.ckpt")).unwrap();
    assert_eq!(a.meta, b.meta);
    // The records hold parameter ids, which differ between processes; compare what the
    // networks compute.
    let cpu = trainkit::cpu_device();
    let probe = trainkit::batch_tensor(&source, &[0, 1, 2], &cpu).unwrap();
    let out = |d: &Path| {
        let net = Reenactor::load(&d.join("checkpoint.ckpt"), &cpu).unwrap();
        net.net.reenact(probe.clone()).into_data().as_bytes().to_vec()
    };
    assert!(
        out(straight.path()) == out(resumed.path()),
        "resumed weights differ from the uninterrupted run's"
    );
    let log = |d: &Path| std::fs::read_to_string(d.join("loss.csv")).unwrap();
    assert_eq!(log(straight.path()), log(resumed.path()));
}

#[test]
fn bad_checkpoints_are_clear_errors() {
    let (source, target) = (renders("ben", 8, 6), renders("cleo", 8, 7));
    let device = trainkit::training_device();
    let dir = tempfile::tempdir().unwrap();
    ReenactTrainer::new(tiny_config(1), &source, &target, &device)
        .unwrap()
        .run(&options(dir.path(), 2))
        .unwrap();
    let ckpt = dir.path().join("checkpoint.ckpt");

    // Another architecture: every differing setting is named.
    let mut other = tiny_config(1);
    other.network.latent = 16;
    let err = ReenactTrainer::new(other, &source, &target, &device)
        .unwrap()
        .run(&LoopOptions { resume: true, ..options(dir.path(), 4) })
        .unwrap_err();
    assert!(matches!(err, TrainError::Mismatch { .. }), "{err}");
    assert!(err.to_string().contains("train.network.latent: checkpoint 32, this run 16"), "{err}");

    // A configuration whose network its own record cannot hold (a latent of 2¹⁹: hundreds of
    // millions of parameters, within the size limits) is refused before the network is built.
    let huge_path = dir.path().join("huge.ckpt");
    let mut huge = trainkit::Checkpoint::read(&ckpt).unwrap();
    huge.meta.config["train"]["network"]["latent"] = serde_json::json!(1 << 19);
    huge.write(&huge_path).unwrap();
    let err = Reenactor::load(&huge_path, &trainkit::cpu_device()).unwrap_err();
    assert!(err.to_string().contains("cannot hold them") && err.to_string().contains("huge.ckpt"), "{err}");

    // A truncated file.
    let bytes = std::fs::read(&ckpt).unwrap();
    std::fs::write(&ckpt, &bytes[..bytes.len() / 2]).unwrap();
    let err = Reenactor::load(&ckpt, &trainkit::cpu_device()).unwrap_err();
    assert!(matches!(err, TrainError::CorruptCheckpoint { .. }), "{err}");
    assert!(err.to_string().contains("checkpoint.ckpt"), "{err}");

    // Missing file.
    let err = Reenactor::load(&dir.path().join("nope.ckpt"), &trainkit::cpu_device()).unwrap_err();
    assert!(err.to_string().contains("nope.ckpt"), "{err}");
}

#[test]
fn a_diverging_run_stops_and_keeps_the_last_good_checkpoint() {
    let (source, target) = (renders("ben", 8, 8), renders("cleo", 8, 9));
    let device = trainkit::training_device();
    let dir = tempfile::tempdir().unwrap();
    let mut config = tiny_config(2);
    config.learning_rate = 1e35;
    let result = ReenactTrainer::new(config, &source, &target, &device)
        .unwrap()
        .run(&LoopOptions { checkpoint_every: 1, ..options(dir.path(), 30) });
    let err = result.unwrap_err();
    let TrainError::NonFinite { step, last_checkpoint, .. } = &err else { panic!("{err}") };
    assert!(*step >= 1, "{err}");
    assert_eq!(last_checkpoint.as_deref(), Some(dir.path().join("checkpoint.ckpt").as_path()));
    let kept = trainkit::Checkpoint::read(&dir.path().join("checkpoint.ckpt")).unwrap();
    assert_eq!(kept.meta.step, *step, "the checkpoint is the last finite step");
    assert!(kept.meta.last_losses.iter().all(|v| v.is_finite()));
}

#[test]
fn an_aligned_network_trains_and_reloads_with_its_alignment() {
    use burn::module::Module;
    let (source, target) = (renders("ada", 24, 1), renders("ben", 24, 2));
    let dir = tempfile::tempdir().unwrap();
    let device = trainkit::training_device();
    let config = ReenactTrainConfig { align_source: true, ..tiny_config(5) };
    let mut trainer = ReenactTrainer::new(config, &source, &target, &device).unwrap();
    let summary = trainer.run(&options(dir.path(), 30)).unwrap();
    assert!(summary.last_losses[0] < 0.8 * summary.first_losses.as_ref().unwrap()[0], "{summary:?}");
    let loaded = Reenactor::load(&dir.path().join("checkpoint.ckpt"), &trainkit::cpu_device()).unwrap();
    let alignment = loaded.config.network.source_alignment.expect("the alignment is saved");
    assert_eq!(alignment, autoenc::align::register(&source, &target).unwrap());
    let batch = trainkit::batch_tensor(&source, &[0, 1, 2], &trainkit::cpu_device()).unwrap();
    let live = trainer.model().valid().reenact(batch.clone()).into_data();
    assert_eq!(live.as_bytes(), loaded.net.reenact(batch).into_data().as_bytes());
}

#[test]
fn the_identity_alignment_changes_nothing() {
    let device = trainkit::cpu_device();
    let plain = tiny_config(6).network;
    let aligned =
        ReenactNetConfig { source_alignment: Some(autoenc::align::Alignment::default()), ..plain.clone() };
    let (a, b) = (
        autoenc::ReenactNet::new(&plain, 6, &device).unwrap(),
        autoenc::ReenactNet::new(&aligned, 6, &device).unwrap(),
    );
    let source = renders("ada", 3, 4);
    let batch = trainkit::batch_tensor(&source, &[0, 1, 2], &device).unwrap();
    let (x, y): (Vec<f32>, Vec<f32>) = (
        a.reenact(batch.clone()).into_data().try_to_vec().unwrap(),
        b.reenact(batch.clone()).into_data().try_to_vec().unwrap(),
    );
    assert!(x.iter().zip(&y).all(|(p, q)| (p - q).abs() < 1e-6));
    let (x, y): (Vec<f32>, Vec<f32>) = (
        a.reconstruct(batch.clone(), autoenc::Identity::Source).into_data().try_to_vec().unwrap(),
        b.reconstruct(batch.clone(), autoenc::Identity::Source).into_data().try_to_vec().unwrap(),
    );
    assert!(x.iter().zip(&y).all(|(p, q)| (p - q).abs() < 1e-6));
    // While a real one does change what the encoder sees.
    let stretch = autoenc::align::AxisMap { scale: 0.8, offset: 3.0 };
    let stretched = ReenactNetConfig {
        source_alignment: Some(autoenc::align::Alignment { rows: stretch, columns: stretch }),
        ..plain
    };
    let c = autoenc::ReenactNet::new(&stretched, 6, &device).unwrap();
    let z: Vec<f32> = c.encode(batch.clone(), autoenc::Identity::Source).into_data().try_to_vec().unwrap();
    let x: Vec<f32> = a.encode(batch, autoenc::Identity::Source).into_data().try_to_vec().unwrap();
    let largest = x.iter().zip(&z).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    assert!(largest > 1e-3, "{largest}");
}

#[test]
fn the_training_loss_is_its_naive_definition_with_the_source_aligned() {
    // Each decoder's output in the network's layout against its batch there: the source's
    // resampled by its alignment, the target's as it is.
    use autoenc::align::{Alignment, AxisMap};
    use autoenc::Identity;
    use burn::tensor::Tensor;
    let (source, target) = (renders("ada", 6, 1), renders("ben", 6, 2));
    let cpu = trainkit::cpu_device();
    let all: Vec<usize> = (0..6).collect();
    let mut config = tiny_config(4);
    config.network.source_alignment = Some(Alignment {
        rows: AxisMap { scale: 0.9, offset: 1.5 },
        columns: AxisMap { scale: 1.1, offset: -2.0 },
    });
    // A few steps in, so the decoders' outputs depend on the codes.
    let dir = tempfile::tempdir().unwrap();
    let mut trainer =
        ReenactTrainer::new(config.clone(), &source, &target, &trainkit::training_device()).unwrap();
    trainer.run(&options(dir.path(), 40)).unwrap();
    let net = burn::module::Module::valid(trainer.model());
    let (s, t) = (
        trainkit::batch_tensor(&source, &all, &cpu).unwrap(),
        trainkit::batch_tensor(&target, &all, &cpu).unwrap(),
    );
    let (_, terms) = autoenc::training_losses(&net, s.clone(), t.clone(), None);
    let l1 = |a: Tensor<4>, b: Tensor<4>| -> f32 { (a - b).abs().mean().into_scalar() };
    let naive_s = l1(
        net.decode_aligned(net.encode(s.clone(), Identity::Source), Identity::Source),
        net.to_network_layout(s, Identity::Source),
    );
    let naive_t = l1(net.decode_aligned(net.encode(t.clone(), Identity::Target), Identity::Target), t);
    let got: Vec<f32> = terms.iter().map(|x| x.clone().into_scalar()).collect();
    for (name, got, want) in [("source", got[1], naive_s), ("target", got[2], naive_t)] {
        assert!((got - want).abs() <= 1e-6 * want, "{name}: {got} vs naive {want}");
    }
}

#[test]
fn a_checkpoint_that_records_the_removed_loss_settings_resumes_only_at_their_defaults() {
    let (source, target) = (renders("ada", 8, 1), renders("ben", 8, 2));
    let dir = tempfile::tempdir().unwrap();
    let device = trainkit::training_device();
    let mut trainer = ReenactTrainer::new(tiny_config(7), &source, &target, &device).unwrap();
    trainer.run(&options(dir.path(), 5)).unwrap();
    // What an older build wrote: the reconstruction-loss, latent-matching and expression-focus
    // settings that measured no gain, at their defaults.
    let path = dir.path().join("checkpoint.ckpt");
    let rewrite = |edit: &dyn Fn(&mut serde_json::Map<String, serde_json::Value>)| {
        let mut ckpt = trainkit::Checkpoint::read(&path).unwrap();
        edit(ckpt.meta.config["train"].as_object_mut().unwrap());
        ckpt.write(&path).unwrap();
    };
    rewrite(&|train| {
        train.insert("recon".into(), serde_json::json!("L1"));
        train.insert("latent_match".into(), serde_json::json!(0.0));
        train.insert("expression_focus".into(), serde_json::json!(0.0));
    });
    let resume = |steps: u64| {
        let mut trainer = ReenactTrainer::new(tiny_config(7), &source, &target, &device).unwrap();
        trainer.run(&LoopOptions { resume: true, ..options(dir.path(), steps) })
    };
    let summary = resume(8).expect("an older checkpoint at the defaults resumes");
    assert_eq!((summary.start_step, summary.steps), (5, 8));
    // One trained with such a setting on is another run: refused, by name.
    rewrite(&|train| {
        train.insert("expression_focus".into(), serde_json::json!(1.5));
    });
    let err = resume(10).expect_err("refused").to_string();
    assert!(err.contains("expression_focus"), "{err}");
}
