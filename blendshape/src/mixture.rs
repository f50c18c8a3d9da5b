//! Training poses that look like performances: a seeded mixture of pose *regimes*, and generated
//! takes of distinct styles for evaluation.
//!
//! A performance is mostly rest, small movement and speech, with now and then a large
//! expression; sparse random poses (a few shapes at uniform weights) or dense ones (many shapes
//! at once) each cover one corner of that. [`PoseMixture`] draws each pose from one regime:
//!
//! | regime | what a pose is |
//! |---|---|
//! | `neutral` | the rest pose, exactly |
//! | `subtle` | 1–3 shapes at up to 0.25 of their range, sometimes a blink of both eyes |
//! | `speech` | lower-face shapes only (≈ 4 active, up to 0.6 of their range), sometimes a blink |
//! | `sparse` | each shape on with probability 3 / K, uniform in its range (the paper's sparse poses) |
//! | `dense` | the same with 15 / K |
//!
//! and then, with probability `symmetry`, gives each left/right pair one value (the larger side's,
//! the other side at 75–100% of it), as faces mostly move both sides together. Every pose is
//! projected onto the [`ExpressionSpace`]'s ranges and constraints.
//!
//! Which shapes are lower-face is read off the rig's geometry, not its names
//! ([`crate::layout::lower_face_shapes`]); blinks and sides come from the names (`eyeBlink…`, `…-closure`,
//! `Left`/`_L`, …) and are simply absent where the names do not say.
//!
//! [`TakeStyle`]s (`blinks`, `speech`, `sparse`, `dense`) turn regimes into smooth animations for
//! an evaluation suite.

use crate::animation::Animation;
use crate::error::AnimationError;
use crate::sampling::ExpressionSpace;
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Expected active shapes of a `sparse` pose.
pub const SPARSE_ACTIVE: f32 = 3.0;
/// Expected active shapes of a `dense` pose.
pub const DENSE_ACTIVE: f32 = 15.0;
/// Largest fraction of a shape's range a `subtle` pose uses.
pub const SUBTLE_MAX: f32 = 0.25;
/// Largest fraction of a shape's range a `speech` pose uses.
pub const SPEECH_MAX: f32 = 0.6;
/// Expected active lower-face shapes of a `speech` pose.
pub const SPEECH_ACTIVE: f32 = 4.0;

/// One kind of pose; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Regime {
    Neutral,
    Subtle,
    Speech,
    Sparse,
    Dense,
}

impl Regime {
    /// Every regime, in the order [`PoseMixture`] lists them.
    pub const ALL: [Regime; 5] =
        [Regime::Neutral, Regime::Subtle, Regime::Speech, Regime::Sparse, Regime::Dense];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Regime::Neutral => "neutral",
            Regime::Subtle => "subtle",
            Regime::Speech => "speech",
            Regime::Sparse => "sparse",
            Regime::Dense => "dense",
        }
    }
}

/// A mixture of pose regimes: each pose comes from regime `r` with probability
/// `weights[r] / Σ weights`; then left/right pairs get one value with probability `symmetry`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseMixture {
    /// Relative frequency of each regime, in [`Regime::ALL`] order.
    pub weights: [f32; 5],
    /// Probability that a pose moves both sides of each left/right pair together.
    pub symmetry: f32,
}

impl PoseMixture {
    /// Only `regime`, no symmetry step: `sparse` and `dense` give exactly the poses of
    /// [`ExpressionSpace::sample_poses`] with 3 and 15 active shapes.
    pub fn only(regime: Regime) -> Self {
        let mut weights = [0.0; 5];
        weights[Regime::ALL.iter().position(|&r| r == regime).expect("listed")] = 1.0;
        Self { weights, symmetry: 0.0 }
    }

    /// The performance-like mixture: 10% rest, 25% subtle, 25% speech, 20% sparse, 20% dense,
    /// both sides together 60% of the time.
    pub fn performance() -> Self {
        Self { weights: [0.10, 0.25, 0.25, 0.20, 0.20], symmetry: 0.6 }
    }

    /// The single regime this mixture is, if it is one without the symmetry step.
    fn single(&self) -> Option<Regime> {
        let on: Vec<usize> = (0..5).filter(|&i| self.weights[i] > 0.0).collect();
        (on.len() == 1 && self.symmetry == 0.0).then(|| Regime::ALL[on[0]])
    }

    /// Draws one valid pose of `space`.
    pub fn sample_pose(&self, space: &ExpressionSpace, rng: &mut impl Rng) -> Vec<f32> {
        let regime = match self.single() {
            Some(r) => r,
            None => {
                let total: f32 = self.weights.iter().sum();
                let mut u = rng.random::<f32>() * total;
                let mut pick = Regime::Dense;
                for (i, &w) in self.weights.iter().enumerate() {
                    if w > 0.0 && u < w {
                        pick = Regime::ALL[i];
                        break;
                    }
                    u -= w;
                }
                pick
            }
        };
        let mut w = regime_pose(space, regime, rng);
        if self.symmetry > 0.0 && regime != Regime::Neutral && rng.random_bool(self.symmetry as f64) {
            for &(l, r) in space.side_pairs() {
                let (hi, lo) = if w[l] >= w[r] { (l, r) } else { (r, l) };
                if w[hi] > 0.0 {
                    w[lo] = w[hi] * (0.75 + 0.25 * rng.random::<f32>());
                }
            }
        }
        space.project(&mut w);
        w
    }

    /// `count` poses, frame-major, from `seed`.
    pub fn sample_poses(&self, space: &ExpressionSpace, count: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..count).flat_map(|_| self.sample_pose(space, &mut rng)).collect()
    }
}

impl Default for PoseMixture {
    fn default() -> Self {
        Self::performance()
    }
}

impl std::fmt::Display for PoseMixture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(r) = self.single() {
            return write!(f, "{}", r.name());
        }
        for (r, w) in Regime::ALL.iter().zip(&self.weights) {
            write!(f, "{}={w},", r.name())?;
        }
        write!(f, "symmetry={}", self.symmetry)
    }
}

/// `sparse`, `dense`, `performance`, or `REGIME=WEIGHT,…[,symmetry=P]` (regimes not named get
/// weight 0, symmetry 0 unless given).
impl std::str::FromStr for PoseMixture {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "performance" => return Ok(Self::performance()),
            "sparse" => return Ok(Self::only(Regime::Sparse)),
            "dense" => return Ok(Self::only(Regime::Dense)),
            _ => {}
        }
        let mut mixture = Self { weights: [0.0; 5], symmetry: 0.0 };
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (name, value) = part.split_once('=').ok_or_else(|| {
                format!("`{part}`: expected sparse, dense, performance or REGIME=WEIGHT pairs")
            })?;
            let value: f32 =
                value.trim().parse().map_err(|_| format!("`{value}` is not a number (in `{part}`)"))?;
            if !(value.is_finite() && value >= 0.0) {
                return Err(format!("`{part}`: weights are finite and ≥ 0"));
            }
            match name.trim() {
                "symmetry" if value <= 1.0 => mixture.symmetry = value,
                "symmetry" => return Err(format!("`{part}`: symmetry is a probability in [0, 1]")),
                n => {
                    let i = Regime::ALL.iter().position(|r| r.name() == n).ok_or_else(|| {
                        format!("`{n}` is not a regime (neutral, subtle, speech, sparse, dense, symmetry)")
                    })?;
                    mixture.weights[i] = value;
                }
            }
        }
        if mixture.weights.iter().sum::<f32>() <= 0.0 {
            return Err(format!("`{text}`: no regime has a positive weight"));
        }
        Ok(mixture)
    }
}

/// A pose of one regime, before the symmetry step and projection (sparse and dense: after, as
/// [`ExpressionSpace::sample_pose`] does it).
fn regime_pose(space: &ExpressionSpace, regime: Regime, rng: &mut impl Rng) -> Vec<f32> {
    let k = space.names().len();
    let rest = space.rest();
    let at = |i: usize, fraction: f32| {
        let (lo, hi) = space.ranges()[i];
        (lo + (hi - lo) * fraction).clamp(lo, hi)
    };
    match regime {
        Regime::Neutral => rest,
        Regime::Sparse => space.sample_pose_with(SPARSE_ACTIVE, rng),
        Regime::Dense => space.sample_pose_with(DENSE_ACTIVE, rng),
        Regime::Subtle => {
            let mut w = rest;
            if k > 0 {
                for _ in 0..rng.random_range(1..=3usize) {
                    let i = rng.random_range(0..k);
                    w[i] = at(i, SUBTLE_MAX * rng.random::<f32>());
                }
            }
            blink(space, &mut w, 0.25, rng, at);
            w
        }
        Regime::Speech => {
            let lower: Vec<usize> = match space.lower_face() {
                Some(mask) => (0..k).filter(|&i| mask[i]).collect(),
                None => (0..k).collect(),
            };
            let mut w = rest;
            let p = (SPEECH_ACTIVE as f64 / lower.len().max(1) as f64).min(1.0);
            for &i in &lower {
                if rng.random_bool(p) {
                    w[i] = at(i, SPEECH_MAX * rng.random::<f32>());
                }
            }
            blink(space, &mut w, 0.15, rng, at);
            w
        }
    }
}

/// With probability `p`, closes both eyes' blink shapes to 60–100%.
fn blink(space: &ExpressionSpace, w: &mut [f32], p: f64, rng: &mut impl Rng, at: impl Fn(usize, f32) -> f32) {
    if space.blink_shapes().is_empty() || !rng.random_bool(p) {
        return;
    }
    let amount = 0.6 + 0.4 * rng.random::<f32>();
    for &i in space.blink_shapes() {
        w[i] = at(i, amount);
    }
}

/// How a generated take moves; see [`TakeStyle::sample`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TakeStyle {
    /// Near-neutral: `subtle` poses held for 0.5–1.5 s, a blink of both eyes every 2–5 s.
    Blinks,
    /// Speech-like: `speech` poses every 70–200 ms (syllables), a rest now and then, blinks.
    Speech,
    /// `sparse` poses every 0.15–0.5 s.
    Sparse,
    /// `dense` poses every 0.2–0.7 s.
    Dense,
}

impl TakeStyle {
    /// Every style, in suite order.
    pub const ALL: [TakeStyle; 4] =
        [TakeStyle::Blinks, TakeStyle::Speech, TakeStyle::Sparse, TakeStyle::Dense];

    /// The style's name (`generated-NAME` in suites).
    pub fn name(self) -> &'static str {
        match self {
            TakeStyle::Blinks => "blinks",
            TakeStyle::Speech => "speech",
            TakeStyle::Sparse => "sparse",
            TakeStyle::Dense => "dense",
        }
    }

    /// Key gap range in seconds, the key poses' mixture, and seconds between blinks.
    fn plan(self) -> ((f32, f32), PoseMixture, Option<(f32, f32)>) {
        let mix = |w: [f32; 5], symmetry| PoseMixture { weights: w, symmetry };
        match self {
            TakeStyle::Blinks => ((0.5, 1.5), mix([0.3, 0.7, 0.0, 0.0, 0.0], 0.6), Some((2.0, 5.0))),
            TakeStyle::Speech => ((0.07, 0.2), mix([0.15, 0.0, 0.85, 0.0, 0.0], 0.7), Some((2.0, 6.0))),
            TakeStyle::Sparse => ((0.15, 0.5), PoseMixture::only(Regime::Sparse), None),
            TakeStyle::Dense => ((0.2, 0.7), PoseMixture::only(Regime::Dense), None),
        }
    }

    /// A smooth take of `frames` frames at `frame_rate`: key poses of the style's regimes at
    /// its key gaps, eased in between (see [`ExpressionSpace::sample_animation`]); blinks close
    /// and open both eyes over about 60 + 80 ms on top of whatever the face does. Seeded.
    /// Errors on a frame rate that is not positive or a space without shapes.
    pub fn sample(
        self,
        space: &ExpressionSpace,
        frames: usize,
        frame_rate: f32,
        seed: u64,
    ) -> Result<Animation, AnimationError> {
        crate::sampling::check_generated_frames(frames)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7a6e_0000 ^ self as u64);
        let ((gap_lo, gap_hi), mixture, blinks) = self.plan();
        if !(frame_rate.is_finite() && frame_rate > 0.0) {
            return Err(AnimationError::Invalid(format!("frame rate must be positive, got {frame_rate}")));
        }
        let fps = frame_rate;
        let frames_of = |s: f32| ((s * fps).round() as usize).max(1);
        let rest = space.rest();
        let mut keys: Vec<(usize, Vec<f32>)> = vec![(0, rest.clone())];
        while keys.last().expect("one key").0 + 1 < frames {
            let gap = rng.random_range(frames_of(gap_lo)..=frames_of(gap_hi).max(frames_of(gap_lo)));
            let at = keys.last().expect("one key").0 + gap;
            keys.push((at, mixture.sample_pose(space, &mut rng)));
        }
        let mut values = space.interpolate_keys(&keys, frames);
        if let Some((every_lo, every_hi)) = blinks.filter(|_| !space.blink_shapes().is_empty()) {
            let (close, open) = (frames_of(0.06), frames_of(0.08));
            let mut next = frames_of(rng.random_range(0.3..every_lo.max(0.31)));
            let k = space.names().len();
            while next < frames {
                for f in next.saturating_sub(close)..(next + open).min(frames) {
                    let t = if f <= next {
                        1.0 - (next - f) as f32 / close as f32
                    } else {
                        1.0 - (f - next) as f32 / open as f32
                    };
                    let t = t * t * (3.0 - 2.0 * t);
                    for &i in space.blink_shapes() {
                        let (lo, hi) = space.ranges()[i];
                        let v = &mut values[f * k + i];
                        *v = v.max((lo + (hi - lo) * t).clamp(lo, hi));
                    }
                }
                next += frames_of(rng.random_range(every_lo..every_hi));
            }
            for f in 0..frames {
                space.project(&mut values[f * k..(f + 1) * k]);
            }
        }
        Animation::new(space.names().to_vec(), frame_rate, values)
    }
}

impl std::str::FromStr for TakeStyle {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        TakeStyle::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| format!("`{s}` is not a take style (blinks, speech, sparse, dense)"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::lower_face_shapes;
    use crate::procedural;

    fn space() -> ExpressionSpace {
        let ada = procedural::builtin("ada").unwrap();
        ada.expression_space().with_face_regions(&ada.rig)
    }

    #[test]
    fn pure_sparse_and_dense_equal_the_plain_sampler() {
        let s = space();
        let mut dense = s.clone();
        dense.active_shapes = DENSE_ACTIVE;
        assert_eq!(PoseMixture::only(Regime::Dense).sample_poses(&s, 50, 4), dense.sample_poses(50, 4));
        let mut sparse = s.clone();
        sparse.active_shapes = SPARSE_ACTIVE;
        assert_eq!(PoseMixture::only(Regime::Sparse).sample_poses(&s, 50, 4), sparse.sample_poses(50, 4));
    }

    #[test]
    fn lower_face_is_mouth_and_jaw_not_eyes_or_brows() {
        for name in ["ada", "ben"] {
            let built = procedural::builtin(name).unwrap();
            let lower = lower_face_shapes(&built.rig);
            for (shape, &is_lower) in built.rig.shape_names().zip(&lower) {
                if shape.starts_with("mouth") || shape.starts_with("jaw") {
                    assert!(is_lower, "{name}: {shape} should be lower-face");
                }
                if shape.starts_with("eye") || shape.starts_with("brow") {
                    assert!(!is_lower, "{name}: {shape} should not be lower-face");
                }
            }
            assert!(lower.iter().filter(|&&l| l).count() >= 5, "{name}: {lower:?}");
        }
    }

    #[test]
    fn regimes_have_their_shapes_and_sizes() {
        let s = space();
        let k = s.names().len();
        let draw = |r: Regime| PoseMixture::only(r).sample_poses(&s, 400, 9);
        assert!(draw(Regime::Neutral).iter().all(|&v| v == 0.0));
        let subtle = draw(Regime::Subtle);
        let blinks = s.blink_shapes().to_vec();
        assert_eq!(blinks.len(), 2, "ada has eyeBlink_L / _R");
        for pose in subtle.chunks(k) {
            for (i, &v) in pose.iter().enumerate() {
                assert!(blinks.contains(&i) || v <= SUBTLE_MAX, "subtle pose has {v} on {}", s.names()[i]);
            }
        }
        let lower = s.lower_face().unwrap().to_vec();
        let speech = draw(Regime::Speech);
        for pose in speech.chunks(k) {
            for (i, &v) in pose.iter().enumerate() {
                assert!(lower[i] || blinks.contains(&i) || v == 0.0, "speech moved {}", s.names()[i]);
                assert!(v <= 1.0);
            }
        }
        let active = |p: &[f32]| p.iter().filter(|&&v| v > 0.0).count() as f32 / 400.0;
        assert!(active(&draw(Regime::Dense)) > 3.0 * active(&draw(Regime::Sparse)));
        assert!(speech.iter().any(|&v| v > 0.3), "speech never opens up");
    }

    #[test]
    fn mixture_is_valid_seeded_symmetric_and_has_rest_frames() {
        let s = space();
        let k = s.names().len();
        let m = PoseMixture::performance();
        let poses = m.sample_poses(&s, 1000, 3);
        assert_eq!(poses, m.sample_poses(&s, 1000, 3));
        assert_ne!(poses, m.sample_poses(&s, 1000, 4));
        assert!(poses.chunks(k).all(|w| s.is_valid(w)));
        let rest = poses.chunks(k).filter(|w| w.iter().all(|&v| v == 0.0)).count();
        assert!((50..=160).contains(&rest), "{rest} rest poses of 1000 (10% neutral)");
        // Pairs move together far more often than with no symmetry step.
        let together = |poses: &[f32]| {
            let mut n = 0;
            for w in poses.chunks(k) {
                for &(l, r) in s.side_pairs() {
                    n += (w[l] > 0.0 && w[r] > 0.0) as usize;
                }
            }
            n
        };
        let without = PoseMixture { symmetry: 0.0, ..m }.sample_poses(&s, 1000, 3);
        assert!(together(&poses) > 2 * together(&without), "{} vs {}", together(&poses), together(&without));
    }

    #[test]
    fn mixtures_parse_and_print() {
        assert_eq!("performance".parse::<PoseMixture>().unwrap(), PoseMixture::performance());
        assert_eq!("dense".parse::<PoseMixture>().unwrap().to_string(), "dense");
        let m: PoseMixture = "neutral=1, speech=3, symmetry=0.5".parse().unwrap();
        assert_eq!(m.weights, [1.0, 0.0, 3.0, 0.0, 0.0]);
        assert_eq!(m.to_string().parse::<PoseMixture>().unwrap(), m);
        for bad in ["grimace=1", "neutral=-1", "neutral=x", "symmetry=2", "neutral=0", "dense "] {
            assert!(bad.parse::<PoseMixture>().is_err(), "{bad}");
        }
    }

    #[test]
    fn styled_takes_differ_as_named() {
        let s = space();
        let take = |t: TakeStyle| t.sample(&s, 600, 60.0, 1).unwrap();
        let mean = |a: &Animation| a.values().iter().sum::<f32>() / a.values().len() as f32;
        let (blinks, speech, dense) =
            (take(TakeStyle::Blinks), take(TakeStyle::Speech), take(TakeStyle::Dense));
        assert_eq!(blinks, take(TakeStyle::Blinks));
        assert_eq!(blinks.frame_count(), 600);
        for a in [&blinks, &speech, &dense] {
            assert!((0..600).all(|f| s.is_valid(a.frame(f))));
        }
        assert!(mean(&blinks) < mean(&speech) && mean(&speech) < mean(&dense));
        // The blinks take closes both eyes fully a few times in 10 s.
        let closed =
            (0..600).filter(|&f| s.blink_shapes().iter().all(|&i| blinks.frame(f)[i] > 0.95)).count();
        assert!((1..60).contains(&closed), "{closed} closed frames");
        // Speech moves only lower-face shapes and the blinks.
        let lower = s.lower_face().unwrap();
        for f in 0..600 {
            for (i, (&v, &is_lower)) in speech.frame(f).iter().zip(lower).enumerate() {
                assert!(is_lower || s.blink_shapes().contains(&i) || v == 0.0);
            }
        }
        // Short takes do not panic.
        assert_eq!(TakeStyle::Speech.sample(&s, 1, 60.0, 0).unwrap().frame_count(), 1);
        assert_eq!(TakeStyle::Blinks.sample(&s, 0, 60.0, 0).unwrap().frame_count(), 0);
        assert!(TakeStyle::Blinks.sample(&s, 10, 0.0, 0).is_err());
    }
}
