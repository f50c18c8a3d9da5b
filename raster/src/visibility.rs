//! Visibility: projection, back-face culling, tile binning and the tiled rasterizer that writes
//! the visibility buffer, plus the two references tests hold it to (a naive full scan and obvhs
//! primary rays).

use glam::{Vec2, Vec3, Vec3A};
use obvhs::ray::Ray;
use rayon::prelude::*;

/// Tile side in pixels.
pub const TILE: usize = 16;

/// Marks a pixel that no triangle covers.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// One pixel of the visibility buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fragment {
    /// Triangle index, or [`NO_TRIANGLE`].
    pub triangle: u32,
    /// Perspective-correct barycentrics of corners 1 and 2 (corner 0 is `1 − b1 − b2`).
    pub barycentric: [f32; 2],
    /// Camera-space depth.
    pub depth: f32,
}

impl Fragment {
    /// An empty pixel.
    pub const EMPTY: Fragment =
        Fragment { triangle: NO_TRIANGLE, barycentric: [0.0; 2], depth: f32::INFINITY };
}

/// Parameters of one rasterization: the projected triangles and the image size.
pub(crate) struct Projected {
    /// Screen position (pixels, row 0 at the top) and camera-space depth per world vertex.
    pub screen: Vec<Vec3>,
    /// Per triangle: drawable (in front of the near plane, not culled, not degenerate).
    pub drawable: Vec<bool>,
    pub width: usize,
    pub height: usize,
}

/// Projects world-space vertices ([`crate::Projector`]).
pub(crate) fn project(
    world: &[Vec3A],
    triangles: &[[u32; 3]],
    camera: &crate::Camera,
    plane: crate::ImagePlane,
    (width, height): (usize, usize),
    cull_backfaces: bool,
) -> Projected {
    let projector = camera.projector(plane);
    let screen: Vec<Vec3> = world.iter().map(|p| projector.project(Vec3::from(*p))).collect();
    let drawable = triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| screen[i as usize]);
            if a.z < camera.near || b.z < camera.near || c.z < camera.near {
                return false;
            }
            let area = edge(a.truncate(), b.truncate(), c.truncate());
            // Counter-clockwise in the world, seen from the front, is clockwise on screen
            // (y points down), i.e. negative area.
            area.is_finite() && area != 0.0 && (!cull_backfaces || area < 0.0)
        })
        .collect();
    Projected { screen, drawable, width, height }
}

/// `floor` to an integer (saturating at ±1e9 for huge or infinite screen positions, NaN to −1e9).
#[inline(always)]
#[allow(clippy::manual_clamp)] // `clamp` keeps NaN, which the unchecked conversion must not see.
fn floor_i32(x: f32) -> i32 {
    // Clamped as floats first (`max` maps NaN to the lower bound), so the conversion needs no
    // saturation checks.
    let x = x.max(-1e9).min(1e9);
    // SAFETY: `x` is finite and within ±1e9.
    let t = unsafe { x.to_int_unchecked::<i32>() };
    t - ((t as f32) > x) as i32
}

/// Twice the signed area of `(a, b, p)`; positive when `p` is left of `a → b` on screen.
#[inline(always)]
fn edge(a: Vec2, b: Vec2, p: Vec2) -> f32 {
    (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x)
}

/// Top-left rule for an edge of a triangle with positive area (after orientation fix-up):
/// pixels exactly on the edge belong to it only if it is a top or a left edge, so shared edges
/// are drawn once.
#[inline(always)]
fn owns_boundary(a: Vec2, b: Vec2) -> bool {
    let d = b - a;
    (d.y == 0.0 && d.x < 0.0) || d.y > 0.0
}

/// Rasterizes one triangle over the pixels of `[x0, x1) × [y0, y1)`, writing into `frags`
/// (row stride `stride`, origin `(ox, oy)`) where it is nearer.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn raster_triangle(
    t: u32,
    corners: [Vec3; 3],
    (x0, y0, x1, y1): (usize, usize, usize, usize),
    (ox, oy, stride): (usize, usize, usize),
    frags: &mut [Fragment],
) {
    let [a, mut b, mut c] = corners;
    // Pixel centres (x + 0.5) inside the bounding box, clipped to the region; most triangles of
    // a dense mesh cover none and stop here.
    let lo = a.truncate().min(b.truncate()).min(c.truncate());
    let hi = a.truncate().max(b.truncate()).max(c.truncate());
    let px0 = (-floor_i32(0.5 - lo.x)).max(x0 as i32);
    let py0 = (-floor_i32(0.5 - lo.y)).max(y0 as i32);
    let px1 = (floor_i32(hi.x - 0.5) + 1).min(x1 as i32);
    let py1 = (floor_i32(hi.y - 0.5) + 1).min(y1 as i32);
    if px0 >= px1 || py0 >= py1 {
        return;
    }
    let (px0, py0, px1, py1) = (px0 as usize, py0 as usize, px1 as usize, py1 as usize);
    // Orient so the area is positive; remember whether corners 1 and 2 swapped.
    let mut swapped = false;
    if edge(a.truncate(), b.truncate(), c.truncate()) < 0.0 {
        std::mem::swap(&mut b, &mut c);
        swapped = true;
    }
    let (a2, b2, c2) = (a.truncate(), b.truncate(), c.truncate());
    let area = edge(a2, b2, c2);
    let (own_a, own_b, own_c) = (owns_boundary(b2, c2), owns_boundary(c2, a2), owns_boundary(a2, b2));
    let inv = [1.0 / a.z, 1.0 / b.z, 1.0 / c.z];
    for y in py0..py1 {
        for x in px0..px1 {
            let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
            let (wa, wb, wc) = (edge(b2, c2, p), edge(c2, a2, p), edge(a2, b2, p));
            let inside = (wa > 0.0 || (wa == 0.0 && own_a))
                && (wb > 0.0 || (wb == 0.0 && own_b))
                && (wc > 0.0 || (wc == 0.0 && own_c));
            if !inside {
                continue;
            }
            // 1/z is affine on screen: perspective-correct weights are λ_i / z_i, normalised,
            // with λ_i = w_i / area (the area cancels in the weights, not in the depth).
            let (qa, qb, qc) = (wa * inv[0], wb * inv[1], wc * inv[2]);
            let r = 1.0 / (qa + qb + qc);
            let depth = area * r;
            let frag = &mut frags[(y - oy) * stride + (x - ox)];
            if depth < frag.depth {
                let (b1, b2) = if swapped { (qc * r, qb * r) } else { (qb * r, qc * r) };
                *frag = Fragment { triangle: t, barycentric: [b1, b2], depth };
            }
        }
    }
}

/// The tiled rasterizer: bins drawable triangles into `TILE × TILE` tiles, then rasterizes the
/// tiles in parallel (each tile's triangles in index order, so ties go to the lower index).
/// Stored compressed: tile `i`'s triangles are `entries[start[i]..start[i + 1]]`.
pub(crate) struct Bins {
    start: Vec<u32>,
    entries: Vec<u32>,
    pub tiles_x: usize,
}

impl Bins {
    /// Number of tiles.
    pub fn count(&self) -> usize {
        self.start.len() - 1
    }

    /// The triangles whose bounding box overlaps tile `i`, increasing.
    pub fn tile(&self, i: usize) -> &[u32] {
        &self.entries[self.start[i] as usize..self.start[i + 1] as usize]
    }
}

pub(crate) fn bin(p: &Projected, triangles: &[[u32; 3]]) -> Bins {
    let tiles_x = p.width.div_ceil(TILE);
    let tiles_y = p.height.div_ceil(TILE);
    // Per drawn triangle, its tile range; then count, prefix-sum and fill (two passes, no
    // per-tile vectors).
    let mut ranges: Vec<(u32, [u16; 4])> = Vec::with_capacity(triangles.len() / 4);
    let mut start = vec![0u32; tiles_x * tiles_y + 1];
    for (t, tri) in triangles.iter().enumerate() {
        if !p.drawable[t] {
            continue;
        }
        let [a, b, c] = tri.map(|i| p.screen[i as usize]);
        let lo = a.min(b).min(c);
        let hi = a.max(b).max(c);
        // The pixels whose centres (x + 0.5) lie in the bounding box, clipped to the image;
        // small triangles often contain no pixel centre at all: they would draw nothing.
        let (x0, x1) = ((-floor_i32(0.5 - lo.x)).max(0), floor_i32(hi.x - 0.5).min(p.width as i32 - 1));
        let (y0, y1) = ((-floor_i32(0.5 - lo.y)).max(0), floor_i32(hi.y - 0.5).min(p.height as i32 - 1));
        if x0 > x1 || y0 > y1 {
            continue;
        }
        let (tx0, ty0, tx1, ty1) =
            (x0 as usize / TILE, y0 as usize / TILE, x1 as usize / TILE, y1 as usize / TILE);
        for ty in ty0..=ty1 {
            for tx in tx0..=tx1 {
                start[ty * tiles_x + tx + 1] += 1;
            }
        }
        ranges.push((t as u32, [tx0 as u16, ty0 as u16, tx1 as u16, ty1 as u16]));
    }
    for i in 0..tiles_x * tiles_y {
        start[i + 1] += start[i];
    }
    let mut entries = vec![0u32; start[tiles_x * tiles_y] as usize];
    let mut cursor = start[..tiles_x * tiles_y].to_vec();
    for &(t, [tx0, ty0, tx1, ty1]) in &ranges {
        for ty in ty0 as usize..=ty1 as usize {
            for tx in tx0 as usize..=tx1 as usize {
                let slot = &mut cursor[ty * tiles_x + tx];
                entries[*slot as usize] = t;
                *slot += 1;
            }
        }
    }
    Bins { start, entries, tiles_x }
}

/// Rasterizes every tile into `frags` (row-major, `width × height`).
pub(crate) fn rasterize_tiled(p: &Projected, triangles: &[[u32; 3]], bins: &Bins, frags: &mut Vec<Fragment>) {
    let (w, h) = (p.width, p.height);
    frags.clear();
    frags.resize(w * h, Fragment::EMPTY);
    // Rasterize tiles into tile-local buffers in parallel, then copy rows out in order.
    let tiles: Vec<(usize, Vec<Fragment>)> = (0..bins.count())
        .into_par_iter()
        .map(|tile| {
            let (tx, ty) = (tile % bins.tiles_x, tile / bins.tiles_x);
            let (x0, y0) = (tx * TILE, ty * TILE);
            let (x1, y1) = ((x0 + TILE).min(w), (y0 + TILE).min(h));
            let mut local = vec![Fragment::EMPTY; TILE * TILE];
            for &t in bins.tile(tile) {
                let corners = triangles[t as usize].map(|i| p.screen[i as usize]);
                raster_triangle(t, corners, (x0, y0, x1, y1), (x0, y0, TILE), &mut local);
            }
            (tile, local)
        })
        .collect();
    for (tile, local) in tiles {
        let (tx, ty) = (tile % bins.tiles_x, tile / bins.tiles_x);
        let (x0, y0) = (tx * TILE, ty * TILE);
        let (x1, y1) = ((x0 + TILE).min(w), (y0 + TILE).min(h));
        for y in y0..y1 {
            frags[y * w + x0..y * w + x1]
                .copy_from_slice(&local[(y - y0) * TILE..(y - y0) * TILE + (x1 - x0)]);
        }
    }
}

/// Every drawable triangle over the whole image (each over its own bounding box), in index
/// order, into `frags`: what the tiles give, without binning. The reference the tiles are
/// tested against, and the path for one thread, where tiles buy no parallelism.
pub(crate) fn rasterize_in_order(p: &Projected, triangles: &[[u32; 3]], frags: &mut Vec<Fragment>) {
    let (w, h) = (p.width, p.height);
    frags.clear();
    frags.resize(w * h, Fragment::EMPTY);
    for (t, tri) in triangles.iter().enumerate() {
        if p.drawable[t] {
            let corners = tri.map(|i| p.screen[i as usize]);
            raster_triangle(t as u32, corners, (0, 0, w, h), (0, 0, w), frags);
        }
    }
}

/// Generates the world-space ray through a pixel centre: origin at the camera, direction
/// `R⁻¹ ((2sx − 1) tx, (1 − 2sy) ty, 1)` (not normalised: its parameter `t` is camera-space depth).
#[derive(Debug, Clone, Copy)]
pub struct RayGenerator {
    /// Camera position.
    pub origin: Vec3A,
    inverse_rotation: glam::Mat3A,
    scale: glam::Vec2,
    centre: glam::Vec2,
}

impl RayGenerator {
    /// Precomputes the camera inverse for `plane`.
    pub fn new(camera: &crate::Camera, plane: crate::ImagePlane) -> Self {
        let (w, h) = (plane.full_width as f32, plane.full_height as f32);
        let (tx, ty) = camera.tan_half(plane.full_width, plane.full_height);
        Self {
            origin: camera.position().into(),
            inverse_rotation: camera.rotation.inverse().into(),
            scale: glam::Vec2::new(2.0 * tx / w, 2.0 * ty / h),
            // The window's pixel x is the full frame's x − x₀: both sums are exact, so a
            // window's rays are the full frame's.
            centre: glam::Vec2::new(w * 0.5 - plane.x as f32, h * 0.5 - plane.y as f32),
        }
    }

    /// The ray through image point `(x, y)` (pixel `(i, j)` has its centre at `(i + 0.5, j + 0.5)`).
    #[inline]
    pub fn ray(&self, x: f32, y: f32) -> (Vec3A, Vec3A) {
        let local = Vec3A::new((x - self.centre.x) * self.scale.x, (self.centre.y - y) * self.scale.y, 1.0);
        (self.origin, self.inverse_rotation * local)
    }
}

/// The ray through pixel point `(x, y)` of a `width × height` image; see [`RayGenerator`].
pub fn pixel_ray(camera: &crate::Camera, width: usize, height: usize, x: f32, y: f32) -> (Vec3, Vec3) {
    let (o, d) = RayGenerator::new(camera, crate::ImagePlane::full(width, height)).ray(x, y);
    (o.into(), d.into())
}

/// A BVH over world-space triangles: built with obvhs's `fast_build` preset (PLOC, leaf
/// collapsing, reinsertion) when the triangle count changes, refitted when only vertices move
/// (blendshape motion is small, so the tree stays good).
#[derive(Default)]
pub struct TriangleBvh {
    pub(crate) bvh: obvhs::bvh2::Bvh2,
    /// World-space triangles in BVH leaf order (`triangles[k]` is `primitive_indices[k]`).
    pub(crate) triangles: Vec<obvhs::triangle::Triangle>,
    built_for: Option<usize>,
}

impl TriangleBvh {
    /// Updates the BVH to `world` positions of `triangles`.
    pub fn update(&mut self, world: &[Vec3A], triangles: &[[u32; 3]]) {
        let corners = |t: &[u32; 3]| {
            let [v0, v1, v2] = t.map(|i| world[i as usize]);
            obvhs::triangle::Triangle { v0, v1, v2 }
        };
        if self.built_for == Some(triangles.len()) && !triangles.is_empty() {
            // Refit: triangles in leaf order, each leaf's box the union of its primitives',
            // then the inner nodes.
            self.triangles.clear();
            self.triangles
                .extend(self.bvh.primitive_indices.iter().map(|&i| corners(&triangles[i as usize])));
            for node in self.bvh.nodes.iter_mut() {
                if node.is_leaf() {
                    let first = node.first_index as usize;
                    let mut aabb = obvhs::aabb::Aabb::INVALID;
                    for triangle in &self.triangles[first..first + node.prim_count as usize] {
                        aabb = aabb.union(&triangle.aabb());
                    }
                    node.set_aabb(aabb);
                }
            }
            self.bvh.refit_all();
        } else {
            self.triangles.clear();
            self.triangles.extend(triangles.iter().map(corners));
            self.bvh = obvhs::bvh2::builder::build_bvh2_from_tris(
                &self.triangles,
                obvhs::BvhBuildParams::fast_build(),
                &mut std::time::Duration::default(),
            );
            self.built_for = Some(triangles.len());
            // Store triangles in leaf order, so traversal reads them without indirection.
            let ordered = self.bvh.primitive_indices.iter().map(|&i| self.triangles[i as usize]).collect();
            self.triangles = ordered;
        }
    }

    /// Whether the segment from `origin` along `direction` for `t ∈ (0, max_t)` hits nothing.
    pub fn unoccluded(&self, origin: Vec3A, direction: Vec3A, max_t: f32) -> bool {
        if self.triangles.is_empty() {
            return true;
        }
        let ray = Ray::new(origin, direction, 0.0, max_t);
        self.bvh.ray_traverse_miss(ray, |ray, id| self.triangles[id].intersect(ray))
    }

    /// The nearest triangle along a ray and its distance.
    pub fn closest(&self, origin: Vec3A, direction: Vec3A) -> Option<(u32, f32)> {
        if self.triangles.is_empty() {
            return None;
        }
        let mut hit = obvhs::ray::RayHit::none();
        let ray = Ray::new_inf(origin, direction);
        self.bvh
            .ray_traverse(ray, &mut hit, |ray, id| self.triangles[id].intersect(ray))
            .then(|| (self.bvh.primitive_indices[hit.primitive_id as usize], hit.t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn projected(screen: Vec<Vec3>, w: usize, h: usize, n: usize) -> Projected {
        Projected { screen, drawable: vec![true; n], width: w, height: h }
    }

    #[test]
    fn fast_floor_matches_std_and_saturates() {
        let mut values = vec![0.0f32, -0.0, 0.5, -0.5, 1.0, -1.0, 127.999, -127.999, 1e8, -1e8];
        values.extend((0..20_000).map(|i| (i as f32 - 10_000.0) * 0.0137));
        for x in values {
            assert_eq!(floor_i32(x), x.floor() as i32, "{x}");
        }
        for (x, expect) in [(f32::INFINITY, 1e9), (f32::NEG_INFINITY, -1e9), (3e10, 1e9), (f32::NAN, -1e9)] {
            assert_eq!(floor_i32(x), expect as i32, "{x}");
        }
    }

    #[test]
    fn shared_edges_are_drawn_once() {
        // A square through pixel centres split along its diagonal, both orientations.
        let (w, h) = (8, 8);
        let s = |x: f32, y: f32| Vec3::new(x, y, 1.0);
        let screen = vec![s(0.5, 0.5), s(6.5, 0.5), s(6.5, 6.5), s(0.5, 6.5)];
        for tris in [vec![[0, 2, 1], [0, 3, 2]], vec![[0, 1, 2], [0, 2, 3]]] {
            let p = projected(screen.clone(), w, h, 2);
            let mut count = vec![0; w * h];
            for (t, tri) in tris.iter().enumerate() {
                let mut frags = vec![Fragment::EMPTY; w * h];
                raster_triangle(t as u32, tri.map(|i| p.screen[i]), (0, 0, w, h), (0, 0, w), &mut frags);
                for (c, f) in count.iter_mut().zip(&frags) {
                    *c += (f.triangle != NO_TRIANGLE) as i32;
                }
            }
            assert!(count.iter().all(|&c| c <= 1), "a pixel was drawn twice: {count:?}");
            // The square's interior and exactly two of its four sides are covered: 6×6 of 7×7.
            assert_eq!(count.iter().sum::<i32>(), 36, "{count:?}");
        }
    }

    #[test]
    fn barycentrics_are_perspective_correct() {
        // One triangle whose corners sit at different depths: the fragment's barycentrics
        // must reproduce the screen position when used on the projected (x/z) quantities.
        let (w, h) = (32, 32);
        let screen = vec![Vec3::new(2.0, 2.0, 1.0), Vec3::new(30.0, 4.0, 4.0), Vec3::new(6.0, 29.0, 2.0)];
        let p = projected(screen.clone(), w, h, 1);
        let mut frags = Vec::new();
        rasterize_in_order(&p, &[[0, 2, 1]], &mut frags);
        let mut checked = 0;
        for y in 0..h {
            for x in 0..w {
                let f = frags[y * w + x];
                if f.triangle == NO_TRIANGLE {
                    continue;
                }
                let b = [1.0 - f.barycentric[0] - f.barycentric[1], f.barycentric[0], f.barycentric[1]];
                let corners = [screen[0], screen[2], screen[1]];
                // Screen position = Σ b_i z_i s_i / Σ b_i z_i for perspective-correct b.
                let zs: f32 = (0..3).map(|i| b[i] * corners[i].z).sum();
                let sx: f32 = (0..3).map(|i| b[i] * corners[i].z * corners[i].x).sum::<f32>() / zs;
                let sy: f32 = (0..3).map(|i| b[i] * corners[i].z * corners[i].y).sum::<f32>() / zs;
                assert!((sx - (x as f32 + 0.5)).abs() < 1e-3 && (sy - (y as f32 + 0.5)).abs() < 1e-3);
                assert!((f.depth - zs).abs() < 1e-4 * zs);
                checked += 1;
            }
        }
        assert!(checked > 100);
    }
}

#[cfg(test)]
mod bvh_tests {
    use super::*;

    #[test]
    fn bvh_finds_the_nearest_triangle_after_refit() {
        // Two parallel quads; the ray from +z must hit the front one, also after both move.
        let quad = |z: f32| [[-1.0, -1.0, z], [1.0, -1.0, z], [1.0, 1.0, z], [-1.0, 1.0, z]];
        let mut world: Vec<Vec3A> =
            quad(0.0).iter().chain(quad(1.0).iter()).map(|p| Vec3A::from(*p)).collect();
        let tris = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]];
        let mut bvh = TriangleBvh::default();
        bvh.update(&world, &tris);
        let (t, d) = bvh.closest(Vec3A::new(0.2, 0.3, 5.0), Vec3A::new(0.0, 0.0, -1.0)).unwrap();
        assert!(t >= 2 && (d - 4.0).abs() < 1e-5, "{t} {d}");
        assert!(!bvh.unoccluded(Vec3A::new(0.2, 0.3, -1.0), Vec3A::new(0.0, 0.0, 10.0), 1.0));
        // Move the back quad in front: refit must see it.
        for p in &mut world[..4] {
            p.z = 2.0;
        }
        bvh.update(&world, &tris);
        let (t, d) = bvh.closest(Vec3A::new(0.2, 0.3, 5.0), Vec3A::new(0.0, 0.0, -1.0)).unwrap();
        assert!(t < 2 && (d - 3.0).abs() < 1e-5, "{t} {d}");
        assert!(bvh.unoccluded(Vec3A::new(0.2, 0.3, 2.5), Vec3A::new(0.0, 0.0, 1.0), 1.0));
    }
}
