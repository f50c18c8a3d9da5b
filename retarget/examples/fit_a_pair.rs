//! Fit a retargeter for a source → target pair with a recipe, as `faceretarget fit` does, and
//! print where the bundle is.
//!
//! ```sh
//! cargo run --release -p retarget --example fit_a_pair -- builtin:ada builtin:ben out/ada-on-ben tiny
//! cargo run --release -p retarget --example fit_a_pair -- rigs/ict-face-mouth.toml rigs/makehuman-arkit.toml out/mh
//! ```
//!
//! The last argument is a preset (`recommended`, the default; `demo`, `paper`, `tiny`) or a
//! recipe file (`faceretarget recipe recommended > my.toml` writes one to edit). Run it again
//! to resume an interrupted fit.

use retarget::fit::{fit, FitRig};
use retarget::recipe::Recipe;
use retarget::train::RunOptions;
use retarget::{Pair, RigSpec};
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [source, target, out, rest @ ..] = args.as_slice() else {
        return Err("usage: fit_a_pair SOURCE TARGET OUT [PRESET | RECIPE.toml]".into());
    };
    let recipe = match rest.first() {
        Some(file) if file.ends_with(".toml") => Recipe::read(Path::new(file))?,
        Some(preset) => Recipe::named(preset)?,
        None => Recipe::recommended(),
    };
    let (source, target): (RigSpec, RigSpec) = (source.parse()?, target.parse()?);
    let (source_rig, target_rig) = (source.load()?, target.load()?);
    let rigs = Pair {
        source: FitRig { spec: &source, rig: &source_rig },
        target: FitRig { spec: &target, rig: &target_rig },
    };
    let bundle = fit(rigs, &recipe, Path::new(out), &RunOptions::default(), |stage| {
        println!("[{}/{}] {}", stage.index, stage.count, stage.name)
    })?;
    println!(
        "fitted {} → {} with the {} recipe: {}",
        source_rig.name(),
        target_rig.name(),
        recipe.name,
        bundle.dir.display()
    );
    Ok(())
}
