//! [`Rig`]: a neutral mesh plus delta blendshapes, evaluated as `V(w) = b0 + Σ_k w_k Δ_k`.

use crate::error::RigError;
use crate::kernels;
use rayon::prelude::*;

/// A shape is stored sparsely when fewer than `1 / SPARSE_DENSITY_DIVISOR` of the vertices move.
/// A sparse entry costs an index plus a scattered read-modify-write; a dense one streams 12 bytes
/// through a vectorised multiply-add. The `storage crossover` bench in `benches/evaluate.rs`
/// put the break-even between 10% and 20% of the vertices moved (AVX2, 10k vertices).
pub const SPARSE_DENSITY_DIVISOR: usize = 6;

/// Frames a batch evaluates together, and the vertex block they share: 2048 vertices are 24 KB
/// per shape, about 1.4 MB for 57 dense shapes, inside one core's 2 MB L2.
const BATCH_FRAMES: usize = 16;
const BATCH_VERTICES: usize = 2048;

/// The per-vertex offsets `b_k − b0` of one shape.
#[derive(Debug, Clone, PartialEq)]
pub enum Delta {
    /// One offset per rig vertex.
    Dense(Vec<[f32; 3]>),
    /// Offsets of the moved vertices only; `indices` strictly increasing.
    Sparse { indices: Vec<u32>, offsets: Vec<[f32; 3]> },
}

impl Delta {
    /// Stores `offsets` (one per vertex) densely or sparsely, whichever evaluates faster.
    pub fn auto(offsets: Vec<[f32; 3]>) -> Self {
        let moved = offsets.iter().filter(|d| **d != [0.0; 3]).count();
        if moved * SPARSE_DENSITY_DIVISOR < offsets.len() {
            Self::sparse(&offsets)
        } else {
            Delta::Dense(offsets)
        }
    }

    /// Sparse storage of `offsets` (one per vertex): the vertices that move.
    pub fn sparse(offsets: &[[f32; 3]]) -> Self {
        let (indices, offsets) =
            offsets.iter().enumerate().filter(|(_, d)| **d != [0.0; 3]).map(|(i, d)| (i as u32, *d)).unzip();
        Delta::Sparse { indices, offsets }
    }

    /// Builds a sparse delta from `(index, offset)` pairs in any order; repeated indices add up.
    pub fn from_pairs(mut pairs: Vec<(u32, [f32; 3])>, vertex_count: usize) -> Self {
        pairs.sort_by_key(|p| p.0);
        let mut dense = vec![[0.0f32; 3]; vertex_count];
        for (i, d) in pairs {
            let slot = &mut dense[i as usize];
            for c in 0..3 {
                slot[c] += d[c];
            }
        }
        Delta::auto(dense)
    }

    /// The offset of every vertex.
    pub fn to_dense(&self, vertex_count: usize) -> Vec<[f32; 3]> {
        match self {
            Delta::Dense(d) => d.clone(),
            Delta::Sparse { indices, offsets } => {
                let mut dense = vec![[0.0; 3]; vertex_count];
                for (&i, d) in indices.iter().zip(offsets) {
                    dense[i as usize] = *d;
                }
                dense
            }
        }
    }

    /// Number of vertices this shape moves.
    pub fn moved_vertices(&self) -> usize {
        match self {
            Delta::Dense(d) => d.iter().filter(|d| **d != [0.0; 3]).count(),
            Delta::Sparse { offsets, .. } => offsets.iter().filter(|d| **d != [0.0; 3]).count(),
        }
    }

    /// Largest offset length, in rig units.
    pub fn max_offset(&self) -> f32 {
        let all = match self {
            Delta::Dense(d) => d.as_slice(),
            Delta::Sparse { offsets, .. } => offsets.as_slice(),
        };
        all.iter().map(|d| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()).fold(0.0, f32::max)
    }

    fn is_dense(&self) -> bool {
        matches!(self, Delta::Dense(_))
    }
}

/// One named blendshape.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    /// The name animations refer to (`eyeBlink_L`, `eyeBlinkLeft`, `mouth-open`, …).
    pub name: String,
    /// Its offsets from the neutral.
    pub delta: Delta,
}

/// Texture coordinates indexed per triangle corner, so UV seams need no split vertices.
#[derive(Debug, Clone, PartialEq)]
pub struct Uvs {
    /// Texture coordinates, v as written by the file (v = 0 at the bottom for OBJ).
    pub coords: Vec<[f32; 2]>,
    /// For each rig triangle, the indices of its corners' coordinates in `coords`.
    pub triangles: Vec<[u32; 3]>,
}

/// Length unit of the rig's positions, as the source files use it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    #[serde(alias = "m")]
    Meters,
    #[serde(alias = "dm")]
    Decimeters,
    #[serde(alias = "cm")]
    Centimeters,
    #[serde(alias = "mm")]
    Millimeters,
    #[default]
    Unknown,
}

impl Units {
    /// Metres per unit, if the unit is known.
    pub fn meters(self) -> Option<f32> {
        match self {
            Units::Meters => Some(1.0),
            Units::Decimeters => Some(0.1),
            Units::Centimeters => Some(0.01),
            Units::Millimeters => Some(0.001),
            Units::Unknown => None,
        }
    }
}

/// What to do with a weight outside a shape's valid range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WeightPolicy {
    /// Clamp into the range (what capture tools do with slight overshoot).
    #[default]
    Clamp,
    /// Return [`RigError::WeightOutOfRange`].
    Reject,
}

/// A blendshape rig: neutral `b0`, per-shape deltas, triangles and optional UVs.
///
/// Invariants (checked by [`Rig::new`]): every position and offset is finite, every triangle and
/// sparse index is in range, sparse indices are strictly increasing, names are unique.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    name: String,
    neutral: Vec<[f32; 3]>,
    shapes: Vec<Shape>,
    triangles: Vec<[u32; 3]>,
    uvs: Option<Uvs>,
    source_vertices: Option<Vec<u32>>,
    units: Units,
    scale: f32,
}

impl Rig {
    /// Builds a rig and checks its invariants.
    pub fn new(
        name: impl Into<String>,
        neutral: Vec<[f32; 3]>,
        triangles: Vec<[u32; 3]>,
        shapes: Vec<Shape>,
    ) -> Result<Self, RigError> {
        let n = neutral.len();
        if n == 0 {
            return Err(RigError::NoVertices);
        }
        if let Some(v) = neutral.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(RigError::NonFiniteNeutral(v));
        }
        for (t, tri) in triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= n) {
                return Err(RigError::TriangleIndex { triangle: t, index, count: n });
            }
        }
        let mut seen = std::collections::HashSet::new();
        for shape in &shapes {
            if !seen.insert(shape.name.as_str()) {
                return Err(RigError::DuplicateShape(shape.name.clone()));
            }
            let bad = |message: String| RigError::Shape { shape: shape.name.clone(), message };
            let offsets = match &shape.delta {
                Delta::Dense(d) => {
                    if d.len() != n {
                        return Err(bad(format!("{} offsets for {n} vertices", d.len())));
                    }
                    d
                }
                Delta::Sparse { indices, offsets } => {
                    if indices.len() != offsets.len() {
                        return Err(bad("sparse indices and offsets differ in length".into()));
                    }
                    if indices.iter().any(|&i| i as usize >= n) {
                        return Err(bad(format!("sparse index out of range for {n} vertices")));
                    }
                    if indices.windows(2).any(|w| w[0] >= w[1]) {
                        return Err(bad("sparse indices are not strictly increasing".into()));
                    }
                    offsets
                }
            };
            if offsets.iter().any(|d| d.iter().any(|c| !c.is_finite())) {
                return Err(bad("non-finite offset".into()));
            }
        }
        Ok(Self {
            name: name.into(),
            neutral,
            shapes,
            triangles,
            uvs: None,
            source_vertices: None,
            units: Units::Unknown,
            scale: 1.0,
        })
    }

    /// Attaches per-corner texture coordinates (one UV triangle per rig triangle).
    pub fn with_uvs(mut self, uvs: Uvs) -> Result<Self, RigError> {
        if uvs.triangles.len() != self.triangles.len() {
            return Err(RigError::Uv(format!(
                "{} uv triangles for {} triangles",
                uvs.triangles.len(),
                self.triangles.len()
            )));
        }
        if uvs.triangles.iter().flatten().any(|&i| i as usize >= uvs.coords.len()) {
            return Err(RigError::Uv("uv index out of range".into()));
        }
        if uvs.coords.iter().flatten().any(|c| !c.is_finite()) {
            return Err(RigError::Uv("non-finite texture coordinate".into()));
        }
        self.uvs = Some(uvs);
        Ok(self)
    }

    /// Records the unit of the positions.
    pub fn with_units(mut self, units: Units) -> Self {
        self.units = units;
        self
    }

    /// Multiplies neutral and offsets by `factor` (e.g. 0.01 to turn centimetres into metres).
    pub fn scaled(mut self, factor: f32) -> Self {
        let scale = |p: &mut [f32; 3]| p.iter_mut().for_each(|c| *c *= factor);
        self.neutral.iter_mut().for_each(scale);
        for shape in &mut self.shapes {
            match &mut shape.delta {
                Delta::Dense(d) => d.iter_mut().for_each(scale),
                Delta::Sparse { offsets, .. } => offsets.iter_mut().for_each(scale),
            }
        }
        self.scale *= factor;
        self
    }

    /// Renames the rig.
    pub fn with_name(mut self, name: impl Into<String>) -> Self {
        self.name = name.into();
        self
    }

    /// The rig's name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Neutral positions `b0`.
    pub fn neutral(&self) -> &[[f32; 3]] {
        &self.neutral
    }
    /// Triangles (counter-clockwise as in the source file).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }
    /// The shapes, in weight order.
    pub fn shapes(&self) -> &[Shape] {
        &self.shapes
    }
    /// Shape names, in weight order.
    pub fn shape_names(&self) -> impl ExactSizeIterator<Item = &str> {
        self.shapes.iter().map(|s| s.name.as_str())
    }
    /// Index of the shape called exactly `name`.
    pub fn shape_index(&self, name: &str) -> Option<usize> {
        self.shapes.iter().position(|s| s.name == name)
    }
    /// Optional per-corner texture coordinates.
    pub fn uvs(&self) -> Option<&Uvs> {
        self.uvs.as_ref()
    }
    /// For a cropped rig, the index each vertex had in the file it came from.
    pub fn source_vertices(&self) -> Option<&[u32]> {
        self.source_vertices.as_deref()
    }
    /// Unit of the file the positions came from (before [`Rig::scale`]).
    pub fn units(&self) -> Units {
        self.units
    }
    /// The factor positions were multiplied by after loading.
    pub fn scale(&self) -> f32 {
        self.scale
    }
    /// Metres per unit of the stored positions, when the file's unit is known.
    pub fn meters_per_unit(&self) -> Option<f32> {
        self.units.meters().map(|m| m / self.scale)
    }
    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.neutral.len()
    }
    /// Number of shapes (the length of a weight vector).
    pub fn shape_count(&self) -> usize {
        self.shapes.len()
    }

    /// Axis-aligned bounds of the neutral: `(min, max)`.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &self.neutral {
            for c in 0..3 {
                lo[c] = lo[c].min(p[c]);
                hi[c] = hi[c].max(p[c]);
            }
        }
        (lo, hi)
    }

    /// Checks a weight vector: its length, finiteness, and `[min, max]` under `policy`.
    /// Returns the weights to evaluate (clamped where the policy says so).
    pub fn check_weights(
        &self,
        weights: &[f32],
        (min, max): (f32, f32),
        policy: WeightPolicy,
    ) -> Result<Vec<f32>, RigError> {
        self.check_len(weights)?;
        weights
            .iter()
            .zip(&self.shapes)
            .map(|(&w, s)| {
                if !w.is_finite() {
                    Err(RigError::NonFiniteWeight { shape: s.name.clone(), value: w })
                } else if (min..=max).contains(&w) {
                    Ok(w)
                } else if policy == WeightPolicy::Clamp {
                    Ok(w.clamp(min, max))
                } else {
                    Err(RigError::WeightOutOfRange { shape: s.name.clone(), value: w, min, max })
                }
            })
            .collect()
    }

    fn check_len(&self, weights: &[f32]) -> Result<(), RigError> {
        if weights.len() != self.shapes.len() {
            return Err(RigError::Length {
                what: "weights",
                expected: self.shapes.len(),
                found: weights.len(),
            });
        }
        Ok(())
    }

    fn check_finite(&self, weights: &[f32]) -> Result<(), RigError> {
        match weights.iter().position(|w| !w.is_finite()) {
            Some(k) => {
                Err(RigError::NonFiniteWeight { shape: self.shapes[k].name.clone(), value: weights[k] })
            }
            None => Ok(()),
        }
    }

    /// `out = V(w) = b0 + Σ_k w_k Δ_k`. Errors on a wrong length or a non-finite weight.
    pub fn evaluate_into(&self, weights: &[f32], out: &mut [[f32; 3]]) -> Result<(), RigError> {
        self.check_len(weights)?;
        self.check_finite(weights)?;
        if out.len() != self.neutral.len() {
            return Err(RigError::Length {
                what: "output positions",
                expected: self.neutral.len(),
                found: out.len(),
            });
        }
        out.copy_from_slice(&self.neutral);
        self.add_shapes(weights, out, 0, |k| match &self.shapes[k].delta {
            Delta::Sparse { indices, .. } => (0, indices.len()),
            Delta::Dense(_) => (0, 0),
        });
        Ok(())
    }

    /// Adds `Σ_k w_k Δ_k` over vertices `start..start + block.len()` to `block`;
    /// `sparse_range(k)` is the range of sparse shape `k`'s entries inside the block. Dense shapes
    /// go four at a time: one pass over the output per four shapes keeps the kernel bound by the
    /// delta stream, not by re-reading the output.
    fn add_shapes(
        &self,
        w: &[f32],
        block: &mut [[f32; 3]],
        start: usize,
        sparse_range: impl Fn(usize) -> (usize, usize),
    ) {
        let end = start + block.len();
        let mut dense: Vec<(f32, &[f32])> = Vec::with_capacity(self.shapes.len());
        for (k, (shape, &wk)) in self.shapes.iter().zip(w).enumerate() {
            if wk == 0.0 {
                continue;
            }
            match &shape.delta {
                Delta::Dense(d) => dense.push((wk, d[start..end].as_flattened())),
                Delta::Sparse { indices, offsets } => {
                    let (lo, hi) = sparse_range(k);
                    for (&i, d) in indices[lo..hi].iter().zip(&offsets[lo..hi]) {
                        let o = &mut block[i as usize - start];
                        o[0] += wk * d[0];
                        o[1] += wk * d[1];
                        o[2] += wk * d[2];
                    }
                }
            }
        }
        let flat = block.as_flattened_mut();
        let mut quads = dense.chunks_exact(4);
        for q in &mut quads {
            kernels::axpy4(flat, [q[0].0, q[1].0, q[2].0, q[3].0], [q[0].1, q[1].1, q[2].1, q[3].1]);
        }
        for &(wk, d) in quads.remainder() {
            kernels::axpy(flat, wk, d);
        }
    }

    /// `V(w)` as a new vector.
    pub fn evaluate(&self, weights: &[f32]) -> Result<Vec<[f32; 3]>, RigError> {
        let mut out = vec![[0.0; 3]; self.neutral.len()];
        self.evaluate_into(weights, &mut out)?;
        Ok(out)
    }

    /// Evaluates `frames` weight vectors (row-major, `frames × shape_count`) into
    /// `out` (`frames × vertex_count`), frames in parallel.
    pub fn evaluate_batch_into(&self, weights: &[f32], out: &mut [[f32; 3]]) -> Result<(), RigError> {
        let (k, n) = (self.shapes.len().max(1), self.neutral.len());
        let frames = self.batch_frames(weights)?;
        if out.len() != frames * n {
            return Err(RigError::Length {
                what: "output positions",
                expected: frames * n,
                found: out.len(),
            });
        }
        if self.shapes.is_empty() {
            out.par_chunks_mut(n).for_each(|o| o.copy_from_slice(&self.neutral));
            return Ok(());
        }
        if let Some(bad) = weights.iter().position(|w| !w.is_finite()) {
            return Err(RigError::NonFiniteWeight {
                shape: self.shapes[bad % k].name.clone(),
                value: weights[bad],
            });
        }
        // Groups of frames in parallel; within a group, vertex blocks small enough that every
        // shape's block stays in cache while all the group's frames use it, so the deltas are
        // streamed from memory once per group instead of once per frame.
        out.par_chunks_mut(n * BATCH_FRAMES)
            .zip(weights.par_chunks(k * BATCH_FRAMES))
            .for_each(|(o, w)| self.evaluate_group(w, o));
        Ok(())
    }

    /// Evaluates `weights.len() / K` frames into `out`, vertex block by vertex block.
    fn evaluate_group(&self, weights: &[f32], out: &mut [[f32; 3]]) {
        let (k, n) = (self.shapes.len(), self.neutral.len());
        let frames = weights.len() / k;
        for start in (0..n).step_by(BATCH_VERTICES) {
            let end = (start + BATCH_VERTICES).min(n);
            // Each sparse shape's entries inside this block.
            let sparse_ranges: Vec<(usize, usize)> = self
                .shapes
                .iter()
                .map(|shape| match &shape.delta {
                    Delta::Sparse { indices, .. } => (
                        indices.partition_point(|&i| (i as usize) < start),
                        indices.partition_point(|&i| (i as usize) < end),
                    ),
                    Delta::Dense(_) => (0, 0),
                })
                .collect();
            for f in 0..frames {
                let w = &weights[f * k..(f + 1) * k];
                let block = &mut out[f * n + start..f * n + end];
                block.copy_from_slice(&self.neutral[start..end]);
                self.add_shapes(w, block, start, |k| sparse_ranges[k]);
            }
        }
    }

    fn batch_frames(&self, weights: &[f32]) -> Result<usize, RigError> {
        let k = self.shapes.len();
        if k == 0 {
            return Ok(0);
        }
        if weights.len() % k != 0 {
            return Err(RigError::Length {
                what: "batch weights (a multiple of the shape count)",
                expected: weights.len().div_ceil(k) * k,
                found: weights.len(),
            });
        }
        Ok(weights.len() / k)
    }

    /// The adjoint of evaluation: `grad_weights[k] = Σ_v <grad_positions[v], Δ_kv>`, i.e. `Jᵀ g`
    /// for the Jacobian `J = ∂V/∂w`. This carries an image loss from vertices back to weights.
    pub fn adjoint_into(
        &self,
        grad_positions: &[[f32; 3]],
        grad_weights: &mut [f32],
    ) -> Result<(), RigError> {
        if grad_positions.len() != self.neutral.len() {
            return Err(RigError::Length {
                what: "position gradients",
                expected: self.neutral.len(),
                found: grad_positions.len(),
            });
        }
        self.check_len(grad_weights)?;
        let g = grad_positions.as_flattened();
        for (shape, out) in self.shapes.iter().zip(grad_weights.iter_mut()) {
            *out = match &shape.delta {
                Delta::Dense(d) => kernels::dot(d.as_flattened(), g),
                Delta::Sparse { indices, offsets } => {
                    let mut acc = [0.0f32; 3];
                    for (&i, d) in indices.iter().zip(offsets) {
                        let gi = &grad_positions[i as usize];
                        acc[0] += d[0] * gi[0];
                        acc[1] += d[1] * gi[1];
                        acc[2] += d[2] * gi[2];
                    }
                    acc[0] + acc[1] + acc[2]
                }
            };
        }
        Ok(())
    }

    /// `Jᵀ g` as a new vector.
    pub fn adjoint(&self, grad_positions: &[[f32; 3]]) -> Result<Vec<f32>, RigError> {
        let mut out = vec![0.0; self.shapes.len()];
        self.adjoint_into(grad_positions, &mut out)?;
        Ok(out)
    }

    /// The adjoint for a batch: `grad_positions` is `frames × vertex_count`, `grad_weights`
    /// `frames × shape_count`; frames in parallel.
    pub fn adjoint_batch_into(
        &self,
        grad_positions: &[[f32; 3]],
        grad_weights: &mut [f32],
    ) -> Result<(), RigError> {
        let (k, n) = (self.shapes.len(), self.neutral.len());
        let frames = grad_positions.len() / n;
        if grad_positions.len() % n != 0 || grad_weights.len() != frames * k {
            return Err(RigError::Length {
                what: "batch gradients",
                expected: frames * k,
                found: grad_weights.len(),
            });
        }
        if k == 0 {
            return Ok(());
        }
        grad_positions
            .par_chunks(n)
            .zip(grad_weights.par_chunks_mut(k))
            .try_for_each(|(g, w)| self.adjoint_into(g, w))
    }

    /// A copy with every shape stored densely (for benches and cross-checks).
    pub fn to_dense_storage(&self) -> Rig {
        let mut rig = self.clone();
        let n = rig.neutral.len();
        for s in &mut rig.shapes {
            s.delta = Delta::Dense(s.delta.to_dense(n));
        }
        rig
    }

    /// How many shapes are stored densely.
    pub fn dense_shape_count(&self) -> usize {
        self.shapes.iter().filter(|s| s.delta.is_dense()).count()
    }

    /// Keeps only the shapes for which `keep(shape)` holds, in order.
    pub fn retain_shapes(&mut self, mut keep: impl FnMut(&Shape) -> bool) {
        self.shapes.retain(|s| keep(s));
    }

    /// Keeps the triangles whose three vertices are in `keep` and the vertices those triangles
    /// use; re-indexes triangles, UV triangles and deltas. `crop(V(w)) = V_cropped(w)`.
    pub fn crop(&self, keep: &[bool]) -> Result<Rig, RigError> {
        let n = self.neutral.len();
        if keep.len() != n {
            return Err(RigError::Length { what: "vertex mask", expected: n, found: keep.len() });
        }
        let kept_tris: Vec<usize> = (0..self.triangles.len())
            .filter(|&t| self.triangles[t].iter().all(|&v| keep[v as usize]))
            .collect();
        if kept_tris.is_empty() {
            return Err(RigError::EmptyRegion);
        }
        let mut used = vec![false; n];
        for &t in &kept_tris {
            for &v in &self.triangles[t] {
                used[v as usize] = true;
            }
        }
        let mut new_index = vec![u32::MAX; n];
        let mut old_index = Vec::new();
        for v in 0..n {
            if used[v] {
                new_index[v] = old_index.len() as u32;
                old_index.push(v as u32);
            }
        }
        let neutral = old_index.iter().map(|&v| self.neutral[v as usize]).collect();
        let triangles = kept_tris.iter().map(|&t| self.triangles[t].map(|v| new_index[v as usize])).collect();
        let shapes = self
            .shapes
            .iter()
            .map(|s| Shape {
                name: s.name.clone(),
                delta: match &s.delta {
                    Delta::Dense(d) => Delta::auto(old_index.iter().map(|&v| d[v as usize]).collect()),
                    Delta::Sparse { indices, offsets } => {
                        let (indices, offsets) = indices
                            .iter()
                            .zip(offsets)
                            .filter(|(&i, _)| used[i as usize])
                            .map(|(&i, d)| (new_index[i as usize], *d))
                            .unzip();
                        Delta::Sparse { indices, offsets }
                    }
                },
            })
            .collect();
        let mut rig = Rig::new(self.name.clone(), neutral, triangles, shapes)?;
        rig.units = self.units;
        rig.scale = self.scale;
        rig.uvs = self.uvs.as_ref().map(|uvs| Uvs {
            coords: uvs.coords.clone(),
            triangles: kept_tris.iter().map(|&t| uvs.triangles[t]).collect(),
        });
        rig.source_vertices = Some(match &self.source_vertices {
            Some(src) => old_index.iter().map(|&v| src[v as usize]).collect(),
            None => old_index,
        });
        Ok(rig)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocked_batches_equal_single_frames_across_blocks_and_groups() {
        // More vertices than a block and more frames than a group, dense and sparse shapes.
        let n = 2 * BATCH_VERTICES + 321;
        let value = |i: usize, s: usize| ((i * 31 + s * 17) % 97) as f32 / 97.0 - 0.5;
        let neutral: Vec<[f32; 3]> = (0..n).map(|i| [value(i, 0), value(i, 1), value(i, 2)]).collect();
        let shapes: Vec<Shape> = (0..7)
            .map(|s| {
                let dense: Vec<[f32; 3]> = (0..n)
                    .map(|i| {
                        if s % 2 == 0 || i % 13 == s {
                            [value(i, s + 3), value(i, s + 4), 0.1]
                        } else {
                            [0.0; 3]
                        }
                    })
                    .collect();
                Shape { name: format!("s{s}"), delta: Delta::auto(dense) }
            })
            .collect();
        let rig = Rig::new("r", neutral, vec![], shapes).unwrap();
        assert!(rig.dense_shape_count() > 0 && rig.dense_shape_count() < 7);
        let frames = BATCH_FRAMES * 2 + 5;
        let weights: Vec<f32> =
            (0..frames * 7).map(|i| if i % 5 == 0 { 0.0 } else { value(i, 9) * 2.0 }).collect();
        let mut batch = vec![[0.0; 3]; frames * n];
        rig.evaluate_batch_into(&weights, &mut batch).unwrap();
        for f in 0..frames {
            assert_eq!(
                batch[f * n..(f + 1) * n],
                rig.evaluate(&weights[f * 7..(f + 1) * 7]).unwrap()[..],
                "frame {f}"
            );
        }
        let mut bad = weights.clone();
        bad[7 * 20 + 3] = f32::NAN;
        assert!(matches!(rig.evaluate_batch_into(&bad, &mut batch), Err(RigError::NonFiniteWeight { .. })));
    }
}
