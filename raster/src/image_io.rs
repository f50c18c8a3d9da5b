//! PNG and EXR output, written atomically (temp file + rename).

use crate::{Frame, RenderError};
use std::path::Path;

/// How float colour becomes 8-bit PNG values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ColorEncoding {
    /// The sRGB transfer curve (what image viewers expect from linear renders).
    #[default]
    Srgb,
    /// Linear values × 255 (for data, e.g. network inputs that were trained on linear images).
    Linear,
}

fn srgb(v: f32) -> f32 {
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

fn write_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<(), String>) -> Result<(), RenderError> {
    let err = |message: String| RenderError::Write { path: path.to_path_buf(), message };
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| err("no file name".into()))?.to_string_lossy();
    // Keep the extension last: the EXR writer picks its format from it.
    let tmp = dir.join(format!(
        ".{}.{}.tmp.{}",
        name,
        std::process::id(),
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    let result = write(&tmp).and_then(|_| std::fs::rename(&tmp, path).map_err(|e| e.to_string()));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(err)
}

/// Writes RGBA PNG (alpha from coverage), clamping to [0, 1] after `encoding`.
pub fn write_png(frame: &Frame, path: &Path, encoding: ColorEncoding) -> Result<(), RenderError> {
    let to8 = |v: f32| {
        let v = if encoding == ColorEncoding::Srgb { srgb(v.max(0.0)) } else { v };
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    };
    let mut bytes = Vec::with_capacity(frame.width * frame.height * 4);
    for (c, a) in frame.color.iter().zip(&frame.alpha) {
        bytes.extend_from_slice(&[to8(c.x), to8(c.y), to8(c.z), (a.clamp(0.0, 1.0) * 255.0).round() as u8]);
    }
    let image =
        image::RgbaImage::from_raw(frame.width as u32, frame.height as u32, bytes).ok_or_else(|| {
            RenderError::Write { path: path.to_path_buf(), message: "frame size mismatch".into() }
        })?;
    write_atomic(path, |tmp| image.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| e.to_string()))
}

/// Writes linear float RGBA EXR.
pub fn write_exr(frame: &Frame, path: &Path) -> Result<(), RenderError> {
    write_atomic(path, |tmp| {
        exr::prelude::write_rgba_file(tmp, frame.width, frame.height, |x, y| {
            let c = frame.color[y * frame.width + x];
            (c.x, c.y, c.z, frame.alpha[y * frame.width + x])
        })
        .map_err(|e| e.to_string())
    })
}
