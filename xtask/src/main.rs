//! `cargo xtask <task>`: developer automation that needs tools the tests must not.
//!
//! - `fixtures`: metric fixtures from the reference Python implementations
//!   (scikit-image, pytorch-msssim, numpy) into `metrics/tests/fixtures/metrics.json`. Makes its
//!   own venv under `target/xtask/venv` from `xtask/python/requirements-fixtures.txt` (pinned;
//!   the PyPI `torch` wheel is the CUDA build, ~3 GB with its NVIDIA packages, and runs on CPU).
//!
//! - `golden`: Mitsuba 3 golden images for the renderer's physically based diffuse mode into
//!   `raster/tests/golden/` (scenes from `golden.rs`, rendered by `xtask/python/golden.py` at
//!   exact pixel centres with the `direct` integrator, `scalar_rgb`), in `target/xtask/venv-golden`.
//!
//! Tests read the committed fixtures and goldens and never run Python.

mod golden;

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask lives in the workspace").to_path_buf()
}

fn run(command: &mut Command) -> Result<()> {
    eprintln!("+ {command:?}");
    let status = command.status().with_context(|| format!("starting {command:?}"))?;
    if !status.success() {
        bail!("{command:?} failed with {status}");
    }
    Ok(())
}

/// Creates (once) the venv `target/xtask/NAME` with `requirements` installed; returns its python.
fn venv(name: &str, requirements: &Path) -> Result<PathBuf> {
    let dir = root().join("target/xtask").join(name);
    let python = dir.join("bin/python");
    let stamp = dir.join("installed-requirements.txt");
    let wanted = std::fs::read_to_string(requirements)
        .with_context(|| format!("reading {}", requirements.display()))?;
    if !python.exists() {
        run(Command::new("python3").args(["-m", "venv"]).arg(&dir))?;
    }
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) {
        run(Command::new(&python).args(["-m", "pip", "install", "--quiet", "-r"]).arg(requirements))?;
        std::fs::write(&stamp, wanted)?;
    }
    Ok(python)
}

fn fixtures() -> Result<()> {
    let root = root();
    let python = venv("venv", &root.join("xtask/python/requirements-fixtures.txt"))?;
    let out = root.join("metrics/tests/fixtures/metrics.json");
    run(Command::new(python).arg(root.join("xtask/python/metric_fixtures.py")).arg(&out))?;
    Ok(())
}

fn golden() -> Result<()> {
    let root = root();
    let python = venv("venv-golden", &root.join("xtask/python/requirements-golden.txt"))?;
    let golden = root.join("raster/tests/golden");
    let scenes = golden::write_scenes(&root, &golden, &root.join("target/xtask/golden"))?;
    let mut command = Command::new(python);
    // drjit keeps its kernel cache under $HOME/.drjit: keep it inside the venv folder.
    command.env("HOME", root.join("target/xtask/venv-golden")).current_dir(&root);
    run(command.arg(root.join("xtask/python/golden.py")).args(&scenes))?;
    Ok(())
}

fn main() -> Result<()> {
    let task = std::env::args().nth(1);
    match task.as_deref() {
        Some("fixtures") => fixtures(),
        Some("golden") => golden(),
        _ => bail!("usage: cargo xtask fixtures|golden"),
    }
}
