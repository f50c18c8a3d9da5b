//! What a command was given, resolved: a fitted bundle (its rigs and networks) or rigs and
//! separate checkpoints.

use anyhow::{bail, Result};
use blendshape::Rig;
use retarget::fit::{Bundle, Role};
use retarget::retargeter::TrainedModels;
use retarget::RigSpec;
use std::path::Path;

/// The rigs and networks a command works with.
#[derive(Debug)]
pub struct Setup {
    /// The source rig and where it came from, when known.
    pub source: Option<(RigSpec, Rig)>,
    /// The target rig and where it came from.
    pub target: (RigSpec, Rig),
    /// The networks, when the command has them.
    pub models: Option<TrainedModels>,
}

/// Resolves what a command was given: a fitted bundle (`model`; `source` / `target`, when given,
/// must be the rigs it was fitted for, and default to the ones it recorded), or the rigs and,
/// optionally, separate checkpoints (`models`).
pub fn resolve(
    model: Option<&Path>,
    source: Option<&RigSpec>,
    target: Option<&RigSpec>,
    models: Option<TrainedModels>,
) -> Result<Setup> {
    match model {
        Some(dir) => {
            let bundle = Bundle::open(dir)?;
            Ok(Setup {
                source: Some(bundle.rig(Role::Source, source)?),
                target: bundle.rig(Role::Target, target)?,
                models: Some(bundle.models()),
            })
        }
        None => {
            let Some(target) = target else { bail!("--target is needed (or --model, a fitted retargeter)") };
            let source = source.map(|s| Ok::<_, retarget::Error>((s.clone(), s.load()?))).transpose()?;
            if models.is_some() && source.is_none() {
                bail!("retargeting through the networks needs --source");
            }
            Ok(Setup { source, target: (target.clone(), target.load()?), models })
        }
    }
}

/// Every file and folder a command reads, for the checks that no output replaces an input:
/// `files` as given, every file of each rig in `rigs` (a manifest and the meshes and shapes it
/// names, a glTF and its buffers and images), and a fitted bundle's folder with the rigs it
/// recorded.
pub fn inputs(files: &[&Path], rigs: &[&RigSpec], model: Option<&Path>) -> Result<Vec<std::path::PathBuf>> {
    let mut all: Vec<std::path::PathBuf> = files.iter().map(|p| p.to_path_buf()).collect();
    for rig in rigs {
        all.extend(rig.input_files()?);
    }
    if let Some(dir) = model {
        all.push(dir.to_path_buf());
        // The rigs the bundle recorded are read when the command is not given them; a rig
        // that cannot be listed cannot be loaded either, and the command fails before writing.
        if let Ok(bundle) = Bundle::open(dir) {
            for recorded in [&bundle.file.source.spec, &bundle.file.target.spec] {
                if let Ok(spec) = recorded.parse::<RigSpec>() {
                    all.extend(spec.input_files().unwrap_or_default());
                }
            }
        }
    }
    Ok(all)
}
