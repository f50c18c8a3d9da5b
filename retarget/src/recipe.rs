//! One training plan: [`Recipe`] is everything a training run needs — the view, each network's
//! poses, widths, steps and optimizer, the losses, the region read at a patch, the seed — as one
//! value that `fit`'s bundle stores whole and `fit --recipe FILE.toml` reads.
//!
//! - [`Recipe::train`]: datasets, ReenactNet (when the recipe has one), both rigs' BPNets for a
//!   [`Pair`] of rigs, under one folder, resuming whatever an earlier run left ([`Trained`]).
//!   `fit` is this plus the bundle file; the demo is this plus, for a recipe of shaded
//!   renders, [`Recipe::train_ablation`].
//! - Presets: [`Recipe::recommended`] (what measured best on the real rigs: motion images, no
//!   ReenactNet), [`Recipe::reenactnet`] (the paper's chain on shaded renders, as it measured
//!   best), [`Recipe::demo`] (the README's demo), [`Recipe::paper`] (the paper's 128²
//!   settings), [`Recipe::tiny`] (any of them at test scale: [`Recipe::at_test_scale`]).
//!
//! Folder layout (`DIR`): `data/bpnet-{source,target}` (the BPNets' sets, the [`BpNetPlan`]'s
//! poses) and `models/{bpnet-target,bpnet-source}` (with further target readers also
//! `data/bpnet-target-N` and `models/bpnet-target-N`, N from 2; with a brow reader
//! `models/bpnet-target-brows`); with a [`PatchRecipe`], each rig's patches
//! of the same frames (`data/bpnet-{source,target}-patch`) and `regions.png`, the regions drawn
//! on both rigs. A recipe with ReenactNet adds `data/reenact-{source,target}` (its pair, the
//! [`ReenactPlan`]'s poses) and `models/reenactnet`, and with a patch
//! `data/reenact-{source,target}-patch`, `data/bpnet-target-patch` (no source patches: the
//! source's BPNet reads the face only) and ReenactNet's reconstructions of its target set
//! (`data/reenact-target-recon`, `data/reenact-target-patch-recon`). The ablation adds
//! `data/test-target` and `models/ablation-{l_w,l_r,both}`.
//!
//! Invariant: every dataset of one plan samples the same poses from the recipe's seed (a further
//! target reader's from its own), so frame `i` of a rig's whole-face and patch datasets is one
//! pose under one jitter.

use crate::dataset::{Dataset, DatasetSpec, FrameSource};
use crate::error::{fail, ResultExt};
use crate::regions::{FacialPart, PatchRecipe};
use crate::retargeter::TrainedModels;
use crate::train::{patch_reconstructions, reconstructions, train_bpnet, train_reenact, Images, RunOptions};
use crate::view::{ImageEncoding, RelativeJitter, View};
use crate::{Pair, Result};
use autoenc::{ReenactNetConfig, ReenactTrainConfig};
use blendshape::{ExpressionSpace, PoseMixture, Rig};
use bpnet::{BpNetConfig, BpTrainConfig, LossMode, WeightLoss};
use serde::{Deserialize, Serialize};
use std::path::Path;
use trainkit::TrainSummary;

/// The largest recipe file read (a recipe is a few dozen lines).
const MAX_RECIPE_BYTES: u64 = 1 << 16;

/// Where a plan's training poses come from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// Sparse valid poses of the rig's expression space ([`FrameSource::Sampled`]).
    Sampled,
    /// A mixture of pose regimes ([`FrameSource::Mixture`]).
    Mixture(PoseMixture),
}

/// A set of training frames: where the poses come from, how many, under how much camera and
/// light jitter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Poses {
    /// Where the poses come from.
    pub from: PoseSource,
    /// Frames per rig.
    pub frames: usize,
    /// Scale of [`RelativeJitter::default`]'s amplitudes (0: every frame in the retargeting
    /// view).
    pub jitter: f32,
}

/// How ReenactNet learns: its pair of datasets, network and optimizer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReenactPlan {
    /// The frames of each rig it reconstructs.
    pub poses: Poses,
    /// Encoder widths (the decoders mirror them).
    pub channels: Vec<usize>,
    /// The shared code's width.
    pub latent: usize,
    /// Optimizer steps.
    pub steps: u64,
    /// Images per step, per identity.
    pub batch: usize,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// Register the source images onto the target's layout before training.
    pub align_source: bool,
}

/// How both rigs' BPNets learn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BpNetPlan {
    /// The frames of each rig they read.
    pub poses: Poses,
    /// Convolution widths.
    pub channels: Vec<usize>,
    /// The fully connected layer's width.
    pub hidden: usize,
    /// Optimizer steps of each BPNet.
    pub steps: u64,
    /// Images per step.
    pub batch: usize,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// The loss terms.
    pub loss: LossMode,
    /// The form of `L_w`.
    pub weight_loss: WeightLoss,
    /// Without ReenactNet: another target BPNet learns the first reader's set under
    /// [`WeightLoss::BrowVertex`], and retargeting reads the brows' channels from it
    /// ([`crate::retargeter::BrowReader`]); skipped for a target whose brows go with its eyes.
    #[serde(default)]
    pub brow_reader: bool,
    /// Without ReenactNet: how many target BPNets read a take. Reader `i` (from 0) learns its
    /// own set of the plan's poses, drawn with the recipe's seed + `i`, and retargeting averages
    /// the readers' weights ([`crate::retargeter::NetworkRetargeter::more_target_bpnets`]).
    #[serde(default = "one_reader")]
    pub target_readers: usize,
}

fn one_reader() -> usize {
    1
}

/// What a training run trains, on which frames, and for how long.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// The preset it was made from, or what its author calls it.
    pub name: String,
    /// Image side of every whole-face dataset and network (square, shadows on).
    pub size: usize,
    /// Seed of every dataset and network.
    pub seed: u64,
    /// What every image shows: shaded renders, or each rig's motion from its own neutral
    /// ([`ImageEncoding::Motion`]).
    #[serde(default)]
    pub images: ImageEncoding,
    /// ReenactNet, translating the source's images into the target's; none: the target's BPNet
    /// reads the source's motion images as they are (each rig's motion measured against its
    /// own rest pose needs no translation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reenact: Option<ReenactPlan>,
    /// Both BPNets.
    pub bpnet: BpNetPlan,
    /// A region also read at a patch's resolution (none: the whole face only). ReenactNet then
    /// gains the region's patch branch, and the target's BPNet reads the patch beside the face,
    /// trained on its renders and on ReenactNet's own reconstructions of its target set
    /// (`D_t(E(I_t))` and `D^p_t(E(I_t))`), so it reads images as the decoders draw them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patch: Option<PatchRecipe>,
    /// Without ReenactNet: after the readers, retargeting fits the target's mouth and jaw
    /// shapes to the source's motion registered onto the target's layout
    /// ([`crate::refine::PartFit::mouth`]; no training), the readers' weights kept elsewhere.
    #[serde(default)]
    pub mouth_fit: bool,
    /// Without ReenactNet: after the readers (and the mouth fit), retargeting fits the target's
    /// brow shapes, beside its eye shapes, to the source's motion registered onto the target's
    /// layout ([`crate::refine::PartFit::brows`]; no training), the readers' eyes kept. Off in
    /// the recommended recipe: ahead on the built-in pair and between ICT heads, mixed on the
    /// real pair (docs/EXPERIMENTS.md).
    #[serde(default)]
    pub brow_fit: bool,
    /// Without ReenactNet: how the source's motion is registered onto the target's layout.
    #[serde(default)]
    pub registration: Registration,
}

/// How the motion chain registers the source's motion images onto the target's layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Registration {
    /// Where the two rigs' datasets vary, overlaid by row and column profiles
    /// ([`autoenc::align::register`]); the answer follows the seed's draw of poses.
    #[default]
    Activity,
    /// The alignment under which the target's shapes best explain the source's
    /// ([`crate::registration::register_by_shapes`]); no draw. Ahead on the real pair, behind
    /// between ICT heads and on the built-in pair's blinks (docs/EXPERIMENTS.md).
    Shapes,
}

/// A rig and the expression space its training poses are sampled from.
#[derive(Clone, Copy)]
pub struct RigWithSpace<'a> {
    /// The rig.
    pub rig: &'a Rig,
    /// Its expression space.
    pub space: &'a ExpressionSpace,
}

/// One step of [`Recipe::train`], for progress lines.
#[derive(Debug, Clone, Copy)]
pub struct Stage<'a> {
    /// 1-based.
    pub index: usize,
    /// Of this many.
    pub count: usize,
    /// What it does.
    pub name: &'a str,
}

/// What [`Recipe::train`] leaves.
#[derive(Debug, Clone)]
pub struct Trained {
    /// The checkpoints.
    pub models: TrainedModels,
    /// Seconds per stage.
    pub stage_seconds: Vec<(String, f64)>,
    /// Training losses per network: `(name, first total, last total)`.
    pub losses: Vec<(String, f64, f64)>,
}

impl Trained {
    fn record(&mut self, name: &str, summary: &TrainSummary) {
        let first = summary.first_losses.as_ref().map(|l| l[0]).unwrap_or(f64::NAN);
        let last = summary.last_losses.first().copied().unwrap_or(f64::NAN);
        self.losses.push((name.to_string(), first, last));
    }
}

/// Builds (or resumes) the dataset `dir/data/NAME` of `rig`: `poses`' frames from `seed`, seen
/// through `view` under their jitter.
fn dataset(
    rig: RigWithSpace,
    poses: &Poses,
    view: View,
    seed: u64,
    dir: &Path,
    run: &RunOptions,
) -> Result<Dataset> {
    let spec = DatasetSpec {
        frames: poses.frames,
        seed,
        view: view.with_jitter(RelativeJitter::default().scaled(poses.jitter)),
    };
    let frames = match poses.from {
        PoseSource::Sampled => FrameSource::Sampled(rig.space.clone()),
        PoseSource::Mixture(mixture) => FrameSource::Mixture(rig.space.clone(), mixture),
    };
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    run.build_dataset(rig.rig, &frames, &spec, dir, &name)
}

impl Recipe {
    /// Frames per dataset of the recommended recipe (`dataset --frames`' default).
    pub const FRAMES: usize = 15_000;
    /// Image side of the recommended recipe (`dataset --size`' default).
    pub const SIZE: usize = 64;
    /// ReenactNet steps of the recommended recipe (`train reenact --steps`' default).
    pub const REENACT_STEPS: u64 = 9_000;
    /// BPNet steps of the recommended recipe.
    pub const BPNET_STEPS: u64 = 9_000;

    /// The settings that measured best over the evaluation suite (docs/EXPERIMENTS.md): 64²
    /// motion images and no ReenactNet — each rig's BPNet learns its own rig's motion images of
    /// the whole face (15,000 performance-like poses under jitter, the vertex weight loss,
    /// 9,000 steps), and the target's two readers, each on its own draw of poses, read the
    /// source's (their weights averaged); the mouth and jaw are then fitted to the source's
    /// motion (`mouth_fit`).
    pub fn recommended() -> Self {
        let reenactnet = Self::reenactnet();
        Self {
            name: "recommended".into(),
            images: ImageEncoding::Motion,
            reenact: None,
            patch: None,
            bpnet: BpNetPlan { steps: Self::BPNET_STEPS, target_readers: 2, ..reenactnet.bpnet },
            mouth_fit: true,
            ..reenactnet
        }
    }

    /// The paper's chain as it measured best on shaded renders: 64², 15,000 performance-like
    /// poses per dataset, ReenactNet on jitter-free pairs with the source aligned and the
    /// mouth's patch branch, 9,000 steps; the target's BPNet reading the face and the mouth's
    /// 64² patch, on jittered renders and ReenactNet's reconstructions, the source's on
    /// jittered renders, both with the vertex weight loss, 3,000 steps.
    pub fn reenactnet() -> Self {
        let poses = |jitter| Poses {
            from: PoseSource::Mixture(PoseMixture::performance()),
            frames: Self::FRAMES,
            jitter,
        };
        Self {
            name: "reenactnet".into(),
            size: Self::SIZE,
            seed: 1,
            images: ImageEncoding::LinearRgb8,
            reenact: Some(ReenactPlan {
                poses: poses(0.0),
                channels: vec![16, 32, 64, 128],
                latent: 256,
                steps: Self::REENACT_STEPS,
                batch: 16,
                learning_rate: 1e-3,
                align_source: true,
            }),
            bpnet: BpNetPlan {
                poses: poses(1.0),
                channels: vec![16, 32, 64, 128],
                hidden: 256,
                steps: 3_000,
                batch: 16,
                learning_rate: 1e-3,
                loss: LossMode::Weights,
                weight_loss: WeightLoss::Vertex,
                brow_reader: false,
                target_readers: 1,
            },
            patch: None,
            mouth_fit: false,
            brow_fit: false,
            registration: Registration::Activity,
        }
        .with_patch(FacialPart::Mouth)
    }

    /// The README's demo on built-in rigs: the recommended recipe with the demo take's seed.
    pub fn demo() -> Self {
        Self { name: "demo".into(), seed: 7, ..Self::recommended() }
    }

    /// The paper's settings as the demo ran them on ReenactNet's chain: 128², its ReenactNet
    /// widths, 16 epochs over 3,000 sparse sampled poses per rig under jitter, BPNet 8 epochs at
    /// batch 5 over 3,000 performance-like poses with the squared weight loss, learning rate
    /// 3e-4, the whole face only, seed 7.
    pub fn paper() -> Self {
        let reenactnet = Self::reenactnet();
        let widths = vec![32, 64, 128, 256];
        Self {
            name: "paper".into(),
            size: 128,
            seed: 7,
            images: ImageEncoding::LinearRgb8,
            reenact: Some(ReenactPlan {
                poses: Poses { from: PoseSource::Sampled, frames: 3000, jitter: 1.0 },
                channels: widths.clone(),
                latent: 512,
                steps: 16 * 3000 / 16,
                batch: 16,
                learning_rate: 3e-4,
                align_source: true,
            }),
            bpnet: BpNetPlan {
                poses: Poses { frames: 3000, ..reenactnet.bpnet.poses },
                channels: widths,
                steps: 8 * 3000 / 5,
                batch: 5,
                learning_rate: 3e-4,
                weight_loss: WeightLoss::L2,
                ..reenactnet.bpnet
            },
            patch: None,
            mouth_fit: false,
            brow_fit: false,
            registration: Registration::Activity,
        }
    }

    /// The recommended recipe at test scale ([`Self::at_test_scale`]): seconds.
    pub fn tiny() -> Self {
        Self { name: "tiny".into(), ..Self::recommended().at_test_scale() }
    }

    /// This recipe's plan at test scale: 32², tiny networks, six steps each, 64 frames per
    /// ReenactNet set; the BPNets' sets 48 frames when their plan's count differs from
    /// ReenactNet's (so a checkpoint's image count tells which set it learned from), else 64.
    pub fn at_test_scale(self) -> Self {
        let bpnet_frames = match &self.reenact {
            Some(plan) if plan.poses.frames != self.bpnet.poses.frames => 48,
            _ => 64,
        };
        let size = 32;
        Self {
            size,
            reenact: self.reenact.clone().map(|plan| ReenactPlan {
                poses: Poses { frames: 64, ..plan.poses },
                channels: vec![8, 16, 32],
                latent: 32,
                steps: 6,
                batch: 8,
                learning_rate: 1e-3,
                ..plan
            }),
            bpnet: BpNetPlan {
                poses: Poses { frames: bpnet_frames, ..self.bpnet.poses },
                channels: vec![8, 16, 32],
                hidden: 32,
                steps: 6,
                batch: 4,
                learning_rate: 1e-3,
                ..self.bpnet
            },
            patch: self.patch.map(|patch| PatchRecipe { side: size, ..patch }),
            ..self
        }
    }

    /// A preset by name: `recommended`, `reenactnet`, `demo`, `paper` or `tiny`.
    pub fn named(name: &str) -> Result<Self> {
        match name {
            "recommended" => Ok(Self::recommended()),
            "reenactnet" => Ok(Self::reenactnet()),
            "demo" => Ok(Self::demo()),
            "paper" => Ok(Self::paper()),
            "tiny" => Ok(Self::tiny()),
            other => {
                fail!(Settings, "recipe {other:?}: expected recommended, reenactnet, demo, paper or tiny")
            }
        }
    }

    /// Reads a recipe from a TOML file (every field; `name = "…"` and the others as
    /// [`Self::to_toml`] writes them), and checks it.
    pub fn read(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(crate::Error::io(path))?;
        let bytes = blendshape::read_limited(file, MAX_RECIPE_BYTES).map_err(crate::Error::io(path))?;
        let text = String::from_utf8(bytes)
            .map_err(|_| crate::Error::Input(format!("{} is not UTF-8 text", path.display())))?;
        let recipe: Self =
            toml::from_str(&text).map_err(|e| crate::Error::Input(format!("{}: {e}", path.display())))?;
        recipe.check().with_context(|| format!("{}", path.display()))?;
        Ok(recipe)
    }

    /// The recipe as TOML, as [`Self::read`] reads it.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| crate::Error::Settings(format!("writing the recipe as TOML: {e}")))
    }

    /// Errors unless every count and rate can train.
    pub fn check(&self) -> Result<()> {
        let reenact = self.reenact.iter().map(|r| ("reenact", &r.poses, r.steps, r.batch, r.learning_rate));
        let bpnet =
            ("bpnet", &self.bpnet.poses, self.bpnet.steps, self.bpnet.batch, self.bpnet.learning_rate);
        let plans: Vec<_> = reenact.chain([bpnet]).collect();
        if !(8..=1024).contains(&self.size) {
            fail!(Settings, "size = {}: expected 8 to 1024 pixels", self.size);
        }
        for (what, poses, steps, batch, rate) in plans {
            if poses.frames == 0 || steps == 0 || batch == 0 {
                fail!(Settings, "{what}: frames, steps and batch must each be at least 1");
            }
            let (rate_ok, jitter_ok) =
                (rate.is_finite() && rate > 0.0, poses.jitter.is_finite() && poses.jitter >= 0.0);
            if !(rate_ok && jitter_ok) {
                fail!(Settings, "{what}: the learning rate must be positive and the jitter at least 0");
            }
        }
        if self.reenact.as_ref().is_some_and(|r| r.channels.is_empty()) || self.bpnet.channels.is_empty() {
            fail!(Settings, "a network needs at least one convolution width");
        }
        if self.bpnet.target_readers == 0 {
            fail!(Settings, "target_readers: the target needs at least one reader");
        }
        if self.reenact.is_some() && self.bpnet.target_readers > 1 {
            fail!(
                Settings,
                "target_readers reads the source's motion images with several target BPNets: a recipe \
                 with ReenactNet has one reader of its translations"
            );
        }
        if self.reenact.is_some() && self.mouth_fit {
            fail!(
                Settings,
                "mouth_fit fits the target's mouth to the source's motion images: a recipe with \
                 ReenactNet has none"
            );
        }
        if self.reenact.is_some() && self.brow_fit {
            fail!(
                Settings,
                "brow_fit fits the target's brows to the source's motion images: a recipe with \
                 ReenactNet has none"
            );
        }
        if self.reenact.is_some() && self.registration != Registration::Activity {
            fail!(
                Settings,
                "registration registers the source's motion images: a recipe with ReenactNet \
                 registers its shaded renders (reenact.align_source)"
            );
        }
        if self.reenact.is_some() && self.bpnet.brow_reader {
            fail!(
                Settings,
                "brow_reader reads the source's motion images with a second target BPNet: a recipe \
                 with ReenactNet has none"
            );
        }
        if self.reenact.is_none() && self.images.is_shaded() {
            fail!(
                Settings,
                "a recipe without ReenactNet reads the source's images with the target's BPNet, which \
                 needs images that mean the same on both rigs: images = \"motion\""
            );
        }
        Ok(())
    }

    /// This recipe with `part` also read at a patch of the recipe's image side.
    pub fn with_patch(self, part: FacialPart) -> Self {
        let side = self.size;
        Self { patch: Some(PatchRecipe { part, side }), ..self }
    }

    /// This recipe reading the whole face only (no patch).
    pub fn without_patch(self) -> Self {
        Self { patch: None, ..self }
    }

    /// The view every whole-face dataset and network of this recipe shares.
    pub fn view(&self) -> View {
        View { encoding: self.images, ..View::new(self.size, true) }
    }

    /// ReenactNet's training settings (a patch branch is added by [`train_reenact`] when it is
    /// given patches).
    pub fn reenact_config(&self) -> Result<ReenactTrainConfig> {
        let Some(plan) = &self.reenact else {
            fail!(
                Settings,
                "the {} recipe trains no ReenactNet (its BPNets read motion images directly); \
                 reenactnet and paper do",
                self.name
            )
        };
        Ok(ReenactTrainConfig {
            network: ReenactNetConfig {
                image_size: self.size,
                channels: plan.channels.clone(),
                latent: plan.latent,
                leaky_slope: 0.05,
                source_alignment: None,
                patch_size: None,
            },
            align_source: plan.align_source,
            batch: plan.batch,
            learning_rate: plan.learning_rate,
            seed: self.seed,
        })
    }

    /// A BPNet's training settings for `rig` with the plan's loss terms.
    pub fn bpnet_config(&self, rig: &Rig) -> BpTrainConfig {
        self.bpnet_config_with(rig, self.bpnet.loss)
    }

    fn bpnet_config_with(&self, rig: &Rig, mode: LossMode) -> BpTrainConfig {
        let plan = &self.bpnet;
        let mut config = BpTrainConfig::new(rig.shape_names().map(str::to_string).collect());
        config.network = BpNetConfig {
            image_size: self.size,
            channels: plan.channels.clone(),
            hidden: plan.hidden,
            outputs: rig.shape_count(),
            leaky_slope: 0.05,
            patch_size: None,
        };
        config.mode = mode;
        config.seed = self.seed;
        config.learning_rate = plan.learning_rate;
        config.batch = plan.batch;
        config.weight_loss = plan.weight_loss;
        config
    }

    /// The number of stages [`Self::train`] reports.
    pub fn stage_count(&self) -> usize {
        match (self.reenact.is_some(), self.patch.is_some()) {
            (true, true) => 12,
            (true, false) => 7,
            (false, patch) => {
                // A dataset, its patches and a BPNet for the source and for each target reader,
                // and the registration.
                let per_reader = 2 + patch as usize;
                (1 + self.bpnet.target_readers) * per_reader + self.bpnet.brow_reader as usize + 1
            }
        }
    }

    /// Trains this recipe for `rigs` into `dir` (layout in the module docs): the datasets,
    /// ReenactNet, the target's BPNet (the reader of takes), the source's (cycle consistency),
    /// the target's further readers (`bpnet.target_readers`) and, with `bpnet.brow_reader`, the
    /// target's brow reader. Every stage resumes what an
    /// earlier run in `dir` left; a folder made with other rigs or another recipe is refused by
    /// the first stage that disagrees. `stage` is called before each stage.
    pub fn train(
        &self,
        rigs: Pair<RigWithSpace>,
        dir: &Path,
        run: &RunOptions,
        mut stage: impl FnMut(Stage),
    ) -> Result<Trained> {
        self.check()?;
        let count = self.stage_count();
        let mut trained =
            Trained { models: TrainedModels::default(), stage_seconds: Vec::new(), losses: Vec::new() };
        let mut step = 0;
        let mut clock = std::time::Instant::now();
        let mut next = |name: &str, trained: &mut Trained| {
            if step > 0 {
                let last = trained.stage_seconds.len();
                trained.stage_seconds[last - 1].1 = clock.elapsed().as_secs_f64();
            }
            clock = std::time::Instant::now();
            step += 1;
            trained.stage_seconds.push((name.to_string(), 0.0));
            stage(Stage { index: step, count, name });
        };
        let (whole, data) = (self.view(), dir.join("data"));
        let patch_views = self
            .patch
            .map(|patch| patch.paired_views(rigs.map(|r| r.rig), &whole, &dir.join("regions.png")))
            .transpose()?;
        let (bp_poses, seed) = (&self.bpnet.poses, self.seed);
        let resume = RunOptions { resume: true, ..run.clone() };
        let models = dir.join("models");
        let checkpoint = |name: &str| models.join(name).join("checkpoint.ckpt");
        let bp_steps = self.bpnet.steps;
        let Some(reenact_plan) = &self.reenact else {
            // No translation: each rig's BPNet learns its own rig's images (and patches, each
            // rig's own box of the part), and the target's reads the source's.
            let mut sets = Vec::new();
            for (role, rig) in [("source", rigs.source), ("target", rigs.target)] {
                next(&format!("{role} dataset for its BPNet"), &mut trained);
                sets.push(dataset(rig, bp_poses, whole, seed, &data.join(format!("bpnet-{role}")), run)?);
            }
            // Where each rig's face moves in its frame: the source's motion registered onto
            // the target's layout, so the target's BPNet sees its features where it learnt them.
            next("registering the source's motion onto the target's layout", &mut trained);
            let source_alignment = match self.registration {
                Registration::Activity => autoenc::align::register(&sets[0], &sets[1])?,
                Registration::Shapes => crate::registration::register_by_shapes(
                    &whole.on(rigs.source.rig),
                    &whole.on(rigs.target.rig),
                )?,
            };
            let mut patch_sets = Vec::new();
            if let Some(views) = &patch_views {
                for (role, rig, view) in
                    [("source", rigs.source, views.source), ("target", rigs.target, views.target)]
                {
                    next(&format!("{role} patches for its BPNet"), &mut trained);
                    let dir = data.join(format!("bpnet-{role}-patch"));
                    patch_sets.push(dataset(rig, bp_poses, view, seed, &dir, run)?);
                }
            }
            let images_of = |which: usize| Images { whole: &sets[which], patch: patch_sets.get(which) };
            // The target's reader first, then the source's (sets are in source, target order).
            for (which, role, rig) in [(1, "target", rigs.target), (0, "source", rigs.source)] {
                let images = images_of(which);
                let with = if patch_sets.is_empty() { "" } else { ", whole face and patch" };
                next(&format!("BPNet of the {role} rig{with}"), &mut trained);
                let config = self.bpnet_config(rig.rig);
                let out = models.join(format!("bpnet-{role}"));
                let s = train_bpnet(rig.rig, &[images], config, bp_steps, &out, &resume)?;
                trained.record(&format!("BPNet {role} ({})", self.bpnet.loss.name()), &s);
            }
            // Each further reader learns its own draw of the poses (and patches of the same
            // frames), seeded apart from the first's.
            let mut more_target_bpnets = Vec::new();
            let readers = self.bpnet.target_readers;
            for i in 1..readers {
                let (reader, reader_seed) = (i + 1, seed.wrapping_add(i as u64));
                next(&format!("target dataset for its BPNet (reader {reader} of {readers})"), &mut trained);
                let set = dataset(
                    rigs.target,
                    bp_poses,
                    whole,
                    reader_seed,
                    &data.join(format!("bpnet-target-{reader}")),
                    run,
                )?;
                let patches = match &patch_views {
                    Some(views) => {
                        next(
                            &format!("target patches for its BPNet (reader {reader} of {readers})"),
                            &mut trained,
                        );
                        let dir = data.join(format!("bpnet-target-patch-{reader}"));
                        Some(dataset(rigs.target, bp_poses, views.target, reader_seed, &dir, run)?)
                    }
                    None => None,
                };
                let images = Images { whole: &set, patch: patches.as_ref() };
                next(&format!("BPNet of the target rig (reader {reader} of {readers})"), &mut trained);
                let config = BpTrainConfig { seed: reader_seed, ..self.bpnet_config(rigs.target.rig) };
                let name = format!("bpnet-target-{reader}");
                let s =
                    train_bpnet(rigs.target.rig, &[images], config, bp_steps, &models.join(&name), &resume)?;
                trained.record(&format!("BPNet target, reader {reader} ({})", self.bpnet.loss.name()), &s);
                more_target_bpnets.push(checkpoint(&name));
            }
            let mut target_brow_bpnet = None;
            if self.bpnet.brow_reader {
                next("BPNet of the target rig's brows", &mut trained);
                if !crate::retargeter::brow_channels(rigs.target.rig)?.is_empty() {
                    let images = images_of(1);
                    let config = BpTrainConfig {
                        weight_loss: WeightLoss::BrowVertex,
                        ..self.bpnet_config(rigs.target.rig)
                    };
                    let out = models.join("bpnet-target-brows");
                    let s = train_bpnet(rigs.target.rig, &[images], config, bp_steps, &out, &resume)?;
                    trained.record(&format!("BPNet target brows ({})", self.bpnet.loss.name()), &s);
                    target_brow_bpnet = Some(checkpoint("bpnet-target-brows"));
                }
            }
            let last = trained.stage_seconds.len();
            trained.stage_seconds[last - 1].1 = clock.elapsed().as_secs_f64();
            trained.models = TrainedModels {
                reenact: None,
                target_bpnet: checkpoint("bpnet-target"),
                more_target_bpnets,
                target_brow_bpnet,
                source_bpnet: Some(checkpoint("bpnet-source")),
                source_alignment: Some(source_alignment),
                mouth_fit: self.mouth_fit,
                brow_fit: self.brow_fit,
                ..TrainedModels::default()
            };
            return Ok(trained);
        };
        let reenact_poses = &reenact_plan.poses;
        next("source dataset for ReenactNet", &mut trained);
        let reenact_source =
            dataset(rigs.source, reenact_poses, whole, seed, &data.join("reenact-source"), run)?;
        next("target dataset for ReenactNet", &mut trained);
        let reenact_target =
            dataset(rigs.target, reenact_poses, whole, seed, &data.join("reenact-target"), run)?;
        next("source dataset for its BPNet", &mut trained);
        let bp_source = dataset(rigs.source, bp_poses, whole, seed, &data.join("bpnet-source"), run)?;
        next("target dataset for its BPNet", &mut trained);
        let bp_target = dataset(rigs.target, bp_poses, whole, seed, &data.join("bpnet-target"), run)?;
        let patches = match patch_views {
            Some(Pair { source: source_view, target: target_view }) => {
                next("source patches for ReenactNet", &mut trained);
                let source = dataset(
                    rigs.source,
                    reenact_poses,
                    source_view,
                    seed,
                    &data.join("reenact-source-patch"),
                    run,
                )?;
                next("target patches for ReenactNet", &mut trained);
                let target = dataset(
                    rigs.target,
                    reenact_poses,
                    target_view,
                    seed,
                    &data.join("reenact-target-patch"),
                    run,
                )?;
                next("target patches for its BPNet", &mut trained);
                let bp_target =
                    dataset(rigs.target, bp_poses, target_view, seed, &data.join("bpnet-target-patch"), run)?;
                Some((source, target, bp_target))
            }
            None => None,
        };

        next("ReenactNet", &mut trained);
        let (source_images, target_images) = match &patches {
            Some((source, target, _)) => {
                (Images::with_patch(&reenact_source, source), Images::with_patch(&reenact_target, target))
            }
            None => (Images::whole(&reenact_source), Images::whole(&reenact_target)),
        };
        let reenact_config = self.reenact_config()?;
        let steps = reenact_plan.steps;
        let s = train_reenact(
            source_images,
            target_images,
            reenact_config,
            steps,
            &models.join("reenactnet"),
            &resume,
        )?;
        trained.record("ReenactNet", &s);
        let reenact = checkpoint("reenactnet");

        let target_dir = models.join("bpnet-target");
        let s = match &patches {
            Some((_, target_patches, bp_target_patches)) => {
                next("ReenactNet's reconstructions of its target frames", &mut trained);
                let recon =
                    reconstructions(&reenact, &reenact_target, &data.join("reenact-target-recon"), &resume)?;
                next("ReenactNet's reconstructions of its target patches", &mut trained);
                let recon_patches = patch_reconstructions(
                    &reenact,
                    &reenact_target,
                    target_patches,
                    &data.join("reenact-target-patch-recon"),
                    &resume,
                )?;
                next("BPNet of the target rig, whole face and patch", &mut trained);
                let parts = [
                    Images::with_patch(&bp_target, bp_target_patches),
                    Images::with_patch(&recon, &recon_patches),
                ];
                let config = self.bpnet_config(rigs.target.rig);
                train_bpnet(rigs.target.rig, &parts, config, bp_steps, &target_dir, &resume)?
            }
            None => {
                next("BPNet of the target rig", &mut trained);
                let config = self.bpnet_config(rigs.target.rig);
                train_bpnet(
                    rigs.target.rig,
                    &[Images::whole(&bp_target)],
                    config,
                    bp_steps,
                    &target_dir,
                    &resume,
                )?
            }
        };
        trained.record(&format!("BPNet target ({})", self.bpnet.loss.name()), &s);
        next("BPNet of the source rig", &mut trained);
        let config = self.bpnet_config(rigs.source.rig);
        let s = train_bpnet(
            rigs.source.rig,
            &[Images::whole(&bp_source)],
            config,
            bp_steps,
            &models.join("bpnet-source"),
            &resume,
        )?;
        trained.record(&format!("BPNet source ({})", self.bpnet.loss.name()), &s);
        let last = trained.stage_seconds.len();
        trained.stage_seconds[last - 1].1 = clock.elapsed().as_secs_f64();
        trained.models = TrainedModels {
            reenact: Some(reenact),
            target_bpnet: checkpoint("bpnet-target"),
            source_bpnet: Some(checkpoint("bpnet-source")),
            ..TrainedModels::default()
        };
        Ok(trained)
    }

    /// The BPNet loss ablation (the paper's Table 3) beside a run of [`Self::train`] in `dir`:
    /// a target BPNet for each loss ([`LossMode::ALL`]) on the plan's target renders (and
    /// their patches), and a held-out target set of the ReenactNet plan's poses (a fifth of its
    /// frames, 8 to 200, another seed) they are scored on; recorded in `trained.models`. A loss
    /// whose network would be the reader's own (no patch, the plan's loss) reuses its
    /// checkpoint.
    pub fn train_ablation(
        &self,
        rigs: Pair<RigWithSpace>,
        trained: &mut Trained,
        dir: &Path,
        run: &RunOptions,
    ) -> Result<()> {
        if !self.images.is_shaded() {
            fail!(
                Settings,
                "the loss ablation compares L_r, a loss on shaded renders; the {} recipe's images are motion",
                self.name
            );
        }
        let started = std::time::Instant::now();
        let resume = RunOptions { resume: true, ..run.clone() };
        let (whole, data) = (self.view(), dir.join("data"));
        let poses = self.reenact.as_ref().map_or(&self.bpnet.poses, |r| &r.poses);
        let test_poses = Poses { frames: (poses.frames / 5).clamp(8, 200), ..*poses };
        let test = "test-target";
        dataset(rigs.target, &test_poses, whole, self.seed ^ 0x7e57, &data.join(test), &resume)?;
        let bp_target =
            dataset(rigs.target, &self.bpnet.poses, whole, self.seed, &data.join("bpnet-target"), &resume)?;
        let patches = match self.patch {
            Some(patch) => {
                let view = patch.paired_views(rigs.map(|r| r.rig), &whole, &dir.join("regions.png"))?.target;
                let name = "bpnet-target-patch";
                Some(dataset(rigs.target, &self.bpnet.poses, view, self.seed, &data.join(name), &resume)?)
            }
            None => None,
        };
        let images = match &patches {
            Some(patches) => Images::with_patch(&bp_target, patches),
            None => Images::whole(&bp_target),
        };
        let mut ablation = Vec::new();
        for mode in LossMode::ALL {
            if patches.is_none() && mode == self.bpnet.loss {
                ablation.push(trained.models.target_bpnet.clone());
                continue;
            }
            let out = dir.join("models").join(format!("ablation-{}", mode.name()));
            let config = self.bpnet_config_with(rigs.target.rig, mode);
            let s = train_bpnet(rigs.target.rig, &[images], config, self.bpnet.steps, &out, &resume)?;
            trained.record(&format!("BPNet target ({}, ablation)", mode.name()), &s);
            ablation.push(out.join("checkpoint.ckpt"));
        }
        trained.models.ablation = ablation;
        trained.models.test_data = Some(data.join(test));
        trained.stage_seconds.push(("the BPNet loss ablation".into(), started.elapsed().as_secs_f64()));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_reads_back_from_its_toml_and_a_bad_field_is_named() {
        for name in ["recommended", "reenactnet", "demo", "paper", "tiny"] {
            let recipe = Recipe::named(name).unwrap();
            recipe.check().unwrap();
            let text = recipe.to_toml().unwrap();
            let back: Recipe = toml::from_str(&text).unwrap();
            assert_eq!(back, recipe, "{name}:\n{text}");
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.toml");
        let mut text = Recipe::tiny().to_toml().unwrap();
        std::fs::write(&path, &text).unwrap();
        assert_eq!(Recipe::read(&path).unwrap(), Recipe::tiny());
        text = text.replace("steps = 6", "steps = 0");
        std::fs::write(&path, &text).unwrap();
        let err = Recipe::read(&path).unwrap_err().chain();
        assert!(err.contains("r.toml") && err.contains("at least 1"), "{err}");
        std::fs::write(&path, "name = \"x\"\nsize = 64\nbogus = 1\n").unwrap();
        let err = Recipe::read(&path).unwrap_err().chain();
        assert!(err.contains("r.toml"), "{err}");
    }

    #[test]
    fn test_scale_keeps_whether_the_plans_share_a_frame_count() {
        let (tiny, reenactnet) = (Recipe::tiny(), Recipe::reenactnet().at_test_scale());
        assert_eq!((tiny.reenact.as_ref().map(|r| r.poses.frames), tiny.bpnet.poses.frames), (None, 64));
        assert_eq!(
            (reenactnet.reenact.as_ref().map(|r| r.poses.frames), reenactnet.bpnet.poses.frames),
            (Some(64), 64)
        );
        let shorter = Recipe {
            reenact: reenactnet
                .reenact
                .clone()
                .map(|r| ReenactPlan { poses: Poses { frames: 1500, ..r.poses }, ..r }),
            ..Recipe::reenactnet()
        };
        assert_eq!(shorter.at_test_scale().bpnet.poses.frames, 48, "a ReenactNet set of another size");
        assert_eq!(tiny.patch, None);
        assert_eq!(reenactnet.patch.map(|p| p.side), Some(32));
        assert_eq!(Recipe::paper().bpnet.weight_loss, WeightLoss::L2);
        assert_eq!(tiny.bpnet.weight_loss, WeightLoss::Vertex);
        assert_eq!(Recipe::demo(), Recipe { name: "demo".into(), seed: 7, ..Recipe::recommended() });
    }

    #[test]
    fn further_readers_and_the_brow_reader_are_stages_of_the_motion_chain_only() {
        let (recommended, reenactnet) = (Recipe::recommended(), Recipe::reenactnet());
        assert!(!recommended.bpnet.brow_reader && !reenactnet.bpnet.brow_reader);
        assert_eq!((recommended.bpnet.target_readers, reenactnet.bpnet.target_readers), (2, 1));
        let plan = |readers, brows| BpNetPlan {
            target_readers: readers,
            brow_reader: brows,
            ..recommended.bpnet.clone()
        };
        // Per reader of either rig a dataset and a BPNet, with a patch also its patches; and
        // the registration.
        for (readers, brows, stages, with_patch) in
            [(1, false, 5, 7), (2, false, 7, 10), (3, false, 9, 13), (2, true, 8, 11), (1, true, 6, 8)]
        {
            let recipe = Recipe { bpnet: plan(readers, brows), ..recommended.clone() };
            assert_eq!(recipe.stage_count(), stages, "{readers} readers, brows {brows}");
            let patched = recipe.clone().with_patch(FacialPart::Mouth);
            assert_eq!(patched.stage_count(), with_patch, "{readers} readers, brows {brows}, a patch");
            recipe.check().unwrap();
        }
        for (bpnet, needle) in [
            (BpNetPlan { brow_reader: true, ..reenactnet.bpnet.clone() }, "brow_reader"),
            (BpNetPlan { target_readers: 2, ..reenactnet.bpnet.clone() }, "target_readers"),
        ] {
            let err = Recipe { bpnet, ..reenactnet.clone() }.check().unwrap_err().to_string();
            assert!(err.contains(needle) && err.contains("ReenactNet"), "{err}");
        }
        let err = Recipe { mouth_fit: true, ..reenactnet.clone() }.check().unwrap_err().to_string();
        assert!(err.contains("mouth_fit") && err.contains("ReenactNet"), "{err}");
        let err = Recipe { brow_fit: true, ..reenactnet.clone() }.check().unwrap_err().to_string();
        assert!(err.contains("brow_fit") && err.contains("ReenactNet"), "{err}");
        let shapes = Registration::Shapes;
        let err = Recipe { registration: shapes, ..reenactnet.clone() }.check().unwrap_err().to_string();
        assert!(err.contains("registration") && err.contains("ReenactNet"), "{err}");
        Recipe { registration: shapes, ..recommended.clone() }.check().unwrap();
        assert!(recommended.mouth_fit && !reenactnet.mouth_fit);
        assert!(!recommended.brow_fit && !reenactnet.brow_fit);
        let none = Recipe { bpnet: plan(0, false), ..recommended.clone() };
        assert!(none.check().unwrap_err().to_string().contains("at least one reader"));
        // A recipe written before the fields reads as one reader without a brow reader or the
        // part fits, registered by activity.
        let one = Recipe { bpnet: plan(1, false), mouth_fit: false, brow_fit: false, ..recommended };
        let text = one
            .to_toml()
            .unwrap()
            .replace("brow_reader = false\n", "")
            .replace("target_readers = 1\n", "")
            .replace("mouth_fit = false\n", "")
            .replace("brow_fit = false\n", "")
            .replace("registration = \"activity\"\n", "");
        let fields = ["brow_reader", "target_readers", "mouth_fit", "brow_fit", "registration"];
        assert!(fields.iter().all(|f| !text.contains(f)), "{text}");
        assert_eq!(toml::from_str::<Recipe>(&text).unwrap(), one);
    }
}
