//! Evaluation `V(w)` and its adjoint on the real rigs (when `../shared/data` is present) and on
//! the built-in `ada`, beside a memory-traffic floor: one streaming read of every stored delta.
//!
//! `cargo bench -p blendshape --bench evaluate`

use blendshape::{Delta, Manifest, Rig, Shape};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use std::path::Path;

fn rigs() -> Vec<Rig> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut rigs = vec![blendshape::procedural::builtin("ada").unwrap().rig];
    for manifest in ["ict-face.toml", "makehuman-arkit.toml"] {
        match Manifest::load(&root.join("rigs").join(manifest)) {
            Ok(rig) => rigs.push(rig),
            Err(e) => eprintln!("skipping {manifest}: {e}"),
        }
    }
    rigs
}

/// Reads every stored offset once: the bandwidth floor of any evaluation.
fn stream_deltas(rig: &Rig) -> f32 {
    rig.shapes()
        .iter()
        .map(|shape| match &shape.delta {
            Delta::Dense(d) => blendshape::kernels::sum(d.as_flattened()),
            Delta::Sparse { offsets, .. } => blendshape::kernels::sum(offsets.as_flattened()),
        })
        .sum()
}

fn bench(c: &mut Criterion) {
    for rig in rigs() {
        let k = rig.shape_count();
        let weights: Vec<f32> = (0..k).map(|i| 0.05 + 0.9 * ((i * 37 % 101) as f32 / 101.0)).collect();
        let grad: Vec<[f32; 3]> =
            (0..rig.vertex_count()).map(|i| [(i % 7) as f32 * 0.1, 0.2, -0.1]).collect();
        let mut out = vec![[0.0f32; 3]; rig.vertex_count()];
        let mut gw = vec![0.0f32; k];
        let dense = rig.to_dense_storage();
        let name = format!(
            "{} ({} v, {} shapes, {} dense)",
            rig.name(),
            rig.vertex_count(),
            k,
            rig.dense_shape_count()
        );
        let mut group = c.benchmark_group(name);
        group.bench_function("evaluate", |b| {
            b.iter(|| rig.evaluate_into(black_box(&weights), &mut out).unwrap())
        });
        group.bench_function("evaluate (all dense)", |b| {
            b.iter(|| dense.evaluate_into(black_box(&weights), &mut out).unwrap())
        });
        group.bench_function("adjoint", |b| b.iter(|| rig.adjoint_into(black_box(&grad), &mut gw).unwrap()));
        // 16 frames: one batch call (vertex-blocked) vs 16 single-frame calls, one thread.
        let batch: Vec<f32> =
            (0..16).flat_map(|f| weights.iter().map(move |w| w * (0.5 + f as f32 / 32.0))).collect();
        let mut batch_out = vec![[0.0f32; 3]; 16 * rig.vertex_count()];
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        group.bench_function("16 frames, evaluate_batch_into", |b| {
            b.iter(|| pool.install(|| rig.evaluate_batch_into(black_box(&batch), &mut batch_out).unwrap()))
        });
        group.bench_function("16 frames, 16 × evaluate_into", |b| {
            b.iter(|| {
                for (w, o) in batch.chunks(k).zip(batch_out.chunks_mut(rig.vertex_count())) {
                    rig.evaluate_into(black_box(w), o).unwrap();
                }
            })
        });
        group.bench_function("floor: stream stored deltas", |b| b.iter(|| stream_deltas(black_box(&rig))));
        group.bench_function("floor: stream dense deltas", |b| b.iter(|| stream_deltas(black_box(&dense))));
        group.finish();
    }
}

/// Where sparse storage stops paying: one 10k-vertex rig whose 16 shapes each move a fraction
/// of the vertices (in runs, as face regions do), stored dense vs sparse.
fn crossover(c: &mut Criterion) {
    let n = 10_000;
    let mut group = c.benchmark_group("storage crossover (10k v, 16 shapes)");
    for percent in [5usize, 10, 20, 33, 50] {
        let shapes = |sparse: bool| -> Vec<Shape> {
            (0..16)
                .map(|s| {
                    let offsets: Vec<[f32; 3]> = (0..n)
                        .map(|i| if (i * 7 + s * 1000) % 100 < percent { [0.1, 0.2, 0.3] } else { [0.0; 3] })
                        .collect();
                    let delta = if sparse { Delta::sparse(&offsets) } else { Delta::Dense(offsets) };
                    Shape { name: format!("s{s}"), delta }
                })
                .collect()
        };
        let weights = vec![0.5f32; 16];
        let mut out = vec![[0.0f32; 3]; n];
        for (label, sparse) in [("dense", false), ("sparse", true)] {
            let rig = Rig::new("x", vec![[0.0; 3]; n], vec![], shapes(sparse)).unwrap();
            group.bench_function(format!("{percent}% moved, {label}"), |b| {
                b.iter(|| rig.evaluate_into(black_box(&weights), &mut out).unwrap())
            });
        }
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(60).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = bench, crossover
}
criterion_main!(benches);
