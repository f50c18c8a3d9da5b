//! The reenactment figure the patch experiments print (`patch_reenact`, `context_reenact`).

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
