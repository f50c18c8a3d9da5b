//! Where an evaluation's ground truth comes from: [`GroundTruth`] (the exact correspondence of
//! two built-in rigs, or channels that share names) and the user's [`TruthChoice`].

use crate::error::fail;
use crate::{Result, RigSpec};
use blendshape::procedural::BuiltinRig;
use blendshape::{ChannelMap, Rig};

/// How the target weights that reproduce a source pose are known, where they are.
#[derive(Debug, Clone)]
pub struct GroundTruth {
    /// Source weights → target weights.
    pub map: ChannelMap,
    /// Where it comes from, for reports.
    pub description: String,
}

impl GroundTruth {
    /// The exact correspondence of two built-in rigs (through the facial components each
    /// shape drives).
    pub fn builtin(source: &BuiltinRig, target: &BuiltinRig) -> Self {
        let map = blendshape::procedural::ground_truth_map(source, target);
        let description = format!(
            "exact: the facial components each built-in shape drives ({} of {} target shapes covered)",
            covered(&map),
            map.target_count()
        );
        Self { map, description }
    }

    /// Channels that share names share meaning (ICT-FaceKit → MakeHuman ARKit units, one ICT
    /// identity → another): the name-mapped ground truth.
    pub fn by_names(source: &Rig, target: &Rig) -> Self {
        let (s, t): (Vec<&str>, Vec<&str>) = (source.shape_names().collect(), target.shape_names().collect());
        let map = ChannelMap::by_name(&s, &t);
        let description = format!(
            "channel names share meaning ({} of {} target shapes matched by name; name matching is then \
             the ground truth itself, an upper bound)",
            covered(&map),
            map.target_count()
        );
        Self { map, description }
    }

    /// Target shapes the correspondence drives.
    pub fn covered(&self) -> usize {
        covered(&self.map)
    }

    /// `choice` for these rigs: `auto` is the exact correspondence of two built-in rigs, else
    /// the names where they cover at least half of the target's shapes, else none.
    pub fn choose(
        choice: TruthChoice,
        source_spec: &RigSpec,
        source: &Rig,
        target_spec: &RigSpec,
        target: &Rig,
    ) -> Result<Option<Self>> {
        let builtins = match (source_spec, target_spec) {
            (RigSpec::Builtin(s), RigSpec::Builtin(t)) => {
                Some((crate::rigs::builtin(s)?, crate::rigs::builtin(t)?))
            }
            _ => None,
        };
        Ok(match choice {
            TruthChoice::None => None,
            TruthChoice::Names => Some(Self::by_names(source, target)),
            TruthChoice::Builtin => match builtins {
                Some((s, t)) => Some(Self::builtin(&s, &t)),
                None => fail!(Settings, "the built-in ground truth needs two built-in rigs (builtin:NAME)"),
            },
            TruthChoice::Auto => match builtins {
                Some((s, t)) => Some(Self::builtin(&s, &t)),
                None => {
                    let names = Self::by_names(source, target);
                    (2 * names.covered() >= target.shape_count()).then_some(names)
                }
            },
        })
    }
}

fn covered(map: &ChannelMap) -> usize {
    map.rows().iter().filter(|r| !r.is_empty()).count()
}

/// Which [`GroundTruth`] an evaluation uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TruthChoice {
    /// See [`GroundTruth::choose`].
    Auto,
    /// [`GroundTruth::builtin`].
    Builtin,
    /// [`GroundTruth::by_names`].
    Names,
    /// No ground truth: cycle consistency, the ablation and previews only.
    None,
}

impl std::str::FromStr for TruthChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "builtin" => Ok(Self::Builtin),
            "names" => Ok(Self::Names),
            "none" => Ok(Self::None),
            _ => Err(format!("`{s}` is not a ground truth (auto, builtin, names or none)")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RigSpec;

    #[test]
    fn truth_choices_parse_and_auto_picks_by_rig_kind() {
        assert_eq!("names".parse::<TruthChoice>().unwrap(), TruthChoice::Names);
        assert!("exact".parse::<TruthChoice>().unwrap_err().contains("auto, builtin"));
        let (ada, ben) = (crate::rigs::builtin("ada").unwrap(), crate::rigs::builtin("ben").unwrap());
        let specs = (RigSpec::Builtin("ada".into()), RigSpec::Builtin("ben".into()));
        let auto = GroundTruth::choose(TruthChoice::Auto, &specs.0, &ada.rig, &specs.1, &ben.rig).unwrap();
        assert!(auto.unwrap().description.starts_with("exact"));
        let manifest = RigSpec::Manifest("a.toml".into());
        let err =
            GroundTruth::choose(TruthChoice::Builtin, &manifest, &ada.rig, &specs.1, &ben.rig).unwrap_err();
        assert!(err.to_string().contains("built-in"), "{err}");
        // ada's ARKit names cover all of ben's merged shapes.
        let names = GroundTruth::choose(TruthChoice::Auto, &manifest, &ada.rig, &specs.1, &ben.rig).unwrap();
        assert!(names.unwrap().description.contains("matched by name"));
    }
}
