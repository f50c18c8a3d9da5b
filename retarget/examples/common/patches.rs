//! What the patch experiments (`patch_reenact`, `context_reenact`) share: the region's patch
//! datasets beside a bundle's own, and the reenactment figure they print.

use retarget::dataset::{build, Dataset, DatasetSpec, FrameSource, View};
use retarget::fit::Recipe;
use std::path::Path;

/// The bundle's patch dataset `DIR/data/FOLDER` of `rig` in `patch`: the recipe's poses, frames
/// and the bundle's seed, so frame `i` is the pose of the whole-face datasets' frame `i` (and,
/// with their jitter in `patch`, a window of its frame). Built (resumably) unless complete;
/// `FOLDER` names the role, view, region, side and box (`target-still-patch-mouth-64`).
pub fn patch_dataset(
    dir: &Path,
    recipe: &Recipe,
    seed: u64,
    (rig, spec): (&blendshape::Rig, &retarget::RigSpec),
    patch: View,
    folder: &str,
) -> retarget::Result<Dataset> {
    let space = spec.expression_space(rig)?;
    let dataset = DatasetSpec { frames: recipe.frames, seed, view: patch };
    let out = dir.join("data").join(folder);
    build(rig, &FrameSource::Mixture(space, recipe.poses), &dataset, &out, None, |_, _| {})?;
    Dataset::open(&out)
}

/// Mean absolute difference (0..1) of `made` against `truth` over the pixels where `truth`
/// differs from `neutral` (by more than 2 in some channel), and the neutral's own there.
pub fn where_it_shows(truth: &[Vec<u8>], made: &[Vec<u8>], neutral: &[u8]) -> (f64, f64) {
    let (mut ours, mut still, mut n) = (0.0f64, 0.0f64, 0usize);
    for (truth, made) in truth.iter().zip(made) {
        for p in 0..truth.len() / 3 {
            let px = |img: &[u8]| [img[3 * p], img[3 * p + 1], img[3 * p + 2]];
            let (t, z) = (px(truth), px(neutral));
            if t.iter().zip(&z).any(|(a, b)| a.abs_diff(*b) > 2) {
                let m = px(made);
                for c in 0..3 {
                    ours += (t[c] as f64 - m[c] as f64).abs() / 255.0;
                    still += (t[c] as f64 - z[c] as f64).abs() / 255.0;
                }
                n += 3;
            }
        }
    }
    let n = n.max(1) as f64;
    (ours / n, still / n)
}
