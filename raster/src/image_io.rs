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

/// Runs `write` on a temporary path beside `path` and publishes the file only if it succeeded.
fn write_via_temporary(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), String>,
) -> Result<(), RenderError> {
    let err = |message: String| RenderError::Write { path: path.to_path_buf(), message };
    let file = atomicfile::AtomicFile::create(path).map_err(|e| err(e.to_string()))?;
    write(file.temporary()).map_err(err)?;
    file.commit().map_err(|e| err(e.to_string()))
}

/// Writes RGBA PNG (alpha from coverage), clamping to [0, 1] after `encoding`.
pub fn write_png(frame: &Frame, path: &Path, encoding: ColorEncoding) -> Result<(), RenderError> {
    let to8 = |v: f32| {
        let v = if encoding == ColorEncoding::Srgb { srgb(v.max(0.0)) } else { v };
        crate::render::unit_to_u8(v)
    };
    let mut bytes = Vec::with_capacity(frame.width * frame.height * 4);
    for (c, a) in frame.color.iter().zip(&frame.alpha) {
        bytes.extend_from_slice(&[to8(c.x), to8(c.y), to8(c.z), crate::render::unit_to_u8(*a)]);
    }
    let image =
        image::RgbaImage::from_raw(frame.width as u32, frame.height as u32, bytes).ok_or_else(|| {
            RenderError::Write { path: path.to_path_buf(), message: "frame size mismatch".into() }
        })?;
    write_via_temporary(path, |tmp| {
        image.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| e.to_string())
    })
}

/// Writes linear float RGBA EXR.
pub fn write_exr(frame: &Frame, path: &Path) -> Result<(), RenderError> {
    write_via_temporary(path, |tmp| {
        exr::prelude::write_rgba_file(tmp, frame.width, frame.height, |x, y| {
            let c = frame.color[y * frame.width + x];
            (c.x, c.y, c.z, frame.alpha[y * frame.width + x])
        })
        .map_err(|e| e.to_string())
    })
}

/// Writes `frame` as linear float EXR when `path` ends in `.exr` (any case), else as sRGB PNG.
pub fn write_image(frame: &Frame, path: &Path) -> Result<(), RenderError> {
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("exr")) {
        write_exr(frame, path)
    } else {
        write_png(frame, path, ColorEncoding::Srgb)
    }
}

/// The highest frame rate [`GifWriter`] writes: GIF delays are whole hundredths of a second and
/// viewers play delays under two of them slowly, so faster takes are shown every n-th frame
/// ([`gif_stride`]).
pub const MAX_GIF_FPS: f32 = 50.0;

/// Which frames of a take at `frame_rate` an animated GIF shows: every `gif_stride`-th, so it plays
/// at no more than [`MAX_GIF_FPS`].
pub fn gif_stride(frame_rate: f32) -> usize {
    if frame_rate.is_finite() && frame_rate > MAX_GIF_FPS {
        (frame_rate / MAX_GIF_FPS).ceil() as usize
    } else {
        1
    }
}

/// An animated GIF written frame by frame (a long take never sits in memory), looping, with one
/// palette for the whole animation (learned by NeuQuant from sample frames) so colours do not
/// flicker from frame to frame. Frames are composited over the preview grey and sRGB-encoded.
/// After the first, each frame stores only the rectangle of pixels whose colour changed, the
/// unchanged ones inside it transparent, over the frame before: a face that moves only its mouth
/// costs the mouth. The file appears at its path only when [`GifWriter::finish`] succeeds.
pub struct GifWriter {
    /// `None` once finished; a writer dropped unfinished removes its temporary file.
    encoder: Option<gif::Encoder<std::io::BufWriter<atomicfile::AtomicFile>>>,
    palette: color_quant::NeuQuant,
    /// Palette indices of the frame shown last (empty before the first).
    shown: Vec<u8>,
    path: std::path::PathBuf,
    width: usize,
    height: usize,
    frames_per_second: f32,
    written: u64,
    shown_centiseconds: u64,
}

/// Background the frames are composited over (the preview strips' grey, linear).
const GIF_BACKGROUND: f32 = 0.15;

/// The palette index kept transparent: pixels of a frame that did not change since the one before.
const GIF_UNCHANGED: u8 = 255;

fn gif_rgba(frame: &Frame) -> Vec<u8> {
    let to8 = |v: f32| crate::render::unit_to_u8(srgb(v.max(0.0)));
    let mut out = Vec::with_capacity(frame.color.len() * 4);
    for (c, &a) in frame.color.iter().zip(&frame.alpha) {
        let a = a.clamp(0.0, 1.0);
        let over = *c * a + glam::Vec3::splat(GIF_BACKGROUND) * (1.0 - a);
        out.extend_from_slice(&[to8(over.x), to8(over.y), to8(over.z), 255]);
    }
    out
}

impl GifWriter {
    /// Starts a GIF of `samples`' size at `frames_per_second` (at most [`MAX_GIF_FPS`]); its
    /// palette is learned from `samples` (a few frames spread over the take).
    pub fn create(path: &Path, samples: &[Frame], frames_per_second: f32) -> Result<Self, RenderError> {
        let err = |message: String| RenderError::Write { path: path.to_path_buf(), message };
        let Some(first) = samples.first() else {
            return Err(err("an animation needs a sample frame".into()));
        };
        let (width, height) = (first.width, first.height);
        if width == 0 || height == 0 || width > u16::MAX as usize || height > u16::MAX as usize {
            return Err(err(format!("a GIF frame is 1 to 65535 pixels a side, not {width}×{height}")));
        }
        if samples.iter().any(|s| (s.width, s.height) != (width, height)) {
            return Err(err("sample frames differ in size".into()));
        }
        if !(frames_per_second.is_finite() && frames_per_second > 0.0 && frames_per_second <= MAX_GIF_FPS) {
            return Err(err(format!("a GIF plays at up to {MAX_GIF_FPS} frames/s, not {frames_per_second}")));
        }
        let pixels: Vec<u8> = samples.iter().flat_map(gif_rgba).collect();
        let palette = color_quant::NeuQuant::new(10, GIF_UNCHANGED as usize, &pixels);
        let mut colours = palette.color_map_rgb();
        colours.extend_from_slice(&[0, 0, 0]);
        let file = atomicfile::AtomicFile::create(path).map_err(|e| err(e.to_string()))?;
        let mut encoder =
            gif::Encoder::new(std::io::BufWriter::new(file), width as u16, height as u16, &colours)
                .map_err(|e| err(e.to_string()))?;
        encoder.set_repeat(gif::Repeat::Infinite).map_err(|e| err(e.to_string()))?;
        Ok(Self {
            encoder: Some(encoder),
            palette,
            shown: Vec::new(),
            path: path.to_path_buf(),
            width,
            height,
            frames_per_second,
            written: 0,
            shown_centiseconds: 0,
        })
    }

    /// Appends one frame (the size of the samples).
    pub fn push(&mut self, frame: &Frame) -> Result<(), RenderError> {
        let err = |message: String| RenderError::Write { path: self.path.clone(), message };
        if (frame.width, frame.height) != (self.width, self.height) {
            return Err(err(format!(
                "frame {} is {}×{}, the animation {}×{}",
                self.written, frame.width, frame.height, self.width, self.height
            )));
        }
        let indices: Vec<u8> =
            gif_rgba(frame).chunks_exact(4).map(|p| self.palette.index_of(p) as u8).collect();
        // Whole hundredths, rounded on the running total so the take keeps its length.
        self.written += 1;
        let until = (self.written as f64 * 100.0 / self.frames_per_second as f64).round() as u64;
        let delay = (until - self.shown_centiseconds).max(1);
        self.shown_centiseconds += delay;
        let mut out = self.changes(indices);
        out.delay = delay.min(u16::MAX as u64) as u16;
        let encoder =
            self.encoder.as_mut().expect("only finish takes the encoder, and it consumes the writer");
        encoder
            .write_frame(&out)
            .map_err(|e| RenderError::Write { path: self.path.clone(), message: e.to_string() })
    }

    /// The frame that turns what is shown into `indices` (the whole frame, first), and
    /// remembers `indices` as shown.
    fn changes(&mut self, indices: Vec<u8>) -> gif::Frame<'static> {
        let w = self.width;
        if self.shown.is_empty() {
            let frame = gif::Frame::from_indexed_pixels(w as u16, self.height as u16, indices.clone(), None);
            self.shown = indices;
            return frame;
        }
        let (mut x0, mut y0, mut x1, mut y1) = (w, self.height, 0, 0);
        for (i, (a, b)) in indices.iter().zip(&self.shown).enumerate() {
            if a != b {
                let (x, y) = (i % w, i / w);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
            }
        }
        // Nothing changed: one transparent pixel keeps the frame's time.
        if x1 == 0 {
            (x0, y0, x1, y1) = (0, 0, 1, 1);
        }
        let mut buffer = Vec::with_capacity((x1 - x0) * (y1 - y0));
        for y in y0..y1 {
            for x in x0..x1 {
                let i = y * w + x;
                buffer.push(if indices[i] == self.shown[i] { GIF_UNCHANGED } else { indices[i] });
            }
        }
        self.shown = indices;
        gif::Frame {
            left: x0 as u16,
            top: y0 as u16,
            width: (x1 - x0) as u16,
            height: (y1 - y0) as u16,
            transparent: Some(GIF_UNCHANGED),
            dispose: gif::DisposalMethod::Keep,
            buffer: std::borrow::Cow::Owned(buffer),
            ..gif::Frame::default()
        }
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.written
    }

    /// Finishes the file and moves it to its path.
    pub fn finish(mut self) -> Result<(), RenderError> {
        let err = |message: String| RenderError::Write { path: self.path.clone(), message };
        let encoder = self.encoder.take().expect("only finish takes the encoder, and it consumes the writer");
        let file = encoder.into_inner().map_err(|e| err(e.to_string()))?;
        let file = file.into_inner().map_err(|e| err(e.to_string()))?;
        file.commit().map_err(|e| err(e.to_string()))
    }
}

/// An MP4 (H.264, yuv420p) written frame by frame through the `ffmpeg` program, for machines
/// that have it; the file appears at its path only when [`Mp4Writer::finish`] succeeds.
pub struct Mp4Writer {
    child: Option<std::process::Child>,
    path: std::path::PathBuf,
    /// ffmpeg writes it by path; `None` once finished (dropped unfinished, it is removed).
    file: Option<atomicfile::AtomicFile>,
    width: usize,
    height: usize,
    written: u64,
}

impl Mp4Writer {
    /// Starts `ffmpeg` for frames of `width × height` (even sides) at `frames_per_second`.
    pub fn create(
        path: &Path,
        width: usize,
        height: usize,
        frames_per_second: f32,
    ) -> Result<Self, RenderError> {
        let err = |message: String| RenderError::Write { path: path.to_path_buf(), message };
        if width == 0 || height == 0 || width % 2 != 0 || height % 2 != 0 || width > 16384 || height > 16384 {
            return Err(err(format!("an MP4 frame needs even sides up to 16384, not {width}×{height}")));
        }
        if !(frames_per_second.is_finite() && frames_per_second > 0.0 && frames_per_second <= 1000.0) {
            return Err(err(format!("frame rate {frames_per_second} is not one an MP4 plays")));
        }
        let file = atomicfile::AtomicFile::create(path).map_err(|e| err(e.to_string()))?;
        let child = std::process::Command::new("ffmpeg")
            .args(["-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s"])
            .arg(format!("{width}x{height}"))
            .args(["-r", &frames_per_second.to_string(), "-i", "-"])
            .args(["-c:v", "libx264", "-preset", "veryfast", "-crf", "18", "-pix_fmt", "yuv420p"])
            .args(["-movflags", "+faststart"])
            .arg(file.temporary())
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .map_err(|e| err(format!("cannot run ffmpeg ({e}): install it, or write the preview as .gif")))?;
        Ok(Self { child: Some(child), path: path.to_path_buf(), file: Some(file), width, height, written: 0 })
    }

    /// Appends one frame (composited over the preview grey, sRGB-encoded).
    pub fn push(&mut self, frame: &Frame) -> Result<(), RenderError> {
        let err = |message: String| RenderError::Write { path: self.path.clone(), message };
        if (frame.width, frame.height) != (self.width, self.height) {
            return Err(err(format!(
                "frame {} is {}×{}, the video {}×{}",
                self.written, frame.width, frame.height, self.width, self.height
            )));
        }
        let rgb: Vec<u8> = gif_rgba(frame).chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
        let child = self.child.as_mut().expect("only finish takes the child, and it consumes the writer");
        let stdin = child.stdin.as_mut().ok_or_else(|| err("ffmpeg's input is closed".into()))?;
        std::io::Write::write_all(stdin, &rgb)
            .map_err(|e| err(format!("ffmpeg stopped reading frames ({e})")))?;
        self.written += 1;
        Ok(())
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.written
    }

    /// Closes ffmpeg's input, waits for it and moves the file to its path.
    pub fn finish(mut self) -> Result<(), RenderError> {
        let err = |message: String| RenderError::Write { path: self.path.clone(), message };
        let mut child = self.child.take().expect("only finish takes the child, and it consumes the writer");
        drop(child.stdin.take());
        let output = child.wait_with_output().map_err(|e| err(e.to_string()))?;
        let file = self.file.take().expect("only finish takes the file, and it consumes the writer");
        if !output.status.success() {
            return Err(err(format!("ffmpeg failed: {}", String::from_utf8_lossy(&output.stderr).trim())));
        }
        file.commit().map_err(|e| err(e.to_string()))
    }
}

impl Drop for Mp4Writer {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
