//! Built-in procedural faces for the demo and for tests that must not need `../shared`.
//!
//! Each face is a structured grid lifted onto a height field (forehead, brow ridge, eye sockets
//! and lids, nose, cheeks, lips, chin) with real openings: the eye rows and the mouth row are cut
//! (their vertices duplicated between an upper and a lower copy), eyeballs with a cornea bulge
//! and a pupil dent sit behind the eye openings. Expressions are smooth displacement fields
//! defined on the face, not on the mesh, so they mean the same thing on every grid:
//! lids that slide over the eyeball and close, a jaw that rotates open about a hinge, lips that
//! smile, pucker and roll, brows that lift.
//!
//! The fields are *components* named as ICT-FaceKit names ARKit's shapes (`eyeBlink_L`, …,
//! `browInnerUp_L`/`_R` and `cheekPuff_L`/`_R` split). A rig's shape is a sum of components,
//! which gives exact ground truth between rigs ([`ground_truth_map`]):
//!
//! | rig | shapes | grid | look |
//! |---|---|---|---|
//! | `ada` | 51 ARKit names (`eyeBlinkLeft` …; no tongue) | 61 × 73, `/` diagonals | average face |
//! | `ben` | 20 merged left/right shapes (`eyeBlink`, `eyeLookLeft`, …) | 35 × 41, alternating diagonals | wide face, big nose, wide mouth |
//! | `cleo` | 31 MakeHuman-style names (`eye-left-closure`, `mouth-open`, …) | 47 × 63, shorter diagonal | long narrow face, small nose, high eyes |
//!
//! Units are centimetres; the face looks down +z, y is up and the subject's left is +x.

use crate::names::ChannelMap;
use crate::rig::{Delta, Rig, Shape, Units, Uvs};
use crate::sampling::ExpressionSpace;

/// A built-in rig with the meaning of each shape.
#[derive(Debug, Clone)]
pub struct BuiltinRig {
    /// The rig itself.
    pub rig: Rig,
    /// For each shape, the components (ICT-style ARKit names) it drives at weight 1.
    pub meanings: Vec<Vec<&'static str>>,
}

impl BuiltinRig {
    /// The expression space of this rig: `[0, 1]` and the ARKit constraints its names carry,
    /// plus constraints implied by its meanings (for names that are not ARKit-like).
    pub fn expression_space(&self) -> ExpressionSpace {
        let names: Vec<&str> = self.rig.shape_names().collect();
        let mut space = ExpressionSpace::for_names(&names);
        // Re-derive constraints through meanings for rigs whose names hide them.
        let meaning_names: Vec<String> = self.meanings.iter().map(|m| m.join("+")).collect();
        let by_meaning = ExpressionSpace::for_names(&meaning_names);
        for &(a, b) in by_meaning.exclusive_pairs() {
            if !space.exclusive_pairs().contains(&(a, b)) {
                space = space.with_exclusive(names[a], names[b]).expect("names exist");
            }
        }
        for &(a, b) in by_meaning.at_most_pairs() {
            if !space.at_most_pairs().contains(&(a, b)) {
                space = space.with_at_most(names[a], names[b]).expect("names exist");
            }
        }
        space.with_face_regions(&self.rig)
    }
}

/// Names of the built-in rigs.
pub const BUILTIN_NAMES: [&str; 3] = ["ada", "ben", "cleo"];

/// Builds the built-in rig called `name` (`ada`, `ben` or `cleo`).
pub fn builtin(name: &str) -> Option<BuiltinRig> {
    let (params, shapes): (FaceParams, &[(&str, &[&str])]) = match name {
        "ada" => (FaceParams::ada(), ADA_SHAPES),
        "ben" => (FaceParams::ben(), BEN_SHAPES),
        "cleo" => (FaceParams::cleo(), CLEO_SHAPES),
        _ => return None,
    };
    Some(build(name, &params, shapes))
}

/// The linear map from `source` weights to the `target` weights that reproduce the same
/// component activations as closely as possible: a component's activation is the sum of the
/// source weights that drive it, and a target shape takes the mean activation of its components.
pub fn ground_truth_map(source: &BuiltinRig, target: &BuiltinRig) -> ChannelMap {
    let rows = target
        .meanings
        .iter()
        .map(|components| {
            let mut row: Vec<(usize, f32)> = Vec::new();
            for c in components {
                for (s, meaning) in source.meanings.iter().enumerate() {
                    if meaning.contains(c) {
                        let coefficient = 1.0 / components.len() as f32;
                        match row.iter_mut().find(|e| e.0 == s) {
                            Some(e) => e.1 += coefficient,
                            None => row.push((s, coefficient)),
                        }
                    }
                }
            }
            row
        })
        .collect();
    ChannelMap::from_rows(source.meanings.len(), rows)
}

/// How the grid's quads are split into triangles.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Diagonals {
    /// Every quad split along the same diagonal.
    Uniform,
    /// Diagonals alternate in a checkerboard.
    Alternating,
    /// Each quad split along its shorter 3D diagonal.
    Shorter,
}

/// Proportions and resolution of one face (centimetres).
#[derive(Debug, Clone)]
struct FaceParams {
    columns: usize,
    rows: usize,
    diagonals: Diagonals,
    eyeball_rings: usize,
    eyeball_segments: usize,
    half_width: f32,
    bottom: f32,
    top: f32,
    depth: f32,
    eye_x: f32,
    eye_y: f32,
    eye_half_width: f32,
    eye_half_open: f32,
    brow_lift: f32,
    nose_tip_y: f32,
    nose_height: f32,
    nose_width: f32,
    mouth_y: f32,
    mouth_half_width: f32,
    lip_fullness: f32,
    chin_y: f32,
    cheek_fullness: f32,
}

impl FaceParams {
    fn ada() -> Self {
        Self {
            columns: 61,
            rows: 73,
            diagonals: Diagonals::Uniform,
            eyeball_rings: 14,
            eyeball_segments: 24,
            half_width: 7.0,
            bottom: -9.5,
            top: 10.0,
            depth: 5.5,
            eye_x: 3.1,
            eye_y: 2.0,
            eye_half_width: 1.5,
            eye_half_open: 0.6,
            brow_lift: 1.6,
            nose_tip_y: -1.4,
            nose_height: 2.2,
            nose_width: 0.6,
            mouth_y: -4.3,
            mouth_half_width: 2.4,
            lip_fullness: 0.6,
            chin_y: -7.4,
            cheek_fullness: 0.9,
        }
    }

    fn ben() -> Self {
        Self {
            columns: 35,
            rows: 41,
            diagonals: Diagonals::Alternating,
            eyeball_rings: 10,
            eyeball_segments: 16,
            half_width: 8.2,
            bottom: -9.0,
            top: 9.5,
            depth: 5.0,
            eye_x: 3.5,
            eye_y: 1.6,
            eye_half_width: 1.6,
            eye_half_open: 0.65,
            brow_lift: 1.5,
            nose_tip_y: -1.9,
            nose_height: 2.8,
            nose_width: 0.8,
            mouth_y: -4.6,
            mouth_half_width: 2.9,
            lip_fullness: 0.5,
            chin_y: -7.2,
            cheek_fullness: 1.2,
        }
    }

    fn cleo() -> Self {
        Self {
            columns: 47,
            rows: 63,
            diagonals: Diagonals::Shorter,
            eyeball_rings: 12,
            eyeball_segments: 20,
            half_width: 6.4,
            bottom: -10.5,
            top: 10.5,
            depth: 5.8,
            eye_x: 2.8,
            eye_y: 2.6,
            eye_half_width: 1.4,
            eye_half_open: 0.55,
            brow_lift: 1.7,
            nose_tip_y: -0.9,
            nose_height: 1.8,
            nose_width: 0.5,
            mouth_y: -4.2,
            mouth_half_width: 2.1,
            lip_fullness: 0.75,
            chin_y: -7.9,
            cheek_fullness: 0.7,
        }
    }

    /// Half width of the face outline at height `y`.
    fn outline(&self, y: f32) -> f32 {
        let w = self.half_width;
        if y >= 0.0 {
            w * (1.0 - (y / (self.top * 1.08)).powi(2)).max(0.05).sqrt()
        } else {
            w * (1.0 - 0.55 * (-y / -self.bottom).powf(1.6))
        }
    }

    /// Depth of the face surface (before openings) at `(x, y)`.
    fn height(&self, x: f32, y: f32) -> f32 {
        let ax = x.abs();
        let u = (x / (self.outline(y) * 1.04)).clamp(-1.0, 1.0);
        let yn = y / self.top.max(-self.bottom);
        let mut z = self.depth * (1.0 - u * u).sqrt() - 0.3 * self.depth * yn * yn;
        if y > 5.0 {
            z -= 0.06 * (y - 5.0).powi(2);
        }
        // Brow ridge over both eyes.
        z += 0.55 * g(y - (self.eye_y + 1.35), 0.65) * g(ax - self.eye_x, 2.0);
        // Eye sockets, and the lid bulge that covers the eyeball.
        let ex = ax - self.eye_x;
        let ey = y - self.eye_y;
        z -= 1.0 * g(ex, 1.5 * self.eye_half_width) * g(ey, 1.3);
        z += 0.85 * g(ex, 0.75 * self.eye_half_width) * g(ey, 0.75);
        // Nose: a ridge that grows from the bridge to the tip, then wings.
        let t = ((self.eye_y - y) / (self.eye_y - self.nose_tip_y)).clamp(0.0, 1.0);
        let below_tip = (self.nose_tip_y - y).max(0.0);
        let ridge = (0.35 + 0.65 * t * t) * self.nose_height * g(below_tip, 0.45);
        let ridge_width = self.nose_width * (0.55 + 0.6 * t);
        z += ridge * g(x, ridge_width) * (y < self.eye_y + 0.8) as i32 as f32;
        z += 0.55 * g(ax - 1.6 * self.nose_width, 0.45) * g(y - (self.nose_tip_y - 0.2), 0.45);
        // Cheeks.
        z += self.cheek_fullness * g(ax - 3.4, 1.6) * g(y + 0.8, 1.8);
        // Muzzle, lips and the philtrum groove.
        let my = y - self.mouth_y;
        z += 0.7 * g(x, 0.9 * self.mouth_half_width + 0.6) * g(my, 1.9);
        let lip_x = g(x, 0.6 * self.mouth_half_width);
        z += self.lip_fullness * lip_x * (0.9 * g(my - 0.42, 0.32) + g(my + 0.5, 0.4));
        z -= 0.2 * g(x, 0.25) * g(my - 1.2, 0.5);
        // Chin.
        z += 0.8 * g(x, 1.8) * g(y - self.chin_y, 1.2);
        z
    }

    /// Unit surface normal of the height field.
    fn normal(&self, x: f32, y: f32) -> [f32; 3] {
        let h = 1e-2;
        let dx = (self.height(x + h, y) - self.height(x - h, y)) / (2.0 * h);
        let dy = (self.height(x, y + h) - self.height(x, y - h)) / (2.0 * h);
        normalize([-dx, -dy, 1.0])
    }

    /// Half opening of the eye at `x` (0 at and beyond the corners).
    fn aperture(&self, ax: f32) -> f32 {
        let t = (ax - self.eye_x) / self.eye_half_width;
        self.eye_half_open * (1.0 - t * t).max(0.0)
    }

    fn lid_reach(&self) -> f32 {
        4.0 * self.eye_half_open
    }
}

fn g(t: f32, sigma: f32) -> f32 {
    (-(t * t) / (2.0 * sigma * sigma)).exp()
}

fn smoothstep(a: f32, b: f32, t: f32) -> f32 {
    let t = ((t - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn normalize(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Where a face vertex sits relative to a cut: 1 on the upper side, 0 on the lower, 0.5 at a
/// shared corner or away from any cut row.
#[derive(Debug, Clone, Copy)]
struct FaceVertex {
    x: f32,
    /// Height before the eyes were opened.
    y0: f32,
    /// Height of the rest pose.
    y: f32,
    lid: f32,
    lip: f32,
}

#[derive(Debug, Clone, Copy)]
enum Part {
    Face(FaceVertex),
    /// An eyeball vertex; `side` is +1 for the left eye, −1 for the right.
    Eyeball {
        side: f32,
        center: [f32; 3],
    },
}

struct Geometry {
    parts: Vec<Part>,
    rest: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    uvs: Vec<[f32; 2]>,
}

/// Component names (ICT-FaceKit spelling of ARKit shapes).
const COMPONENTS: &[&str] = &[
    "eyeBlink_L",
    "eyeBlink_R",
    "eyeWide_L",
    "eyeWide_R",
    "eyeSquint_L",
    "eyeSquint_R",
    "eyeLookUp_L",
    "eyeLookUp_R",
    "eyeLookDown_L",
    "eyeLookDown_R",
    "eyeLookIn_L",
    "eyeLookIn_R",
    "eyeLookOut_L",
    "eyeLookOut_R",
    "browDown_L",
    "browDown_R",
    "browInnerUp_L",
    "browInnerUp_R",
    "browOuterUp_L",
    "browOuterUp_R",
    "cheekPuff_L",
    "cheekPuff_R",
    "cheekSquint_L",
    "cheekSquint_R",
    "noseSneer_L",
    "noseSneer_R",
    "jawOpen",
    "jawLeft",
    "jawRight",
    "jawForward",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthLeft",
    "mouthRight",
    "mouthSmile_L",
    "mouthSmile_R",
    "mouthFrown_L",
    "mouthFrown_R",
    "mouthDimple_L",
    "mouthDimple_R",
    "mouthStretch_L",
    "mouthStretch_R",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthPress_L",
    "mouthPress_R",
    "mouthLowerDown_L",
    "mouthLowerDown_R",
    "mouthUpperUp_L",
    "mouthUpperUp_R",
];

const ADA_SHAPES: &[(&str, &[&str])] = &[
    ("eyeBlinkLeft", &["eyeBlink_L"]),
    ("eyeLookDownLeft", &["eyeLookDown_L"]),
    ("eyeLookInLeft", &["eyeLookIn_L"]),
    ("eyeLookOutLeft", &["eyeLookOut_L"]),
    ("eyeLookUpLeft", &["eyeLookUp_L"]),
    ("eyeSquintLeft", &["eyeSquint_L"]),
    ("eyeWideLeft", &["eyeWide_L"]),
    ("eyeBlinkRight", &["eyeBlink_R"]),
    ("eyeLookDownRight", &["eyeLookDown_R"]),
    ("eyeLookInRight", &["eyeLookIn_R"]),
    ("eyeLookOutRight", &["eyeLookOut_R"]),
    ("eyeLookUpRight", &["eyeLookUp_R"]),
    ("eyeSquintRight", &["eyeSquint_R"]),
    ("eyeWideRight", &["eyeWide_R"]),
    ("jawForward", &["jawForward"]),
    ("jawLeft", &["jawLeft"]),
    ("jawRight", &["jawRight"]),
    ("jawOpen", &["jawOpen"]),
    ("mouthClose", &["mouthClose"]),
    ("mouthFunnel", &["mouthFunnel"]),
    ("mouthPucker", &["mouthPucker"]),
    ("mouthLeft", &["mouthLeft"]),
    ("mouthRight", &["mouthRight"]),
    ("mouthSmileLeft", &["mouthSmile_L"]),
    ("mouthSmileRight", &["mouthSmile_R"]),
    ("mouthFrownLeft", &["mouthFrown_L"]),
    ("mouthFrownRight", &["mouthFrown_R"]),
    ("mouthDimpleLeft", &["mouthDimple_L"]),
    ("mouthDimpleRight", &["mouthDimple_R"]),
    ("mouthStretchLeft", &["mouthStretch_L"]),
    ("mouthStretchRight", &["mouthStretch_R"]),
    ("mouthRollLower", &["mouthRollLower"]),
    ("mouthRollUpper", &["mouthRollUpper"]),
    ("mouthShrugLower", &["mouthShrugLower"]),
    ("mouthShrugUpper", &["mouthShrugUpper"]),
    ("mouthPressLeft", &["mouthPress_L"]),
    ("mouthPressRight", &["mouthPress_R"]),
    ("mouthLowerDownLeft", &["mouthLowerDown_L"]),
    ("mouthLowerDownRight", &["mouthLowerDown_R"]),
    ("mouthUpperUpLeft", &["mouthUpperUp_L"]),
    ("mouthUpperUpRight", &["mouthUpperUp_R"]),
    ("browDownLeft", &["browDown_L"]),
    ("browDownRight", &["browDown_R"]),
    ("browInnerUp", &["browInnerUp_L", "browInnerUp_R"]),
    ("browOuterUpLeft", &["browOuterUp_L"]),
    ("browOuterUpRight", &["browOuterUp_R"]),
    ("cheekPuff", &["cheekPuff_L", "cheekPuff_R"]),
    ("cheekSquintLeft", &["cheekSquint_L"]),
    ("cheekSquintRight", &["cheekSquint_R"]),
    ("noseSneerLeft", &["noseSneer_L"]),
    ("noseSneerRight", &["noseSneer_R"]),
];

const BEN_SHAPES: &[(&str, &[&str])] = &[
    ("eyeBlink", &["eyeBlink_L", "eyeBlink_R"]),
    ("eyeWide", &["eyeWide_L", "eyeWide_R"]),
    ("eyeSquint", &["eyeSquint_L", "eyeSquint_R"]),
    ("eyeLookUp", &["eyeLookUp_L", "eyeLookUp_R"]),
    ("eyeLookDown", &["eyeLookDown_L", "eyeLookDown_R"]),
    ("eyeLookLeft", &["eyeLookOut_L", "eyeLookIn_R"]),
    ("eyeLookRight", &["eyeLookIn_L", "eyeLookOut_R"]),
    ("browDown", &["browDown_L", "browDown_R"]),
    ("browInnerUp", &["browInnerUp_L", "browInnerUp_R"]),
    ("browOuterUp", &["browOuterUp_L", "browOuterUp_R"]),
    ("jawOpen", &["jawOpen"]),
    ("jawLeft", &["jawLeft"]),
    ("jawRight", &["jawRight"]),
    ("mouthSmile", &["mouthSmile_L", "mouthSmile_R"]),
    ("mouthFrown", &["mouthFrown_L", "mouthFrown_R"]),
    ("mouthPucker", &["mouthPucker"]),
    ("mouthFunnel", &["mouthFunnel"]),
    ("mouthStretch", &["mouthStretch_L", "mouthStretch_R"]),
    ("cheekPuff", &["cheekPuff_L", "cheekPuff_R"]),
    ("noseSneer", &["noseSneer_L", "noseSneer_R"]),
];

const CLEO_SHAPES: &[(&str, &[&str])] = &[
    ("eye-left-closure", &["eyeBlink_L"]),
    ("eye-right-closure", &["eyeBlink_R"]),
    ("eye-left-opened-up", &["eyeWide_L"]),
    ("eye-right-opened-up", &["eyeWide_R"]),
    ("eye-left-slit", &["eyeSquint_L"]),
    ("eye-right-slit", &["eyeSquint_R"]),
    ("eyes-up", &["eyeLookUp_L", "eyeLookUp_R"]),
    ("eyes-down", &["eyeLookDown_L", "eyeLookDown_R"]),
    ("eyes-left", &["eyeLookOut_L", "eyeLookIn_R"]),
    ("eyes-right", &["eyeLookIn_L", "eyeLookOut_R"]),
    ("eyebrows-left-down", &["browDown_L"]),
    ("eyebrows-right-down", &["browDown_R"]),
    ("eyebrows-left-inner-up", &["browInnerUp_L"]),
    ("eyebrows-right-inner-up", &["browInnerUp_R"]),
    ("eyebrows-left-extern-up", &["browOuterUp_L"]),
    ("eyebrows-right-extern-up", &["browOuterUp_R"]),
    ("mouth-open", &["jawOpen"]),
    ("mouth-pursing", &["mouthPucker"]),
    ("mouth-protusion", &["mouthFunnel"]),
    ("mouth-corner-puller", &["mouthSmile_L", "mouthSmile_R"]),
    ("mouth-depression", &["mouthFrown_L", "mouthFrown_R"]),
    ("mouth-retraction", &["mouthStretch_L", "mouthStretch_R"]),
    ("mouth-elevation", &["mouthUpperUp_L", "mouthUpperUp_R"]),
    ("mouth-depression-retraction", &["mouthLowerDown_L", "mouthLowerDown_R"]),
    ("mouth-compression", &["mouthPress_L", "mouthPress_R"]),
    ("nose-left-elevation", &["noseSneer_L"]),
    ("nose-right-elevation", &["noseSneer_R"]),
    ("cheek-left-puff", &["cheekPuff_L"]),
    ("cheek-right-puff", &["cheekPuff_R"]),
    ("jaw-left", &["jawLeft"]),
    ("jaw-right", &["jawRight"]),
];

/// A cut along one grid row between two corner columns (exclusive).
#[derive(Debug, Clone, Copy)]
struct Cut {
    row: usize,
    first: usize,
    last: usize,
}

fn nearest_column(columns: usize, u: f32) -> usize {
    (((u + 1.0) * 0.5 * (columns - 1) as f32).round() as usize).min(columns - 1)
}

fn grid(p: &FaceParams) -> Geometry {
    let (nu, nv) = (p.columns, p.rows);
    // Rows placed so the mouth and eye lines fall exactly on a row.
    let knots = [p.bottom, p.mouth_y, p.eye_y, p.top];
    let span = p.top - p.bottom;
    let mouth_row = (((p.mouth_y - p.bottom) / span) * (nv - 1) as f32).round() as usize;
    let eye_row = (((p.eye_y - p.bottom) / span) * (nv - 1) as f32).round() as usize;
    let row_y = |j: usize| -> f32 {
        let (a, b, ja, jb) = if j <= mouth_row {
            (knots[0], knots[1], 0, mouth_row)
        } else if j <= eye_row {
            (knots[1], knots[2], mouth_row, eye_row)
        } else {
            (knots[2], knots[3], eye_row, nv - 1)
        };
        a + (b - a) * (j - ja) as f32 / (jb - ja) as f32
    };
    let col_u = |i: usize| -1.0 + 2.0 * i as f32 / (nu - 1) as f32;
    let span_of = |y: f32, x_lo: f32, x_hi: f32, row: usize| {
        let w = p.outline(y);
        Cut { row, first: nearest_column(nu, x_lo / w), last: nearest_column(nu, x_hi / w) }
    };
    let cuts = [
        span_of(p.mouth_y, -p.mouth_half_width, p.mouth_half_width, mouth_row),
        span_of(p.eye_y, p.eye_x - p.eye_half_width, p.eye_x + p.eye_half_width, eye_row),
        span_of(p.eye_y, -p.eye_x - p.eye_half_width, -p.eye_x + p.eye_half_width, eye_row),
    ];
    let cut_at = |i: usize, j: usize| cuts.iter().position(|c| c.row == j && c.first < i && i < c.last);

    let mut parts = Vec::new();
    let mut uvs = Vec::new();
    // index[(j * nu + i) * 2 + copy]: copy 0 = lower side (or the only vertex), 1 = upper side.
    let mut index = vec![u32::MAX; nu * nv * 2];
    for j in 0..nv {
        for i in 0..nu {
            let y0 = row_y(j);
            let x = col_u(i) * p.outline(y0);
            let cut = cut_at(i, j);
            let copies: &[f32] = if cut.is_some() { &[0.0, 1.0] } else { &[0.5] };
            for (c, &side) in copies.iter().enumerate() {
                let mouth_cut = cut == Some(0);
                let eye_cut = matches!(cut, Some(1) | Some(2));
                let lid = if eye_cut {
                    side
                } else if j == eye_row {
                    0.5
                } else {
                    (y0 > p.eye_y) as i32 as f32
                };
                let lip = if mouth_cut {
                    side
                } else if j == mouth_row {
                    0.5
                } else {
                    (y0 > p.mouth_y) as i32 as f32
                };
                // Open the eyes: push lids apart, fading with distance from the eye line.
                let reach = (1.0 - (y0 - p.eye_y).abs() / p.lid_reach()).max(0.0);
                let y = y0 + (2.0 * lid - 1.0) * p.aperture(x.abs()) * reach * reach;
                let v = parts.len() as u32;
                parts.push(Part::Face(FaceVertex { x, y0, y, lid, lip }));
                uvs.push([(col_u(i) + 1.0) * 0.5, j as f32 / (nv - 1) as f32]);
                let slot = (j * nu + i) * 2;
                if copies.len() == 1 {
                    index[slot] = v;
                    index[slot + 1] = v;
                } else {
                    index[slot + c] = v;
                }
            }
        }
    }
    let rest: Vec<[f32; 3]> = parts
        .iter()
        .map(|part| match part {
            Part::Face(f) => [f.x, f.y, p.height(f.x, f.y)],
            Part::Eyeball { .. } => unreachable!("eyeballs are added below"),
        })
        .collect();
    let mut triangles = Vec::new();
    for j in 0..nv - 1 {
        for i in 0..nu - 1 {
            // Row j's vertices are used from above (upper copy), row j+1's from below.
            let a = index[(j * nu + i) * 2 + 1];
            let b = index[(j * nu + i + 1) * 2 + 1];
            let c = index[((j + 1) * nu + i + 1) * 2];
            let d = index[((j + 1) * nu + i) * 2];
            let flip = match p.diagonals {
                Diagonals::Uniform => false,
                Diagonals::Alternating => (i + j) % 2 == 1,
                Diagonals::Shorter => {
                    let len = |x: u32, y: u32| {
                        let e = sub(rest[x as usize], rest[y as usize]);
                        e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
                    };
                    len(b, d) < len(a, c)
                }
            };
            if flip {
                triangles.push([a, b, d]);
                triangles.push([b, c, d]);
            } else {
                triangles.push([a, b, c]);
                triangles.push([a, c, d]);
            }
        }
    }
    Geometry { parts, rest, triangles, uvs }
}

/// Adds a UV-sphere eyeball facing +z, with a cornea bulge and a pupil dent.
fn add_eyeball(geometry: &mut Geometry, p: &FaceParams, side: f32, center: [f32; 3], radius: f32) {
    let (rings, segments) = (p.eyeball_rings, p.eyeball_segments);
    let base = geometry.rest.len() as u32;
    let profile = |polar: f32| {
        let cornea = 0.12 * (1.0 - smoothstep(0.0, 0.5, polar)) * radius;
        let pupil = 0.09 * (1.0 - smoothstep(0.12, 0.2, polar)) * radius;
        radius + cornea - pupil
    };
    let push = |polar: f32, azimuth: f32, geometry: &mut Geometry| {
        let r = profile(polar);
        let (s, c) = polar.sin_cos();
        let point = [center[0] + r * s * azimuth.cos(), center[1] + r * s * azimuth.sin(), center[2] + r * c];
        geometry.rest.push(point);
        geometry.parts.push(Part::Eyeball { side, center });
        geometry.uvs.push([0.5 + 0.5 * s * azimuth.cos(), 0.5 + 0.5 * s * azimuth.sin()]);
    };
    push(0.0, 0.0, geometry);
    for ring in 1..rings {
        let polar = std::f32::consts::PI * ring as f32 / rings as f32;
        for seg in 0..segments {
            push(polar, std::f32::consts::TAU * seg as f32 / segments as f32, geometry);
        }
    }
    push(std::f32::consts::PI, 0.0, geometry);
    let ring_start = |ring: usize| base + 1 + ((ring - 1) * segments) as u32;
    let back = geometry.rest.len() as u32 - 1;
    for seg in 0..segments as u32 {
        let next = (seg + 1) % segments as u32;
        // Outward-facing, counter-clockwise seen from outside.
        geometry.triangles.push([base, ring_start(1) + seg, ring_start(1) + next]);
        for ring in 1..rings - 1 {
            let (r0, r1) = (ring_start(ring), ring_start(ring + 1));
            geometry.triangles.push([r0 + seg, r1 + seg, r1 + next]);
            geometry.triangles.push([r0 + seg, r1 + next, r0 + next]);
        }
        let last = ring_start(rings - 1);
        geometry.triangles.push([last + seg, back, last + next]);
    }
}

/// Rotation of `point` about `pivot`: `pitch` about +x, then `yaw` about +y.
fn rotate(point: [f32; 3], pivot: [f32; 3], pitch: f32, yaw: f32) -> [f32; 3] {
    let d = sub(point, pivot);
    let (sp, cp) = pitch.sin_cos();
    let (y1, z1) = (d[1] * cp - d[2] * sp, d[1] * sp + d[2] * cp);
    let (sy, cy) = yaw.sin_cos();
    let (x2, z2) = (d[0] * cy + z1 * sy, -d[0] * sy + z1 * cy);
    [pivot[0] + x2, pivot[1] + y1, pivot[2] + z2]
}

/// The offset component `name` gives one vertex at weight 1.
fn component_offset(name: &str, p: &FaceParams, part: &Part, rest: [f32; 3]) -> [f32; 3] {
    let (base, side) = match name.strip_suffix("_L") {
        Some(b) => (b, 1.0),
        None => match name.strip_suffix("_R") {
            Some(b) => (b, -1.0),
            None => (name, 0.0),
        },
    };
    match *part {
        Part::Eyeball { side: eye, center } => {
            if side != eye || !base.starts_with("eyeLook") {
                return [0.0; 3];
            }
            // "In" turns the eye toward the nose: for the left eye (+x) that is toward −x.
            let (pitch, yaw) = match base {
                "eyeLookUp" => (-0.35, 0.0),
                "eyeLookDown" => (0.35, 0.0),
                "eyeLookIn" => (0.0, -0.45 * eye),
                "eyeLookOut" => (0.0, 0.45 * eye),
                _ => (0.0, 0.0),
            };
            sub(rotate(rest, center, pitch, yaw), rest)
        }
        Part::Face(f) => face_offset(base, side, p, &f, rest),
    }
}

fn face_offset(base: &str, side: f32, p: &FaceParams, f: &FaceVertex, rest: [f32; 3]) -> [f32; 3] {
    // Work in the coordinates of the named side: `lx` > 0 is that side's half of the face.
    let mirror = if side == 0.0 { 1.0 } else { side };
    let lx = f.x * mirror;
    let half = if side == 0.0 { 1.0 } else { smoothstep(-0.6, 0.6, lx) };
    let upper = f.lid >= 1.0;
    let lower = f.lid <= 0.0;
    let eye_reach = (1.0 - (f.y0 - p.eye_y).abs() / p.lid_reach()).max(0.0).powi(2);
    let a = p.aperture(lx) * eye_reach * (lx > 0.0) as i32 as f32;
    let ex = lx - p.eye_x;
    let my = f.y0 - p.mouth_y;
    let lips = g(f.x, 0.75 * p.mouth_half_width) * g(my, 0.9);
    let upper_lip = lips * (f.lip >= 0.5) as i32 as f32 * (f.lip >= 1.0 || my > 0.0) as i32 as f32;
    let lower_lip = lips * (f.lip <= 0.5) as i32 as f32 * (f.lip <= 0.0 || my < 0.0) as i32 as f32;
    let corner = g(lx - p.mouth_half_width, 0.9) * g(my, 1.0);
    let brow = g(f.y0 - (p.eye_y + p.brow_lift), 0.9);
    // (dx, dy) slide along the face in the named side's coordinates, dn along the normal.
    let (dx, dy, dn) = match base {
        "eyeBlink" => (
            0.0,
            if upper {
                -1.6 * a
            } else if lower {
                0.4 * a
            } else {
                0.0
            },
            0.0,
        ),
        "eyeWide" => (
            0.0,
            if upper {
                0.55 * a
            } else if lower {
                -0.2 * a
            } else {
                0.0
            },
            0.0,
        ),
        "eyeSquint" => {
            let cheek = 0.25 * g(ex, 1.6) * g(f.y0 - (p.eye_y - 1.6), 0.8) * (lx > 0.0) as i32 as f32;
            (
                0.0,
                if upper {
                    -0.35 * a
                } else if lower {
                    0.7 * a
                } else {
                    0.0
                } + cheek,
                0.0,
            )
        }
        "eyeLookUp" => (0.0, if upper { 0.3 * a } else { 0.0 }, 0.0),
        "eyeLookDown" => (
            0.0,
            if upper {
                -0.45 * a
            } else if lower {
                -0.2 * a
            } else {
                0.0
            },
            0.0,
        ),
        "eyeLookIn" | "eyeLookOut" => (0.0, 0.0, 0.0),
        "browDown" => {
            let m = brow * g(ex, 1.8) * half;
            (-0.3 * m, -0.75 * m, -0.1 * m)
        }
        "browInnerUp" => {
            let m = brow * g(lx - (p.eye_x - 1.0), 1.0) * half;
            (0.0, 0.85 * m, 0.0)
        }
        "browOuterUp" => {
            let m = brow * g(lx - (p.eye_x + 1.0), 1.1) * half;
            (0.0, 0.9 * m, 0.0)
        }
        "cheekPuff" => {
            let m = g(lx - (p.mouth_half_width + 1.3), 1.5) * g(my - 0.8, 1.6) * half;
            (0.4 * m, 0.0, 1.2 * m)
        }
        "cheekSquint" => {
            let m = g(ex, 1.5) * g(f.y0 - (p.eye_y - 2.0), 1.0) * half;
            (0.0, 0.45 * m, 0.15 * m)
        }
        "noseSneer" => {
            let m = g(lx - 1.4 * p.nose_width, 0.6) * g(f.y0 - (p.nose_tip_y + 0.6), 0.9) * half;
            (0.0, 0.35 * m, 0.12 * m)
        }
        "mouthClose" => {
            // Brings the lower lip back up against the jaw's opening (used on top of jawOpen).
            let jaw = jaw_offset(p, f, rest, 0.22, 0.0, 0.0);
            let m = g(f.x, 1.1 * p.mouth_half_width) * g(my, 0.9) * (f.lip <= 0.5) as i32 as f32;
            return [-jaw[0] * m, -jaw[1] * m, -jaw[2] * m];
        }
        "jawOpen" => return jaw_offset(p, f, rest, 0.22, 0.0, 0.0),
        "jawLeft" => return jaw_offset(p, f, rest, 0.0, 0.09, 0.0),
        "jawRight" => return jaw_offset(p, f, rest, 0.0, -0.09, 0.0),
        "jawForward" => return jaw_offset(p, f, rest, 0.0, 0.0, 0.6),
        "mouthFunnel" => {
            let m = lips;
            let open = 0.4 * (upper_lip - lower_lip) * g(f.x, 0.5 * p.mouth_half_width);
            (-0.3 * f.x * m, open, 0.7 * m)
        }
        "mouthPucker" => {
            let m = lips;
            (-0.5 * f.x * m, 0.0, 1.0 * m)
        }
        "mouthLeft" | "mouthRight" => {
            let dir = if base == "mouthLeft" { 1.0 } else { -1.0 };
            let m = g(f.x, 1.1 * p.mouth_half_width) * g(my, 1.1);
            return slide(p, f, rest, dir * 0.7 * m, 0.0, 0.0);
        }
        "mouthSmile" => (0.6 * corner, 0.8 * corner, 0.1 * corner),
        "mouthFrown" => (0.05 * corner, -0.75 * corner, 0.0),
        "mouthDimple" => (0.35 * corner, 0.0, -0.45 * corner),
        "mouthStretch" => (0.75 * corner, -0.3 * corner, -0.05 * corner),
        "mouthRollLower" => (0.0, 0.15 * lower_lip, -0.35 * lower_lip),
        "mouthRollUpper" => (0.0, -0.15 * upper_lip, -0.35 * upper_lip),
        "mouthShrugLower" => {
            let m = g(f.x, p.mouth_half_width) * g(my + 1.2, 1.2) * (f.lip <= 0.5) as i32 as f32;
            (0.0, 0.35 * m, 0.2 * m)
        }
        "mouthShrugUpper" => (0.0, 0.3 * upper_lip, 0.1 * upper_lip),
        "mouthPress" => {
            let m = (upper_lip + lower_lip) * half;
            (0.05 * m, 0.0, -0.2 * m)
        }
        "mouthLowerDown" => {
            let m = lower_lip * g(lx - 0.5 * p.mouth_half_width, 0.8 * p.mouth_half_width);
            (0.0, -0.7 * m, 0.05 * m)
        }
        "mouthUpperUp" => {
            let m = upper_lip * g(lx - 0.5 * p.mouth_half_width, 0.8 * p.mouth_half_width);
            (0.0, 0.65 * m, 0.05 * m)
        }
        other => panic!("unknown component {other}"),
    };
    slide(p, f, rest, dx * mirror, dy, dn)
}

/// Moves a face vertex along the surface by `(dx, dy)` and then `dn` along the normal.
fn slide(p: &FaceParams, f: &FaceVertex, rest: [f32; 3], dx: f32, dy: f32, dn: f32) -> [f32; 3] {
    if dx == 0.0 && dy == 0.0 && dn == 0.0 {
        return [0.0; 3];
    }
    let (x, y) = (f.x + dx, f.y + dy);
    let n = p.normal(x, y);
    let moved = [x + dn * n[0], y + dn * n[1], p.height(x, y) + dn * n[2]];
    sub(moved, rest)
}

/// Rigid jaw motion (pitch opens, yaw goes sideways, `forward` along +z) on the lower face,
/// hinged behind the face near the ears.
fn jaw_offset(
    p: &FaceParams,
    f: &FaceVertex,
    rest: [f32; 3],
    pitch: f32,
    yaw: f32,
    forward: f32,
) -> [f32; 3] {
    let my = f.y0 - p.mouth_y;
    let inside = f.x.abs() < p.mouth_half_width;
    let below =
        if inside && my.abs() < 1e-4 { (f.lip <= 0.0) as i32 as f32 } else { (my < 0.0) as i32 as f32 };
    // The lower lip follows the jaw less toward the corners, so the mouth opens round.
    let rounding = 1.0 - 0.8 * (f.x / p.mouth_half_width).powi(2).min(1.0) * g(my, 0.9);
    let below = below * rounding;
    let lateral = smoothstep(0.6, -0.6, my);
    let c = smoothstep(p.mouth_half_width, p.mouth_half_width + 1.5, f.x.abs());
    let m = (1.0 - c) * below + c * lateral;
    if m == 0.0 {
        return [0.0; 3];
    }
    let pivot = [0.0, p.mouth_y + 1.2, -7.0];
    let moved = rotate(rest, pivot, pitch, yaw);
    let d = sub(moved, rest);
    [m * d[0], m * d[1], m * (d[2] + forward)]
}

fn build(name: &str, p: &FaceParams, shapes: &[(&str, &[&'static str])]) -> BuiltinRig {
    let mut geometry = grid(p);
    let face_count = geometry.rest.len();
    let face_offsets = |geometry: &Geometry, c: &str| -> Vec<[f32; 3]> {
        (0..face_count).map(|v| component_offset(c, p, &geometry.parts[v], geometry.rest[v])).collect()
    };
    // Place each eyeball as far forward as the lids allow: behind every lid vertex at rest and
    // along the way of each lid motion, with a margin for the cornea.
    let radius = 1.1 * p.eye_half_width;
    let lid_components = ["eyeBlink", "eyeWide", "eyeSquint", "eyeLookUp", "eyeLookDown"];
    for side in [1.0f32, -1.0] {
        let suffix = if side > 0.0 { "_L" } else { "_R" };
        let motions: Vec<Vec<[f32; 3]>> =
            lid_components.iter().map(|c| face_offsets(&geometry, &format!("{c}{suffix}"))).collect();
        let (cx, cy) = (side * p.eye_x, p.eye_y);
        let mut cz = f32::INFINITY;
        for v in 0..face_count {
            let paths = std::iter::once([0.0; 3]).chain(motions.iter().map(|m| m[v]));
            for offset in paths {
                for step in 0..=10 {
                    let t = step as f32 / 10.0;
                    let q = [0, 1, 2].map(|c| geometry.rest[v][c] + t * offset[c]);
                    let d2 = (q[0] - cx).powi(2) + (q[1] - cy).powi(2);
                    let r = radius * 1.08 + 0.05;
                    if d2 < r * r {
                        cz = cz.min(q[2] - (r * r - d2).sqrt());
                    }
                }
            }
        }
        add_eyeball(&mut geometry, p, side, [cx, cy, cz], radius);
    }
    let n = geometry.rest.len();
    let component_deltas: std::collections::HashMap<&str, Vec<[f32; 3]>> = COMPONENTS
        .iter()
        .map(|&c| (c, (0..n).map(|v| component_offset(c, p, &geometry.parts[v], geometry.rest[v])).collect()))
        .collect();
    let rig_shapes = shapes
        .iter()
        .map(|(shape_name, components)| {
            let mut sum = vec![[0.0f32; 3]; n];
            for c in *components {
                for (s, d) in sum.iter_mut().zip(&component_deltas[c]) {
                    for k in 0..3 {
                        s[k] += d[k];
                    }
                }
            }
            // Offsets below a micrometre are float noise of the fields' tails.
            for s in &mut sum {
                if s.iter().all(|c| c.abs() < 1e-4) {
                    *s = [0.0; 3];
                }
            }
            Shape { name: shape_name.to_string(), delta: Delta::auto(sum) }
        })
        .collect();
    let uv_triangles = geometry.triangles.clone();
    let rig = Rig::new(name, geometry.rest, geometry.triangles, rig_shapes)
        .and_then(|r| r.with_uvs(Uvs { coords: geometry.uvs, triangles: uv_triangles }))
        .expect("procedural rigs are valid by construction")
        .with_units(Units::Centimeters);
    BuiltinRig { rig, meanings: shapes.iter().map(|(_, c)| c.to_vec()).collect() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rigs_differ_in_size_topology_and_shapes() {
        let rigs: Vec<BuiltinRig> = BUILTIN_NAMES.iter().map(|n| builtin(n).unwrap()).collect();
        let counts: Vec<(usize, usize, usize)> = rigs
            .iter()
            .map(|r| (r.rig.vertex_count(), r.rig.triangles().len(), r.rig.shape_count()))
            .collect();
        assert_eq!(counts.iter().map(|c| c.2).collect::<Vec<_>>(), vec![51, 20, 31]);
        for (i, a) in counts.iter().enumerate() {
            for b in &counts[i + 1..] {
                assert_ne!(a.0, b.0);
            }
        }
        for r in &rigs {
            for (shape, meaning) in r.rig.shapes().iter().zip(&r.meanings) {
                assert!(shape.delta.moved_vertices() > 0, "{}: {} moves nothing", r.rig.name(), shape.name);
                assert!(shape.delta.max_offset() < 4.0, "{}: {} moves too far", r.rig.name(), shape.name);
                assert!(meaning.iter().all(|c| COMPONENTS.contains(c)));
            }
        }
        assert!(builtin("nobody").is_none());
    }

    #[test]
    fn blink_closes_the_eye_exactly() {
        let ada = builtin("ada").unwrap();
        let rig = &ada.rig;
        let k = rig.shape_index("eyeBlinkLeft").unwrap();
        let mut w = vec![0.0; rig.shape_count()];
        w[k] = 1.0;
        let closed = rig.evaluate(&w).unwrap();
        // Upper and lower copies of each cut eye vertex meet when the eye is closed.
        let p = FaceParams::ada();
        let geometry = grid(&p);
        let mut pairs = 0;
        for v in 0..geometry.parts.len() - 1 {
            if let (Part::Face(a), Part::Face(b)) = (geometry.parts[v], geometry.parts[v + 1]) {
                if a.lid == 0.0 && b.lid == 1.0 && a.x > 0.0 && a.x == b.x && a.y0 == b.y0 {
                    let (pa, pb) = (closed[v], closed[v + 1]);
                    let gap =
                        ((pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2) + (pa[2] - pb[2]).powi(2)).sqrt();
                    assert!(gap < 1e-3, "gap {gap} at x = {}", a.x);
                    let open = (rig.neutral()[v + 1][1] - rig.neutral()[v][1]).abs();
                    assert!(open > 0.1, "eye not open at rest ({open})");
                    pairs += 1;
                }
            }
        }
        assert!(pairs >= 3, "{pairs} cut pairs");
    }

    #[test]
    fn jaw_opens_the_mouth() {
        let rig = builtin("ben").unwrap().rig;
        let k = rig.shape_index("jawOpen").unwrap();
        let chin_before = rig.neutral().iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
        let mut w = vec![0.0; rig.shape_count()];
        w[k] = 1.0;
        let open = rig.evaluate(&w).unwrap();
        let chin_after = open.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
        assert!(chin_before - chin_after > 1.0, "chin moved {}", chin_before - chin_after);
    }

    #[test]
    fn ground_truth_maps_components() {
        let ada = builtin("ada").unwrap();
        let ben = builtin("ben").unwrap();
        let map = ground_truth_map(&ada, &ben);
        let mut w_s = vec![0.0; ada.rig.shape_count()];
        w_s[ada.rig.shape_index("eyeBlinkLeft").unwrap()] = 1.0;
        w_s[ada.rig.shape_index("eyeBlinkRight").unwrap()] = 0.5;
        w_s[ada.rig.shape_index("eyeLookOutLeft").unwrap()] = 0.8;
        w_s[ada.rig.shape_index("eyeLookInRight").unwrap()] = 0.8;
        let mut w_t = vec![0.0; ben.rig.shape_count()];
        map.apply(&w_s, &mut w_t);
        assert_eq!(w_t[ben.rig.shape_index("eyeBlink").unwrap()], 0.75);
        assert_eq!(w_t[ben.rig.shape_index("eyeLookLeft").unwrap()], 0.8);
        assert_eq!(w_t.iter().filter(|&&w| w != 0.0).count(), 2);
    }

    #[test]
    fn expression_spaces_carry_constraints_through_meanings() {
        let cleo = builtin("cleo").unwrap();
        let space = cleo.expression_space();
        let names: Vec<&str> = cleo.rig.shape_names().collect();
        let (l, r) = (
            names.iter().position(|&n| n == "jaw-left").unwrap(),
            names.iter().position(|&n| n == "jaw-right").unwrap(),
        );
        assert!(space.exclusive_pairs().contains(&(l, r)), "{:?}", space.exclusive_pairs());
    }
}
