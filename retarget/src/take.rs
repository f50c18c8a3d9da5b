//! A take read for a rig: its channels matched to the rig's shapes by name.

use crate::error::fail;
use crate::method::{NameMatching, Retargeter};
use crate::Result;
use blendshape::{Animation, MatchReport, Rig};
use std::path::Path;

/// A take as read, and the same take on a rig's shapes.
#[derive(Debug, Clone)]
pub struct MappedTake {
    /// The file's channels and frames as read (head and eye rotations included).
    pub take: Animation,
    /// Its weights on the rig's shapes, matched by name and clamped to [0, 1].
    pub on_rig: Animation,
    /// What matched.
    pub report: MatchReport,
}

/// Reads the Live Link CSV or JSON take at `path` (`fps` for CSV, which carries no frame rate)
/// and maps it onto `rig` by channel names.
pub fn read_take(path: &Path, fps: f32, rig: &Rig) -> Result<MappedTake> {
    let take = Animation::read(path, fps)?;
    let by_name = NameMatching::new(rig);
    let report = by_name.map(take.channels()).report;
    let on_rig = by_name.retarget(&take)?;
    Ok(MappedTake { take, on_rig, report })
}

impl MappedTake {
    /// Errors unless some channel of the take (read from `path`) drives a shape of `rig`: a
    /// take on nothing of the rig has nothing to evaluate or learn from.
    pub fn require_match(&self, path: &Path, rig: &Rig) -> Result<()> {
        if self.report.matched.is_empty() {
            fail!(
                "{}: none of its channels matches a shape of the rig {}: nothing to evaluate",
                path.display(),
                rig.name()
            );
        }
        Ok(())
    }
}
