//! Bounded input: every reader
//! reads at most [`MAX_INPUT_BYTES`] (decompressed: [`MAX_DECOMPRESSED_BYTES`]), so a huge file,
//! `/dev/zero` or a gzip bomb is an error, not an out-of-memory abort.

use std::io::Read;

/// The most bytes any input file (OBJ, `.target`, manifest, animation) is read to.
pub const MAX_INPUT_BYTES: u64 = 256 << 20;
/// The most bytes a compressed input (`.target.gz`) is inflated to.
pub const MAX_DECOMPRESSED_BYTES: u64 = 64 << 20;

/// Everything `reader` gives, up to `limit` bytes; more is an `InvalidData` error saying so.
pub fn read_limited(reader: impl Read, limit: u64) -> std::io::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    reader.take(limit + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("larger than the {limit}-byte limit for an input"),
        ));
    }
    Ok(bytes)
}

/// The file at `path`, up to [`MAX_INPUT_BYTES`].
pub fn read_file(path: &Path) -> std::io::Result<Vec<u8>> {
    read_limited(std::fs::File::open(path)?, MAX_INPUT_BYTES)
}

/// The file at `path` as UTF-8 text, up to [`MAX_INPUT_BYTES`].
pub fn read_text(path: &Path) -> std::io::Result<String> {
    String::from_utf8(read_file(path)?)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text"))
}
use std::path::Path;
