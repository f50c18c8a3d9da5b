//! BPNet inference per image at 64² (batch 1 and 64) and one `L_w` training step (batch 5).
//! The step with the rendering loss needs the renderer and lives in `cli`'s benches.

use bpnet::{BpNet, BpNetConfig, WeightLoss};
use burn::optim::GradientsParams;
use burn::tensor::{Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn inference(c: &mut Criterion) {
    let mut group = c.benchmark_group("bpnet_inference");
    let device = trainkit::cpu_device();
    let net = BpNet::new(&BpNetConfig::new(52), 0, &device).unwrap();
    for batch in [1usize, 64] {
        let x = Tensor::<4>::random([batch, 3, 64, 64], Distribution::Uniform(0.0, 1.0), &device);
        group.throughput(Throughput::Elements(batch as u64));
        group.bench_function(format!("64_batch{batch}"), |b| b.iter(|| net.forward(x.clone()).into_data()));
    }
    group.finish();
}

fn weight_step(c: &mut Criterion) {
    let device = trainkit::training_device();
    let mut net = Some(BpNet::new(&BpNetConfig::new(52), 0, &device).unwrap());
    let mut optim = trainkit::fused_adam();
    let x = Tensor::<4>::random([5, 3, 64, 64], Distribution::Uniform(0.0, 1.0), &device);
    let w = Tensor::<2>::random([5, 52], Distribution::Uniform(0.0, 1.0), &device);
    c.bench_function("bpnet_train_step_lw/64_batch5", |b| {
        b.iter(|| {
            let model = net.take().unwrap();
            let loss = WeightLoss::SmoothL1 { beta: 0.05 }.apply(model.forward(x.clone()) - w.clone());
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            let model = optim.step(3e-4, model, grads);
            let _ = model.forward(x.clone().narrow(0, 0, 1)).into_data();
            net = Some(model);
        })
    });
}

criterion_group!(benches, inference, weight_step);
criterion_main!(benches);
