//! Retargeting methods behind one trait: a take on the source rig in, the same frames on the
//! target rig out.
//!
//! - [`NameMatching`]: channels by name (exact where the rigs share a naming scheme).
//! - [`RbfCrossMapping`]: the classic hand-paired baseline, fitted on `k` pose pairs.
//! - [`Neutral`]: the face that does not move — the reference every error is measured against.
//! - [`crate::retargeter::NetworkRetargeter`]: ReenactNet + BPNet (ours).
//!
//! [`crate::eval::evaluate`] scores any of them, and any other [`Retargeter`] passed in
//! [`crate::eval::EvalSpec::methods`], on the same frames against the same ground truth.
//!
//! ```
//! use retarget::method::{NameMatching, Neutral, Retargeter};
//! # fn main() -> retarget::Result<()> {
//! let ada = blendshape::procedural::builtin("ada").unwrap();
//! let ben = blendshape::procedural::builtin("ben").unwrap();
//! let take = ada.expression_space().sample_animation(10, 30.0, Default::default(), 1)?;
//! for method in [&NameMatching::new(&ben.rig) as &dyn Retargeter, &Neutral::new(&ben.rig)] {
//!     let on_ben = method.retarget(&take)?;
//!     assert_eq!((on_ben.frame_count(), on_ben.channels().len()), (10, ben.rig.shape_count()));
//! }
//! # Ok(()) }
//! ```

use crate::error::fail;
use crate::Result;
use blendshape::{Animation, ChannelMap, ExpressionSpace, RbfMap, Rig, WeightPolicy};

/// A way to play a take made for the source rig on the target rig.
pub trait Retargeter {
    /// The method's row name in reports.
    fn name(&self) -> String;

    /// The target animation for `take` (on the source rig's channels): one frame per frame, at
    /// the take's frame rate, with the target rig's shape names as channels.
    fn retarget(&self, take: &Animation) -> Result<Animation>;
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
}

/// The name matching row.
pub const NAME_MATCHING: &str = "name matching";

impl Retargeter for NameMatching<'_> {
    fn name(&self) -> String {
        NAME_MATCHING.into()
    }

    fn retarget(&self, take: &Animation) -> Result<Animation> {
        Ok(take.map_to_rig(&self.map(take.channels()), self.target, (0.0, 1.0), WeightPolicy::Clamp)?)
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
pub const NEUTRAL: &str = "neutral (all weights 0)";

/// The networks' row ([`crate::retargeter::NetworkRetargeter`]).
pub const OURS: &str = "ReenactNet + BPNet (ours)";

impl Retargeter for Neutral<'_> {
    fn name(&self) -> String {
        NEUTRAL.into()
    }

    fn retarget(&self, take: &Animation) -> Result<Animation> {
        let names = self.target.shape_names().map(str::to_string).collect();
        let zero = vec![0.0; take.frame_count() * self.target.shape_count()];
        Ok(Animation::new(names, take.frame_rate(), zero)?)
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

/// The RBF baseline's row for `k` paired poses.
pub fn rbf_label(k: usize) -> String {
    format!("RBF cross-mapping (k = {k})")
}

impl Retargeter for RbfCrossMapping<'_> {
    fn name(&self) -> String {
        rbf_label(self.poses)
    }

    fn retarget(&self, take: &Animation) -> Result<Animation> {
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
        let mapped = rbf.retarget(&take).unwrap();
        for f in 0..take.frame_count() {
            let mut expected = vec![0.0; ben.rig.shape_count()];
            pairing.apply(take.frame(f), &mut expected);
            for (a, b) in mapped.frame(f).iter().zip(&expected) {
                assert!((a - b.clamp(0.0, 1.0)).abs() < 1e-3, "frame {f}: {a} vs {b}");
            }
        }
        let still = Neutral::new(&ben.rig).retarget(&take).unwrap();
        assert!(still.values().iter().all(|&w| w == 0.0) && still.frame_count() == 12);
        assert!(RbfCrossMapping::fit(&space, &ben.rig, &pairing, 1, 3).is_err());
    }
}
