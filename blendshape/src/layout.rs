//! What a rig's shapes are, read off the rig itself: which move the lower face (from the
//! geometry), which pair left with right and which close the eyes (from the names). Both the
//! expression space ([`crate::sampling`]) and the pose mixture ([`crate::mixture`]) read them.

use crate::names::{channel_key, Side};
use crate::rig::{Delta, Rig};

/// Whether each shape of `rig` is a lower-face shape: the centroid of the vertices it moves most
/// (at least half its own largest displacement) lies in the lower half of the span between the
/// lowest and the highest such centroid over the rig's shapes (y up). Mouth, jaw and cheek-puff
/// shapes are; eye, brow and nose shapes are not; shapes that move nothing are not.
pub fn lower_face_shapes(rig: &Rig) -> Vec<bool> {
    let squared = |o: &[f32; 3]| o[0] * o[0] + o[1] * o[1] + o[2] * o[2];
    let overall = rig.shapes().iter().map(|s| s.delta.max_offset()).fold(0.0f32, f32::max);
    let centroids: Vec<Option<f32>> = rig
        .shapes()
        .iter()
        .map(|shape| {
            let most = shape.delta.max_offset();
            if most <= overall * 1e-2 || most == 0.0 {
                return None;
            }
            let threshold = most * most * 0.25;
            let (mut sum, mut n) = (0.0f64, 0usize);
            let mut eat = |i: usize, o: &[f32; 3]| {
                if squared(o) >= threshold {
                    sum += rig.neutral()[i][1] as f64;
                    n += 1;
                }
            };
            match &shape.delta {
                Delta::Dense(d) => d.iter().enumerate().for_each(|(i, o)| eat(i, o)),
                Delta::Sparse { indices, offsets } => {
                    indices.iter().zip(offsets).for_each(|(&i, o)| eat(i as usize, o))
                }
            }
            (n > 0).then(|| (sum / n as f64) as f32)
        })
        .collect();
    let (lo, hi) = centroids
        .iter()
        .flatten()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &y| (lo.min(y), hi.max(y)));
    let middle = 0.5 * (lo + hi);
    centroids.iter().map(|c| c.is_some_and(|y| y < middle)).collect()
}

/// Left/right pairs among `names` (same base, one `Left`, one `Right`), and the blink shapes
/// (`eyeBlink…`, `…eye…closure…`, `…eye…close…` on a side or both).
pub(crate) fn name_structure<S: AsRef<str>>(names: &[S]) -> (Vec<(usize, usize)>, Vec<usize>) {
    let keys: Vec<_> = names.iter().map(|n| channel_key(n.as_ref())).collect();
    let mut pairs = Vec::new();
    for (i, a) in keys.iter().enumerate() {
        if a.side == Side::Left {
            if let Some(j) = keys.iter().position(|b| b.side == Side::Right && b.base == a.base) {
                pairs.push((i, j));
            }
        }
    }
    let blinks = keys
        .iter()
        .enumerate()
        .filter(|(_, k)| k.base.contains("blink") || (k.base.contains("eye") && k.base.contains("clos")))
        .map(|(i, _)| i)
        .collect();
    (pairs, blinks)
}
