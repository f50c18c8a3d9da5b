//! Experiment (issue #18, step 6): `fit`'s recommended recipe, whole face only, at another
//! image side — the paper's 128² whole face beside the 64² face and its mouth patch. Every
//! other setting (widths, frames, steps, poses, losses, alignment) is the recipe's, so the row
//! differs from `fit --patch none` only in the pixels. The bundle it writes is read by
//! `faceretarget eval --model DIR` (the view travels with the bundle and its checkpoints).
//!
//! `cargo run --release -p retarget --example fit_at_side -- SOURCE TARGET SIDE SEED OUT_DIR`
//! (rigs as the CLI takes them: `builtin:ada` or a manifest path). Resumes what an earlier run
//! in `OUT_DIR` left.

use retarget::fit::{fit, FitRig, Recipe};
use retarget::pipeline::{RunOptions, Scale};
use retarget::RigSpec;
use std::path::PathBuf;

fn main() -> retarget::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 6 {
        eprintln!("usage: fit_at_side SOURCE TARGET SIDE SEED OUT_DIR");
        std::process::exit(2);
    }
    let spec = |s: &str| s.parse::<RigSpec>().map_err(retarget::Error::Input);
    let (source, target) = (spec(&args[1])?, spec(&args[2])?);
    let number =
        |s: &str| s.parse::<usize>().map_err(|_| retarget::Error::Input(format!("`{s}` is not a number")));
    let (side, seed) = (number(&args[3])?, number(&args[4])? as u64);
    let out = PathBuf::from(&args[5]);
    // The paper's setting: the whole face only.
    let recommended = Recipe::recommended().without_patch();
    // Named apart, so the bundle does not claim the 64² recommended recipe.
    let recipe = Recipe {
        name: format!("recommended-{side}"),
        scale: Scale { size: side, ..recommended.scale.clone() },
        ..recommended
    };
    let (source_rig, target_rig) = (source.load()?, target.load()?);
    let started = std::time::Instant::now();
    let run = RunOptions { resume: true, ..RunOptions::default() };
    fit(
        FitRig { spec: &source, rig: &source_rig },
        FitRig { spec: &target, rig: &target_rig },
        &recipe,
        seed,
        &out,
        &run,
        |stage| {
            eprintln!(
                "[{}/{}] {} ({:.0} s)",
                stage.index,
                stage.count,
                stage.name,
                started.elapsed().as_secs_f32()
            )
        },
    )?;
    eprintln!("fitted at {side}² in {:.0} s: {}", started.elapsed().as_secs_f32(), out.display());
    Ok(())
}
