//! SSIM as a differentiable loss on `[B, C, H, W]` tensors.
//!
//! The definition is Wang et al. 2004's (`metrics::SsimConfig::wang2004`): 11-tap Gaussian
//! window, σ = 1.5, K1 = 0.01, K2 = 0.03, population statistics, valid filtering, the mean over
//! the map, the channels and the batch. The Gaussian is separable, so each of the five local
//! statistics is two small matrix products (rows, then columns), which autodiff differentiates
//! like any other product.

use burn::tensor::{Device, Tensor, TensorData};

/// Taps of the window: the smallest image side SSIM takes.
pub const WINDOW: usize = 11;
const TAPS: usize = WINDOW;
/// Its standard deviation, pixels.
const SIGMA: f64 = 1.5;

/// The `[n, n − TAPS + 1]` matrix of a valid 1-D Gaussian filter: column `j` holds the taps at
/// rows `j .. j + TAPS`.
fn filter_matrix(n: usize, device: &Device) -> Tensor<2> {
    let raw: Vec<f64> =
        (0..TAPS).map(|i| (-((i as f64 - 5.0).powi(2)) / (2.0 * SIGMA * SIGMA)).exp()).collect();
    let sum: f64 = raw.iter().sum();
    let out = n + 1 - TAPS;
    let mut m = vec![0f32; n * out];
    for j in 0..out {
        for (i, t) in raw.iter().enumerate() {
            m[(j + i) * out + j] = (t / sum) as f32;
        }
    }
    Tensor::from_data(TensorData::new(m, [n, out]), device)
}

/// Valid Gaussian filtering of every `[H, W]` plane of `x` (`[N, H, W]` → `[N, H − 10, W − 10]`).
fn blur(x: Tensor<3>, rows: &Tensor<2>, columns: &Tensor<2>) -> Tensor<3> {
    let [n, h, w] = x.dims();
    let (h2, w2) = (h + 1 - TAPS, w + 1 - TAPS);
    let x = x.reshape([n * h, w]).matmul(columns.clone()).reshape([n, h, w2]);
    let x = x.swap_dims(1, 2).reshape([n * w2, h]).matmul(rows.clone()).reshape([n, w2, h2]);
    x.swap_dims(1, 2)
}

/// Mean SSIM of `a` against `b` (`[B, C, H, W]`, values in [0, `data_range`], H and W ≥ 11).
pub fn ssim(a: Tensor<4>, b: Tensor<4>, data_range: f64) -> Tensor<1> {
    let [batch, channels, h, w] = a.dims();
    assert!(h >= TAPS && w >= TAPS, "SSIM needs images of at least {TAPS}×{TAPS}, got {h}×{w}");
    let device = a.device();
    let (rows, columns) = (filter_matrix(h, &device), filter_matrix(w, &device));
    let planes = |t: Tensor<4>| t.reshape([batch * channels, h, w]);
    let (a, b) = (planes(a), planes(b));
    let mu_a = blur(a.clone(), &rows, &columns);
    let mu_b = blur(b.clone(), &rows, &columns);
    let var_a = blur(a.clone() * a.clone(), &rows, &columns) - mu_a.clone() * mu_a.clone();
    let var_b = blur(b.clone() * b.clone(), &rows, &columns) - mu_b.clone() * mu_b.clone();
    let cov = blur(a * b, &rows, &columns) - mu_a.clone() * mu_b.clone();
    let c1 = (0.01 * data_range).powi(2);
    let c2 = (0.03 * data_range).powi(2);
    let numerator = (mu_a.clone() * mu_b.clone() * 2.0 + c1) * (cov * 2.0 + c2);
    let denominator = (mu_a.clone() * mu_a + mu_b.clone() * mu_b + c1) * (var_a + var_b + c2);
    (numerator / denominator).mean()
}

/// The structural dissimilarity `(1 − SSIM) / 2` of [`ssim`], a loss in [0, 1].
pub fn dssim(a: Tensor<4>, b: Tensor<4>, data_range: f64) -> Tensor<1> {
    (ssim(a, b, data_range).neg() + 1.0) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_images(seed: u64, dims: [usize; 4]) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n = dims.iter().product();
        // Smooth-ish content plus noise, so the statistics are not all the same.
        (0..n)
            .map(|i| (((i % 17) as f32 / 17.0) * 0.6 + rng.random_range(0.0f32..0.4)).clamp(0.0, 1.0))
            .collect()
    }

    #[test]
    fn matches_the_metrics_crate_and_is_one_on_equal_images() {
        let device = crate::cpu_device();
        let dims = [2, 3, 24, 20];
        let (a, b) = (random_images(1, dims), random_images(2, dims));
        let tensor = |v: &Vec<f32>| Tensor::<4>::from_data(TensorData::new(v.clone(), dims), &device);
        let ours = ssim(tensor(&a), tensor(&b), 1.0).into_scalar::<f32>() as f64;
        // The metrics crate's Wang 2004 SSIM (checked against reference fixtures) per image of
        // interleaved channels, averaged over the batch.
        let plane = 24 * 20;
        let reference: f64 = (0..2)
            .map(|i| {
                let interleave = |v: &Vec<f32>| -> Vec<f32> {
                    (0..plane)
                        .flat_map(|p| (0..3).map(move |c| (i, c, p)))
                        .map(|(i, c, p)| v[(i * 3 + c) * plane + p])
                        .collect()
                };
                let (x, y) = (interleave(&a), interleave(&b));
                let (x, y) = (
                    metrics::Image::new(&x, 20, 24, 3).unwrap(),
                    metrics::Image::new(&y, 20, 24, 3).unwrap(),
                );
                metrics::ssim(&x, &y, &metrics::SsimConfig::wang2004(1.0), None).unwrap()
            })
            .sum::<f64>()
            / 2.0;
        assert!((ours - reference).abs() < 1e-4, "ours {ours}, metrics {reference}");
        assert!(reference < 0.9, "the pair should not be near-identical: {reference}");
        let same = ssim(tensor(&a), tensor(&a), 1.0).into_scalar::<f32>();
        assert!((same - 1.0).abs() < 1e-5, "{same}");
        assert!(dssim(tensor(&a), tensor(&a), 1.0).into_scalar::<f32>().abs() < 1e-5);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let device = crate::training_device();
        let dims = [1, 1, 14, 13];
        let (a, b) = (random_images(3, dims), random_images(4, dims));
        let value = |a: &Vec<f32>| {
            let t = Tensor::<4>::from_data(TensorData::new(a.clone(), dims), &crate::cpu_device());
            let u = Tensor::<4>::from_data(TensorData::new(b.clone(), dims), &crate::cpu_device());
            dssim(t, u, 1.0).into_scalar::<f32>() as f64
        };
        let x = Tensor::<4>::from_data(TensorData::new(a.clone(), dims), &device).require_grad();
        let y = Tensor::<4>::from_data(TensorData::new(b.clone(), dims), &device);
        let grads = dssim(x.clone(), y, 1.0).backward();
        let grad: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        for &i in &[0usize, 20, 57, 90, 181] {
            let h = 1e-2f32;
            let (mut up, mut down) = (a.clone(), a.clone());
            up[i] += h;
            down[i] -= h;
            let fd = (value(&up) - value(&down)) / (2.0 * h as f64);
            assert!(
                (grad[i] as f64 - fd).abs() < 2e-3 * fd.abs().max(1e-2),
                "pixel {i}: {} vs {fd}",
                grad[i]
            );
        }
    }
}
