//! MakeHuman `.target` files: sparse `index dx dy dz` lines, plain or gzipped (`.target.gz`).

use crate::error::{LoadError, Location};
use std::path::Path;

/// Reads a target file into `(vertex index, offset)` pairs, checking every index against
/// `vertex_count` and rejecting repeated indices.
pub fn read_target(path: &Path, vertex_count: usize) -> Result<Vec<(u32, [f32; 3])>, LoadError> {
    let io = |source| LoadError::Io { at: Location::file(path), source };
    let raw = crate::fsutil::read_file(path).map_err(io)?;
    let text = if path.extension().is_some_and(|e| e == "gz") {
        let inflated = crate::fsutil::read_limited(
            flate2::read::GzDecoder::new(raw.as_slice()),
            crate::fsutil::MAX_DECOMPRESSED_BYTES,
        )
        .map_err(io)?;
        String::from_utf8(inflated).map_err(|_| LoadError::Parse {
            at: Location::file(path),
            message: "decompressed file is not UTF-8 text".into(),
        })?
    } else {
        String::from_utf8(raw).map_err(|_| LoadError::Parse {
            at: Location::file(path),
            message: "file is not UTF-8 text".into(),
        })?
    };
    let mut seen = vec![false; vertex_count];
    let mut pairs = Vec::new();
    for (line_index, line) in text.lines().enumerate() {
        let at = || Location::line(path, line_index + 1);
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split_ascii_whitespace().collect();
        if fields.len() != 4 {
            return Err(LoadError::Parse {
                at: at(),
                message: format!("expected `index dx dy dz`, found {} fields", fields.len()),
            });
        }
        let index: i64 = fields[0].parse().map_err(|_| LoadError::Parse {
            at: at(),
            message: format!("cannot parse vertex index `{}`", fields[0]),
        })?;
        if index < 0 || index as usize >= vertex_count {
            return Err(LoadError::IndexOutOfRange { at: at(), index, count: vertex_count });
        }
        if std::mem::replace(&mut seen[index as usize], true) {
            return Err(LoadError::Parse { at: at(), message: format!("vertex {index} listed twice") });
        }
        let mut d = [0.0f32; 3];
        for (c, text) in d.iter_mut().zip(&fields[1..]) {
            *c = text.parse().map_err(|_| LoadError::Parse {
                at: at(),
                message: format!("cannot parse offset `{text}`"),
            })?;
            if !c.is_finite() {
                return Err(LoadError::NonFinite { at: at(), what: "target offset", value: *c });
            }
        }
        pairs.push((index as u32, d));
    }
    Ok(pairs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn dir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("blendshape-target-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn reads_plain_and_gzipped() {
        let text = "# comment\n3 0 .001 0\n\n1 -1 2 3.5\n";
        let plain = dir().join("a.target");
        std::fs::write(&plain, text).unwrap();
        let gz = dir().join("a.target.gz");
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        enc.write_all(text.as_bytes()).unwrap();
        std::fs::write(&gz, enc.finish().unwrap()).unwrap();
        for path in [plain, gz] {
            let pairs = read_target(&path, 4).unwrap();
            assert_eq!(pairs, vec![(3, [0.0, 0.001, 0.0]), (1, [-1.0, 2.0, 3.5])]);
        }
    }

    #[test]
    fn a_gzip_bomb_is_an_error_not_an_allocation() {
        let path = dir().join("bomb.target.gz");
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        let zeros = vec![b'0'; 1 << 20];
        for _ in 0..(crate::fsutil::MAX_DECOMPRESSED_BYTES >> 20) + 1 {
            enc.write_all(&zeros).unwrap();
        }
        let bytes = enc.finish().unwrap();
        assert!(bytes.len() < 1 << 20, "{} compressed bytes", bytes.len());
        std::fs::write(&path, bytes).unwrap();
        let err = read_target(&path, 4).unwrap_err();
        let message = format!("{err} {:?}", std::error::Error::source(&err));
        assert!(message.contains("bomb.target.gz") && message.contains("limit"), "{message}");
    }

    #[test]
    fn bad_lines_name_the_line() {
        let cases = [
            ("5 0 0 0\n", "out of range"),
            ("1 0 0\n", "expected `index dx dy dz`"),
            ("1 0 x 0\n", "cannot parse offset"),
            ("1 0 inf 0\n", "non-finite"),
            ("1 0 0 0\n1 1 1 1\n", "listed twice"),
        ];
        for (i, (text, needle)) in cases.iter().enumerate() {
            let path = dir().join(format!("bad{i}.target"));
            std::fs::write(&path, format!("# header\n{text}")).unwrap();
            let err = read_target(&path, 4).unwrap_err().to_string();
            assert!(err.contains(needle) && err.contains(&format!("bad{i}.target:")), "{err}");
        }
    }
}
