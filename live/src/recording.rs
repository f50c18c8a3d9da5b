//! Recordings of Live Link Face packets as Live Link VCam-style tools keep them
//! (`*.gesichter`): gzip around one byte `6`, a big-endian `u32` frame count, then per frame a
//! big-endian `u32` byte length and one datagram exactly as it was sent. Used to replay real
//! packets ([`Recording::read`]).

use crate::packet::{Packet, PacketError};
use std::io::Read;
use std::path::{Path, PathBuf};

/// The largest recording file read, compressed or not.
pub const MAX_RECORDING_BYTES: u64 = 256 << 20;

/// The largest datagram a recording may hold (UDP's own limit).
pub const MAX_DATAGRAM_BYTES: usize = 65_507;

/// A recording's datagrams, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Each frame's datagram, as sent.
    pub datagrams: Vec<Vec<u8>>,
}

/// Why a recording cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// Reading or decompressing the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The file is not laid out as a recording.
    #[error("{path}: {what}")]
    Layout {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where.
        what: String,
    },
    /// A datagram is not a packet.
    #[error("{path}: frame {frame}: {source}")]
    Packet {
        /// The file.
        path: PathBuf,
        /// The frame (from 0).
        frame: usize,
        /// Why.
        source: PacketError,
    },
}

impl Recording {
    /// Reads a `.gesichter` file (gzip, as the tools write it, or already decompressed).
    pub fn read(path: &Path) -> Result<Recording, RecordingError> {
        let io = |source| RecordingError::Io { path: path.to_path_buf(), source };
        let mut raw = Vec::new();
        std::fs::File::open(path)
            .map_err(io)?
            .take(MAX_RECORDING_BYTES + 1)
            .read_to_end(&mut raw)
            .map_err(io)?;
        let bytes = if raw.starts_with(&[0x1f, 0x8b]) {
            let mut out = Vec::new();
            flate2::read::GzDecoder::new(&raw[..])
                .take(MAX_RECORDING_BYTES + 1)
                .read_to_end(&mut out)
                .map_err(io)?;
            out
        } else {
            raw
        };
        if bytes.len() as u64 > MAX_RECORDING_BYTES {
            return Err(RecordingError::Layout {
                path: path.to_path_buf(),
                what: format!("larger than {} MiB", MAX_RECORDING_BYTES >> 20),
            });
        }
        Self::parse(&bytes).map_err(|what| RecordingError::Layout { path: path.to_path_buf(), what })
    }

    /// The datagrams of a decompressed recording.
    pub fn parse(bytes: &[u8]) -> Result<Recording, String> {
        let u32_at = |at: usize, what: &str| -> Result<usize, String> {
            bytes
                .get(at..at + 4)
                .map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]) as usize)
                .ok_or_else(|| format!("ends at byte {} inside {what}", bytes.len()))
        };
        match bytes.first() {
            Some(6) => {}
            Some(v) => return Err(format!("starts with byte {v}, not 6 (not a Live Link Face recording)")),
            None => return Err("is empty".into()),
        }
        let count = u32_at(1, "the frame count")?;
        // Each frame takes at least its 4-byte length: a count the file cannot hold is refused
        // before anything is allocated for it.
        if count > (bytes.len() - 5) / 4 {
            return Err(format!("declares {count} frames, its {} bytes cannot hold them", bytes.len()));
        }
        let mut datagrams = Vec::with_capacity(count);
        let mut at = 5;
        for frame in 0..count {
            let length = u32_at(at, &format!("frame {frame}'s length"))?;
            if length > MAX_DATAGRAM_BYTES {
                return Err(format!("frame {frame} is {length} bytes, more than a UDP datagram"));
            }
            let datagram = bytes.get(at + 4..at + 4 + length).ok_or_else(|| {
                format!("frame {frame} ({length} bytes) runs past the end at byte {}", bytes.len())
            })?;
            datagrams.push(datagram.to_vec());
            at += 4 + length;
        }
        if at != bytes.len() {
            return Err(format!("{} bytes after the last of {count} frames", bytes.len() - at));
        }
        Ok(Recording { datagrams })
    }

    /// Every datagram decoded; the first that is not a packet is an error naming its frame.
    pub fn packets(&self, path: &Path) -> Result<Vec<Packet>, RecordingError> {
        self.datagrams
            .iter()
            .enumerate()
            .map(|(frame, d)| {
                Packet::decode(d).map_err(|source| RecordingError::Packet {
                    path: path.to_path_buf(),
                    frame,
                    source,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dao() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/livelink/dao.gesichter")
    }

    #[test]
    fn the_shared_recording_is_the_csv_take() {
        let path = dao();
        let recording = Recording::read(&path).unwrap();
        let packets = recording.packets(&path).unwrap();
        assert_eq!(packets.len(), 180);
        let csv = std::fs::read_to_string(path.with_extension("csv")).unwrap();
        let mut compared = 0;
        for (row, packet) in csv.lines().skip(1).zip(&packets) {
            let values: Vec<f32> = row.split(',').skip(2).map(|v| v.parse().unwrap()).collect();
            assert_eq!(values.len(), packet.values.len());
            for (a, b) in values.iter().zip(&packet.values) {
                assert!((a - b).abs() <= 1e-6 * a.abs().max(1.0), "{a} vs {b}");
                compared += 1;
            }
        }
        assert_eq!(compared, 180 * 61);
        assert!(packets.iter().all(|p| p.time.rate() == 60.0 && p.device_id.len() == 32));
    }

    #[test]
    fn a_recording_that_lies_about_its_size_is_refused() {
        let packet =
            crate::packet::Packet::decode(&Recording::read(&dao()).unwrap().datagrams[0]).unwrap().encode();
        let mut good = vec![6u8];
        good.extend(2u32.to_be_bytes());
        for _ in 0..2 {
            good.extend((packet.len() as u32).to_be_bytes());
            good.extend(&packet);
        }
        assert_eq!(Recording::parse(&good).unwrap().datagrams.len(), 2);
        let mut many = good.clone();
        many[1..5].copy_from_slice(&u32::MAX.to_be_bytes());
        assert!(Recording::parse(&many).unwrap_err().contains("cannot hold"));
        let mut long = good.clone();
        long[5..9].copy_from_slice(&1_000_000u32.to_be_bytes());
        assert!(Recording::parse(&long).unwrap_err().contains("more than a UDP datagram"));
        assert!(Recording::parse(&good[..good.len() - 1]).unwrap_err().contains("runs past the end"));
        assert!(Recording::parse(&[7]).unwrap_err().contains("not 6"));
        assert!(Recording::parse(&[]).unwrap_err().contains("empty"));
        assert!(Recording::parse(&[6, 0]).unwrap_err().contains("frame count"));
    }
}
