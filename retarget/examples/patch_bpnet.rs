//! Experiment (issue #18, step 4): a target BPNet that reads one region's patch beside the
//! whole face (`BpNetConfig::patch_size`), for a ReenactNet with that region's patch branch
//! (`context_reenact`'s `models/reenactnet-context-R-S`).
//!
//! For a fitted bundle (`fit --out DIR`): builds the target's patch dataset of the BPNet's own
//! training frames — `data/target`'s poses, seed and jitter, through the region's crop camera
//! (`DIR/data/target-patch-R-S`) — and trains the target BPNet on both with the recipe's
//! settings, steps and the bundle's seed (`DIR/models/bpnet-target-patch-R-S`), resumable. It
//! prints both BPNets' weight MAE on the first 1,000 frames in the retargeting view (no jitter:
//! `data/target-still` and its patches, training's poses in a view it did not see). Then
//! `faceretarget eval --reenact DIR/models/reenactnet-context-R-S/checkpoint.ckpt --bpnet
//! DIR/models/bpnet-target-patch-R-S/checkpoint.ckpt …` retargets with it.
//!
//! With `--recon` it then trains a second one (`DIR/models/bpnet-target-patch-R-S-recon`) on
//! those frames plus what it will read: the context network's reconstructions of the target's
//! still frames, `D_t(E(I_t))` and the patch branch's `D^p_t(E(I_t))`, with their weights
//! (`DIR/data/target-still-recon-context-R-S`, `DIR/data/target-still-patch-R-S-recon`).
//!
//! `cargo run --release -p retarget --example patch_bpnet -- DIR mouth|left-eye|right-eye SIDE [--recon]`

use retarget::dataset::{Dataset, View};
use retarget::fit::{Bundle, Role};
use retarget::pipeline::{
    load_bpnet, patch_reconstructions, reconstructions, train_bpnet_on_mix_with_patches,
    train_bpnet_with_patches, RunOptions,
};
use retarget::regions::{find_regions, pair_regions, FacialPart};
use std::path::PathBuf;

#[path = "common/patches.rs"]
#[allow(dead_code)]
mod patches;
use patches::patch_dataset;

fn main() -> retarget::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let recon = args.get(4).map(String::as_str) == Some("--recon");
    if args.len() != 4 + recon as usize {
        eprintln!("usage: patch_bpnet BUNDLE_DIR mouth|left-eye|right-eye SIDE [--recon]");
        std::process::exit(2);
    }
    let dir = PathBuf::from(&args[1]);
    let part: FacialPart = args[2].parse()?;
    let side: usize = args[3].parse().map_err(|_| retarget::Error::Input(format!("side `{}`", args[3])))?;
    let bundle = Bundle::open(&dir)?;
    let (_, source) = bundle.rig(Role::Source, None)?;
    let (target_spec, target) = bundle.rig(Role::Target, None)?;
    let view: View = bundle.file.view.parse()?;
    let started = std::time::Instant::now();
    let (regions_s, regions_t) = (find_regions(&source, &view, 3)?, find_regions(&target, &view, 3)?);
    let pairs = pair_regions(&regions_s, &regions_t)?;
    let patch_view = regions_t[pairs[part.find(&regions_s)?]].view(&view, side);
    let recipe = bundle.recipe()?;
    let seed = bundle.file.seed;
    let kind = format!("{}-{side}", args[2]);
    let whole = Dataset::open(&dir.join("data/target"))?;
    let jittered = patch_view.with_jitter(whole.view().jitter);
    let patches = patch_dataset(
        &dir,
        &recipe,
        seed,
        (&target, &target_spec),
        jittered,
        &format!("target-patch-{kind}"),
    )?;
    println!("patch dataset: {} frames, {:.0} s", patches.manifest.frames, started.elapsed().as_secs_f64());

    let mut config = recipe.scale.bpnet_config(&target, recipe.bpnet_loss, seed);
    config.weight_loss = recipe.weight_loss;
    config.network.patch_size = Some(side);
    let model = dir.join("models").join(format!("bpnet-target-patch-{kind}"));
    let run = RunOptions { resume: true, ..Default::default() };
    let summary = train_bpnet_with_patches(
        &target,
        &whole,
        &patches,
        config.clone(),
        recipe.bpnet_steps,
        &model,
        &run,
    )?;
    println!(
        "BPNet with a {side}² {} patch: {} steps, {:.0} images/s; {:.0} s in all",
        args[2],
        summary.steps,
        summary.images_per_second,
        started.elapsed().as_secs_f64()
    );

    // The still frames (no jitter), as retargeting renders them.
    let still = Dataset::open(&dir.join("data/target-still"))?;
    let still_patches = patch_dataset(
        &dir,
        &recipe,
        seed,
        (&target, &target_spec),
        patch_view,
        &format!("target-still-patch-{kind}"),
    )?;
    let n = 1000.min(still.manifest.frames);
    let first = |d: &Dataset| (0..n).map(|i| d.image(i)).collect::<retarget::Result<Vec<_>>>();
    let (images, patch_images) = (first(&still)?, first(&still_patches)?);
    let truth = (0..n).map(|i| bpnet::LabelledImages::weights(&still, i)).collect::<Result<Vec<_>, _>>()?;
    let mae = |predicted: &[Vec<f32>]| {
        let values =
            predicted.iter().zip(&truth).flat_map(|(p, t)| p.iter().zip(t).map(|(a, b)| (a - b).abs()));
        values.map(f64::from).sum::<f64>() / (n * target.shape_count()) as f64
    };
    let with_patch = load_bpnet(&model.join("checkpoint.ckpt"), &target)?;
    let whole_only = load_bpnet(&bundle.models().target_bpnet, &target)?;
    println!(
        "weight MAE, still frames 0..{n}: image + patch {:.4}, image only (the bundle's) {:.4}",
        mae(&with_patch.predict_rgb(&images, Some(&patch_images))?),
        mae(&whole_only.predict_rgb(&images, None)?)
    );
    if recon {
        let reenact = dir.join("models").join(format!("reenactnet-context-{kind}")).join("checkpoint.ckpt");
        let data = dir.join("data");
        let recon_whole = reconstructions(
            &reenact,
            &still,
            &data.join(format!("target-still-recon-context-{kind}")),
            &run,
        )?;
        let recon_patches = patch_reconstructions(
            &reenact,
            &still,
            &still_patches,
            &data.join(format!("target-still-patch-{kind}-recon")),
            &run,
        )?;
        let model = dir.join("models").join(format!("bpnet-target-patch-{kind}-recon"));
        let parts = [(&whole, &patches), (&recon_whole, &recon_patches)];
        let summary =
            train_bpnet_on_mix_with_patches(&target, &parts, config, recipe.bpnet_steps, &model, &run)?;
        let mixed = load_bpnet(&model.join("checkpoint.ckpt"), &target)?;
        println!(
            "BPNet on renders + reconstructions: {} steps, {:.0} s in all; weight MAE, still frames 0..{n}: {:.4}",
            summary.steps,
            started.elapsed().as_secs_f64(),
            mae(&mixed.predict_rgb(&images, Some(&patch_images))?)
        );
    }
    Ok(())
}
