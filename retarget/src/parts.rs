//! The parts of a face that are scored apart: the mouth and jaw, each eye with its lids, each
//! brow — vertex sets found from the rig itself, never from shape names. A whole-mesh error is
//! dominated by the jaw (it moves the most vertices the farthest), so a method that leaves the
//! brows and eyes still loses almost nothing in it; scored per part, it cannot hide that.
//!
//! [`FaceParts::of`] starts from the rig's image regions ([`crate::regions::find_regions`], three:
//! the mouth and jaw, each eye with its brow). A part's vertices are those its shapes move by at
//! least [`PART_FRACTION`] of each shape's own largest displacement, each vertex given to the
//! region of the shape whose box holds it (or lies nearest), so a blink that closes both eyes
//! adds each eyelid to its own eye. Each eye region's shapes then split by height: the highest
//! group, when it lies clearly above the rest ([`BROW_GAP`]), is the brow, the others the eye
//! with its lids and cheek; a rig whose upper face does not split keeps "eye and brow" as one.
//!
//! ```
//! use retarget::parts::FaceParts;
//! # fn main() -> retarget::Result<()> {
//! let ada = blendshape::procedural::builtin("ada").unwrap();
//! let parts = FaceParts::of(&ada.rig)?;
//! assert!(parts.parts().iter().any(|p| p.kind.to_string() == "mouth and jaw"));
//! for part in parts.parts() {
//!     println!("{}: {} vertices, {} shapes", part.kind, part.vertices.len(), part.shapes.len());
//! }
//! # Ok(()) }
//! ```

use crate::error::fail;
use crate::regions::{find_regions, Region};
use crate::view::View;
use crate::Result;
use blendshape::{Delta, Rig};
use serde::{Serialize, Serializer};

/// A shape moves a vertex where its offset there is at least this fraction of its largest.
pub const PART_FRACTION: f32 = 0.1;
/// An eye region's shapes split into brow and eye when the two height groups' mean heights lie
/// at least this fraction of the region's box apart.
pub const BROW_GAP: f32 = 0.15;
/// A part is still on a take when the neutral pose's error there is under this fraction of the
/// part's range of motion: the take does not move it, and any motion a method adds is error.
pub const STILL_FRACTION: f32 = 0.05;

/// The character's side, as it looks at the camera (its right on the frame's left).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// The character's left.
    Left,
    /// The character's right.
    Right,
}

/// Which part of the face.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PartKind {
    /// The mouth, lips, jaw and chin.
    MouthAndJaw,
    /// An eye with its lids.
    Eye(Side),
    /// A brow.
    Brow(Side),
    /// An eye region whose shapes do not split into brow and eye.
    EyeAndBrow(Side),
}

impl PartKind {
    /// Whether it is (or holds) an eye or a brow: the upper face.
    pub fn is_upper(self) -> bool {
        !matches!(self, Self::MouthAndJaw)
    }
}

impl PartKind {
    /// A short name for table columns: `mouth`, `R brow`, `L eye`, `R eye+brow`.
    pub fn short(self) -> String {
        let side = |s: Side| match s {
            Side::Left => "L",
            Side::Right => "R",
        };
        match self {
            Self::MouthAndJaw => "mouth".into(),
            Self::Eye(s) => format!("{} eye", side(s)),
            Self::Brow(s) => format!("{} brow", side(s)),
            Self::EyeAndBrow(s) => format!("{} eye+brow", side(s)),
        }
    }
}

impl std::fmt::Display for PartKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let side = |s: &Side| match s {
            Side::Left => "left",
            Side::Right => "right",
        };
        match self {
            Self::MouthAndJaw => write!(f, "mouth and jaw"),
            Self::Eye(s) => write!(f, "{} eye", side(s)),
            Self::Brow(s) => write!(f, "{} brow", side(s)),
            Self::EyeAndBrow(s) => write!(f, "{} eye and brow", side(s)),
        }
    }
}

impl Serialize for PartKind {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

/// One part of a face.
#[derive(Debug, Clone, PartialEq)]
pub struct FacePart {
    /// Which part.
    pub kind: PartKind,
    /// Its vertices (rig indices, ascending).
    pub vertices: Vec<u32>,
    /// Its shapes (rig indices, ascending): the channels its weight error is taken over.
    pub shapes: Vec<usize>,
    /// Its range of motion: the mean over its vertices of the largest offset any of its shapes
    /// gives the vertex at full weight (rig units).
    pub range: f32,
}

/// The parts of one rig's face ([`FaceParts::of`]), in a fixed order: mouth and jaw, then
/// the character's right side (brow, eye), then its left.
#[derive(Debug, Clone, PartialEq)]
pub struct FaceParts {
    parts: Vec<FacePart>,
    vertex_count: usize,
}

impl FaceParts {
    /// The parts of `rig`'s face (see the module's overview). Fails where the rig's regions
    /// cannot be found (a rig whose shapes change too few pixels of its view).
    pub fn of(rig: &Rig) -> Result<Self> {
        let view = View::new(crate::regions::ANALYSIS_SIDE, false);
        let regions = find_regions(rig, &view, 3)?;
        let on = view.on(rig);
        let scene = on.scene(None);
        let projector = scene.camera.projector(raster::ImagePlane::of(on.settings()));
        let (width, height) = (on.settings().width as f32, on.settings().height as f32);
        let model = scene.model;
        let frame: Vec<[f32; 2]> = rig
            .neutral()
            .iter()
            .map(|&p| {
                let s = projector.project(model.position + model.scale * glam::Vec3::from(p));
                [s.x / width, s.y / height]
            })
            .collect();
        // Regions by place: the lowest is the mouth and jaw; the others, by the frame's x, are
        // the character's right eye then its left.
        let mut order: Vec<usize> = (0..regions.len()).collect();
        order.sort_by(|&a, &b| regions[a].centre[1].total_cmp(&regions[b].centre[1]));
        let mouth = order[regions.len() - 1];
        let mut eyes: Vec<usize> = order[..regions.len() - 1].to_vec();
        eyes.sort_by(|&a, &b| regions[a].centre[0].total_cmp(&regions[b].centre[0]));
        // Each moved vertex of each shape goes to one of the shape's regions: the one whose box
        // holds it, else the nearest box.
        let largest: Vec<f32> = rig.shapes().iter().map(|s| s.delta.max_offset()).collect();
        let mut moved: Vec<Vec<Moved>> = vec![Vec::new(); regions.len()];
        for (shape, s) in rig.shapes().iter().enumerate() {
            let homes: Vec<usize> =
                (0..regions.len()).filter(|&r| regions[r].shapes.contains(&shape)).collect();
            if homes.is_empty() || largest[shape] <= 0.0 {
                continue;
            }
            let mut per_home: Vec<Vec<(u32, f32)>> = vec![Vec::new(); homes.len()];
            for (v, length) in offsets(&s.delta) {
                if length < PART_FRACTION * largest[shape] {
                    continue;
                }
                let [x, y] = frame[v as usize];
                let home = (0..homes.len())
                    .min_by(|&a, &b| {
                        box_distance(&regions[homes[a]], x, y).total_cmp(&box_distance(
                            &regions[homes[b]],
                            x,
                            y,
                        ))
                    })
                    .expect("a shape with a region");
                per_home[home].push((v, length));
            }
            for (h, vertices) in homes.iter().zip(per_home) {
                if !vertices.is_empty() {
                    moved[*h].push((shape, vertices));
                }
            }
        }
        let mut parts = Vec::new();
        if let Some(part) = part_of(PartKind::MouthAndJaw, &moved[mouth], rig.vertex_count()) {
            parts.push(part);
        }
        for (r, side) in eyes.iter().zip([Side::Right, Side::Left]) {
            let shapes = &moved[*r];
            match split_by_height(shapes, &frame, &regions[*r]) {
                Some((brow, eye)) => {
                    parts.extend(part_of(PartKind::Brow(side), &brow, rig.vertex_count()));
                    parts.extend(part_of(PartKind::Eye(side), &eye, rig.vertex_count()));
                }
                None => parts.extend(part_of(PartKind::EyeAndBrow(side), shapes, rig.vertex_count())),
            }
        }
        if parts.is_empty() {
            fail!("{}: no shape moves a vertex of its face's regions", rig.name());
        }
        Ok(Self { parts, vertex_count: rig.vertex_count() })
    }

    /// The parts, in [`FaceParts`]'s order.
    pub fn parts(&self) -> &[FacePart] {
        &self.parts
    }

    /// Per shape of a rig of `shape_count` shapes: whether a part whose kind `pick` chooses
    /// holds it.
    pub fn shapes_in(&self, shape_count: usize, pick: impl Fn(PartKind) -> bool) -> Vec<bool> {
        let mut marked = vec![false; shape_count];
        for part in self.parts.iter().filter(|p| pick(p.kind)) {
            for &s in &part.shapes {
                marked[s] = true;
            }
        }
        marked
    }

    /// The vertex count of the rig they were found on.
    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }

    /// Each part's mean of `per_vertex` (a value per rig vertex) over its vertices.
    pub fn means(&self, per_vertex: &[f32]) -> Vec<f32> {
        debug_assert_eq!(per_vertex.len(), self.vertex_count);
        self.parts
            .iter()
            .map(|p| {
                p.vertices.iter().map(|&v| per_vertex[v as usize] as f64).sum::<f64>() as f32
                    / p.vertices.len().max(1) as f32
            })
            .collect()
    }
}

impl FacePart {
    /// Whether a take holds this part still: the neutral pose's error there (what the take
    /// moves it) is under [`STILL_FRACTION`] of its range of motion.
    pub fn is_still(&self, neutral_error: f32) -> bool {
        neutral_error < STILL_FRACTION * self.range
    }

    /// A method's figure here on a take: the share of the neutral's error it removes where the
    /// take moves the part; where the take holds it still, the ratio to a near-zero neutral
    /// error means nothing (any motion is error), so its error over the part's range of motion.
    pub fn figure(&self, error: f32, neutral_error: f32) -> PartFigure {
        if self.is_still(neutral_error) {
            PartFigure::StillError(error / self.range.max(f32::MIN_POSITIVE))
        } else {
            PartFigure::Removed(1.0 - error / neutral_error)
        }
    }
}

/// How a method did in one part of a take ([`FacePart::figure`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PartFigure {
    /// The take moves the part: the share of the neutral pose's error there the method removes
    /// (1 = exact, 0 = no better than not moving, negative = worse).
    Removed(f32),
    /// The take holds the part still: the method's mean error there over the part's range of
    /// motion (0 = still, as it should be).
    StillError(f32),
}

impl PartFigure {
    /// The share removed, where the part moves.
    pub fn removed(self) -> Option<f32> {
        match self {
            Self::Removed(r) => Some(r),
            Self::StillError(_) => None,
        }
    }
}

impl std::fmt::Display for PartFigure {
    /// `42.0%` removed, or `still +3.1%` of the range.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Removed(r) => write!(f, "{:.1}%", 100.0 * r),
            Self::StillError(e) => write!(f, "still +{:.1}%", 100.0 * e),
        }
    }
}

/// A shape and the vertices it moves in one region, each with the length of its offset there.
type Moved = (usize, Vec<(u32, f32)>);

/// Every offset of `delta` as (vertex, length).
fn offsets(delta: &Delta) -> Vec<(u32, f32)> {
    let length = |o: &[f32; 3]| (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt();
    match delta {
        Delta::Dense(d) => d.iter().enumerate().map(|(v, o)| (v as u32, length(o))).collect(),
        Delta::Sparse { indices, offsets } => {
            indices.iter().zip(offsets).map(|(&v, o)| (v, length(o))).collect()
        }
    }
}

/// How far frame point `(x, y)` lies outside `region`'s box (0 inside).
fn box_distance(region: &Region, x: f32, y: f32) -> f32 {
    let [x0, y0, x1, y1] = region.bounds;
    let dx = (x0 - x).max(0.0).max(x - x1);
    let dy = (y0 - y).max(0.0).max(y - y1);
    dx.hypot(dy)
}

/// A part from its shapes' moved vertices; `None` when they move none.
fn part_of(kind: PartKind, shapes: &[Moved], vertex_count: usize) -> Option<FacePart> {
    let mut reach = vec![0.0f32; vertex_count];
    for (_, vertices) in shapes {
        for &(v, length) in vertices {
            reach[v as usize] = reach[v as usize].max(length);
        }
    }
    let vertices: Vec<u32> = (0..vertex_count as u32).filter(|&v| reach[v as usize] > 0.0).collect();
    if vertices.is_empty() {
        return None;
    }
    let range =
        vertices.iter().map(|&v| reach[v as usize] as f64).sum::<f64>() as f32 / vertices.len() as f32;
    let mut ids: Vec<usize> = shapes.iter().map(|s| s.0).collect();
    ids.sort_unstable();
    Some(FacePart { kind, vertices, shapes: ids, range })
}

/// An eye region's shapes as (brow, eye) by the mean frame height of the vertices each moves:
/// the shapes fall into three height groups — brow, upper lid, lower lid and cheek — found as
/// the split with the least spread within the groups (each shape weighted by the vertices it
/// moves there); the top group is the brow when its mean
/// height lies at least [`BROW_GAP`] of the box's height above the next group's. `None` when
/// it does not (the region's shapes are one eye and brow).
fn split_by_height(
    shapes: &[Moved],
    frame: &[[f32; 2]],
    region: &Region,
) -> Option<(Vec<Moved>, Vec<Moved>)> {
    if shapes.len() < 2 {
        return None;
    }
    // (height, shape, weight): each shape weighs as many vertices as it moves here, so a shape
    // that reaches the region with a few vertices does not make a group of its own.
    let mut heights: Vec<(f32, usize, f32)> = shapes
        .iter()
        .enumerate()
        .map(|(i, (_, vertices))| {
            let total: f32 = vertices.iter().map(|v| v.1).sum();
            let height = vertices.iter().map(|&(v, w)| frame[v as usize][1] * w).sum::<f32>() / total;
            (height, i, vertices.len() as f32)
        })
        .collect();
    // Frame y grows downwards: the first are the highest.
    heights.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mean = |s: &[(f32, usize, f32)]| {
        s.iter().map(|h| h.0 * h.2).sum::<f32>() / s.iter().map(|h| h.2).sum::<f32>().max(f32::MIN_POSITIVE)
    };
    let spread = |s: &[(f32, usize, f32)]| {
        let m = mean(s);
        s.iter().map(|h| h.2 * (h.0 - m).powi(2)).sum::<f32>()
    };
    let n = heights.len();
    // Cuts `a < b`: groups `..a`, `a..b`, `b..` (the last empty with two shapes).
    let cuts = (1..n).flat_map(|a| (a + 1..=n).map(move |b| (a, b))).filter(|&(_, b)| n < 3 || b < n);
    let (cut, next) = cuts
        .min_by(|&(a, b), &(c, d)| {
            let cost =
                |a: usize, b: usize| spread(&heights[..a]) + spread(&heights[a..b]) + spread(&heights[b..]);
            cost(a, b).total_cmp(&cost(c, d))
        })
        .expect("two shapes or more");
    let box_height = region.bounds[3] - region.bounds[1];
    if mean(&heights[cut..next]) - mean(&heights[..cut]) < BROW_GAP * box_height {
        return None;
    }
    let group = |s: &[(f32, usize, f32)]| s.iter().map(|&(_, i, _)| shapes[i].clone()).collect();
    Some((group(&heights[..cut]), group(&heights[cut..])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_faces_have_a_mouth_and_two_sides() {
        for name in blendshape::procedural::BUILTIN_NAMES {
            let face = blendshape::procedural::builtin(name).unwrap();
            let parts = FaceParts::of(&face.rig).unwrap();
            let kinds: Vec<PartKind> = parts.parts().iter().map(|p| p.kind).collect();
            assert_eq!(kinds[0], PartKind::MouthAndJaw, "{name}: {kinds:?}");
            for side in [Side::Left, Side::Right] {
                assert!(kinds.contains(&PartKind::Eye(side)), "{name}: no {side:?} eye in {kinds:?}");
                assert!(kinds.contains(&PartKind::Brow(side)), "{name}: no {side:?} brow in {kinds:?}");
            }
            let names: Vec<&str> = face.rig.shape_names().collect();
            for part in parts.parts() {
                assert!(part.range > 0.0 && !part.vertices.is_empty(), "{name}: {}", part.kind);
                for &s in &part.shapes {
                    // Name-free, but it must agree with the names the built-in rigs carry.
                    let n = names[s].to_ascii_lowercase();
                    let ok = match part.kind {
                        PartKind::MouthAndJaw => !n.contains("brow") && !n.contains("eye"),
                        PartKind::Brow(_) => n.contains("brow"),
                        PartKind::Eye(_) => n.contains("eye") || n.contains("cheek") || n.contains("nose"),
                        PartKind::EyeAndBrow(_) => !n.contains("jaw") && !n.contains("mouth"),
                    };
                    assert!(ok, "{name}: {} holds {n}", part.kind);
                }
            }
        }
    }
}
