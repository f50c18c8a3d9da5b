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
        },
        recon: autoenc::ReconLoss::L1,
        latent_match: 0.0,
        align_source: false,
        expression_focus: 0.0,
        random_warp: 0.0,
        random_warp_steps: None,
        random_warp_grids: None,
        batch: 8,
        learning_rate: 1e-3,
        seed,
    }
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
fn resume_under_the_random_warp_equals_an_uninterrupted_run() {
    // The warp of each step is drawn from (seed, step), so a resumed run sees the same warps.
    // The warp stops after step 9, after the resume point: both phases are covered.
    resume_equals_an_uninterrupted_run_with(ReenactTrainConfig {
        random_warp: 0.24,
        random_warp_steps: Some(9),
        ..tiny_config(9)
    });
}

#[test]
fn the_warp_stops_after_its_steps() {
    // Warped for its first 3 steps only: those losses differ from a plain run's, and a warp of
    // 0 steps trains exactly as no warp.
    let (source, target) = (renders("ada", 8, 1), renders("ben", 8, 2));
    let device = trainkit::training_device();
    let log = |config: ReenactTrainConfig| {
        let dir = tempfile::tempdir().unwrap();
        ReenactTrainer::new(config, &source, &target, &device).unwrap().run(&options(dir.path(), 6)).unwrap();
        std::fs::read_to_string(dir.path().join("loss.csv")).unwrap()
    };
    let warped = |steps| ReenactTrainConfig { random_warp: 0.24, random_warp_steps: steps, ..tiny_config(2) };
    let plain = log(tiny_config(2));
    assert_eq!(log(warped(Some(0))), plain);
    let (three, always) = (log(warped(Some(3))), log(warped(None)));
    let rows = |log: &str| log.lines().skip(1).map(str::to_string).collect::<Vec<_>>();
    let (plain, three, always) = (rows(&plain), rows(&three), rows(&always));
    assert_eq!(three[..3], always[..3], "the first three steps are warped alike");
    assert!((0..3).all(|i| three[i] != plain[i]), "warped steps equal plain ones");
    assert_ne!(three[3..], always[3..], "the warp did not stop");
}

fn resume_equals_an_uninterrupted_run_with(config: ReenactTrainConfig) {
    let tiny_config = |_| config.clone();
    let (source, target) = (renders("ada", 12, 4), renders("cleo", 10, 5));
    let device = trainkit::training_device();
    let straight = tempfile::tempdir().unwrap();
    ReenactTrainer::new(tiny_config(9), &source, &target, &device)
        .unwrap()
        .run(&options(straight.path(), 14))
        .unwrap();

    let resumed = tempfile::tempdir().unwrap();
    ReenactTrainer::new(tiny_config(9), &source, &target, &device)
        .unwrap()
        .run(&options(resumed.path(), 7))
        .unwrap();
    // Without `resume` an existing checkpoint is never overwritten.
    let err = ReenactTrainer::new(tiny_config(9), &source, &target, &device)
        .unwrap()
        .run(&options(resumed.path(), 14))
        .unwrap_err();
    assert!(err.to_string().contains("resume"), "{err}");
    let summary = ReenactTrainer::new(tiny_config(9), &source, &target, &device)
        .unwrap()
        .run(&LoopOptions { resume: true, ..options(resumed.path(), 14) })
        .unwrap();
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
fn dssim_on_images_smaller_than_its_window_is_a_config_error() {
    let images = InMemoryImages::new(8, vec![vec![128u8; 8 * 8 * 3]; 4]).unwrap();
    let config = ReenactTrainConfig {
        network: ReenactNetConfig {
            image_size: 8,
            channels: vec![4, 8],
            latent: 8,
            leaky_slope: 0.05,
            source_alignment: None,
        },
        recon: autoenc::ReconLoss::L1Dssim { weight: 1.0 },
        ..tiny_config(0)
    };
    let device = trainkit::training_device();
    let err = ReenactTrainer::new(config.clone(), &images, &images, &device).err().expect("refused");
    assert!(matches!(&err, TrainError::Config(m) if m.contains("at least 11×11")), "{err}");
    // Plain L1 trains on them.
    let plain = ReenactTrainConfig { recon: autoenc::ReconLoss::L1, ..config };
    assert!(ReenactTrainer::new(plain, &images, &images, &device).is_ok());
}

#[test]
fn latent_matching_pulls_the_identities_codes_together() {
    use burn::module::Module;
    let (source, target) = (renders("ada", 24, 1), renders("ben", 24, 2));
    let device = trainkit::training_device();
    let cpu = trainkit::cpu_device();
    let all: Vec<usize> = (0..24).collect();
    let gap_after = |latent_match: f32| {
        let dir = tempfile::tempdir().unwrap();
        let config = ReenactTrainConfig { latent_match, ..tiny_config(4) };
        let mut trainer = ReenactTrainer::new(config, &source, &target, &device).unwrap();
        let summary = trainer.run(&options(dir.path(), 40)).unwrap();
        let net = trainer.model().valid();
        let zs = net.encode(trainkit::batch_tensor(&source, &all, &cpu).unwrap(), autoenc::Identity::Source);
        let zt = net.encode(trainkit::batch_tensor(&target, &all, &cpu).unwrap(), autoenc::Identity::Target);
        let gap = autoenc::latent_gap(zs, zt).into_scalar::<f32>();
        let log = std::fs::read_to_string(dir.path().join("loss.csv")).unwrap();
        (gap, summary.last_losses, log.lines().next().unwrap().to_string())
    };
    let (free, free_losses, free_header) = gap_after(0.0);
    let (matched, matched_losses, matched_header) = gap_after(2.0);
    eprintln!("latent gap over all 24 + 24 frames: free {free:.4}, matched {matched:.4}");
    assert_eq!(free_header, "step,recon,recon_source,recon_target");
    assert_eq!(matched_header, "step,recon,recon_source,recon_target,latent_gap");
    assert_eq!((free_losses.len(), matched_losses.len()), (3, 4));
    assert!(matched < 0.5 * free, "matching left the gap at {matched} (free: {free})");
    // And the networks still reconstruct: within a quarter of the free run's loss.
    assert!(matched_losses[0] < 1.25 * free_losses[0], "{matched_losses:?} vs {free_losses:?}");
}

#[test]
fn negative_or_nan_loss_weights_are_config_errors() {
    let images = InMemoryImages::new(SIZE, vec![vec![128u8; SIZE * SIZE * 3]; 4]).unwrap();
    let device = trainkit::training_device();
    for bad in [-1.0, f32::NAN, f32::INFINITY] {
        for (config, named) in [
            (ReenactTrainConfig { latent_match: bad, ..tiny_config(0) }, "latent-matching"),
            (ReenactTrainConfig { expression_focus: bad, ..tiny_config(0) }, "expression-focus"),
            (ReenactTrainConfig { random_warp: bad, ..tiny_config(0) }, "random-warp"),
        ] {
            let err = ReenactTrainer::new(config, &images, &images, &device).err().expect("refused");
            assert!(matches!(&err, TrainError::Config(m) if m.contains(named)), "{err}");
        }
    }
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
fn expression_focus_lowers_the_error_where_the_images_vary() {
    use burn::module::Module;
    let (source, target) = (renders("ada", 24, 1), renders("ben", 24, 2));
    let device = trainkit::training_device();
    let cpu = trainkit::cpu_device();
    let all: Vec<usize> = (0..24).collect();
    // The target's most varying pixels: the top tenth of its activity map.
    let activity = autoenc::align::activity_map(&target).unwrap();
    let mut sorted = activity.clone();
    sorted.sort_by(f64::total_cmp);
    let threshold = sorted[sorted.len() * 9 / 10];
    let region: Vec<usize> = (0..activity.len()).filter(|&p| activity[p] > threshold).collect();
    let plane = SIZE * SIZE;
    const STEPS: u64 = 150;
    let errors_after = |expression_focus: f32| {
        let dir = tempfile::tempdir().unwrap();
        let config = ReenactTrainConfig { expression_focus, ..tiny_config(6) };
        let mut trainer = ReenactTrainer::new(config, &source, &target, &device).unwrap();
        trainer.run(&options(dir.path(), STEPS)).unwrap();
        let net = trainer.model().valid();
        let images = trainkit::batch_tensor(&target, &all, &cpu).unwrap();
        let decoded =
            net.decode(net.encode(images.clone(), autoenc::Identity::Target), autoenc::Identity::Target);
        let (d, t): (Vec<f32>, Vec<f32>) =
            (decoded.into_data().iter::<f32>().collect(), images.into_data().iter::<f32>().collect());
        let mean_error = |pixels: &mut dyn Iterator<Item = usize>| {
            let (mut sum, mut n) = (0.0f64, 0usize);
            for p in pixels {
                for i in 0..24 {
                    for c in 0..3 {
                        let k = (i * 3 + c) * plane + p;
                        sum += (d[k] - t[k]).abs() as f64;
                        n += 1;
                    }
                }
            }
            sum / n as f64
        };
        (mean_error(&mut region.iter().copied()), mean_error(&mut (0..plane)))
    };
    let ((plain_region, plain_all), (focused_region, focused_all)) = (errors_after(0.0), errors_after(4.0));
    eprintln!(
        "target reconstruction MAE where the images vary / whole frame: plain {plain_region:.4} / \
         {plain_all:.4}, focused {focused_region:.4} / {focused_all:.4}"
    );
    assert!(focused_region < 0.8 * plain_region, "focused {focused_region} vs plain {plain_region}");
}

#[test]
fn the_random_warp_reaches_the_encoder_only() {
    // The training loss under the warp against its naive definition: the encoder sees each
    // image warped in its own layout (before the source's alignment), and each decoder's output
    // is compared with the unwarped image.
    use autoenc::align::{Alignment, AxisMap};
    use autoenc::Identity;
    use burn::tensor::{Tensor, TensorData};
    let (source, target) = (renders("ada", 6, 1), renders("ben", 6, 2));
    let cpu = trainkit::cpu_device();
    let all: Vec<usize> = (0..6).collect();
    let mut config = ReenactTrainConfig { random_warp: 0.24, ..tiny_config(4) };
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
    let seed = 77;
    let (_, terms) = autoenc::training_losses(&net, s.clone(), t.clone(), &config, None, Some(seed));
    let warp = |x: &Tensor<4>, seed: u64| {
        let mut values: Vec<f32> = x.to_data().iter::<f32>().collect();
        autoenc::warp::warp_batch(&mut values, SIZE, 0.24, 3, seed);
        Tensor::<4>::from_data(TensorData::new(values, x.dims()), &cpu)
    };
    let l1 = |a: Tensor<4>, b: Tensor<4>| -> f32 { (a - b).abs().mean().into_scalar() };
    let naive_s = l1(
        net.decode_aligned(net.encode(warp(&s, seed ^ 0x5), Identity::Source), Identity::Source),
        net.to_network_layout(s.clone(), Identity::Source),
    );
    let naive_t = l1(
        net.decode_aligned(net.encode(warp(&t, seed ^ 0x7), Identity::Target), Identity::Target),
        t.clone(),
    );
    let got: Vec<f32> = terms.iter().map(|x| x.clone().into_scalar()).collect();
    for (name, got, want) in [("source", got[1], naive_s), ("target", got[2], naive_t)] {
        assert!((got - want).abs() <= 1e-6 * want, "{name}: {got} vs naive {want}");
    }
    // And the warp changes what the encoder sees: unwarped, the loss differs by more than the
    // tolerance above (the tiny decoders depend on their codes only weakly this early).
    let (_, unwarped) = autoenc::training_losses(&net, s, t, &config, None, None);
    let plain: f32 = unwarped[0].clone().into_scalar();
    assert!((plain - got[0]).abs() > 4e-6 * plain, "warped {} vs unwarped {plain}", got[0]);
}

#[test]
fn a_checkpoint_from_before_a_setting_existed_resumes() {
    let (source, target) = (renders("ada", 8, 1), renders("ben", 8, 2));
    let dir = tempfile::tempdir().unwrap();
    let device = trainkit::training_device();
    let mut trainer = ReenactTrainer::new(tiny_config(7), &source, &target, &device).unwrap();
    trainer.run(&options(dir.path(), 5)).unwrap();
    // What an older build wrote: no `expression_focus` in the stored configuration.
    let path = dir.path().join("checkpoint.ckpt");
    let rewrite = |edit: &dyn Fn(&mut serde_json::Map<String, serde_json::Value>)| {
        let mut ckpt = trainkit::Checkpoint::read(&path).unwrap();
        edit(ckpt.meta.config["train"].as_object_mut().unwrap());
        ckpt.write(&path).unwrap();
    };
    rewrite(&|train| {
        train.remove("expression_focus");
    });
    let resume = |steps: u64| {
        let mut trainer = ReenactTrainer::new(tiny_config(7), &source, &target, &device).unwrap();
        trainer.run(&LoopOptions { resume: true, ..options(dir.path(), steps) })
    };
    let summary = resume(8).expect("an older checkpoint resumes with the setting's default");
    assert_eq!((summary.start_step, summary.steps), (5, 8));
    // A setting that really differs is still refused, by name.
    rewrite(&|train| {
        train.insert("expression_focus".into(), serde_json::json!(1.5));
    });
    let err = resume(10).expect_err("refused").to_string();
    assert!(err.contains("expression_focus"), "{err}");
}
