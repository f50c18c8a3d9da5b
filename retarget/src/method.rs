//! Retargeting methods behind one trait: a take on the source rig in, the same frames on the
//! target rig out.
//!
//! - [`NameMatching`]: channels by name (exact where the rigs share a naming scheme).
//! - [`RbfCrossMapping`]: the classic hand-paired baseline, fitted on `k` pose pairs.
//! - [`Neutral`]: the face that does not move — the reference every error is measured against.
//! - [`crate::retargeter::NetworkRetargeter`]: the networks (ours): the target's BPNet on the
//!   source's motion images, or ReenactNet + BPNet.
//!
//! [`crate::eval::evaluate`] scores any of them, and any other [`Retargeter`] passed in
//! [`crate::eval::EvalSpec::methods`], on the same frames against the same ground truth.
//!
//! ```
//! use retarget::method::{NameMatching, Neutral, Retargeter};
//! # fn main() -> retarget::Result<()> {
//! let ada = blendshape::procedural::builtin("ada").unwrap();
//! let ben = blendshape::procedural::builtin("ben").unwrap();
//! let sampled = ada.expression_space().sample_animation(10, 30.0, Default::default(), 1)?;
//! let take = retarget::SourceTake::on_rig(sampled, &ada.rig)?;
//! for method in [&NameMatching::new(&ben.rig) as &dyn Retargeter, &Neutral::new(&ben.rig)] {
//!     let on_ben = method.retarget(&take)?;
//!     assert_eq!((on_ben.frame_count(), on_ben.channels().len()), (10, ben.rig.shape_count()));
//! }
//! # Ok(()) }
//! ```

use crate::error::fail;
use crate::{Result, SourceTake};
use blendshape::{Animation, ChannelMap, ExpressionSpace, RbfMap, Rig, WeightPolicy};

/// Which method a row of an evaluation scores: the evaluation's own rows by kind, a caller's
/// method by its name. Reports and `scores.json` show [`Method::label`].
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Method {
    /// [`NameMatching`].
    NameMatching,
    /// [`RbfCrossMapping`] fitted on this many paired poses.
    Rbf {
        /// Paired poses.
        poses: usize,
    },
    /// [`Neutral`].
    Neutral,
    /// The networks ([`crate::retargeter::NetworkRetargeter`]), post-processed as retargeting
    /// does.
    Ours,
    /// The networks after neutral calibration, before smoothing and the profile's channels.
    OursUnsmoothed,
    /// The networks with the default post-processing, when a calibration profile gives
    /// [`Method::Ours`].
    OursWithoutProfile,
    /// The networks before neutral calibration: BPNet's weights as read.
    OursUncalibrated,
    /// The target BPNet on the ground-truth target renders, neutral-calibrated and smoothed:
    /// the networks with a perfect ReenactNet (a bound, not a method).
    Bound,
    /// The bound before neutral calibration.
    BoundUncalibrated,
    /// A caller's method, by its [`Retargeter::name`].
    Other(String),
}

impl Method {
    /// The row's name in reports and `scores.json`.
    pub fn label(&self) -> String {
        match self {
            Method::NameMatching => "name matching".into(),
            Method::Rbf { poses } => format!("RBF cross-mapping (k = {poses})"),
            Method::Neutral => "neutral (all weights 0)".into(),
            Method::Ours => "ours (the networks)".into(),
            Method::OursUnsmoothed => "ours without smoothing".into(),
            Method::OursWithoutProfile => "ours without the profile".into(),
            Method::OursUncalibrated => "ours without neutral calibration".into(),
            Method::Bound => "BPNet on ground-truth target renders (bound)".into(),
            Method::BoundUncalibrated => "bound without neutral calibration".into(),
            Method::Other(name) => name.clone(),
        }
    }

    /// The row's name in chart legends (`RBF k=31`, `ours`).
    pub fn short_label(&self) -> String {
        match self {
            Method::NameMatching => "names".into(),
            Method::Rbf { poses } => format!("RBF k={poses}"),
            Method::Ours => "ours".into(),
            Method::OursUncalibrated => "ours raw".into(),
            Method::OursUnsmoothed => "ours unsmoothed".into(),
            Method::OursWithoutProfile => "ours default".into(),
            Method::Bound => "BPNet on truth".into(),
            Method::BoundUncalibrated => "bound raw".into(),
            Method::Neutral => "neutral".into(),
            Method::Other(_) => self.label(),
        }
    }

    /// A file-name slug of the row (`rbf-cross-mapping-k-31`; the networks' row is `ours`).
    pub fn slug(&self) -> String {
        if *self == Method::Ours {
            return "ours".into();
        }
        let mut out = String::new();
        for c in self.label().chars() {
            if c.is_ascii_alphanumeric() {
                out.push(c.to_ascii_lowercase());
            } else if !out.ends_with('-') && !out.is_empty() {
                out.push('-');
            }
        }
        out.trim_end_matches('-').to_string()
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(&self.label())
    }
}

impl serde::Serialize for Method {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.label())
    }
}

/// A way to play a take made for the source rig on the target rig.
pub trait Retargeter {
    /// The method's name in reports.
    fn name(&self) -> String;

    /// The method's row: [`Method::Other`] of its name unless it is one of this crate's.
    fn method(&self) -> Method {
        Method::Other(self.name())
    }

    /// The target animation for `take`: one frame per frame, at the take's frame rate, with the
    /// target rig's shape names as channels (the take's rotations are passed through by
    /// [`SourceTake::with_rotations`]).
    fn retarget(&self, take: &SourceTake) -> Result<Animation>;
}

/// The target's shapes driven by the take's channels of the same name (weights clamped to
/// [0, 1]; unmatched target shapes stay 0).
#[derive(Debug, Clone, Copy)]
pub struct NameMatching<'a> {
    target: &'a Rig,
}

impl<'a> NameMatching<'a> {
    /// Name matching onto `target`.
    pub fn new(target: &'a Rig) -> Self {
        Self { target }
    }

    /// The map from `channels` to the target's shapes, with what matched.
    pub fn map(&self, channels: &[String]) -> ChannelMap {
        let names: Vec<&str> = self.target.shape_names().collect();
        ChannelMap::by_name(channels, &names)
    }

    /// Any take (a recording's channels) on the target's shapes by name, weights clamped to
    /// [0, 1]; rotation channels are left out.
    pub fn map_take(&self, take: &Animation) -> Result<Animation> {
        Ok(take.map_to_rig(&self.map(take.channels()), self.target, (0.0, 1.0), WeightPolicy::Clamp)?)
    }
}

/// The name matching row.
pub const NAME_MATCHING: Method = Method::NameMatching;

impl Retargeter for NameMatching<'_> {
    fn name(&self) -> String {
        NAME_MATCHING.label()
    }

    fn method(&self) -> Method {
        NAME_MATCHING
    }

    fn retarget(&self, take: &SourceTake) -> Result<Animation> {
        self.map_take(take.weights())
    }
}

/// The target at rest in every frame.
#[derive(Debug, Clone, Copy)]
pub struct Neutral<'a> {
    target: &'a Rig,
}

impl<'a> Neutral<'a> {
    /// The neutral of `target`.
    pub fn new(target: &'a Rig) -> Self {
        Self { target }
    }
}

/// The neutral's row.
pub const NEUTRAL: Method = Method::Neutral;

/// The networks' row ([`crate::retargeter::NetworkRetargeter`]).
pub const OURS: Method = Method::Ours;

impl Retargeter for Neutral<'_> {
    fn name(&self) -> String {
        NEUTRAL.label()
    }

    fn method(&self) -> Method {
        NEUTRAL
    }

    fn retarget(&self, take: &SourceTake) -> Result<Animation> {
        let names = self.target.shape_names().map(str::to_string).collect();
        let zero = vec![0.0; take.frame_count() * self.target.shape_count()];
        Ok(Animation::new(names, take.weights().frame_rate(), zero)?)
    }
}

/// Radial-basis cross-mapping (Orvalho et al.'s family, the paper's baseline) from `k` paired
/// poses: the source's neutral and `k − 1` poses sampled from its expression space, each
/// paired with the target pose `pairing` gives it — what an animator would pose by hand.
#[derive(Debug, Clone)]
pub struct RbfCrossMapping<'a> {
    target: &'a Rig,
    rbf: RbfMap,
    poses: usize,
}

impl<'a> RbfCrossMapping<'a> {
    /// Fits the mapping on `k` pairs (seeded sampling from `space`; `pairing` maps source
    /// weights to the target's).
    pub fn fit(
        space: &ExpressionSpace,
        target: &'a Rig,
        pairing: &ChannelMap,
        k: usize,
        seed: u64,
    ) -> Result<Self> {
        if !(2..=blendshape::rbf::MAX_EXAMPLES).contains(&k) {
            fail!(
                Settings,
                "RBF cross-mapping takes 2 to {} paired poses, not {k}",
                blendshape::rbf::MAX_EXAMPLES
            );
        }
        let n = space.names().len();
        let mut paired_source = vec![vec![0.0; n]];
        let poses = space.sample_poses(k - 1, seed ^ 0x5eed);
        paired_source.extend(poses.chunks(n.max(1)).map(<[f32]>::to_vec));
        let paired_target: Vec<Vec<f32>> = paired_source
            .iter()
            .map(|s| {
                let mut t = vec![0.0; target.shape_count()];
                pairing.apply(s, &mut t);
                t
            })
            .collect();
        let rbf = RbfMap::fit(&paired_source, &paired_target, 1e-6)?;
        Ok(Self { target, rbf, poses: k })
    }
}

impl Retargeter for RbfCrossMapping<'_> {
    fn name(&self) -> String {
        self.method().label()
    }

    fn method(&self) -> Method {
        Method::Rbf { poses: self.poses }
    }

    fn retarget(&self, take: &SourceTake) -> Result<Animation> {
        let take = take.weights();
        let k = self.target.shape_count();
        let mut values = vec![0.0; take.frame_count() * k];
        for (f, out) in values.chunks_mut(k.max(1)).enumerate() {
            self.rbf.apply(take.frame(f), out);
            let clamped = self.target.check_weights(out, (0.0, 1.0), WeightPolicy::Clamp)?;
            out.copy_from_slice(&clamped);
        }
        let names = self.target.shape_names().map(str::to_string).collect();
        Ok(Animation::new(names, take.frame_rate(), values)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rbf_reproduces_its_paired_poses_and_the_neutral_stays_still() {
        let ada = blendshape::procedural::builtin("ada").unwrap();
        let ben = blendshape::procedural::builtin("ben").unwrap();
        let pairing = blendshape::procedural::ground_truth_map(&ada, &ben);
        let space = ada.expression_space();
        let rbf = RbfCrossMapping::fit(&space, &ben.rig, &pairing, 12, 3).unwrap();
        assert_eq!(rbf.name(), "RBF cross-mapping (k = 12)");
        // The neutral and each sampled pair are interpolated (up to the regulariser).
        let n = ada.rig.shape_count();
        let mut poses = vec![0.0; n];
        poses.extend(space.sample_poses(11, 3 ^ 0x5eed));
        let take = Animation::new(ada.rig.shape_names().map(str::to_string).collect(), 30.0, poses).unwrap();
        let take = SourceTake::on_rig(take, &ada.rig).unwrap();
        let mapped = rbf.retarget(&take).unwrap();
        for f in 0..take.frame_count() {
            let mut expected = vec![0.0; ben.rig.shape_count()];
            pairing.apply(take.weights().frame(f), &mut expected);
            for (a, b) in mapped.frame(f).iter().zip(&expected) {
                assert!((a - b.clamp(0.0, 1.0)).abs() < 1e-3, "frame {f}: {a} vs {b}");
            }
        }
        let still = Neutral::new(&ben.rig).retarget(&take).unwrap();
        assert!(still.values().iter().all(|&w| w == 0.0) && still.frame_count() == 12);
        assert!(RbfCrossMapping::fit(&space, &ben.rig, &pairing, 1, 3).is_err());
    }
}
