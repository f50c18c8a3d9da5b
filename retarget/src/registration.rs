//! Registering the source rig's motion images onto the target rig's layout by the rigs'
//! shapes, with no correspondences and no draw of poses.
//!
//! The target's reader learnt its rig's motion where its rig makes it; the source's motion has
//! to be laid over that layout ([`Alignment`], a stretch and shift per axis). The rule: the
//! alignment under which the target's shapes explain the source's shapes best. Each source
//! shape's motion at full weight, aligned, is fitted by the target's whole basis (the
//! box-constrained least squares of [`MotionBasis::unexplained`]); the alignment's score is the
//! mean share left unexplained. A mouth laid a few pixels off the target's mouth, or eyes
//! between its eyes and brows, leave motion no target shape makes, so the score sees the whole
//! 2-D layout at once — where activity profiles along each axis have near-equal maxima for
//! layouts pixels apart, and which one a draw of poses picks changes with the draw.
//!
//! [`register_by_shapes`] searches the four numbers coarse to fine from the identity, one at a
//! time (per axis a line of stretches, then of centre shifts, each round repeated while it
//! improves).
//!
//! ```no_run
//! use retarget::recipe::Recipe;
//! use retarget::registration::register_by_shapes;
//! # fn main() -> retarget::Result<()> {
//! let ada = blendshape::procedural::builtin("ada").unwrap().rig;
//! let ben = blendshape::procedural::builtin("ben").unwrap().rig;
//! let view = Recipe::recommended().view();
//! let alignment = register_by_shapes(&view.on(&ada), &view.on(&ben))?;
//! println!("rows {:?}, columns {:?}", alignment.rows, alignment.columns);
//! # Ok(()) }
//! ```

use crate::error::fail;
use crate::refine::MotionBasis;
use crate::view::{align_motion_values, RigView};
use crate::Result;
use autoenc::align::{Alignment, AxisMap};
use rayon::prelude::*;

/// The search's rounds: the largest relative stretch and the largest centre shift (share of
/// the image side) each round's grid tries either way of the current map.
const ROUNDS: [(f32, f32); 5] = [(0.16, 0.19), (0.08, 0.094), (0.04, 0.047), (0.02, 0.023), (0.01, 0.012)];
/// Points tried either side of the current value, per round and number.
const GRID: i32 = 4;
/// Times a round may move the map before the next, finer one starts.
const ROUND_REPEATS: usize = 3;

/// The [`Alignment`] of `source`'s motion images (both views motion views of one size) onto
/// `target`'s layout under which the target's shapes explain the source's best.
pub fn register_by_shapes(source: &RigView, target: &RigView) -> Result<Alignment> {
    let side = source.view().size;
    if target.view().size != side {
        fail!(Mismatch, "cannot register {side}² motion images onto {}² ones", target.view().size);
    }
    let (source, target) = (MotionBasis::of(source)?, MotionBasis::of(target)?);
    register_motion(source.shapes(), &target, side)
}

/// The [`Alignment`] of the `side`² motion images `source` onto `target`'s layout that
/// [`unexplained`] scores lowest (see the module's overview; images that do not move are left
/// out). Ties keep the map found first, so equal sets give the identity.
pub fn register_motion(source: &[Vec<f32>], target: &MotionBasis, side: usize) -> Result<Alignment> {
    if let Some(bad) = source.iter().position(|m| m.len() != target.components()) {
        fail!(
            Mismatch,
            "source motion image {bad} has {} components, the target's basis {}",
            source[bad].len(),
            target.components()
        );
    }
    let moving: Vec<&Vec<f32>> = source.iter().filter(|m| m.iter().any(|v| *v != 0.0)).collect();
    if moving.is_empty() {
        fail!("no source shape moves the image: there is no motion to register");
    }
    let score = |a: &Alignment| unexplained(&moving, target, side, a);
    let n = side as f32;
    let mut best = (score(&Alignment::default()), Alignment::default());
    for (stretch, shift) in ROUNDS {
        for _ in 0..ROUND_REPEATS {
            let before = best.1;
            // Each axis's stretch, then its centre: the source position the aligned image's
            // centre samples, held while the stretch changes.
            for (rows, stretching) in [(true, true), (true, false), (false, true), (false, false)] {
                let current = if rows { best.1.rows } else { best.1.columns };
                let centre = current.scale * n / 2.0 + current.offset;
                for i in (-GRID..=GRID).filter(|&i| i != 0) {
                    let step = i as f32 / GRID as f32;
                    let (scale, at) = match stretching {
                        true => (current.scale * (1.0 + stretch * step), centre),
                        false => (current.scale, centre + shift * n * step),
                    };
                    let map = AxisMap { scale, offset: at - scale * n / 2.0 };
                    let candidate = match rows {
                        true => Alignment { rows: map, ..best.1 },
                        false => Alignment { columns: map, ..best.1 },
                    };
                    let s = score(&candidate);
                    if s < best.0 {
                        best = (s, candidate);
                    }
                }
            }
            if best.1 == before {
                break;
            }
        }
    }
    Ok(best.1)
}

/// The mean over `source`'s motion images of the share of their motion, aligned by
/// `alignment`, that `target`'s shapes leave unexplained ([`MotionBasis::unexplained`]; an
/// image aligned out of the frame counts as wholly unexplained).
pub fn unexplained(source: &[&Vec<f32>], target: &MotionBasis, side: usize, alignment: &Alignment) -> f64 {
    let shares: Vec<f64> = source
        .par_iter()
        .map(|m| target.unexplained(&align_motion_values(m, side, alignment)).unwrap_or(1.0))
        .collect();
    shares.iter().sum::<f64>() / shares.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::view::{ImageEncoding, View};

    fn basis(rig: &str, side: usize) -> MotionBasis {
        let rig = blendshape::procedural::builtin(rig).unwrap().rig;
        let view = View { encoding: ImageEncoding::Motion, ..View::new(side, true) };
        MotionBasis::of(&view.on(&rig)).unwrap()
    }

    #[test]
    fn a_rig_registers_onto_itself_as_the_identity_and_a_known_warp_is_undone() {
        let side = 32;
        let ada = basis("ada", side);
        assert_eq!(register_motion(ada.shapes(), &ada, side).unwrap(), Alignment::default());
        // The same rig's motion drawn taller, lower and narrower: the registration finds the
        // map back, within a pixel over the face.
        let warp = Alignment {
            rows: AxisMap { scale: 0.9, offset: 2.5 },
            columns: AxisMap { scale: 1.1, offset: -2.0 },
        };
        let warped: Vec<Vec<f32>> =
            ada.shapes().iter().map(|m| align_motion_values(m, side, &warp)).collect();
        let found = register_motion(&warped, &ada, side).unwrap();
        let back = warp.inverse();
        let at = |m: AxisMap, p: f32| m.scale * p + m.offset;
        for p in [8.0, 16.0, 24.0] {
            for (axis, f, b) in [("rows", found.rows, back.rows), ("columns", found.columns, back.columns)] {
                assert!((at(f, p) - at(b, p)).abs() < 1.0, "{axis} at {p}: {found:?} for {back:?}");
            }
        }
        let moving: Vec<&Vec<f32>> = warped.iter().filter(|m| m.iter().any(|v| *v != 0.0)).collect();
        let (unaligned, aligned) = (
            unexplained(&moving, &ada, side, &Alignment::default()),
            unexplained(&moving, &ada, side, &found),
        );
        assert!(aligned < 0.5 * unaligned, "{aligned} left aligned, {unaligned} as drawn");
    }

    #[test]
    fn the_unexplained_share_is_zero_for_the_rigs_own_pose_and_one_for_motion_it_cannot_make() {
        let ben = basis("ben", 32);
        let k = ben.shapes().len();
        let pose: Vec<f32> = (0..ben.components())
            .map(|c| (0..k).map(|s| ben.shapes()[s][c] * (s % 3) as f32 * 0.3).sum())
            .collect();
        assert!(ben.unexplained(&pose).unwrap() < 1e-3, "{:?}", ben.unexplained(&pose));
        // Motion where no shape moves the image: nothing explains it.
        let still = (0..ben.components() / 3)
            .find(|&p| ben.shapes().iter().all(|b| b[3 * p..3 * p + 3].iter().all(|v| *v == 0.0)))
            .expect("a pixel no shape moves");
        let mut elsewhere = vec![0.0; ben.components()];
        elsewhere[3 * still + 1] = 0.05;
        assert_eq!(ben.unexplained(&elsewhere), Some(1.0));
        // Half of that beside the pose leaves about a third of the whole unexplained.
        let mut both = pose.clone();
        let energy: f32 = pose.iter().map(|v| v * v).sum();
        both[3 * still + 1] = energy.sqrt() / 2.0f32.sqrt();
        let share = ben.unexplained(&both).unwrap();
        assert!((share - 1.0 / 3.0).abs() < 0.01, "{share}");
        assert_eq!(ben.unexplained(&vec![0.0; ben.components()]), None);
    }
}
