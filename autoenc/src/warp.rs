//! DeepFaceLab's random warp: during training the encoder sees a smoothly and randomly deformed
//! copy of each image, and the decoder must still draw the undeformed one.
//!
//! Why: a face-swap autoencoder translates because `E` gives a source face a code that `D_t`
//! decodes as a target face. Trained on exact renders only, `E` may code each pixel where it
//! is, and the two rigs' faces, whose features sit in different places and have different
//! shapes, get codes apart. Under the warp, `E` must code what the face does regardless of
//! small local shifts and shape changes of its features, which is what the source's face looks
//! like to the target's decoder (Perov et al., "DeepFaceLab", 2020, `gen_warp_params`).
//!
//! [`WarpField`] is one deformation: a coarse grid of control points over the image, its inner
//! points shifted by Gaussian offsets, interpolated bilinearly to every pixel, and the image
//! sampled bilinearly there (clamped at the edges). [`warp_batch`] deforms a batch, each image
//! by its own field drawn from `(seed, image index)`, so a step's warp is reproducible and a
//! resumed run sees the same warps.

use rand::{Rng, SeedableRng};

/// Where each output pixel of one image samples its input.
#[derive(Debug, Clone, PartialEq)]
pub struct WarpField {
    side: usize,
    /// Sample position `(x, y)` of each output pixel, row major, in pixel units of the input
    /// (pixel `(u, v)`'s centre is `(u + 0.5, v + 0.5)`).
    positions: Vec<[f32; 2]>,
}

impl WarpField {
    /// The field that moves nothing.
    pub fn identity(side: usize) -> Self {
        let positions =
            (0..side * side).map(|p| [(p % side) as f32 + 0.5, (p / side) as f32 + 0.5]).collect();
        Self { side, positions }
    }

    /// A random field for `side`² images (DeepFaceLab's): the grid's cell is half, a quarter or
    /// an eighth of the side (at least 2 pixels, equally likely; the first `grids` of these,
    /// coarsest first, 1 to 3), the border's control points stay put and each inner one moves by
    /// a normal offset of standard deviation `strength × cell` along each axis (DeepFaceLab's
    /// strength is 0.24, over all three grids).
    pub fn random(side: usize, strength: f32, grids: u32, rng: &mut impl Rng) -> Self {
        let mut field = Self::identity(side);
        if side < 4 || strength <= 0.0 {
            return field;
        }
        let cell = (side >> rng.random_range(1..=grids.clamp(1, 3))).max(2);
        let cells = side.div_ceil(cell);
        let n = cells + 1;
        let sigma = strength * cell as f32;
        let mut shifts = vec![[0f32; 2]; n * n];
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                shifts[j * n + i] = [normal(rng) * sigma, normal(rng) * sigma];
            }
        }
        for position in field.positions.iter_mut() {
            let (gx, gy) = (position[0] / cell as f32, position[1] / cell as f32);
            let (i, j) = ((gx as usize).min(cells - 1), (gy as usize).min(cells - 1));
            let (tx, ty) = (gx - i as f32, gy - j as f32);
            for axis in 0..2 {
                let at = |i: usize, j: usize| shifts[j * n + i][axis];
                let top = at(i, j) * (1.0 - tx) + at(i + 1, j) * tx;
                let bottom = at(i, j + 1) * (1.0 - tx) + at(i + 1, j + 1) * tx;
                position[axis] += top * (1.0 - ty) + bottom * ty;
            }
        }
        field
    }

    /// The image side this field is for.
    pub fn side(&self) -> usize {
        self.side
    }

    /// Sample position of output pixel `(u, v)`.
    pub fn position(&self, u: usize, v: usize) -> [f32; 2] {
        self.positions[v * self.side + u]
    }

    /// Warps one planar image (`C × side × side` values) into `out` (same length): each output
    /// pixel is the bilinear sample of its plane at its position, the nearest edge pixel's
    /// value past the edges.
    pub fn apply(&self, image: &[f32], out: &mut [f32]) {
        let s = self.side;
        let plane = s * s;
        debug_assert_eq!(image.len(), out.len());
        debug_assert_eq!(image.len() % plane, 0);
        let clamp = |x: f32| x.clamp(0.0, (s - 1) as f32);
        for (p, &[x, y]) in self.positions.iter().enumerate() {
            let (x, y) = (clamp(x - 0.5), clamp(y - 0.5));
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(s - 1), (y0 + 1).min(s - 1));
            let (tx, ty) = (x - x0 as f32, y - y0 as f32);
            for (source, target) in image.chunks_exact(plane).zip(out.chunks_exact_mut(plane)) {
                let top = source[y0 * s + x0] * (1.0 - tx) + source[y0 * s + x1] * tx;
                let bottom = source[y1 * s + x0] * (1.0 - tx) + source[y1 * s + x1] * tx;
                target[p] = top * (1.0 - ty) + bottom * ty;
            }
        }
    }
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut impl Rng) -> f32 {
    let u: f64 = 1.0 - rng.random_range(0.0..1.0f64);
    let v: f64 = rng.random_range(0.0..1.0f64);
    ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
}

/// Warps a planar batch (`batch × 3 × side × side` values) in place, image `b` by the
/// [`WarpField::random`] of `strength` and `grids` drawn from `(seed, b)`.
pub fn warp_batch(values: &mut [f32], side: usize, strength: f32, grids: u32, seed: u64) {
    let len = 3 * side * side;
    let mut scratch = vec![0f32; len];
    for (b, image) in values.chunks_exact_mut(len).enumerate() {
        let mut rng =
            rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ (b as u64 + 1).wrapping_mul(0x2545_f491_4f6c_dd1d));
        WarpField::random(side, strength, grids, &mut rng).apply(image, &mut scratch);
        image.copy_from_slice(&scratch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
        rand_chacha::ChaCha8Rng::seed_from_u64(seed)
    }

    #[test]
    fn the_identity_and_a_zero_strength_leave_images_unchanged() {
        let s = 16;
        let image: Vec<f32> = (0..3 * s * s).map(|i| ((i * 37) % 101) as f32 / 101.0).collect();
        let mut out = vec![0.0; image.len()];
        WarpField::identity(s).apply(&image, &mut out);
        assert_eq!(out, image);
        WarpField::random(s, 0.0, 3, &mut rng(3)).apply(&image, &mut out);
        assert_eq!(out, image);
    }

    #[test]
    fn warping_a_linear_ramp_samples_it_at_the_fields_positions() {
        // Bilinear sampling reproduces a linear function exactly, so inside the frame the warped
        // ramp is the ramp at each pixel's sample position (this checks the sampler against the
        // field, away from the clamped border).
        let s = 32;
        let ramp = |x: f32, y: f32| 0.01 * (x - 0.5) + 0.02 * (y - 0.5) + 0.1;
        let mut image = vec![0f32; 3 * s * s];
        for c in 0..3 {
            for v in 0..s {
                for u in 0..s {
                    image[c * s * s + v * s + u] = ramp(u as f32 + 0.5, v as f32 + 0.5) * (c + 1) as f32;
                }
            }
        }
        let mut checked = 0;
        for seed in 0..6 {
            let field = WarpField::random(s, 0.24, 3, &mut rng(seed));
            let mut out = vec![0f32; image.len()];
            field.apply(&image, &mut out);
            let mut moved = 0;
            for v in 0..s {
                for u in 0..s {
                    let [x, y] = field.position(u, v);
                    if (x - u as f32 - 0.5).abs() > 0.05 || (y - v as f32 - 0.5).abs() > 0.05 {
                        moved += 1;
                    }
                    if !(0.5..s as f32 - 0.5).contains(&x) || !(0.5..s as f32 - 0.5).contains(&y) {
                        continue;
                    }
                    for c in 0..3 {
                        let want = ramp(x, y) * (c + 1) as f32;
                        let got = out[c * s * s + v * s + u];
                        assert!((got - want).abs() < 1e-5, "pixel ({u}, {v}) plane {c}: {got} vs {want}");
                    }
                    checked += 1;
                }
            }
            assert!(moved > s * s / 4, "seed {seed}: only {moved} pixels moved");
        }
        assert!(checked > 6 * s * s / 2, "{checked} pixels checked");
    }

    #[test]
    fn fields_keep_the_border_and_shift_by_the_strength() {
        let s = 64;
        let (mut sum, mut count) = (0f64, 0usize);
        for seed in 0..200 {
            let field = WarpField::random(s, 0.24, 3, &mut rng(seed));
            // The frame's corners are control points on the border: they stay put.
            for (u, v) in [(0, 0), (s - 1, 0), (0, s - 1), (s - 1, s - 1)] {
                let [x, y] = field.position(u, v);
                assert!((x - u as f32 - 0.5).abs() < 0.5 && (y - v as f32 - 0.5).abs() < 0.5);
            }
            let [x, y] = field.position(s / 2, s / 2);
            sum += ((x - s as f32 / 2.0 - 0.5).powi(2) + (y - s as f32 / 2.0 - 0.5).powi(2)) as f64;
            count += 1;
        }
        // The centre lies on a control point of every grid (cells 32, 16, 8): its shift along
        // each axis has deviation 0.24 × cell, so its mean squared length is
        // 2 × 0.24² × (32² + 16² + 8²) / 3.
        let expected = 2.0 * 0.24f64.powi(2) * (1024.0 + 256.0 + 64.0) / 3.0;
        let got = sum / count as f64;
        assert!((got / expected - 1.0).abs() < 0.5, "mean squared shift {got:.1}, expected {expected:.1}");
    }

    #[test]
    fn one_grid_is_the_coarsest() {
        // With the half-side grid only, a 64² field has one inner control point, at the centre:
        // the shift falls off linearly to the border, so a quarter of the way in it is half the
        // centre's.
        for seed in 0..20 {
            let field = WarpField::random(64, 0.24, 1, &mut rng(seed));
            let shift = |u: usize, v: usize| {
                let [x, y] = field.position(u, v);
                [x - u as f32 - 0.5, y - v as f32 - 0.5]
            };
            let (centre, quarter) = (shift(31, 31), shift(15, 31));
            for axis in 0..2 {
                let want = centre[axis] * (15.5 / 31.5);
                assert!((quarter[axis] - want).abs() < 1e-3 + 0.05 * centre[axis].abs(), "seed {seed}");
            }
        }
    }

    #[test]
    fn a_batch_warp_is_a_function_of_its_seed() {
        let s = 16;
        let batch: Vec<f32> = (0..2 * 3 * s * s).map(|i| ((i * 13) % 29) as f32 / 29.0).collect();
        let warped = |seed| {
            let mut b = batch.clone();
            warp_batch(&mut b, s, 0.24, 3, seed);
            b
        };
        assert_eq!(warped(5), warped(5));
        assert_ne!(warped(5), warped(6));
        let w = warped(5);
        // Two images of one batch get different fields.
        let (first, second) = w.split_at(3 * s * s);
        let (orig_first, orig_second) = batch.split_at(3 * s * s);
        let moved = |a: &[f32], b: &[f32]| a.iter().zip(b).filter(|(x, y)| (*x - *y).abs() > 1e-6).count();
        assert!(moved(first, orig_first) > 0 && moved(second, orig_second) > 0);
    }
}
