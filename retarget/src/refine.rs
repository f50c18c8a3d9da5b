//! Analysis by synthesis of parts of the face on motion images (the recipe's `mouth_fit` and
//! `brow_fit`): the target weights of a part whose motion matches the source's, registered
//! onto the target's layout, with the readers' weights for the rest of the face.
//!
//! [`MotionBasis`] is a rig's motion basis — each shape's [`RigView::rest_motion`] at full
//! weight, a linear image of its weights because it is rasterized at rest — and its Gram
//! matrix, with the box-constrained least squares (projected coordinate descent) that fits
//! weights to a motion image; the registration ([`crate::registration`]) scores alignments by
//! what it leaves unexplained. [`PartFit`] holds the target's basis; [`PartFit::fit`] solves the
//! least squares over the free shapes, the other shapes held at the readers' weights. Where the
//! source's part barely moves ([`STILL`]) the readers' weights stand: a small residual there
//! is read by the least squares as motion of shapes the two rigs design differently.
//!
//! Two fits run in retargeting, one after the other on the same image:
//! - [`PartFit::mouth`]: the mouth and jaw. Over the whole face the least squares makes up eye
//!   and brow motion out of whatever shapes move there (the rigs' shapes move the upper face
//!   differently, and a near-still take's small residuals spread over many shapes), while the
//!   readers keep the upper face still where the source is; at the mouth, the large motion the
//!   jaw and lips make is what the image pins down best.
//! - [`PartFit::brows`]: the brows, with the eyes' shapes fitted beside them and not returned.
//!   A rig's brow shapes reach the upper lids, so a brow fit with the eyes held at the readers'
//!   weights reads every difference between the two rigs' blinks as brow motion; fitted beside
//!   the brows with no pull to the readers, the eyes' shapes take the lids' motion, and the
//!   readers keep the eyes (docs/EXPERIMENTS.md).

use crate::error::fail;
use crate::parts::{FaceParts, PartKind};
use crate::render_loss::RENDERER;
use crate::view::{ImageEncoding, RigView};
use crate::Result;

/// Coordinate-descent sweeps at most; the fit stops earlier once no weight moves by more
/// than [`SETTLED`].
const SWEEPS: usize = 500;
/// A weight change small enough to stop at.
const SETTLED: f64 = 1e-6;
/// The same for [`MotionBasis::unexplained`], which only needs the residual: a weight off by
/// this leaves the share unexplained off by far less than the differences it ranks.
const SETTLED_FOR_RESIDUAL: f64 = 1e-4;
/// How strongly a free shape is held to the readers' weight, as a share of its own curvature
/// `Bᵀ B` in the least squares: the image's evidence and the readers' share the answer, and a
/// shape the image barely sees stays near what the readers read.
pub const READERS_PRIOR: f64 = 0.3;
/// Where the source's part is still the fit has nothing to read: below the first share of the
/// part's range ([`PartFit::activity`]) the readers' weights are kept, from the second on the
/// fit's, and in between the two blend linearly.
pub const STILL: (f32, f32) = (0.02, 0.04);
/// A pixel belongs to the fitted part when a reported shape moves it by at least this share of
/// that shape's largest motion (squared lengths: 1% is a tenth of the length).
const PART_PIXEL: f32 = 0.01;

/// A rig's motion basis: each shape's [`RigView::rest_motion`] at full weight (a linear image
/// of the weights, because it is rasterized at rest) and its Gram matrix, with the
/// box-constrained least squares that fits weights to a motion image.
pub struct MotionBasis {
    /// `shapes × components`: the rest-rasterized motion of each shape at full weight.
    shapes: Vec<Vec<f32>>,
    /// `shapes × shapes`: `Bᵀ B`.
    gram: Vec<f64>,
}

impl MotionBasis {
    /// The basis of `view`'s rig (a motion view).
    pub fn of(view: &RigView) -> Result<Self> {
        use rayon::prelude::*;
        if view.view().encoding != ImageEncoding::Motion {
            fail!(Mismatch, "a motion basis is made of motion images, not a view of {}", view.view());
        }
        let k = view.rig().shape_count();
        let shapes: Vec<Vec<f32>> = (0..k)
            .into_par_iter()
            .map(|s| {
                let mut w = vec![0.0; k];
                w[s] = 1.0;
                RENDERER.with(|r| view.rest_motion(&mut r.borrow_mut(), &w))
            })
            .collect::<Result<_>>()?;
        let gram: Vec<f64> = (0..k * k)
            .into_par_iter()
            .map(|i| shapes[i / k].iter().zip(&shapes[i % k]).map(|(x, y)| *x as f64 * *y as f64).sum())
            .collect();
        Ok(Self { shapes, gram })
    }

    /// Each shape's motion image at full weight, in shape order.
    pub fn shapes(&self) -> &[Vec<f32>] {
        &self.shapes
    }

    /// Motion components per image (3 per pixel).
    pub fn components(&self) -> usize {
        self.shapes.first().map_or(0, Vec::len)
    }

    /// `Bᵀ image` over the shapes `pick` marks (0 for the others, which the fit does not move).
    fn project(&self, image: &[f32], pick: &[bool]) -> Vec<f64> {
        self.shapes
            .iter()
            .zip(pick)
            .map(|(b, &p)| match p {
                true => b.iter().zip(image).map(|(x, v)| *x as f64 * *v as f64).sum(),
                false => 0.0,
            })
            .collect()
    }

    /// Minimises `|B w − image|² + Σ held_a (w_a − anchor_a)²` over the `free` shapes' weights
    /// in `[0, 1]` by projected coordinate descent from `w`, the others kept, until no weight
    /// moves by more than `settled`; `projected` is `Bᵀ image` over the free shapes
    /// ([`MotionBasis::project`]).
    fn solve(
        &self,
        projected: &[f64],
        free: &[bool],
        held: &[f64],
        anchor: &[f64],
        w: &mut [f64],
        settled: f64,
    ) {
        let k = self.shapes.len();
        let rhs: Vec<f64> =
            (0..k).map(|a| if free[a] { projected[a] + held[a] * anchor[a] } else { 0.0 }).collect();
        for _ in 0..SWEEPS {
            let mut moved = 0.0f64;
            for a in (0..k).filter(|&a| free[a] && self.gram[a * k + a] > 0.0) {
                let row = &self.gram[a * k..(a + 1) * k];
                let grad =
                    row.iter().zip(w.iter()).map(|(g, x)| g * x).sum::<f64>() + held[a] * w[a] - rhs[a];
                let next = (w[a] - grad / (row[a] + held[a])).clamp(0.0, 1.0);
                moved = moved.max((next - w[a]).abs());
                w[a] = next;
            }
            if moved < settled {
                break;
            }
        }
    }

    /// The share of `image`'s squared motion that no weights in `[0, 1]` of the rig's shapes
    /// explain: `min_w |B w − image|² / |image|²` (`None` for an image that does not move, is not
    /// finite or is not of the basis's size).
    pub fn unexplained(&self, image: &[f32]) -> Option<f64> {
        let k = self.shapes.len();
        let energy: f64 = image.iter().map(|v| *v as f64 * *v as f64).sum();
        if image.len() != self.components() || !energy.is_finite() || energy <= 0.0 {
            return None;
        }
        let all = vec![true; k];
        let projected = self.project(image, &all);
        let mut w = vec![0.0; k];
        self.solve(&projected, &all, &vec![0.0; k], &vec![0.0; k], &mut w, SETTLED_FOR_RESIDUAL);
        let fitted: f64 = (0..k)
            .map(|a| w[a] * self.gram[a * k..(a + 1) * k].iter().zip(&w).map(|(g, x)| g * x).sum::<f64>())
            .sum();
        let along: f64 = w.iter().zip(&projected).map(|(x, p)| x * p).sum();
        Some(((energy - 2.0 * along + fitted) / energy).clamp(0.0, 1.0))
    }
}

/// The target's motion basis and the shapes fitted to an image.
pub struct PartFit {
    /// The target's motion basis.
    basis: MotionBasis,
    /// The shapes the fit moves; the others keep the weights it starts from.
    free: Vec<bool>,
    /// The free shapes whose fitted weights the fit returns, held to the readers' by the prior.
    /// The other free shapes are fitted beside them with no prior, so that the motion they
    /// explain best is not read as the reported shapes', and returned at the weights the fit
    /// starts from.
    reported: Vec<bool>,
    /// Per pixel: whether a reported shape moves it ([`PART_PIXEL`]).
    part_pixels: Vec<bool>,
    /// The largest RMS motion over the part's pixels any reported shape makes at full weight.
    range: f32,
}

impl PartFit {
    /// The fit of `view`'s rig (a motion view) over its mouth and jaw: the shapes of its
    /// [`PartKind::MouthAndJaw`] part that no eye or brow part holds.
    pub fn mouth(view: &RigView) -> Result<Self> {
        let marked = PartShapes::of(view)?;
        let free: Vec<bool> = (0..marked.mouth.len()).map(|s| marked.mouth[s] && !marked.upper[s]).collect();
        Self::new(view, free)
    }

    /// The fit of `view`'s rig (a motion view) over its brows: the shapes of its
    /// [`PartKind::Brow`] parts that no eye or mouth part holds, fitted beside the shapes of its
    /// [`PartKind::Eye`] parts that the mouth does not hold, and only the brows' returned.
    /// A rig whose brows and eyes are one part ([`PartKind::EyeAndBrow`]) has no brow of its
    /// own: its fit returns every weight as it starts.
    pub fn brows(view: &RigView) -> Result<Self> {
        let marked = PartShapes::of(view)?;
        let k = marked.mouth.len();
        let free: Vec<bool> = (0..k).map(|s| (marked.brow[s] || marked.eye[s]) && !marked.mouth[s]).collect();
        let reported: Vec<bool> = (0..k).map(|s| free[s] && marked.brow[s] && !marked.eye[s]).collect();
        Self::reporting(view, free, reported)
    }

    /// The fit of `view`'s rig (a motion view) moving and returning the shapes `free` marks.
    pub fn new(view: &RigView, free: Vec<bool>) -> Result<Self> {
        let reported = free.clone();
        Self::reporting(view, free, reported)
    }

    /// The fit of `view`'s rig (a motion view) moving the shapes `free` marks and returning
    /// those of them `reported` marks.
    pub fn reporting(view: &RigView, free: Vec<bool>, reported: Vec<bool>) -> Result<Self> {
        let basis = MotionBasis::of(view)?;
        let k = basis.shapes.len();
        if free.len() != k || reported.len() != k {
            fail!(
                Mismatch,
                "{} shapes marked free and {} reported of a rig with {k}",
                free.len(),
                reported.len()
            );
        }
        let reported: Vec<bool> = reported.iter().zip(&free).map(|(r, f)| *r && *f).collect();
        let reported_basis = || basis.shapes.iter().zip(&reported).filter(|(_, r)| **r).map(|(b, _)| b);
        let mut part_pixels = vec![false; basis.components() / 3];
        for b in reported_basis() {
            let peak = (0..part_pixels.len()).map(|p| squared_at(b, p)).fold(0.0, f32::max);
            for (p, m) in part_pixels.iter_mut().enumerate() {
                *m |= peak > 0.0 && squared_at(b, p) >= PART_PIXEL * peak;
            }
        }
        let range = reported_basis().map(|b| rms_over(&part_pixels, b)).fold(0.0, f32::max);
        Ok(Self { basis, free, reported, part_pixels, range })
    }

    /// How much `image` (rest motion in the basis's layout) moves the part: its RMS motion
    /// over the pixels the reported shapes move, as a share of the largest any of them makes
    /// there at full weight (0 where the fit reports no shape that moves anything).
    pub fn activity(&self, image: &[f32]) -> f32 {
        match self.range > 0.0 && image.len() == 3 * self.part_pixels.len() {
            true => rms_over(&self.part_pixels, image) / self.range,
            false => 0.0,
        }
    }

    /// The shapes the fit moves.
    pub fn free(&self) -> &[bool] {
        &self.free
    }

    /// The free shapes whose fitted weights the fit returns.
    pub fn reported(&self) -> &[bool] {
        &self.reported
    }

    /// The weights in `[0, 1]` minimising `|B w − image|² + λ Σ_reported H_kk (w_k − start_k)²`
    /// (`image`: rest-rasterized motion in the basis's layout, [`RigView::rest_motion`];
    /// `H = Bᵀ B`; `λ` = `prior`, [`READERS_PRIOR`] in retargeting) over the free shapes, the
    /// others kept at `start`'s; the reported shapes' weights, the others' as `start` has them,
    /// and where the image's part is still ([`STILL`]) blended back to `start`'s.
    pub fn fit(&self, image: &[f32], start: &[f32], prior: f64) -> Result<Vec<f32>> {
        let (k, components) = (self.basis.shapes.len(), self.basis.components());
        if start.len() != k || image.len() != components {
            fail!(
                Mismatch,
                "a fit of {k} shapes and {components} motion components was given {} weights and {} components",
                start.len(),
                image.len()
            );
        }
        if let Some(i) = image.iter().chain(start).position(|v| !v.is_finite()) {
            fail!("the part fit was given a non-finite value (at {i} of image and weights)");
        }
        if !(prior.is_finite() && prior >= 0.0) {
            fail!(Settings, "the readers' prior must be at least 0, not {prior}");
        }
        let mut w: Vec<f64> = start.iter().map(|x| x.clamp(0.0, 1.0) as f64).collect();
        // A still part has nothing to fit: the readers' weights stand.
        let (quiet, moving) = STILL;
        let t = ((self.activity(image) - quiet) / (moving - quiet)).clamp(0.0, 1.0) as f64;
        if t == 0.0 {
            return Ok(w.into_iter().map(|x| x as f32).collect());
        }
        let read = w.clone();
        let held: Vec<f64> =
            (0..k).map(|a| if self.reported[a] { prior * self.basis.gram[a * k + a] } else { 0.0 }).collect();
        self.basis.solve(&self.basis.project(image, &self.free), &self.free, &held, &read, &mut w, SETTLED);
        Ok(w.iter()
            .zip(&read)
            .zip(&self.reported)
            .map(|((x, r), reported)| match reported {
                true => (r + t * (x - r)) as f32,
                false => *r as f32,
            })
            .collect())
    }
}

/// Which shapes of a rig each kind of part holds ([`FaceParts::shapes_in`]).
struct PartShapes {
    mouth: Vec<bool>,
    brow: Vec<bool>,
    eye: Vec<bool>,
    /// In any eye or brow part, or in one of both.
    upper: Vec<bool>,
}

impl PartShapes {
    fn of(view: &RigView) -> Result<Self> {
        let parts = FaceParts::of(view.rig())?;
        let k = view.rig().shape_count();
        Ok(Self {
            mouth: parts.shapes_in(k, |p| p == PartKind::MouthAndJaw),
            brow: parts.shapes_in(k, |p| matches!(p, PartKind::Brow(_))),
            eye: parts.shapes_in(k, |p| matches!(p, PartKind::Eye(_))),
            upper: parts.shapes_in(k, PartKind::is_upper),
        })
    }
}

/// The squared length of pixel `p`'s motion in `image` (3 components per pixel).
fn squared_at(image: &[f32], p: usize) -> f32 {
    image[3 * p..3 * p + 3].iter().map(|x| x * x).sum()
}

/// The RMS motion of `image` over the pixels `mask` marks.
fn rms_over(mask: &[bool], image: &[f32]) -> f32 {
    let (sum, n) = mask
        .iter()
        .enumerate()
        .filter(|(_, m)| **m)
        .fold((0.0f64, 0usize), |(sum, n), (p, _)| (sum + squared_at(image, p) as f64, n + 1));
    (sum / n.max(1) as f64).sqrt() as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::view::View;

    fn ada() -> blendshape::Rig {
        blendshape::procedural::builtin("ada").unwrap().rig
    }

    fn motion_view() -> View {
        View { encoding: ImageEncoding::Motion, ..View::new(48, true) }
    }

    fn pose(rig: &blendshape::Rig, shapes: &[(&str, f32)]) -> Vec<f32> {
        let mut w = vec![0.0; rig.shape_count()];
        for (name, v) in shapes {
            w[rig.shape_index(name).unwrap()] = *v;
        }
        w
    }

    #[test]
    fn rest_motion_is_linear_in_the_weights() {
        let rig = ada();
        let on = motion_view().on(&rig);
        let mut r = raster::Renderer::new();
        let (a, b) =
            (pose(&rig, &[("jawOpen", 0.5)]), pose(&rig, &[("mouthSmileLeft", 0.7), ("browInnerUp", 0.4)]));
        let both: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x + y).collect();
        let (ma, mb, mab) = (
            on.rest_motion(&mut r, &a).unwrap(),
            on.rest_motion(&mut r, &b).unwrap(),
            on.rest_motion(&mut r, &both).unwrap(),
        );
        let scale = mab.iter().map(|m| m.abs()).fold(0.0, f32::max);
        assert!(scale > 0.01, "the pose moves the image: {scale}");
        let worst = ma.iter().zip(&mb).zip(&mab).map(|((x, y), z)| (x + y - z).abs()).fold(0.0, f32::max);
        assert!(worst < 0.02 * scale, "superposition off by {worst} of {scale}");
    }

    #[test]
    fn the_fit_recovers_a_pose_from_the_rigs_own_motion() {
        let rig = ada();
        let on = motion_view().on(&rig);
        let k = rig.shape_count();
        let truth = pose(&rig, &[("jawOpen", 0.4), ("browInnerUp", 0.6), ("eyeBlinkLeft", 0.7)]);
        let image = on.rest_motion(&mut raster::Renderer::new(), &truth).unwrap();
        let fit = PartFit::new(&on, vec![true; k]).unwrap();
        let got = fit.fit(&image, &vec![0.0; k], 0.0).unwrap();
        for (s, (g, w)) in got.iter().zip(&truth).enumerate() {
            assert!((g - w).abs() < 0.05, "shape {s}: {g} for {w}");
        }
    }

    #[test]
    fn the_brows_are_fitted_beside_the_eyes_and_a_blink_is_not_read_as_brow_motion() {
        let rig = ada();
        let on = motion_view().on(&rig);
        let fit = PartFit::brows(&on).unwrap();
        let index = |n: &str| rig.shape_index(n).unwrap();
        let (jaw, inner, blink) = (index("jawOpen"), index("browInnerUp"), index("eyeBlinkLeft"));
        assert!(fit.free()[inner] && fit.reported()[inner], "the brows are fitted and returned");
        assert!(fit.free()[blink] && !fit.reported()[blink], "the eyes are fitted beside them");
        assert!(!fit.free()[jaw], "the mouth is not the brows' fit's");
        // The source blinks harder than the readers read and raises its brows, which the
        // readers miss.
        let truth = pose(&rig, &[("eyeBlinkLeft", 0.9), ("eyeBlinkRight", 0.9), ("browInnerUp", 0.5)]);
        let image = on.rest_motion(&mut raster::Renderer::new(), &truth).unwrap();
        let start = pose(&rig, &[("eyeBlinkLeft", 0.3), ("eyeBlinkRight", 0.3), ("jawOpen", 0.2)]);
        let got = fit.fit(&image, &start, READERS_PRIOR).unwrap();
        for s in (0..rig.shape_count()).filter(|&s| !fit.reported()[s]) {
            assert_eq!(got[s], start[s], "shape {s} is not the brows' and keeps its start");
        }
        let brows: Vec<usize> = (0..rig.shape_count()).filter(|&s| fit.reported()[s]).collect();
        assert!(brows.len() >= 4, "{brows:?}");
        let error = |w: &[f32]| brows.iter().map(|&s| (w[s] - truth[s]).abs()).fold(0.0, f32::max);
        // Without a prior the brows are what the image shows; the readers' prior pulls them
        // part of the way back to their (zero) start and no further.
        let free = fit.fit(&image, &start, 0.0).unwrap();
        assert!(error(&free) < 0.05, "brows {:?}", brows.iter().map(|&s| free[s]).collect::<Vec<_>>());
        assert!(
            got[inner] > 0.25 && got[inner] <= free[inner] + 1e-4,
            "{} against {}",
            got[inner],
            free[inner]
        );
        // The same brows fitted with the eyes held at the readers' weights read the missed
        // blink as brow motion.
        let held = PartFit::new(&on, fit.reported().to_vec()).unwrap().fit(&image, &start, 0.0).unwrap();
        assert!(error(&held) > 2.0 * error(&free) + 0.02, "held {} beside {}", error(&held), error(&free));
        // Brows the image holds still are left as read.
        let jaw_only =
            on.rest_motion(&mut raster::Renderer::new(), &pose(&rig, &[("jawOpen", 0.6)])).unwrap();
        assert!(fit.activity(&jaw_only) < STILL.0, "{}", fit.activity(&jaw_only));
        assert_eq!(fit.fit(&jaw_only, &start, READERS_PRIOR).unwrap(), start);
    }

    #[test]
    fn only_the_mouth_moves_and_the_rest_keeps_its_start() {
        let rig = ada();
        let on = motion_view().on(&rig);
        let fit = PartFit::mouth(&on).unwrap();
        let (jaw, brow, blink) =
            ["jawOpen", "browInnerUp", "eyeBlinkLeft"].map(|n| rig.shape_index(n).unwrap()).into();
        assert!(fit.free()[jaw] && !fit.free()[brow] && !fit.free()[blink]);
        let truth = pose(&rig, &[("jawOpen", 0.4), ("mouthSmileLeft", 0.5), ("browInnerUp", 0.6)]);
        let image = on.rest_motion(&mut raster::Renderer::new(), &truth).unwrap();
        // The readers' brow is off and their mouth is shut: the brow stays as read, the mouth
        // is found.
        let start = pose(&rig, &[("browInnerUp", 0.3), ("eyeBlinkLeft", 0.2)]);
        let got = fit.fit(&image, &start, 0.0).unwrap();
        assert_eq!((got[brow], got[blink]), (0.3, 0.2));
        for name in ["jawOpen", "mouthSmileLeft"] {
            let s = rig.shape_index(name).unwrap();
            assert!((got[s] - truth[s]).abs() < 0.08, "{name}: {} for {}", got[s], truth[s]);
        }
        // Held hard to the readers, the free shapes keep their start too.
        let held = fit.fit(&image, &start, 1e9).unwrap();
        assert!(held.iter().zip(&start).all(|(h, s)| (h - s).abs() < 1e-3), "{held:?}");
        // A mouth moving under 2% of its range is left as read; past 4% it is fitted.
        let moved =
            |w: f32| on.rest_motion(&mut raster::Renderer::new(), &pose(&rig, &[("jawOpen", w)])).unwrap();
        let (still, open) = (moved(0.002), moved(0.5));
        assert!(fit.activity(&still) < STILL.0 && fit.activity(&open) > STILL.1);
        assert!(fit.activity(&moved(1.0)) <= 1.0 + 1e-4, "no free shape moves more than the range");
        let read = pose(&rig, &[("jawOpen", 0.3), ("mouthSmileLeft", 0.2)]);
        assert_eq!(fit.fit(&still, &read, 0.0).unwrap(), read);
        assert!((fit.fit(&open, &read, 0.0).unwrap()[jaw] - 0.5).abs() < 0.08);
        let nan = vec![f32::NAN; image.len()];
        assert!(matches!(fit.fit(&nan, &start, 0.0), Err(crate::Error::Input(_))));
    }
}
