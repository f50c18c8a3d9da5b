//! BPNet inference per image at 64² (batch 1 and 64) and one `L_w` training step (batch 5 and
//! the recipe's 16), each on the network's own layers (`trainkit::layers`) and on burn's
//! `Conv2d` / `Linear` (`…_burn_layers`), side by side in one run. The step with the rendering
//! loss needs the renderer and lives in `cli`'s benches.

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
        group.bench_function(format!("64_batch{batch}"), |b| {
            b.iter(|| net.forward(x.clone(), None).into_data())
        });
        group.bench_function(format!("64_batch{batch}_burn_layers"), |b| {
            b.iter(|| {
                burn::tensor::activation::sigmoid(net.forward_logits_with_burn_layers(x.clone(), None))
                    .into_data()
            })
        });
    }
    group.finish();
}

fn weight_step(c: &mut Criterion) {
    let device = trainkit::training_device();
    for batch in [5usize, 16] {
        for burn_layers in [false, true] {
            let mut net = Some(BpNet::new(&BpNetConfig::new(52), 0, &device).unwrap());
            let mut optim = trainkit::fused_adam();
            let x = Tensor::<4>::random([batch, 3, 64, 64], Distribution::Uniform(0.0, 1.0), &device);
            let w = Tensor::<2>::random([batch, 52], Distribution::Uniform(0.0, 1.0), &device);
            let suffix = if burn_layers { "_burn_layers" } else { "" };
            c.bench_function(&format!("bpnet_train_step_lw/64_batch{batch}{suffix}"), |b| {
                b.iter(|| {
                    let model = net.take().unwrap();
                    let predicted = if burn_layers {
                        burn::tensor::activation::sigmoid(
                            model.forward_logits_with_burn_layers(x.clone(), None),
                        )
                    } else {
                        model.forward(x.clone(), None)
                    };
                    let loss = WeightLoss::SmoothL1 { beta: 0.05 }.of(predicted, w.clone(), None).unwrap();
                    let grads = GradientsParams::from_grads(loss.backward(), &model);
                    let model = optim.step(3e-4, model, grads);
                    let _ = model.forward(x.clone().narrow(0, 0, 1), None).into_data();
                    net = Some(model);
                })
            });
        }
    }
}

criterion_group!(benches, inference, weight_step);
criterion_main!(benches);
