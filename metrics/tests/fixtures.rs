//! Our metrics against values computed by the reference implementations (scikit-image,
//! pytorch-msssim, a numpy transcription of Wang et al.'s `ssim_index.m`), written by
//! `cargo xtask fixtures`. Images are rebuilt here from each case's recipe, bit for bit.

use metrics::{mae, mse, psnr, ssim, Image, SsimConfig};
use serde::Deserialize;
use std::collections::BTreeMap;

#[derive(Deserialize)]
struct Fixtures {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    kind: String,
    width: usize,
    height: usize,
    channels: usize,
    seed: u64,
    data_range: f64,
    expected: BTreeMap<String, f64>,
}

fn splitmix(x: u64) -> u64 {
    let x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(seed: u64, i: usize) -> f64 {
    (splitmix(seed.wrapping_mul(0x0100_0000_01B3).wrapping_add(i as u64)) >> 11) as f64 * 2f64.powi(-53)
}

/// The same recipes as `image_pair` in `xtask/python/metric_fixtures.py`, operation for operation.
fn image_pair(case: &Case) -> (Vec<f32>, Vec<f32>) {
    let (w, h, c, seed) = (case.width, case.height, case.channels, case.seed);
    let mut a = Vec::with_capacity(w * h * c);
    let mut b = Vec::with_capacity(w * h * c);
    for y in 0..h {
        for x in 0..w {
            for ch in 0..c {
                let i = (y * w + x) * c + ch;
                let (va, vb) = match case.kind.as_str() {
                    "random" => (unit(seed, i), unit(seed + 1, i)),
                    "structured" => {
                        let block = ((x / 4) + (y / 3) + ch) % 2;
                        let va = 0.15 + 0.7 * block as f64 + 0.1 * (x as f64 / (w - 1) as f64);
                        let shifted = ((x + 1) / 4 + (y / 3) + ch) % 2;
                        let vb = 0.2
                            + 0.55 * shifted as f64
                            + 0.1 * (y as f64 / (h - 1) as f64)
                            + 0.05 * (unit(seed, i) - 0.5);
                        (va, vb)
                    }
                    "near" => {
                        let va = 0.3 + 0.4 * unit(seed, i / 5) + 0.2 * (x as f64 / (w - 1) as f64);
                        (va, va + 0.004 * (unit(seed + 7, i) - 0.5))
                    }
                    other => panic!("unknown fixture kind {other}"),
                };
                a.push((va.clamp(0.0, 1.0) * case.data_range) as f32);
                b.push((vb.clamp(0.0, 1.0) * case.data_range) as f32);
            }
        }
    }
    (a, b)
}

#[test]
fn metrics_match_the_reference_implementations() {
    let text = include_str!("fixtures/metrics.json");
    let fixtures: Fixtures = serde_json::from_str(text).unwrap();
    assert!(fixtures.cases.len() >= 30);
    let mut checked = 0;
    let mut worst = 0.0f64;
    for case in &fixtures.cases {
        let (a, b) = image_pair(case);
        let (a, b) = (
            Image::new(&a, case.width, case.height, case.channels).unwrap(),
            Image::new(&b, case.width, case.height, case.channels).unwrap(),
        );
        let r = case.data_range;
        for (name, &expected) in &case.expected {
            let ours = match name.as_str() {
                "mae" => mae(&a, &b, None),
                "mse" => mse(&a, &b, None),
                "psnr" => psnr(&a, &b, r, None),
                "ssim_scikit_image" => ssim(&a, &b, &SsimConfig::scikit_image(r), None),
                "ssim_wang2004" => ssim(&a, &b, &SsimConfig::wang2004(r), None),
                "ssim_pytorch_msssim" => ssim(&a, &b, &SsimConfig::pytorch_msssim(r), None),
                other => panic!("unknown metric {other}"),
            }
            .unwrap();
            // Absolute 1e-5 on [0, 1]-scaled quantities (MAE/MSE scale with the range).
            let scale = match name.as_str() {
                "mae" => r,
                "mse" => r * r,
                _ => 1.0,
            };
            let error = (ours - expected).abs() / scale;
            worst = worst.max(error);
            assert!(
                error <= 1e-5,
                "{} {}x{}x{} seed {} range {}: {name} ours {ours} reference {expected}",
                case.kind,
                case.width,
                case.height,
                case.channels,
                case.seed,
                r
            );
            checked += 1;
        }
    }
    eprintln!("{checked} fixture values agree; worst scaled difference {worst:.3e}");
}
