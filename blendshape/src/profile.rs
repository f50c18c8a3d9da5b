//! [`Profile`]: a target's calibration, applied to retargeted weights — per channel a gain, an
//! offset and limits, and whether the neutral is calibrated — read from a small TOML file.
//!
//! ```toml
//! # Subtract what retargeting gives for the source's neutral frame (the default).
//! neutral_calibration = true
//!
//! # Per target channel: w ← clamp(gain · w + offset, min, max). Unnamed channels are unchanged.
//! [channels.jawOpen]
//! gain = 1.2
//! max = 0.9
//!
//! [channels.browInnerUp]
//! offset = -0.05
//!
//! # GLB output: the nodes the take's head and eye angles (radians) turn; each frame's rotation
//! # is the node's rest rotation times Ry(yaw) · Rx(pitch) · Rz(roll).
//! [nodes]
//! head = "Head"
//! left_eye = "LeftEye"
//! right_eye = "RightEye"
//! ```
//!
//! ```
//! use blendshape::{Animation, Profile};
//!
//! let profile = Profile::parse("[channels.jawOpen]\ngain = 2.0\nmax = 0.9\n", "p.toml".as_ref()).unwrap();
//! let take = Animation::new(vec!["jawOpen".into(), "eyeBlinkLeft".into()], 30.0, vec![0.3, 0.3]).unwrap();
//! let out = profile.apply(&take).unwrap();
//! assert_eq!(out.frame(0), [0.6, 0.3]);
//! ```

use crate::animation::Animation;
use crate::error::{AnimationError, Location};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The largest gain, offset or limit a profile may give (weights live in [0, 1]; larger values
/// are typing mistakes, and would make shapes explode).
pub const MAX_PROFILE_VALUE: f32 = 100.0;

/// One target channel's calibration: `w ← clamp(gain · w + offset, min, max)`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChannelCalibration {
    /// Multiplies the retargeted weight (1 keeps it).
    pub gain: f32,
    /// Added after the gain (0 keeps it).
    pub offset: f32,
    /// Lower limit of the result.
    pub min: f32,
    /// Upper limit of the result.
    pub max: f32,
}

impl Default for ChannelCalibration {
    fn default() -> Self {
        Self { gain: 1.0, offset: 0.0, min: 0.0, max: 1.0 }
    }
}

impl ChannelCalibration {
    /// The calibrated weight.
    pub fn apply(&self, w: f32) -> f32 {
        (self.gain * w + self.offset).clamp(self.min, self.max)
    }
}

/// `[nodes]`: the glTF nodes (by name) that a Live Link take's head and eye angles turn in GLB
/// output ([`crate::gltf::add_animation_to_glb`]). A target without eye nodes keeps its eye-look
/// shapes; the angles are written as rotations only where a node is named.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RotationNodes {
    /// Turned by `HeadYaw`, `HeadPitch`, `HeadRoll`.
    pub head: Option<String>,
    /// Turned by `LeftEyeYaw`, `LeftEyePitch`, `LeftEyeRoll`.
    pub left_eye: Option<String>,
    /// Turned by `RightEyeYaw`, `RightEyePitch`, `RightEyeRoll`.
    pub right_eye: Option<String>,
}

impl RotationNodes {
    /// The take's yaw, pitch and roll channels of the head, the left eye and the right eye.
    pub const CHANNELS: [[&'static str; 3]; 3] = [
        ["HeadYaw", "HeadPitch", "HeadRoll"],
        ["LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll"],
        ["RightEyeYaw", "RightEyePitch", "RightEyeRoll"],
    ];

    /// `(node name, the take's yaw, pitch and roll channels)` for each named node.
    pub fn named(&self) -> Vec<(&str, [&'static str; 3])> {
        [&self.head, &self.left_eye, &self.right_eye]
            .into_iter()
            .zip(Self::CHANNELS)
            .filter_map(|(node, channels)| node.as_deref().map(|n| (n, channels)))
            .collect()
    }
}

/// A target's calibration profile ([module docs](self) show the file).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Profile {
    /// Whether retargeting through the networks maps the source's neutral frame to the
    /// target's neutral (`(w − n)/(1 − n)`, see the `cli` pipeline); on by default.
    pub neutral_calibration: bool,
    /// Per target channel, by exact shape name.
    pub channels: BTreeMap<String, ChannelCalibration>,
    /// glTF output: the nodes the take's head and eye rotations turn.
    pub nodes: RotationNodes,
    /// The file it was read from (named in errors).
    #[serde(skip)]
    pub path: std::path::PathBuf,
}

impl Default for Profile {
    fn default() -> Self {
        Self {
            neutral_calibration: true,
            channels: BTreeMap::new(),
            nodes: RotationNodes::default(),
            path: "built-in default profile".into(),
        }
    }
}

impl Profile {
    /// Reads a profile file.
    pub fn read(path: &Path) -> Result<Self, AnimationError> {
        let text = crate::fsutil::read_text(path)
            .map_err(|source| AnimationError::Io { at: Location::file(path), source })?;
        Self::parse(&text, path)
    }

    /// Parses profile TOML; `path` names it in errors. Every value must be finite and within
    /// ±[`MAX_PROFILE_VALUE`], and `min ≤ max`.
    pub fn parse(text: &str, path: &Path) -> Result<Self, AnimationError> {
        let mut profile: Profile = toml::from_str(text).map_err(|e| AnimationError::Parse {
            at: Location::of_toml_error(path, text, &e),
            message: e.message().to_string(),
        })?;
        profile.path = path.to_path_buf();
        for (name, c) in &profile.channels {
            let bad = |message: String| AnimationError::Parse {
                at: Location::file(path),
                message: format!("channel `{name}`: {message}"),
            };
            for (key, v) in [("gain", c.gain), ("offset", c.offset), ("min", c.min), ("max", c.max)] {
                if !(v.is_finite() && v.abs() <= MAX_PROFILE_VALUE) {
                    return Err(bad(format!(
                        "{key} = {v} is not a finite number within ±{MAX_PROFILE_VALUE}"
                    )));
                }
            }
            if c.min > c.max {
                return Err(bad(format!("min {} is above max {}", c.min, c.max)));
            }
        }
        Ok(profile)
    }

    /// Checks that every profiled channel is one of `channels` (a target rig's shape names), so
    /// a misspelt name is an error naming it and the profile, not silently ignored.
    pub fn check_channels<S: AsRef<str>>(&self, channels: &[S]) -> Result<(), AnimationError> {
        match self.channels.keys().find(|name| !channels.iter().any(|c| c.as_ref() == name.as_str())) {
            Some(name) => Err(AnimationError::Parse {
                at: Location::file(&self.path),
                message: format!(
                    "channel `{name}` is not one of the target's {} channels (names are exact)",
                    channels.len()
                ),
            }),
            None => Ok(()),
        }
    }

    /// `animation` with each profiled channel calibrated ([`Profile::check_channels`] first).
    pub fn apply(&self, animation: &Animation) -> Result<Animation, AnimationError> {
        self.check_channels(animation.channels())?;
        let indexed: Vec<(usize, ChannelCalibration)> = self
            .channels
            .iter()
            .filter_map(|(name, c)| animation.channel_index(name).map(|i| (i, *c)))
            .collect();
        let stride = animation.channels().len();
        let mut values = animation.values().to_vec();
        for frame in values.chunks_mut(stride) {
            for &(index, c) in &indexed {
                frame[index] = c.apply(frame[index]);
            }
        }
        animation.with_values(values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn take() -> Animation {
        let names = ["jawOpen", "browInnerUp", "eyeBlinkLeft", "mouthSmileLeft"].map(String::from).to_vec();
        let values: Vec<f32> = (0..8).flat_map(|f| (0..4).map(move |c| (f * 4 + c) as f32 / 32.0)).collect();
        Animation::new(names, 30.0, values).unwrap()
    }

    #[test]
    fn each_channel_is_calibrated_as_specified_and_the_rest_unchanged() {
        let text = "neutral_calibration = false\n\
                    [channels.jawOpen]\ngain = 2.0\n\
                    [channels.browInnerUp]\noffset = -0.1\n\
                    [channels.mouthSmileLeft]\ngain = 0.5\noffset = 0.2\nmin = 0.25\nmax = 0.3\n";
        let profile = Profile::parse(text, Path::new("p.toml")).unwrap();
        assert!(!profile.neutral_calibration);
        let (input, out) = (take(), profile.apply(&take()).unwrap());
        for f in 0..input.frame_count() {
            let (w, o) = (input.frame(f), out.frame(f));
            assert_eq!(o[0], (2.0 * w[0]).clamp(0.0, 1.0), "gain, then the default limits");
            assert_eq!(o[1], (w[1] - 0.1).max(0.0), "offset, clamped at 0");
            assert_eq!(o[2], w[2], "an unnamed channel is unchanged");
            assert_eq!(o[3], (0.5 * w[3] + 0.2).clamp(0.25, 0.3), "gain, offset, then min and max");
        }
        assert!(out.frame(7)[0] == 1.0 && out.frame(0)[1] == 0.0, "the limits were reached");
        assert_eq!(Profile::default().apply(&input).unwrap(), input);
        assert!(Profile::default().neutral_calibration);
        assert!(profile.check_channels(&["jawOpen", "browInnerUp", "mouthSmileLeft"]).is_ok());
        assert!(profile.check_channels(&["jawOpen", "browInnerUp"]).is_err());
    }

    #[test]
    fn bad_profiles_are_errors_naming_the_file_and_channel() {
        let p = Path::new("p.toml");
        let err = |text: &str| Profile::parse(text, p).unwrap_err().to_string();
        assert!(
            err("[channels.jawOpen]\ngian = 2\n").contains("p.toml:2"),
            "{}",
            err("[channels.jawOpen]\ngian = 2\n")
        );
        assert!(err("smooth = 1\n").contains("p.toml"));
        assert!(err("[channels.jawOpen]\nmin = 0.8\nmax = 0.2\n").contains("jawOpen"));
        assert!(err("[channels.jawOpen]\ngain = 1e9\n").contains("gain"));
        assert!(err("[channels.jawOpen]\noffset = nan\n").contains("offset"));
        let misspelt = Profile::parse("[channels.jawOpn]\ngain = 2\n", p).unwrap();
        let e = misspelt.apply(&take()).unwrap_err().to_string();
        assert!(e.contains("jawOpn") && e.contains("p.toml"), "{e}");
    }
}
