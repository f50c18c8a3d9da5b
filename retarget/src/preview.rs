//! Previews: still strips of the most active frames and whole takes animated (GIF, MP4).

use crate::error::fail;
use crate::Result;
use blendshape::{Animation, Rig};

/// The frames of `animation` to show in a preview: the most active frame of each of `count`
/// equal windows.
pub fn preview_frames(animation: &Animation, count: usize) -> Vec<usize> {
    let activity = |f: usize| animation.frame(f).iter().map(|v| v.abs()).sum::<f32>();
    let (n, windows) = (animation.frame_count(), count.min(animation.frame_count()));
    (0..windows)
        .map(|i| {
            let (start, end) = (i * n / windows, ((i + 1) * n / windows).max(i * n / windows + 1));
            (start..end).max_by(|&a, &b| activity(a).total_cmp(&activity(b))).unwrap_or(start)
        })
        .collect()
}

/// Side of each face in an animated preview, pixels.
pub const ANIMATED_PREVIEW_SIZE: usize = 256;

/// Whether a preview path asks for the whole take animated (`.gif`, or `.mp4` where `ffmpeg` is
/// installed) rather than a strip of still frames (`.png`); any other extension is an error
/// naming the path.
pub fn preview_is_animated(path: &std::path::Path) -> Result<bool> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("gif" | "mp4") => Ok(true),
        Some("png") => Ok(false),
        _ => fail!(
            Settings,
            "{}: a preview is a .png strip of still frames, or the whole take as .gif or .mp4",
            path.display()
        ),
    }
}

/// Whether the `ffmpeg` program runs on this machine (MP4 previews need it).
pub fn ffmpeg_available() -> bool {
    std::process::Command::new("ffmpeg")
        .arg("-version")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Writes the whole take animated at `path` (`.gif`, or `.mp4` through `ffmpeg`); see
/// [`write_take_animations`]. Returns the frames written.
pub fn write_take_animation(columns: &[(&Rig, &Animation)], path: &std::path::Path) -> Result<u64> {
    Ok(write_take_animations(columns, &[path])?[0])
}

/// Writes the whole take animated at each of `paths` (`.gif`, or `.mp4` through `ffmpeg`),
/// rendering each frame once: one column per `(rig, animation)` pair (same frame count and
/// rate), each face [`ANIMATED_PREVIEW_SIZE`]²; a GIF shows frames at up to
/// [`raster::MAX_GIF_FPS`], an MP4 every frame at the take's rate. Returns the frames each got.
pub fn write_take_animations(columns: &[(&Rig, &Animation)], paths: &[&std::path::Path]) -> Result<Vec<u64>> {
    use rayon::prelude::*;
    let Some((_, first)) = columns.first() else { fail!("an animated preview needs an animation") };
    if columns.iter().any(|(_, a)| a.frame_count() != first.frame_count()) {
        fail!("the columns of an animated preview differ in frame count");
    }
    let render = |f: usize| -> Result<raster::Frame> {
        let row: Vec<raster::Frame> = columns
            .iter()
            .map(|(rig, a)| render_rig(rig, a.frame(f), ANIMATED_PREVIEW_SIZE))
            .collect::<Result<_>>()?;
        Ok(strip(&[row]))
    };
    let samples: Vec<raster::Frame> =
        preview_frames(first, 4).into_par_iter().map(render).collect::<Result<_>>()?;
    enum Writer {
        Gif(raster::GifWriter, usize),
        Mp4(raster::Mp4Writer),
    }
    let gif_stride = raster::gif_stride(first.frame_rate());
    let mut writers = Vec::new();
    for path in paths {
        writers.push(if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mp4")) {
            let (w, h) = (samples[0].width, samples[0].height);
            Writer::Mp4(raster::Mp4Writer::create(path, w, h, first.frame_rate())?)
        } else {
            let rate = first.frame_rate() / gif_stride as f32;
            Writer::Gif(raster::GifWriter::create(path, &samples, rate)?, gif_stride)
        });
    }
    let every_frame = writers.iter().any(|w| matches!(w, Writer::Mp4(_)));
    let step = if every_frame { 1 } else { gif_stride };
    let shown: Vec<usize> = (0..first.frame_count()).step_by(step).collect();
    for chunk in shown.chunks(32) {
        let frames: Vec<raster::Frame> = chunk.par_iter().map(|&f| render(f)).collect::<Result<_>>()?;
        for (&f, frame) in chunk.iter().zip(&frames) {
            for writer in &mut writers {
                match writer {
                    Writer::Gif(w, stride) if f % *stride == 0 => w.push(frame)?,
                    Writer::Gif(..) => {}
                    Writer::Mp4(w) => w.push(frame)?,
                }
            }
        }
    }
    let mut written = Vec::new();
    for writer in writers {
        written.push(match writer {
            Writer::Gif(w, _) => {
                let n = w.frames();
                w.finish()?;
                n
            }
            Writer::Mp4(w) => {
                let n = w.frames();
                w.finish()?;
                n
            }
        });
    }
    Ok(written)
}

/// Frames shown in a `retarget` preview strip.
pub(crate) const PREVIEW_FRAMES: usize = 6;
/// Side of each preview render, pixels.
pub(crate) const PREVIEW_SIZE: usize = 96;

/// Renders `rig` at `weights`, framed from the front by its neutral bounds.
pub fn render_rig(rig: &Rig, weights: &[f32], size: usize) -> Result<raster::Frame> {
    render_rig_with(
        rig,
        weights,
        &raster::RenderSettings { supersample: 2, ..raster::RenderSettings::new(size, size) },
    )
}

/// `rig` at `weights`, the whole mesh framed, rendered with `settings` (`faceretarget render`).
pub fn render_rig_with(
    rig: &Rig,
    weights: &[f32],
    settings: &raster::RenderSettings,
) -> Result<raster::Frame> {
    let positions = rig.evaluate(weights)?;
    let (lo, hi) = rig.bounds();
    let scene = raster::Scene::framing(lo.into(), hi.into(), 0.5);
    Ok(raster::Renderer::new().render(&raster::Mesh::new(&positions, rig.triangles()), &scene, settings)?)
}

/// Lays equally sized frames out in a grid, one `rows` entry per row.
pub fn strip(rows: &[Vec<raster::Frame>]) -> raster::Frame {
    let (w, h) = rows.first().and_then(|r| r.first()).map(|f| (f.width, f.height)).unwrap_or((0, 0));
    let columns = rows.iter().map(Vec::len).max().unwrap_or(0);
    let (width, height) = (w * columns, h * rows.len());
    let mut out = raster::Frame {
        width,
        height,
        color: vec![glam::Vec3::splat(0.15); width * height],
        alpha: vec![1.0; width * height],
    };
    for (r, row) in rows.iter().enumerate() {
        for (c, frame) in row.iter().enumerate() {
            for y in 0..h {
                for x in 0..w {
                    let a = frame.alpha[y * w + x];
                    let dst = &mut out.color[(r * h + y) * width + c * w + x];
                    *dst = frame.color[y * w + x] * a + *dst * (1.0 - a);
                }
            }
        }
    }
    out
}
