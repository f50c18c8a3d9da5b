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
//! `cargo run --release -p retarget --example refine_probe -- DIR ITERATIONS LAMBDA MODE [--reenact CKPT] TAKE|SUITE_DIR...`
//! (MODE `pixels`: the L1 between the render and the reenacted image; `decoder`: between the
//! target decoder's reconstruction of the render, `D_t(E(R(w)))`, and the reenacted image;
//! `patch`: `pixels` plus the L1 between the render of the patch branch's box, through its crop
//! camera, and the patch branch's `D^p_t(E(I_s))`. `--reenact CKPT` reenacts with that
//! ReenactNet instead of the bundle's, such as `context_reenact`'s patch-branch network).

use autoenc::Identity;
use rayon::prelude::*;
use retarget::dataset::{RigView, View};
use retarget::eval::{score, GroundTruth};
use retarget::fit::{Bundle, Role};
use retarget::pipeline::{post_process, render_l1_and_gradient, render_loss_and_gradient, NetworkRetargeter};
use std::path::{Path, PathBuf};

/// One Adam step on `w` for gradient `g` (moments `m`, `v`, step `t` from 1), towards `start`
/// with weight `lambda`, projected onto [0, 1].
fn adam_step(w: &mut [f32], g: &[f32], start: &[f32], m: &mut [f32], v: &mut [f32], t: usize, lambda: f32) {
    let (lr, b1, b2) = (0.02f32, 0.9f32, 0.999f32);
    for k in 0..w.len() {
        let g = g[k] + 2.0 * lambda * (w[k] - start[k]);
        m[k] = b1 * m[k] + (1.0 - b1) * g;
        v[k] = b2 * v[k] + (1.0 - b2) * g * g;
        let (mh, vh) = (m[k] / (1.0 - b1.powi(t as i32)), v[k] / (1.0 - b2.powi(t as i32)));
        w[k] = (w[k] - lr * mh / (vh.sqrt() + 1e-8)).clamp(0.0, 1.0);
    }
}

/// Pixels: Adam on `mean |R(w) − I| + λ ‖w − w₀‖²`, one frame; with `patch` (the patch view
/// and the frame's patch) plus `mean |R_p(w) − I_p|`.
fn refine(
    rig: &blendshape::Rig,
    view: &RigView,
    image: &[u8],
    patch: Option<(&RigView, &[u8])>,
    start: &[f32],
    iterations: usize,
    lambda: f32,
) -> Vec<f32> {
    let mut w = start.to_vec();
    let (mut m, mut v) = (vec![0f32; w.len()], vec![0f32; w.len()]);
    for t in 1..=iterations {
        let Ok((_, mut g)) = render_l1_and_gradient(rig, view, None, image, &w) else { break };
        if let Some((patch_view, patch_image)) = patch {
            let Ok((_, gp)) = render_l1_and_gradient(rig, patch_view, None, patch_image, &w) else { break };
            g.iter_mut().zip(gp).for_each(|(a, b)| *a += b);
        }
        adam_step(&mut w, &g, start, &mut m, &mut v, t, lambda);
    }
    w
}

/// Through the decoder: Adam on `mean |D_t(E(R(w))) − Ī| + λ ‖w − w₀‖²` for frames whose
/// reenacted images `Ī = D_t(E(I_s))` are given: both sides are the target decoder's drawings,
/// so its softness cancels. Batched over frames; `net` is on an autodiff device.
fn refine_through_decoder(
    rig: &blendshape::Rig,
    view: &RigView,
    net: &autoenc::Reenactor,
    images: &[Vec<u8>],
    starts: &[f32],
    iterations: usize,
    lambda: f32,
) -> retarget::Result<Vec<f32>> {
    let k = rig.shape_count();
    let side = view.view().size;
    let device = trainkit::training_device();
    let mut out = Vec::with_capacity(starts.len());
    for (chunk, start) in images.chunks(64).zip(starts.chunks(64 * k)) {
        let b = chunk.len();
        let all: Vec<usize> = (0..b).collect();
        let goal =
            trainkit::batch_tensor(&trainkit::InMemoryImages::new(side, chunk.to_vec())?, &all, &device)?;
        let mut w = start.to_vec();
        let (mut m, mut v) = (vec![0f32; w.len()], vec![0f32; w.len()]);
        for t in 1..=iterations {
            let renders: Vec<Vec<u8>> = w
                .par_chunks(k)
                .map_init(raster::Renderer::new, |r, wf| view.render(r, wf, None))
                .collect::<retarget::Result<_>>()?;
            let x = trainkit::batch_tensor(&trainkit::InMemoryImages::new(side, renders)?, &all, &device)?
                .require_grad();
            let drawn = net.net.reconstruct(x.clone(), Identity::Target);
            // Each frame's own mean: the batch mean times b.
            let loss = (drawn - goal.clone()).abs().mean() * b as f64;
            let grads = loss.backward();
            let gx: Vec<f32> = x.grad(&grads).expect("input gradient").into_data().iter::<f32>().collect();
            let plane = side * side;
            let g: Vec<f32> = (0..b)
                .into_par_iter()
                .flat_map_iter(|f| {
                    let gf = &gx[f * 3 * plane..(f + 1) * 3 * plane];
                    let pixel_grad = |_: &[glam::Vec3]| {
                        let grad = (0..plane)
                            .map(|p| glam::Vec3::new(gf[p], gf[plane + p], gf[2 * plane + p]))
                            .collect();
                        (0.0, grad)
                    };
                    render_loss_and_gradient(rig, view, None, &w[f * k..(f + 1) * k], pixel_grad)
                        .map(|(_, g)| g)
                        .unwrap_or_else(|_| vec![0.0; k])
                })
                .collect();
            adam_step(&mut w, &g, start, &mut m, &mut v, t, lambda);
        }
        out.extend(w);
    }
    Ok(out)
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
    let (through_decoder, with_patch) = match args[4].as_str() {
        "pixels" => (false, false),
        "decoder" => (true, false),
        "patch" => (false, true),
        other => return Err(retarget::Error::Input(format!("mode `{other}`: pixels, decoder or patch"))),
    };
    let mut rest: Vec<String> = args[5..].to_vec();
    let reenact_path = match rest.iter().position(|a| a == "--reenact") {
        Some(i) if i + 1 < rest.len() => {
            let path = PathBuf::from(rest.remove(i + 1));
            rest.remove(i);
            Some(path)
        }
        Some(_) => return Err(retarget::Error::Input("--reenact needs a checkpoint".into())),
        None => None,
    };
    let bundle = Bundle::open(&dir)?;
    let (_, source) = bundle.rig(Role::Source, None)?;
    let (_, target) = bundle.rig(Role::Target, None)?;
    let mut models = bundle.models();
    if let Some(path) = reenact_path {
        models.reenact = path;
    }
    let decoder_net = through_decoder
        .then(|| autoenc::Reenactor::load(&bundle.models().reenact, &trainkit::training_device()))
        .transpose()?;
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
    // The patch branch's target box, as its checkpoint recorded it.
    let patch_view: Option<View> = match with_patch {
        true => match nets.reenactor.trained_patch_views()[1] {
            Some(text) => Some(text.parse()?),
            None => {
                return Err(retarget::Error::Input(
                    "mode `patch` needs a ReenactNet with a patch branch (--reenact)".into(),
                ))
            }
        },
        false => None,
    };
    let on_patch = patch_view.map(|v| v.on(&target));
    // The patch branch's reenacted patches of `frames` source weights.
    let reenacted_patches = |frames: &[&[f32]]| -> retarget::Result<Vec<Vec<u8>>> {
        if on_patch.is_none() {
            return Ok(Vec::new());
        }
        let renders: Vec<Vec<u8>> = frames
            .par_iter()
            .map_init(raster::Renderer::new, |r, w| on_source.render(r, w, None))
            .collect::<retarget::Result<_>>()?;
        Ok(nets.reenactor.translate_patch_rgb(&renders, Identity::Target)?)
    };
    let truth = GroundTruth::by_names(&source, &target);
    let names: Vec<String> = target.shape_names().map(str::to_string).collect();
    let k = target.shape_count();
    let refine_all = |images: &[Vec<u8>], patches: &[Vec<u8>], starts: &[f32]| -> Vec<f32> {
        images
            .par_iter()
            .enumerate()
            .flat_map_iter(|(f, image)| {
                let patch = on_patch.as_ref().zip(patches.get(f)).map(|(v, p)| (v, p.as_slice()));
                refine(&target, &on_target, image, patch, &starts[f * k..(f + 1) * k], iterations, lambda)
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
    // Ours is refined in the chosen mode; the bound (exact renders) always in pixels.
    let refine_ours = |images: &[Vec<u8>],
                       patches: &[Vec<u8>],
                       starts: &[f32]|
     -> retarget::Result<Vec<f32>> {
        match &decoder_net {
            Some(net) => refine_through_decoder(&target, &on_target, net, images, starts, iterations, lambda),
            None => Ok(refine_all(images, patches, starts)),
        }
    };
    let source_rest = vec![0.0; source.shape_count()];
    let neutral_patches = reenacted_patches(&[&source_rest])?;
    let neutral_refined = refine_ours(&reenacted_neutral, &neutral_patches, &neutral_plain)?;
    let bound_neutral = nets.target_bpnet.predict_rgb(std::slice::from_ref(&target_neutral), None)?.concat();
    // The bound refines against exact renders: the whole frame only, in every mode.
    let bound_neutral_refined = refine_all(&[target_neutral], &[], &bound_neutral);
    println!("take | neutral | ours | ours refined | bound | bound refined (mean vertex error; {iterations} iterations, λ {lambda}, {})", args[4]);
    // A folder is a suite: its takes plus the generated ones (seed 7, as `eval --suite`).
    let (source_spec, _) = bundle.rig(Role::Source, None)?;
    let space = source_spec.expression_space(&source)?;
    let mut takes = Vec::new();
    for arg in &rest {
        let path = Path::new(arg);
        if path.is_dir() {
            let found = retarget::suite::collect_takes(&[path.to_path_buf()], &source, &space, 60.0, 7)?;
            takes.extend(found.takes.into_iter().map(|t| (t.name, t.animation)));
        } else {
            let take = retarget::read_take(path, 60.0, &source)?;
            let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            takes.push((name, take.on_rig));
        }
    }
    let mut removed = [0f64; 4];
    let count = takes.len();
    for (name, animation) in &takes {
        let started = std::time::Instant::now();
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
        let frames: Vec<&[f32]> = (0..animation.frame_count()).map(|f| animation.frame(f)).collect();
        let patches = reenacted_patches(&frames)?;
        let refined_raw = refine_ours(&result.reenacted, &patches, &uncal)?;
        let ours_refined = finish(refined_raw.clone(), &neutral_refined)?;
        let raw = |w: Vec<f32>| blendshape::Animation::new(names.clone(), rate, w);
        let (uncal_ours, uncal_refined) = (raw(uncal.clone())?, raw(refined_raw)?);
        let truth_renders = nets.render_target(&truth_anim)?;
        let mut bound_raw = Vec::new();
        for chunk in truth_renders.chunks(64) {
            bound_raw.extend(nets.target_bpnet.predict_rgb(chunk, None)?.concat());
        }
        let bound = finish(bound_raw.clone(), &bound_neutral)?;
        let bound_refined = finish(refine_all(&truth_renders, &[], &bound_raw), &bound_neutral_refined)?;
        let neutral =
            blendshape::Animation::new(names.clone(), rate, vec![0.0; k * animation.frame_count()])?;
        let e = |a: &blendshape::Animation| -> retarget::Result<f32> {
            Ok(score("m", &target, a, &truth_anim)?.mean_vertex_error)
        };
        let errors = [e(&neutral)?, e(&result.animation)?, e(&ours_refined)?, e(&bound)?, e(&bound_refined)?];
        println!(
            "  uncalibrated and unsmoothed: ours {:.5}, refined {:.5}",
            e(&uncal_ours)?,
            e(&uncal_refined)?
        );
        // The channels whose weight error the refinement raised most.
        let (a, b) = (
            score("a", &target, &result.animation, &truth_anim)?,
            score("b", &target, &ours_refined, &truth_anim)?,
        );
        let mut worse: Vec<(f32, usize)> = (0..k).map(|j| (b.per_channel[j] - a.per_channel[j], j)).collect();
        worse.sort_by(|x, y| y.0.total_cmp(&x.0));
        let line: Vec<String> = worse[..5]
            .iter()
            .map(|&(d, j)| format!("{} {:.3}→{:.3}", names[j], a.per_channel[j], a.per_channel[j] + d))
            .collect();
        println!("  weight MAE raised most: {}", line.join(", "));
        for m in 0..4 {
            removed[m] += (1.0 - errors[m + 1] / errors[0]) as f64 / count as f64;
        }
        println!(
            "{name} | {:.5} | {:.5} | {:.5} | {:.5} | {:.5} ({:.0} s)",
            errors[0],
            errors[1],
            errors[2],
            errors[3],
            errors[4],
            started.elapsed().as_secs_f64()
        );
    }
    println!(
        "share of the neutral's error removed, mean over the takes: ours {:.1}%, refined {:.1}%, bound {:.1}%, \
         bound refined {:.1}%",
        100.0 * removed[0],
        100.0 * removed[1],
        100.0 * removed[2],
        100.0 * removed[3]
    );
    Ok(())
}
