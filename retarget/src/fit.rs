//! `fit`: a [`Recipe`] trained for a source → target pair in one call, and the bundle it leaves
//! behind.
//!
//! - [`fit`]: [`Recipe::train`] into a folder (its layout is the recipe's), then the bundle's
//!   `retargeter.json` last.
//! - [`Bundle`]: a fitted folder opened again: the recipe it was fitted with, the checkpoints it
//!   names, both rigs' hashes, and the check that a bundle is used with the rigs it was fitted
//!   for.

use crate::dataset::rig_hash;
use crate::error::{fail, ResultExt};
use crate::recipe::{Recipe, RigWithSpace, Stage};
use crate::regions::PatchRecipe;
use crate::retargeter::{NetworkRetargeter, RetargetOptions, TrainedModels};
use crate::train::RunOptions;
use crate::RigSpec;
use crate::{Error, Pair, Result};
use blendshape::Rig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The bundle's file name inside its folder.
pub const BUNDLE_FILE: &str = "retargeter.json";
/// The `format` field of [`BUNDLE_FILE`].
pub const BUNDLE_FORMAT: &str = "faceretarget-retargeter";
/// The bundle format version this build writes (it also reads version 1, which named its
/// recipe only).
pub const BUNDLE_VERSION: u32 = 2;
/// The largest `retargeter.json` read (it names a few files; anything bigger is not one).
const MAX_BUNDLE_BYTES: u64 = 1 << 20;

/// A rig with where it came from, as [`fit`] and [`Bundle`] take it.
#[derive(Clone, Copy)]
pub struct FitRig<'a> {
    /// Where it was loaded from.
    pub spec: &'a RigSpec,
    /// The rig.
    pub rig: &'a Rig,
}

/// Trains `recipe` for `rigs` into `dir` ([`Recipe::train`]: datasets, ReenactNet, the
/// target's BPNet for retargeting and the source's for cycle consistency, each resuming what
/// an earlier run in `dir` left) and writes `dir/retargeter.json` last. `stage` is called
/// before each stage.
pub fn fit(
    rigs: Pair<FitRig>,
    recipe: &Recipe,
    dir: &Path,
    run: &RunOptions,
    stage: impl FnMut(Stage),
) -> Result<Bundle> {
    let spaces = Pair {
        source: rigs.source.spec.expression_space(rigs.source.rig)?,
        target: rigs.target.spec.expression_space(rigs.target.rig)?,
    };
    let with_spaces = Pair {
        source: RigWithSpace { rig: rigs.source.rig, space: &spaces.source },
        target: RigWithSpace { rig: rigs.target.rig, space: &spaces.target },
    };
    let trained = recipe.train(with_spaces, dir, run, stage)?;
    let relative = |path: &Path| {
        path.strip_prefix(dir).map(Path::to_path_buf).map_err(|_| {
            Error::Settings(format!("{} is not inside the bundle {}", path.display(), dir.display()))
        })
    };
    let models = &trained.models;
    let source_bpnet = models.source_bpnet.as_deref().expect("Recipe::train trains the source's BPNet");
    let file = BundleFile {
        format: BUNDLE_FORMAT.into(),
        version: BUNDLE_VERSION,
        recipe: recipe.clone(),
        source: BundleRig::of(&rigs.source)?,
        target: BundleRig::of(&rigs.target)?,
        reenact: models.reenact.as_deref().map(relative).transpose()?,
        target_bpnet: relative(&models.target_bpnet)?,
        more_target_bpnets: models.more_target_bpnets.iter().map(|p| relative(p)).collect::<Result<_>>()?,
        target_brow_bpnet: models.target_brow_bpnet.as_deref().map(relative).transpose()?,
        source_bpnet: relative(source_bpnet)?,
        source_alignment: models.source_alignment,
    };
    atomicfile::write(&dir.join(BUNDLE_FILE), &serde_json::to_vec_pretty(&file)?)?;
    Bundle::open(dir)
}

/// A rig as a bundle records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundleRig {
    /// The rig's name.
    pub name: String,
    /// [`rig_hash`] of its geometry and shapes.
    pub hash: String,
    /// Where it was loaded from: `builtin:NAME`, or the manifest's (or glTF file's) absolute
    /// path, used when a command is not given the rig.
    pub spec: String,
}

impl BundleRig {
    fn of(rig: &FitRig) -> Result<Self> {
        let spec = match rig.spec {
            RigSpec::Builtin(name) => format!("builtin:{name}"),
            RigSpec::Manifest(path) => path
                .canonicalize()
                .with_context(|| format!("resolving {}", path.display()))?
                .to_string_lossy()
                .into_owned(),
        };
        Ok(Self { name: rig.rig.name().into(), hash: rig_hash(rig.rig), spec })
    }
}

/// `retargeter.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundleFile {
    /// Always [`BUNDLE_FORMAT`].
    pub format: String,
    /// [`BUNDLE_VERSION`].
    pub version: u32,
    /// The recipe every dataset and network was trained with, whole (its seed and patch
    /// included).
    pub recipe: Recipe,
    /// The rig takes come from.
    pub source: BundleRig,
    /// The rig they are retargeted to.
    pub target: BundleRig,
    /// ReenactNet's checkpoint, relative to the bundle's folder (none: the recipe has no
    /// ReenactNet).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reenact: Option<PathBuf>,
    /// The target's BPNet, relative to the folder.
    pub target_bpnet: PathBuf,
    /// The target's further readers (the recipe's `target_readers`), relative to the folder.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub more_target_bpnets: Vec<PathBuf>,
    /// The target's brow reader ([`crate::retargeter::BrowReader`]), relative to the folder,
    /// where the recipe trained one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_brow_bpnet: Option<PathBuf>,
    /// The source's BPNet (cycle consistency), relative to the folder.
    pub source_bpnet: PathBuf,
    /// Without a ReenactNet: how the source's motion images are registered onto the target's
    /// layout ([`TrainedModels::source_alignment`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_alignment: Option<autoenc::align::Alignment>,
}

/// Version 1 of `retargeter.json`: the recipe by preset name, the seed and patch beside it.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BundleFileV1 {
    format: String,
    #[serde(rename = "version")]
    _version: u32,
    recipe: String,
    seed: u64,
    view: String,
    source: BundleRig,
    target: BundleRig,
    reenact: PathBuf,
    target_bpnet: PathBuf,
    source_bpnet: PathBuf,
    #[serde(default)]
    patch: Option<PatchRecipe>,
}

impl BundleFileV1 {
    /// The same bundle as version 2: its preset with the seed and patch it recorded, checked
    /// against the view it recorded.
    fn upgraded(self, path: &Path) -> Result<BundleFile> {
        // Version 1 bundles were all fitted with ReenactNet: `recommended` then named its chain,
        // and `tiny` that chain at test scale.
        let preset = match self.recipe.as_str() {
            "recommended" => Recipe::reenactnet(),
            "tiny" => Recipe { name: "tiny".into(), ..Recipe::reenactnet().at_test_scale() },
            name => Recipe::named(name).with_context(|| format!("{} (version 1)", path.display()))?,
        };
        let recipe = Recipe { seed: self.seed, patch: self.patch, ..preset };
        if recipe.view().to_string() != self.view {
            fail!(
                "{}: the view {} is not the {} recipe's ({}): a version 1 bundle names a preset it was fitted with",
                path.display(),
                self.view,
                self.recipe,
                recipe.view()
            );
        }
        Ok(BundleFile {
            format: self.format,
            version: BUNDLE_VERSION,
            recipe,
            source: self.source,
            target: self.target,
            reenact: Some(self.reenact),
            target_bpnet: self.target_bpnet,
            more_target_bpnets: Vec::new(),
            target_brow_bpnet: None,
            source_bpnet: self.source_bpnet,
            source_alignment: None,
        })
    }
}

/// A fitted retargeter: [`fit`]'s folder, opened.
#[derive(Debug, Clone)]
pub struct Bundle {
    /// The folder.
    pub dir: PathBuf,
    /// What `retargeter.json` says.
    pub file: BundleFile,
}

/// Which of a bundle's rigs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The rig takes come from.
    Source,
    /// The rig they are retargeted to.
    Target,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Source => "source",
            Role::Target => "target",
        }
    }
}

impl Bundle {
    /// Reads `dir/retargeter.json`; its checkpoints must be files inside `dir`.
    pub fn open(dir: &Path) -> Result<Self> {
        let path = dir.join(BUNDLE_FILE);
        let meta = std::fs::metadata(&path).with_context(|| {
            format!("{} is not a fitted retargeter (no {BUNDLE_FILE}: run `faceretarget fit`)", dir.display())
        })?;
        if !meta.is_file() || meta.len() > MAX_BUNDLE_BYTES {
            fail!("{} is not a {BUNDLE_FILE} (a file of at most {MAX_BUNDLE_BYTES} bytes)", path.display());
        }
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        #[derive(Deserialize)]
        struct Header {
            format: String,
            version: u32,
        }
        let header: Header = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is not a retargeter bundle", path.display()))?;
        if header.format != BUNDLE_FORMAT || !(1..=BUNDLE_VERSION).contains(&header.version) {
            fail!(
                "{}: format {:?} version {}, this build reads {BUNDLE_FORMAT:?} versions 1 to {BUNDLE_VERSION}",
                path.display(),
                header.format,
                header.version
            );
        }
        let file = match header.version {
            1 => serde_json::from_slice::<BundleFileV1>(&bytes)
                .with_context(|| format!("{} is not a version 1 retargeter bundle", path.display()))?
                .upgraded(&path)?,
            _ => serde_json::from_slice::<BundleFile>(&bytes)
                .with_context(|| format!("{} is not a retargeter bundle", path.display()))?,
        };
        file.recipe.check().with_context(|| format!("{}", path.display()))?;
        if let Some(alignment) = &file.source_alignment {
            crate::retargeter::check_alignment(alignment).with_context(|| format!("{}", path.display()))?;
        }
        if file.reenact.is_some() != file.recipe.reenact.is_some() {
            fail!(
                "{}: the recipe trains {}, the bundle names {}",
                path.display(),
                if file.recipe.reenact.is_some() { "a ReenactNet" } else { "no ReenactNet" },
                if file.reenact.is_some() { "one" } else { "none" }
            );
        }
        if file.more_target_bpnets.len() + 1 != file.recipe.bpnet.target_readers {
            fail!(
                "{}: the recipe trains {} target readers, the bundle names {}",
                path.display(),
                file.recipe.bpnet.target_readers,
                file.more_target_bpnets.len() + 1
            );
        }
        for (what, relative) in [
            ("reenact", file.reenact.as_ref()),
            ("target_bpnet", Some(&file.target_bpnet)),
            ("target_brow_bpnet", file.target_brow_bpnet.as_ref()),
            ("source_bpnet", Some(&file.source_bpnet)),
        ]
        .into_iter()
        .chain(file.more_target_bpnets.iter().map(|p| ("more_target_bpnets", Some(p))))
        .filter_map(|(what, relative)| relative.map(|r| (what, r)))
        {
            let inside = relative.components().all(|c| matches!(c, std::path::Component::Normal(_)));
            if !inside || relative.as_os_str().is_empty() {
                fail!(
                    "{}: {what} = {} must be a path inside the bundle's folder",
                    path.display(),
                    relative.display()
                );
            }
            if !dir.join(relative).is_file() {
                fail!("{}: {what} names {}, which is missing", path.display(), dir.join(relative).display());
            }
            // A symlink in the bundle may not lead out of it: the bundle is what was fitted.
            let folder = dir.canonicalize().with_context(|| format!("reading {}", dir.display()))?;
            let file = dir.join(relative);
            let resolved = file.canonicalize().with_context(|| format!("reading {}", file.display()))?;
            if !resolved.starts_with(&folder) {
                fail!(
                    "{}: {what} = {} leads out of the bundle's folder, to {}: a bundle holds its own networks",
                    path.display(),
                    relative.display(),
                    resolved.display()
                );
            }
        }
        Ok(Self { dir: dir.to_path_buf(), file })
    }

    fn recorded(&self, role: Role) -> &BundleRig {
        match role {
            Role::Source => &self.file.source,
            Role::Target => &self.file.target,
        }
    }

    /// The rig to use as `role`: `given` if any (it must be the rig the bundle was fitted for),
    /// else the one the bundle recorded. Returns where it came from and the rig.
    pub fn rig(&self, role: Role, given: Option<&RigSpec>) -> Result<(RigSpec, Rig)> {
        let recorded = self.recorded(role);
        let spec = match given {
            Some(spec) => spec.clone(),
            None => recorded.spec.parse::<RigSpec>().map_err(Error::Input)?,
        };
        let rig = spec.load().with_context(|| {
            format!(
                "{} records its {} rig as {}; pass --{} if it has moved",
                self.dir.display(),
                role.name(),
                recorded.spec,
                role.name()
            )
        })?;
        self.check_rig(role, &rig)?;
        Ok((spec, rig))
    }

    /// Errors unless `rig` is the bundle's `role` rig (by [`rig_hash`]), naming both.
    pub fn check_rig(&self, role: Role, rig: &Rig) -> Result<()> {
        let recorded = self.recorded(role);
        let hash = rig_hash(rig);
        if hash != recorded.hash {
            fail!(
                Mismatch,
                "{} was fitted for the {} rig {}@{} ({}), not for {}@{hash}: fit a retargeter for these rigs",
                self.dir.display(),
                role.name(),
                recorded.name,
                recorded.hash,
                recorded.spec,
                rig.name()
            );
        }
        Ok(())
    }

    /// The recipe the bundle was fitted with.
    pub fn recipe(&self) -> &Recipe {
        &self.file.recipe
    }

    /// The networks, ready to retarget takes from `rigs.source` onto `rigs.target` (which must
    /// be the rigs the bundle was fitted for) with `options`.
    pub fn retargeter<'a>(
        &self,
        rigs: Pair<&'a Rig>,
        options: RetargetOptions,
    ) -> Result<NetworkRetargeter<'a>> {
        self.check_rig(Role::Source, rigs.source)?;
        self.check_rig(Role::Target, rigs.target)?;
        let models = self.models();
        NetworkRetargeter::from_models(rigs.source, rigs.target, &models)?.with_options(options)
    }

    /// The checkpoints and the source alignment, for [`crate::eval`] and
    /// [`NetworkRetargeter::from_models`].
    pub fn models(&self) -> TrainedModels {
        TrainedModels {
            reenact: self.file.reenact.as_ref().map(|r| self.dir.join(r)),
            target_bpnet: self.dir.join(&self.file.target_bpnet),
            more_target_bpnets: self.file.more_target_bpnets.iter().map(|p| self.dir.join(p)).collect(),
            target_brow_bpnet: self.file.target_brow_bpnet.as_ref().map(|p| self.dir.join(p)),
            source_bpnet: Some(self.dir.join(&self.file.source_bpnet)),
            source_alignment: self.file.source_alignment,
            mouth_fit: self.file.recipe.mouth_fit,
            brow_fit: self.file.recipe.brow_fit,
            ..TrainedModels::default()
        }
    }
}
