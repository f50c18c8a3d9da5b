//! Takes on a rig: [`SourceTake`], a take whose channels are the rig's shapes in the rig's order
//! (what every [`Retargeter`](crate::method::Retargeter) reads), with the head and eye rotations
//! the recording carried; [`read_take`] reads one from a file.

use crate::dataset::rig_hash;
use crate::error::fail;
use crate::method::NameMatching;
use crate::Result;
use blendshape::{Animation, MatchReport, Rig};
use std::path::Path;

/// A take on a rig's shapes: one channel per shape, in the rig's order, and the head and eye
/// rotations the recording carried, which retargeting passes through ([`Self::with_rotations`]).
/// Made only by mapping a take onto the rig by name ([`Self::by_name`], [`read_take`]) or from
/// weights already on its shapes ([`Self::on_rig`], checked): the channel order is a type, not
/// a convention, and a take made for one rig is refused by another.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceTake {
    weights: Animation,
    rotations: Option<Animation>,
    rig: String,
    rig_hash: String,
}

impl SourceTake {
    /// `weights` as a take on `rig`: its channels must be the rig's shape names, in order.
    pub fn on_rig(weights: Animation, rig: &Rig) -> Result<Self> {
        Self::on_rig_hashed(weights, rig, &rig_hash(rig))
    }

    /// [`Self::on_rig`] with `rig`'s [`rig_hash`] already computed (it reads every vertex of
    /// every shape: a live stream's frames must not).
    pub(crate) fn on_rig_hashed(weights: Animation, rig: &Rig, hash: &str) -> Result<Self> {
        if weights.channels().len() != rig.shape_count() {
            fail!(
                Mismatch,
                "the take has {} channels, the rig {} has {} shapes: map it onto the rig by name \
                 (SourceTake::by_name)",
                weights.channels().len(),
                rig.name(),
                rig.shape_count()
            );
        }
        if let Some((i, (channel, shape))) =
            weights.channels().iter().zip(rig.shape_names()).enumerate().find(|(_, (c, s))| c.as_str() != *s)
        {
            fail!(
                Mismatch,
                "the take's channel {i} is {channel:?}, the rig {}'s shape {i} is {shape:?}: map it onto the \
                 rig by name (SourceTake::by_name)",
                rig.name()
            );
        }
        Ok(Self { weights, rotations: None, rig: rig.name().into(), rig_hash: hash.to_string() })
    }

    /// `take` (any channels, a recording's) mapped onto `rig` by channel names, weights clamped
    /// to [0, 1], shapes no channel names at 0; its head and eye rotations kept. Returns what
    /// matched beside it.
    pub fn by_name(take: &Animation, rig: &Rig) -> Result<(Self, MatchReport)> {
        let by_name = NameMatching::new(rig);
        let report = by_name.map(take.channels()).report;
        let mut on_rig = Self::on_rig(by_name.map_take(take)?, rig)?;
        on_rig.rotations = take.rotations();
        Ok((on_rig, report))
    }

    /// The weights, one channel per shape of the rig, in its order.
    pub fn weights(&self) -> &Animation {
        &self.weights
    }

    /// The head and eye rotations the recording carried, if any.
    pub fn rotations(&self) -> Option<&Animation> {
        self.rotations.as_ref()
    }

    /// Frames.
    pub fn frame_count(&self) -> usize {
        self.weights.frame_count()
    }

    /// Errors unless this is a take on `rig` (by [`rig_hash`]), naming both.
    pub fn check_rig(&self, rig: &Rig) -> Result<()> {
        self.check_rig_hash(rig, &rig_hash(rig))
    }

    /// [`Self::check_rig`] with `rig`'s hash already computed (it reads every vertex of every
    /// shape: a retargeter computes it once, not per take).
    pub(crate) fn check_rig_hash(&self, rig: &Rig, hash: &str) -> Result<()> {
        if hash != self.rig_hash {
            fail!(
                Mismatch,
                "the take is on the rig {}@{}, not on {}@{hash}: map it onto that rig by name",
                self.rig,
                self.rig_hash,
                rig.name()
            );
        }
        Ok(())
    }

    /// `on_target` (a retargeting of this take) with this take's head and eye rotations
    /// appended, those it does not already have: what retargeting writes.
    pub fn with_rotations(&self, on_target: &Animation) -> Result<Animation> {
        Ok(match &self.rotations {
            Some(rotations) => on_target.with_rotations_of(rotations)?,
            None => on_target.clone(),
        })
    }
}

/// A take as read, and the same take on a rig's shapes.
#[derive(Debug, Clone)]
pub struct MappedTake {
    /// The file's channels and frames as read (head and eye rotations included).
    pub take: Animation,
    /// Its weights on the rig's shapes, matched by name and clamped to [0, 1], with its
    /// rotations.
    pub on_rig: SourceTake,
    /// What matched.
    pub report: MatchReport,
}

/// Reads the Live Link CSV or JSON take at `path` (`fps` for CSV, which carries no frame rate)
/// and maps it onto `rig` by channel names.
pub fn read_take(path: &Path, fps: f32, rig: &Rig) -> Result<MappedTake> {
    let take = Animation::read(path, fps)?;
    if take.frame_count() == 0 {
        fail!("{}: the take has no frames", path.display());
    }
    let (on_rig, report) = SourceTake::by_name(&take, rig)?;
    Ok(MappedTake { take, on_rig, report })
}

impl MappedTake {
    /// Errors unless some channel of the take (read from `path`) drives a shape of `rig`: a
    /// take on nothing of the rig has nothing to evaluate or learn from.
    pub fn require_match(&self, path: &Path, rig: &Rig) -> Result<()> {
        require_name_match(&self.report, path, rig)
    }
}

/// Errors unless name matching found some shape of `rig` for a channel of the take read from
/// `path`: a take that drives nothing would be written or scored as a face that does not move.
/// The error shows a few of the rig's names (a file that names none of its targets reads as
/// `target_0`, `target_1`, …).
pub fn require_name_match(report: &blendshape::MatchReport, path: &Path, rig: &Rig) -> Result<()> {
    if report.matched.is_empty() {
        fail!("{}: {}", path.display(), nothing_matches(rig));
    }
    Ok(())
}

/// "none of its channels matches a shape of the rig RIG by name (its first names): …".
pub(crate) fn nothing_matches(rig: &Rig) -> String {
    let names: Vec<&str> = rig.shape_names().take(4).collect();
    format!(
        "none of its channels matches a shape of the rig {} by name ({}{}): the result would not move",
        rig.name(),
        names.join(", "),
        if rig.shape_count() > names.len() { ", …" } else { "" }
    )
}
