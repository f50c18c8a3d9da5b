//! The Live Link Face UDP packet, protocol version 6: what the iPhone app sends to Unreal's
//! Live Link (port 11111 by default), one frame per datagram. All fields big-endian:
//!
//! | field | type |
//! |---|---|
//! | version | `u8`, 6 |
//! | device id | `i32` length + UTF-8 |
//! | subject name | `i32` length + UTF-8 |
//! | frame time | `i32` frame, `f32` sub-frame, `i32` rate numerator, `i32` denominator |
//! | values | `u8` count (61), then 61 `f32`: [`SHAPES`] then [`ANGLES`] |
//!
//! [`Packet::decode`] trusts nothing it reads: every length is checked against the datagram
//! before anything is allocated, names are bounded, and every value must be finite.

use std::fmt;

/// The protocol version this module reads and writes.
pub const VERSION: u8 = 6;

/// The 52 ARKit blendshapes in the order a packet carries them (Live Link Face's order, also
/// that of its CSV recordings).
pub const SHAPES: [&str; 52] = [
    "EyeBlinkLeft",
    "EyeLookDownLeft",
    "EyeLookInLeft",
    "EyeLookOutLeft",
    "EyeLookUpLeft",
    "EyeSquintLeft",
    "EyeWideLeft",
    "EyeBlinkRight",
    "EyeLookDownRight",
    "EyeLookInRight",
    "EyeLookOutRight",
    "EyeLookUpRight",
    "EyeSquintRight",
    "EyeWideRight",
    "JawForward",
    "JawRight",
    "JawLeft",
    "JawOpen",
    "MouthClose",
    "MouthFunnel",
    "MouthPucker",
    "MouthRight",
    "MouthLeft",
    "MouthSmileLeft",
    "MouthSmileRight",
    "MouthFrownLeft",
    "MouthFrownRight",
    "MouthDimpleLeft",
    "MouthDimpleRight",
    "MouthStretchLeft",
    "MouthStretchRight",
    "MouthRollLower",
    "MouthRollUpper",
    "MouthShrugLower",
    "MouthShrugUpper",
    "MouthPressLeft",
    "MouthPressRight",
    "MouthLowerDownLeft",
    "MouthLowerDownRight",
    "MouthUpperUpLeft",
    "MouthUpperUpRight",
    "BrowDownLeft",
    "BrowDownRight",
    "BrowInnerUp",
    "BrowOuterUpLeft",
    "BrowOuterUpRight",
    "CheekPuff",
    "CheekSquintLeft",
    "CheekSquintRight",
    "NoseSneerLeft",
    "NoseSneerRight",
    "TongueOut",
];

/// The head and eye angles after the shapes, radians: Live Link's rotation channels, as its
/// CSV names them.
pub use blendshape::animation::LIVE_LINK_ROTATIONS as ANGLES;

/// Values a packet carries: [`SHAPES`] then [`ANGLES`].
pub const VALUE_COUNT: usize = SHAPES.len() + ANGLES.len();

/// The longest device id or subject name accepted, in bytes (the app sends a UUID and the
/// phone's name).
pub const MAX_NAME_BYTES: usize = 64;

/// When a frame was captured: a timecode frame, its fraction, and the frame rate
/// `numerator / denominator`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTime {
    /// Frame number of the timecode.
    pub frame: i32,
    /// Fraction of a frame, in `[0, 1)`.
    pub sub_frame: f32,
    /// Frame rate numerator (frames).
    pub rate_numerator: i32,
    /// Frame rate denominator (seconds).
    pub rate_denominator: i32,
}

impl FrameTime {
    /// Frames per second.
    pub fn rate(&self) -> f64 {
        self.rate_numerator as f64 / self.rate_denominator as f64
    }
}

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Packet {
    /// The sending device (the app sends a UUID).
    pub device_id: String,
    /// The subject name the app is set to (the phone's name by default).
    pub subject: String,
    /// When it was captured.
    pub time: FrameTime,
    /// [`VALUE_COUNT`] values: [`SHAPES`] weights in `[0, 1]` then [`ANGLES`] in radians.
    pub values: [f32; VALUE_COUNT],
}

/// Why a datagram is not a packet: each is a counted reason to drop it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PacketError {
    /// The datagram ends inside a field.
    #[error("truncated: {field} needs byte {needed}, the datagram has {length}")]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// The byte it needed.
        needed: usize,
        /// The datagram's length.
        length: usize,
    },
    /// Another protocol version.
    #[error("protocol version {0}, not {VERSION}")]
    Version(u8),
    /// A negative or too long name.
    #[error("{field} length {length}: at most {MAX_NAME_BYTES} bytes")]
    NameLength {
        /// `device id` or `subject name`.
        field: &'static str,
        /// The length it declared.
        length: i64,
    },
    /// A name that is not UTF-8.
    #[error("{0} is not UTF-8")]
    NotUtf8(&'static str),
    /// Another value count.
    #[error("{0} values, not {VALUE_COUNT}")]
    ValueCount(u8),
    /// A frame rate that is not a positive number of frames per second up to 1,000.
    #[error("frame rate {numerator}/{denominator}")]
    FrameRate {
        /// Numerator.
        numerator: i32,
        /// Denominator.
        denominator: i32,
    },
    /// A NaN or infinite value.
    #[error("{channel} is {value}")]
    NotFinite {
        /// The channel's name ([`SHAPES`], [`ANGLES`], or `sub-frame`).
        channel: &'static str,
        /// The value.
        value: f32,
    },
    /// Bytes after the last value.
    #[error("{0} bytes after the values")]
    Trailing(usize),
}

impl PacketError {
    /// A short name of the reason, for drop counts.
    pub fn reason(&self) -> &'static str {
        match self {
            PacketError::Truncated { .. } => "truncated",
            PacketError::Version(_) => "wrong version",
            PacketError::NameLength { .. } => "name length",
            PacketError::NotUtf8(_) => "name not UTF-8",
            PacketError::ValueCount(_) => "value count",
            PacketError::FrameRate { .. } => "frame rate",
            PacketError::NotFinite { .. } => "NaN or infinite value",
            PacketError::Trailing(_) => "trailing bytes",
        }
    }
}

/// A cursor over a datagram that never reads past its end.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], PacketError> {
        let end =
            self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or(PacketError::Truncated {
                field,
                needed: self.at.saturating_add(n),
                length: self.bytes.len(),
            })?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, PacketError> {
        Ok(self.take(1, field)?[0])
    }

    fn i32(&mut self, field: &'static str) -> Result<i32, PacketError> {
        let b = self.take(4, field)?;
        Ok(i32::from_be_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn f32(&mut self, field: &'static str) -> Result<f32, PacketError> {
        let b = self.take(4, field)?;
        Ok(f32::from_be_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn name(&mut self, field: &'static str) -> Result<String, PacketError> {
        let length = self.i32(field)?;
        if !(0..=MAX_NAME_BYTES as i32).contains(&length) {
            return Err(PacketError::NameLength { field, length: length as i64 });
        }
        let bytes = self.take(length as usize, field)?;
        String::from_utf8(bytes.to_vec()).map_err(|_| PacketError::NotUtf8(field))
    }
}

impl Packet {
    /// Decodes one datagram.
    pub fn decode(bytes: &[u8]) -> Result<Packet, PacketError> {
        let mut r = Reader { bytes, at: 0 };
        let version = r.u8("version")?;
        if version != VERSION {
            return Err(PacketError::Version(version));
        }
        let device_id = r.name("device id")?;
        let subject = r.name("subject name")?;
        let time = FrameTime {
            frame: r.i32("frame")?,
            sub_frame: r.f32("sub-frame")?,
            rate_numerator: r.i32("frame rate")?,
            rate_denominator: r.i32("frame rate")?,
        };
        let count = r.u8("value count")?;
        if count as usize != VALUE_COUNT {
            return Err(PacketError::ValueCount(count));
        }
        let mut values = [0.0f32; VALUE_COUNT];
        let names = SHAPES.iter().chain(ANGLES.iter());
        for (value, name) in values.iter_mut().zip(names) {
            *value = r.f32(name)?;
            if !value.is_finite() {
                return Err(PacketError::NotFinite { channel: name, value: *value });
            }
        }
        if r.at != bytes.len() {
            return Err(PacketError::Trailing(bytes.len() - r.at));
        }
        if !time.sub_frame.is_finite() {
            return Err(PacketError::NotFinite { channel: "sub-frame", value: time.sub_frame });
        }
        let rate = time.rate();
        if time.rate_numerator <= 0 || time.rate_denominator <= 0 || rate > 1000.0 {
            return Err(PacketError::FrameRate {
                numerator: time.rate_numerator,
                denominator: time.rate_denominator,
            });
        }
        Ok(Packet { device_id, subject, time, values })
    }

    /// The datagram for this packet. Names longer than [`MAX_NAME_BYTES`] are cut at a
    /// character boundary, so what is sent decodes.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(32 + 2 * MAX_NAME_BYTES + 4 * VALUE_COUNT);
        out.push(VERSION);
        for name in [&self.device_id, &self.subject] {
            let name = cut_to(name, MAX_NAME_BYTES);
            out.extend_from_slice(&(name.len() as i32).to_be_bytes());
            out.extend_from_slice(name.as_bytes());
        }
        out.extend_from_slice(&self.time.frame.to_be_bytes());
        out.extend_from_slice(&self.time.sub_frame.to_be_bytes());
        out.extend_from_slice(&self.time.rate_numerator.to_be_bytes());
        out.extend_from_slice(&self.time.rate_denominator.to_be_bytes());
        out.push(VALUE_COUNT as u8);
        for v in &self.values {
            out.extend_from_slice(&v.to_be_bytes());
        }
        out
    }

    /// The value of the shape or angle called `name` (as in [`SHAPES`] / [`ANGLES`]).
    pub fn value(&self, name: &str) -> Option<f32> {
        channel_names().position(|n| n == name).map(|i| self.values[i])
    }
}

/// [`SHAPES`] then [`ANGLES`]: the name of each of a packet's values.
pub fn channel_names() -> impl Iterator<Item = &'static str> {
    SHAPES.iter().chain(ANGLES.iter()).copied()
}

/// `name` cut to at most `bytes` bytes at a character boundary.
fn cut_to(name: &str, bytes: usize) -> &str {
    let mut end = name.len().min(bytes);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    &name[..end]
}

/// A device id in the app's form (a UUID, 36 characters) made from `seed` (a subject name):
/// the same name gives the same id. Some readers accept only ids of this length.
pub fn device_id_for(seed: &str) -> String {
    // FNV-1a, twice with different offsets, for 128 bits.
    let hash =
        |offset: u64| seed.bytes().fold(offset, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3));
    let (a, b) = (hash(0xcbf2_9ce4_8422_2325), hash(0x6c62_272e_07bb_0142));
    let hex = format!("{a:016X}{b:016X}");
    format!("{}-{}-{}-{}-{}", &hex[0..8], &hex[8..12], &hex[12..16], &hex[16..20], &hex[20..32])
}

impl fmt::Display for FrameTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "frame {} + {:.3} at {}/{} fps",
            self.frame, self.sub_frame, self.rate_numerator, self.rate_denominator
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn packet() -> Packet {
        let mut values = [0.0; VALUE_COUNT];
        for (i, v) in values.iter_mut().enumerate() {
            *v = i as f32 / 100.0;
        }
        Packet {
            device_id: device_id_for("iPhone"),
            subject: "iPhone".into(),
            time: FrameTime { frame: 1234, sub_frame: 0.25, rate_numerator: 60, rate_denominator: 1 },
            values,
        }
    }

    /// The packet by hand, field by field, as the module's table describes it.
    fn by_hand(p: &Packet) -> Vec<u8> {
        let mut b = vec![6u8];
        b.extend(36i32.to_be_bytes());
        b.extend(p.device_id.as_bytes());
        b.extend(6i32.to_be_bytes());
        b.extend(b"iPhone");
        b.extend(1234i32.to_be_bytes());
        b.extend(0.25f32.to_be_bytes());
        b.extend(60i32.to_be_bytes());
        b.extend(1i32.to_be_bytes());
        b.push(61);
        for v in &p.values {
            b.extend(v.to_be_bytes());
        }
        b
    }

    #[test]
    fn encodes_the_documented_layout_and_decodes_it_back() {
        let p = packet();
        assert_eq!(p.device_id.len(), 36);
        assert_eq!(p.encode(), by_hand(&p));
        assert_eq!(Packet::decode(&by_hand(&p)).unwrap(), p);
        assert_eq!(p.value("JawOpen"), Some(0.17));
        assert_eq!(p.value("RightEyeRoll"), Some(0.60));
    }

    #[test]
    fn every_truncation_and_every_bad_field_is_a_typed_error() {
        let good = packet().encode();
        for cut in 0..good.len() {
            let err = Packet::decode(&good[..cut]).unwrap_err();
            assert!(matches!(err, PacketError::Truncated { .. }), "cut at {cut}: {err}");
        }
        let mut longer = good.clone();
        longer.push(0);
        assert_eq!(Packet::decode(&longer).unwrap_err(), PacketError::Trailing(1));
        let mut v5 = good.clone();
        v5[0] = 5;
        assert_eq!(Packet::decode(&v5).unwrap_err(), PacketError::Version(5));
        // A million-byte name is refused before anything is allocated or read.
        let mut huge = good.clone();
        huge[1..5].copy_from_slice(&1_000_000i32.to_be_bytes());
        assert!(matches!(
            Packet::decode(&huge).unwrap_err(),
            PacketError::NameLength { length: 1_000_000, .. }
        ));
        let mut negative = good.clone();
        negative[1..5].copy_from_slice(&(-4i32).to_be_bytes());
        assert!(matches!(Packet::decode(&negative).unwrap_err(), PacketError::NameLength { length: -4, .. }));
        let long_subject = Packet { subject: "x".repeat(200), ..packet() };
        let mut raw = by_hand(&long_subject);
        let at = 1 + 4 + 36;
        raw.splice(at..at + 4 + 6, [200i32.to_be_bytes().to_vec(), vec![b'x'; 200]].concat());
        assert!(matches!(Packet::decode(&raw).unwrap_err(), PacketError::NameLength { length: 200, .. }));
        // Our own encoder cuts such a name so that what it sends decodes.
        assert_eq!(Packet::decode(&long_subject.encode()).unwrap().subject.len(), MAX_NAME_BYTES);
        let mut count = good.clone();
        let count_at = good.len() - 4 * VALUE_COUNT - 1;
        count[count_at] = 255;
        assert_eq!(Packet::decode(&count).unwrap_err(), PacketError::ValueCount(255));
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut p = packet();
            p.values[17] = bad;
            let err = Packet::decode(&p.encode()).unwrap_err();
            assert!(matches!(err, PacketError::NotFinite { channel: "JawOpen", .. }), "{err}");
        }
        for (n, d) in [(0, 1), (60, 0), (-60, 1), (100_000, 1)] {
            let p = Packet {
                time: FrameTime { rate_numerator: n, rate_denominator: d, ..packet().time },
                ..packet()
            };
            assert!(matches!(Packet::decode(&p.encode()).unwrap_err(), PacketError::FrameRate { .. }));
        }
        let mut not_utf8 = good.clone();
        not_utf8[1 + 4 + 36 + 4] = 0xff;
        assert_eq!(Packet::decode(&not_utf8).unwrap_err(), PacketError::NotUtf8("subject name"));
    }

    #[test]
    fn the_shape_order_is_the_csv_recordings() {
        let csv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/livelink/dao.csv");
        let Ok(text) = std::fs::read_to_string(&csv) else {
            panic!("{} is needed (the shared data beside the repository)", csv.display())
        };
        let header: Vec<&str> = text.lines().next().unwrap().split(',').skip(2).collect();
        assert_eq!(header, channel_names().collect::<Vec<_>>());
    }

    proptest::proptest! {
        #[test]
        fn no_datagram_panics(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..400)) {
            let _ = Packet::decode(&bytes);
        }

        #[test]
        fn a_corrupted_packet_decodes_or_is_refused(at in 0usize..320, byte in proptest::num::u8::ANY) {
            let mut p = packet().encode();
            let at = at % p.len();
            p[at] = byte;
            if let Ok(decoded) = Packet::decode(&p) {
                proptest::prop_assert!(decoded.values.iter().all(|v| v.is_finite()));
            }
        }
    }
}
