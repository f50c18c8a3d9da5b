//! The streaming kernels of evaluation and its adjoint, compiled twice: for the baseline target
//! and with AVX2 + FMA, picked at run time, so a portable binary still runs at the machine's
//! memory bandwidth instead of being bound by SSE2 add latency.

/// `out[i] += Σ_j w[j] · d[j][i]` over four shapes.
pub fn axpy4(out: &mut [f32], w: [f32; 4], d: [&[f32]; 4]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports the features this function is compiled for.
        return unsafe { axpy4_avx2(out, w, d) };
    }
    axpy4_body(out, w, d)
}

/// `out[i] += w · d[i]`.
pub fn axpy(out: &mut [f32], w: f32, d: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: as above.
        return unsafe { axpy_avx2(out, w, d) };
    }
    axpy_body(out, w, d)
}

/// `Σ a[i] · b[i]`, with independent partial sums (the order is fixed, so results are
/// deterministic for a given CPU feature set).
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: as above.
        return unsafe { dot_avx2(a, b) };
    }
    dot_body(a, b)
}

/// `Σ a[i]`, the same way: the bandwidth floor benches compare against.
pub fn sum(a: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: as above.
        return unsafe { sum_avx2(a) };
    }
    sum_body(a)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn axpy4_avx2(out: &mut [f32], w: [f32; 4], d: [&[f32]; 4]) {
    axpy4_body(out, w, d)
}
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn axpy_avx2(out: &mut [f32], w: f32, d: &[f32]) {
    axpy_body(out, w, d)
}
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_body(a, b)
}
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn sum_avx2(a: &[f32]) -> f32 {
    sum_body(a)
}

#[inline(always)]
fn axpy4_body(out: &mut [f32], w: [f32; 4], d: [&[f32]; 4]) {
    let n = out.len().min(d[0].len()).min(d[1].len()).min(d[2].len()).min(d[3].len());
    let (out, a, b, c, e) = (&mut out[..n], &d[0][..n], &d[1][..n], &d[2][..n], &d[3][..n]);
    for i in 0..n {
        out[i] += w[0] * a[i] + w[1] * b[i] + w[2] * c[i] + w[3] * e[i];
    }
}

#[inline(always)]
fn axpy_body(out: &mut [f32], w: f32, d: &[f32]) {
    for (o, x) in out.iter_mut().zip(d) {
        *o += w * x;
    }
}

/// Lanes of partial sums: 64 covers eight 8-wide registers, enough to hide add latency.
const LANES: usize = 64;

#[inline(always)]
fn dot_body(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        let (x, y): (&[f32; LANES], &[f32; LANES]) = (x.try_into().unwrap(), y.try_into().unwrap());
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

#[inline(always)]
fn sum_body(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = a.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().sum();
    for x in chunks {
        let x: &[f32; LANES] = x.try_into().unwrap();
        for l in 0..LANES {
            acc[l] += x[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_match_naive_sums() {
        let a: Vec<f32> = (0..1000).map(|i| ((i * 7919) % 113) as f32 / 113.0 - 0.5).collect();
        let b: Vec<f32> = (0..1000).map(|i| ((i * 104729) % 97) as f32 / 97.0 - 0.5).collect();
        let naive: f64 = a.iter().zip(&b).map(|(x, y)| (*x as f64) * (*y as f64)).sum();
        assert!((dot(&a, &b) as f64 - naive).abs() < 1e-4);
        let naive_sum: f64 = a.iter().map(|&x| x as f64).sum();
        assert!((sum(&a) as f64 - naive_sum).abs() < 1e-4);
        let mut out = vec![1.0f32; 1000];
        axpy4(&mut out, [0.5, -1.0, 2.0, 0.25], [&a, &b, &a, &b]);
        for i in 0..1000 {
            let expected = 1.0 + 0.5 * a[i] - b[i] + 2.0 * a[i] + 0.25 * b[i];
            assert!((out[i] - expected).abs() < 1e-6);
        }
        let mut out2 = vec![0.0f32; 1000];
        axpy(&mut out2, 3.0, &a);
        assert!(out2.iter().zip(&a).all(|(o, x)| *o == 3.0 * x));
    }
}
