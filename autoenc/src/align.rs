//! Registering the source rig's renders onto the target rig's image layout, without
//! correspondences.
//!
//! Face-swap autoencoders (DeepFaceLab, faceswap) align both identities' faces by landmarks
//! before training, because the shared latent codes *where* a feature is: with the mouth ten
//! pixels higher in one identity's images than in the other's, `D_t` draws the source's mouth
//! in the wrong place. Rigs carry no landmarks, but each rig's renders show where its
//! expressions happen: the mean absolute deviation of its images from their mean image (eye
//! blinks, brows, the mouth and jaw). [`register`] finds the axis-aligned stretch and shift of
//! the source images that best overlays their activity on the target's, one axis at a time on
//! the row and column profiles of that activity (normalised cross-correlation, exhaustive
//! search). [`Alignment`] applies it as two fixed resampling matrices, so it is a linear map
//! that autodiff passes through.

use burn::tensor::{Tensor, TensorData};
use serde::{Deserialize, Serialize};
use trainkit::{ImageSet, TrainError};

/// One axis of an [`Alignment`]: the aligned image's pixel centre `u + 0.5` samples the
/// original image at `scale · (u + 0.5) + offset` (bilinear, black outside).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisMap {
    /// Original pixels per aligned pixel (below 1 stretches the original).
    pub scale: f32,
    /// Shift, original pixels.
    pub offset: f32,
}

impl AxisMap {
    /// The identity.
    pub const IDENTITY: Self = Self { scale: 1.0, offset: 0.0 };

    /// The map back: aligned position of an original position.
    pub fn inverse(self) -> Self {
        Self { scale: 1.0 / self.scale, offset: -self.offset / self.scale }
    }

    /// The `[n, n]` bilinear resampling matrix `M` with `aligned = M · original` along this axis.
    fn matrix(self, n: usize) -> Vec<f32> {
        let mut m = vec![0f32; n * n];
        for u in 0..n {
            let p = self.scale * (u as f32 + 0.5) + self.offset - 0.5;
            let i0 = p.floor();
            let t = p - i0;
            for (i, w) in [(i0 as i64, 1.0 - t), (i0 as i64 + 1, t)] {
                if (0..n as i64).contains(&i) && w > 0.0 {
                    m[u * n + i as usize] += w;
                }
            }
        }
        m
    }

    /// This map applied to a 1-D profile (same rule as [`AxisMap::matrix`]).
    fn resample(self, profile: &[f64]) -> Vec<f64> {
        let n = profile.len();
        let m = self.matrix(n);
        (0..n).map(|u| (0..n).map(|i| m[u * n + i] as f64 * profile[i]).sum()).collect()
    }
}

/// An axis-aligned stretch and shift of square images: rows (y) and columns (x) separately.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    /// The vertical map.
    pub rows: AxisMap,
    /// The horizontal map.
    pub columns: AxisMap,
}

impl Default for Alignment {
    fn default() -> Self {
        Self { rows: AxisMap::IDENTITY, columns: AxisMap::IDENTITY }
    }
}

impl Alignment {
    /// The map back to the original layout (exact where the aligned image covers it).
    pub fn inverse(self) -> Self {
        Self { rows: self.rows.inverse(), columns: self.columns.inverse() }
    }

    /// Resamples `[B, C, S, S]` images: `M_rows · I · M_columnsᵀ` per plane.
    pub fn apply(&self, images: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = images.dims();
        let device = images.device();
        let matrix = |axis: AxisMap, n: usize| {
            // Transposed, so a plane's rows (or columns) multiply it from the right.
            let m = axis.matrix(n);
            let t: Vec<f32> = (0..n * n).map(|k| m[(k % n) * n + k / n]).collect();
            Tensor::<2>::from_data(TensorData::new(t, [n, n]), &device)
        };
        let x = images.reshape([b * c * h, w]).matmul(matrix(self.columns, w)).reshape([b * c, h, w]);
        let x = x.swap_dims(1, 2).reshape([b * c * w, h]).matmul(matrix(self.rows, h)).reshape([b * c, w, h]);
        x.swap_dims(1, 2).reshape([b, c, h, w])
    }
}

/// Per-pixel mean absolute deviation of a set's luminance from its mean image, `[S · S]` row
/// major: where the set's images differ from each other. Reads up to 512 evenly spaced images.
pub fn activity_map(set: &dyn ImageSet) -> Result<Vec<f64>, TrainError> {
    let s = set.size();
    let n = set.len().min(512);
    if n == 0 {
        return Err(TrainError::Data("an empty image set has no activity to align".into()));
    }
    let luminance = |rgb: &[u8]| -> Vec<f64> {
        rgb.chunks_exact(3).map(|p| (p[0] as f64 + p[1] as f64 + p[2] as f64) / (3.0 * 255.0)).collect()
    };
    let images: Vec<Vec<f64>> = (0..n)
        .map(|i| set.read_rgb(i * set.len() / n).map(|rgb| luminance(&rgb)))
        .collect::<Result<_, _>>()?;
    let mut mean = vec![0f64; s * s];
    for image in &images {
        mean.iter_mut().zip(image).for_each(|(m, v)| *m += v / n as f64);
    }
    let mut activity = vec![0f64; s * s];
    for image in &images {
        activity
            .iter_mut()
            .zip(image.iter().zip(&mean))
            .for_each(|(a, (v, m))| *a += (v - m).abs() / n as f64);
    }
    Ok(activity)
}

/// Normalised cross-correlation of two profiles (0 when either is constant).
fn ncc(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        ab += (x - ma) * (y - mb);
        aa += (x - ma).powi(2);
        bb += (y - mb).powi(2);
    }
    if aa <= 0.0 || bb <= 0.0 {
        0.0
    } else {
        ab / (aa * bb).sqrt()
    }
}

/// Scales searched: 97 log-spaced steps over [1/1.6, 1.6], 1 among them.
const SCALE_STEPS: i32 = 48;
const MAX_SCALE: f64 = 1.6;
/// Offsets searched, in quarter pixels over ± half the image.
const OFFSET_STEPS_PER_PIXEL: f64 = 4.0;

/// The [`AxisMap`] under which `source` best overlays `target` (normalised cross-correlation;
/// ties keep the first found, the search starts from the identity).
pub fn register_profile(source: &[f64], target: &[f64]) -> AxisMap {
    let n = source.len();
    let mut best = (ncc(source, target), AxisMap::IDENTITY);
    let half = (n as f64 / 2.0 * OFFSET_STEPS_PER_PIXEL) as i32;
    for k in -SCALE_STEPS..=SCALE_STEPS {
        let scale = MAX_SCALE.powf(k as f64 / SCALE_STEPS as f64) as f32;
        for o in -half..=half {
            // Offsets about the image centre, so a scale alone keeps the centre in place.
            let shift = o as f64 / OFFSET_STEPS_PER_PIXEL;
            let offset = ((1.0 - scale as f64) * n as f64 / 2.0 + shift) as f32;
            let map = AxisMap { scale, offset };
            let score = ncc(&map.resample(source), target);
            if score > best.0 + 1e-12 {
                best = (score, map);
            }
        }
    }
    best.1
}

/// The [`Alignment`] that overlays `source`'s activity on `target`'s (both sets of one size).
pub fn register(source: &dyn ImageSet, target: &dyn ImageSet) -> Result<Alignment, TrainError> {
    let s = source.size();
    if target.size() != s {
        return Err(TrainError::Data(format!("cannot align {s}² images to {}² images", target.size())));
    }
    let (a, b) = (activity_map(source)?, activity_map(target)?);
    let profile = |m: &[f64], by_rows: bool| -> Vec<f64> {
        (0..s).map(|i| (0..s).map(|j| if by_rows { m[i * s + j] } else { m[j * s + i] }).sum()).collect()
    };
    Ok(Alignment {
        rows: register_profile(&profile(&a, true), &profile(&b, true)),
        columns: register_profile(&profile(&a, false), &profile(&b, false)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use trainkit::InMemoryImages;

    /// Bumps (an "eye row" and a "mouth row") on a black 32² image, each with a random height.
    fn faces(eye: f64, mouth: f64, width: f64, n: usize) -> InMemoryImages {
        let s = 32;
        let images = (0..n)
            .map(|k| {
                let amp = [(k * 7919 % 13) as f64 / 13.0, (k * 104729 % 17) as f64 / 17.0];
                let mut rgb = vec![0u8; s * s * 3];
                for y in 0..s {
                    for x in 0..s {
                        let yc = y as f64 + 0.5;
                        let xc = (x as f64 + 0.5 - 16.0) / width;
                        let v = amp[0] * (-(yc - eye).powi(2) / 2.0).exp()
                            + amp[1] * (-(yc - mouth).powi(2) / 2.0).exp();
                        let v = v * (-(xc * xc) / 2.0).exp();
                        rgb[(y * s + x) * 3..][..3].fill((v * 200.0) as u8 + 20);
                    }
                }
                rgb
            })
            .collect();
        InMemoryImages::new(s, images).unwrap()
    }

    #[test]
    fn registration_recovers_a_known_stretch_and_is_the_identity_on_equal_sets() {
        let target = faces(10.0, 22.0, 4.0, 40);
        let same = register(&target, &target).unwrap();
        assert_eq!(same, Alignment::default());
        // Eyes at the same row, mouth 4 pixels higher and the face 1.5× narrower: aligned pixel
        // y = 22 must sample the source at y = 18, y = 10 at 10 (row scale 2/3).
        let source = faces(10.0, 18.0, 4.0 / 1.5, 40);
        let found = register(&source, &target).unwrap();
        let at = |m: AxisMap, p: f32| m.scale * p + m.offset;
        assert!((at(found.rows, 10.0) - 10.0).abs() < 0.6, "{found:?}");
        assert!((at(found.rows, 22.0) - 18.0).abs() < 0.6, "{found:?}");
        assert!((found.columns.scale - 1.0 / 1.5).abs() < 0.06, "{found:?}");
        assert!((at(found.columns, 16.0) - 16.0).abs() < 0.6, "{found:?}");
    }

    #[test]
    fn apply_resamples_bilinearly_and_the_inverse_undoes_it() {
        let device = trainkit::cpu_device();
        let s = 12;
        let values: Vec<f32> = (0..2 * s * s).map(|i| ((i * 37) % 101) as f32 / 101.0).collect();
        let image = Tensor::<4>::from_data(TensorData::new(values.clone(), [1, 2, s, s]), &device);
        let al = Alignment {
            rows: AxisMap { scale: 0.8, offset: 1.5 },
            columns: AxisMap { scale: 0.9, offset: 0.7 },
        };
        let out: Vec<f32> = al.apply(image.clone()).into_data().try_to_vec().unwrap();
        // By hand at one pixel: bilinear at (y, x) = (0.8 · 5.5 + 1.5 − 0.5, 0.9 · 7.5 + 0.7 − 0.5).
        let (py, px) = (0.8f32 * 5.5 + 1.0, 0.9f32 * 7.5 + 0.2);
        let v = |c: usize, y: usize, x: usize| values[(c * s + y) * s + x];
        let (y0, x0) = (py.floor() as usize, px.floor() as usize);
        let (ty, tx) = (py - y0 as f32, px - x0 as f32);
        let expected = (1.0 - ty) * ((1.0 - tx) * v(1, y0, x0) + tx * v(1, y0, x0 + 1))
            + ty * ((1.0 - tx) * v(1, y0 + 1, x0) + tx * v(1, y0 + 1, x0 + 1));
        let got = out[(s + 5) * s + 7];
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
        // Shrinking (scale > 1) and growing back recovers the central pixels.
        let shrink = Alignment {
            rows: AxisMap { scale: 1.0, offset: 0.0 },
            columns: AxisMap { scale: 1.0, offset: 2.0 },
        };
        let back: Vec<f32> = shrink.inverse().apply(shrink.apply(image)).into_data().try_to_vec().unwrap();
        for c in 0..2 {
            for y in 0..s {
                for x in 2..s - 2 {
                    let i = (c * s + y) * s + x;
                    assert!((back[i] - values[i]).abs() < 1e-5, "{c} {y} {x}");
                }
            }
        }
    }
}
