//! [`Animation`]: named channels × frames of weights at a frame rate, read and written as Live
//! Link Face CSV or JSON.

use crate::error::{AnimationError, Location};
use crate::names::ChannelMap;
use crate::rig::{Rig, WeightPolicy};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The head and eye rotation channels of a Live Link Face take, in the order Live Link writes
/// them (after the blendshapes). Retargeting passes them through unchanged.
pub const LIVE_LINK_ROTATIONS: [&str; 9] = [
    "HeadYaw",
    "HeadPitch",
    "HeadRoll",
    "LeftEyeYaw",
    "LeftEyePitch",
    "LeftEyeRoll",
    "RightEyeYaw",
    "RightEyePitch",
    "RightEyeRoll",
];

/// Frames of channel values. Values are stored frame-major: `values[f * channels + c]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Animation {
    channels: Vec<String>,
    frame_rate: f32,
    values: Vec<f32>,
    timecodes: Option<Vec<String>>,
}

#[derive(Serialize, Deserialize)]
struct AnimationJson {
    frame_rate: f32,
    channels: Vec<String>,
    frames: Vec<Vec<f32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    timecodes: Option<Vec<String>>,
}

/// [`AnimationJson`] as written, borrowing the animation.
#[derive(Serialize)]
struct AnimationJsonView<'a> {
    frame_rate: f32,
    channels: &'a [String],
    frames: FramesView<'a>,
    #[serde(skip_serializing_if = "Option::is_none")]
    timecodes: Option<&'a Vec<String>>,
}

/// Frame-major values serialised as a list of frames.
struct FramesView<'a> {
    values: &'a [f32],
    width: usize,
}

impl Serialize for FramesView<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        let frames = self.values.len().checked_div(self.width).unwrap_or(0);
        let mut seq = serializer.serialize_seq(Some(frames))?;
        for frame in self.values.chunks(self.width.max(1)).take(frames) {
            seq.serialize_element(frame)?;
        }
        seq.end()
    }
}

impl Animation {
    /// Builds an animation; `values` is `frames × channels.len()`, all finite, names unique.
    pub fn new(channels: Vec<String>, frame_rate: f32, values: Vec<f32>) -> Result<Self, AnimationError> {
        if !(frame_rate.is_finite() && frame_rate > 0.0) {
            return Err(AnimationError::Invalid(format!("frame rate must be positive, got {frame_rate}")));
        }
        if channels.is_empty() {
            return Err(AnimationError::Invalid("an animation needs at least one channel".into()));
        }
        if let Some(i) = channels.iter().position(String::is_empty) {
            return Err(AnimationError::Invalid(format!("channel {i} has an empty name")));
        }
        if values.len() % channels.len() != 0 {
            return Err(AnimationError::Invalid(format!(
                "{} values is not a whole number of frames of {} channels",
                values.len(),
                channels.len()
            )));
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(dup) = channels.iter().find(|c| !seen.insert(c.as_str())) {
            return Err(AnimationError::Invalid(format!("duplicate channel `{dup}`")));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(AnimationError::Invalid(format!(
                "frame {}, channel `{}`: value is not finite ({})",
                i / channels.len(),
                channels[i % channels.len()],
                values[i]
            )));
        }
        Ok(Self { channels, frame_rate, values, timecodes: None })
    }

    /// Channel names.
    pub fn channels(&self) -> &[String] {
        &self.channels
    }
    /// Frames per second.
    pub fn frame_rate(&self) -> f32 {
        self.frame_rate
    }
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.values.len() / self.channels.len()
    }
    /// The values of frame `f`, one per channel.
    pub fn frame(&self, f: usize) -> &[f32] {
        let c = self.channels.len();
        &self.values[f * c..(f + 1) * c]
    }
    /// All values, frame-major.
    pub fn values(&self) -> &[f32] {
        &self.values
    }
    /// Timecodes read from a capture, if any.
    pub fn timecodes(&self) -> Option<&[String]> {
        self.timecodes.as_deref()
    }

    /// Keeps timecodes read from a file unless they are exactly the ones [`timecode`] makes from
    /// the frame rate (what the writers put where there are none), so an animation reads back
    /// equal whichever way it was written.
    fn set_timecodes(&mut self, timecodes: Option<Vec<String>>) {
        let generated = |t: &[String]| t.iter().enumerate().all(|(f, t)| *t == timecode(f, self.frame_rate));
        self.timecodes = timecodes.filter(|t| !generated(t));
    }
    /// The same channels, frame rate and timecodes with other `values` (same length, finite).
    pub fn with_values(&self, values: Vec<f32>) -> Result<Animation, AnimationError> {
        if values.len() != self.values.len() {
            return Err(AnimationError::Invalid(format!(
                "{} values for an animation of {} frames × {} channels",
                values.len(),
                self.frame_count(),
                self.channels.len()
            )));
        }
        let mut out = Animation::new(self.channels.clone(), self.frame_rate, values)?;
        out.timecodes = self.timecodes.clone();
        Ok(out)
    }

    /// An animation of the same frames (same frame rate and timecodes) on other `channels`, with
    /// `values` (`frames × channels.len()`).
    pub fn with_channels(
        &self,
        channels: Vec<String>,
        values: Vec<f32>,
    ) -> Result<Animation, AnimationError> {
        if values.len() != self.frame_count() * channels.len() {
            return Err(AnimationError::Invalid(format!(
                "{} values for {} frames × {} channels",
                values.len(),
                self.frame_count(),
                channels.len()
            )));
        }
        let mut out = Animation::new(channels, self.frame_rate, values)?;
        out.timecodes = self.timecodes.clone();
        Ok(out)
    }

    /// The take's head and eye rotation channels ([`LIVE_LINK_ROTATIONS`], matched without
    /// regard to case), in the take's order; `None` if it has none.
    pub fn rotations(&self) -> Option<Animation> {
        let picked: Vec<usize> = (0..self.channels.len())
            .filter(|&c| LIVE_LINK_ROTATIONS.iter().any(|r| r.eq_ignore_ascii_case(&self.channels[c])))
            .collect();
        if picked.is_empty() {
            return None;
        }
        let values = (0..self.frame_count()).flat_map(|f| picked.iter().map(move |&c| (f, c)));
        let values = values.map(|(f, c)| self.frame(f)[c]).collect();
        let channels = picked.iter().map(|&c| self.channels[c].clone()).collect();
        self.with_channels(channels, values).ok()
    }

    /// This animation's channels followed by `other`'s, frame by frame (same frame count; no
    /// channel name in both). Timecodes are this animation's.
    pub fn appended(&self, other: &Animation) -> Result<Animation, AnimationError> {
        if other.frame_count() != self.frame_count() {
            return Err(AnimationError::Invalid(format!(
                "cannot append {} frames of {} to {} frames",
                other.frame_count(),
                other.channels.join(", "),
                self.frame_count()
            )));
        }
        let channels: Vec<String> = self.channels.iter().chain(&other.channels).cloned().collect();
        let values =
            (0..self.frame_count()).flat_map(|f| self.frame(f).iter().chain(other.frame(f)).copied());
        self.with_channels(channels, values.collect())
    }

    /// This animation with `take`'s head and eye rotations ([`Animation::rotations`]) appended,
    /// those it does not already have, values unchanged: what retargeting passes through.
    pub fn with_rotations_of(&self, take: &Animation) -> Result<Animation, AnimationError> {
        let Some(rotations) = take.rotations() else { return Ok(self.clone()) };
        let missing: Vec<usize> = (0..rotations.channels.len())
            .filter(|&c| self.channel_index(&rotations.channels[c]).is_none())
            .collect();
        let values = (0..rotations.frame_count())
            .flat_map(|f| missing.iter().map(move |&c| (f, c)))
            .map(|(f, c)| rotations.frame(f)[c])
            .collect();
        let channels = missing.iter().map(|&c| rotations.channels[c].clone()).collect::<Vec<_>>();
        if channels.is_empty() {
            return Ok(self.clone());
        }
        self.appended(&rotations.with_channels(channels, values)?)
    }

    /// Index of the channel called exactly `name`.
    pub fn channel_index(&self, name: &str) -> Option<usize> {
        self.channels.iter().position(|c| c == name)
    }

    /// Reads the Live Link Face CSV layout: `Timecode,BlendShapeCount,<channels…>` then one row
    /// per frame. The `Timecode` and `BlendShapeCount` columns are optional; the file carries no
    /// frame rate, so it is given.
    pub fn read_csv(path: &Path, frame_rate: f32) -> Result<Self, AnimationError> {
        let text = crate::fsutil::read_text(path)
            .map_err(|source| AnimationError::Io { at: Location::file(path), source })?;
        Self::parse_csv(&text, path, frame_rate)
    }

    /// Parses CSV text (RFC 4180: a field in double quotes may hold commas, line breaks and
    /// doubled quotes; unquoted fields are trimmed); `path` names the source in errors.
    pub fn parse_csv(text: &str, path: &Path, frame_rate: f32) -> Result<Self, AnimationError> {
        // Records are handled as they are read: memory follows the frames kept, not the lines
        // or fields a file holds (blank lines and runs of commas cost nothing).
        let mut header: Option<(Vec<String>, usize, bool)> = None;
        let mut values = Vec::new();
        let mut timecodes = Vec::new();
        csv_records(text, path, |line, record| {
            if record.len() == 1 && record[0].is_empty() {
                return Ok(());
            }
            let Some((channels, first_channel, has_timecode)) = &header else {
                header = Some(csv_header(record, path)?);
                return Ok(());
            };
            let at = || Location::line(path, line);
            if record.len() != first_channel + channels.len() {
                return Err(AnimationError::RowWidth {
                    at: at(),
                    found: record.len(),
                    expected: first_channel + channels.len(),
                });
            }
            if *has_timecode {
                timecodes.push(record[0].clone());
            }
            for (text, channel) in record[*first_channel..].iter().zip(channels) {
                let value: f32 = text.parse().map_err(|_| AnimationError::BadNumber {
                    at: at(),
                    channel: channel.clone(),
                    text: text.to_string(),
                })?;
                if !value.is_finite() {
                    return Err(AnimationError::NonFinite { at: at(), channel: channel.clone(), value });
                }
                values.push(value);
            }
            Ok(())
        })?;
        let Some((channels, _, has_timecode)) = header else {
            return Err(AnimationError::Parse {
                at: Location::file(path),
                message: "empty file: expected a header line".into(),
            });
        };
        let mut animation = Self::new(channels, frame_rate, values)?;
        animation.set_timecodes(has_timecode.then_some(timecodes));
        Ok(animation)
    }

    /// Live Link Face CSV text. Values are written in the shortest form that reads back to the
    /// same `f32`, so write → read is exact. Missing timecodes are made from the frame rate.
    /// Channel names and timecodes are quoted where RFC 4180 needs it (commas, quotes, line
    /// breaks) and where the reader would otherwise trim or drop them.
    pub fn to_csv(&self) -> String {
        let mut out = Vec::new();
        self.csv_to(&mut out).expect("writing to memory");
        String::from_utf8(out).expect("CSV of UTF-8 names is UTF-8")
    }

    /// [`Animation::to_csv`] into `out`, a row at a time.
    fn csv_to(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        let mut line = String::from("Timecode,BlendShapeCount");
        for c in &self.channels {
            line.push(',');
            push_csv_field(&mut line, c);
        }
        line.push('\n');
        out.write_all(line.as_bytes())?;
        for f in 0..self.frame_count() {
            line.clear();
            match &self.timecodes {
                Some(t) => push_csv_field(&mut line, &t[f]),
                None => line.push_str(&timecode(f, self.frame_rate)),
            }
            line.push_str(&format!(",{}", self.channels.len()));
            for v in self.frame(f) {
                line.push_str(&format!(",{v}"));
            }
            line.push('\n');
            out.write_all(line.as_bytes())?;
        }
        Ok(())
    }

    /// Writes [`Animation::to_csv`] atomically, streamed (memory does not grow with the take).
    pub fn write_csv(&self, path: &Path) -> Result<(), AnimationError> {
        self.write_streamed(path, |out| self.csv_to(out))
    }

    /// Writes through `write` into an atomic file at `path`.
    fn write_streamed(
        &self,
        path: &Path,
        write: impl FnOnce(&mut std::io::BufWriter<&mut atomicfile::AtomicFile>) -> std::io::Result<()>,
    ) -> Result<(), AnimationError> {
        let io = |source| AnimationError::Io { at: Location::file(path), source };
        let mut file = atomicfile::AtomicFile::create(path).map_err(io)?;
        {
            let mut out = std::io::BufWriter::new(&mut file);
            write(&mut out).map_err(io)?;
            std::io::Write::flush(&mut out).map_err(io)?;
        }
        file.commit().map_err(io)
    }

    /// The JSON form, borrowing the animation's values.
    fn json_view(&self) -> AnimationJsonView<'_> {
        AnimationJsonView {
            frame_rate: self.frame_rate,
            channels: &self.channels,
            frames: FramesView { values: &self.values, width: self.channels.len() },
            timecodes: self.timecodes.as_ref(),
        }
    }

    /// JSON text: `{"frame_rate", "channels", "frames": [[…], …], "timecodes"?}`.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(&self.json_view()).expect("animation JSON serialises")
    }

    /// Writes [`Animation::to_json`] atomically, streamed.
    pub fn write_json(&self, path: &Path) -> Result<(), AnimationError> {
        self.write_streamed(path, |out| {
            serde_json::to_writer_pretty(out, &self.json_view()).map_err(std::io::Error::other)
        })
    }

    /// Parses JSON text; `path` names the source in errors.
    pub fn parse_json(text: &str, path: &Path) -> Result<Self, AnimationError> {
        let json: AnimationJson = serde_json::from_str(text).map_err(|e| AnimationError::Parse {
            at: Location::line(path, e.line()),
            message: e.to_string(),
        })?;
        let width = json.channels.len();
        let mut values = Vec::with_capacity(json.frames.len() * width);
        for (f, frame) in json.frames.iter().enumerate() {
            if frame.len() != width {
                return Err(AnimationError::Invalid(format!(
                    "{}: frame {f} has {} values for {width} channels",
                    path.display(),
                    frame.len()
                )));
            }
            values.extend_from_slice(frame);
        }
        let mut animation = Self::new(json.channels, json.frame_rate, values)
            .map_err(|e| AnimationError::Invalid(format!("{}: {e}", path.display())))?;
        if let Some(t) = json.timecodes {
            if t.len() != animation.frame_count() {
                return Err(AnimationError::Invalid(format!(
                    "{}: timecodes and frames differ in count",
                    path.display()
                )));
            }
            animation.set_timecodes(Some(t));
        }
        Ok(animation)
    }

    /// Reads an animation as JSON.
    pub fn read_json(path: &Path) -> Result<Self, AnimationError> {
        let text = crate::fsutil::read_text(path)
            .map_err(|source| AnimationError::Io { at: Location::file(path), source })?;
        Self::parse_json(&text, path)
    }

    /// Reads CSV or JSON by extension (`.json` is JSON, anything else the Live Link CSV layout).
    pub fn read(path: &Path, csv_frame_rate: f32) -> Result<Self, AnimationError> {
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")) {
            Self::read_json(path)
        } else {
            Self::read_csv(path, csv_frame_rate)
        }
    }

    /// Writes CSV or JSON by extension.
    pub fn write(&self, path: &Path) -> Result<(), AnimationError> {
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")) {
            self.write_json(path)
        } else {
            self.write_csv(path)
        }
    }

    /// Maps every frame through `map` onto `rig`'s shapes, checking each mapped weight against
    /// `range` under `policy`. Errors name the frame and the shape.
    pub fn map_to_rig(
        &self,
        map: &ChannelMap,
        rig: &Rig,
        range: (f32, f32),
        policy: WeightPolicy,
    ) -> Result<Animation, AnimationError> {
        if map.source_count() != self.channels.len() || map.target_count() != rig.shape_count() {
            return Err(AnimationError::Invalid(format!(
                "channel map is {}→{} but the animation has {} channels and the rig {} shapes",
                map.source_count(),
                map.target_count(),
                self.channels.len(),
                rig.shape_count()
            )));
        }
        let k = rig.shape_count();
        let mut values = vec![0.0; self.frame_count() * k];
        for (f, out) in values.chunks_mut(k.max(1)).enumerate().take(self.frame_count()) {
            map.apply(self.frame(f), out);
            let checked = rig
                .check_weights(out, range, policy)
                .map_err(|e| AnimationError::Invalid(format!("frame {f}: {e}")))?;
            out.copy_from_slice(&checked);
        }
        let mut animation =
            Animation::new(rig.shape_names().map(str::to_string).collect(), self.frame_rate, values)?;
        animation.timecodes = self.timecodes.clone();
        Ok(animation)
    }
}

/// `field` as a CSV field: as it is when the reader gives it back unchanged, else in double
/// quotes with its quotes doubled.
fn push_csv_field(out: &mut String, field: &str) {
    let plain = !field.is_empty()
        && field.trim() == field
        && !field.contains([',', '"', '\n', '\r'])
        && !field.starts_with('\u{feff}');
    if plain {
        out.push_str(field);
    } else {
        out.push('"');
        out.push_str(&field.replace('"', "\"\""));
        out.push('"');
    }
}

/// The records of CSV `text` (RFC 4180), each with the 1-based line it starts on. Unquoted
/// fields are trimmed; a quoted field is kept exactly (`""` is one quote); text between a
/// closing quote and the next comma, or an unclosed quote, is an error naming the line.
/// The most fields one CSV record may have (a take with more channels than this is not a take).
pub const MAX_CSV_FIELDS: usize = 1 << 16;

/// The header record: its channels, the column of the first, and whether it has a timecode.
fn csv_header(header: Vec<String>, path: &Path) -> Result<(Vec<String>, usize, bool), AnimationError> {
    let has_timecode = header.first().is_some_and(|h| h.eq_ignore_ascii_case("timecode"));
    let first_channel = has_timecode as usize
        + header.get(has_timecode as usize).is_some_and(|h| h.eq_ignore_ascii_case("blendshapecount"))
            as usize;
    let channels: Vec<String> = header.into_iter().skip(first_channel).collect();
    if channels.is_empty() || channels.iter().any(|c| c.is_empty()) {
        return Err(AnimationError::Parse {
            at: Location::line(path, 1),
            message: "header names no channel (or has an empty column name)".into(),
        });
    }
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = channels.iter().find(|c| !seen.insert(c.as_str())) {
        return Err(AnimationError::DuplicateChannel { at: Location::line(path, 1), channel: dup.clone() });
    }
    Ok((channels, first_channel, has_timecode))
}

/// Calls `each` with every record of `text` (its first line and its fields) as it is read.
fn csv_records(
    text: &str,
    path: &Path,
    mut each: impl FnMut(usize, Vec<String>) -> Result<(), AnimationError>,
) -> Result<(), AnimationError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let (mut record, mut field) = (Vec::new(), String::new());
    let (mut line, mut start_line) = (1usize, 1usize);
    let mut quoted = false; // the current field was quoted (and its quotes are closed)
    let mut chars = text.chars().peekable();
    let bad = |line: usize, message: &str| AnimationError::Parse {
        at: Location::line(path, line),
        message: message.into(),
    };
    while let Some(c) = chars.next() {
        match c {
            '"' if field.trim().is_empty() && !quoted => {
                field.clear();
                let open_line = line;
                loop {
                    match chars.next() {
                        Some('"') if chars.peek() == Some(&'"') => {
                            chars.next();
                            field.push('"');
                        }
                        Some('"') => break,
                        Some(ch) => {
                            line += (ch == '\n') as usize;
                            field.push(ch);
                        }
                        None => return Err(bad(open_line, "a quoted field is never closed")),
                    }
                }
                quoted = true;
            }
            ',' => {
                if record.len() + 1 >= MAX_CSV_FIELDS {
                    return Err(bad(start_line, &format!("more than {MAX_CSV_FIELDS} fields in one record")));
                }
                record.push(if quoted { std::mem::take(&mut field) } else { field.trim().to_string() });
                field.clear();
                quoted = false;
            }
            '\n' | '\r' => {
                if c == '\r' && chars.peek() == Some(&'\n') {
                    chars.next();
                }
                record.push(if quoted { std::mem::take(&mut field) } else { field.trim().to_string() });
                each(start_line, std::mem::take(&mut record))?;
                field.clear();
                quoted = false;
                line += 1;
                start_line = line;
            }
            c if quoted && !c.is_whitespace() => {
                return Err(bad(line, "text after a closing quote (a quote inside a field is written \"\")"))
            }
            _ if quoted => {}
            c => field.push(c),
        }
    }
    if quoted || !field.is_empty() || !record.is_empty() {
        record.push(if quoted { field } else { field.trim().to_string() });
        each(start_line, record)?;
    }
    Ok(())
}

/// `HH:MM:SS:FF.mmm` for frame `f` at `rate` frames per second.
pub fn timecode(f: usize, rate: f32) -> String {
    let seconds = f as f64 / rate as f64;
    let whole = seconds.floor() as u64;
    let frame = ((seconds - whole as f64) * rate as f64).round() as u64;
    format!("{:02}:{:02}:{:02}:{:02}.000", whole / 3600, (whole / 60) % 60, whole % 60, frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_are_picked_out_and_appended_back_exactly() {
        let channels: Vec<String> =
            ["JawOpen", "HeadYaw", "headpitch", "EyeBlinkLeft", "RightEyeRoll"].map(String::from).to_vec();
        let values: Vec<f32> = (0..15).map(|i| (i as f32 * 0.123_456_79).sin()).collect();
        let mut take = Animation::new(channels, 60.0, values).unwrap();
        take.timecodes = Some((0..3).map(|f| format!("01:02:03:{f:02}.500")).collect());
        let rotations = take.rotations().unwrap();
        assert_eq!(rotations.channels(), ["HeadYaw", "headpitch", "RightEyeRoll"]);
        for f in 0..3 {
            assert_eq!(rotations.frame(f), [take.frame(f)[1], take.frame(f)[2], take.frame(f)[4]]);
        }
        let shapes = take.with_channels(vec!["jaw".into()], vec![0.5, 0.25, 0.0]).unwrap();
        let out = shapes.appended(&rotations).unwrap();
        assert_eq!(out.channels(), ["jaw", "HeadYaw", "headpitch", "RightEyeRoll"]);
        assert_eq!(out.timecodes(), take.timecodes());
        let back = Animation::parse_csv(&out.to_csv(), Path::new("out.csv"), 60.0).unwrap();
        assert_eq!(back.rotations().unwrap(), rotations, "bit-exact through CSV");
        assert!(shapes.rotations().is_none());
        assert_eq!(shapes.with_rotations_of(&take).unwrap(), out);
        assert_eq!(out.with_rotations_of(&take).unwrap(), out, "rotations it has stay once");
        assert_eq!(shapes.with_rotations_of(&shapes).unwrap(), shapes, "a take without rotations");
        assert!(out.appended(&rotations).is_err(), "duplicate names");
        let short = Animation::new(vec!["x".into()], 60.0, vec![0.0]).unwrap();
        assert!(out.appended(&short).is_err(), "frame counts differ");
    }

    #[test]
    fn csv_errors_name_line_and_channel() {
        let p = Path::new("take.csv");
        let head = "Timecode,BlendShapeCount,EyeBlinkLeft,JawOpen\n";
        let err = Animation::parse_csv(&format!("{head}00:00:00:00.000,2,0.1\n"), p, 60.0).unwrap_err();
        assert!(matches!(err, AnimationError::RowWidth { found: 3, expected: 4, .. }), "{err}");
        assert!(err.to_string().starts_with("take.csv:2"));
        let err = Animation::parse_csv(&format!("{head}t,2,0.1,0.2\nt,2,0.1,abc\n"), p, 60.0).unwrap_err();
        assert!(err.to_string().contains("take.csv:3") && err.to_string().contains("JawOpen"), "{err}");
        let err = Animation::parse_csv(&format!("{head}t,2,NaN,0.2\n"), p, 60.0).unwrap_err();
        assert!(matches!(err, AnimationError::NonFinite { .. }), "{err}");
        let err = Animation::parse_csv("Timecode,A,A\nt,1,2\n", p, 60.0).unwrap_err();
        assert!(matches!(err, AnimationError::DuplicateChannel { .. }));
        assert!(Animation::parse_csv("", p, 60.0).is_err());
    }

    #[test]
    fn json_round_trip_and_errors() {
        let a = Animation::new(vec!["a".into(), "b".into()], 30.0, vec![0.1, 0.2, 1.0 / 3.0, -0.0]).unwrap();
        let back = Animation::parse_json(&a.to_json(), Path::new("a.json")).unwrap();
        assert_eq!(a, back);
        let err = Animation::parse_json(
            r#"{"frame_rate":30,"channels":["a"],"frames":[[1,2]]}"#,
            Path::new("x.json"),
        );
        assert!(err.unwrap_err().to_string().contains("frame 0 has 2 values"));
    }

    #[test]
    fn timecodes() {
        assert_eq!(timecode(0, 60.0), "00:00:00:00.000");
        assert_eq!(timecode(61, 60.0), "00:00:01:01.000");
        assert_eq!(timecode(3600 * 30 + 5, 30.0), "01:00:00:05.000");
    }
}
