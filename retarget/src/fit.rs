//! `fit`: the recommended recipe for a source → target pair in one call, and the bundle it
//! leaves behind.
//!
//! - [`Recipe`]: what is trained and how long — the settings that measured best on the real
//!   rigs ([`Recipe::recommended`], `docs/EXPERIMENTS.md`), or [`Recipe::tiny`] for tests.
//! - [`fit`]: renders the datasets, trains ReenactNet and both rigs' BPNets under one folder,
//!   resuming whatever an earlier run left, then writes the bundle's `retargeter.json` last.
//! - [`Bundle`]: a fitted folder opened again: the checkpoints it names, both rigs' hashes, and
//!   the check that a bundle is used with the rigs it was fitted for.
//!
//! Folder layout (`DIR`): `data/{source-still,target-still,source,target}` (the ReenactNet pair
//! in the retargeting view, and each rig under camera and light jitter for its BPNet),
//! `models/{reenactnet,bpnet-target,bpnet-source}`, and `retargeter.json`. A recipe with a
//! [`PatchRecipe`] adds the region's patches of the same frames
//! (`data/{source-still-patch,target-still-patch,target-patch}`), the ReenactNet's
//! reconstructions of the target's still frames (`data/{target-still-recon,
//! target-still-patch-recon}`) and `regions.png`, the regions drawn on both rigs.

use crate::dataset::{rig_hash, DatasetSpec, FrameSource, RelativeJitter, View};

use crate::error::{fail, ResultExt};
use crate::pipeline::{
    patch_reconstructions, reconstructions, train_bpnet, train_bpnet_on_mix_with_patches, train_reenact,
    train_reenact_with_patches, RunOptions, Scale, TrainedModels,
};
use crate::regions::{FacialPart, PatchRecipe};
use crate::RigSpec;
use crate::{Error, Result};
use blendshape::{PoseMixture, Rig};
use bpnet::{LossMode, WeightLoss};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The bundle's file name inside its folder.
pub const BUNDLE_FILE: &str = "retargeter.json";
/// The `format` field of [`BUNDLE_FILE`].
pub const BUNDLE_FORMAT: &str = "faceretarget-retargeter";
/// The bundle format version this build writes and reads.
pub const BUNDLE_VERSION: u32 = 1;
/// The largest `retargeter.json` read (it names a few files; anything bigger is not one).
const MAX_BUNDLE_BYTES: u64 = 1 << 20;

/// What [`fit`] trains, and for how long.
#[derive(Debug, Clone)]
pub struct Recipe {
    /// `recommended` or `tiny`.
    pub name: String,
    /// Network widths, image side, batch sizes and learning rate.
    pub scale: Scale,
    /// Frames per dataset.
    pub frames: usize,
    /// ReenactNet optimizer steps.
    pub reenact_steps: u64,
    /// Steps of each BPNet.
    pub bpnet_steps: u64,
    /// BPNet's loss: `L_w` alone measured best on the real rigs.
    pub bpnet_loss: LossMode,
    /// The form of `L_w`: [`WeightLoss::Vertex`] (the squared vertex error the weights' error
    /// causes) measured best on the real rigs.
    pub weight_loss: WeightLoss,
    /// Register the source images onto the target's layout before ReenactNet trains.
    pub align_source: bool,
    /// The poses the datasets sample.
    pub poses: PoseMixture,
    /// A region also read at a patch's resolution (none: the whole face only). The target's
    /// BPNet then trains on its renders and on ReenactNet's own reconstructions of the target's
    /// still frames (`D_t(E(I_t))` and `D^p_t(E(I_t))`), so it reads images as the decoders
    /// draw them.
    pub patch: Option<PatchRecipe>,
}

impl Recipe {
    /// Frames per dataset of the recommended recipe (`dataset --frames`' default).
    pub const FRAMES: usize = 15_000;
    /// Image side of the recommended recipe (`dataset --size`' default).
    pub const SIZE: usize = 64;
    /// ReenactNet steps of the recommended recipe (`train reenact --steps`' default).
    pub const REENACT_STEPS: u64 = 9_000;
    /// BPNet steps of the recommended recipe (`train bpnet --steps`' default).
    pub const BPNET_STEPS: u64 = 3_000;

    /// The settings that measured best over the evaluation suite (ICT-FaceKit → MakeHuman and
    /// ICT → another ICT identity; level with the whole face on the built-in pair): 64², the
    /// demo's widths, 15,000 performance-like poses per dataset, ReenactNet on jitter-free
    /// pairs with the source aligned and the mouth's patch branch, 9,000 steps; the target's
    /// BPNet reading the face and the mouth's 64² patch, on jittered renders and ReenactNet's
    /// reconstructions, the source's on jittered renders, both with the vertex weight loss,
    /// 3,000 steps.
    pub fn recommended() -> Self {
        Self {
            name: "recommended".into(),
            scale: Scale { size: Self::SIZE, ..Scale::demo() },
            frames: Self::FRAMES,
            reenact_steps: Self::REENACT_STEPS,
            bpnet_steps: Self::BPNET_STEPS,
            bpnet_loss: LossMode::Weights,
            weight_loss: WeightLoss::Vertex,
            align_source: true,
            poses: PoseMixture::performance(),
            patch: None,
        }
        .with_patch(FacialPart::Mouth)
    }

    /// This recipe with `part` also read at a patch of the recipe's image side.
    pub fn with_patch(self, part: FacialPart) -> Self {
        let side = self.scale.size;
        Self { patch: Some(PatchRecipe { part, side }), ..self }
    }

    /// This recipe reading the whole face only (no patch): faster, and measured level or worse.
    pub fn without_patch(self) -> Self {
        Self { patch: None, ..self }
    }

    /// The same recipe (its patch included) at 32², tiny networks and a few steps: seconds,
    /// for tests.
    pub fn tiny() -> Self {
        let scale = Scale::tiny();
        let recommended = Self::recommended();
        Self {
            name: "tiny".into(),
            frames: scale.frames,
            reenact_steps: scale.reenact_steps,
            bpnet_steps: scale.bpnet_steps,
            patch: recommended.patch.map(|patch| PatchRecipe { side: scale.size, ..patch }),
            scale,
            ..recommended
        }
    }

    /// By name: `recommended` or `tiny`.
    pub fn named(name: &str) -> Result<Self> {
        match name {
            "recommended" => Ok(Self::recommended()),
            "tiny" => Ok(Self::tiny()),
            other => fail!(Settings, "quality {other:?}: expected recommended or tiny"),
        }
    }

    /// The view every dataset and network of this recipe shares.
    pub fn view(&self) -> View {
        View::new(self.scale.size, true)
    }
}

/// A rig with where it came from, as [`fit`] and [`Bundle`] take it.
pub struct FitRig<'a> {
    /// Where it was loaded from.
    pub spec: &'a RigSpec,
    /// The rig.
    pub rig: &'a Rig,
}

/// One step of [`fit`], for progress lines.
#[derive(Debug, Clone, Copy)]
pub struct Stage<'a> {
    /// 1-based.
    pub index: usize,
    /// Of this many.
    pub count: usize,
    /// What it does.
    pub name: &'a str,
}

/// Runs `recipe` for `source` → `target` into `dir`: datasets, ReenactNet, the target's BPNet
/// (retargeting) and the source's (cycle consistency). Every stage resumes what an earlier run
/// in `dir` left; a folder made with other rigs or another recipe is refused by the first stage
/// that disagrees. `stage` is called before each stage. Writes `dir/retargeter.json` last.
pub fn fit(
    source: FitRig,
    target: FitRig,
    recipe: &Recipe,
    seed: u64,
    dir: &Path,
    run: &RunOptions,
    mut stage: impl FnMut(Stage),
) -> Result<Bundle> {
    let count = if recipe.patch.is_some() { 12 } else { 7 };
    let mut step = 0;
    let mut next = |name: &str| {
        step += 1;
        stage(Stage { index: step, count, name });
    };
    let source_space = source.spec.expression_space(source.rig)?;
    let target_space = target.spec.expression_space(target.rig)?;
    // The patch views of the recipe's region: each rig's own box, paired by layout.
    let patch_views = recipe
        .patch
        .map(|patch| {
            let views =
                patch.paired_views([source.rig, target.rig], &recipe.view(), &dir.join("regions.png"));
            views.map(|views| (patch, views))
        })
        .transpose()?;
    // Every dataset samples the same poses from one seed, so frame `i` of a rig's whole-face
    // and patch datasets is one pose.
    let dataset = |rig: &Rig, space: &blendshape::ExpressionSpace, name: &str, view: View, jitter: f32| {
        let spec = DatasetSpec {
            frames: recipe.frames,
            seed,
            view: view.with_jitter(RelativeJitter::default().scaled(jitter)),
        };
        let poses = FrameSource::Mixture(space.clone(), recipe.poses);
        run.build_dataset(rig, &poses, &spec, &dir.join("data").join(name), name)
    };
    let whole = recipe.view();
    next("source dataset in the retargeting view");
    let source_still = dataset(source.rig, &source_space, "source-still", whole, 0.0)?;
    next("target dataset in the retargeting view");
    let target_still = dataset(target.rig, &target_space, "target-still", whole, 0.0)?;
    next("source dataset under camera and light jitter");
    let source_jittered = dataset(source.rig, &source_space, "source", whole, 1.0)?;
    next("target dataset under camera and light jitter");
    let target_jittered = dataset(target.rig, &target_space, "target", whole, 1.0)?;
    let patches = match patch_views {
        Some((patch, [source_view, target_view])) => {
            next("source patches in the retargeting view");
            let source_still = dataset(source.rig, &source_space, "source-still-patch", source_view, 0.0)?;
            next("target patches in the retargeting view");
            let target_still = dataset(target.rig, &target_space, "target-still-patch", target_view, 0.0)?;
            next("target patches under camera and light jitter");
            let target_jittered = dataset(target.rig, &target_space, "target-patch", target_view, 1.0)?;
            Some((patch, source_still, target_still, target_jittered))
        }
        None => None,
    };

    let resume = RunOptions { resume: true, ..run.clone() };
    let models = dir.join("models");
    next("ReenactNet");
    let mut config = autoenc::ReenactTrainConfig {
        align_source: recipe.align_source,
        ..recipe.scale.reenact_config(seed)
    };
    let reenact = models.join("reenactnet");
    match &patches {
        Some((patch, source_patches, target_patches, _)) => {
            config.network.patch_size = Some(patch.side);
            train_reenact_with_patches(
                &source_still,
                &target_still,
                [source_patches, target_patches],
                config,
                recipe.reenact_steps,
                &reenact,
                &resume,
            )?;
        }
        None => {
            train_reenact(&source_still, &target_still, config, recipe.reenact_steps, &reenact, &resume)?;
        }
    }
    let bpnet_config = |rig: &Rig| {
        let mut config = recipe.scale.bpnet_config(rig, recipe.bpnet_loss, seed);
        config.weight_loss = recipe.weight_loss;
        config
    };
    let target_bpnet = models.join("bpnet-target");
    match &patches {
        Some((patch, _, target_still_patches, target_patches)) => {
            let checkpoint = reenact.join("checkpoint.ckpt");
            let data = dir.join("data");
            next("ReenactNet's reconstructions of the target's frames");
            let recon =
                reconstructions(&checkpoint, &target_still, &data.join("target-still-recon"), &resume)?;
            next("ReenactNet's reconstructions of the target's patches");
            let recon_patches = patch_reconstructions(
                &checkpoint,
                &target_still,
                target_still_patches,
                &data.join("target-still-patch-recon"),
                &resume,
            )?;
            next("BPNet of the target rig, whole face and patch");
            let mut config = bpnet_config(target.rig);
            config.network.patch_size = Some(patch.side);
            let parts = [(&target_jittered, target_patches), (&recon, &recon_patches)];
            train_bpnet_on_mix_with_patches(
                target.rig,
                &parts,
                config,
                recipe.bpnet_steps,
                &target_bpnet,
                &resume,
            )?;
        }
        None => {
            next("BPNet of the target rig");
            let config = bpnet_config(target.rig);
            train_bpnet(target.rig, &target_jittered, config, recipe.bpnet_steps, &target_bpnet, &resume)?;
        }
    }
    next("BPNet of the source rig");
    let config = bpnet_config(source.rig);
    train_bpnet(
        source.rig,
        &source_jittered,
        config,
        recipe.bpnet_steps,
        &models.join("bpnet-source"),
        &resume,
    )?;
    let file = BundleFile {
        format: BUNDLE_FORMAT.into(),
        version: BUNDLE_VERSION,
        recipe: recipe.name.clone(),
        seed,
        view: recipe.view().to_string(),
        source: BundleRig::of(&source)?,
        target: BundleRig::of(&target)?,
        reenact: PathBuf::from("models/reenactnet/checkpoint.ckpt"),
        target_bpnet: PathBuf::from("models/bpnet-target/checkpoint.ckpt"),
        source_bpnet: PathBuf::from("models/bpnet-source/checkpoint.ckpt"),
        patch: recipe.patch,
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
    /// The [`Recipe`]'s name.
    pub recipe: String,
    /// The seed of every dataset and network.
    pub seed: u64,
    /// The [`View`] the networks were trained in, as its text.
    pub view: String,
    /// The rig takes come from.
    pub source: BundleRig,
    /// The rig they are retargeted to.
    pub target: BundleRig,
    /// ReenactNet's checkpoint, relative to the bundle's folder.
    pub reenact: PathBuf,
    /// The target's BPNet, relative to the folder.
    pub target_bpnet: PathBuf,
    /// The source's BPNet (cycle consistency), relative to the folder.
    pub source_bpnet: PathBuf,
    /// The region the networks also read at a patch's resolution, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patch: Option<PatchRecipe>,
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
        let file: BundleFile = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is not a retargeter bundle", path.display()))?;
        if file.format != BUNDLE_FORMAT || file.version != BUNDLE_VERSION {
            fail!(
                "{}: format {:?} version {}, this build reads {BUNDLE_FORMAT:?} version {BUNDLE_VERSION}",
                path.display(),
                file.format,
                file.version
            );
        }
        for (what, relative) in [
            ("reenact", &file.reenact),
            ("target_bpnet", &file.target_bpnet),
            ("source_bpnet", &file.source_bpnet),
        ] {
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

    /// The recipe the bundle was fitted with (its region patch included).
    pub fn recipe(&self) -> Result<Recipe> {
        Ok(Recipe { patch: self.file.patch, ..Recipe::named(&self.file.recipe)? })
    }

    /// The checkpoints, for [`crate::eval`] and [`crate::pipeline::NetworkRetargeter::load`].
    pub fn models(&self) -> TrainedModels {
        TrainedModels {
            reenact: self.dir.join(&self.file.reenact),
            target_bpnet: self.dir.join(&self.file.target_bpnet),
            source_bpnet: Some(self.dir.join(&self.file.source_bpnet)),
            ..TrainedModels::default()
        }
    }
}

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
            let Some(target) = target else {
                fail!(Settings, "a target rig is needed (or a fitted retargeter)")
            };
            let source = source.map(|s| Ok::<_, Error>((s.clone(), s.load()?))).transpose()?;
            if models.is_some() && source.is_none() {
                fail!(Settings, "retargeting through the networks needs the source rig");
            }
            Ok(Setup { source, target: (target.clone(), target.load()?), models })
        }
    }
}
