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
