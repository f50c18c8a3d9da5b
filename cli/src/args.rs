//! The command line: every command, flag and help text (clap).

use blendshape::Smoothing;
use clap::{Parser, Subcommand, ValueEnum};
use retarget::RigSpec;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "faceretarget",
    version,
    about = "Unsupervised facial blendshape retargeting",
    after_help = "`--config FILE` (anywhere on the line) takes defaults for the command's flags from a TOML \
                  file: one table per command ([demo], [dataset], [train.bpnet], [eval] …), keys named as the \
                  flags; flags given on the command line win."
)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
    /// Replace outputs that already exist (files atomically; report folders whole). Without
    /// it, a command refuses to write over an earlier result. `dataset`, `train` and `demo`
    /// resume instead.
    #[arg(long, global = true)]
    pub force: bool,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Policy {
    Clamp,
    Reject,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run the end-to-end demo on built-in rigs and write a report.
    Demo {
        #[arg(long, default_value = "ada")]
        source: String,
        #[arg(long, default_value = "ben")]
        target: String,
        #[arg(long, default_value_t = 240)]
        frames: usize,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// The networks' recipe: `demo` (`fit`'s, a minute or two on 2 cores), `reenactnet`
        /// (the paper's chain with its BPNet loss ablation), `paper` (the paper's 128² settings
        /// on that chain), `tiny` (the demo at 32², a smoke test), or any preset `fit` takes.
        #[arg(long, default_value = "demo")]
        quality: String,
        /// Skip the networks: baselines only.
        #[arg(long)]
        no_networks: bool,
    },
    /// Fit a retargeter for a source → target pair: the recommended recipe in one command
    /// (each rig's motion images and BPNet; ReenactNet too for the `reenactnet`, `demo` and
    /// `paper` recipes) into a folder that `retarget --model` and `eval --model` take. Ctrl-C
    /// stops after a checkpoint; the same command again resumes.
    Fit {
        /// The rig takes come from.
        #[arg(long)]
        source: RigSpec,
        /// The rig they are retargeted to.
        #[arg(long)]
        target: RigSpec,
        /// A preset recipe: `recommended` (the settings that measured best: motion images, no
        /// ReenactNet; minutes on 2 cores), `reenactnet` (the paper's chain on shaded renders
        /// with the mouth's patch branch, as it measured best; under half an hour), `demo`,
        /// `paper`, or `tiny` (`recommended` at 32², a few steps: a smoke test).
        #[arg(long, default_value = "recommended", conflicts_with = "recipe")]
        quality: String,
        /// A recipe of your own: a TOML file with every field of a preset (`faceretarget
        /// recipe recommended` prints one to start from).
        #[arg(long)]
        recipe: Option<PathBuf>,
        /// Seed of every dataset and network (default: the recipe's, 1 for `recommended`).
        #[arg(long)]
        seed: Option<u64>,
        /// The retargeter's folder (datasets, checkpoints, `retargeter.json`).
        #[arg(long)]
        out: PathBuf,
    },
    /// Print a preset recipe as TOML (a starting point for `fit --recipe FILE`).
    Recipe {
        /// `recommended`, `reenactnet`, `demo`, `paper` or `tiny`.
        #[arg(default_value = "recommended")]
        name: String,
    },
    /// Train a network on rendered datasets (see `dataset`). Rerun with `--resume` to continue an
    /// interrupted run.
    #[command(subcommand)]
    Train(Train),
    /// Describe a rig: `builtin:ada|ben|cleo`, a manifest, or a glTF file (`.glb`/`.gltf`: its
    /// meshes and morph targets, then the rig read from it).
    Inspect { rig: RigSpec },
    /// Sample a smooth random animation from a rig's expression space.
    Sample {
        #[arg(long)]
        rig: RigSpec,
        #[arg(long, default_value_t = 300)]
        frames: usize,
        #[arg(long, default_value_t = 30.0)]
        fps: f32,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// A take of one style instead of smooth sparse poses: `blinks` (near-neutral with
        /// blinks), `speech` (fast lower-face movement), `sparse` or `dense` (the evaluation
        /// suite's generated takes).
        #[arg(long)]
        style: Option<blendshape::TakeStyle>,
        /// Output `.csv` (Live Link layout) or `.json`.
        #[arg(long)]
        out: PathBuf,
    },
    /// Map an animation's channels onto a rig's shapes by name and report what did not match;
    /// head and eye rotation channels are passed through.
    Map {
        /// Live Link Face CSV or JSON animation.
        #[arg(long)]
        animation: PathBuf,
        #[arg(long)]
        rig: RigSpec,
        /// Frame rate of a CSV input (CSV files carry none).
        #[arg(long, default_value_t = 60.0)]
        fps: f32,
        /// What to do with mapped weights outside [0, 1].
        #[arg(long, value_enum, default_value_t = Policy::Clamp)]
        policy: Policy,
        #[arg(long)]
        out: PathBuf,
    },
    /// Render one frame of a rig (weights by name, or a frame of an animation) to PNG or EXR.
    Render {
        #[arg(long)]
        rig: RigSpec,
        /// Weights as `name=value` pairs separated by commas (e.g. `jawOpen=0.7,eyeBlinkLeft=1`).
        #[arg(long, default_value = "")]
        weights: String,
        /// Take the weights from this animation instead (mapped onto the rig by name).
        #[arg(long)]
        animation: Option<PathBuf>,
        /// Frame of `--animation`.
        #[arg(long, default_value_t = 0)]
        frame: usize,
        #[arg(long, default_value_t = 60.0)]
        fps: f32,
        #[arg(long, default_value_t = 256)]
        size: usize,
        #[arg(long, default_value_t = 2)]
        supersample: usize,
        #[arg(long)]
        no_shadows: bool,
        /// `.png` (sRGB) or `.exr` (linear float).
        #[arg(long)]
        out: PathBuf,
    },
    /// Render a training dataset of a rig: sampled poses (or an animation's frames) under seeded
    /// camera and light jitter. Resumes an interrupted run in the same folder.
    Dataset {
        #[arg(long)]
        rig: RigSpec,
        /// Frames to render (the default is `fit`'s). With `--animation` the take is looped to this
        /// many (each pass under fresh jitter); pass its frame count for one pass.
        #[arg(long, default_value_t = retarget::recipe::Recipe::FRAMES)]
        frames: usize,
        #[arg(long, default_value_t = retarget::recipe::Recipe::SIZE)]
        size: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Take weights from this animation (mapped onto the rig by name) instead of sampling.
        #[arg(long)]
        animation: Option<PathBuf>,
        /// Frame rate of a CSV animation.
        #[arg(long, default_value_t = 60.0)]
        fps: f32,
        /// Sampled poses: `performance` (a mixture: 10% rest, 25% subtle, 25% speech-like
        /// lower-face poses, 20% sparse, 20% dense, both sides together 60% of the time; best on
        /// the evaluation suite), `sparse` (each shape on with probability 3 / shape count,
        /// uniform in its range), `dense` (15 / shape count), or `REGIME=WEIGHT,…[,symmetry=P]`
        /// over the regimes neutral, subtle, speech, sparse, dense.
        #[arg(long, default_value = "performance")]
        poses: blendshape::PoseMixture,
        /// Scale of the camera, model and light jitter (1: the default amplitudes, for a BPNet's
        /// dataset; 0: every frame in the retargeting view, for ReenactNet's pair, as `fit`
        /// renders them). Datasets paired for ReenactNet must use the same value.
        #[arg(long, default_value_t = 1.0)]
        jitter: f32,
        #[arg(long)]
        no_shadows: bool,
        /// Render only this part of the face (`mouth`, `left-eye` or `right-eye`, found from the
        /// rig as `fit --patch` finds it) through its box's crop camera at `--size`²: with the
        /// same other flags, frame `i` is a window of the whole-face dataset's frame `i` (for
        /// `train bpnet --patches`).
        #[arg(long)]
        patch: Option<retarget::regions::FacialPart>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Retarget an animation onto a rig: with `--reenact` and `--bpnet` through the trained
    /// networks (needs `--source`), otherwise by channel names; head and eye rotation channels
    /// are passed through; optionally write a preview (a still strip or the animated take).
    Retarget {
        /// A retargeter fitted by `fit` (its folder): the networks, and the rigs unless
        /// `--source` / `--target` are given (they must be the ones it was fitted for).
        #[arg(long, conflicts_with_all = ["reenact", "bpnet"])]
        model: Option<PathBuf>,
        /// ReenactNet checkpoint (`train reenact`).
        #[arg(long, requires = "bpnet")]
        reenact: Option<PathBuf>,
        /// BPNet checkpoint of the target rig (`train bpnet`).
        #[arg(long, requires = "reenact")]
        bpnet: Option<PathBuf>,
        /// Live Link Face CSV or JSON animation.
        #[arg(long)]
        animation: PathBuf,
        /// The rig the animation was made for (for the preview's top row).
        #[arg(long)]
        source: Option<RigSpec>,
        #[arg(long, required_unless_present = "model")]
        target: Option<RigSpec>,
        #[arg(long, default_value_t = 60.0)]
        fps: f32,
        /// Target animation: `.csv` (Live Link layout), `.json`, or `.glb` (the target character
        /// with the take as a morph-weight animation; a `.glb` target keeps everything else in
        /// its file).
        #[arg(long)]
        out: PathBuf,
        /// Preview: `FILE.png`, a strip of the most active frames; `FILE.gif` (or `FILE.mp4`, with
        /// ffmpeg installed), the whole take animated, source beside target, 256² per face.
        #[arg(long)]
        preview: Option<PathBuf>,
        /// Filter over time on the networks' weights: `default` (a One-Euro filter run forward
        /// and backward, so it does not lag; chosen by measurement), `off`, or a One-Euro filter
        /// `[two-way|causal,]min-cutoff=HZ,beta=B,d-cutoff=HZ` (any subset; the rest are the
        /// default's).
        #[arg(long, default_value = "default")]
        smooth: Smoothing,
        /// The target's calibration profile (TOML): per channel gain, offset, min and max, applied
        /// last, and `neutral_calibration` (networks only; on unless the profile says false).
        #[arg(long)]
        profile: Option<PathBuf>,
    },
    /// Retarget a performer live: Live Link Face packets (or VMC) in, the character's weights
    /// out as Live Link Face packets (Unreal) and VMC (VTuber apps), frame by frame with a
    /// causal filter; head and eye angles pass through. Ctrl-C stops (and writes `--record`).
    Live(LiveArgs),
    /// Show a take in the browser: an eval report folder (the source, each method and the
    /// ground truth side by side), a character GLB with its take (`retarget --out take.glb`),
    /// or a CSV / JSON take on `--target`'s or `--model`'s rig; with the channels' curves,
    /// play, pause and seek. Ctrl-C stops.
    View(ViewArgs),
    /// Evaluate a retargeting: weights and vertices against the ground truth (where the rigs'
    /// channels share meaning), baselines (name matching, RBF cross-mapping, neutral) on the
    /// same frames, the networks' cycle consistency and the BPNet loss ablation; writes
    /// `report.md` with figures.
    Eval {
        /// A retargeter fitted by `fit` (its folder): its networks (both BPNets, so the cycle is
        /// measured too), and the rigs unless `--source` / `--target` are given (they must be
        /// the ones it was fitted for).
        #[arg(long, conflicts_with_all = ["reenact", "bpnet", "source_bpnet"])]
        model: Option<PathBuf>,
        /// The rig the animation is for.
        #[arg(long, required_unless_present = "model")]
        source: Option<RigSpec>,
        #[arg(long, required_unless_present = "model")]
        target: Option<RigSpec>,
        /// Live Link Face CSV or JSON source animation (mapped onto the source rig by name);
        /// without it (and without `--suite`), a held-out animation is sampled from the source's
        /// expression space.
        #[arg(long, conflicts_with = "suite")]
        animation: Option<PathBuf>,
        /// Evaluate a suite instead of one take: every CSV / JSON take under these folders
        /// (repeatable; recursive) plus a generated take of each style (blinks, speech, sparse,
        /// dense; `--seed`), one report folder per take under `--out` and a summary
        /// (`summary.md`, `summary.json`, `summary.png`) over them. Needs a ground truth.
        #[arg(long)]
        suite: Vec<PathBuf>,
        /// Frame rate of a CSV animation.
        #[arg(long, default_value_t = 60.0)]
        fps: f32,
        /// Frames of the sampled animation (without `--animation`).
        #[arg(long, default_value_t = 240)]
        frames: usize,
        /// Seed of the sampled animation and of RBF's paired poses.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Ground truth: `builtin` (two built-in rigs: exact), `names` (channels sharing a name
        /// share meaning, e.g. ICT-FaceKit → MakeHuman ARKit), `none`, or `auto`.
        #[arg(long, default_value = "auto")]
        truth: retarget::eval::TruthChoice,
        /// Paired poses of each RBF cross-mapping baseline (the paper's 31 and 22).
        #[arg(long, value_delimiter = ',', default_value = "31,22")]
        rbf_poses: Vec<usize>,
        /// ReenactNet checkpoint (`train reenact`).
        #[arg(long, requires = "bpnet")]
        reenact: Option<PathBuf>,
        /// The target rig's BPNet checkpoint (`train bpnet`).
        #[arg(long, requires = "reenact")]
        bpnet: Option<PathBuf>,
        /// The source rig's BPNet: measures cycle consistency.
        #[arg(long, requires = "reenact")]
        source_bpnet: Option<PathBuf>,
        /// Target BPNets trained with other losses (`--loss l_w`, `l_r`, …), repeatable: the
        /// ablation, scored on `--test-data`.
        #[arg(long, requires = "test_data")]
        ablation: Vec<PathBuf>,
        /// A held-out target dataset (`dataset` with another seed) for the ablation.
        #[arg(long)]
        test_data: Option<PathBuf>,
        /// The training datasets were rendered with `--no-shadows`.
        #[arg(long)]
        no_shadows: bool,
        /// Filter over time on the networks' weights (as `retarget --smooth`); the report also
        /// scores them unsmoothed.
        #[arg(long, default_value = "default")]
        smooth: Smoothing,
        /// A calibration profile for the networks' output (as `retarget --profile`); the report
        /// scores them with it and without it.
        #[arg(long)]
        profile: Option<PathBuf>,
        /// Report folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a rig out: `--out FILE.glb` as a glTF 2.0 binary with named morph targets (and the
    /// animation as morph-weight keys, if given); `--out FOLDER`, one OBJ per frame of the
    /// animation.
    Export {
        #[arg(long)]
        rig: RigSpec,
        #[arg(long)]
        animation: Option<PathBuf>,
        #[arg(long, default_value_t = 60.0)]
        fps: f32,
        /// Write every N-th frame.
        #[arg(long, default_value_t = 1)]
        every: usize,
        #[arg(long)]
        out: PathBuf,
    },
}

/// What every `train` command takes: preset, length, optimizer, seed, output.
/// `faceretarget live`'s arguments.
#[derive(clap::Args)]
pub struct LiveArgs {
    /// A retargeter fitted by `fit` (its folder); without it, `--target` by channel names.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The character, for retargeting by channel names (or to check `--model`'s).
    #[arg(long, required_unless_present = "model")]
    pub target: Option<RigSpec>,
    /// Where Live Link Face packets arrive (`PORT` or `ADDRESS:PORT`; the app sends to
    /// 11111); `none` to listen for VMC only.
    #[arg(long, default_value = "11111")]
    pub listen: String,
    /// Also receive VMC (`/VMC/Ext/Blend/Val` and `Apply`) here (`PORT` or `ADDRESS:PORT`).
    #[arg(long)]
    pub listen_vmc: Option<String>,
    /// Send Live Link Face packets to Unreal's Live Link here (`HOST:PORT`): the character's
    /// shapes whose names are ARKit's, the rest as 0.
    #[arg(long)]
    pub send_livelink: Option<String>,
    /// Subject name of the packets sent (default: the performer's subject name).
    #[arg(long)]
    pub subject: Option<String>,
    /// Send VMC to a VTuber app here (`HOST[:PORT]`, port 39539 by default): the
    /// character's own expression names, and the head and eyes as bones.
    #[arg(long)]
    pub send_vmc: Option<String>,
    /// On Ctrl-C, write what was sent as a take (`.csv`, `.json` or `.glb`); a second
    /// performer's take goes beside it, named after its subject.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Filter over time on the networks' weights: a One-Euro filter that sees only the frames
    /// so far (`causal,min-cutoff=HZ,beta=B,d-cutoff=HZ`, any subset; default β 5, as smooth
    /// live as `retarget`'s filter is on recorded takes), or `off`.
    #[arg(long, default_value_t = Smoothing::LIVE)]
    pub smooth: Smoothing,
    /// The target's calibration profile (TOML), as for `retarget`.
    #[arg(long)]
    pub profile: Option<PathBuf>,
    /// Serve a page showing the performer and the character side by side, live, with the
    /// channels' curves (`PORT` on this machine, or `ADDRESS:PORT`).
    #[arg(long)]
    pub view: Option<String>,
}

/// `faceretarget view`'s arguments.
#[derive(clap::Args)]
pub struct ViewArgs {
    /// An eval report folder, a character `.glb` with its take, or a `.csv` / `.json` take.
    pub path: PathBuf,
    /// The fitted retargeter whose rigs the report or take is of.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The source rig of a report (without `--model`).
    #[arg(long)]
    pub source: Option<RigSpec>,
    /// The target rig of a report or a take (without `--model`).
    #[arg(long)]
    pub target: Option<RigSpec>,
    /// Frame rate of a CSV take.
    #[arg(long, default_value_t = 60.0)]
    pub fps: f32,
    /// Where to serve the page (`PORT` on this machine, or `ADDRESS:PORT`).
    #[arg(long, default_value = "8080")]
    pub listen: String,
}

#[derive(clap::Args)]
pub struct TrainRun {
    /// Widths, batch, learning rate and steps of this recipe (`reenactnet`: the paper's chain as
    /// it measured best, on shaded renders; `demo`; `paper`: the paper's; `tiny`: a smoke test of
    /// `fit`'s, which trains no ReenactNet); the image size is the data's.
    #[arg(long, default_value = "reenactnet")]
    pub quality: String,
    /// Optimizer steps (default: the `--quality` recipe's; `reenactnet`: 9,000 for ReenactNet
    /// and 3,000 for BPNet).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Passes over the (larger) dataset instead of `--steps`.
    #[arg(long, conflicts_with = "steps")]
    pub epochs: Option<u64>,
    /// Images per step, per identity for ReenactNet (default: the preset's; 16 and 5 for
    /// `paper`).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Adam learning rate (default: the preset's; 3e-4 for `paper`).
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder (checkpoint.ckpt, loss.csv, loss.png, samples/).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue an interrupted run in `--out` (an existing checkpoint is never overwritten
    /// without it).
    #[arg(long)]
    pub resume: bool,
}

#[derive(Subcommand)]
pub enum Train {
    /// ReenactNet on a source and a target dataset.
    Reenact {
        /// Source-rig dataset folder.
        #[arg(long)]
        source: PathBuf,
        /// Target-rig dataset folder.
        #[arg(long)]
        target: PathBuf,
        /// Register the source images onto the target's layout (a vertical and a horizontal
        /// stretch and shift that overlay where each rig's images vary: no correspondences) and
        /// train in it; the alignment is saved in the checkpoint and used at retargeting. On by
        /// default (`fit`'s); `--align-source false` trains as the paper does.
        #[arg(long, default_value_t = true, num_args = 0..=1, default_missing_value = "true", action = clap::ArgAction::Set)]
        align_source: bool,
        #[command(flatten)]
        run: TrainRun,
    },
    /// BPNet for a rig on that rig's dataset.
    Bpnet {
        #[arg(long)]
        rig: RigSpec,
        #[arg(long)]
        dataset: PathBuf,
        /// A patch dataset of the same frames (`dataset --patch` with the dataset's other
        /// flags): the network also reads the patch, and `L_r` renders it through the patch's
        /// crop camera too. `--test-data` and `eval --ablation` render their frames' patches.
        #[arg(long)]
        patches: Option<PathBuf>,
        /// `l_w` (the weight loss alone: `fit`'s, best on the real rigs), `both` (λ_w L_w + λ_r
        /// L_r, the paper's) or `l_r`.
        #[arg(long, default_value = "l_w")]
        loss: String,
        /// Form of `L_w`: `vertex` (the squared vertex error of the weights' error, through the
        /// rig's shapes: `fit`'s), `l2`, `l1` (the paper's), `smooth-l1` (β = 0.05) or
        /// `smooth-l1:BETA`.
        #[arg(long, default_value = "vertex")]
        weight_loss: String,
        /// A held-out dataset of the same rig: after training, report the weight error there
        /// beside the mean pose and the neutral (and write `held-out.json`).
        #[arg(long)]
        test_data: Option<PathBuf>,
        #[arg(long, default_value_t = 1.0)]
        lambda_w: f64,
        #[arg(long, default_value_t = 1.0)]
        lambda_r: f64,
        #[command(flatten)]
        run: TrainRun,
    },
}
