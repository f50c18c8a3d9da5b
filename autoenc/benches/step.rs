//! One ReenactNet training step (16 source + 16 target images, L1, backward, Adam) at 64² and
//! 128², the 64² step with a 64² patch branch (each image's patch too), and inference per image
//! at 64². `cargo xtask bench-reenact` runs this next to the same networks in PyTorch and prints
//! the ratios.

use autoenc::{
    reconstruction_loss, training_losses, Identity, ReenactNet, ReenactNetConfig, ReenactTrainConfig,
};
use burn::optim::GradientsParams;
use burn::tensor::{Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use std::time::Duration;

// As the `faceretarget` binary: training allocates and frees large tensors every step, which
// glibc's malloc turns into mmap/munmap, page faults and TLB shootdowns.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn train_step(c: &mut Criterion) {
    // As the binary does (before any worker thread exists).
    trainkit::retain_freed_memory();
    let mut group = c.benchmark_group("reenactnet_train_step");
    group.sample_size(10).measurement_time(Duration::from_secs(15)).warm_up_time(Duration::from_secs(3));
    for size in [64, 128] {
        let device = trainkit::training_device();
        let mut net = Some(ReenactNet::new(&ReenactNetConfig::with_size(size), 0, &device).unwrap());
        let mut optim = trainkit::fused_adam();
        let source = Tensor::<4>::random([16, 3, size, size], Distribution::Uniform(0.0, 1.0), &device);
        let target = Tensor::<4>::random([16, 3, size, size], Distribution::Uniform(0.0, 1.0), &device);
        group.bench_function(format!("{size}"), |b| {
            b.iter(|| {
                let model = net.take().unwrap();
                let [loss, ..] = reconstruction_loss(&model, source.clone(), target.clone());
                let grads = loss.backward();
                let value = loss.into_scalar::<f32>();
                let grads = GradientsParams::from_grads(grads, &model);
                let model = optim.step(3e-4, model, grads);
                // Execution is lazy: read a parameter so the update has run before the timer stops.
                let _ = model.encode(source.clone().narrow(0, 0, 1), Identity::Source).into_data();
                net = Some(model);
                value
            })
        });
    }
    // The patch branch: two more decoders, their 64² patches against 16 + 16 patch images.
    let device = trainkit::training_device();
    let config = ReenactTrainConfig {
        network: ReenactNetConfig { patch_size: Some(64), ..ReenactNetConfig::with_size(64) },
        ..ReenactTrainConfig::default()
    };
    let mut net = Some(ReenactNet::new(&config.network, 0, &device).unwrap());
    let mut optim = trainkit::fused_adam();
    let image = || Tensor::<4>::random([16, 3, 64, 64], Distribution::Uniform(0.0, 1.0), &device);
    let (source, target, patch_s, patch_t) = (image(), image(), image(), image());
    group.bench_function("64_patch64", |b| {
        b.iter(|| {
            let model = net.take().unwrap();
            let patches = Some([patch_s.clone(), patch_t.clone()]);
            let (loss, _) = training_losses(&model, source.clone(), target.clone(), patches);
            let grads = loss.backward();
            let value = loss.into_scalar::<f32>();
            let grads = GradientsParams::from_grads(grads, &model);
            let model = optim.step(3e-4, model, grads);
            let _ = model.encode(source.clone().narrow(0, 0, 1), Identity::Source).into_data();
            net = Some(model);
            value
        })
    });
    group.finish();
}

fn inference(c: &mut Criterion) {
    let mut group = c.benchmark_group("reenactnet_inference");
    group.sample_size(20).measurement_time(Duration::from_secs(8));
    let device = trainkit::cpu_device();
    let net = ReenactNet::new(&ReenactNetConfig::default(), 0, &device).unwrap();
    for batch in [1usize, 16] {
        let x = Tensor::<4>::random([batch, 3, 64, 64], Distribution::Uniform(0.0, 1.0), &device);
        group.bench_function(format!("64_batch{batch}"), |b| b.iter(|| net.reenact(x.clone()).into_data()));
    }
    group.finish();
}

criterion_group!(benches, train_step, inference);
criterion_main!(benches);
