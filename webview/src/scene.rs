//! What the page shows: [`Scene`] (the heads, each a rig's mesh and shapes, [`Head`]), and what
//! moves them: [`Frame`] (one live frame) or [`Take`] (a whole recorded take).
//!
//! The page receives each head as one binary blob ([`Head::encode`]) and each frame as JSON
//! ([`Frame::to_json`]); both are checked against the scene before they are sent, so a page
//! never sees weights of a rig other than the one it draws.

use crate::ViewError;
use blendshape::Rig;
use serde::Serialize;

/// The head and eye angles a frame may carry (radians; Live Link Face's order: head yaw, pitch,
/// roll, left eye yaw, pitch, roll, right eye yaw, pitch, roll).
pub type Angles = [f32; 9];

/// First bytes of a head's blob, with the layout's version.
pub const HEAD_MAGIC: &[u8; 4] = b"FRH1";

/// One head the page draws: a rig's neutral mesh and its shapes, under a label.
#[derive(Debug, Clone)]
pub struct Head {
    /// What the page writes above it (`source`, `ours`, `ground truth`…).
    pub label: String,
    /// The rig's name.
    pub rig: String,
    shape_names: Vec<String>,
    blob: Vec<u8>,
}

impl Head {
    /// `rig`'s mesh and shapes, labelled `label`.
    pub fn new(label: impl Into<String>, rig: &Rig) -> Head {
        let mut blob = Vec::new();
        let put = |blob: &mut Vec<u8>, v: u32| blob.extend_from_slice(&v.to_le_bytes());
        blob.extend_from_slice(HEAD_MAGIC);
        put(&mut blob, rig.vertex_count() as u32);
        put(&mut blob, rig.triangles().len() as u32);
        put(&mut blob, rig.shape_count() as u32);
        for p in rig.neutral() {
            for c in p {
                blob.extend_from_slice(&c.to_le_bytes());
            }
        }
        for t in rig.triangles() {
            for &i in t {
                put(&mut blob, i);
            }
        }
        // Shapes sparse: most move a small part of the face.
        for shape in rig.shapes() {
            let moved: Vec<(u32, [f32; 3])> = shape
                .delta
                .to_dense(rig.vertex_count())
                .into_iter()
                .enumerate()
                .filter(|(_, d)| *d != [0.0; 3])
                .map(|(i, d)| (i as u32, d))
                .collect();
            put(&mut blob, moved.len() as u32);
            for (i, _) in &moved {
                put(&mut blob, *i);
            }
            for (_, d) in &moved {
                for c in d {
                    blob.extend_from_slice(&c.to_le_bytes());
                }
            }
        }
        Head {
            label: label.into(),
            rig: rig.name().to_string(),
            shape_names: rig.shape_names().map(str::to_string).collect(),
            blob,
        }
    }

    /// The shapes' names, in the order a frame's weights for this head come.
    pub fn shape_names(&self) -> &[String] {
        &self.shape_names
    }

    /// The head as the page reads it: [`HEAD_MAGIC`], then little-endian `u32` vertex,
    /// triangle and shape counts, `f32` neutral positions (xyz per vertex), `u32` triangle
    /// corners, and per shape a `u32` count of moved vertices, their `u32` indices and their
    /// `f32` offsets (xyz each).
    pub fn encode(&self) -> &[u8] {
        &self.blob
    }
}

/// What the page shows: the heads side by side.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The page's title.
    pub title: String,
    /// The heads, left to right.
    pub heads: Vec<Head>,
    /// The head whose channels' curves the page draws (an index into `heads`).
    pub plotted: usize,
}

impl Scene {
    /// Checks that `weights` has one row per head and one weight per shape of each, all
    /// finite.
    pub fn check_weights(&self, weights: &[Vec<f32>]) -> Result<(), ViewError> {
        if weights.len() != self.heads.len() {
            return Err(ViewError::HeadCount { expected: self.heads.len(), got: weights.len() });
        }
        for (head, w) in self.heads.iter().zip(weights) {
            if w.len() != head.shape_names.len() {
                return Err(ViewError::WeightCount {
                    head: head.label.clone(),
                    expected: head.shape_names.len(),
                    got: w.len(),
                });
            }
            if let Some(i) = w.iter().position(|v| !v.is_finite()) {
                return Err(ViewError::NotFinite {
                    head: head.label.clone(),
                    channel: head.shape_names[i].clone(),
                });
            }
        }
        Ok(())
    }

    /// `scene.json`: the title, the heads (label, rig, shape names, where the mesh is) and the
    /// playback (live, or a take's frame rate and layout).
    pub(crate) fn to_json(&self, take: Option<&Take>) -> String {
        #[derive(Serialize)]
        struct HeadJson<'a> {
            label: &'a str,
            rig: &'a str,
            shapes: &'a [String],
            mesh: String,
        }
        #[derive(Serialize)]
        struct TakeJson {
            fps: f32,
            frames: usize,
            angles: bool,
            url: &'static str,
        }
        #[derive(Serialize)]
        struct SceneJson<'a> {
            title: &'a str,
            heads: Vec<HeadJson<'a>>,
            plotted: usize,
            live: bool,
            take: Option<TakeJson>,
        }
        let json = SceneJson {
            title: &self.title,
            heads: self
                .heads
                .iter()
                .enumerate()
                .map(|(i, h)| HeadJson {
                    label: &h.label,
                    rig: &h.rig,
                    shapes: &h.shape_names,
                    mesh: format!("/head/{i}"),
                })
                .collect(),
            plotted: self.plotted,
            live: take.is_none(),
            take: take.map(|t| TakeJson {
                fps: t.fps,
                frames: t.frame_count,
                angles: t.angles.is_some(),
                url: "/take.bin",
            }),
        };
        serde_json::to_string(&json).expect("a scene serialises")
    }
}

/// A recorded take for the page to play: per head, every frame's weights.
#[derive(Debug, Clone)]
pub struct Take {
    /// Frames per second.
    pub fps: f32,
    frame_count: usize,
    /// Per head: frames × that head's shapes, frame-major.
    weights: Vec<Vec<f32>>,
    angles: Option<Vec<Angles>>,
}

impl Take {
    /// A take of `frame_count` frames at `fps` for `scene`: `weights[h]` holds head `h`'s
    /// weights frame by frame; `angles`, if given, one entry per frame.
    pub fn new(
        scene: &Scene,
        fps: f32,
        frame_count: usize,
        weights: Vec<Vec<f32>>,
        angles: Option<Vec<Angles>>,
    ) -> Result<Take, ViewError> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(ViewError::FrameRate(fps));
        }
        if weights.len() != scene.heads.len() {
            return Err(ViewError::HeadCount { expected: scene.heads.len(), got: weights.len() });
        }
        for (head, w) in scene.heads.iter().zip(&weights) {
            let expected = head.shape_names.len() * frame_count;
            if w.len() != expected {
                return Err(ViewError::WeightCount { head: head.label.clone(), expected, got: w.len() });
            }
            if let Some(i) = w.iter().position(|v| !v.is_finite()) {
                let channel = head.shape_names[i % head.shape_names.len().max(1)].clone();
                return Err(ViewError::NotFinite { head: head.label.clone(), channel });
            }
        }
        if let Some(a) = &angles {
            if a.len() != frame_count {
                return Err(ViewError::AngleCount { expected: frame_count, got: a.len() });
            }
        }
        Ok(Take { fps, frame_count, weights, angles })
    }

    /// Frames in the take.
    pub fn frame_count(&self) -> usize {
        self.frame_count
    }

    /// `take.bin`: little-endian `f32`, frame by frame: each head's weights in turn, then the
    /// nine angles when the take has them.
    pub(crate) fn encode(&self) -> Vec<u8> {
        let mut out = Vec::new();
        for f in 0..self.frame_count {
            for w in &self.weights {
                let n = w.len() / self.frame_count.max(1);
                for v in &w[f * n..(f + 1) * n] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
            if let Some(a) = &self.angles {
                for v in &a[f] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        out
    }
}

/// One live frame: every head's weights, the angles, and a status line for the page.
#[derive(Debug, Clone, Serialize)]
pub struct Frame {
    /// Counts frames from 0.
    pub index: u64,
    /// Seconds since the stream began.
    pub time_s: f64,
    /// Per head (the scene's order), one weight per shape.
    pub weights: Vec<Vec<f32>>,
    /// The head and eye angles, when the input carried them.
    pub angles: Option<Angles>,
    /// What the page prints under the heads (packets in, dropped, latency).
    pub status: String,
}

impl Frame {
    /// The frame as the WebSocket message the page reads.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a checked frame serialises")
    }
}
