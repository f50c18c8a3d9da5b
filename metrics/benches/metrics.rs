//! MAE, PSNR and SSIM (each preset) on RGB images at 128² and 256².
//!
//! `cargo bench -p metrics --bench metrics`

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use metrics::{mae, psnr, ssim, Image, SsimConfig};

fn bench(c: &mut Criterion) {
    for size in [128usize, 256] {
        let n = size * size * 3;
        let a: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1009) as f32 / 1009.0).collect();
        let b: Vec<f32> =
            a.iter().enumerate().map(|(i, v)| (v + ((i * 31) % 7) as f32 * 0.01).min(1.0)).collect();
        let (ia, ib) = (Image::new(&a, size, size, 3).unwrap(), Image::new(&b, size, size, 3).unwrap());
        let mut group = c.benchmark_group(format!("{size}x{size} RGB"));
        group.bench_function("mae", |bench| bench.iter(|| mae(black_box(&ia), &ib, None).unwrap()));
        group.bench_function("psnr", |bench| bench.iter(|| psnr(black_box(&ia), &ib, 1.0, None).unwrap()));
        for config in [SsimConfig::wang2004(1.0), SsimConfig::scikit_image(1.0)] {
            group.bench_function(format!("ssim {}", config.name), |bench| {
                bench.iter(|| ssim(black_box(&ia), &ib, &config, None).unwrap())
            });
        }
        group.finish();
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(40).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
