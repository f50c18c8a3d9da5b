//! Small raster plots written as PNG: loss curves (log-scale lines), bar charts and channels
//! over time, with a 3×5 pixel font for tick labels and legends so the figures read without any
//! font files.

use crate::TrainError;
use std::path::Path;

/// Series colours (Tableau 10).
pub const PALETTE: [[u8; 3]; 6] =
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75]];

/// An RGB canvas.
#[derive(Debug, Clone)]
pub struct Canvas {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Interleaved RGB, row 0 at the top.
    pub pixels: Vec<u8>,
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, pixels: vec![255; width * height * 3] }
    }

    /// Sets one pixel (ignored outside the canvas).
    pub fn put(&mut self, x: i64, y: i64, rgb: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&rgb);
        }
    }

    /// A filled rectangle `[x0, x1) × [y0, y1)`.
    pub fn fill(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, rgb: [u8; 3]) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.put(x, y, rgb);
            }
        }
    }

    /// A line, two pixels wide.
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), rgb: [u8; 3]) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            self.put(x.round() as i64, y.round() as i64, rgb);
            self.put(x.round() as i64, y.round() as i64 + 1, rgb);
        }
    }

    /// Text in the 3×5 font scaled by `scale`, top-left at `(x, y)`; returns the end x.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, rgb: [u8; 3]) -> i64 {
        text_pixels(text, scale, |px, py| self.put(x + px, y + py, rgb));
        x + text_width(text, scale)
    }

    /// Pastes an RGB image with its top-left at `(x, y)`.
    pub fn paste(&mut self, x: usize, y: usize, width: usize, height: usize, rgb: &[u8]) {
        for row in 0..height {
            for col in 0..width {
                let i = (row * width + col) * 3;
                self.put((x + col) as i64, (y + row) as i64, [rgb[i], rgb[i + 1], rgb[i + 2]]);
            }
        }
    }

    /// Writes the canvas as PNG, atomically.
    pub fn write_png(&self, path: &Path) -> Result<(), TrainError> {
        use image::ImageEncoder;
        let mut bytes = Vec::new();
        image::codecs::png::PngEncoder::new(&mut bytes)
            .write_image(&self.pixels, self.width as u32, self.height as u32, image::ExtendedColorType::Rgb8)
            .map_err(|e| TrainError::Io { path: path.to_path_buf(), source: std::io::Error::other(e) })?;
        crate::checkpoint::write_output(path, &bytes)
    }
}

/// Height of a line of text in the 3×5 font at `scale`, pixels.
pub fn text_height(scale: i64) -> i64 {
    5 * scale
}

/// Width `text` takes in the 3×5 font at `scale` (each character 3 pixels and a 1-pixel gap,
/// scaled), pixels.
pub fn text_width(text: &str, scale: i64) -> i64 {
    4 * scale * text.chars().count() as i64
}

/// Calls `put(x, y)` for each lit pixel of `text` in the 3×5 font at `scale`, relative to the
/// text's top-left: the one font every figure and preview is labelled in, whatever its pixels are.
pub fn text_pixels(text: &str, scale: i64, mut put: impl FnMut(i64, i64)) {
    for (i, ch) in text.chars().enumerate() {
        let bits = glyph(ch);
        let left = 4 * scale * i as i64;
        for row in 0..5 {
            for col in 0..3 {
                if bits >> (14 - (row * 3 + col)) & 1 == 1 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            put(left + col * scale + dx, row * scale + dy);
                        }
                    }
                }
            }
        }
    }
}

/// 3×5 glyphs, 15 bits row-major from the top-left; lower case is drawn as upper case.
fn glyph(c: char) -> u16 {
    match c.to_ascii_uppercase() {
        '0' => 0b111_101_101_101_111,
        '1' => 0b010_110_010_010_111,
        '2' => 0b111_001_111_100_111,
        '3' => 0b111_001_111_001_111,
        '4' => 0b101_101_111_001_001,
        '5' => 0b111_100_111_001_111,
        '6' => 0b111_100_111_101_111,
        '7' => 0b111_001_010_010_010,
        '8' => 0b111_101_111_101_111,
        '9' => 0b111_101_111_001_111,
        'A' => 0b010_101_111_101_101,
        'B' => 0b110_101_110_101_110,
        'C' => 0b011_100_100_100_011,
        'D' => 0b110_101_101_101_110,
        'E' => 0b111_100_110_100_111,
        'F' => 0b111_100_110_100_100,
        'G' => 0b011_100_101_101_011,
        'H' => 0b101_101_111_101_101,
        'I' => 0b111_010_010_010_111,
        'J' => 0b001_001_001_101_010,
        'K' => 0b101_101_110_101_101,
        'L' => 0b100_100_100_100_111,
        'M' => 0b101_111_111_101_101,
        'N' => 0b110_101_101_101_101,
        'O' => 0b010_101_101_101_010,
        'P' => 0b110_101_110_100_100,
        'Q' => 0b010_101_101_110_011,
        'R' => 0b110_101_110_101_101,
        'S' => 0b011_100_010_001_110,
        'T' => 0b111_010_010_010_010,
        'U' => 0b101_101_101_101_111,
        'V' => 0b101_101_101_101_010,
        'W' => 0b101_101_111_111_101,
        'X' => 0b101_101_010_101_101,
        'Y' => 0b101_101_010_010_010,
        'Z' => 0b111_001_010_100_111,
        '.' => 0b000_000_000_000_010,
        ',' => 0b000_000_000_010_100,
        '-' => 0b000_000_111_000_000,
        '+' => 0b000_010_111_010_000,
        '_' => 0b000_000_000_000_111,
        ':' => 0b000_010_000_010_000,
        '/' => 0b001_001_010_100_100,
        '=' => 0b000_111_000_111_000,
        '(' => 0b010_100_100_100_010,
        ')' => 0b010_001_001_001_010,
        '%' => 0b101_001_010_100_101,
        '|' => 0b010_010_010_010_010,
        '?' => 0b111_001_010_000_010,
        '\'' => 0b010_010_000_000_000,
        '<' => 0b001_010_100_010_001,
        '>' => 0b100_010_001_010_100,
        '*' => 0b000_101_010_101_000,
        _ => 0,
    }
}

/// Short label of a tick value.
fn tick_label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if (1e-2..1e4).contains(&v.abs()) {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.0e}")
    }
}

/// Lines of `(x, y)` points on a log-scale y axis (non-positive values are skipped), with a legend.
pub fn line_plot(title: &str, series: &[(&str, Vec<(f64, f64)>)], path: &Path) -> Result<(), TrainError> {
    let (w, h) = (720usize, 400usize);
    let (left, right, top, bottom) = (60.0, 20.0, 30.0, 30.0);
    let mut c = Canvas::new(w, h);
    let points: Vec<(f64, f64)> =
        series.iter().flat_map(|(_, s)| s.iter().copied()).filter(|p| p.1 > 0.0 && p.1.is_finite()).collect();
    c.text(left as i64, 8, title, 2, [0, 0, 0]);
    if points.is_empty() {
        return c.write_png(path);
    }
    let (mut x0, mut x1) = (f64::MAX, f64::MIN);
    let (mut y0, mut y1) = (f64::MAX, f64::MIN);
    for &(x, y) in &points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y.log10());
        y1 = y1.max(y.log10());
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let (y0, y1) = (y0.floor(), if y1.ceil() > y0.floor() { y1.ceil() } else { y0.floor() + 1.0 });
    let px = |x: f64| left + (x - x0) / (x1 - x0) * (w as f64 - left - right);
    let py = |ly: f64| top + (y1 - ly) / (y1 - y0) * (h as f64 - top - bottom);
    // Grid: decades and their 2× and 5× subdivisions.
    let mut decade = y0;
    while decade <= y1 {
        for (m, shade) in [(1.0, 200u8), (2.0, 235), (5.0, 235)] {
            let ly = decade + f64::log10(m);
            if ly <= y1 + 1e-9 {
                let y = py(ly);
                c.line((left, y), (w as f64 - right, y), [shade; 3]);
                if m == 1.0 || y1 - y0 <= 2.0 {
                    c.text(4, y as i64 - 4, &tick_label(10f64.powf(ly)), 2, [80; 3]);
                }
            }
        }
        decade += 1.0;
    }
    for i in 0..=4 {
        let x = x0 + (x1 - x0) * i as f64 / 4.0;
        c.text(px(x) as i64 - 8, h as i64 - 20, &tick_label(x.round()), 2, [80; 3]);
    }
    for (i, (name, s)) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let valid: Vec<(f64, f64)> = s.iter().copied().filter(|p| p.1 > 0.0 && p.1.is_finite()).collect();
        for pair in valid.windows(2) {
            c.line((px(pair[0].0), py(pair[0].1.log10())), (px(pair[1].0), py(pair[1].1.log10())), colour);
        }
        if valid.len() == 1 {
            let (x, y) = (px(valid[0].0), py(valid[0].1.log10()));
            c.fill(x as i64 - 2, y as i64 - 2, x as i64 + 3, y as i64 + 3, colour);
        }
        let ly = top as i64 + 6 + 14 * i as i64;
        c.fill(w as i64 - 200, ly, w as i64 - 188, ly + 10, colour);
        c.text(w as i64 - 182, ly, name, 2, [0; 3]);
    }
    c.write_png(path)
}

/// Horizontal bars, one per `(label, value)`, for per-channel errors; several values per label
/// are drawn side by side in the palette's colours, named by `legend`.
pub fn bar_chart(
    title: &str,
    legend: &[&str],
    rows: &[(String, Vec<f64>)],
    path: &Path,
) -> Result<(), TrainError> {
    let groups = legend.len().max(1);
    let row_h = 4 * groups as i64 + 6;
    let (w, label_w) = (720i64, 200i64);
    let h = 40 + row_h * rows.len() as i64 + 20;
    let mut c = Canvas::new(w as usize, h as usize);
    c.text(8, 8, title, 2, [0; 3]);
    let mut lx = label_w;
    for (i, name) in legend.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        c.fill(lx, 26, lx + 10, 34, colour);
        lx = c.text(lx + 14, 26, name, 2, [0; 3]) + 16;
    }
    let max = rows.iter().flat_map(|r| r.1.iter().copied()).filter(|v| v.is_finite()).fold(1e-12, f64::max);
    for (r, (label, values)) in rows.iter().enumerate() {
        let y = 40 + row_h * r as i64;
        c.text(8, y + row_h / 2 - 3, label, 1, [0; 3]);
        for (g, v) in values.iter().enumerate() {
            let len = if v.is_finite() { (v / max * (w - label_w - 80) as f64) as i64 } else { 0 };
            c.fill(
                label_w,
                y + 4 * g as i64,
                label_w + len.max(1),
                y + 4 * g as i64 + 4,
                PALETTE[g % PALETTE.len()],
            );
        }
        let last = values.iter().copied().fold(f64::NAN, |a, b| if a.is_nan() { b } else { a.max(b) });
        c.text(w - 70, y + row_h / 2 - 3, &format!("{last:.3}"), 1, [80; 3]);
    }
    c.write_png(path)
}

/// Channels over time: one panel per `(label, series)` stacked top to bottom, each on a linear
/// y axis from 0 to 1 (weights), the x axis in seconds (`rate` samples per second); the series
/// of every panel are named by `legend` in the palette's order.
pub fn time_series(
    title: &str,
    legend: &[&str],
    panels: &[(String, Vec<Vec<f64>>)],
    rate: f64,
    path: &Path,
) -> Result<(), TrainError> {
    let (w, panel_h, left, right, top) = (960i64, 110i64, 60i64, 20i64, 44i64);
    let h = top + panel_h * panels.len() as i64 + 24;
    let mut c = Canvas::new(w as usize, h as usize);
    c.text(8, 8, title, 2, [0; 3]);
    let mut lx = left;
    for (i, name) in legend.iter().enumerate() {
        c.fill(lx, 26, lx + 10, 34, PALETTE[i % PALETTE.len()]);
        lx = c.text(lx + 14, 26, name, 2, [0; 3]) + 16;
    }
    let samples = panels.iter().flat_map(|p| p.1.iter().map(Vec::len)).max().unwrap_or(0);
    let seconds = (samples.saturating_sub(1) as f64 / rate).max(1e-9);
    let px = |f: usize| left as f64 + f as f64 / rate / seconds * (w - left - right) as f64;
    for (p, (label, series)) in panels.iter().enumerate() {
        let y0 = top + panel_h * p as i64;
        let (plot_top, plot_bottom) = (y0 + 14, y0 + panel_h - 8);
        let py = |v: f64| plot_bottom as f64 - v.clamp(0.0, 1.0) * (plot_bottom - plot_top) as f64;
        c.text(left, y0 + 2, label, 2, [0; 3]);
        for v in [0.0, 0.5, 1.0] {
            let y = py(v);
            c.line((left as f64, y), ((w - right) as f64, y), [if v == 0.5 { 235 } else { 200 }; 3]);
            c.text(8, y as i64 - 3, &tick_label(v), 1, [80; 3]);
        }
        for (i, values) in series.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            for (f, pair) in values.windows(2).enumerate() {
                if pair[0].is_finite() && pair[1].is_finite() {
                    c.line((px(f), py(pair[0])), (px(f + 1), py(pair[1])), colour);
                }
            }
        }
    }
    for i in 0..=4 {
        let t = seconds * i as f64 / 4.0;
        let x = left as f64 + t / seconds * (w - left - right) as f64;
        c.text(x as i64 - 8, h - 18, &format!("{}s", tick_label(t)), 2, [80; 3]);
    }
    c.write_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_drawn_character_has_a_glyph() {
        for ch in "0123456789abcdefghijklmnopqrstuvwxyz.,-+_:/=()%|?'<>*".chars() {
            assert_ne!(glyph(ch), 0, "{ch}");
        }
        assert_eq!(glyph(' '), 0);
    }

    #[test]
    fn text_lights_each_glyph_bit_as_a_scale_square_and_advances_by_its_width() {
        let mut lit = Vec::new();
        text_pixels("1.", 3, |x, y| lit.push((x, y)));
        let bits = (glyph('1').count_ones() + glyph('.').count_ones()) as usize;
        assert_eq!(lit.len(), bits * 9);
        assert!(lit
            .iter()
            .all(|&(x, y)| (0..text_width("1.", 3)).contains(&x) && (0..text_height(3)).contains(&y)));
        // The '.' (bottom middle) starts one advance to the right.
        assert!(lit.contains(&(12 + 3, 12)) && !lit.contains(&(12, 12)));
        let mut canvas = Canvas::new(30, 20);
        assert_eq!(canvas.text(2, 1, "1.", 3, [0; 3]), 2 + 24);
        let dark = canvas.pixels.chunks_exact(3).filter(|p| p[0] == 0).count();
        assert_eq!(dark, lit.len());
    }

    #[test]
    fn plots_draw_their_series() {
        let dir = std::env::temp_dir().join(format!("trainkit-plot-{}", std::process::id()));
        let path = dir.join("curve.png");
        line_plot("loss", &[("total", vec![(0.0, 1.0), (10.0, 0.1)])], &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        let blue = img.pixels().filter(|p| p.0 == PALETTE[0]).count();
        assert!(blue > 300, "{blue} curve pixels");
        bar_chart("err", &["a", "b"], &[("x".into(), vec![1.0, 2.0])], &dir.join("bars.png")).unwrap();
        let ramp: Vec<f64> = (0..60).map(|f| f as f64 / 59.0).collect();
        let panels = [("jawopen".to_string(), vec![ramp.clone(), vec![0.5; 60]])];
        time_series("weights", &["a", "b"], &panels, 30.0, &dir.join("time.png")).unwrap();
        let img = image::open(dir.join("time.png")).unwrap().to_rgb8();
        let count = |rgb: [u8; 3]| img.pixels().filter(|p| p.0 == rgb).count();
        assert!(count(PALETTE[0]) > 300 && count(PALETTE[1]) > 300, "both series drawn");
        let _ = std::fs::remove_dir_all(dir);
    }
}
