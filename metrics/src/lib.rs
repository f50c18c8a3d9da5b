//! Image metrics whose numbers are comparable with the papers': MAE, MSE, PSNR and SSIM, each
//! SSIM variant an explicit, named configuration that matches one reference implementation.
//!
//! The main types:
//! - [`Image`]: a borrowed `height × width × channels` float image (row-major, channels
//!   interleaved), checked for size and finiteness when made.
//! - [`Mask`]: optional per-pixel coverage (e.g. the pixels the face covers); every metric then
//!   averages over covered pixels only.
//! - [`SsimConfig`]: window, constants, covariance normalisation and data range, with presets
//!   [`SsimConfig::wang2004`], [`SsimConfig::scikit_image`] and [`SsimConfig::pytorch_msssim`].
//!
//! ```
//! use metrics::{Image, SsimConfig, psnr, ssim};
//!
//! let (w, h) = (32, 32);
//! let a: Vec<f32> = (0..w * h * 3).map(|i| (i % 17) as f32 / 16.0).collect();
//! let b: Vec<f32> = a.iter().map(|v| (v * 0.95 + 0.02).min(1.0)).collect();
//! let (a, b) = (Image::new(&a, w, h, 3).unwrap(), Image::new(&b, w, h, 3).unwrap());
//! let s = ssim(&a, &b, &SsimConfig::wang2004(1.0), None).unwrap();
//! assert!(s > 0.9 && s < 1.0);
//! assert!(psnr(&a, &b, 1.0, None).unwrap() > 25.0);
//! assert_eq!(ssim(&a, &a, &SsimConfig::scikit_image(1.0), None).unwrap(), 1.0);
//! ```
//!
//! All sums are taken in `f64`. Colour images are scored per channel and the channel scores
//! averaged, as each reference does.

use rayon::prelude::*;

/// Errors from metric inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    #[error("image data has {found} values, {width}×{height}×{channels} needs {expected}")]
    Length { width: usize, height: usize, channels: usize, expected: usize, found: usize },
    #[error("image has a zero dimension ({width}×{height}×{channels})")]
    Empty { width: usize, height: usize, channels: usize },
    #[error("value {index} (pixel ({x}, {y}), channel {channel}) is not finite ({value})")]
    NonFinite { index: usize, x: usize, y: usize, channel: usize, value: f32 },
    #[error("images differ in shape: {a:?} vs {b:?} (width, height, channels)")]
    ShapeMismatch { a: (usize, usize, usize), b: (usize, usize, usize) },
    #[error("mask is {mask:?} but the images are {image:?} (width, height)")]
    MaskShape { mask: (usize, usize), image: (usize, usize) },
    #[error("mask covers no pixel the metric can score")]
    EmptyMask,
    #[error("data range must be a positive finite number, got {0}")]
    DataRange(f64),
    #[error(
        "{preset}: a {window}-pixel window needs images of at least {window}×{window}, got {width}×{height}"
    )]
    TooSmall { preset: &'static str, window: usize, width: usize, height: usize },
    #[error("invalid SSIM configuration: {0}")]
    Config(String),
    #[error("batch sizes differ: {0} vs {1}")]
    BatchLength(usize, usize),
}

/// A borrowed float image, `height × width × channels`, row-major with channels interleaved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Image<'a> {
    data: &'a [f32],
    width: usize,
    height: usize,
    channels: usize,
}

impl<'a> Image<'a> {
    /// Wraps `data`; errors on a wrong length, a zero dimension or a non-finite value.
    pub fn new(data: &'a [f32], width: usize, height: usize, channels: usize) -> Result<Self, MetricError> {
        if width == 0 || height == 0 || channels == 0 {
            return Err(MetricError::Empty { width, height, channels });
        }
        let expected = width * height * channels;
        if data.len() != expected {
            return Err(MetricError::Length { width, height, channels, expected, found: data.len() });
        }
        if let Some(index) = data.iter().position(|v| !v.is_finite()) {
            let pixel = index / channels;
            return Err(MetricError::NonFinite {
                index,
                x: pixel % width,
                y: pixel / width,
                channel: index % channels,
                value: data[index],
            });
        }
        Ok(Self { data, width, height, channels })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Channels per pixel.
    pub fn channels(&self) -> usize {
        self.channels
    }
    /// The values, row-major, channels interleaved.
    pub fn data(&self) -> &'a [f32] {
        self.data
    }
    fn shape(&self) -> (usize, usize, usize) {
        (self.width, self.height, self.channels)
    }
}

/// Which pixels count: `true` where covered. Row-major, `height × width`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mask<'a> {
    covered: &'a [bool],
    width: usize,
    height: usize,
}

impl<'a> Mask<'a> {
    /// Wraps a coverage mask.
    pub fn new(covered: &'a [bool], width: usize, height: usize) -> Result<Self, MetricError> {
        if covered.len() != width * height {
            return Err(MetricError::Length {
                width,
                height,
                channels: 1,
                expected: width * height,
                found: covered.len(),
            });
        }
        Ok(Self { covered, width, height })
    }

    fn check(&self, image: &Image) -> Result<(), MetricError> {
        if (self.width, self.height) != (image.width, image.height) {
            return Err(MetricError::MaskShape {
                mask: (self.width, self.height),
                image: (image.width, image.height),
            });
        }
        Ok(())
    }
}

fn same_shape(a: &Image, b: &Image) -> Result<(), MetricError> {
    if a.shape() != b.shape() {
        return Err(MetricError::ShapeMismatch { a: a.shape(), b: b.shape() });
    }
    Ok(())
}

fn check_range(data_range: f64) -> Result<(), MetricError> {
    if !(data_range.is_finite() && data_range > 0.0) {
        return Err(MetricError::DataRange(data_range));
    }
    Ok(())
}

/// Mean of `f(a_i − b_i)` over every value (of covered pixels).
fn mean_of(a: &Image, b: &Image, mask: Option<&Mask>, f: impl Fn(f64) -> f64) -> Result<f64, MetricError> {
    same_shape(a, b)?;
    let c = a.channels;
    let (sum, count) = match mask {
        None => (a.data.iter().zip(b.data).map(|(&x, &y)| f(x as f64 - y as f64)).sum::<f64>(), a.data.len()),
        Some(m) => {
            m.check(a)?;
            let mut sum = 0.0;
            let mut pixels = 0;
            for (p, _) in m.covered.iter().enumerate().filter(|(_, &on)| on) {
                let range = p * c..(p + 1) * c;
                sum += a.data[range.clone()]
                    .iter()
                    .zip(&b.data[range])
                    .map(|(&x, &y)| f(x as f64 - y as f64))
                    .sum::<f64>();
                pixels += 1;
            }
            (sum, pixels * c)
        }
    };
    if count == 0 {
        return Err(MetricError::EmptyMask);
    }
    Ok(sum / count as f64)
}

/// Mean absolute error over all values (of covered pixels).
pub fn mae(a: &Image, b: &Image, mask: Option<&Mask>) -> Result<f64, MetricError> {
    mean_of(a, b, mask, f64::abs)
}

/// Mean squared error over all values (of covered pixels).
pub fn mse(a: &Image, b: &Image, mask: Option<&Mask>) -> Result<f64, MetricError> {
    mean_of(a, b, mask, |d| d * d)
}

/// `10 · log10(R² / MSE)` for data range `R`; `f64::INFINITY` for identical images (as
/// scikit-image's `peak_signal_noise_ratio` returns).
pub fn psnr(a: &Image, b: &Image, data_range: f64, mask: Option<&Mask>) -> Result<f64, MetricError> {
    check_range(data_range)?;
    let mse = mse(a, b, mask)?;
    Ok(if mse == 0.0 { f64::INFINITY } else { 10.0 * (data_range * data_range / mse).log10() })
}

/// The local-statistics window of SSIM.
#[derive(Debug, Clone, PartialEq)]
pub enum Window {
    /// `size` taps of a Gaussian with standard deviation `sigma`, normalised to sum 1, applied
    /// separably (the outer product is MATLAB's `fspecial('gaussian', size, sigma)`).
    Gaussian { size: usize, sigma: f64 },
    /// `size × size` box (scipy's `uniform_filter`).
    Uniform { size: usize },
}

impl Window {
    /// Side length in pixels.
    pub fn size(&self) -> usize {
        match *self {
            Window::Gaussian { size, .. } | Window::Uniform { size } => size,
        }
    }

    /// The normalised 1D taps.
    pub fn taps(&self) -> Vec<f64> {
        match *self {
            Window::Gaussian { size, sigma } => {
                let centre = (size / 2) as f64;
                let raw: Vec<f64> = (0..size)
                    .map(|i| (-((i as f64 - centre).powi(2)) / (2.0 * sigma * sigma)).exp())
                    .collect();
                let sum: f64 = raw.iter().sum();
                raw.iter().map(|v| v / sum).collect()
            }
            Window::Uniform { size } => vec![1.0 / size as f64; size],
        }
    }
}

/// How local (co)variances are normalised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Covariance {
    /// `E[xy] − E[x]E[y]` under the window weights (Wang et al., pytorch-msssim).
    Population,
    /// The population value times `N / (N − 1)`, `N` the window's pixel count (scikit-image's
    /// default `use_sample_covariance=True`).
    Sample,
}

/// One SSIM definition. The map is computed at every position where the window fits inside
/// the image ("valid"), and the score is the map's mean (scikit-image's crop by `(win − 1) / 2`
/// of a full-size map is the same set of positions).
#[derive(Debug, Clone, PartialEq)]
pub struct SsimConfig {
    /// Name used in messages.
    pub name: &'static str,
    /// Local window.
    pub window: Window,
    /// `C1 = (K1 · R)²`.
    pub k1: f64,
    /// `C2 = (K2 · R)²`.
    pub k2: f64,
    /// Covariance normalisation.
    pub covariance: Covariance,
    /// Dynamic range `R` of the values (1 for [0, 1] floats, 255 for 8-bit).
    pub data_range: f64,
}

impl SsimConfig {
    /// Wang, Bovik, Sheikh, Simoncelli 2004 (`ssim_index.m`): 11-tap Gaussian, σ = 1.5,
    /// K1 = 0.01, K2 = 0.03, population covariance, valid filtering.
    pub fn wang2004(data_range: f64) -> Self {
        Self {
            name: "wang2004",
            window: Window::Gaussian { size: 11, sigma: 1.5 },
            k1: 0.01,
            k2: 0.03,
            covariance: Covariance::Population,
            data_range,
        }
    }

    /// scikit-image `structural_similarity` defaults: 7 × 7 uniform window, sample covariance,
    /// mean over the map cropped by `(win − 1) / 2`.
    pub fn scikit_image(data_range: f64) -> Self {
        Self {
            name: "scikit-image",
            window: Window::Uniform { size: 7 },
            k1: 0.01,
            k2: 0.03,
            covariance: Covariance::Sample,
            data_range,
        }
    }

    /// pytorch-msssim `ssim` defaults: 11-tap Gaussian, σ = 1.5, valid convolution, population
    /// covariance (the same definition as Wang et al.; kept separate so reports can name it).
    pub fn pytorch_msssim(data_range: f64) -> Self {
        Self { name: "pytorch-msssim", ..Self::wang2004(data_range) }
    }

    fn validate(&self, width: usize, height: usize) -> Result<(), MetricError> {
        check_range(self.data_range)?;
        let size = self.window.size();
        if size == 0 {
            return Err(MetricError::Config("window size must be at least 1".into()));
        }
        if let Window::Gaussian { sigma, .. } = self.window {
            if !(sigma.is_finite() && sigma > 0.0) {
                return Err(MetricError::Config(format!("Gaussian sigma must be positive, got {sigma}")));
            }
        }
        if self.covariance == Covariance::Sample && size == 1 {
            return Err(MetricError::Config("sample covariance needs a window of at least 2 pixels".into()));
        }
        if width < size || height < size {
            return Err(MetricError::TooSmall { preset: self.name, window: size, width, height });
        }
        Ok(())
    }
}

/// A per-channel SSIM map over the valid window positions; position `(x, y)` is the window
/// centred on image pixel `(x + (win − 1) / 2, y + (win − 1) / 2)`.
#[derive(Debug, Clone, PartialEq)]
pub struct SsimMap {
    /// Map width (`image width − win + 1`).
    pub width: usize,
    /// Map height.
    pub height: usize,
    /// Channels.
    pub channels: usize,
    /// Offset of map position (0, 0) in the image: `(win − 1) / 2`.
    pub offset: usize,
    /// Values, `channels × height × width` (planar).
    pub values: Vec<f64>,
}

impl SsimMap {
    /// Mean over positions (of covered centre pixels) per channel, then over channels.
    pub fn mean(&self, mask: Option<&Mask>) -> Result<f64, MetricError> {
        let plane = self.width * self.height;
        let mut total = 0.0;
        for c in 0..self.channels {
            let values = &self.values[c * plane..(c + 1) * plane];
            let (sum, count) = match mask {
                None => (values.iter().sum::<f64>(), plane),
                Some(m) => {
                    let mut sum = 0.0;
                    let mut count = 0;
                    for y in 0..self.height {
                        for x in 0..self.width {
                            if m.covered[(y + self.offset) * m.width + x + self.offset] {
                                sum += values[y * self.width + x];
                                count += 1;
                            }
                        }
                    }
                    (sum, count)
                }
            };
            if count == 0 {
                return Err(MetricError::EmptyMask);
            }
            total += sum / count as f64;
        }
        Ok(total / self.channels as f64)
    }
}

/// Valid separable filtering of `plane` (`width × height`) by `taps`, horizontal then
/// vertical, into `out` (`(width − n + 1) × (height − n + 1)`); `scratch` holds the pass between.
fn filter_valid(
    plane: &[f64],
    width: usize,
    height: usize,
    taps: &[f64],
    scratch: &mut Vec<f64>,
    out: &mut Vec<f64>,
) {
    let n = taps.len();
    let (ow, oh) = (width - n + 1, height - n + 1);
    scratch.clear();
    scratch.resize(ow * height, 0.0);
    for y in 0..height {
        let row = &plane[y * width..(y + 1) * width];
        let dst = &mut scratch[y * ow..(y + 1) * ow];
        // Tap by tap over the whole row, so the inner loop is a vectorisable multiply-add.
        for (k, &t) in taps.iter().enumerate() {
            for (d, s) in dst.iter_mut().zip(&row[k..k + ow]) {
                *d += t * s;
            }
        }
    }
    out.clear();
    out.resize(ow * oh, 0.0);
    for (k, &t) in taps.iter().enumerate() {
        for y in 0..oh {
            let src = &scratch[(y + k) * ow..(y + k + 1) * ow];
            let dst = &mut out[y * ow..(y + 1) * ow];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += t * s;
            }
        }
    }
}

/// SSIM map of one channel.
fn ssim_channel(a: &Image, b: &Image, channel: usize, config: &SsimConfig, taps: &[f64]) -> Vec<f64> {
    let (w, h, c) = (a.width, a.height, a.channels);
    let x: Vec<f64> = a.data.iter().skip(channel).step_by(c).map(|&v| v as f64).collect();
    let y: Vec<f64> = b.data.iter().skip(channel).step_by(c).map(|&v| v as f64).collect();
    let mut scratch = Vec::new();
    let mut moments: [Vec<f64>; 5] = Default::default();
    let mut product = vec![0.0; w * h];
    filter_valid(&x, w, h, taps, &mut scratch, &mut moments[0]);
    filter_valid(&y, w, h, taps, &mut scratch, &mut moments[1]);
    for (kind, out) in moments[2..].iter_mut().enumerate() {
        for (p, (u, v)) in product.iter_mut().zip(x.iter().zip(&y)) {
            *p = match kind {
                0 => u * u,
                1 => v * v,
                _ => u * v,
            };
        }
        filter_valid(&product, w, h, taps, &mut scratch, out);
    }
    let n = (config.window.size() * config.window.size()) as f64;
    let norm = match config.covariance {
        Covariance::Population => 1.0,
        Covariance::Sample => n / (n - 1.0),
    };
    let c1 = (config.k1 * config.data_range).powi(2);
    let c2 = (config.k2 * config.data_range).powi(2);
    let [mx, my, mxx, myy, mxy] = &moments;
    (0..mx.len())
        .map(|i| {
            let (ux, uy) = (mx[i], my[i]);
            let vx = norm * (mxx[i] - ux * ux);
            let vy = norm * (myy[i] - uy * uy);
            let vxy = norm * (mxy[i] - ux * uy);
            ((2.0 * ux * uy + c1) * (2.0 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
        })
        .collect()
}

/// The SSIM map under `config`, channels in parallel.
pub fn ssim_map(a: &Image, b: &Image, config: &SsimConfig) -> Result<SsimMap, MetricError> {
    same_shape(a, b)?;
    config.validate(a.width, a.height)?;
    let taps = config.window.taps();
    let size = config.window.size();
    let planes: Vec<Vec<f64>> =
        (0..a.channels).into_par_iter().map(|c| ssim_channel(a, b, c, config, &taps)).collect();
    Ok(SsimMap {
        width: a.width - size + 1,
        height: a.height - size + 1,
        channels: a.channels,
        offset: (size - 1) / 2,
        values: planes.concat(),
    })
}

/// Mean SSIM under `config` (over covered window centres when `mask` is given).
pub fn ssim(a: &Image, b: &Image, config: &SsimConfig, mask: Option<&Mask>) -> Result<f64, MetricError> {
    if let Some(m) = mask {
        m.check(a)?;
    }
    ssim_map(a, b, config)?.mean(mask)
}

/// Scores of a batch of image pairs, pairs in parallel.
pub fn batch<'a, F>(a: &[Image<'a>], b: &[Image<'a>], metric: F) -> Result<Vec<f64>, MetricError>
where
    F: Fn(&Image<'a>, &Image<'a>) -> Result<f64, MetricError> + Sync,
{
    if a.len() != b.len() {
        return Err(MetricError::BatchLength(a.len(), b.len()));
    }
    a.par_iter().zip(b).map(|(x, y)| metric(x, y)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_taps_match_fspecial() {
        let taps = Window::Gaussian { size: 11, sigma: 1.5 }.taps();
        assert!((taps.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        // Centre of the 2D kernel: (1 / Σ_{k=-5..5} exp(-k²/4.5))² = (1 / 3.759_24)² = 0.070_762.
        assert!((taps[5] * taps[5] - 0.070_762).abs() < 1e-6, "{}", taps[5] * taps[5]);
    }

    #[test]
    fn filtering_matches_naive_2d_convolution() {
        let (w, h) = (13, 9);
        let plane: Vec<f64> = (0..w * h).map(|i| ((i * 37) % 11) as f64).collect();
        let taps = Window::Gaussian { size: 5, sigma: 1.1 }.taps();
        let (mut scratch, mut out) = (Vec::new(), Vec::new());
        filter_valid(&plane, w, h, &taps, &mut scratch, &mut out);
        for y in 0..h - 4 {
            for x in 0..w - 4 {
                let mut naive = 0.0;
                for j in 0..5 {
                    for i in 0..5 {
                        naive += taps[i] * taps[j] * plane[(y + j) * w + x + i];
                    }
                }
                assert!((out[y * (w - 4) + x] - naive).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn typed_errors() {
        let d = vec![0.5f32; 6 * 6 * 3];
        let small = Image::new(&d, 6, 6, 3).unwrap();
        assert!(matches!(
            ssim(&small, &small, &SsimConfig::scikit_image(1.0), None),
            Err(MetricError::TooSmall { window: 7, .. })
        ));
        let e = vec![0.5f32; 7 * 7 * 3];
        let ok = Image::new(&e, 7, 7, 3).unwrap();
        assert_eq!(ssim(&ok, &ok, &SsimConfig::scikit_image(1.0), None).unwrap(), 1.0);
        assert!(matches!(mae(&small, &ok, None), Err(MetricError::ShapeMismatch { .. })));
        assert!(matches!(Image::new(&d, 6, 6, 2), Err(MetricError::Length { .. })));
        let mut bad = d.clone();
        bad[3 * 7 + 2] = f32::NAN;
        let err = Image::new(&bad, 6, 6, 3).unwrap_err();
        assert!(matches!(err, MetricError::NonFinite { index: 23, x: 1, y: 1, channel: 2, .. }), "{err}");
        assert!(matches!(psnr(&ok, &ok, 0.0, None), Err(MetricError::DataRange(_))));
        assert_eq!(psnr(&ok, &ok, 1.0, None).unwrap(), f64::INFINITY);
        let none = vec![false; 49];
        let mask = Mask::new(&none, 7, 7).unwrap();
        assert!(matches!(mae(&ok, &ok, Some(&mask)), Err(MetricError::EmptyMask)));
        assert!(matches!(Image::new(&[], 0, 3, 1), Err(MetricError::Empty { .. })));
    }
}
