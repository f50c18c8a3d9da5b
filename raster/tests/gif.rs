//! The animated preview writers: GIF frames, timing and colours read back by a GIF decoder; MP4
//! frames, size and rate read back by ffprobe.

use glam::Vec3;
use raster::{gif_stride, Frame, GifWriter};

/// A dark frame with a bright square whose left edge is at `x`.
fn frame(x: usize) -> Frame {
    let (w, h) = (40, 24);
    let mut color = vec![Vec3::new(0.02, 0.05, 0.3); w * h];
    for y in 6..18 {
        for c in x..(x + 8).min(w) {
            color[y * w + c] = Vec3::new(0.9, 0.6, 0.1);
        }
    }
    Frame { width: w, height: h, color, alpha: vec![1.0; w * h] }
}

#[test]
fn a_gif_reads_back_with_its_frames_timing_and_colours() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.gif");
    let (rate, frames) = (60.0, 20);
    let stride = gif_stride(rate);
    assert_eq!(stride, 2, "60 frames/s plays as 30");
    let shown: Vec<usize> = (0..frames).step_by(stride).collect();
    let samples: Vec<Frame> = [0, 10, 19].map(frame).to_vec();
    let mut writer = GifWriter::create(&path, &samples, rate / stride as f32).unwrap();
    for &f in &shown {
        writer.push(&frame(f)).unwrap();
    }
    assert!(!path.exists(), "nothing at the path before finish");
    writer.finish().unwrap();

    let shown_frames = played(&path);
    assert_eq!(shown_frames.len(), shown.len(), "every pushed frame is in the file");
    for (index, (canvas, _, _)) in shown_frames.iter().enumerate() {
        let expected = frame(shown[index]);
        // The square's pixels and the background's, within the palette's error.
        let srgb = |v: f32| {
            let e = if v <= 0.003_130_8 { 12.92 * v } else { 1.055 * v.powf(1.0 / 2.4) - 0.055 };
            (e * 255.0).round()
        };
        for (p, want) in canvas.chunks_exact(4).zip(&expected.color) {
            for (got, want) in p[..3].iter().zip([want.x, want.y, want.z]) {
                assert!((*got as f32 - srgb(want)).abs() <= 6.0, "frame {index}: {got} vs {}", srgb(want));
            }
        }
    }
    // 10 frames at 30 frames/s: 3 or 4 hundredths each, 33 in all (one third of a second).
    let delays: Vec<u16> = shown_frames.iter().map(|(_, delay, _)| *delay).collect();
    assert!(delays.iter().all(|&d| d == 3 || d == 4), "{delays:?}");
    assert_eq!(delays.iter().map(|&d| d as u32).sum::<u32>(), 33);
    // After the first, a frame stores what moved: the square's old and new columns, not the
    // whole 40 × 24.
    let stored: Vec<usize> = shown_frames.iter().map(|(_, _, area)| *area).collect();
    assert_eq!(stored[0], 40 * 24);
    assert!(stored[1..].iter().all(|&a| a <= 10 * 12), "{stored:?}");
}

/// Each frame of the GIF at `path` as a viewer shows it — RGBA composited over the frames before
/// (every frame keeps what it does not cover; transparent pixels show what was there) — with its
/// delay and the pixels it stores.
fn played(path: &std::path::Path) -> Vec<(Vec<u8>, u16, usize)> {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(std::fs::File::open(path).unwrap()).unwrap();
    let (w, h) = (decoder.width() as usize, decoder.height() as usize);
    let mut canvas = vec![0u8; w * h * 4];
    let mut out = Vec::new();
    while let Some(read) = decoder.read_next_frame().unwrap() {
        assert_eq!(read.dispose, gif::DisposalMethod::Keep);
        let (left, top, fw, fh) =
            (read.left as usize, read.top as usize, read.width as usize, read.height as usize);
        assert!(left + fw <= w && top + fh <= h, "a frame inside the canvas");
        for y in 0..fh {
            for x in 0..fw {
                let p = &read.buffer[4 * (y * fw + x)..4 * (y * fw + x) + 4];
                if p[3] != 0 {
                    let at = 4 * ((top + y) * w + left + x);
                    canvas[at..at + 4].copy_from_slice(p);
                }
            }
        }
        out.push((canvas.clone(), read.delay, fw * fh));
    }
    out
}

#[test]
fn a_frame_that_changes_nothing_or_goes_back_shows_exactly_what_it_should() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("back.gif");
    let mut writer = GifWriter::create(&path, &[frame(0), frame(20)], 25.0).unwrap();
    for x in [0, 0, 20, 0] {
        writer.push(&frame(x)).unwrap();
    }
    writer.finish().unwrap();
    let shown = played(&path);
    assert_eq!(shown.len(), 4);
    assert_eq!(shown[1].0, shown[0].0, "a repeated frame is the same picture");
    assert_eq!(shown[1].2, 1, "and stores one transparent pixel");
    assert_ne!(shown[2].0, shown[0].0);
    assert_eq!(shown[3].0, shown[0].0, "back where it was, to the byte");
    assert!(shown.iter().all(|(canvas, _, _)| canvas.chunks_exact(4).all(|p| p[3] == 255)), "no hole");
}

#[test]
fn bad_gifs_are_errors_and_an_unfinished_one_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.gif");
    assert!(GifWriter::create(&path, &[], 30.0).is_err(), "no sample");
    assert!(GifWriter::create(&path, &[frame(0)], 60.0).is_err(), "past 50 frames/s");
    assert!(GifWriter::create(&path, &[frame(0)], f32::NAN).is_err());
    let mut writer = GifWriter::create(&path, &[frame(0)], 30.0).unwrap();
    writer.push(&frame(3)).unwrap();
    let small = Frame { width: 2, height: 2, color: vec![Vec3::ZERO; 4], alpha: vec![1.0; 4] };
    assert!(writer.push(&small).is_err(), "a frame of another size");
    drop(writer);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "no file and no temporary left");
    assert_eq!(gif_stride(30.0), 1);
    assert_eq!(gif_stride(120.0), 3);
}

/// Whether `ffmpeg` runs here. CI installs it (`.ci/run`), so there the MP4 test must run.
fn ffmpeg_available() -> bool {
    let found =
        std::process::Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success());
    assert!(found || std::env::var("CI").is_err(), "CI must have ffmpeg for the MP4 test");
    found
}

#[test]
fn an_mp4_has_every_frame_at_the_take_rate() {
    if !ffmpeg_available() {
        eprintln!("ffmpeg not found: the MP4 writer is not exercised on this machine");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.mp4");
    let mut writer = raster::Mp4Writer::create(&path, 40, 24, 60.0).unwrap();
    for f in 0..30 {
        writer.push(&frame(f)).unwrap();
    }
    assert!(!path.exists(), "nothing at the path before finish");
    writer.finish().unwrap();
    let probe = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=nb_read_frames,width,height,r_frame_rate,codec_name", "-of", "json"])
        .arg(&path)
        .output()
        .unwrap();
    let info: serde_json::Value = serde_json::from_slice(&probe.stdout).unwrap();
    let stream = &info["streams"][0];
    assert_eq!(stream["codec_name"], "h264", "{info}");
    assert_eq!((stream["width"].as_u64(), stream["height"].as_u64()), (Some(40), Some(24)));
    assert_eq!(stream["nb_read_frames"], "30", "{info}");
    assert_eq!(stream["r_frame_rate"], "60/1", "{info}");
    assert!(raster::Mp4Writer::create(&path, 41, 24, 60.0).is_err(), "odd sides");
    let mut unfinished = raster::Mp4Writer::create(&dir.path().join("gone.mp4"), 40, 24, 30.0).unwrap();
    unfinished.push(&frame(0)).unwrap();
    drop(unfinished);
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["take.mp4"], "an unfinished video leaves nothing");
}
