//! The backward pass against central finite differences of the forward pass, with visibility
//! and shadows held fixed: a coordinate whose ±ε renders change any pixel's triangle or shadow
//! is skipped (that is a silhouette or shadow edge, outside what the hard rasterizer
//! differentiates), and so is one where two step sizes disagree (a shading kink within the step).
//! Tolerance: |analytic − FD| ≤ 2% of |FD| + 1% of the largest gradient checked + 5e-4 (the
//! f32 rounding of the loss divided by the step).

use glam::Vec3;
use proptest::prelude::*;
use raster::{Camera, FovAxis, Mesh, RenderSettings, Renderer, Scene, Shading, Texture, UvLayout, UvOrigin};

const SIZE: usize = 24;

/// A bumpy height-field patch: a proper surface (no holes), so pixels inside it see one triangle.
/// Positions, triangles and per-vertex UVs.
type Patch = (Vec<[f32; 3]>, Vec<[u32; 3]>, Vec<[f32; 2]>);

fn patch(n: usize, bumps: &[(f32, f32, f32)]) -> Patch {
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (i as f32 / (n - 1) as f32 * 2.0 - 1.0, j as f32 / (n - 1) as f32 * 2.0 - 1.0);
            let z: f32 = bumps
                .iter()
                .map(|&(bx, by, a)| a * (-((x - bx).powi(2) + (y - by).powi(2)) * 4.0).exp())
                .sum();
            positions.push([x, y, z]);
            // Away from the repeat seam, where bilinear filtering's slope jumps.
            uvs.push([0.2 + 0.3 * (x + 1.0), 0.2 + 0.3 * (y + 1.0)]);
        }
    }
    let mut triangles = Vec::new();
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let (a, b, c, d) = (
                (j * n + i) as u32,
                (j * n + i + 1) as u32,
                ((j + 1) * n + i + 1) as u32,
                ((j + 1) * n + i) as u32,
            );
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    (positions, triangles, uvs)
}

#[derive(Debug)]
struct Case {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    uvs: Vec<[f32; 2]>,
    scene: Scene,
    weights: Vec<Vec3>,
    settings: RenderSettings,
}

impl Case {
    fn mesh<'a>(&'a self, positions: &'a [[f32; 3]]) -> Mesh<'a> {
        let mut mesh = Mesh::new(positions, &self.triangles);
        if self.scene.texture.is_some() {
            mesh.uvs = Some(UvLayout::PerVertex(&self.uvs));
            mesh.uv_origin = UvOrigin::Bottom;
        }
        mesh
    }

    /// L = Σ w ⊙ I in f64, plus the visibility and shadow state to compare.
    fn loss(&self, positions: &[[f32; 3]], scene: &Scene) -> (f64, Vec<u32>, Vec<bool>) {
        let mut r = Renderer::new();
        let frame = r.render(&self.mesh(positions), scene, &self.settings).unwrap();
        let loss = frame.color.iter().zip(&self.weights).map(|(c, w)| c.dot(*w) as f64).sum();
        (loss, r.visibility().iter().map(|f| f.triangle).collect(), r.shadow_mask().to_vec())
    }
}

fn case() -> impl Strategy<Value = Case> {
    (
        proptest::collection::vec((-0.8f32..0.8, -0.8f32..0.8, -0.4f32..0.5), 1..4),
        (-0.4f32..0.4, -0.4f32..0.4),
        ((-3.0f32..3.0), (1.0f32..3.0), (1.5f32..4.0)),
        0usize..4,
        any::<bool>(),
        any::<u64>(),
    )
        .prop_map(|(bumps, (yaw, pitch), light, mode, shadows, seed)| {
            let (positions, triangles, uvs) = patch(9, &bumps);
            let eye = Vec3::new(yaw.sin(), pitch.sin(), yaw.cos() * pitch.cos()) * 4.0;
            let mut scene = Scene::new(Camera::look_at(eye, Vec3::ZERO, Vec3::Y, 0.75, FovAxis::Y));
            scene.light.position = Vec3::new(light.0, light.1, light.2);
            scene.material.shininess = 12.0;
            scene.material.specular = Vec3::splat(0.4);
            match mode {
                0 => {}
                1 => scene.light.falloff = true,
                2 => scene.shading = Shading::Diffuse,
                _ => {
                    // Texels linear in (u, v): bilinear filtering is then exactly linear, so the
                    // uv chain is checked without the slope jumps filtering has at texel
                    // centres of general content.
                    let texels = (0..64)
                        .map(|i| Vec3::new(0.1 + 0.1 * (i % 8) as f32, 0.1 + 0.1 * (i / 8) as f32, 0.5))
                        .collect();
                    scene.texture = Some(Texture::new(8, 8, texels).unwrap());
                }
            }
            let mut state = seed | 1;
            let mut next = move || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state % 2001) as f32 / 1000.0 - 1.0
            };
            let weights = (0..SIZE * SIZE).map(|_| Vec3::new(next(), next(), next())).collect();
            let settings = RenderSettings { shadows, shadow_bias: 1e-3, ..RenderSettings::new(SIZE, SIZE) };
            Case { positions, triangles, uvs, scene, weights, settings }
        })
}

/// The finite difference where the loss is smooth around the point: two step sizes agree.
/// Where they do not, a kink lies within the step (PyTorch3D's Phong cuts the specular term off
/// at `n·l = 0`, `relu` has a corner, bilinear filtering changes slope at texel centres).
fn smooth_difference(coarse: Option<f64>, fine: Option<f64>) -> Option<f64> {
    let (c, f) = (coarse?, fine?);
    ((c - f).abs() <= 0.01 * c.abs().max(f.abs()) + 5e-4).then_some(f)
}

fn check(analytic: &[f32], fd: &[Option<f64>], what: &str) -> Result<usize, TestCaseError> {
    let scale =
        analytic.iter().zip(fd).filter(|(_, f)| f.is_some()).map(|(a, _)| a.abs()).fold(0.0f32, f32::max)
            as f64;
    let mut checked = 0;
    for (a, f) in analytic.iter().zip(fd) {
        if let Some(f) = f {
            let err = (*a as f64 - f).abs();
            prop_assert!(
                err <= 0.02 * f.abs() + 0.01 * scale + 1e-4,
                "{what}: analytic {a} vs finite difference {f} (scale {scale})"
            );
            checked += 1;
        }
    }
    Ok(checked)
}

proptest! {
    // A fixed seed: CI checks the same cases every run (set PROPTEST_CASES higher to explore).
    #![proptest_config(ProptestConfig { rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_0ff1), ..ProptestConfig::with_cases(cases()) })]

    #[test]
    fn vertex_gradients_match_finite_differences(case in case(), picks in proptest::collection::vec((0usize..81, 0usize..3), 10)) {
        let mesh = case.mesh(&case.positions);
        let mut renderer = Renderer::new();
        let (_, tape) = renderer.render_differentiable(&mesh, &case.scene, &case.settings).unwrap();
        let grads = tape.backward(&mesh, &case.weights).unwrap();
        let (_, base_vis, base_lit) = case.loss(&case.positions, &case.scene);
        let mut analytic = Vec::new();
        let mut fd = Vec::new();
        for &(v, axis) in &picks {
            let central = |eps: f32| {
                let mut plus = case.positions.clone();
                let mut minus = case.positions.clone();
                plus[v][axis] += eps;
                minus[v][axis] -= eps;
                let (lp, vp, sp) = case.loss(&plus, &case.scene);
                let (lm, vm, sm) = case.loss(&minus, &case.scene);
                let steady = vp == base_vis && vm == base_vis && sp == base_lit && sm == base_lit;
                steady.then(|| (lp - lm) / (2.0 * eps as f64))
            };
            analytic.push(grads.positions[v][axis]);
            fd.push(smooth_difference(central(4e-3), central(2e-3)));
        }
        check(&analytic, &fd, "dL/dV")?;
    }

    #[test]
    fn light_gradients_match_finite_differences(case in case()) {
        let mesh = case.mesh(&case.positions);
        let mut renderer = Renderer::new();
        let (_, tape) = renderer.render_differentiable(&mesh, &case.scene, &case.settings).unwrap();
        let grads = tape.backward(&mesh, &case.weights).unwrap();
        let (_, _, base_lit) = case.loss(&case.positions, &case.scene);
        let mut fd = Vec::new();
        for axis in 0..3 {
            let central = |eps: f32| {
                let (mut plus, mut minus) = (case.scene.clone(), case.scene.clone());
                plus.light.position[axis] += eps;
                minus.light.position[axis] -= eps;
                let (lp, _, sp) = case.loss(&case.positions, &plus);
                let (lm, _, sm) = case.loss(&case.positions, &minus);
                (sp == base_lit && sm == base_lit).then(|| (lp - lm) / (2.0 * eps as f64))
            };
            fd.push(smooth_difference(central(2e-2), central(1e-2)));
        }
        check(&grads.light_position.to_array(), &fd, "dL/d(light)")?;
    }
}

#[test]
fn texture_gradient_matches_finite_differences() {
    let (positions, triangles, uvs) = patch(7, &[(0.1, -0.2, 0.3)]);
    let mut scene =
        Scene::new(Camera::look_at(Vec3::new(0.3, 0.2, 4.0), Vec3::ZERO, Vec3::Y, 0.75, FovAxis::Y));
    let texels: Vec<Vec3> =
        (0..16).map(|i| Vec3::new((i % 4) as f32 / 4.0, (i / 4) as f32 / 4.0, 0.3)).collect();
    scene.texture = Some(Texture::new(4, 4, texels).unwrap());
    let weights: Vec<Vec3> =
        (0..SIZE * SIZE).map(|i| Vec3::new(((i * 7) % 5) as f32 - 2.0, 1.0, 0.5)).collect();
    let case = Case { positions, triangles, uvs, scene, weights, settings: RenderSettings::new(SIZE, SIZE) };
    let mesh = case.mesh(&case.positions);
    let mut renderer = Renderer::new();
    let (_, tape) = renderer.render_differentiable(&mesh, &case.scene, &case.settings).unwrap();
    let grads = tape.backward(&mesh, &case.weights).unwrap();
    let texture_grad = grads.texture.unwrap();
    // The image is linear in the texels: finite differences are exact up to rounding.
    for texel in [0, 5, 10, 15] {
        let (mut plus, mut minus) = (case.scene.clone(), case.scene.clone());
        plus.texture.as_mut().unwrap().texels[texel].x += 0.01;
        minus.texture.as_mut().unwrap().texels[texel].x -= 0.01;
        let fd = (case.loss(&case.positions, &plus).0 - case.loss(&case.positions, &minus).0) / 0.02;
        let ours = texture_grad[texel].x as f64;
        assert!((ours - fd).abs() <= 1e-3 * fd.abs().max(1.0), "texel {texel}: {ours} vs {fd}");
    }
}

/// 48 cases, or `PROPTEST_CASES`.
fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(48)
}
