//! Experiment (issue #18, "a BPNet that reads what it is given"): refine BPNet's reading of each
//! reenacted image by analysis by synthesis. Starting at BPNet's weights `w₀`, Adam on
//! `mean |R(w) − Ī_t| + λ ‖w − w₀‖²` through the differentiable rasterizer (the rendering loss
//! BPNet trains with, here at inference), weights kept in [0, 1]. The neutral frame is refined
//! the same way, then calibration and smoothing run as in `retarget`.
//!
//! On each take (names as ground truth) it prints the mean vertex error of: the neutral pose,
//! ours, ours refined, BPNet on the ground-truth renders (the bound) and that refined (which
//! should approach 0: a render is reproduced exactly by its own weights).
//!
//! `cargo run --release -p retarget --example refine_probe -- DIR ITERATIONS LAMBDA SIGMA TAKE...`
//! (SIGMA: the Gaussian both images are blurred by before the L1, in pixels; 0 for none).

use autoenc::Identity;
use rayon::prelude::*;
use retarget::dataset::{RigView, View};
use retarget::eval::{score, GroundTruth};
use retarget::fit::{Bundle, Role};
use retarget::pipeline::{post_process, render_loss_and_gradient, NetworkRetargeter};
use std::path::{Path, PathBuf};

/// The 1-D Gaussian resampling of a row of `n` values as taps `(output, input, weight)`, each
/// output's weights summing to 1 (clamped at the ends).
fn gaussian_taps(n: usize, sigma: f32) -> Vec<(usize, usize, f32)> {
    if sigma <= 0.0 {
        return (0..n).map(|i| (i, i, 1.0)).collect();
    }
    let r = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-r..=r).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let total: f32 = kernel.iter().sum();
    let mut taps = Vec::new();
    for i in 0..n as i64 {
        for (t, d) in (-r..=r).enumerate() {
            taps.push((i as usize, (i + d).clamp(0, n as i64 - 1) as usize, kernel[t] / total));
        }
    }
    taps
}

/// A separable blur of a `side²` image of 3 channels (`transpose`: its adjoint).
fn blur(image: &[[f32; 3]], side: usize, taps: &[(usize, usize, f32)], transpose: bool) -> Vec<[f32; 3]> {
    let pass = |src: &[[f32; 3]], horizontal: bool| {
        let mut out = vec![[0f32; 3]; src.len()];
        for line in 0..side {
            let at = |k: usize| if horizontal { line * side + k } else { k * side + line };
            for &(o, i, w) in taps {
                let (o, i) = if transpose { (i, o) } else { (o, i) };
                for c in 0..3 {
                    out[at(o)][c] += w * src[at(i)][c];
                }
            }
        }
        out
    };
    pass(&pass(image, true), false)
}

/// Adam over the weights on `mean |G ∗ R(w) − G ∗ I| + λ ‖w − w₀‖²` (G a Gaussian of `sigma`
/// pixels, none at 0), projected onto [0, 1] after each step.
fn refine(
    rig: &blendshape::Rig,
    view: &RigView,
    image: &[u8],
    start: &[f32],
    iterations: usize,
    lambda: f32,
    sigma: f32,
) -> Vec<f32> {
    let side = view.view().size;
    let taps = gaussian_taps(side, sigma);
    let encoding = view.view().encoding;
    let decoded: Vec<[f32; 3]> = image
        .chunks_exact(3)
        .map(|p| [encoding.decode(p[0]), encoding.decode(p[1]), encoding.decode(p[2])])
        .collect();
    let target = blur(&decoded, side, &taps, false);
    let (lr, b1, b2) = (0.02f32, 0.9f32, 0.999f32);
    let mut w = start.to_vec();
    let (mut m, mut v) = (vec![0f32; w.len()], vec![0f32; w.len()]);
    for t in 1..=iterations {
        let loss = |color: &[glam::Vec3]| {
            let rendered: Vec<[f32; 3]> = color.iter().map(|c| c.to_array()).collect();
            let blurred = blur(&rendered, side, &taps, false);
            let n = (blurred.len() * 3) as f32;
            let mut value = 0f64;
            let signs: Vec<[f32; 3]> = blurred
                .iter()
                .zip(&target)
                .map(|(a, b)| {
                    let mut g = [0f32; 3];
                    for c in 0..3 {
                        let d = a[c] - b[c];
                        value += d.abs() as f64;
                        g[c] = if d == 0.0 { 0.0 } else { d.signum() / n };
                    }
                    g
                })
                .collect();
            let grad = blur(&signs, side, &taps, true).into_iter().map(glam::Vec3::from).collect();
            (value / n as f64, grad)
        };
        let Ok((_, mut g)) = render_loss_and_gradient(rig, view, None, &w, loss) else { break };
        for k in 0..w.len() {
            g[k] += 2.0 * lambda * (w[k] - start[k]);
            m[k] = b1 * m[k] + (1.0 - b1) * g[k];
            v[k] = b2 * v[k] + (1.0 - b2) * g[k] * g[k];
            let (mh, vh) = (m[k] / (1.0 - b1.powi(t as i32)), v[k] / (1.0 - b2.powi(t as i32)));
            w[k] = (w[k] - lr * mh / (vh.sqrt() + 1e-8)).clamp(0.0, 1.0);
        }
    }
    w
}

fn main() -> retarget::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 6 {
        eprintln!("usage: refine_probe BUNDLE_DIR ITERATIONS LAMBDA SIGMA TAKE...");
        std::process::exit(2);
    }
    let dir = PathBuf::from(&args[1]);
    let iterations: usize = args[2].parse().map_err(|_| retarget::Error::Input("ITERATIONS".into()))?;
    let lambda: f32 = args[3].parse().map_err(|_| retarget::Error::Input("LAMBDA".into()))?;
    let sigma: f32 = args[4].parse().map_err(|_| retarget::Error::Input("SIGMA".into()))?;
    let bundle = Bundle::open(&dir)?;
    let (_, source) = bundle.rig(Role::Source, None)?;
    let (_, target) = bundle.rig(Role::Target, None)?;
    let models = bundle.models();
    let nets = NetworkRetargeter::load(
        &source,
        &target,
        &models.reenact,
        &models.target_bpnet,
        models.source_bpnet.as_deref(),
        None,
    )?;
    let view: View = bundle.file.view.parse()?;
    let (on_source, on_target) = (view.on(&source), view.on(&target));
    let truth = GroundTruth::by_names(&source, &target);
    let names: Vec<String> = target.shape_names().map(str::to_string).collect();
    let k = target.shape_count();
    let refine_all = |images: &[Vec<u8>], starts: &[f32]| -> Vec<f32> {
        images
            .par_iter()
            .enumerate()
            .flat_map_iter(|(f, image)| {
                refine(&target, &on_target, image, &starts[f * k..(f + 1) * k], iterations, lambda, sigma)
            })
            .collect()
    };
    // The neutral frame's reading, plain and refined.
    let mut renderer = raster::Renderer::new();
    let source_neutral = on_source.render(&mut renderer, &vec![0.0; source.shape_count()], None)?;
    let target_neutral = on_target.render(&mut renderer, &vec![0.0; k], None)?;
    let reenacted_neutral =
        nets.reenactor.translate_rgb(std::slice::from_ref(&source_neutral), Identity::Target)?;
    let neutral_plain = nets.neutral_weights()?;
    let neutral_refined = refine_all(&reenacted_neutral, &neutral_plain);
    let bound_neutral = nets.target_bpnet.predict_rgb(std::slice::from_ref(&target_neutral))?.concat();
    let bound_neutral_refined = refine_all(&[target_neutral], &bound_neutral);
    println!("take | neutral | ours | ours refined | bound | bound refined (mean vertex error; {iterations} iterations, λ {lambda})");
    for take_path in &args[5..] {
        let started = std::time::Instant::now();
        let take = retarget::read_take(Path::new(take_path), 60.0, &source)?;
        let animation = &take.on_rig;
        let truth_anim =
            animation.map_to_rig(&truth.map, &target, (0.0, 1.0), blendshape::WeightPolicy::Clamp)?;
        let result = nets.run(animation)?;
        let rate = animation.frame_rate();
        let finish = |raw: Vec<f32>, neutral: &[f32]| -> retarget::Result<blendshape::Animation> {
            let raw = blendshape::Animation::new(names.clone(), rate, raw)?;
            Ok(post_process(&raw, neutral, &Default::default(), blendshape::Smoothing::DEFAULT)?.1)
        };
        let uncal: Vec<f32> =
            (0..animation.frame_count()).flat_map(|f| result.uncalibrated.frame(f).to_vec()).collect();
        let ours_refined = finish(refine_all(&result.reenacted, &uncal), &neutral_refined)?;
        let truth_renders = nets.render_target(&truth_anim)?;
        let mut bound_raw = Vec::new();
        for chunk in truth_renders.chunks(64) {
            bound_raw.extend(nets.target_bpnet.predict_rgb(chunk)?.concat());
        }
        let bound = finish(bound_raw.clone(), &bound_neutral)?;
        let bound_refined = finish(refine_all(&truth_renders, &bound_raw), &bound_neutral_refined)?;
        let neutral =
            blendshape::Animation::new(names.clone(), rate, vec![0.0; k * animation.frame_count()])?;
        let e = |a: &blendshape::Animation| -> retarget::Result<f32> {
            Ok(score("m", &target, a, &truth_anim)?.mean_vertex_error)
        };
        println!(
            "{} | {:.5} | {:.5} | {:.5} | {:.5} | {:.5} ({:.0} s)",
            Path::new(take_path).file_stem().map(|s| s.to_string_lossy()).unwrap_or_default(),
            e(&neutral)?,
            e(&result.animation)?,
            e(&ours_refined)?,
            e(&bound)?,
            e(&bound_refined)?,
            started.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
