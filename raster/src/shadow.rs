//! Shadow rays towards a point light through a light-space grid: the fast path beside the obvhs
//! BVH.
//!
//! Every segment from a surface point to the point light lies on one line through the light, so
//! in a central projection from the light it is a single point. The only triangles that can
//! block it are those whose projection covers that point and that come nearer the light than
//! the segment's start. [`ShadowGrid`] bins triangles by their projected bounding boxes
//! (conservatively enlarged) into a uniform grid over the light's view, each entry with the
//! triangle's nearest depth; a query looks at one cell, skips entries no nearer than its
//! origin, and tests the rest with obvhs's own ray–triangle intersection, the test BVH
//! traversal ends in. The grid only culls candidates, so it answers what the BVH answers.
//!
//! Triangles with a corner at or behind the light's image plane have no bounded projection:
//! they go in a list every query tests. When that list is large (a light inside the mesh's
//! bounds) [`ShadowGrid::build`] declines and the renderer uses the BVH.

use glam::Vec3A;
use obvhs::ray::Ray;
use obvhs::triangle::Triangle;

/// Parameters of one grid: the light's frame and the grid over its image plane.
#[derive(Debug, Default)]
pub(crate) struct ShadowGrid {
    /// Light position.
    light: Vec3A,
    /// Light frame: image-plane axes and the viewing axis (towards the mesh).
    right: Vec3A,
    up: Vec3A,
    forward: Vec3A,
    /// Lower corner of the grid on the image plane (`x / z`, `y / z`).
    origin: [f32; 2],
    /// Cells per image-plane unit.
    scale: [f32; 2],
    /// Cells along x and y.
    cells: [usize; 2],
    /// CSR: entries of cell `c` are `entries[start[c]..start[c + 1]]`, in triangle order.
    start: Vec<u32>,
    /// `(nearest depth along forward, triangle)`.
    /// `(nearest depth along forward, triangle)`.
    entries: Vec<(f32, u32)>,
    /// Triangles without a bounded projection, tested by every query.
    everywhere: Vec<u32>,
    /// Triangles the grid was built over (queries must pass the same mesh).
    triangle_count: usize,
    /// Scratch: per triangle, its cell range `[x0, y0, x1, y1]` (x0 > x1 when not binned) and
    /// nearest depth.
    ranges: Vec<([u16; 4], f32)>,
    /// Scratch: per cell, the next entry to fill.
    cursor: Vec<u32>,
    /// Scratch: per vertex, image-plane position and depth.
    projected: Vec<[f32; 3]>,
    /// Scratch: per vertex, the cells of its padded image-plane position `[x0, y0, x1, y1]` and
    /// its depth (a triangle's cell range is the corners' extremes).
    vertex_cells: Vec<([u16; 4], f32)>,
}

/// Fraction of triangles allowed in the `everywhere` list before the BVH is used instead.
const MAX_EVERYWHERE_FRACTION: usize = 16;
/// Cell side in mean projected triangle extents.
const CELL_PER_TRIANGLE: f64 = 1.5;

impl ShadowGrid {
    /// Rebuilds the grid for `triangles` of `world` and the light at `light`. Returns `false`
    /// (and the grid must not be queried) when too many triangles reach behind the light's
    /// image plane for the grid to help.
    pub(crate) fn build(&mut self, world: &[Vec3A], triangles: &[[u32; 3]], light: Vec3A) -> bool {
        self.triangle_count = triangles.len();
        self.everywhere.clear();
        self.entries.clear();
        self.light = light;
        self.cells = [0, 0];
        self.start.clear();
        if triangles.is_empty() {
            return true;
        }
        // View axis: from the light towards the centre of the mesh's bounds.
        let (mut lo, mut hi) = (Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY));
        for p in world {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        let forward = ((lo + hi) * 0.5 - light).normalize_or_zero();
        if forward == Vec3A::ZERO {
            return false;
        }
        let helper = if forward.x.abs() < 0.9 { Vec3A::X } else { Vec3A::Y };
        let right = forward.cross(helper).normalize();
        let up = right.cross(forward);
        (self.right, self.up, self.forward) = (right, up, forward);
        // A corner nearer the light than this (relative to the mesh's extent) has no usable
        // projection.
        let near = 1e-3 * (hi - lo).length().max(f32::MIN_POSITIVE);

        // Project each vertex once (image-plane position and depth), with the bounds of the
        // usable ones.
        let (mut glo, mut ghi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        self.projected.clear();
        self.projected.extend(world.iter().map(|&v| {
            let d = v - light;
            let z = d.dot(forward);
            if z > near {
                let (x, y) = (d.dot(right) / z, d.dot(up) / z);
                glo = [glo[0].min(x), glo[1].min(y)];
                ghi = [ghi[0].max(x), ghi[1].max(y)];
                [x, y, z]
            } else {
                [0.0, 0.0, z]
            }
        }));
        if glo[0] > ghi[0] || glo[1] > ghi[1] {
            return false;
        }
        // Cells of CELL_PER_TRIANGLE × the mean projected triangle extent (estimated on every
        // 8th triangle): most triangles fall in one or two cells per axis, and a query meets
        // few candidates. Grid range enlarged by the largest padding below.
        let pad = |v: f32| 1e-5 * v.abs() + 1e-6;
        let (glo, ghi) =
            ([glo[0] - pad(glo[0]), glo[1] - pad(glo[1])], [ghi[0] + pad(ghi[0]), ghi[1] + pad(ghi[1])]);
        let (mut mean, mut sampled) = ([0.0f64; 2], 0usize);
        for tri in triangles.iter().step_by(8) {
            let [a, b, c] = tri.map(|i| self.projected[i as usize]);
            if a[2].min(b[2]).min(c[2]) > near {
                mean[0] += (a[0].max(b[0]).max(c[0]) - a[0].min(b[0]).min(c[0])) as f64;
                mean[1] += (a[1].max(b[1]).max(c[1]) - a[1].min(b[1]).min(c[1])) as f64;
                sampled += 1;
            }
        }
        let extent = [(ghi[0] - glo[0]).max(1e-12), (ghi[1] - glo[1]).max(1e-12)];
        let cell = |axis: usize| {
            (CELL_PER_TRIANGLE * mean[axis] / sampled.max(1) as f64).max(extent[axis] as f64 / 1024.0)
        };
        let nx = ((extent[0] as f64 / cell(0)).ceil() as usize).clamp(1, 1024);
        let ny = ((extent[1] as f64 / cell(1)).ceil() as usize).clamp(1, 1024);
        let (origin, scale) = (glo, [nx as f32 / extent[0], ny as f32 / extent[1]]);
        (self.cells, self.origin, self.scale) = ([nx, ny], origin, scale);

        // Cells of each vertex's padded position (rounding in corners' and queries'
        // projections), once per vertex: `x − pad(x)` grows with `x`, so a triangle's padded
        // bounds fall in the extremes of its corners' cells.
        let (mx, my) = ((nx - 1) as f32, (ny - 1) as f32);
        // Clamped as floats (`max` maps NaN to 0), so the conversion needs no saturation checks.
        let to_cell = |v: f32, axis: usize, max: f32| {
            let c = ((v - origin[axis]) * scale[axis]).max(0.0).min(max);
            // SAFETY: `c` is finite and in `[0, 1023]`.
            unsafe { c.to_int_unchecked::<u32>() as u16 }
        };
        let mut vertex_cells = std::mem::take(&mut self.vertex_cells);
        vertex_cells.clear();
        vertex_cells.extend(self.projected.iter().map(|&[x, y, z]| {
            let cells = [
                to_cell(x - pad(x), 0, mx),
                to_cell(y - pad(y), 1, my),
                to_cell(x + pad(x), 0, mx),
                to_cell(y + pad(y), 1, my),
            ];
            (cells, z)
        }));
        // One pass over triangles (no world-space copy: queries read the mesh): cell range,
        // nearest depth, per-cell counts. Then prefix sums and the fill, which keeps triangle
        // order per cell.
        let mut start = std::mem::take(&mut self.start);
        start.resize(nx * ny + 1, 0);
        let mut ranges = std::mem::take(&mut self.ranges);
        ranges.clear();
        for (t, tri) in triangles.iter().enumerate() {
            let [(a, za), (b, zb), (c, zc)] = tri.map(|i| vertex_cells[i as usize]);
            let nearest = za.min(zb).min(zc);
            // A NaN depth lands here too.
            if nearest.is_nan() || nearest <= near {
                self.everywhere.push(t as u32);
                // An empty cell range (x0 > x1) marks it as not binned.
                ranges.push(([1, 0, 0, 0], nearest));
                continue;
            }
            let r = [
                a[0].min(b[0]).min(c[0]),
                a[1].min(b[1]).min(c[1]),
                a[2].max(b[2]).max(c[2]),
                a[3].max(b[3]).max(c[3]),
            ];
            let [x0, y0, x1, y1] = r.map(|c| c as usize);
            if x1 <= x0 + 1 && y1 <= y0 + 1 {
                // At most 2 × 2 cells (the common case): count without data-dependent branches.
                let (wide, tall) = ((x1 != x0) as u32, (y1 != y0) as u32);
                let (row0, row1) = (y0 * nx + 1, y1 * nx + 1);
                start[row0 + x0] += 1;
                start[row0 + x1] += wide;
                start[row1 + x0] += tall;
                start[row1 + x1] += wide & tall;
            } else {
                for y in y0..y1 + 1 {
                    for x in x0..x1 + 1 {
                        start[y * nx + 1 + x] += 1;
                    }
                }
            }
            ranges.push((r, nearest));
        }
        self.vertex_cells = vertex_cells;
        (self.start, self.ranges) = (start, ranges);
        if self.everywhere.len() * MAX_EVERYWHERE_FRACTION > triangles.len() {
            return false;
        }
        let start = &mut self.start;
        for c in 0..nx * ny {
            start[c + 1] += start[c];
        }
        let mut entries = std::mem::take(&mut self.entries);
        entries.resize(start[nx * ny] as usize, (0.0, 0));
        let mut cursor = std::mem::take(&mut self.cursor);
        cursor.clear();
        cursor.extend_from_slice(&start[..nx * ny]);
        for (t, &(bounds, nearest)) in self.ranges.iter().enumerate() {
            let [x0, y0, x1, y1] = bounds.map(|c| c as usize);
            let entry = (nearest, t as u32);
            for y in y0..y1 + 1 {
                for slot in &mut cursor[y * nx + x0..y * nx + x1 + 1] {
                    entries[*slot as usize] = entry;
                    *slot += 1;
                }
            }
        }
        (self.entries, self.cursor) = (entries, cursor);
        true
    }

    /// Whether the segment from `origin` along `direction` for `t ∈ [0, max_t)` hits no
    /// triangle of the mesh (`world`, `triangles`) the grid was built over;
    /// `origin + direction · max_t` must be the light.
    pub(crate) fn unoccluded(
        &self,
        world: &[Vec3A],
        triangles: &[[u32; 3]],
        origin: Vec3A,
        direction: Vec3A,
        max_t: f32,
    ) -> bool {
        debug_assert_eq!(triangles.len(), self.triangle_count, "queried with another mesh");
        let ray = Ray::new(origin, direction, 0.0, max_t);
        let blocks = |t: u32| {
            let [v0, v1, v2] = triangles[t as usize].map(|i| world[i as usize]);
            Triangle { v0, v1, v2 }.intersect(&ray) < ray.tmax
        };
        if self.everywhere.iter().any(|&t| blocks(t)) {
            return false;
        }
        let [nx, ny] = self.cells;
        if nx == 0 {
            return true;
        }
        let d = origin - self.light;
        let z = d.dot(self.forward);
        if z.is_nan() || z <= 0.0 {
            // The origin is beside or behind the light: test every binned triangle.
            return (0..triangles.len() as u32).all(|t| !blocks(t));
        }
        let (x, y) = (d.dot(self.right) / z, d.dot(self.up) / z);
        let (cx, cy) = ((x - self.origin[0]) * self.scale[0], (y - self.origin[1]) * self.scale[1]);
        if !(cx >= 0.0 && cy >= 0.0 && cx < nx as f32 && cy < ny as f32) {
            // Outside every binned triangle's (enlarged) projection.
            return true;
        }
        // SAFETY: both are finite and in `[0, cells)` (checked above).
        let (cx, cy) =
            unsafe { (cx.to_int_unchecked::<u32>() as usize, cy.to_int_unchecked::<u32>() as usize) };
        let cell = &self.entries[self.start[cy * nx + cx] as usize..self.start[cy * nx + cx + 1] as usize];
        // Only a triangle reaching nearer the light than the origin can lie on the segment
        // (with slack for rounding in both depths).
        let reach = z + 1e-5 * z + 1e-7;
        cell.iter().all(|&(nearest, t)| nearest > reach || !blocks(t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::visibility::TriangleBvh;
    use rand::{Rng, SeedableRng};

    /// Random triangle soups around the origin, lights inside and outside their bounds: the grid
    /// answers every segment as the BVH does.
    #[test]
    fn grid_agrees_with_the_bvh_on_random_soups() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut checked = 0;
        let mut blocked = 0;
        for case in 0..40 {
            let n = rng.random_range(1..300);
            let world: Vec<Vec3A> = (0..3 * n)
                .map(|_| {
                    Vec3A::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    )
                })
                .collect();
            // Small triangles: jitter each corner near the first.
            let world: Vec<Vec3A> = world
                .chunks(3)
                .flat_map(|c| [c[0], c[0] + (c[1] - c[0]) * 0.2, c[0] + (c[2] - c[0]) * 0.2])
                .collect();
            let triangles: Vec<[u32; 3]> = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
            let light = if case % 4 == 0 {
                Vec3A::new(0.2, 0.1, 0.3)
            } else {
                Vec3A::new(rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0), 5.0)
            };
            let mut grid = ShadowGrid::default();
            let mut bvh = TriangleBvh::default();
            bvh.update(&world, &triangles);
            if !grid.build(&world, &triangles, light) {
                assert_eq!(case % 4, 0, "declined for a light outside the bounds");
                continue;
            }
            for _ in 0..400 {
                let o = Vec3A::new(
                    rng.random_range(-1.2..1.2),
                    rng.random_range(-1.2..1.2),
                    rng.random_range(-1.2..1.2),
                );
                let expect = bvh.unoccluded(o, light - o, 1.0);
                assert_eq!(
                    grid.unoccluded(&world, &triangles, o, light - o, 1.0),
                    expect,
                    "case {case}, origin {o}"
                );
                checked += 1;
                blocked += !expect as usize;
            }
        }
        assert!(checked > 8000 && blocked > 500, "checked {checked}, blocked {blocked}");
    }

    #[test]
    fn empty_and_degenerate_inputs() {
        let mut grid = ShadowGrid::default();
        assert!(grid.build(&[], &[], Vec3A::Z));
        assert!(grid.unoccluded(&[], &[], Vec3A::ZERO, Vec3A::Z, 1.0));
        // The light on a vertex: that triangle has no projection, the grid declines (1 of 1).
        let world = [Vec3A::ZERO, Vec3A::X, Vec3A::Y];
        assert!(!grid.build(&world, &[[0, 1, 2]], Vec3A::ZERO));
    }
}
