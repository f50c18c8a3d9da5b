//! Expression-space sampling for training data (the paper's Discussion): sparse valid random
//! poses and smooth random animations, every one seeded.
//!
//! Validity is per-shape ranges plus two kinds of constraints:
//! - `at_most(a, b)`: `w_a ≤ w_b` (ICT's `mouthClose` only makes sense on top of `jawOpen`);
//! - `exclusive(a, b)`: `w_a · w_b = 0` (an eye cannot look left and right at once).

use crate::animation::Animation;
use crate::error::{AnimationError, RigError};
use crate::names::{channel_key, ChannelKey, Side};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Ranges and constraints over a rig's weights.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpressionSpace {
    names: Vec<String>,
    ranges: Vec<(f32, f32)>,
    at_most: Vec<(usize, usize)>,
    exclusive: Vec<(usize, usize)>,
    /// Left/right pairs by name (`(left, right)`), moved together by [`crate::PoseMixture`].
    side_pairs: Vec<(usize, usize)>,
    /// Blink shapes by name.
    blinks: Vec<usize>,
    /// Which shapes are lower-face, from the rig's geometry ([`Self::with_face_regions`]).
    lower_face: Option<Vec<bool>>,
    /// Expected number of active shapes in a sampled pose.
    pub active_shapes: f32,
}

/// How random animations move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnimationStyle {
    /// Shortest and longest gap between keyframes, in frames.
    pub key_gap: (usize, usize),
    /// Probability that a keyframe is the neutral pose (so faces come back to rest).
    pub neutral_probability: f64,
}

impl Default for AnimationStyle {
    fn default() -> Self {
        Self { key_gap: (8, 30), neutral_probability: 0.2 }
    }
}

/// Constraints every ARKit-like rig obeys, by channel key.
const AT_MOST: &[(&str, &str)] = &[("mouthclose", "jawopen")];
const EXCLUSIVE: &[(&str, &str)] = &[
    ("eyelookin", "eyelookout"),
    ("eyelookup", "eyelookdown"),
    ("eyeblink", "eyewide"),
    ("mouthsmile", "mouthfrown"),
    ("browdown", "browouterup"),
    ("jaw", "jaw"), // jawLeft / jawRight: same base, opposite sides
    ("mouth", "mouth"),
];

impl ExpressionSpace {
    /// Every weight in `[0, 1]`, no constraints.
    pub fn unconstrained<S: AsRef<str>>(names: &[S]) -> Self {
        let (side_pairs, blinks) = crate::layout::name_structure(names);
        Self {
            names: names.iter().map(|s| s.as_ref().to_string()).collect(),
            ranges: vec![(0.0, 1.0); names.len()],
            at_most: Vec::new(),
            exclusive: Vec::new(),
            side_pairs,
            blinks,
            lower_face: None,
            active_shapes: 3.0,
        }
    }

    /// The same space, knowing which of `rig`'s shapes are lower-face
    /// ([`crate::layout::lower_face_shapes`]), so speech poses move only those. A rig with
    /// other shapes than the space is left without regions.
    pub fn with_face_regions(mut self, rig: &crate::Rig) -> Self {
        if rig.shape_names().eq(self.names.iter().map(String::as_str)) {
            self.lower_face = Some(crate::layout::lower_face_shapes(rig));
        }
        self
    }

    /// `[0, 1]` ranges plus the ARKit constraints found among `names` (any naming convention):
    /// `mouthClose ≤ jawOpen`; look in/out, look up/down, blink/wide, smile/frown, brow down/up
    /// exclusive per side; jaw and mouth left/right exclusive.
    pub fn for_names<S: AsRef<str>>(names: &[S]) -> Self {
        let mut space = Self::unconstrained(names);
        let keys: Vec<ChannelKey> = names.iter().map(|n| channel_key(n.as_ref())).collect();
        let find = |base: &str, side: Side| keys.iter().position(|k| k.base == base && k.side == side);
        for &(a, b) in AT_MOST {
            for side in [Side::Both, Side::Left, Side::Right] {
                if let (Some(i), Some(j)) = (find(a, side), find(b, side).or_else(|| find(b, Side::Both))) {
                    space.at_most.push((i, j));
                }
            }
        }
        for &(a, b) in EXCLUSIVE {
            if a == b {
                if let (Some(i), Some(j)) = (find(a, Side::Left), find(b, Side::Right)) {
                    space.exclusive.push((i, j));
                }
                continue;
            }
            for side in [Side::Both, Side::Left, Side::Right] {
                if let (Some(i), Some(j)) = (find(a, side), find(b, side)) {
                    space.exclusive.push((i, j));
                }
            }
        }
        space
    }

    fn index(&self, name: &str) -> Result<usize, RigError> {
        self.names.iter().position(|n| n == name).ok_or_else(|| RigError::Shape {
            shape: name.to_string(),
            message: "no such shape in the expression space".into(),
        })
    }

    /// Sets the valid range of one shape.
    pub fn with_range(mut self, name: &str, min: f32, max: f32) -> Result<Self, RigError> {
        let k = self.index(name)?;
        if !(min.is_finite() && max.is_finite() && min <= max) {
            return Err(RigError::Shape { shape: name.into(), message: format!("bad range [{min}, {max}]") });
        }
        self.ranges[k] = (min, max);
        Ok(self)
    }

    /// Adds `w_a ≤ w_b`.
    pub fn with_at_most(mut self, a: &str, b: &str) -> Result<Self, RigError> {
        let pair = (self.index(a)?, self.index(b)?);
        self.at_most.push(pair);
        Ok(self)
    }

    /// Adds `w_a · w_b = 0`.
    pub fn with_exclusive(mut self, a: &str, b: &str) -> Result<Self, RigError> {
        let pair = (self.index(a)?, self.index(b)?);
        self.exclusive.push(pair);
        Ok(self)
    }

    /// Shape names, in weight order.
    pub fn names(&self) -> &[String] {
        &self.names
    }
    /// The `w_a ≤ w_b` pairs.
    pub fn at_most_pairs(&self) -> &[(usize, usize)] {
        &self.at_most
    }
    /// The exclusive pairs.
    pub fn exclusive_pairs(&self) -> &[(usize, usize)] {
        &self.exclusive
    }
    /// The rest pose: every weight at 0, or at its range's nearest end.
    pub fn rest(&self) -> Vec<f32> {
        self.ranges.iter().map(|&(lo, hi)| 0.0f32.clamp(lo, hi)).collect()
    }
    /// Each shape's valid range.
    pub fn ranges(&self) -> &[(f32, f32)] {
        &self.ranges
    }
    /// Left/right pairs found in the names, `(left, right)`.
    pub fn side_pairs(&self) -> &[(usize, usize)] {
        &self.side_pairs
    }
    /// Blink shapes found in the names.
    pub fn blink_shapes(&self) -> &[usize] {
        &self.blinks
    }
    /// Which shapes are lower-face, when known ([`Self::with_face_regions`]).
    pub fn lower_face(&self) -> Option<&[bool]> {
        self.lower_face.as_deref()
    }

    /// Whether `w` satisfies every range and constraint.
    pub fn is_valid(&self, w: &[f32]) -> bool {
        w.len() == self.names.len()
            && w.iter().zip(&self.ranges).all(|(&v, &(lo, hi))| lo <= v && v <= hi)
            && self.at_most.iter().all(|&(a, b)| w[a] <= w[b])
            && self.exclusive.iter().all(|&(a, b)| w[a] == 0.0 || w[b] == 0.0)
    }

    /// Makes `w` valid: clamps into ranges, keeps only the larger of an exclusive pair, then
    /// lowers `w_a` to `w_b` for each `at_most` pair (repeated so chains settle).
    pub fn project(&self, w: &mut [f32]) {
        for (v, &(lo, hi)) in w.iter_mut().zip(&self.ranges) {
            *v = v.clamp(lo, hi);
        }
        for &(a, b) in &self.exclusive {
            if w[a] >= w[b] {
                w[b] = 0.0;
            } else {
                w[a] = 0.0;
            }
        }
        self.settle_at_most(w);
    }

    fn settle_at_most(&self, w: &mut [f32]) {
        for _ in 0..=self.at_most.len() {
            let mut changed = false;
            for &(a, b) in &self.at_most {
                if w[a] > w[b] {
                    w[a] = w[b];
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
    }

    /// One sparse valid pose: each shape is active with probability `active_shapes / K`, its
    /// value uniform in its range, then [`ExpressionSpace::project`]ed.
    pub fn sample_pose(&self, rng: &mut impl Rng) -> Vec<f32> {
        self.sample_pose_with(self.active_shapes, rng)
    }

    /// [`Self::sample_pose`] with `active_shapes` expected active shapes.
    pub(crate) fn sample_pose_with(&self, active_shapes: f32, rng: &mut impl Rng) -> Vec<f32> {
        let k = self.names.len();
        let p = (active_shapes as f64 / k.max(1) as f64).clamp(0.0, 1.0);
        let mut w: Vec<f32> = self
            .ranges
            .iter()
            .map(|&(lo, hi)| {
                let rest = 0.0f32.clamp(lo, hi);
                if rng.random_bool(p) {
                    lo + (hi - lo) * rng.random::<f32>()
                } else {
                    rest
                }
            })
            .collect();
        self.project(&mut w);
        w
    }

    /// `count` poses, frame-major, from `seed`.
    pub fn sample_poses(&self, count: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..count).flat_map(|_| self.sample_pose(&mut rng)).collect()
    }

    /// A smooth random animation of `frames` frames: sparse poses at random keyframes, eased
    /// (smoothstep) in between (see [`Self::interpolate_keys`]). Errors on a frame rate that is
    /// not positive or a space without shapes.
    pub fn sample_animation(
        &self,
        frames: usize,
        frame_rate: f32,
        style: AnimationStyle,
        seed: u64,
    ) -> Result<Animation, AnimationError> {
        check_generated_frames(frames)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let rest = self.rest();
        let (gap_lo, gap_hi) = (style.key_gap.0.max(1), style.key_gap.1.max(style.key_gap.0.max(1)));
        let mut keys: Vec<(usize, Vec<f32>)> = vec![(0, rest.clone())];
        while keys.last().expect("one key").0 < frames.saturating_sub(1) {
            let at = keys.last().expect("one key").0 + rng.random_range(gap_lo..=gap_hi);
            let pose = if rng.random_bool(style.neutral_probability) {
                rest.clone()
            } else {
                self.sample_pose(&mut rng)
            };
            keys.push((at, pose));
        }
        Animation::new(self.names.clone(), frame_rate, self.interpolate_keys(&keys, frames))
    }

    /// Frames `0..frames` (frame-major values) through key poses `keys` (frame, pose; the first
    /// at frame 0, increasing), eased (smoothstep) in between and held after the last key.
    /// Exclusive pairs are interpolated as one signed value `s = w_a − w_b` so they stay
    /// exclusive and continuous; `at_most` is applied per frame.
    pub fn interpolate_keys(&self, keys: &[(usize, Vec<f32>)], frames: usize) -> Vec<f32> {
        let k = self.names.len();
        let mut values = Vec::with_capacity(frames * k);
        let mut seg = 0;
        for f in 0..frames {
            while seg + 1 < keys.len() && keys[seg + 1].0 < f {
                seg += 1;
            }
            let (f0, w0) = &keys[seg];
            let (f1, w1) = keys.get(seg + 1).unwrap_or(&keys[seg]);
            let t = if f1 > f0 { ((f - f0) as f32 / (f1 - f0) as f32).min(1.0) } else { 0.0 };
            let t = t * t * (3.0 - 2.0 * t);
            let mut w: Vec<f32> = w0.iter().zip(w1).map(|(a, b)| a + (b - a) * t).collect();
            for &(a, b) in &self.exclusive {
                let s0 = w0[a] - w0[b];
                let s = s0 + (w1[a] - w1[b] - s0) * t;
                w[a] = s.max(0.0);
                w[b] = (-s).max(0.0);
            }
            self.settle_at_most(&mut w);
            values.extend_from_slice(&w);
        }
        values
    }
}

/// The most frames a generated take has: over four hours at 60 frames/s; more is a typo, not
/// a take (and would be allocated before a frame is drawn).
pub const MAX_GENERATED_FRAMES: usize = 1_000_000;

/// Errors unless `frames` is at most [`MAX_GENERATED_FRAMES`].
pub(crate) fn check_generated_frames(frames: usize) -> Result<(), AnimationError> {
    if frames > MAX_GENERATED_FRAMES {
        return Err(AnimationError::Invalid(format!(
            "{frames} frames: a generated take has at most {MAX_GENERATED_FRAMES}"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arkit_space() -> ExpressionSpace {
        ExpressionSpace::for_names(&[
            "jawOpen",
            "mouthClose",
            "eyeLookIn_L",
            "eyeLookOut_L",
            "jawLeft",
            "jawRight",
            "eyeBlink_L",
        ])
    }

    #[test]
    fn finds_arkit_constraints_in_any_convention() {
        let s = arkit_space();
        assert_eq!(s.at_most_pairs(), &[(1, 0)]);
        assert!(s.exclusive_pairs().contains(&(2, 3)));
        assert!(s.exclusive_pairs().contains(&(4, 5)));
        let live = ExpressionSpace::for_names(&["JawOpen", "MouthClose", "EyeLookInLeft", "EyeLookOutLeft"]);
        assert_eq!(live.at_most_pairs(), &[(1, 0)]);
        assert_eq!(live.exclusive_pairs(), &[(2, 3)]);
    }

    #[test]
    fn poses_are_valid_sparse_and_seeded() {
        let s = arkit_space();
        let a = s.sample_poses(500, 7);
        assert_eq!(a, s.sample_poses(500, 7));
        assert_ne!(a, s.sample_poses(500, 8));
        assert!(a.chunks(7).all(|w| s.is_valid(w)));
        let active = a.iter().filter(|&&v| v > 0.0).count() as f32 / 500.0;
        assert!(active > 1.0 && active < 4.0, "{active} active shapes per pose");
    }

    #[test]
    fn animations_are_valid_and_smooth() {
        let s = arkit_space();
        let anim = s.sample_animation(300, 30.0, AnimationStyle::default(), 3).unwrap();
        assert_eq!(anim, s.sample_animation(300, 30.0, AnimationStyle::default(), 3).unwrap());
        assert_eq!(anim.frame_count(), 300);
        let mut max_step = 0.0f32;
        for f in 0..300 {
            assert!(s.is_valid(anim.frame(f)), "frame {f}: {:?}", anim.frame(f));
            if f > 0 {
                for (a, b) in anim.frame(f).iter().zip(anim.frame(f - 1)) {
                    max_step = max_step.max((a - b).abs());
                }
            }
        }
        // With keyframes at least 8 frames apart, a smoothstep moves at most 1.5/8 per frame.
        assert!(max_step <= 1.5 / 8.0 + 1e-5, "max step {max_step}");
        assert!(anim.values().iter().any(|&v| v > 0.3), "animation never moves");
    }

    #[test]
    fn short_takes_and_bad_rates_do_not_panic() {
        let s = arkit_space();
        for frames in [0, 1, 2] {
            let anim = s.sample_animation(frames, 30.0, AnimationStyle::default(), 1).unwrap();
            assert_eq!(anim.frame_count(), frames);
        }
        for fps in [0.0, -1.0, f32::NAN] {
            assert!(s.sample_animation(10, fps, AnimationStyle::default(), 1).is_err());
        }
        let empty = ExpressionSpace::for_names::<&str>(&[]);
        assert!(empty.sample_animation(10, 30.0, AnimationStyle::default(), 1).is_err());
    }
}
