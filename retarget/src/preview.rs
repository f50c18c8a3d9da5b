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

/// One column of an animated preview: `rig` playing `animation`, under `label`.
#[derive(Clone, Copy)]
pub struct PreviewColumn<'a> {
    /// What the column shows (`source`, a method's short label, `ground truth`), drawn above it.
    pub label: &'a str,
    /// The rig rendered.
    pub rig: &'a Rig,
    /// Its weights, one frame per frame of the take.
    pub animation: &'a Animation,
}

/// Writes the whole take animated at `path` (`.gif`, or `.mp4` through `ffmpeg`); see
/// [`write_take_animations`]. Returns the frames written.
pub fn write_take_animation(columns: &[PreviewColumn], path: &std::path::Path) -> Result<u64> {
    Ok(write_take_animations(columns, &[path])?[0])
}

/// Writes the whole take animated at each of `paths` (`.gif`, or `.mp4` through `ffmpeg`),
/// rendering each frame once: one labelled column per [`PreviewColumn`] (same frame count and
/// rate), each face [`ANIMATED_PREVIEW_SIZE`]², the frame and time below; a GIF shows frames at up
/// to [`raster::MAX_GIF_FPS`], an MP4 every frame at the take's rate. Returns the frames each got.
pub fn write_take_animations(columns: &[PreviewColumn], paths: &[&std::path::Path]) -> Result<Vec<u64>> {
    use rayon::prelude::*;
    let Some(first) = columns.first().map(|c| c.animation) else {
        fail!("an animated preview needs an animation")
    };
    if columns.iter().any(|c| c.animation.frame_count() != first.frame_count()) {
        fail!("the columns of an animated preview differ in frame count");
    }
    let labels: Vec<&str> = columns.iter().map(|c| c.label).collect();
    let render = |f: usize| -> Result<raster::Frame> {
        let row: Vec<raster::Frame> = columns
            .iter()
            .map(|c| render_rig(c.rig, c.animation.frame(f), ANIMATED_PREVIEW_SIZE))
            .collect::<Result<_>>()?;
        let counter =
            format!("frame {} / {}   {:.2} s", f + 1, first.frame_count(), f as f32 / first.frame_rate());
        Ok(with_column_labels(&strip(&[row]), ANIMATED_PREVIEW_SIZE, &labels, Some(&counter)))
    };
    let samples: Vec<raster::Frame> =
        preview_frames(first, 4).into_par_iter().map(render).collect::<Result<_>>()?;
    enum Writer {
        Gif(Box<raster::GifWriter>, usize),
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
            Writer::Gif(Box::new(raster::GifWriter::create(path, &samples, rate)?), gif_stride)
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

/// Colour of preview labels (linear; light grey on the preview grey).
const LABEL_COLOUR: f32 = 0.75;
/// Margin around a line of label text, pixels.
const LABEL_MARGIN: usize = 4;

/// The largest scale of the 3×5 font (up to 2) at which every one of `labels` fits in `width`
/// pixels.
fn label_scale(labels: &[&str], width: usize) -> i64 {
    let widest = labels.iter().map(|l| trainkit::plot::text_width(l, 1)).max().unwrap_or(0);
    if 2 * widest + 2 * LABEL_MARGIN as i64 <= width as i64 {
        2
    } else {
        1
    }
}

/// Draws `text` into `frame` with its top-left at `(x, y)`, clipped to the frame.
fn draw_text(frame: &mut raster::Frame, x: usize, y: usize, text: &str, scale: i64) {
    let (w, h) = (frame.width as i64, frame.height as i64);
    trainkit::plot::text_pixels(text, scale, |px, py| {
        let (px, py) = (x as i64 + px, y as i64 + py);
        if (0..w).contains(&px) && (0..h).contains(&py) {
            let i = (py * w + px) as usize;
            frame.color[i] = glam::Vec3::splat(LABEL_COLOUR);
            frame.alpha[i] = 1.0;
        }
    });
}

/// An empty band of the preview grey, `width` × `height`.
fn band(width: usize, height: usize) -> raster::Frame {
    raster::Frame {
        width,
        height,
        color: vec![glam::Vec3::splat(0.15); width * height],
        alpha: vec![1.0; width * height],
    }
}

/// `frame` (one row of `column_width`-wide columns) under a band naming each column, and over a
/// band holding `footer` if given. Bands are an even number of pixels high, so a frame that
/// suits a video still does.
pub fn with_column_labels(
    frame: &raster::Frame,
    column_width: usize,
    labels: &[&str],
    footer: Option<&str>,
) -> raster::Frame {
    let scale = label_scale(labels, column_width);
    let line = (trainkit::plot::text_height(scale) as usize + 2 * LABEL_MARGIN).next_multiple_of(2);
    let footer_height = if footer.is_some() { line } else { 0 };
    let mut out = band(frame.width, line + frame.height + footer_height);
    out.color[line * frame.width..(line + frame.height) * frame.width].copy_from_slice(&frame.color);
    for (c, label) in labels.iter().enumerate() {
        draw_text(&mut out, c * column_width + LABEL_MARGIN, LABEL_MARGIN, label, scale);
    }
    if let Some(footer) = footer {
        draw_text(&mut out, LABEL_MARGIN, line + frame.height + LABEL_MARGIN, footer, scale);
    }
    out
}

/// Lays frames out in a grid as [`strip`] does, with each row's label in a band to its left.
pub fn strip_with_row_labels(rows: &[Vec<raster::Frame>], labels: &[&str]) -> raster::Frame {
    let grid = strip(rows);
    let row_height = rows.first().and_then(|r| r.first()).map_or(0, |f| f.height);
    let scale = if row_height >= 24 { 2 } else { 1 };
    let widest = labels.iter().map(|l| trainkit::plot::text_width(l, scale)).max().unwrap_or(0);
    let left = (widest as usize + 2 * LABEL_MARGIN).next_multiple_of(2);
    let mut out = band(left + grid.width, grid.height);
    for y in 0..grid.height {
        let (from, to) = (y * grid.width, y * out.width + left);
        out.color[to..to + grid.width].copy_from_slice(&grid.color[from..from + grid.width]);
    }
    let text_height = trainkit::plot::text_height(scale) as usize;
    for (r, label) in labels.iter().enumerate().take(rows.len()) {
        let y = r * row_height + row_height.saturating_sub(text_height) / 2;
        draw_text(&mut out, LABEL_MARGIN, y, label, scale);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn face(width: usize, height: usize, shade: f32) -> raster::Frame {
        raster::Frame {
            width,
            height,
            color: vec![glam::Vec3::splat(shade); width * height],
            alpha: vec![1.0; width * height],
        }
    }

    /// Pixels of `frame` in `[x0, x1) × [y0, y1)` drawn in the label colour.
    fn lit(frame: &raster::Frame, (x0, x1): (usize, usize), (y0, y1): (usize, usize)) -> usize {
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| frame.color[y * frame.width + x] == glam::Vec3::splat(LABEL_COLOUR))
            .count()
    }

    #[test]
    fn each_column_is_labelled_above_its_own_face_and_the_frames_are_kept() {
        let row = vec![face(64, 64, 0.5), face(64, 64, 0.3)];
        let grid = strip(&[row]);
        let out = with_column_labels(&grid, 64, &["source", ""], Some("frame 1 / 2"));
        let line = (out.height - 64) / 2;
        assert_eq!(out.height % 2, 0);
        // The first column's label is drawn, the empty second one is not.
        assert!(lit(&out, (0, 64), (0, line)) > 20);
        assert_eq!(lit(&out, (64, 128), (0, line)), 0);
        // The faces are where they were, untouched.
        assert_eq!(out.color[line * 128 + 10], glam::Vec3::splat(0.5));
        assert_eq!(out.color[(line + 63) * 128 + 100], glam::Vec3::splat(0.3));
        assert_eq!(lit(&out, (0, 128), (line, line + 64)), 0);
        // The counter sits below them.
        assert!(lit(&out, (0, 128), (line + 64, out.height)) > 20);
    }

    #[test]
    fn row_labels_sit_left_of_their_rows() {
        let rows = vec![vec![face(32, 32, 0.5); 3], vec![face(32, 32, 0.4); 3]];
        let out = strip_with_row_labels(&rows, &["ours", "ground truth"]);
        let left = out.width - 96;
        assert!(lit(&out, (0, left), (0, 32)) > 20);
        assert!(
            lit(&out, (0, left), (32, 64)) > lit(&out, (0, left), (0, 32)),
            "a longer label, more pixels"
        );
        assert_eq!(out.color[40 * out.width + left + 5], glam::Vec3::splat(0.4));
    }
}
