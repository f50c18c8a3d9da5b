//! Animation over time: the One-Euro filter (Casiez, Roussel and Vogel, CHI 2012) that smooths a
//! retargeted take frame-to-frame jitter away while following fast motion — causally, as a live
//! stream could, or forward and backward without lag, for a recorded take ([`Smoothing`]) — and
//! the jitter measure (mean magnitude of the second difference over frames) that tells how much
//! of it there is.
//!
//! ```
//! use blendshape::temporal::{OneEuro, Smoothing};
//! use blendshape::Animation;
//!
//! let noisy: Vec<f32> = (0..120).map(|f| if f % 2 == 0 { 0.52 } else { 0.48 }).collect();
//! let take = Animation::new(vec!["jawOpen".into()], 60.0, noisy).unwrap();
//! let smooth = Smoothing::OneEuro(OneEuro { min_cutoff_hz: 1.0, beta: 0.0, derivative_cutoff_hz: 1.0 });
//! let out = smooth.apply(&take).unwrap();
//! let jitter = |a: &Animation| blendshape::temporal::jitter(a.values(), a.channels().len());
//! assert!(jitter(&out) < 0.1 * jitter(&take));
//! ```

use crate::animation::Animation;
use crate::error::AnimationError;
use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

/// Parameters of the One-Euro filter: an exponential low-pass whose cutoff rises with the
/// signal's speed, so slow motion is smoothed hard and fast motion follows with little lag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneEuro {
    /// Cutoff frequency at rest, Hz: lower removes more jitter from slow motion, with more lag.
    pub min_cutoff_hz: f64,
    /// How fast the cutoff rises with speed (Hz per unit/s): higher follows fast motion closer.
    pub beta: f64,
    /// Cutoff of the low-pass on the speed estimate, Hz.
    pub derivative_cutoff_hz: f64,
}

impl OneEuro {
    /// The parameters retargeting uses, run both ways ([`Smoothing::DEFAULT`]; chosen by
    /// measurement, see docs/EXPERIMENTS.md).
    pub const DEFAULT: OneEuro = OneEuro { min_cutoff_hz: 1.0, beta: 10.0, derivative_cutoff_hz: 1.0 };

    /// Smoothing factor of one low-pass step at `cutoff_hz` for samples `period_s` apart:
    /// `1 / (1 + τ/T)` with `τ = 1/(2π f_c)`.
    pub fn alpha(cutoff_hz: f64, period_s: f64) -> f64 {
        let tau = 1.0 / (2.0 * PI * cutoff_hz);
        1.0 / (1.0 + tau / period_s)
    }

    /// Filters `samples` (one channel, in frame order, `rate_hz` frames per second) in place,
    /// causally: each output depends on that frame and the ones before it, as it would live
    /// (the same as feeding them one at a time to [`OneEuro::step`]).
    pub fn filter(&self, samples: &mut [f32], rate_hz: f64) {
        let period = 1.0 / rate_hz;
        let mut state = OneEuroState::default();
        for sample in samples.iter_mut() {
            *sample = self.step(&mut state, *sample, period);
        }
    }

    /// One sample of a causal filter fed a sample at a time (a live stream), `period_s` after
    /// the one before; returns the filtered value. The first sample passes unchanged.
    pub fn step(&self, state: &mut OneEuroState, sample: f32, period_s: f64) -> f32 {
        let x = sample as f64;
        let Some((previous, speed)) = state.last.as_mut() else {
            state.last = Some((x, 0.0));
            return sample;
        };
        let raw_speed = (x - *previous) / period_s;
        *speed += Self::alpha(self.derivative_cutoff_hz, period_s) * (raw_speed - *speed);
        let cutoff = self.min_cutoff_hz + self.beta * speed.abs();
        *previous += Self::alpha(cutoff, period_s) * (x - *previous);
        *previous as f32
    }

    /// Filters `samples` in place without lag, for a recorded take: the mean of a forward pass
    /// ([`OneEuro::filter`]) and the same filter run from the last frame back. The backward pass
    /// leads by what the forward one lags, so a sine comes out in phase (for β = 0 with gain
    /// `Re H(ω)`, `H` the forward pass's response), and each output depends on frames on both
    /// sides.
    pub fn filter_two_way(&self, samples: &mut [f32], rate_hz: f64) {
        let mut backward: Vec<f32> = samples.iter().rev().copied().collect();
        self.filter(&mut backward, rate_hz);
        self.filter(samples, rate_hz);
        for (sample, b) in samples.iter_mut().zip(backward.iter().rev()) {
            *sample = 0.5 * (*sample + *b);
        }
    }

    fn check(&self) -> Result<(), AnimationError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(positive(self.min_cutoff_hz) && positive(self.derivative_cutoff_hz)) {
            return Err(AnimationError::Invalid(format!(
                "One-Euro cutoffs must be positive frequencies in Hz, got min-cutoff={} d-cutoff={}",
                self.min_cutoff_hz, self.derivative_cutoff_hz
            )));
        }
        if !(self.beta.is_finite() && self.beta >= 0.0) {
            return Err(AnimationError::Invalid(format!("One-Euro beta must be ≥ 0, got {}", self.beta)));
        }
        Ok(())
    }
}

/// One channel's memory of a causal [`OneEuro`] filter ([`OneEuro::step`]): the last filtered
/// value and speed; empty before the first sample.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OneEuroState {
    last: Option<(f64, f64)>,
}

/// A causal [`Smoothing`] run one frame at a time over every channel of a stream (live
/// retargeting): the same numbers [`Smoothing::apply`] gives the whole take.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamSmoother {
    filter: Option<OneEuro>,
    states: Vec<OneEuroState>,
}

impl StreamSmoother {
    /// Filters one frame (every channel, in a fixed order) in place, `period_s` after the frame
    /// before.
    pub fn push(&mut self, frame: &mut [f32], period_s: f64) {
        let Some(filter) = self.filter else { return };
        if self.states.len() != frame.len() {
            self.states = vec![OneEuroState::default(); frame.len()];
        }
        for (value, state) in frame.iter_mut().zip(&mut self.states) {
            *value = filter.step(state, *value, period_s);
        }
    }
}

/// What happens to a retargeted take over time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Smoothing {
    /// Every frame as it was read.
    Off,
    /// Each channel through a [`OneEuro`] filter, causally ([`OneEuro::filter`]): what a live
    /// stream could do; it lags fast motion.
    OneEuro(OneEuro),
    /// Each channel through a [`OneEuro`] filter forward and backward, averaged
    /// ([`OneEuro::filter_two_way`]): no lag, for recorded takes (what retargeting uses).
    OneEuroTwoWay(OneEuro),
}

impl Smoothing {
    /// The filter retargeting applies unless told otherwise (chosen by measurement: see
    /// docs/EXPERIMENTS.md).
    pub const DEFAULT: Smoothing = Smoothing::OneEuroTwoWay(OneEuro::DEFAULT);

    /// The filter a live stream runs unless told otherwise: causal, as smooth as [`Self::DEFAULT`]
    /// is on recorded takes (chosen by measurement: see docs/EXPERIMENTS.md).
    pub const LIVE: Smoothing = Smoothing::OneEuro(OneEuro { beta: 5.0, ..OneEuro::DEFAULT });

    /// `animation` with every channel filtered over its frames (at its frame rate); timecodes
    /// are kept.
    pub fn apply(&self, animation: &Animation) -> Result<Animation, AnimationError> {
        let (filter, two_way) = match self {
            Smoothing::Off => return Ok(animation.clone()),
            Smoothing::OneEuro(filter) => (filter, false),
            Smoothing::OneEuroTwoWay(filter) => (filter, true),
        };
        filter.check()?;
        let (frames, channels) = (animation.frame_count(), animation.channels().len());
        let mut values = animation.values().to_vec();
        let mut channel = vec![0.0f32; frames];
        for c in 0..channels {
            for (f, v) in channel.iter_mut().enumerate() {
                *v = values[f * channels + c];
            }
            if two_way {
                filter.filter_two_way(&mut channel, animation.frame_rate() as f64);
            } else {
                filter.filter(&mut channel, animation.frame_rate() as f64);
            }
            for (f, v) in channel.iter().enumerate() {
                values[f * channels + c] = *v;
            }
        }
        animation.with_values(values)
    }

    /// This smoothing run live, one frame at a time ([`StreamSmoother::push`]); errors for the
    /// two-way filter, which needs the frames after each one.
    pub fn stream(&self) -> Result<StreamSmoother, AnimationError> {
        let filter = match self {
            Smoothing::Off => None,
            Smoothing::OneEuro(filter) => {
                filter.check()?;
                Some(*filter)
            }
            Smoothing::OneEuroTwoWay(_) => {
                return Err(AnimationError::Invalid(
                    "the two-way filter needs the frames after each one and cannot run live: \
                     use `causal[,min-cutoff=HZ,beta=B,d-cutoff=HZ]` or `off`"
                        .into(),
                ))
            }
        };
        Ok(StreamSmoother { filter, states: Vec::new() })
    }
}

impl Default for Smoothing {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl fmt::Display for Smoothing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Smoothing::Off => write!(f, "off"),
            Smoothing::OneEuro(p) => write!(
                f,
                "causal,min-cutoff={},beta={},d-cutoff={}",
                p.min_cutoff_hz, p.beta, p.derivative_cutoff_hz
            ),
            Smoothing::OneEuroTwoWay(p) => write!(
                f,
                "two-way,min-cutoff={},beta={},d-cutoff={}",
                p.min_cutoff_hz, p.beta, p.derivative_cutoff_hz
            ),
        }
    }
}

impl FromStr for Smoothing {
    type Err = String;

    /// `off`, `default`, or a One-Euro filter: `two-way` or `causal` and parameters
    /// `min-cutoff=HZ,beta=B,d-cutoff=HZ`, comma-separated, any subset (the rest are the
    /// default's: two-way, [`OneEuro::DEFAULT`]).
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "off" => return Ok(Smoothing::Off),
            "default" => return Ok(Smoothing::DEFAULT),
            _ => {}
        }
        let mut p = OneEuro::DEFAULT;
        let mut two_way = true;
        for part in s.split(',') {
            match part.trim() {
                "two-way" => {
                    two_way = true;
                    continue;
                }
                "causal" => {
                    two_way = false;
                    continue;
                }
                _ => {}
            }
            let (key, value) = part.split_once('=').ok_or_else(|| {
                format!(
                    "`{part}`: expected off, default, two-way, causal or KEY=VALUE (min-cutoff, beta, d-cutoff)"
                )
            })?;
            let value: f64 = value.trim().parse().map_err(|e| format!("`{part}`: {e}"))?;
            match key.trim() {
                "min-cutoff" => p.min_cutoff_hz = value,
                "beta" => p.beta = value,
                "d-cutoff" => p.derivative_cutoff_hz = value,
                other => {
                    return Err(format!("unknown One-Euro parameter `{other}` (min-cutoff, beta, d-cutoff)"))
                }
            }
        }
        p.check().map_err(|e| e.to_string())?;
        Ok(if two_way { Smoothing::OneEuroTwoWay(p) } else { Smoothing::OneEuro(p) })
    }
}

/// Temporal jitter of `values` (frame-major, `stride` numbers per frame, e.g. a take's weights):
/// the mean over frames `1..n−1` and numbers of `|x[f+1] − 2x[f] + x[f−1]|`. 0 for fewer than
/// three frames.
pub fn jitter(values: &[f32], stride: usize) -> f64 {
    let frames = values.len().checked_div(stride).unwrap_or(0);
    if frames < 3 {
        return 0.0;
    }
    let mut total = 0.0f64;
    for f in 1..frames - 1 {
        let (a, b, c) = (&values[(f - 1) * stride..], &values[f * stride..], &values[(f + 1) * stride..]);
        for i in 0..stride {
            total += (c[i] as f64 - 2.0 * b[i] as f64 + a[i] as f64).abs();
        }
    }
    total / ((frames - 2) * stride) as f64
}

/// Temporal jitter of meshes over frames: the mean over frames `1..n−1` and vertices of the
/// length of the second difference `p[f+1] − 2p[f] + p[f−1]` (rig units per frame²).
pub fn vertex_jitter(frames: &[Vec<[f32; 3]>]) -> f64 {
    if frames.len() < 3 {
        return 0.0;
    }
    let mut total = 0.0f64;
    let mut count = 0usize;
    for w in frames.windows(3) {
        for ((a, b), c) in w[0].iter().zip(&w[1]).zip(&w[2]) {
            let d = |i: usize| c[i] as f64 - 2.0 * b[i] as f64 + a[i] as f64;
            total += (d(0).powi(2) + d(1).powi(2) + d(2).powi(2)).sqrt();
            count += 1;
        }
    }
    total / count.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    const RATE: f64 = 60.0;

    fn low_pass(min_cutoff_hz: f64) -> OneEuro {
        OneEuro { min_cutoff_hz, beta: 0.0, derivative_cutoff_hz: 1.0 }
    }

    /// Amplitude and lag (frames) of `x` over `frames` against `sin(ω f)`: its projection onto
    /// sin and cos.
    fn gain_and_lag(x: &[f32], omega: f64, frames: std::ops::Range<usize>) -> (f64, f64) {
        let (mut s, mut c) = (0.0, 0.0);
        for f in frames.clone() {
            s += x[f] as f64 * (omega * f as f64).sin();
            c += x[f] as f64 * (omega * f as f64).cos();
        }
        let half = frames.len() as f64 / 2.0;
        let (s, c) = (s / half, c / half);
        ((s * s + c * c).sqrt(), -c.atan2(s) / omega)
    }

    /// With β = 0 the filter is the exponential low-pass `y ← y + α (x − y)`: after a unit step
    /// at frame 10 the output at frame `10 + m` is `1 − (1 − α)^(m+1)`, so it crosses one half
    /// after `ceil(ln 0.5 / ln(1 − α)) − 1` frames.
    #[test]
    fn a_step_rises_as_the_exponential_low_pass_computed_by_hand() {
        let filter = low_pass(2.0);
        let alpha = 1.0 / (1.0 + (1.0 / (2.0 * PI * 2.0)) * RATE);
        assert!((OneEuro::alpha(2.0, 1.0 / RATE) - alpha).abs() < 1e-15);
        let mut x: Vec<f32> = (0..100).map(|f| if f < 10 { 0.0 } else { 1.0 }).collect();
        filter.filter(&mut x, RATE);
        assert!(x[..10].iter().all(|&v| v == 0.0), "nothing before the step");
        for m in 0..90 {
            let expected = 1.0 - (1.0 - alpha).powi(m as i32 + 1);
            assert!(
                (x[10 + m] as f64 - expected).abs() < 1e-6,
                "frame {}: {} vs {expected}",
                10 + m,
                x[10 + m]
            );
        }
        let half = (0.5f64.ln() / (1.0 - alpha).ln()).ceil() as usize - 1;
        assert!(x[10 + half] >= 0.5 && x[10 + half - 1] < 0.5, "crosses 0.5 {half} frames after the step");
    }

    /// A sine of frequency ω (radians per frame) through `y[n] = α x[n] + (1 − α) y[n−1]` comes out
    /// (once the start has died away) with gain `α / |1 − (1 − α) e^{−iω}|` and a lag of
    /// `atan2((1 − α) sin ω, 1 − (1 − α) cos ω) / ω` frames.
    #[test]
    fn a_sine_is_attenuated_and_delayed_as_computed_by_hand() {
        let filter = low_pass(1.5);
        let alpha = OneEuro::alpha(1.5, 1.0 / RATE);
        let hz = 3.0;
        let omega = 2.0 * PI * hz / RATE;
        let n = 2000;
        let mut x: Vec<f32> = (0..n).map(|f| (omega * f as f64).sin() as f32).collect();
        filter.filter(&mut x, RATE);
        let (re, im) = (1.0 - (1.0 - alpha) * omega.cos(), (1.0 - alpha) * omega.sin());
        let gain = alpha / (re * re + im * im).sqrt();
        let lag = im.atan2(re) / omega;
        let (measured_gain, measured_lag) = gain_and_lag(&x, omega, 1000..n);
        assert!((measured_gain - gain).abs() < 2e-3, "gain {measured_gain} vs {gain}");
        assert!((measured_lag - lag).abs() < 2e-2, "lag {measured_lag} vs {lag} frames");
        assert!(gain < 0.5 && lag > 1.0, "the test exercises real attenuation ({gain}) and lag ({lag})");
    }

    /// Forward and backward averaged: the response is `(H + H̄) / 2 = Re H` — a sine comes out
    /// in phase, attenuated by `Re H(ω)`, where the causal filter lags (previous test).
    #[test]
    fn two_way_filtering_keeps_a_sine_in_phase_with_gain_re_h() {
        let filter = low_pass(1.5);
        let alpha = OneEuro::alpha(1.5, 1.0 / RATE);
        let omega = 2.0 * PI * 3.0 / RATE;
        let n = 3000;
        let mut x: Vec<f32> = (0..n).map(|f| (omega * f as f64).sin() as f32).collect();
        filter.filter_two_way(&mut x, RATE);
        // H = α / (1 − (1 − α) e^{−iω}); Re H = α (1 − (1 − α) cos ω) / |1 − (1 − α) e^{−iω}|².
        let (re, im) = (1.0 - (1.0 - alpha) * omega.cos(), (1.0 - alpha) * omega.sin());
        let gain = alpha * re / (re * re + im * im);
        // Away from both ends, where each pass has settled.
        let (measured_gain, measured_lag) = gain_and_lag(&x, omega, 1000..2000);
        assert!((measured_gain - gain).abs() < 2e-3, "gain {measured_gain} vs {gain}");
        assert!(measured_lag.abs() < 2e-2, "lag {measured_lag} frames");
        assert!(gain < 0.5, "the test exercises real attenuation ({gain})");
    }

    /// On a symmetric bump the two-way filter's peak stays on the bump's centre frame, where
    /// the causal filter's moves later.
    #[test]
    fn two_way_filtering_does_not_move_a_peak() {
        let bump: Vec<f32> = (0..121).map(|f| (-((f as f32 - 60.0) / 8.0).powi(2)).exp()).collect();
        let peak =
            |x: &[f32]| x.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i).unwrap();
        for filter in [low_pass(2.0), OneEuro::DEFAULT] {
            let (mut causal, mut two_way) = (bump.clone(), bump.clone());
            filter.filter(&mut causal, RATE);
            filter.filter_two_way(&mut two_way, RATE);
            assert_eq!(peak(&two_way), 60, "{filter:?}");
            if filter.beta == 0.0 {
                assert!(peak(&causal) > 62, "the causal peak at {} lags", peak(&causal));
            }
        }
    }

    /// β raises the cutoff with speed: a fast ramp is followed more closely than with β = 0.
    #[test]
    fn beta_cuts_the_lag_on_fast_motion() {
        let ramp: Vec<f32> = (0..60).map(|f| f as f32 / 20.0).collect();
        let lag = |beta: f64| {
            let mut y = ramp.clone();
            OneEuro { min_cutoff_hz: 1.0, beta, derivative_cutoff_hz: 1.0 }.filter(&mut y, RATE);
            (ramp[59] - y[59]) as f64
        };
        assert!(lag(0.0) > 0.4 && lag(1.0) < 0.5 * lag(0.0), "lags {} and {}", lag(0.0), lag(1.0));
    }

    #[test]
    fn jitter_is_the_mean_second_difference() {
        // 0, 1, 0, 1: second differences −2, 2 → mean magnitude 2; a line has none.
        assert_eq!(jitter(&[0.0, 1.0, 0.0, 1.0], 1), 2.0);
        assert_eq!(jitter(&[0.0, 10.0, 1.0, 11.0, 2.0, 12.0], 2), 0.0);
        assert_eq!(jitter(&[1.0, 2.0], 1), 0.0);
        let p = |x: f32| vec![[x, 0.0, 0.0], [0.0, 2.0 * x, 0.0]];
        // Vertex 0: 0, 1, 0 → |−2| = 2; vertex 1: 0, 2, 0 → 4; mean 3.
        assert_eq!(vertex_jitter(&[p(0.0), p(1.0), p(0.0)]), 3.0);
    }

    #[test]
    fn smoothing_parses_and_prints_back() {
        for s in ["off", "causal,min-cutoff=0.5,beta=2,d-cutoff=1", "two-way,min-cutoff=1,beta=20,d-cutoff=1"]
        {
            assert_eq!(s.parse::<Smoothing>().unwrap().to_string(), s);
        }
        assert_eq!("default".parse::<Smoothing>().unwrap(), Smoothing::DEFAULT);
        let Smoothing::OneEuroTwoWay(p) = "beta=3".parse::<Smoothing>().unwrap() else { panic!() };
        assert_eq!(p, OneEuro { beta: 3.0, ..OneEuro::DEFAULT });
        let Smoothing::OneEuro(p) = "beta=3, causal".parse::<Smoothing>().unwrap() else { panic!() };
        assert_eq!(p, OneEuro { beta: 3.0, ..OneEuro::DEFAULT });
        for bad in [
            "",
            "beta",
            "beta=x",
            "gamma=1",
            "min-cutoff=0",
            "beta=-1",
            "min-cutoff=nan",
            "two-way,beta=-1",
            "two way",
        ] {
            assert!(bad.parse::<Smoothing>().is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn smoothing_a_take_filters_each_channel_and_keeps_its_shape() {
        let values: Vec<f32> = (0..40).flat_map(|f| [(f % 2) as f32, 0.25]).collect();
        let take = Animation::new(vec!["a".into(), "b".into()], 30.0, values).unwrap();
        let out = Smoothing::OneEuro(low_pass(1.0)).apply(&take).unwrap();
        assert_eq!((out.channels(), out.frame_count()), (take.channels(), 40));
        assert!(out.values().chunks(2).all(|f| f[1] == 0.25), "a constant channel stays constant");
        assert!(jitter(out.values(), 2) < 0.2 * jitter(take.values(), 2));
        assert_eq!(Smoothing::Off.apply(&take).unwrap(), take);
        let both = Smoothing::OneEuroTwoWay(low_pass(1.0)).apply(&take).unwrap();
        assert!(both.values().chunks(2).all(|f| (f[1] - 0.25).abs() < 1e-7));
        assert!(jitter(both.values(), 2) < 0.2 * jitter(take.values(), 2));
        // The default follows a large fast swing (its cutoff rises with speed) but calms small
        // frame-to-frame noise around a held pose.
        let held: Vec<f32> = (0..120).map(|f| 0.4 + if f % 2 == 0 { 0.01 } else { -0.01 }).collect();
        let held = Animation::new(vec!["a".into()], 60.0, held).unwrap();
        let calmed = Smoothing::DEFAULT.apply(&held).unwrap();
        assert!(jitter(calmed.values(), 1) < 0.25 * jitter(held.values(), 1));
    }

    /// Casiez et al.'s filter as the paper writes it, on one channel: the reference the
    /// take-at-once and frame-at-a-time paths are checked against.
    fn one_euro_by_the_paper(filter: &OneEuro, x: &[f32], rate: f64) -> Vec<f32> {
        let te = 1.0 / rate;
        let smoothing = |cutoff: f64| {
            let r = 2.0 * PI * cutoff * te;
            r / (r + 1.0)
        };
        let mut out = vec![x[0]];
        let (mut x_hat, mut dx_hat) = (x[0] as f64, 0.0);
        for &sample in &x[1..] {
            let dx = (sample as f64 - x_hat) * rate;
            dx_hat = dx_hat + smoothing(filter.derivative_cutoff_hz) * (dx - dx_hat);
            let cutoff = filter.min_cutoff_hz + filter.beta * dx_hat.abs();
            x_hat = x_hat + smoothing(cutoff) * (sample as f64 - x_hat);
            out.push(x_hat as f32);
        }
        out
    }

    #[test]
    fn the_causal_filter_take_at_once_and_frame_by_frame_is_the_papers() {
        let (frames, channels) = (240, 3);
        let values: Vec<f32> = (0..frames * channels)
            .map(|i| {
                let (f, c) = ((i / channels) as f64, i % channels);
                let step = if f > 100.0 { 0.8 } else { 0.1 };
                (step + 0.05 * ((f * 1.7 + c as f64).sin()) + 0.02 * ((f * 13.1).cos())) as f32
            })
            .collect();
        let take = Animation::new(vec!["a".into(), "b".into(), "c".into()], 60.0, values.clone()).unwrap();
        let smoothing = Smoothing::OneEuro(OneEuro::DEFAULT);
        let at_once = smoothing.apply(&take).unwrap();
        let mut stream = smoothing.stream().unwrap();
        let mut by_frame = Vec::new();
        for f in 0..frames {
            let mut frame = take.frame(f).to_vec();
            stream.push(&mut frame, 1.0 / 60.0);
            by_frame.extend(frame);
        }
        assert_eq!(by_frame, at_once.values(), "frame by frame must be the take at once, exactly");
        let mut compared = 0;
        for c in 0..channels {
            let channel: Vec<f32> = (0..frames).map(|f| values[f * channels + c]).collect();
            let reference = one_euro_by_the_paper(&OneEuro::DEFAULT, &channel, 60.0);
            for (f, want) in reference.iter().enumerate() {
                let got = at_once.frame(f)[c];
                assert!((got - want).abs() < 1e-6, "channel {c} frame {f}: {got} vs {want}");
                compared += 1;
            }
        }
        assert_eq!(compared, frames * channels);
        // The filter did something: the step at frame 100 is followed with a lag.
        assert!((at_once.frame(101)[0] - values[101 * channels]).abs() > 0.01);
        assert!(Smoothing::DEFAULT.stream().unwrap_err().to_string().contains("cannot run live"));
        let mut off = Smoothing::Off.stream().unwrap();
        let mut frame = vec![0.3, 0.7];
        off.push(&mut frame, 1.0 / 60.0);
        assert_eq!(frame, [0.3, 0.7]);
    }
}
