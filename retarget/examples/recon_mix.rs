//! Experiment: the target BPNet of a fitted bundle retrained on its dataset plus the target
//! decoder's reconstructions `D_t(E(I_t))` of the target's frames in the retargeting view, so
//! it learns to read images as ReenactNet draws them (issue #18, step 4). Same recipe, seed and
//! steps as `fit`'s BPNet; writes `data/target-still-recon` and `models/bpnet-target-mix` in
//! the bundle's folder (resumable).
//!
//! `cargo run --release -p retarget --example recon_mix -- out/fit/ict-mh-s1 [--control | --both | --from DATA]`
//!
//! `--control` mixes in the still frames as rendered instead of their reconstructions
//! (`models/bpnet-target-still-mix`): what the view alone brings. `--both` mixes in both
//! (`models/bpnet-target-both-mix`: jittered renders, still renders, reconstructions).
//! `--from DATA` mixes in an existing reconstruction dataset of the bundle (`data/DATA`, such
//! as `patch_bpnet --recon`'s `target-still-recon-context-mouth-64`, drawn by another
//! ReenactNet) instead (`models/bpnet-target-mix-DATA`).

use retarget::dataset::Dataset;
use retarget::fit::{Bundle, Recipe, Role};
use retarget::pipeline::{reconstructions, train_bpnet_on_mix, RunOptions};

fn main() -> retarget::Result<()> {
    let Some(dir) = std::env::args().nth(1).map(std::path::PathBuf::from) else {
        eprintln!("usage: recon_mix BUNDLE_DIR [--control | --both | --from DATA]");
        std::process::exit(2);
    };
    let mode = std::env::args().nth(2).unwrap_or_default();
    let (control, both) = (mode == "--control", mode == "--both");
    let bundle = Bundle::open(&dir)?;
    let (_, target) = bundle.rig(Role::Target, None)?;
    let run = RunOptions { resume: true, ..Default::default() };
    let still = Dataset::open(&dir.join("data/target-still"))?;
    let started = std::time::Instant::now();
    let from = (mode == "--from").then(|| std::env::args().nth(3)).flatten();
    let recon = if let Some(name) = &from {
        Dataset::open(&dir.join("data").join(name))?
    } else if control {
        Dataset::open(&dir.join("data/target-still"))?
    } else {
        reconstructions(&bundle.models().reenact, &still, &dir.join("data/target-still-recon"), &run)?
    };
    println!("reconstructions: {} frames in {:.0} s", recon.manifest.frames, started.elapsed().as_secs_f64());
    let jittered = Dataset::open(&dir.join("data/target"))?;
    let recipe = Recipe::recommended();
    let mut config = recipe.scale.bpnet_config(&target, recipe.bpnet_loss, bundle.file.seed);
    config.weight_loss = recipe.weight_loss;
    let named = from.map(|name| format!("models/bpnet-target-mix-{name}"));
    let (out, parts) = match (control, both) {
        _ if named.is_some() => (named.as_deref().unwrap_or_default(), vec![&jittered, &recon]),
        (true, _) => ("models/bpnet-target-still-mix", vec![&jittered, &recon]),
        (_, true) => ("models/bpnet-target-both-mix", vec![&jittered, &still, &recon]),
        _ => ("models/bpnet-target-mix", vec![&jittered, &recon]),
    };
    let summary = train_bpnet_on_mix(&target, &parts, config, recipe.bpnet_steps, &dir.join(out), &run)?;
    println!(
        "BPNet on {} frames: loss {:.5} at step {}, {:.0} images/s, {:.0} s in all",
        parts.iter().map(|p| p.manifest.frames.to_string()).collect::<Vec<_>>().join(" + "),
        summary.last_losses.first().copied().unwrap_or(f64::NAN),
        summary.steps,
        summary.images_per_second,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
