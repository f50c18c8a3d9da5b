//! BPNet on renders of a built-in rig: the weight MAE on held-out renders falls well below the
//! predict-the-mean baseline; the injected gradient is exactly the supplied one; bad checkpoints
//! and mismatched rigs are clear errors.

use bpnet::{
    injected_loss, BpNetConfig, BpTrainConfig, BpTrainer, LabelledImages, LossMode, WeightPredictor,
};
use burn::tensor::{Tensor, TensorData};
use std::path::Path;
use trainkit::{ImageSet, LoopOptions, TrainError};

const SIZE: usize = 32;

struct Renders {
    images: Vec<Vec<u8>>,
    weights: Vec<Vec<f32>>,
}

impl ImageSet for Renders {
    fn len(&self) -> usize {
        self.images.len()
    }
    fn size(&self) -> usize {
        SIZE
    }
    fn read_rgb(&self, index: usize) -> Result<Vec<u8>, TrainError> {
        Ok(self.images[index].clone())
    }
}

impl LabelledImages for Renders {
    fn shape_count(&self) -> usize {
        self.weights[0].len()
    }
    fn weights(&self, index: usize) -> Result<Vec<f32>, TrainError> {
        Ok(self.weights[index].clone())
    }
}

fn renders(frames: usize, seed: u64) -> (Renders, Vec<String>) {
    renders_in(frames, seed, None)
}

/// [`renders`] through a crop camera: the `SIZE`² window at `(x, y)` of a `full`² frame.
fn renders_in(frames: usize, seed: u64, crop: Option<(usize, i64, i64)>) -> (Renders, Vec<String>) {
    let built = blendshape::procedural::builtin("ben").unwrap();
    let rig = &built.rig;
    let k = rig.shape_count();
    let poses = built.expression_space().sample_poses(frames, seed);
    let (lo, hi) = rig.bounds();
    let scene = raster::Scene::framing(lo.into(), hi.into(), 0.5);
    let crop = crop.map(|(full, x, y)| raster::Crop { full_width: full, full_height: full, x, y });
    let settings = raster::RenderSettings { crop, ..raster::RenderSettings::new(SIZE, SIZE) };
    let mut renderer = raster::Renderer::new();
    let mut images = Vec::new();
    for f in 0..frames {
        let positions = rig.evaluate(&poses[f * k..(f + 1) * k]).unwrap();
        let frame =
            renderer.render(&raster::Mesh::new(&positions, rig.triangles()), &scene, &settings).unwrap();
        images.push(frame.rgb8());
    }
    let weights = poses.chunks(k).map(<[f32]>::to_vec).collect();
    (Renders { images, weights }, rig.shape_names().map(str::to_string).collect())
}

fn tiny(shapes: Vec<String>) -> BpTrainConfig {
    let mut config = BpTrainConfig::new(shapes.clone());
    config.network = BpNetConfig {
        image_size: SIZE,
        channels: vec![16, 32, 64],
        hidden: 64,
        outputs: shapes.len(),
        leaky_slope: 0.05,
        patch_size: None,
    };
    config.mode = LossMode::Weights;
    config.batch = 16;
    config.learning_rate = 2e-3;
    config.seed = 4;
    config
}

fn mae(a: &[Vec<f32>], b: &[Vec<f32>]) -> f64 {
    let n: usize = a.iter().map(Vec::len).sum();
    a.iter().zip(b).flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs() as f64)).sum::<f64>()
        / n as f64
}

#[test]
fn held_out_weight_error_falls_well_below_the_mean_baseline() {
    let (train, shapes) = renders(1000, 1);
    let (test, _) = renders(60, 2);
    let dir = tempfile::tempdir().unwrap();
    let device = trainkit::training_device();
    let mut trainer = BpTrainer::new(tiny(shapes.clone()), &train, None, &device).unwrap();
    let summary = trainer
        .run(&LoopOptions { checkpoint_every: 0, sample_every: 0, ..LoopOptions::new(dir.path(), 2000) })
        .unwrap();
    eprintln!("train L_w: first {:?} last {:?}", summary.first_losses, summary.last_losses);

    let k = shapes.len();
    let mean: Vec<f32> = (0..k)
        .map(|j| train.weights.iter().map(|w| w[j]).sum::<f32>() / train.weights.len() as f32)
        .collect();
    let baseline = mae(&vec![mean.clone(); test.weights.len()], &test.weights);
    let predictor =
        WeightPredictor::load(&dir.path().join("checkpoint.ckpt"), &trainkit::cpu_device()).unwrap();
    predictor.check_shapes(shapes.iter().map(String::as_str), Path::new("x")).unwrap();
    let predicted = predictor.predict_rgb(&test.images, None).unwrap();
    let ours = mae(&predicted, &test.weights);
    // The library's held-out report agrees with this test's own arithmetic.
    let report = bpnet::held_out(&predictor, &test, None, &mean).unwrap();
    assert_eq!(report.images, test.weights.len());
    assert!((report.mae - ours).abs() < 1e-5, "{} vs {ours}", report.mae);
    assert!((report.mean_mae - baseline).abs() < 1e-5, "{} vs {baseline}", report.mean_mae);
    assert!(report.shapes_learned(0.8) >= 1, "{report:?}");
    eprintln!("held-out weight MAE: BPNet {ours:.4}, predict-the-mean {baseline:.4}");
    let column = |v: &[Vec<f32>], j: usize| v.iter().map(|w| vec![w[j]]).collect::<Vec<_>>();
    let means = vec![mean.clone(); test.weights.len()];
    for (j, name) in shapes.iter().enumerate() {
        eprintln!(
            "  {name:>14} BPNet {:.3}, mean {:.3}",
            mae(&column(&predicted, j), &column(&test.weights, j)),
            mae(&column(&means, j), &column(&test.weights, j))
        );
    }
    // At 32² most shapes move a pixel or two; the jaw is the one every run must get.
    let jaw = shapes.iter().position(|s| s == "jawOpen").unwrap();
    let (ours_jaw, mean_jaw) = (
        mae(&column(&predicted, jaw), &column(&test.weights, jaw)),
        mae(&column(&means, jaw), &column(&test.weights, jaw)),
    );
    assert!(ours_jaw < 0.25 * mean_jaw, "jawOpen: BPNet {ours_jaw} vs mean {mean_jaw}");
    assert!(ours < 0.7 * baseline, "BPNet {ours} vs mean baseline {baseline}");
    assert!(dir.path().join("samples/step-0002000.png").exists());
}

#[test]
fn the_injected_gradient_is_exactly_the_supplied_one() {
    let device = trainkit::training_device();
    let w = Tensor::<2>::from_data(TensorData::new(vec![0.2f32, 0.7, 0.1, 0.9, 0.5, 0.3], [2, 3]), &device)
        .require_grad();
    let g = vec![1.5f32, -0.25, 3.0, 0.0, -7.0, 0.125];
    let surrogate = injected_loss(w.clone(), Tensor::from_data(TensorData::new(g.clone(), [2, 3]), &device));
    let grads = surrogate.backward();
    let got: Vec<f32> = w.grad(&grads).unwrap().into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
    assert_eq!(got, g);
}

#[test]
fn checkpoints_name_the_rig_they_fit() {
    let (train, shapes) = renders(10, 3);
    let dir = tempfile::tempdir().unwrap();
    let device = trainkit::training_device();
    BpTrainer::new(tiny(shapes.clone()), &train, None, &device)
        .unwrap()
        .run(&LoopOptions::new(dir.path(), 2))
        .unwrap();
    let ckpt = dir.path().join("checkpoint.ckpt");
    let predictor = WeightPredictor::load(&ckpt, &trainkit::cpu_device()).unwrap();
    let err = predictor.check_shapes(shapes[1..].iter().map(String::as_str), &ckpt).unwrap_err().to_string();
    assert!(err.contains("predicts 20 weights, the rig has 19 shapes"), "{err}");
    let mut renamed = shapes.clone();
    renamed[3] = "somethingElse".into();
    let err = predictor.check_shapes(renamed.iter().map(String::as_str), &ckpt).unwrap_err().to_string();
    assert!(err.contains("output 3") && err.contains("somethingElse"), "{err}");

    // Resuming with a rig of another shape count is refused before anything is touched.
    let mut fewer = train;
    for w in &mut fewer.weights {
        w.pop();
    }
    let err = BpTrainer::new(tiny(shapes[..19].to_vec()), &fewer, None, &device)
        .unwrap()
        .run(&LoopOptions { resume: true, ..LoopOptions::new(dir.path(), 4) })
        .unwrap_err()
        .to_string();
    assert!(err.contains("outputs: checkpoint 20, this run 19"), "{err}");
    // A ReenactNet checkpoint is not a BPNet.
    let bad = dir.path().join("other.ckpt");
    let mut other = trainkit::Checkpoint::read(&ckpt).unwrap();
    other.meta.kind = "reenactnet".into();
    other.write(&bad).unwrap();
    let err = WeightPredictor::load(&bad, &trainkit::cpu_device()).unwrap_err().to_string();
    assert!(err.contains("expected bpnet"), "{err}");
    // A configuration that declares a network its own record cannot hold (a 32² network with a
    // hidden layer of 10⁶, within the size limits: gigabytes) is refused before it is built.
    let mut huge = trainkit::Checkpoint::read(&ckpt).unwrap();
    huge.meta.config["train"]["network"]["hidden"] = serde_json::json!(1_000_000);
    huge.write(&bad).unwrap();
    let err = WeightPredictor::load(&bad, &trainkit::cpu_device()).unwrap_err().to_string();
    assert!(err.contains("cannot hold them") && err.contains("other.ckpt"), "{err}");
    // Rendering modes need a provider.
    let mut config = tiny(shapes[..19].to_vec());
    config.mode = LossMode::Both;
    let err = BpTrainer::new(config, &fewer, None, &device).err().unwrap().to_string();
    assert!(err.contains("needs a rendering loss"), "{err}");
}

#[test]
fn a_patch_tower_reads_what_the_whole_image_does_not_show() {
    // The whole images are blank: whatever the network learns comes through the patch tower,
    // which reads the lower middle of each frame at twice the pixels.
    let (patches, shapes) = renders_in(800, 1, Some((2 * SIZE, SIZE as i64 / 2, SIZE as i64)));
    let (test_patches, _) = renders_in(100, 99, Some((2 * SIZE, SIZE as i64 / 2, SIZE as i64)));
    let blank = |r: &Renders| Renders {
        images: vec![vec![128u8; 3 * SIZE * SIZE]; r.images.len()],
        weights: r.weights.clone(),
    };
    let (train, test) = (blank(&patches), blank(&test_patches));
    let mut config = tiny(shapes.clone());
    config.network.patch_size = Some(SIZE);
    let device = trainkit::training_device();
    let with = bpnet::Patches { images: &patches, rendering: None };
    let dir = tempfile::tempdir().unwrap();
    BpTrainer::with_patches(config.clone(), &train, None, with, &device)
        .unwrap()
        .run(&LoopOptions::new(dir.path(), 1200))
        .unwrap();
    let predictor =
        WeightPredictor::load(&dir.path().join("checkpoint.ckpt"), &trainkit::cpu_device()).unwrap();
    assert_eq!(predictor.patch_size(), Some(SIZE));
    let mean = bpnet::mean_weights(&train).unwrap();
    let report = bpnet::held_out(&predictor, &test, Some(&test_patches), &mean).unwrap();
    let predicted = predictor.predict_rgb(&test.images, Some(&test_patches.images)).unwrap();
    assert!((mae(&predicted, &test.weights) - report.mae).abs() < 1e-6, "held_out reads the patches too");
    eprintln!("held-out MAE through the patch alone {:.4}, mean pose {:.4}", report.mae, report.mean_mae);
    assert!(report.mae < 0.7 * report.mean_mae, "{} vs {}", report.mae, report.mean_mae);

    // Patches where none are read, none where they are, and another frame's patches: refused.
    let err = predictor.predict_rgb(&test.images, None).unwrap_err().to_string();
    assert!(err.contains("reads a 32² patch beside each image"), "{err}");
    let err =
        predictor.predict_rgb(&test.images[..3], Some(&test_patches.images[..2])).unwrap_err().to_string();
    assert!(err.contains("2 patches for 3 images"), "{err}");
    let err = BpTrainer::new(config.clone(), &train, None, &device).err().unwrap().to_string();
    assert!(err.contains("reads 32² patches and none were given"), "{err}");
    let other = bpnet::Patches { images: &test_patches, rendering: None };
    let err =
        BpTrainer::with_patches(config.clone(), &train, None, other, &device).err().unwrap().to_string();
    assert!(err.contains("100 patches") && err.contains("800 images"), "{err}");
    let few = Renders { images: train.images[..100].to_vec(), weights: train.weights[..100].to_vec() };
    let err = BpTrainer::with_patches(config.clone(), &few, None, other, &device).err().unwrap().to_string();
    assert!(err.contains("patch 0's weights are not image 0's"), "{err}");
    let mut whole_only = tiny(shapes);
    whole_only.network.patch_size = None;
    let err = BpTrainer::with_patches(whole_only, &train, None, with, &device).err().unwrap().to_string();
    assert!(err.contains("without a patch tower"), "{err}");
}

#[test]
fn the_vertex_loss_needs_a_valid_shape_metric() {
    let (train, shapes) = renders(8, 1);
    let device = trainkit::training_device();
    let k = shapes.len();
    let config = BpTrainConfig { weight_loss: bpnet::WeightLoss::Vertex, ..tiny(shapes) };
    let dir = tempfile::tempdir().unwrap();
    let options = LoopOptions { checkpoint_every: 0, sample_every: 0, ..LoopOptions::new(dir.path(), 2) };
    let mut bare = BpTrainer::new(config.clone(), &train, None, &device).unwrap();
    assert!(matches!(bare.run(&options), Err(TrainError::Config(m)) if m.contains("shape metric")));
    let identity: Vec<f32> = (0..k * k).map(|i| if i % (k + 1) == 0 { 1.0 } else { 0.0 }).collect();
    let mut asymmetric = identity.clone();
    asymmetric[1] = 0.5;
    let mut zero_diagonal = identity.clone();
    zero_diagonal[0] = 0.0;
    for bad in [identity[1..].to_vec(), asymmetric, zero_diagonal, vec![f32::NAN; k * k]] {
        let trainer = BpTrainer::new(config.clone(), &train, None, &device).unwrap();
        assert!(matches!(trainer.with_shape_metric(&bad), Err(TrainError::Config(_))));
    }
    let mut trainer =
        BpTrainer::new(config, &train, None, &device).unwrap().with_shape_metric(&identity).unwrap();
    let summary = trainer.run(&options).unwrap();
    assert!(summary.last_losses[1].is_finite() && summary.last_losses[1] > 0.0, "{summary:?}");
}
