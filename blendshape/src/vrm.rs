//! VRM avatars' expressions: VRM 1.0's `VRMC_vrm` (presets `aa ih ou ee oh`, `blink …`,
//! `happy …`, `lookUp …`, `neutral`, and custom ones) and VRM 0.x's `blendShapeMaster` groups.
//! Each expression is a named mix of morph targets ([`Bind`]s, on any of the avatar's meshes),
//! maybe binary, maybe overriding the blink, look-at or mouth expressions while it shows.
//!
//! A VRM read as a rig ([`crate::gltf::load_gltf`]) has one shape per expression — the linear
//! mix of its binds on the face mesh — so a performance is retargeted onto the avatar's own
//! expression set; written back ([`crate::gltf::add_animation_to_glb`]), the expression weights
//! become each mesh's morph weights as a VRM runtime computes them ([`Expressions::morph_weights`]:
//! binary expressions rounded, overrides applied, binds summed; the rules of three-vrm's
//! expression manager). [`HeadBones`]: the humanoid's head and eye nodes, which a take's angles
//! turn. Both are read through `serde_vrm`'s types for the two versions' schemas.

use serde::Deserialize;
use serde_json::Value;
use serde_vrm::vrm0 as v0;
use serde_vrm::vrm1::vrmc_vrm::expressions as v1;
use std::collections::BTreeMap;

/// One morph target an expression moves, and by how much at full weight.
#[derive(Debug, Clone, PartialEq)]
pub struct Bind {
    /// The glTF mesh whose target it is.
    pub mesh: usize,
    /// The morph target's index in that mesh.
    pub target: usize,
    /// Its weight at full expression weight (VRM 0.x's percentages divided by 100).
    pub weight: f32,
}

/// What an expression does to a group of others while it shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Override {
    /// Nothing.
    #[default]
    None,
    /// The group is off whenever this expression is on at all.
    Block,
    /// The group is scaled by one minus this expression's weight.
    Blend,
}

/// One expression of the avatar.
#[derive(Debug, Clone, PartialEq)]
pub struct Expression {
    /// Its name: the preset's (`aa`, `blinkLeft`, `happy`) or the custom one's.
    pub name: String,
    /// The morph targets it moves.
    pub binds: Vec<Bind>,
    /// Whether it is all or nothing (weights round at 0.5).
    pub is_binary: bool,
    /// Its effect on the blink expressions.
    pub override_blink: Override,
    /// Its effect on the look-at expressions.
    pub override_look_at: Override,
    /// Its effect on the mouth expressions.
    pub override_mouth: Override,
}

/// The expressions of a VRM avatar, in the file's order (presets, then custom ones).
#[derive(Debug, Clone, PartialEq)]
pub struct Expressions {
    /// Each expression.
    pub list: Vec<Expression>,
}

/// VRM 1.0's preset expression names (any other name is a custom expression).
pub const PRESETS: [&str; 18] = [
    "aa",
    "ih",
    "ou",
    "ee",
    "oh",
    "blink",
    "blinkLeft",
    "blinkRight",
    "happy",
    "angry",
    "sad",
    "relaxed",
    "surprised",
    "lookUp",
    "lookDown",
    "lookLeft",
    "lookRight",
    "neutral",
];

/// The expressions the blink, look-at and mouth overrides act on.
const BLINK: [&str; 3] = ["blink", "blinkLeft", "blinkRight"];
const LOOK_AT: [&str; 4] = ["lookUp", "lookDown", "lookLeft", "lookRight"];
const MOUTH: [&str; 5] = ["aa", "ih", "ou", "ee", "oh"];

/// The VRM 1.0 name a VRM 0.x preset became (`None` for `unknown`: the group's own name).
fn preset_of_0x(preset: &v0::PresetName) -> Option<&'static str> {
    use v0::PresetName as P;
    Some(match preset {
        P::Unknown => return None,
        P::Neutral => "neutral",
        P::A => "aa",
        P::I => "ih",
        P::U => "ou",
        P::E => "ee",
        P::O => "oh",
        P::Blink => "blink",
        P::BlinkLeft => "blinkLeft",
        P::BlinkRight => "blinkRight",
        P::Joy => "happy",
        P::Angry => "angry",
        P::Sorrow => "sad",
        P::Fun => "relaxed",
        P::LookUp => "lookUp",
        P::LookDown => "lookDown",
        P::LookLeft => "lookLeft",
        P::LookRight => "lookRight",
    })
}

impl Expressions {
    /// The expressions of a glTF file's JSON, `None` if it is not a VRM, read through
    /// `serde_vrm`'s VRM 1.0 and 0.x schema types. `node_mesh` gives the mesh a node shows
    /// (VRM 1.0 binds name nodes); `target_count` a mesh's morph targets. An expression that does
    /// not follow the schema, names a node without a mesh, a mesh or target the file lacks, or
    /// has a non-finite weight is an error saying which. Each group's expressions come in name
    /// order (presets, then custom ones).
    pub fn of_json(
        root: &Value,
        node_mesh: impl Fn(usize) -> Option<usize>,
        target_count: impl Fn(usize) -> Option<usize>,
    ) -> Result<Option<Self>, String> {
        let extensions = &root["extensions"];
        let bind = |at: &str, mesh: Option<usize>, target: Option<u32>, weight: Option<f32>| {
            let mesh = mesh.ok_or_else(|| format!("{at}: names no mesh the file has"))?;
            let target = target.ok_or_else(|| format!("{at}: no morph target index"))? as usize;
            let count = target_count(mesh).ok_or_else(|| format!("{at}: mesh {mesh} does not exist"))?;
            if target >= count {
                return Err(format!("{at}: morph target {target} of mesh {mesh}, which has {count}"));
            }
            let weight = weight.unwrap_or(1.0);
            if !weight.is_finite() {
                return Err(format!("{at}: weight {weight}"));
            }
            Ok(Bind { mesh, target, weight })
        };
        let overridden = |o: v1::ExpressionOverride| match o {
            v1::ExpressionOverride::None => Override::None,
            v1::ExpressionOverride::Block => Override::Block,
            v1::ExpressionOverride::Blend => Override::Blend,
        };
        let mut list = Vec::new();
        if let Some(vrm) = extensions.get("VRMC_vrm") {
            #[derive(serde::Deserialize, Default)]
            struct Groups {
                #[serde(default)]
                preset: BTreeMap<String, Value>,
                #[serde(default)]
                custom: BTreeMap<String, Value>,
            }
            let groups: Groups = match vrm.get("expressions") {
                Some(e) => Groups::deserialize(e).map_err(|e| format!("VRMC_vrm expressions: {e}"))?,
                None => Groups::default(),
            };
            for (name, e) in groups.preset.iter().chain(&groups.custom) {
                let e =
                    v1::Expression::deserialize(e).map_err(|e| format!("VRM expression `{name}`: {e}"))?;
                let binds = e
                    .morph_target_binds
                    .iter()
                    .enumerate()
                    .map(|(i, b)| {
                        let at = format!("VRM expression `{name}`, morph target bind {i}");
                        bind(&at, node_mesh(b.node as usize), Some(b.index), Some(b.weight))
                    })
                    .collect::<Result<_, _>>()?;
                list.push(Expression {
                    name: name.clone(),
                    binds,
                    is_binary: e.is_binary,
                    override_blink: overridden(e.override_blink),
                    override_look_at: overridden(e.override_look_at),
                    override_mouth: overridden(e.override_mouth),
                });
            }
        } else if let Some(master) = extensions.get("VRM").and_then(|v| v.get("blendShapeMaster")) {
            let groups = v0::BlendShapeMaster::deserialize(master)
                .map_err(|e| format!("VRM blendShapeMaster: {e}"))?
                .blend_shape_groups
                .unwrap_or_default();
            for (g, group) in groups.into_iter().enumerate() {
                let name = match group.preset_name.as_ref().and_then(preset_of_0x) {
                    Some(preset) => preset.to_string(),
                    None => group.name.clone().unwrap_or_else(|| format!("expression_{g}")),
                };
                let binds = group
                    .binds
                    .iter()
                    .flatten()
                    .enumerate()
                    .map(|(i, b)| {
                        let at = format!("VRM blend shape group `{name}`, bind {i}");
                        bind(&at, b.mesh.map(|m| m as usize), b.index, b.weight.map(|w| w / 100.0))
                    })
                    .collect::<Result<_, _>>()?;
                list.push(Expression {
                    name,
                    binds,
                    is_binary: group.is_binary.unwrap_or(false),
                    override_blink: Override::None,
                    override_look_at: Override::None,
                    override_mouth: Override::None,
                });
            }
        } else {
            return Ok(None);
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(twice) = list.iter().find(|e| !seen.insert(e.name.clone())) {
            return Err(format!("VRM expression `{}` is defined twice", twice.name));
        }
        Ok(Some(Self { list }))
    }

    /// The morph weights of mesh `mesh` (`targets` of them) for expression weights `weights`
    /// (one per expression, in [`Self::list`]'s order): each expression's weight rounded if it
    /// is binary, scaled by the overrides of the others that show (block: off while any shows;
    /// blend: times one minus its weight), then its binds' weights added up.
    pub fn morph_weights(&self, weights: &[f32], mesh: usize, targets: usize) -> Vec<f32> {
        let output: Vec<f32> = self
            .list
            .iter()
            .zip(weights)
            .map(|(e, &w)| {
                if e.is_binary {
                    if w > 0.5 {
                        1.0
                    } else {
                        0.0
                    }
                } else {
                    w
                }
            })
            .collect();
        let (mut blink, mut look_at, mut mouth) = (1.0f32, 1.0f32, 1.0f32);
        let amount = |o: Override, w: f32| match o {
            Override::None => 0.0,
            Override::Block => (w > 0.0) as u8 as f32,
            Override::Blend => w,
        };
        for (e, &w) in self.list.iter().zip(&output) {
            blink *= 1.0 - amount(e.override_blink, w);
            look_at *= 1.0 - amount(e.override_look_at, w);
            mouth *= 1.0 - amount(e.override_mouth, w);
        }
        let mut out = vec![0.0; targets];
        for (e, &w) in self.list.iter().zip(&output) {
            let name = e.name.as_str();
            let mut applied = w;
            if BLINK.contains(&name) {
                applied *= blink;
            }
            if LOOK_AT.contains(&name) {
                applied *= look_at;
            }
            if MOUTH.contains(&name) {
                applied *= mouth;
            }
            for b in e.binds.iter().filter(|b| b.mesh == mesh && b.target < targets) {
                out[b.target] += applied * b.weight;
            }
        }
        out
    }
}

/// The nodes a VRM avatar's humanoid names as its head and eyes (VRM 1.0's `humanBones`, VRM
/// 0.x's `humanBones[]`), read through `serde_vrm`'s schema types. A humanoid that does not
/// follow the schema names none: the bones only place the take's optional head and eye angles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HeadBones {
    /// The `head` bone's node.
    pub head: Option<usize>,
    /// The `leftEye` bone's node.
    pub left_eye: Option<usize>,
    /// The `rightEye` bone's node.
    pub right_eye: Option<usize>,
}

impl HeadBones {
    /// The bones of a glTF file's JSON (none for a file that is not a VRM).
    pub fn of_json(root: &Value) -> Self {
        let extensions = &root["extensions"];
        if let Some(humanoid) = extensions.get("VRMC_vrm").and_then(|v| v.get("humanoid")) {
            use serde_vrm::vrm1::vrmc_vrm::humanoid::{HumanBoneName as B, Humanoid};
            let Ok(humanoid) = Humanoid::deserialize(humanoid) else { return Self::default() };
            let node = |bone: B| humanoid.human_bones.get(&bone).map(|b| b.node as usize);
            return Self { head: node(B::Head), left_eye: node(B::LeftEye), right_eye: node(B::RightEye) };
        }
        if let Some(humanoid) = extensions.get("VRM").and_then(|v| v.get("humanoid")) {
            use v0::BoneName as B;
            let Ok(humanoid) = v0::Humanoid::deserialize(humanoid) else { return Self::default() };
            let bones = humanoid.human_bones.unwrap_or_default();
            let node = |bone: B| {
                bones.iter().find(|b| b.bone == Some(bone)).and_then(|b| b.node).map(|n| n as usize)
            };
            return Self { head: node(B::Head), left_eye: node(B::LeftEye), right_eye: node(B::RightEye) };
        }
        Self::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn avatar() -> Expressions {
        let root = json!({ "extensions": { "VRMC_vrm": { "expressions": {
            "preset": {
                "aa": { "morphTargetBinds": [{ "node": 0, "index": 0, "weight": 1.0 }] },
                "blink": { "morphTargetBinds": [{ "node": 0, "index": 1, "weight": 1.0 }, { "node": 1, "index": 0, "weight": 0.5 }] },
                "happy": { "morphTargetBinds": [{ "node": 0, "index": 2, "weight": 0.8 }], "overrideBlink": "block", "overrideMouth": "blend" },
            },
            "custom": { "wink": { "morphTargetBinds": [{ "node": 0, "index": 1, "weight": 1.0 }], "isBinary": true } },
        } } } });
        Expressions::of_json(
            &root,
            |n| [Some(0), Some(3)].get(n).copied().flatten(),
            |m| [Some(3), None, None, Some(1)][m],
        )
        .unwrap()
        .unwrap()
    }

    #[test]
    fn expressions_mix_their_binds_round_binary_ones_and_apply_overrides() {
        let vrm = avatar();
        let names: Vec<&str> = vrm.list.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["aa", "blink", "happy", "wink"]);
        assert_eq!(vrm.list[1].binds[1], Bind { mesh: 3, target: 0, weight: 0.5 });
        // Nothing overriding: binds add up; the binary wink rounds 0.4 down.
        assert_eq!(vrm.morph_weights(&[0.5, 0.6, 0.0, 0.4], 0, 3), [0.5, 0.6, 0.0]);
        assert_eq!(vrm.morph_weights(&[0.5, 0.6, 0.0, 0.6], 0, 3), [0.5, 1.6, 0.0]);
        // Happy at 0.25 blocks the blink (face and its other mesh) and blends the mouth to 0.75.
        assert_eq!(vrm.morph_weights(&[0.5, 0.6, 0.25, 0.0], 0, 3), [0.375, 0.0, 0.2]);
        assert_eq!(vrm.morph_weights(&[0.5, 0.6, 0.25, 0.0], 3, 1), [0.0]);
        assert_eq!(vrm.morph_weights(&[0.5, 0.6, 0.0, 0.0], 3, 1), [0.3]);
    }

    #[test]
    fn vrm_0x_groups_take_the_new_names_and_bad_binds_are_named() {
        let root = json!({ "extensions": { "VRM": { "blendShapeMaster": { "blendShapeGroups": [
            { "name": "A", "presetName": "a", "binds": [{ "mesh": 0, "index": 1, "weight": 100 }] },
            { "name": "Joy", "presetName": "joy", "binds": [{ "mesh": 0, "index": 0, "weight": 50 }] },
            { "name": "Smirk", "presetName": "unknown", "binds": [] },
        ] } } } });
        let vrm = Expressions::of_json(&root, |_| None, |m| (m == 0).then_some(2)).unwrap().unwrap();
        let names: Vec<&str> = vrm.list.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["aa", "happy", "Smirk"]);
        assert_eq!(vrm.list[1].binds, [Bind { mesh: 0, target: 0, weight: 0.5 }]);
        assert!(Expressions::of_json(&json!({}), |_| None, |_| None).unwrap().is_none(), "not a VRM");
        let bad = json!({ "extensions": { "VRM": { "blendShapeMaster": { "blendShapeGroups": [
            { "presetName": "a", "binds": [{ "mesh": 0, "index": 5, "weight": 100 }] },
        ] } } } });
        let message = Expressions::of_json(&bad, |_| None, |m| (m == 0).then_some(2)).unwrap_err();
        assert!(
            message.contains("`aa`") && message.contains("morph target 5") && message.contains("has 2"),
            "{message}"
        );
    }

    #[test]
    fn expressions_off_the_schema_are_named_and_head_bones_are_found_in_both_versions() {
        let missing_weight = json!({ "extensions": { "VRMC_vrm": { "expressions": { "preset": {
            "aa": { "morphTargetBinds": [{ "node": 0, "index": 0 }] },
        } } } } });
        let message = Expressions::of_json(&missing_weight, |_| Some(0), |_| Some(1)).unwrap_err();
        assert!(message.contains("`aa`") && message.contains("weight"), "{message}");
        let bad_override = json!({ "extensions": { "VRMC_vrm": { "expressions": { "custom": {
            "smirk": { "morphTargetBinds": [], "overrideBlink": "sometimes" },
        } } } } });
        let message = Expressions::of_json(&bad_override, |_| Some(0), |_| Some(1)).unwrap_err();
        assert!(message.contains("`smirk`") && message.contains("sometimes"), "{message}");
        let bad_preset = json!({ "extensions": { "VRM": { "blendShapeMaster": { "blendShapeGroups": [
            { "presetName": "grin", "binds": [] },
        ] } } } });
        let message = Expressions::of_json(&bad_preset, |_| None, |_| None).unwrap_err();
        assert!(message.contains("blendShapeMaster") && message.contains("grin"), "{message}");

        let vrm1 = json!({ "extensions": { "VRMC_vrm": { "humanoid": { "humanBones": {
            "hips": { "node": 0 }, "head": { "node": 4 }, "leftEye": { "node": 5 },
        } } } } });
        assert_eq!(
            HeadBones::of_json(&vrm1),
            HeadBones { head: Some(4), left_eye: Some(5), right_eye: None }
        );
        let vrm0 = json!({ "extensions": { "VRM": { "humanoid": { "humanBones": [
            { "bone": "head", "node": 2 }, { "bone": "rightEye", "node": 3 }, { "bone": "hips", "node": 0 },
        ] } } } });
        assert_eq!(
            HeadBones::of_json(&vrm0),
            HeadBones { head: Some(2), left_eye: None, right_eye: Some(3) }
        );
        assert_eq!(HeadBones::of_json(&json!({})), HeadBones::default());
    }
}
