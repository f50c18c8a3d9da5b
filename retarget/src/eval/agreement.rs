//! How close two sets of images or codes are: frame-averaged image agreement (MAE, PSNR, SSIM,
//! and MAE where the expression shows) and the shared latent's agreement across the rigs.

use crate::Result;

/// How well the shared latent pairs the rigs, on frames whose correspondence is known (the
/// source's renders and the target's ground-truth renders of the same frames).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LatentAgreement {
    /// `mean_i |E(I_s,i) − E(I_t,i)|²` over the target codes' spread `mean_i |E(I_t,i) − mean|²`:
    /// 0 when each frame's two renders get one code, as the method assumes.
    pub paired: f64,
    /// The same over every (source frame, target frame) pair: what codes that share no
    /// expression score (2 for two sets drawn from one distribution, more when they sit apart).
    pub unpaired: f64,
}

/// [`LatentAgreement`] of per-frame codes `source[i]`, `target[i]` (equal lengths and widths).
pub fn latent_agreement(source: &[Vec<f32>], target: &[Vec<f32>]) -> LatentAgreement {
    let n = target.len().max(1) as f64;
    let width = target.first().map_or(0, Vec::len);
    let mean_of = |codes: &[Vec<f32>]| -> Vec<f64> {
        (0..width).map(|d| codes.iter().map(|z| z[d] as f64).sum::<f64>() / n).collect()
    };
    let distance =
        |a: &[f32], b: &[f32]| -> f64 { a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum() };
    let (mean_s, mean_t) = (mean_of(source), mean_of(target));
    let spread_of = |codes: &[Vec<f32>], mean: &[f64]| -> f64 {
        codes
            .iter()
            .map(|z| z.iter().zip(mean).map(|(x, m)| (*x as f64 - m).powi(2)).sum::<f64>())
            .sum::<f64>()
            / n
    };
    let (spread_s, spread_t) = (spread_of(source, &mean_s), spread_of(target, &mean_t));
    let paired = source.iter().zip(target).map(|(a, b)| distance(a, b)).sum::<f64>() / n;
    // mean over all (i, j) of |s_i − t_j|² = spread_s + spread_t + |mean_s − mean_t|².
    let offset: f64 = mean_s.iter().zip(&mean_t).map(|(a, b)| (a - b).powi(2)).sum();
    let scale = spread_t.max(f64::MIN_POSITIVE);
    LatentAgreement { paired: paired / scale, unpaired: (spread_s + spread_t + offset) / scale }
}

/// Per image, the pixels where it differs from `neutral` (any channel by more than 2/255): where
/// the expression shows. Whole-frame scores are dominated by pixels every frame shares
/// (background, forehead), so a collapsed network scores nearly as well as a working one there;
/// in this region it cannot.
pub(crate) fn differs_from(images: &[Vec<u8>], neutral: &[u8]) -> Vec<Vec<bool>> {
    images
        .iter()
        .map(|image| {
            image
                .chunks(3)
                .zip(neutral.chunks(3))
                .map(|(a, b)| a.iter().zip(b).any(|(x, y)| x.abs_diff(*y) > 2))
                .collect()
        })
        .collect()
}

/// What [`NetworkRetargeter::cycle`] measures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cycle {
    /// On the whole face, in the retargeting view.
    pub whole: ImageAgreement,
    /// In the source's patch view, for a patch model.
    pub patch: Option<ImageAgreement>,
}

/// Frame-averaged agreement of paired RGB byte images (data range 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageAgreement {
    /// Mean absolute error.
    pub mae: f64,
    /// PSNR in dB (a frame of identical images counts as 100 dB).
    pub psnr: f64,
    /// SSIM, Wang et al. 2004 preset.
    pub ssim: f64,
    /// MAE inside each frame's region (when regions were given), averaged over frames whose
    /// region is not empty; `None` without regions or when every region is empty.
    pub region_mae: Option<f64>,
}

/// MAE, PSNR and SSIM of paired RGB byte images, averaged over frames; with `regions` (one
/// pixel mask per frame) also the MAE inside them.
pub fn image_agreement(
    a: &[Vec<u8>],
    b: &[Vec<u8>],
    size: usize,
    regions: Option<&[Vec<bool>]>,
) -> Result<ImageAgreement> {
    let (mut mae, mut psnr, mut ssim, mut region_sum, mut region_frames) = (0.0, 0.0, 0.0, 0.0, 0usize);
    for (f, (x, y)) in a.iter().zip(b).enumerate() {
        let fx: Vec<f32> = x.iter().map(|v| *v as f32 / 255.0).collect();
        let fy: Vec<f32> = y.iter().map(|v| *v as f32 / 255.0).collect();
        let (ix, iy) = (metrics::Image::new(&fx, size, size, 3)?, metrics::Image::new(&fy, size, size, 3)?);
        mae += metrics::mae(&ix, &iy, None)?;
        psnr += metrics::psnr(&ix, &iy, 1.0, None)?.min(100.0);
        ssim += metrics::ssim(&ix, &iy, &metrics::SsimConfig::wang2004(1.0), None)?;
        if let Some(region) = regions.and_then(|r| r.get(f)).filter(|r| r.iter().any(|&c| c)) {
            region_sum += metrics::mae(&ix, &iy, Some(&metrics::Mask::new(region, size, size)?))?;
            region_frames += 1;
        }
    }
    let n = a.len().max(1) as f64;
    Ok(ImageAgreement {
        mae: mae / n,
        psnr: psnr / n,
        ssim: ssim / n,
        region_mae: (region_frames > 0).then(|| region_sum / region_frames as f64),
    })
}

#[cfg(test)]
mod latent_tests {
    use super::latent_agreement;

    fn codes(n: usize, offset: f32) -> Vec<Vec<f32>> {
        (0..n).map(|i| (0..3).map(|d| ((i * 7 + d * 3) % 11) as f32 * 0.1 + offset).collect()).collect()
    }

    #[test]
    fn one_code_per_frame_scores_0_and_unrelated_frames_2() {
        let z = codes(20, 0.0);
        let same = latent_agreement(&z, &z);
        assert!(same.paired.abs() < 1e-12 && (same.unpaired - 2.0).abs() < 1e-9, "{same:?}");
        // Shifted codes: both grow by the squared shift over the spread.
        let shifted = latent_agreement(&codes(20, 0.5), &z);
        let spread: f64 = {
            let mean: Vec<f64> = (0..3).map(|d| z.iter().map(|c| c[d] as f64).sum::<f64>() / 20.0).collect();
            z.iter().map(|c| (0..3).map(|d| (c[d] as f64 - mean[d]).powi(2)).sum::<f64>()).sum::<f64>() / 20.0
        };
        let shift = 3.0 * 0.25 / spread;
        assert!(
            (shifted.paired - shift).abs() < 1e-5 && (shifted.unpaired - 2.0 - shift).abs() < 1e-5,
            "{shifted:?}"
        );
        // The unpaired score is the mean over every pair, by brute force.
        let other: Vec<Vec<f32>> =
            codes(20, 0.0).into_iter().rev().map(|c| c.iter().map(|x| x * 1.5).collect()).collect();
        let a = latent_agreement(&other, &z);
        let all: f64 = other
            .iter()
            .flat_map(|s| {
                z.iter()
                    .map(move |t| s.iter().zip(t).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>())
            })
            .sum::<f64>()
            / 400.0;
        assert!((a.unpaired - all / spread).abs() < 1e-6, "{a:?} vs {}", all / spread);
    }
}
