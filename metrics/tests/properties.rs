//! Properties every metric definition must have, on random images.

use metrics::{mae, psnr, ssim, ssim_map, Image, Mask, MetricError, SsimConfig};
use proptest::prelude::*;

fn presets() -> [SsimConfig; 3] {
    [SsimConfig::wang2004(1.0), SsimConfig::scikit_image(1.0), SsimConfig::pytorch_msssim(1.0)]
}

fn image_pair() -> impl Strategy<Value = (usize, usize, usize, Vec<f32>, Vec<f32>)> {
    (11usize..24, 11usize..24, prop_oneof![Just(1usize), Just(3)]).prop_flat_map(|(w, h, c)| {
        let n = w * h * c;
        (
            Just(w),
            Just(h),
            Just(c),
            proptest::collection::vec(0.0f32..1.0, n),
            proptest::collection::vec(0.0f32..1.0, n),
        )
    })
}

proptest! {
    // A fixed seed: CI checks the same cases every run.
    #![proptest_config(ProptestConfig { rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed), ..ProptestConfig::with_cases(48) })]

    #[test]
    fn ssim_of_an_image_with_itself_is_one((w, h, c, a, _) in image_pair()) {
        let a = Image::new(&a, w, h, c).unwrap();
        for config in presets() {
            let s = ssim(&a, &a, &config, None).unwrap();
            prop_assert!((s - 1.0).abs() < 1e-12, "{}: {s}", config.name);
        }
    }

    #[test]
    fn ssim_is_symmetric_and_bounded((w, h, c, a, b) in image_pair()) {
        let (a, b) = (Image::new(&a, w, h, c).unwrap(), Image::new(&b, w, h, c).unwrap());
        for config in presets() {
            let ab = ssim_map(&a, &b, &config).unwrap();
            let ba = ssim_map(&b, &a, &config).unwrap();
            for (x, y) in ab.values.iter().zip(&ba.values) {
                prop_assert!((x - y).abs() < 1e-12);
                prop_assert!((-1.0 - 1e-12..=1.0 + 1e-12).contains(x), "{}: {x}", config.name);
            }
            let mean = ssim(&a, &b, &config, None).unwrap();
            prop_assert!((mean - ab.mean(None).unwrap()).abs() < 1e-15);
        }
    }

    #[test]
    fn psnr_falls_as_noise_grows((w, h, c, a, noise) in image_pair(), small in 0.001f32..0.05, factor in 1.1f32..4.0) {
        let noisy = |amp: f32| -> Vec<f32> { a.iter().zip(&noise).map(|(x, n)| x + amp * (n - 0.5)).collect() };
        let (lo, hi) = (noisy(small), noisy(small * factor));
        let clean = Image::new(&a, w, h, c).unwrap();
        let p_lo = psnr(&clean, &Image::new(&lo, w, h, c).unwrap(), 1.0, None).unwrap();
        let p_hi = psnr(&clean, &Image::new(&hi, w, h, c).unwrap(), 1.0, None).unwrap();
        prop_assert!(p_lo > p_hi, "{p_lo} <= {p_hi}");
    }

    #[test]
    fn a_full_mask_changes_nothing_and_a_partial_mask_selects((w, h, c, a, b) in image_pair(), seed in any::<u64>()) {
        let (ia, ib) = (Image::new(&a, w, h, c).unwrap(), Image::new(&b, w, h, c).unwrap());
        let all = vec![true; w * h];
        let full = Mask::new(&all, w, h).unwrap();
        prop_assert_eq!(mae(&ia, &ib, Some(&full)).unwrap(), mae(&ia, &ib, None).unwrap());
        let s = ssim(&ia, &ib, &SsimConfig::wang2004(1.0), None).unwrap();
        prop_assert!((ssim(&ia, &ib, &SsimConfig::wang2004(1.0), Some(&full)).unwrap() - s).abs() < 1e-12);
        // Masked MAE = MAE over the covered pixels, computed by hand.
        let covered: Vec<bool> = (0..w * h).map(|p| (seed >> (p % 61)) & 1 == 1 || p == 0).collect();
        let mask = Mask::new(&covered, w, h).unwrap();
        let (mut sum, mut count) = (0.0f64, 0usize);
        for p in (0..w * h).filter(|&p| covered[p]) {
            for k in 0..c {
                sum += (a[p * c + k] as f64 - b[p * c + k] as f64).abs();
                count += 1;
            }
        }
        prop_assert!((mae(&ia, &ib, Some(&mask)).unwrap() - sum / count as f64).abs() < 1e-12);
    }
}

#[test]
fn sizes_below_the_window_and_mismatches_are_typed_errors() {
    let v = vec![0.5f32; 10 * 12 * 3];
    let a = Image::new(&v, 10, 12, 3).unwrap();
    let err = ssim(&a, &a, &SsimConfig::wang2004(1.0), None).unwrap_err();
    assert_eq!(err, MetricError::TooSmall { preset: "wang2004", window: 11, width: 10, height: 12 });
    assert!(err.to_string().contains("at least 11×11"));
    assert!(ssim(&a, &a, &SsimConfig::scikit_image(1.0), None).is_ok());
    let u = vec![0.5f32; 12 * 10 * 3];
    let b = Image::new(&u, 12, 10, 3).unwrap();
    assert!(matches!(mae(&a, &b, None), Err(MetricError::ShapeMismatch { .. })));
    let m = vec![true; 9];
    let mask = Mask::new(&m, 3, 3).unwrap();
    assert!(matches!(mae(&a, &a, Some(&mask)), Err(MetricError::MaskShape { .. })));
    let batch = metrics::batch(&[a, a], &[a], |x, y| mae(x, y, None));
    assert!(matches!(batch, Err(MetricError::BatchLength(2, 1))));
    let scores = metrics::batch(&[a, a], &[a, a], |x, y| psnr(x, y, 1.0, None)).unwrap();
    assert_eq!(scores, vec![f64::INFINITY; 2]);
}
