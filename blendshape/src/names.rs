//! Channel-name matching across naming conventions and [`ChannelMap`], the linear map from
//! source channels to target shapes that name matching produces.
//!
//! ARKit names appear as `eyeBlinkLeft` (ARKit, MakeHuman faceunits), `EyeBlinkLeft` (Live Link
//! CSV) and `eyeBlink_L` (ICT-FaceKit). All three reduce to the key `("eyeblink", Left)`.

use serde::Serialize;

/// Which side of the face a channel name says it drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub enum Side {
    /// No side in the name.
    Both,
    Left,
    Right,
}

/// A convention-free channel key: the lower-case alphanumeric base name and its side.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct ChannelKey {
    pub base: String,
    pub side: Side,
}

/// Reduces a channel name to its key: case and separators dropped, a trailing `Left`/`Right`,
/// `_L`/`_R`, `.L`/`.R` or `-l`/`-r` read as the side.
pub fn channel_key(name: &str) -> ChannelKey {
    let lower = name.to_ascii_lowercase();
    let suffixes: [(&str, Side); 10] = [
        ("left", Side::Left),
        ("right", Side::Right),
        ("_l", Side::Left),
        ("_r", Side::Right),
        (".l", Side::Left),
        (".r", Side::Right),
        ("-l", Side::Left),
        ("-r", Side::Right),
        (" l", Side::Left),
        (" r", Side::Right),
    ];
    let (stem, side) = suffixes
        .iter()
        .find_map(|&(suffix, side)| lower.strip_suffix(suffix).filter(|s| !s.is_empty()).map(|s| (s, side)))
        .unwrap_or((lower.as_str(), Side::Both));
    ChannelKey { base: stem.chars().filter(|c| c.is_ascii_alphanumeric()).collect(), side }
}

/// How one target shape was matched.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum MatchKind {
    /// Same key.
    Exact,
    /// An unsided source drives both sided targets (`browInnerUp` → `browInnerUp_L`, `_R`).
    Split,
    /// An unsided target takes the mean of the sided sources (`eyeBlinkLeft`, `eyeBlinkRight`
    /// → `eyeBlink`).
    Merged,
}

/// What name matching found, for the user to read.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MatchReport {
    /// `(target shape, source channels, how)`.
    pub matched: Vec<(String, Vec<String>, MatchKind)>,
    /// Source channels that drive nothing (e.g. Live Link head angles).
    pub unmatched_source: Vec<String>,
    /// Target shapes that no source channel drives (they stay at 0).
    pub unmatched_target: Vec<String>,
}

impl std::fmt::Display for MatchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let split = self.matched.iter().filter(|m| m.2 == MatchKind::Split).count();
        let merged = self.matched.iter().filter(|m| m.2 == MatchKind::Merged).count();
        writeln!(f, "{} target shapes matched ({} split, {} merged)", self.matched.len(), split, merged)?;
        if !self.unmatched_source.is_empty() {
            writeln!(f, "unmatched source channels: {}", self.unmatched_source.join(", "))?;
        }
        if !self.unmatched_target.is_empty() {
            writeln!(f, "target shapes left at 0: {}", self.unmatched_target.join(", "))?;
        }
        Ok(())
    }
}

/// A sparse linear map `w_t = M w_s` from source channels to target shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelMap {
    source_count: usize,
    /// For each target shape, `(source channel, coefficient)`.
    rows: Vec<Vec<(usize, f32)>>,
    /// What matched and what did not.
    pub report: MatchReport,
}

impl ChannelMap {
    /// Matches channels by [`channel_key`]: exact keys first, then splits and merges.
    pub fn by_name<S: AsRef<str>, T: AsRef<str>>(source: &[S], target: &[T]) -> Self {
        let source_keys: Vec<ChannelKey> = source.iter().map(|s| channel_key(s.as_ref())).collect();
        let find = |key: &ChannelKey| source_keys.iter().position(|k| k == key);
        let mut rows = Vec::with_capacity(target.len());
        let mut report = MatchReport::default();
        let mut used = vec![false; source.len()];
        for t in target {
            let key = channel_key(t.as_ref());
            let mut row: Vec<(usize, f32)> = Vec::new();
            let mut kind = MatchKind::Exact;
            if let Some(s) = find(&key) {
                row.push((s, 1.0));
            } else if key.side == Side::Both {
                let sided: Vec<usize> = [Side::Left, Side::Right]
                    .iter()
                    .filter_map(|&side| find(&ChannelKey { base: key.base.clone(), side }))
                    .collect();
                let coefficient = 1.0 / sided.len().max(1) as f32;
                row.extend(sided.iter().map(|&s| (s, coefficient)));
                kind = MatchKind::Merged;
            } else if let Some(s) = find(&ChannelKey { base: key.base.clone(), side: Side::Both }) {
                row.push((s, 1.0));
                kind = MatchKind::Split;
            }
            if row.is_empty() {
                report.unmatched_target.push(t.as_ref().to_string());
            } else {
                for &(s, _) in &row {
                    used[s] = true;
                }
                let names = row.iter().map(|&(s, _)| source[s].as_ref().to_string()).collect();
                report.matched.push((t.as_ref().to_string(), names, kind));
            }
            rows.push(row);
        }
        report.unmatched_source =
            source.iter().zip(&used).filter(|(_, &u)| !u).map(|(s, _)| s.as_ref().to_string()).collect();
        Self { source_count: source.len(), rows, report }
    }

    /// Builds a map from explicit rows (for ground-truth semantics).
    pub fn from_rows(source_count: usize, rows: Vec<Vec<(usize, f32)>>) -> Self {
        Self { source_count, rows, report: MatchReport::default() }
    }

    /// Number of source channels expected.
    pub fn source_count(&self) -> usize {
        self.source_count
    }
    /// Number of target shapes produced.
    pub fn target_count(&self) -> usize {
        self.rows.len()
    }
    /// The map's rows.
    pub fn rows(&self) -> &[Vec<(usize, f32)>] {
        &self.rows
    }

    /// `target = M source` for one frame.
    pub fn apply(&self, source: &[f32], target: &mut [f32]) {
        debug_assert_eq!(source.len(), self.source_count);
        for (t, row) in target.iter_mut().zip(&self.rows) {
            *t = row.iter().map(|&(s, c)| c * source[s]).sum();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conventions_share_keys() {
        let k = channel_key("eyeBlinkLeft");
        assert_eq!(k, ChannelKey { base: "eyeblink".into(), side: Side::Left });
        assert_eq!(channel_key("EyeBlinkLeft"), k);
        assert_eq!(channel_key("eyeBlink_L"), k);
        assert_eq!(channel_key("eyeBlink.l"), k);
        assert_eq!(channel_key("JawOpen"), channel_key("jawOpen"));
        assert_eq!(channel_key("jawOpen").side, Side::Both);
        assert_ne!(channel_key("mouthLeft"), channel_key("mouthRight"));
        assert_eq!(channel_key("_L").base, "l");
    }

    #[test]
    fn split_merge_and_report() {
        let source = ["EyeBlinkLeft", "EyeBlinkRight", "BrowInnerUp", "JawOpen", "HeadYaw"];
        let target = ["eyeBlink", "browInnerUp_L", "browInnerUp_R", "jawOpen", "cheekPuff"];
        let map = ChannelMap::by_name(&source, &target);
        let mut out = [0.0; 5];
        map.apply(&[0.2, 0.6, 0.5, 1.0, 0.3], &mut out);
        assert_eq!(out, [0.4, 0.5, 0.5, 1.0, 0.0]);
        assert_eq!(map.report.unmatched_source, vec!["HeadYaw"]);
        assert_eq!(map.report.unmatched_target, vec!["cheekPuff"]);
        assert_eq!(map.report.matched[0].2, MatchKind::Merged);
        assert_eq!(map.report.matched[1].2, MatchKind::Split);
        assert!(map.report.to_string().contains("HeadYaw"));
    }
}
