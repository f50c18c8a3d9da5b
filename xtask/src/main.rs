//! `cargo xtask <task>`: developer automation that needs tools the tests must not.
//!
//! - `fixtures`: metric fixtures from the reference Python implementations
//!   (scikit-image, pytorch-msssim, numpy) into `metrics/tests/fixtures/metrics.json`. Makes its
//!   own venv under `target/xtask/venv` from `xtask/python/requirements-fixtures.txt` (pinned;
//!   the PyPI `torch` wheel is the CUDA build, ~3 GB with its NVIDIA packages, and runs on CPU).
//!
//! Tests read the committed fixtures and never run Python.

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

/// Creates (once) a venv with `requirements` installed and returns its python.
fn venv(requirements: &Path) -> Result<PathBuf> {
    let dir = root().join("target/xtask/venv");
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
    let python = venv(&root.join("xtask/python/requirements-fixtures.txt"))?;
    let out = root.join("metrics/tests/fixtures/metrics.json");
    run(Command::new(python).arg(root.join("xtask/python/metric_fixtures.py")).arg(&out))?;
    Ok(())
}

fn main() -> Result<()> {
    let task = std::env::args().nth(1);
    match task.as_deref() {
        Some("fixtures") => fixtures(),
        _ => bail!("usage: cargo xtask fixtures"),
    }
}
