//! Reading weights by fitting the target's own motion images: each target shape's motion image
//! (the rig at that one shape, against its rest pose) is a column of a basis, and a frame's
//! weights are the box-constrained least-squares mix of the columns closest to the motion image
//! read, pulled towards a prior reading (the target BPNet's).
//!
//! - [`MotionBasis`]: the columns of one or more views of the target rig, and their Gram matrix.
//! - [`MotionBasis::fit`]: one frame's weights.
//!
//! A motion image is nearly linear in the weights for the motions a face makes (each vertex
//! moves linearly; only what is seen where moves with it), so the fit needs no renders per frame.

use crate::error::fail;
use crate::render_loss::render_in;
use crate::view::{decode_motion, ImageEncoding, RigView};
use crate::Result;

/// The target's motion images of each shape alone, per view, as least-squares columns.
#[derive(Debug, Clone)]
pub struct MotionBasis {
    /// Per view: the columns (`shapes × pixels·3`, motion per unit weight) and the view's share
    /// of the fit (each pixel's squared residual is multiplied by it).
    views: Vec<(Vec<Vec<f32>>, f32)>,
    /// `Σ_views share · Bᵀ B`, row-major `shapes × shapes`.
    gram: Vec<f64>,
    shapes: usize,
}

impl MotionBasis {
    /// The basis of `views` (motion-encoded views of one rig, with each view's share), each
    /// column the rig's motion image at `amplitude` of one shape, divided by `amplitude`.
    pub fn new(views: &[(&RigView, f32)], amplitude: f32) -> Result<Self> {
        let Some((first, _)) = views.first() else { fail!(Settings, "a motion basis needs a view") };
        let shapes = first.rig().shape_count();
        if !(amplitude > 0.0 && amplitude <= 1.0) {
            fail!(Settings, "the motion basis amplitude {amplitude} is not in (0, 1]");
        }
        let mut built = Vec::with_capacity(views.len());
        for (view, share) in views {
            if view.view().encoding != ImageEncoding::Motion {
                fail!(Settings, "a motion basis needs motion images, not {}", view.view());
            }
            if view.rig().shape_count() != shapes {
                fail!(Mismatch, "the views of a motion basis show rigs of different shape counts");
            }
            let columns = (0..shapes)
                .map(|k| {
                    let mut w = vec![0.0; shapes];
                    w[k] = amplitude;
                    let image = render_in(view, &w, None)?;
                    Ok(image.iter().map(|&b| decode_motion(b) / amplitude).collect())
                })
                .collect::<Result<Vec<Vec<f32>>>>()?;
            built.push((columns, *share));
        }
        let mut gram = vec![0.0; shapes * shapes];
        for (columns, share) in &built {
            for i in 0..shapes {
                for j in i..shapes {
                    let dot: f64 =
                        columns[i].iter().zip(&columns[j]).map(|(a, b)| (*a as f64) * (*b as f64)).sum();
                    gram[i * shapes + j] += *share as f64 * dot;
                    gram[j * shapes + i] = gram[i * shapes + j];
                }
            }
        }
        Ok(Self { views: built, gram, shapes })
    }

    /// The weights in `[0, 1]` minimising `Σ_views share · |B w − m|² + λ Σ_k G_kk (w_k − p_k)²`
    /// for the motion images `images` (one per view, motion bytes) and the prior `prior`: `λ`
    /// scales each shape's pull to the prior by its own column's energy, so a brow and the jaw
    /// are held alike. Projected coordinate descent.
    pub fn fit(&self, images: &[&[u8]], prior: &[f32], lambda: f32, free: &[bool]) -> Result<Vec<f32>> {
        let n = self.shapes;
        if images.len() != self.views.len() || prior.len() != n {
            fail!(
                Mismatch,
                "a motion fit got {} images and {} prior weights for {} views and {n} shapes",
                images.len(),
                prior.len(),
                self.views.len()
            );
        }
        let mut c = vec![0.0f64; n];
        for ((columns, share), image) in self.views.iter().zip(images) {
            if image.len() != columns[0].len() {
                fail!(
                    Mismatch,
                    "a motion fit got an image of {} bytes for a view of {}",
                    image.len(),
                    columns[0].len()
                );
            }
            let m: Vec<f32> = image.iter().map(|&b| decode_motion(b)).collect();
            for (k, column) in columns.iter().enumerate() {
                let dot: f64 = column.iter().zip(&m).map(|(a, b)| (*a as f64) * (*b as f64)).sum();
                c[k] += *share as f64 * dot;
            }
        }
        let diag: Vec<f64> = (0..n).map(|k| self.gram[k * n + k].max(1e-12)).collect();
        let lambda = lambda as f64;
        for k in 0..n {
            c[k] += lambda * diag[k] * prior[k] as f64;
        }
        let mut w: Vec<f64> = prior.iter().map(|&p| p.clamp(0.0, 1.0) as f64).collect();
        for _ in 0..200 {
            let mut moved = 0.0f64;
            for k in (0..n).filter(|&k| free[k]) {
                let row = &self.gram[k * n..(k + 1) * n];
                let off: f64 =
                    row.iter().zip(&w).enumerate().filter(|(j, _)| *j != k).map(|(_, (a, b))| a * b).sum();
                let next = ((c[k] - off) / (diag[k] * (1.0 + lambda))).clamp(0.0, 1.0);
                moved = moved.max((next - w[k]).abs());
                w[k] = next;
            }
            if moved < 1e-5 {
                break;
            }
        }
        Ok(w.into_iter().map(|v| v as f32).collect())
    }
}
