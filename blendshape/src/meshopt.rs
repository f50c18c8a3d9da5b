//! `EXT_meshopt_compression` (what gltfpack writes): buffer views stored compressed in one
//! buffer and decoded into another (often a `fallback` buffer with no data of its own), through
//! meshoptimizer's own decoders (the `meshopt` crate).
//!
//! Every parameter is checked before the decoder sees it — meshoptimizer asserts on a bad
//! stride or count — and what is decoded is bounded by [`MAX_DECODED_BYTES`], so a small file
//! cannot claim gigabytes.

use serde_json::Value;

/// The extension's name.
pub const EXTENSION: &str = "EXT_meshopt_compression";

/// The most bytes one file's compressed views may decode to.
pub const MAX_DECODED_BYTES: usize = 1 << 30;

/// Whether buffer `index` of `json` is a fallback: it has no data, its views are decoded.
pub fn is_fallback(json: &Value, index: usize) -> bool {
    json["buffers"][index]["extensions"][EXTENSION]["fallback"] == Value::Bool(true)
}

/// How a view was compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Attributes,
    Triangles,
    Indices,
}

/// The filter applied after decoding attributes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Filter {
    None,
    Octahedral,
    Quaternion,
    Exponential,
}

/// Decodes every compressed buffer view of `json` into `buffers` (the view's own buffer, at
/// its offset; a fallback buffer grows to hold what its views decode to). Errors say which
/// buffer view and why.
pub fn decode_views(json: &Value, buffers: &mut [Vec<u8>]) -> Result<(), String> {
    let Some(views) = json["bufferViews"].as_array() else { return Ok(()) };
    let mut decoded_total = 0usize;
    for (index, view) in views.iter().enumerate() {
        let ext = &view["extensions"][EXTENSION];
        if ext.is_null() {
            continue;
        }
        let bad = |message: String| format!("buffer view {index} ({EXTENSION}): {message}");
        let field = |name: &str| -> Result<usize, String> {
            ext[name]
                .as_u64()
                .map(|v| v as usize)
                .ok_or_else(|| bad(format!("`{name}` is missing or not a count")))
        };
        let source_buffer = field("buffer")?;
        let source_offset = ext["byteOffset"].as_u64().unwrap_or(0) as usize;
        let source_length = field("byteLength")?;
        let stride = field("byteStride")?;
        let count = field("count")?;
        let mode = match ext["mode"].as_str() {
            Some("ATTRIBUTES") => Mode::Attributes,
            Some("TRIANGLES") => Mode::Triangles,
            Some("INDICES") => Mode::Indices,
            other => return Err(bad(format!("mode {other:?} is not ATTRIBUTES, TRIANGLES or INDICES"))),
        };
        let filter = match ext["filter"].as_str() {
            None | Some("NONE") => Filter::None,
            Some("OCTAHEDRAL") => Filter::Octahedral,
            Some("QUATERNION") => Filter::Quaternion,
            Some("EXPONENTIAL") => Filter::Exponential,
            Some(other) => return Err(bad(format!("filter {other:?} is not one meshoptimizer defines"))),
        };
        let stride_ok = match mode {
            Mode::Attributes => stride > 0 && stride <= 256 && stride % 4 == 0,
            Mode::Triangles | Mode::Indices => stride == 2 || stride == 4,
        };
        if !stride_ok {
            return Err(bad(format!("byte stride {stride} is not one the {mode:?} mode allows")));
        }
        let filter_ok = match (mode, filter) {
            (_, Filter::None) => true,
            (Mode::Attributes, Filter::Octahedral) => stride == 4 || stride == 8,
            (Mode::Attributes, Filter::Quaternion) => stride == 8,
            (Mode::Attributes, Filter::Exponential) => true,
            _ => false,
        };
        if !filter_ok {
            return Err(bad(format!("filter {filter:?} does not apply to {mode:?} with stride {stride}")));
        }
        if count == 0 || (mode == Mode::Triangles && count % 3 != 0) {
            return Err(bad(format!("count {count} is not a whole number of elements for {mode:?}")));
        }
        let size = count.checked_mul(stride).filter(|&s| s <= MAX_DECODED_BYTES).ok_or_else(|| {
            bad(format!(
                "{count} elements of {stride} bytes: more than {MAX_DECODED_BYTES} bytes are decoded"
            ))
        })?;
        decoded_total += size;
        if decoded_total > MAX_DECODED_BYTES {
            return Err(bad(format!(
                "the file's compressed views decode to more than {MAX_DECODED_BYTES} bytes"
            )));
        }
        let view_length = view["byteLength"].as_u64().unwrap_or(0) as usize;
        if view_length != size {
            return Err(bad(format!("decodes to {size} bytes, the view says {view_length}")));
        }
        let source = buffers
            .get(source_buffer)
            .and_then(|b| b.get(source_offset..source_offset.checked_add(source_length)?))
            .ok_or_else(|| bad(format!("its compressed bytes run past buffer {source_buffer}")))?;
        let mut out = vec![0u8; size];
        let status = match mode {
            // SAFETY: `out` holds `count * stride` bytes, the decoders' whole output; `source` is
            // a live slice of `source_length` bytes; the parameters meshoptimizer asserts on
            // (stride, count) were checked above. The decoders are documented safe on
            // untrusted input.
            Mode::Attributes => unsafe {
                meshopt::ffi::meshopt_decodeVertexBuffer(
                    out.as_mut_ptr().cast(),
                    count,
                    stride,
                    source.as_ptr(),
                    source.len(),
                )
            },
            Mode::Triangles => unsafe {
                meshopt::ffi::meshopt_decodeIndexBuffer(
                    out.as_mut_ptr().cast(),
                    count,
                    stride,
                    source.as_ptr(),
                    source.len(),
                )
            },
            Mode::Indices => unsafe {
                meshopt::ffi::meshopt_decodeIndexSequence(
                    out.as_mut_ptr().cast(),
                    count,
                    stride,
                    source.as_ptr(),
                    source.len(),
                )
            },
        };
        if status != 0 {
            return Err(bad(format!("meshoptimizer could not decode it (error {status}): corrupt data")));
        }
        // SAFETY: in place over `out`'s `count * stride` bytes, strides checked above for each
        // filter.
        unsafe {
            match filter {
                Filter::None => {}
                Filter::Octahedral => {
                    meshopt::ffi::meshopt_decodeFilterOct(out.as_mut_ptr().cast(), count, stride)
                }
                Filter::Quaternion => {
                    meshopt::ffi::meshopt_decodeFilterQuat(out.as_mut_ptr().cast(), count, stride)
                }
                Filter::Exponential => {
                    meshopt::ffi::meshopt_decodeFilterExp(out.as_mut_ptr().cast(), count, stride)
                }
            }
        }
        let target = view["buffer"].as_u64().map(|b| b as usize).ok_or_else(|| bad("no `buffer`".into()))?;
        let offset = view["byteOffset"].as_u64().unwrap_or(0) as usize;
        let end = offset
            .checked_add(size)
            .filter(|&e| e <= MAX_DECODED_BYTES)
            .ok_or_else(|| bad(format!("ends past {MAX_DECODED_BYTES} bytes into buffer {target}")))?;
        let declared = json["buffers"][target]["byteLength"].as_u64().unwrap_or(0) as usize;
        if end > declared {
            return Err(bad(format!("runs past buffer {target} ({declared} bytes)")));
        }
        let buffer = buffers.get_mut(target).ok_or_else(|| bad(format!("buffer {target} does not exist")))?;
        if buffer.len() < end {
            buffer.resize(end, 0);
        }
        buffer[offset..end].copy_from_slice(&out);
    }
    Ok(())
}
