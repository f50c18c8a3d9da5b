//! The Virtual Motion Capture protocol (VMC, OSC over UDP) as VTuber apps speak it: a frame is
//! `/VMC/Ext/Blend/Val name value` per expression, then `/VMC/Ext/Blend/Apply`; bones are
//! `/VMC/Ext/Bone/Pos name px py pz qx qy qz qw` (Unity's axes and humanoid bone names).
//!
//! [`encode_frame`] writes one frame as one OSC bundle (one datagram, so a frame arrives whole
//! or not at all); [`VmcReader`] gathers the values of frames that any VMC sender sends, in
//! bundles or as single messages, with the names and their number bounded.

use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType};

/// The port VMC receivers (the VTuber apps) listen on by default.
pub const DEFAULT_PORT: u16 = 39539;

/// The longest expression name accepted, in bytes.
pub const MAX_NAME_BYTES: usize = 64;

/// The most expressions one frame may carry.
pub const MAX_VALUES: usize = 512;

/// The most bundles one datagram may hold (nested or side by side): VMC senders send one, and
/// the OSC decoder recurses into each.
pub const MAX_BUNDLES: usize = 8;

/// One bone's rotation, as a unit quaternion in Unity's axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Bone {
    /// Unity's humanoid bone name (`Head`, `LeftEye`, `RightEye`).
    pub name: String,
    /// `[x, y, z, w]`.
    pub rotation: [f32; 4],
}

/// One frame to send: expression values, in order, and bone rotations.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VmcFrame {
    /// `(expression name, value)`.
    pub values: Vec<(String, f32)>,
    /// Bone rotations (position 0).
    pub bones: Vec<Bone>,
}

/// The rotation of Unity Euler angles (radians; applied about Z, then X, then Y, as Unity
/// does): `yaw` about Y, `pitch` about X, `roll` about Z.
pub fn euler_to_quaternion(yaw: f32, pitch: f32, roll: f32) -> [f32; 4] {
    let half = |a: f32| ((a * 0.5).sin(), (a * 0.5).cos());
    let ((sy, cy), (sx, cx), (sz, cz)) = (half(yaw), half(pitch), half(roll));
    // q = q_y · q_x · q_z
    let (x1, y1, z1, w1) = (cy * sx, sy * cx, -sy * sx, cy * cx); // q_y · q_x
    [x1 * cz + y1 * sz, y1 * cz - x1 * sz, w1 * sz + z1 * cz, w1 * cz - z1 * sz]
}

/// One frame as one OSC bundle: every value, the bones, then `Apply`.
pub fn encode_frame(frame: &VmcFrame) -> Vec<u8> {
    let message = |addr: &str, args: Vec<OscType>| OscPacket::Message(OscMessage { addr: addr.into(), args });
    let mut content: Vec<OscPacket> = frame
        .values
        .iter()
        .map(|(name, value)| {
            message("/VMC/Ext/Blend/Val", vec![OscType::String(name.clone()), OscType::Float(*value)])
        })
        .collect();
    for bone in &frame.bones {
        let mut args = vec![OscType::String(bone.name.clone()), 0.0.into(), 0.0.into(), 0.0.into()];
        args.extend(bone.rotation.iter().map(|&q| OscType::Float(q)));
        content.push(message("/VMC/Ext/Bone/Pos", args));
    }
    content.push(message("/VMC/Ext/Blend/Apply", vec![]));
    let bundle = OscPacket::Bundle(OscBundle { timetag: OscTime { seconds: 0, fractional: 1 }, content });
    // Encoding a bundle of strings and floats cannot fail.
    rosc::encoder::encode(&bundle).unwrap_or_default()
}

/// Why a VMC datagram was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VmcError {
    /// Not OSC.
    #[error("not OSC: {0}")]
    NotOsc(String),
    /// More bundles than [`MAX_BUNDLES`].
    #[error("more than {MAX_BUNDLES} bundles in one datagram")]
    TooManyBundles,
    /// A `Blend/Val` without a string and a float.
    #[error("/VMC/Ext/Blend/Val needs a name and a float")]
    BadValue,
    /// A name longer than [`MAX_NAME_BYTES`].
    #[error("an expression name of {0} bytes")]
    NameLength(usize),
    /// More than [`MAX_VALUES`] expressions before an `Apply`.
    #[error("more than {MAX_VALUES} expressions in one frame")]
    TooManyValues,
    /// A NaN or infinite value.
    #[error("{name} is {value}")]
    NotFinite {
        /// The expression.
        name: String,
        /// Its value.
        value: f32,
    },
}

impl VmcError {
    /// A short name of the reason, for drop counts.
    pub fn reason(&self) -> &'static str {
        match self {
            VmcError::NotOsc(_) => "not OSC",
            VmcError::TooManyBundles => "too many bundles",
            VmcError::BadValue => "bad Blend/Val",
            VmcError::NameLength(_) => "name length",
            VmcError::TooManyValues => "too many expressions",
            VmcError::NotFinite { .. } => "NaN or infinite value",
        }
    }
}

/// Gathers `Blend/Val` messages until `Apply` makes them a frame. A value keeps its last
/// setting until it is sent again, as VMC receivers do.
#[derive(Debug, Default)]
pub struct VmcReader {
    values: Vec<(String, f32)>,
}

impl VmcReader {
    /// Reads one datagram; returns the frames it completed (each `Apply`'s values, in the
    /// order their names first came). A datagram with anything wrong changes nothing.
    pub fn read(&mut self, datagram: &[u8]) -> Result<Vec<Vec<(String, f32)>>, VmcError> {
        if count_bundles(datagram) > MAX_BUNDLES {
            return Err(VmcError::TooManyBundles);
        }
        let (_, packet) =
            rosc::decoder::decode_udp(datagram).map_err(|e| VmcError::NotOsc(format!("{e:?}")))?;
        let mut messages = Vec::new();
        flatten(&packet, &mut messages);
        let mut values = self.values.clone();
        let mut frames = Vec::new();
        for m in messages {
            match m.addr.as_str() {
                "/VMC/Ext/Blend/Val" => {
                    let [OscType::String(name), OscType::Float(value)] = &m.args[..] else {
                        return Err(VmcError::BadValue);
                    };
                    if name.len() > MAX_NAME_BYTES {
                        return Err(VmcError::NameLength(name.len()));
                    }
                    if !value.is_finite() {
                        return Err(VmcError::NotFinite { name: name.clone(), value: *value });
                    }
                    match values.iter().position(|(n, _)| n == name) {
                        Some(i) => values[i].1 = *value,
                        None if values.len() < MAX_VALUES => values.push((name.clone(), *value)),
                        None => return Err(VmcError::TooManyValues),
                    }
                }
                "/VMC/Ext/Blend/Apply" => frames.push(values.clone()),
                // Bones, the root, time and status: not expressions.
                _ => {}
            }
        }
        self.values = values;
        Ok(frames)
    }
}

fn flatten<'a>(packet: &'a OscPacket, out: &mut Vec<&'a OscMessage>) {
    match packet {
        OscPacket::Message(m) => out.push(m),
        OscPacket::Bundle(b) => b.content.iter().for_each(|p| flatten(p, out)),
    }
}

/// How many `#bundle` tags a datagram holds (an upper bound on the decoder's recursion).
fn count_bundles(datagram: &[u8]) -> usize {
    datagram.windows(8).filter(|w| w == b"#bundle\0").count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_encoded_is_read_back() {
        let frame = VmcFrame {
            values: vec![("aa".into(), 0.25), ("blinkLeft".into(), 1.0)],
            bones: vec![Bone { name: "Head".into(), rotation: euler_to_quaternion(0.1, 0.2, 0.3) }],
        };
        let mut reader = VmcReader::default();
        let frames = reader.read(&encode_frame(&frame)).unwrap();
        assert_eq!(frames, vec![frame.values.clone()]);
        // Values arrive as separate datagrams too, and keep their last setting.
        let single = |addr: &str, args: Vec<OscType>| {
            rosc::encoder::encode(&OscPacket::Message(OscMessage { addr: addr.into(), args })).unwrap()
        };
        assert!(reader
            .read(&single("/VMC/Ext/Blend/Val", vec!["aa".to_string().into(), 0.5f32.into()]))
            .unwrap()
            .is_empty());
        let applied = reader.read(&single("/VMC/Ext/Blend/Apply", vec![])).unwrap();
        assert_eq!(applied, vec![vec![("aa".into(), 0.5), ("blinkLeft".into(), 1.0)]]);
    }

    #[test]
    fn the_quaternion_is_unitys_zxy_euler_rotation() {
        // Rotating the forward axis (0, 0, 1) by yaw alone turns it about Y.
        let rotate = |q: [f32; 4], v: [f32; 3]| {
            let [x, y, z, w] = q;
            let (u, s) = ([x, y, z], w);
            let dot = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
            let cross = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
            let uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
            [0, 1, 2].map(|i| 2.0 * dot * u[i] + (s * s - uu) * v[i] + 2.0 * s * cross[i])
        };
        let yawed = rotate(euler_to_quaternion(0.5, 0.0, 0.0), [0.0, 0.0, 1.0]);
        assert!((yawed[0] - 0.5f32.sin()).abs() < 1e-6 && (yawed[2] - 0.5f32.cos()).abs() < 1e-6);
        // The order: roll first, then pitch, then yaw (Unity's), checked on a vector.
        let (yaw, pitch, roll) = (0.3f32, -0.4f32, 0.7f32);
        let v = [0.2, -0.5, 0.8];
        let by_steps = rotate(
            euler_to_quaternion(yaw, 0.0, 0.0),
            rotate(euler_to_quaternion(0.0, pitch, 0.0), rotate(euler_to_quaternion(0.0, 0.0, roll), v)),
        );
        let at_once = rotate(euler_to_quaternion(yaw, pitch, roll), v);
        for i in 0..3 {
            assert!((by_steps[i] - at_once[i]).abs() < 1e-5, "{by_steps:?} vs {at_once:?}");
        }
        let q = euler_to_quaternion(yaw, pitch, roll);
        assert!((q.iter().map(|c| c * c).sum::<f32>() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn hostile_datagrams_are_refused_and_change_nothing() {
        let mut reader = VmcReader::default();
        let val = |name: String, v: f32| {
            rosc::encoder::encode(&OscPacket::Message(OscMessage {
                addr: "/VMC/Ext/Blend/Val".into(),
                args: vec![name.into(), v.into()],
            }))
            .unwrap()
        };
        assert!(matches!(reader.read(b"garbage").unwrap_err(), VmcError::NotOsc(_)));
        assert!(matches!(reader.read(&val("x".repeat(200), 0.1)).unwrap_err(), VmcError::NameLength(200)));
        assert!(matches!(reader.read(&val("a".into(), f32::NAN)).unwrap_err(), VmcError::NotFinite { .. }));
        let wrong = rosc::encoder::encode(&OscPacket::Message(OscMessage {
            addr: "/VMC/Ext/Blend/Val".into(),
            args: vec![1i32.into()],
        }))
        .unwrap();
        assert_eq!(reader.read(&wrong).unwrap_err(), VmcError::BadValue);
        let many =
            VmcFrame { values: (0..MAX_VALUES + 1).map(|i| (format!("e{i}"), 0.0)).collect(), bones: vec![] };
        assert_eq!(reader.read(&encode_frame(&many)).unwrap_err(), VmcError::TooManyValues);
        // Bundles nested a thousand deep are refused before the recursive decoder sees them.
        let mut nested = OscPacket::Message(OscMessage { addr: "/VMC/Ext/Blend/Apply".into(), args: vec![] });
        for _ in 0..1000 {
            nested = OscPacket::Bundle(OscBundle {
                timetag: OscTime { seconds: 0, fractional: 1 },
                content: vec![nested],
            });
        }
        let deep = rosc::encoder::encode(&nested).unwrap();
        assert_eq!(reader.read(&deep).unwrap_err(), VmcError::TooManyBundles);
        // None of it left a value behind.
        assert_eq!(
            reader.read(&encode_frame(&VmcFrame::default())).unwrap(),
            vec![Vec::<(String, f32)>::new()]
        );
    }

    proptest::proptest! {
        #[test]
        fn no_datagram_panics(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
            let _ = VmcReader::default().read(&bytes);
        }
    }
}
