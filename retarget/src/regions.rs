//! Facial regions found from a rig itself: where each shape changes the image, grouped into
//! a few regions (by default three: the mouth and jaw, and each eye with its brow), each with a
//! box that covers its full range of motion. Regions of two rigs pair by their layout in the
//! frame — never by shape names — so a patch network can translate the left eye to the left
//! eye (issue #18, local-patch reenactment).
//!
//! ```
//! use retarget::view::View;
//! use retarget::regions::{find_regions, pair_regions};
//! # fn main() -> retarget::Result<()> {
//! let ada = blendshape::procedural::builtin("ada").unwrap();
//! let ben = blendshape::procedural::builtin("ben").unwrap();
//! let view = View::new(64, true);
//! let (a, b) = (find_regions(&ada.rig, &view, 3)?, find_regions(&ben.rig, &view, 3)?);
//! let pairs = pair_regions(&a, &b)?;
//! assert_eq!(pairs.len(), 3);
//! # Ok(()) }
//! ```

use crate::error::{fail, ResultExt};
use crate::view::View;
use crate::{Pair, Result};
use blendshape::Rig;
use serde::{Deserialize, Serialize};

/// Side of the renders regions are measured on (regions are in frame units, so this only
/// sets their precision).
pub const ANALYSIS_SIDE: usize = 128;
/// A pixel belongs to a shape's footprint where the shape at full weight changes it by more
/// than this (linear RGB, mean over channels).
pub const CHANGE_THRESHOLD: f32 = 0.02;
/// Each region's box is padded by this fraction of its size per side.
pub const REGION_PAD: f32 = 0.1;
/// The most regions [`find_regions`] makes (pairing tries every permutation).
pub const MAX_REGIONS: usize = 6;

/// A box of the frame, `[x0, y0, x1, y1]` in frame units (0..1, y down).
pub type FrameBox = [f32; 4];

/// One region of a rig's frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Region {
    /// The square box `[x0, y0, x1, y1]` in frame units (0..1, y down): every pixel its shapes
    /// change at full weight, padded by [`REGION_PAD`], squared, inside the frame.
    pub bounds: [f32; 4],
    /// Where the region's change is, weighted by how much (frame units).
    pub centre: [f32; 2],
    /// How much of the image its shapes change inside it (sum over their footprints).
    pub activity: f32,
    /// Its shapes (rig indices, [`MEMBER_SHARE`]), most active in it first.
    pub shapes: Vec<usize>,
}

impl Region {
    /// The patch view of this region: `view`'s frame inside the box, at `side²` pixels.
    pub fn view(&self, view: &View, side: usize) -> View {
        view.windowed(self.bounds, side)
    }

    /// Whether frame point `(x, y)` lies in the box.
    pub fn contains(&self, x: f32, y: f32) -> bool {
        let [x0, y0, x1, y1] = self.bounds;
        (x0..=x1).contains(&x) && (y0..=y1).contains(&y)
    }
}

/// `count` regions of `rig` in `view` (without its jitter): the pixels some shape at full
/// weight changes against the neutral render (each shape's footprint), clustered by their
/// layout (upper and lower part, the upper split across), every shape weighing the same
/// however many pixels it moves — so the few-pixel eye shapes hold their own against the wide
/// lower face. Each region's box covers most of its pixels' change ([`EXTENT_TRIM`]) and the
/// footprints of the shapes that live in it ([`HOME_SHARE`], centred in it), up to the
/// neighbouring regions' own pixels. A shape belongs to every region holding at least
/// [`MEMBER_SHARE`] of its change (a bilateral blink belongs to both eyes).
pub fn find_regions(rig: &Rig, view: &View, count: usize) -> Result<Vec<Region>> {
    if !(1..=MAX_REGIONS).contains(&count) {
        fail!(Settings, "regions: 1 to {MAX_REGIONS}, not {count}");
    }
    let side = ANALYSIS_SIDE;
    // Regions are where shapes change the shaded image, whatever images `view` makes.
    let analysis = View { size: side, encoding: crate::view::ImageEncoding::LinearRgb8, ..view.unjittered() };
    analysis.validate()?;
    let on_rig = analysis.on(rig);
    let mut renderer = raster::Renderer::new();
    let k = rig.shape_count();
    // Frames, not encoded bytes: a pixel counts only where both renders cover it, so the
    // edges of a cut-out face mesh sliding over the background do not read as expression
    // (and a silhouette's motion, the chin's as the jaw opens, is left to the box's padding).
    let (scene, settings) = (on_rig.scene(None), *on_rig.settings());
    let mut render = |weights: &[f32]| -> Result<raster::Frame> {
        let positions = rig.evaluate(weights)?;
        Ok(renderer.render(&raster::Mesh::new(&positions, rig.triangles()), &scene, &settings)?)
    };
    let neutral = render(&vec![0.0; k])?;
    let mut footprints = Vec::new();
    for shape in 0..k {
        let mut weights = vec![0.0; k];
        weights[shape] = 1.0;
        let image = render(&weights)?;
        let pixels: Vec<(usize, f32)> = (0..side * side)
            .filter(|&p| image.alpha[p] >= 0.999 && neutral.alpha[p] >= 0.999)
            .filter_map(|p| {
                let d = (image.color[p] - neutral.color[p]).abs();
                let change = (d.x + d.y + d.z) / 3.0;
                (change > CHANGE_THRESHOLD).then_some((p, change))
            })
            .collect();
        // The shape's core: where it changes the image by a good part of its largest change
        // (a shape that shifts the whole head's shading slightly is not a whole-frame region).
        let most = pixels.iter().map(|p| p.1).fold(0.0f32, f32::max);
        let core: Vec<(usize, f32)> = pixels.into_iter().filter(|p| p.1 >= CORE_FRACTION * most).collect();
        if !core.is_empty() {
            footprints.push((shape, core));
        }
    }
    // Every shape weighs the same, spread over its footprint: eyes and brows, small but driven
    // by many shapes, hold their own against the wide lower face.
    // Boxes weigh each pixel by the change on it, so a shape of a few pixels far away does
    // not stretch one.
    let (mut cover, mut change) = (vec![0.0f32; side * side], vec![0.0f32; side * side]);
    for (_, pixels) in &footprints {
        for &(p, c) in pixels {
            cover[p] += 1.0 / pixels.len() as f32;
            change[p] += c;
        }
    }
    let moving: Vec<bool> = cover.iter().map(|&c| c > 0.0).collect();
    let points: Vec<[f32; 2]> = (0..side * side)
        .filter(|&p| moving[p])
        .map(|p| [((p % side) as f32 + 0.5) / side as f32, ((p / side) as f32 + 0.5) / side as f32])
        .collect();
    let point_weights: Vec<f32> = cover.iter().copied().filter(|&c| c > 0.0).collect();
    let point_change: Vec<f32> = (0..side * side).filter(|&p| moving[p]).map(|p| change[p]).collect();
    if points.len() < count * 4 {
        fail!(
            "{}: its shapes change only {} pixels of {analysis}: too few for {count} regions",
            rig.name(),
            points.len()
        );
    }
    let assignment = layout_clusters(&points, &point_weights, count);
    let mut label = vec![usize::MAX; side * side];
    for ((p, _), &a) in (0..side * side).filter(|&p| moving[p]).zip(&points).zip(&assignment) {
        label[p] = a;
    }
    // Share of each shape's change in each region.
    let shares: Vec<Vec<f32>> = footprints
        .iter()
        .map(|(_, pixels)| {
            let total: f32 = pixels.iter().map(|p| p.1).sum();
            let mut share = vec![0.0f32; count];
            for &(p, c) in pixels {
                share[label[p]] += c / total;
            }
            share
        })
        .collect();
    let pixel = |p: usize| [((p % side) as f32 + 0.5) / side as f32, ((p / side) as f32 + 0.5) / side as f32];
    let mut regions = Vec::new();
    // Each region's own pixels: their centre and (trimmed) extent.
    let own: Vec<([f32; 2], [f32; 2], [f32; 2])> = (0..count)
        .map(|r| {
            let mine: Vec<([f32; 2], f32)> = points
                .iter()
                .zip(&point_change)
                .zip(&assignment)
                .filter(|(_, &a)| a == r)
                .map(|((pt, w), _)| (*pt, *w))
                .collect();
            let n = mine.len().max(1) as f32;
            let centre = mine.iter().fold([0.0f32; 2], |c, (p, _)| [c[0] + p[0] / n, c[1] + p[1] / n]);
            let (lo, hi) = extent(&mine, side);
            (centre, lo, hi)
        })
        .collect();
    for r in 0..count {
        let (centre, mut lo, mut hi) = own[r];
        // The footprint of each shape that lives here, centred in the region's own pixels (a
        // jaw's change reaches the chin's edge and up the cheeks), so the box covers its range
        // of motion — up to the neighbouring
        // regions' own pixels: a cheek shape that lives with an eye does not stretch the eye's
        // box over the mouth. A shape split between regions (one blink for both eyes) adds
        // only its pixels here.
        let (mut grown_lo, mut grown_hi) = (lo, hi);
        for (pixels, share) in footprints.iter().map(|f| &f.1).zip(&shares) {
            let weighted: Vec<([f32; 2], f32)> = pixels.iter().map(|&(p, c)| (pixel(p), c)).collect();
            let total: f32 = weighted.iter().map(|p| p.1).sum();
            let mid = weighted
                .iter()
                .fold([0.0f32; 2], |m, (p, c)| [m[0] + p[0] * c / total, m[1] + p[1] * c / total]);
            let centred = (lo[0]..=hi[0]).contains(&mid[0]) && (lo[1]..=hi[1]).contains(&mid[1]);
            if share[r] >= HOME_SHARE && centred {
                let (a, b) = extent(&weighted, side);
                grown_lo = [grown_lo[0].min(a[0]), grown_lo[1].min(a[1])];
                grown_hi = [grown_hi[0].max(b[0]), grown_hi[1].max(b[1])];
            }
        }
        for (q, &(other, other_lo, other_hi)) in own.iter().enumerate() {
            if q == r {
                continue;
            }
            // Clip along the axis that separates the two regions' centres most.
            let axis = if (other[0] - centre[0]).abs() >= (other[1] - centre[1]).abs() { 0 } else { 1 };
            if other[axis] > centre[axis] {
                grown_hi[axis] = grown_hi[axis].min(other_lo[axis].max(hi[axis]));
            } else {
                grown_lo[axis] = grown_lo[axis].max(other_hi[axis].min(lo[axis]));
            }
        }
        (lo, hi) = (grown_lo, grown_hi);
        let mut members: Vec<(usize, f32)> = footprints
            .iter()
            .filter_map(|(shape, pixels)| {
                let total: f32 = pixels.iter().map(|p| p.1).sum();
                let inside: f32 = pixels.iter().filter(|p| label[p.0] == r).map(|p| p.1).sum();
                (inside >= MEMBER_SHARE * total).then_some((*shape, inside))
            })
            .collect();
        members.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        regions.push(Region {
            bounds: square_box(lo, hi),
            centre,
            activity: members.iter().map(|m| m.1).sum(),
            shapes: members.iter().map(|m| m.0).collect(),
        });
    }
    // A stable order: top to bottom, then left to right, by centre.
    regions.sort_by(|a, b| a.centre[1].total_cmp(&b.centre[1]).then(a.centre[0].total_cmp(&b.centre[0])));
    Ok(regions)
}

/// Where most of a weighted set of pixel centres lies: per axis, from the weighted
/// [`EXTENT_TRIM`] quantile to the `1 − EXTENT_TRIM` one, widened by half a pixel (a few faint
/// pixels of shading far from a shape's change do not stretch its box across the face).
fn extent(points: &[([f32; 2], f32)], side: usize) -> ([f32; 2], [f32; 2]) {
    let half = 0.5 / side as f32;
    let total: f32 = points.iter().map(|p| p.1).sum();
    let mut lo = [f32::INFINITY; 2];
    let mut hi = [f32::NEG_INFINITY; 2];
    for axis in 0..2 {
        let mut sorted: Vec<(f32, f32)> = points.iter().map(|(p, w)| (p[axis], *w)).collect();
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        let quantile = |q: f32| {
            let mut seen = 0.0;
            for &(v, w) in &sorted {
                seen += w;
                if seen >= q * total {
                    return v;
                }
            }
            sorted.last().map_or(f32::NAN, |s| s.0)
        };
        if !sorted.is_empty() {
            lo[axis] = quantile(EXTENT_TRIM) - half;
            hi[axis] = quantile(1.0 - EXTENT_TRIM) + half;
        }
    }
    (lo, hi)
}

/// Share of a footprint's change (or a cluster's weight) left outside its box on each side.
pub const EXTENT_TRIM: f32 = 0.01;
/// A shape's footprint is where it changes the image by at least this fraction of its largest
/// change (and more than [`CHANGE_THRESHOLD`]).
pub const CORE_FRACTION: f32 = 0.25;
/// A shape belongs to a region holding at least this share of its change.
pub const MEMBER_SHARE: f32 = 0.2;
/// A shape lives in a region holding at least this share of its change: the region's box
/// covers its whole footprint.
pub const HOME_SHARE: f32 = 0.6;

/// Cluster of each point in the layout a frontal view of a face shows: the changing pixels
/// split into an upper and a lower part (weighted 2-means on height), the lower part one region
/// (mouth and jaw), the upper part split across into `count − 1` (each eye with its brow).
/// Plain k-means over the whole face splits the wide, heavily driven lower face in two before
/// it separates the eyes (ICT-FaceKit's regions, measured).
fn layout_clusters(points: &[[f32; 2]], weights: &[f32], count: usize) -> Vec<usize> {
    if count == 1 {
        return vec![0; points.len()];
    }
    let heights: Vec<[f32; 2]> = points.iter().map(|p| [0.0, p[1]]).collect();
    let halves = cluster(&heights, weights, 2);
    // Which half is lower (larger y).
    let mean_y = |h: usize| {
        let (mut s, mut m) = (0.0f32, 0.0f32);
        for ((p, w), _) in points.iter().zip(weights).zip(&halves).filter(|(_, &a)| a == h) {
            s += w * p[1];
            m += w;
        }
        s / m.max(f32::MIN_POSITIVE)
    };
    let lower = if mean_y(0) > mean_y(1) { 0 } else { 1 };
    let upper: Vec<usize> = (0..points.len()).filter(|&i| halves[i] != lower).collect();
    let across: Vec<[f32; 2]> = upper.iter().map(|&i| [points[i][0], 0.0]).collect();
    let upper_weights: Vec<f32> = upper.iter().map(|&i| weights[i]).collect();
    let split = if across.len() >= count - 1 {
        cluster(&across, &upper_weights, count - 1)
    } else {
        vec![0; across.len()]
    };
    let mut assignment = vec![count - 1; points.len()];
    for (&i, &c) in upper.iter().zip(&split) {
        assignment[i] = c;
    }
    assignment
}

/// Cluster of each point: k-means (Lloyd, centres weighted by `weights`) started from the point farthest from the points'
/// mean and then, one by one, the point farthest from the starts so far.
fn cluster(points: &[[f32; 2]], weights: &[f32], count: usize) -> Vec<usize> {
    let d2 = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let n = points.len() as f32;
    let mean = points.iter().fold([0.0f32; 2], |m, p| [m[0] + p[0] / n, m[1] + p[1] / n]);
    let farthest_from = |centres: &[[f32; 2]]| -> [f32; 2] {
        *points
            .iter()
            .max_by(|a, b| {
                let near = |p: &[f32; 2]| centres.iter().map(|&c| d2(*p, c)).fold(f32::INFINITY, f32::min);
                near(a).total_cmp(&near(b))
            })
            .expect("points")
    };
    let mut centres = vec![farthest_from(&[mean])];
    while centres.len() < count {
        let next = farthest_from(&centres);
        centres.push(next);
    }
    let nearest = |p: [f32; 2], centres: &[[f32; 2]]| {
        (0..centres.len()).min_by(|&a, &b| d2(p, centres[a]).total_cmp(&d2(p, centres[b]))).expect("centres")
    };
    let mut assignment: Vec<usize> = points.iter().map(|&p| nearest(p, &centres)).collect();
    for _ in 0..100 {
        for (r, centre) in centres.iter_mut().enumerate() {
            let (mut sum, mut m) = ([0.0f32; 2], 0.0f32);
            for ((p, w), _) in points.iter().zip(weights).zip(&assignment).filter(|(_, &a)| a == r) {
                sum = [sum[0] + w * p[0], sum[1] + w * p[1]];
                m += w;
            }
            if m > 0.0 {
                *centre = [sum[0] / m, sum[1] / m];
            }
        }
        let next: Vec<usize> = points.iter().map(|&p| nearest(p, &centres)).collect();
        if next == assignment {
            break;
        }
        assignment = next;
    }
    assignment
}

/// `[lo, hi]` padded by [`REGION_PAD`] per side, grown to a square about its centre, and moved
/// (then, if still too large, clipped) into the unit frame.
fn square_box(lo: [f32; 2], hi: [f32; 2]) -> [f32; 4] {
    let size = (hi[0] - lo[0]).max(hi[1] - lo[1]) * (1.0 + 2.0 * REGION_PAD);
    let side = size.min(1.0);
    let centre = [(lo[0] + hi[0]) * 0.5, (lo[1] + hi[1]) * 0.5];
    let start = |c: f32| (c - side * 0.5).clamp(0.0, 1.0 - side);
    let (x0, y0) = (start(centre[0]), start(centre[1]));
    [x0, y0, x0 + side, y0 + side]
}

/// A part of the face in the default three-region layout, found by where it lies in the frame.
/// Written and read (command line, bundles) by the names in [`FacialPart::NAMES`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum FacialPart {
    /// The mouth and jaw: the lowest region.
    Mouth,
    /// The face's own left eye and brow (on the image's right).
    LeftEye,
    /// The face's own right eye and brow (on the image's left).
    RightEye,
}

impl FacialPart {
    /// Every part and its name.
    pub const NAMES: [(Self, &'static str); 3] =
        [(Self::Mouth, "mouth"), (Self::LeftEye, "left-eye"), (Self::RightEye, "right-eye")];

    /// Its name: `mouth`, `left-eye` or `right-eye`.
    pub fn name(self) -> &'static str {
        Self::NAMES.iter().find(|(part, _)| *part == self).map_or("", |(_, name)| name)
    }
}

impl std::str::FromStr for FacialPart {
    type Err = crate::Error;
    /// `mouth`, `left-eye` or `right-eye`.
    fn from_str(s: &str) -> Result<Self> {
        match Self::NAMES.iter().find(|(_, name)| *name == s) {
            Some((part, _)) => Ok(*part),
            None => fail!(Settings, "`{s}` is not a part of the face (mouth, left-eye or right-eye)"),
        }
    }
}

impl TryFrom<String> for FacialPart {
    type Error = crate::Error;
    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl From<FacialPart> for String {
    fn from(part: FacialPart) -> Self {
        part.name().into()
    }
}

impl std::fmt::Display for FacialPart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FacialPart {
    /// The index of this part among three regions from [`find_regions`]: the mouth is the one
    /// lowest in the frame, the eyes are the other two, the face's left on the image's right.
    pub fn find(self, regions: &[Region]) -> Result<usize> {
        if regions.len() != 3 {
            fail!(
                Settings,
                "facial parts are named in the three-region layout, not among {} regions",
                regions.len()
            );
        }
        let by = |axis: usize| {
            move |a: &usize, b: &usize| regions[*a].centre[axis].total_cmp(&regions[*b].centre[axis])
        };
        let mouth = (0..3).max_by(by(1)).expect("three regions");
        let eyes = (0..3).filter(|&i| i != mouth);
        Ok(match self {
            Self::Mouth => mouth,
            Self::LeftEye => eyes.max_by(by(0)).expect("two eyes"),
            Self::RightEye => eyes.min_by(by(0)).expect("two eyes"),
        })
    }
}

/// A region of the face read at a patch's resolution beside the whole face (issue #18): with
/// one, ReenactNet gains the region's patch branch (each rig's own box, found from the rigs and
/// paired by layout, [`Self::paired_views`]), and the target's BPNet reads the branch's patch
/// beside the whole face. `fit` and the demo take one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatchRecipe {
    /// The region, by its place in the three-region layout.
    pub part: FacialPart,
    /// The patch's side in pixels.
    pub side: usize,
}

impl PatchRecipe {
    /// Both rigs' patch views of this region in `view`: the source's box of the part and the
    /// target's box it pairs with by layout, after writing `picture` (both rigs' regions drawn,
    /// [`write_regions_picture`]).
    pub fn paired_views(
        &self,
        rigs: Pair<&Rig>,
        view: &View,
        picture: &std::path::Path,
    ) -> Result<Pair<View>> {
        let rigs = [rigs.source, rigs.target];
        let regions = [find_regions(rigs[0], view, 3)?, find_regions(rigs[1], view, 3)?];
        let pairs = pair_regions(&regions[0], &regions[1])?;
        if let Some(dir) = picture.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        write_regions_picture(rigs, [&regions[0], &regions[1]], &pairs, view, picture)?;
        let which = self.part.find(&regions[0])?;
        Ok(Pair {
            source: regions[0][which].view(view, self.side),
            target: regions[1][pairs[which]].view(view, self.side),
        })
    }
}

/// For each region of `a`, the region of `b` it pairs with: the one-to-one assignment that
/// best matches the regions' layouts (centres shifted to their mean and scaled by their spread,
/// so rigs framed differently still pair eye with eye; every permutation is tried).
pub fn pair_regions(a: &[Region], b: &[Region]) -> Result<Vec<usize>> {
    if a.len() != b.len() || a.is_empty() || a.len() > MAX_REGIONS {
        fail!(Mismatch, "{} regions do not pair with {} (1 to {MAX_REGIONS} each)", a.len(), b.len());
    }
    let layout = |regions: &[Region]| -> Vec<[f32; 2]> {
        let (mean, spread) = layout_frame(regions);
        regions.iter().map(|r| [(r.centre[0] - mean[0]) / spread, (r.centre[1] - mean[1]) / spread]).collect()
    };
    let (la, lb) = (layout(a), layout(b));
    let cost = |p: &[usize]| -> f32 {
        p.iter()
            .enumerate()
            .map(|(i, &j)| (la[i][0] - lb[j][0]).powi(2) + (la[i][1] - lb[j][1]).powi(2))
            .sum()
    };
    let mut best: Option<(f32, Vec<usize>)> = None;
    let mut perm: Vec<usize> = (0..a.len()).collect();
    permutations(&mut perm, 0, &mut |p| {
        let c = cost(p);
        if best.as_ref().is_none_or(|(b, _)| c < *b) {
            best = Some((c, p.to_vec()));
        }
    });
    Ok(best.expect("at least one permutation").1)
}

/// The mean of the regions' centres and their spread about it (root mean square distance): a
/// face's position and size in the frame, without landmarks.
fn layout_frame(regions: &[Region]) -> ([f32; 2], f32) {
    let n = regions.len().max(1) as f32;
    let mean = regions.iter().fold([0.0f32; 2], |m, r| [m[0] + r.centre[0] / n, m[1] + r.centre[1] / n]);
    let spread = (regions
        .iter()
        .map(|r| (r.centre[0] - mean[0]).powi(2) + (r.centre[1] - mean[1]).powi(2))
        .sum::<f32>()
        / n)
        .sqrt()
        .max(1e-6);
    (mean, spread)
}

/// Boxes for paired regions (`pairs` from [`pair_regions`]) that show the same part of each
/// face: each pair's two boxes are square, centred on their regions' centres (where the
/// change is), and of one size relative to each face's [`layout_frame`] spread — the smallest
/// that holds both regions' own boxes. Patches of two rigs then differ by the faces'
/// proportions, not by where each region's box happened to end.
pub fn matched_boxes(a: &[Region], b: &[Region], pairs: &[usize]) -> Result<(Vec<FrameBox>, Vec<FrameBox>)> {
    if a.len() != b.len() || pairs.len() != a.len() || pairs.iter().any(|&j| j >= b.len()) {
        fail!(Mismatch, "{} regions, {} regions and {} pairs do not match", a.len(), b.len(), pairs.len());
    }
    let (spread_a, spread_b) = (layout_frame(a).1, layout_frame(b).1);
    // Half the side a box centred on `r.centre` needs to hold `r`'s own box.
    let reach = |r: &Region| {
        let [x0, y0, x1, y1] = r.bounds;
        let [cx, cy] = r.centre;
        (cx - x0).max(x1 - cx).max(cy - y0).max(y1 - cy)
    };
    let square = |c: [f32; 2], half: f32| [c[0] - half, c[1] - half, c[0] + half, c[1] + half];
    let (mut boxes_a, mut boxes_b) = (Vec::new(), Vec::new());
    for (ra, &j) in a.iter().zip(pairs) {
        let rb = &b[j];
        let relative = (reach(ra) / spread_a).max(reach(rb) / spread_b);
        boxes_a.push(square(ra.centre, relative * spread_a));
        boxes_b.push(square(rb.centre, relative * spread_b));
    }
    let mut in_b_order = vec![[0.0; 4]; b.len()];
    for (i, &j) in pairs.iter().enumerate() {
        in_b_order[j] = boxes_b[i];
    }
    Ok((boxes_a, in_b_order))
}

fn permutations(items: &mut [usize], at: usize, visit: &mut impl FnMut(&[usize])) {
    if at == items.len() {
        visit(items);
        return;
    }
    for i in at..items.len() {
        items.swap(at, i);
        permutations(items, at + 1, visit);
        items.swap(at, i);
    }
}

/// `frame` with each region's box drawn in its colour (pairs share a colour when `colours`
/// give the same index): a two-pixel outline.
pub fn draw_regions(frame: &mut raster::Frame, regions: &[Region], colours: &[usize]) {
    const PALETTE: [[f32; 3]; 6] = [
        [1.0, 0.2, 0.2],
        [0.2, 0.9, 0.2],
        [0.3, 0.5, 1.0],
        [1.0, 0.9, 0.1],
        [0.9, 0.3, 0.9],
        [0.1, 0.9, 0.9],
    ];
    let (w, h) = (frame.width, frame.height);
    for (region, &c) in regions.iter().zip(colours) {
        let colour = glam::Vec3::from(PALETTE[c % PALETTE.len()]);
        let [x0, y0, x1, y1] = region.bounds;
        let px = |v: f32, n: usize| ((v * n as f32) as usize).min(n - 1);
        let (x0, x1, y0, y1) = (px(x0, w), px(x1, w), px(y0, h), px(y1, h));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let edge = x <= x0 + 1 || x + 1 >= x1 || y <= y0 + 1 || y + 1 >= y1;
                if edge {
                    frame.color[y * w + x] = colour;
                    frame.alpha[y * w + x] = 1.0;
                }
            }
        }
    }
}

/// Writes `path`: both rigs' neutral renders in `view` at 256² with their regions drawn, paired
/// regions in one colour (`pairs` from [`pair_regions`]).
pub fn write_regions_picture(
    rigs: [&Rig; 2],
    regions: [&[Region]; 2],
    pairs: &[usize],
    view: &View,
    path: &std::path::Path,
) -> Result<()> {
    let shown = View { size: 256, encoding: crate::view::ImageEncoding::LinearRgb8, ..view.unjittered() };
    let mut renderer = raster::Renderer::new();
    let mut row = Vec::new();
    for (side, (rig, regions)) in rigs.iter().zip(regions).enumerate() {
        let on_rig = shown.on(rig);
        let scene = on_rig.scene(None);
        let positions = rig.evaluate(&vec![0.0; rig.shape_count()])?;
        let mut frame =
            renderer.render(&raster::Mesh::new(&positions, rig.triangles()), &scene, on_rig.settings())?;
        let colours: Vec<usize> = if side == 0 {
            (0..regions.len()).collect()
        } else {
            (0..regions.len()).map(|j| pairs.iter().position(|&p| p == j).unwrap_or(j)).collect()
        };
        draw_regions(&mut frame, regions, &colours);
        row.push(frame);
    }
    raster::write_png(&crate::strip(&[row]), path, raster::ColorEncoding::Srgb)?;
    Ok(())
}
