//! One BPNet training step (the demo scale: batch 16, 64²) with `L_w` only and with `L_w + L_r`, where `L_r`
//! renders each sample, runs the raster backward and the rig adjoint (in parallel over the
//! batch). The goal: the rendering loss adds ≤ 50% to a step.

use bpnet::{BpTrainer, LossMode};
use criterion::{criterion_group, criterion_main, Criterion};
use retarget::dataset::{build, Dataset, DatasetSpec, FrameSource};
use retarget::recipe::Recipe;
use retarget::render_loss::RasterRenderingLoss;
use retarget::view::View;
use trainkit::Trainable;

fn step(c: &mut Criterion) {
    let mut group = c.benchmark_group("bpnet_train_step_64_batch16");
    group.sample_size(20);
    for rig_name in ["ben", "ada"] {
        let built = blendshape::procedural::builtin(rig_name).unwrap();
        let dir = std::env::temp_dir().join(format!("faceretarget-bench-{rig_name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let spec =
            DatasetSpec { frames: 64, seed: 3, view: View::new(64, true).with_jitter(Default::default()) };
        build(&built.rig, &FrameSource::Sampled(built.expression_space()), &spec, &dir, None, |_, _| {})
            .unwrap();
        let data = Dataset::open(&dir).unwrap();
        let provider = RasterRenderingLoss::new(&built.rig, &data).unwrap();
        let device = trainkit::training_device();
        for mode in [LossMode::Weights, LossMode::Both] {
            let config = bpnet::BpTrainConfig { mode, seed: 0, ..Recipe::demo().bpnet_config(&built.rig) };
            let mut trainer = BpTrainer::new(config, &data, Some(&provider), &device).unwrap();
            let mut s = 0u64;
            group.bench_function(format!("{rig_name}/{}", mode.name()), |b| {
                b.iter(|| {
                    s += 1;
                    trainer.train_step(s).unwrap()
                })
            });
        }
        let _ = std::fs::remove_dir_all(dir);
    }
    group.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
