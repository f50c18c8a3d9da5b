//! `faceretarget`: the command-line front end over the `retarget` library: argument parsing,
//! progress and printing.

use anyhow::{Context, Result};
use blendshape::{Animation, AnimationStyle, ChannelMap, Smoothing, WeightPolicy};
use clap::{Parser, Subcommand, ValueEnum};
use retarget::{demo, describe, DemoOptions, RigSpec};
use std::path::PathBuf;

mod config;

// Training allocates and frees large tensors every step; glibc's malloc turns that into
// mmap/munmap, page faults and TLB shootdowns (a ReenactNet step at 64² took 292 ms with it,
// 250 ms with mimalloc, same run).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "faceretarget",
    version,
    about = "Unsupervised facial blendshape retargeting",
    after_help = "`--config FILE` (anywhere on the line) takes defaults for the command's flags from a TOML \
                  file: one table per command ([demo], [dataset], [train.bpnet], [eval] …), keys named as the \
                  flags; flags given on the command line win."
)]
struct Args {
    #[command(subcommand)]
    command: Command,
    /// Replace outputs that already exist (files atomically; report folders whole). Without
    /// it, a command refuses to write over an earlier result. `dataset`, `train` and `demo`
    /// resume instead.
    #[arg(long, global = true)]
    force: bool,
}

/// Where the experiment knobs that measured no gain are listed (`docs/EXPERIMENTS.md` has the
/// measurements); the defaults are the paper's and off.
const EXPERIMENTAL: &str = "Experimental (measured no gain; see docs/EXPERIMENTS.md)";

#[derive(Clone, Copy, ValueEnum)]
enum Policy {
    Clamp,
    Reject,
}

#[derive(Subcommand)]
enum Command {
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
        /// `demo` (64², small nets, ≤ 15 min on 2 cores), `paper` (128², the paper's epochs) or
        /// `tiny` (32², a smoke test).
        #[arg(long, default_value = "demo")]
        quality: String,
        /// Skip ReenactNet and BPNet: baselines only.
        #[arg(long)]
        no_networks: bool,
    },
    /// Fit a retargeter for a source → target pair: the recommended recipe in one command
    /// (datasets, ReenactNet, both rigs' BPNets) into a folder that `retarget --model` and `eval
    /// --model` take. Ctrl-C stops after a checkpoint; the same command again resumes.
    Fit {
        /// The rig takes come from.
        #[arg(long)]
        source: RigSpec,
        /// The rig they are retargeted to.
        #[arg(long)]
        target: RigSpec,
        /// `recommended` (the settings that measured best; about half an hour on 2 cores) or
        /// `tiny` (32², a few steps: a smoke test).
        #[arg(long, default_value = "recommended")]
        quality: String,
        /// Seed of every dataset and network.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The retargeter's folder (datasets, checkpoints, `retargeter.json`).
        #[arg(long)]
        out: PathBuf,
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
        #[arg(long, default_value_t = retarget::fit::Recipe::FRAMES)]
        frames: usize,
        #[arg(long, default_value_t = retarget::fit::Recipe::SIZE)]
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
        /// Filter over time on the networks' weights: `default` (a One-Euro filter chosen by
        /// measurement), `off`, or One-Euro parameters `min-cutoff=HZ,beta=B,d-cutoff=HZ`.
        #[arg(long, default_value = "default")]
        smooth: Smoothing,
        /// The target's calibration profile (TOML): per channel gain, offset, min and max, applied
        /// last, and `neutral_calibration` (networks only; on unless the profile says false).
        #[arg(long)]
        profile: Option<PathBuf>,
    },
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
#[derive(clap::Args)]
struct TrainRun {
    /// Widths, batch and learning rate of this preset (`demo`: `fit`'s; `paper`: the paper's;
    /// `tiny`: a smoke test); the image size is the data's.
    #[arg(long, default_value = "demo")]
    quality: String,
    /// Optimizer steps (default: `fit`'s, 9,000 for ReenactNet and 3,000 for BPNet).
    #[arg(long)]
    steps: Option<u64>,
    /// Passes over the (larger) dataset instead of `--steps`.
    #[arg(long, conflicts_with = "steps")]
    epochs: Option<u64>,
    /// Images per step, per identity for ReenactNet (default: the preset's; 16 and 5 for
    /// `paper`).
    #[arg(long)]
    batch: Option<usize>,
    /// Adam learning rate (default: the preset's; 3e-4 for `paper`).
    #[arg(long)]
    lr: Option<f64>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder (checkpoint.ckpt, loss.csv, loss.png, samples/).
    #[arg(long)]
    out: PathBuf,
    /// Continue an interrupted run in `--out` (an existing checkpoint is never overwritten
    /// without it).
    #[arg(long)]
    resume: bool,
}

#[derive(Subcommand)]
enum Train {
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
        /// Reconstruction loss: `l1` (the paper's), `l1+dssim[:WEIGHT]` (plus the structural
        /// dissimilarity (1 − SSIM) / 2) or `l1+grad[:WEIGHT]` (plus the L1 of the difference of
        /// horizontal and vertical image gradients); weight 1 by default.
        #[arg(long, default_value = "l1", help_heading = EXPERIMENTAL)]
        recon_loss: autoenc::ReconLoss,
        /// Weight of a latent moment-matching term: pulls the per-dimension mean and spread of
        /// the source and target images' codes together in each batch (0: off, the paper's).
        #[arg(long, default_value_t = 0.0, help_heading = EXPERIMENTAL)]
        latent_match: f32,
        /// Weight W of the expression focus: each identity's L1 term weights its pixels by
        /// 1 + W × (how much that identity's training images vary there) / (its mean), scaled
        /// to mean 1, so the decoders spend their capacity on eyes, brows and mouth (0: off,
        /// the paper's plain mean). Meant for datasets rendered with `--jitter 0`.
        #[arg(long, default_value_t = 0.0, help_heading = EXPERIMENTAL)]
        expression_focus: f32,
        #[command(flatten)]
        run: TrainRun,
    },
    /// BPNet for a rig on that rig's dataset.
    Bpnet {
        #[arg(long)]
        rig: RigSpec,
        #[arg(long)]
        dataset: PathBuf,
        /// `l_w` (the weight loss alone: `fit`'s, best on the real rigs), `both` (λ_w L_w + λ_r
        /// L_r, the paper's) or `l_r`.
        #[arg(long, default_value = "l_w")]
        loss: String,
        /// Form of `L_w`: `l2` (`fit`'s), `l1` (the paper's), `smooth-l1` (β = 0.05) or
        /// `smooth-l1:BETA`.
        #[arg(long, default_value = "l2")]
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

/// Progress drawn as one terminal bar at a time on stderr (the library reports, we draw).
#[derive(Debug, Default)]
struct TerminalBars(std::sync::Mutex<Option<indicatif::ProgressBar>>);

impl TerminalBars {
    fn sink() -> trainkit::ProgressSink {
        Some(std::sync::Arc::new(Self::default()))
    }
}

impl trainkit::Progress for TerminalBars {
    fn start(&self, title: &str, total: u64, done: u64) {
        let bar = indicatif::ProgressBar::new(total).with_position(done).with_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {prefix} {msg} (eta {eta})",
            )
            .expect("valid progress template"),
        );
        bar.set_prefix(title.to_string());
        if let Some(old) = self.0.lock().expect("progress lock").replace(bar) {
            old.finish_and_clear();
        }
    }
    fn update(&self, done: u64, status: &str) {
        if let Some(bar) = &*self.0.lock().expect("progress lock") {
            bar.set_position(done);
            bar.set_message(status.to_string());
        }
    }
    fn finish(&self) {
        if let Some(bar) = self.0.lock().expect("progress lock").take() {
            bar.finish_and_clear();
        }
    }
}

/// A flag set by Ctrl-C: training writes a checkpoint and stops after the current step.
fn stop_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let set = flag.clone();
    // A second Ctrl-C (or a failure to install the handler) falls back to the default exit.
    let _ = ctrlc::set_handler(move || {
        if set.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\nstopping after this step (Ctrl-C again to quit now)");
    });
    flag
}

fn scale_for(quality: &str, size: usize) -> Result<retarget::pipeline::Scale> {
    let mut scale = retarget::pipeline::Scale::named(quality)?;
    scale.size = size;
    Ok(scale)
}

fn train(command: Train) -> Result<()> {
    let run = retarget::pipeline::RunOptions {
        resume: false,
        progress: TerminalBars::sink(),
        stop: Some(stop_flag()),
    };
    match command {
        Train::Reenact {
            source,
            target,
            recon_loss,
            latent_match,
            align_source,
            expression_focus,
            run: train_run,
        } => {
            let (s, t) =
                (retarget::dataset::Dataset::open(&source)?, retarget::dataset::Dataset::open(&target)?);
            if s.manifest.view.size != t.manifest.view.size {
                anyhow::bail!(
                    "the datasets are {}² and {}²: render both at one size",
                    s.manifest.view.size,
                    t.manifest.view.size
                );
            }
            let scale = scale_for(&train_run.quality, s.manifest.view.size)?;
            let mut config = autoenc::ReenactTrainConfig {
                recon: recon_loss,
                latent_match,
                align_source,
                expression_focus,
                ..scale.reenact_config(train_run.seed)
            };
            config.batch = train_run.batch.unwrap_or(config.batch);
            config.learning_rate = train_run.lr.unwrap_or(config.learning_rate);
            let steps = match (train_run.steps, train_run.epochs) {
                (Some(steps), _) => steps,
                (None, Some(epochs)) => config.steps_for_epochs(epochs, s.manifest.frames, t.manifest.frames),
                (None, None) => retarget::fit::Recipe::REENACT_STEPS,
            };
            let summary = retarget::pipeline::train_reenact(
                &s,
                &t,
                config,
                steps,
                &train_run.out,
                &retarget::pipeline::RunOptions { resume: train_run.resume, ..run },
            )?;
            report_training("ReenactNet", &summary);
        }
        Train::Bpnet { rig, dataset, loss, weight_loss, test_data, lambda_w, lambda_r, run: train_run } => {
            let rig = rig.load()?;
            let data = retarget::dataset::Dataset::open(&dataset)?;
            let scale = scale_for(&train_run.quality, data.manifest.view.size)?;
            let mut config = scale.bpnet_config(&rig, loss.parse()?, train_run.seed);
            config.weight_loss = weight_loss.parse()?;
            config.lambda_w = lambda_w;
            config.lambda_r = lambda_r;
            config.batch = train_run.batch.unwrap_or(config.batch);
            config.learning_rate = train_run.lr.unwrap_or(config.learning_rate);
            let steps = match (train_run.steps, train_run.epochs) {
                (Some(steps), _) => steps,
                (None, Some(epochs)) => config.steps_for_epochs(epochs, data.manifest.frames),
                (None, None) => retarget::fit::Recipe::BPNET_STEPS,
            };
            // Open the test set before training, so a wrong path fails fast.
            let test = test_data.as_deref().map(retarget::dataset::Dataset::open).transpose()?;
            if let Some(test) = &test {
                test.check_rig(&rig)?;
            }
            let summary = retarget::pipeline::train_bpnet(
                &rig,
                &data,
                config,
                steps,
                &train_run.out,
                &retarget::pipeline::RunOptions { resume: train_run.resume, ..run },
            )?;
            report_training("BPNet", &summary);
            if let Some(test) = &test {
                let report = retarget::pipeline::score_bpnet_held_out(&rig, &data, test, &train_run.out)?;
                println!(
                    "held-out weight MAE on {} images: BPNet {:.4}, mean pose {:.4}, neutral {:.4}; \
                     {} of {} shapes at most 0.8 × the better of the two",
                    report.images,
                    report.mae,
                    report.mean_mae,
                    report.zero_mae,
                    report.shapes_learned(0.8),
                    report.per_shape.len()
                );
            }
        }
    }
    Ok(())
}

fn print_scores(scores: &[retarget::Score]) {
    if scores.is_empty() {
        return;
    }
    println!(
        "{:<28} {:>10} {:>14} {:>12} {:>12} {:>14}",
        "method", "weight MAE", "vertex error", "worst frame", "render SSIM", "vertex jitter"
    );
    for s in scores {
        println!(
            "{:<28} {:>10.4} {:>14.4} {:>12.4} {:>12.4} {:>14.3e}",
            s.method,
            s.weight_mae,
            s.mean_vertex_error,
            s.worst_frame_vertex_error,
            s.render_ssim,
            s.jitter.vertices
        );
    }
}

fn print_suite(report: &retarget::suite::SuiteReport) {
    println!(
        "{:<48} {:>8} {:>10} {:>12} {:>10}",
        "method (share of the neutral's vertex error removed)", "mean", "worst", "worst take", "≥ neutral"
    );
    for m in &report.overall {
        println!(
            "{:<48} {:>7.1}% {:>9.1}% {:>12} {:>7} of {}",
            m.method,
            100.0 * m.mean_removed,
            100.0 * m.worst_removed,
            m.worst_take.chars().take(12).collect::<String>(),
            m.takes_better_than_neutral,
            report.takes.len()
        );
    }
}

fn report_training(name: &str, s: &trainkit::TrainSummary) {
    println!(
        "{name}: steps {}..{}, loss {} → {:.5}, {:.0} images/s; checkpoint {}",
        s.start_step,
        s.steps,
        s.first_losses.as_ref().map(|l| format!("{:.5}", l[0])).unwrap_or_else(|| "-".into()),
        s.last_losses.first().copied().unwrap_or(f64::NAN),
        s.images_per_second,
        s.checkpoint.display()
    );
}

fn main() -> std::process::ExitCode {
    trainkit::retain_freed_memory();
    // Print the error chain ourselves: one line per cause, no backtrace dump.
    let args: Vec<String> = std::env::args().collect();
    let args = match config::expand(args, &<Args as clap::CommandFactory>::command()) {
        Ok(args) => args,
        Err(e) => {
            eprintln!("error: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match run(Args::parse_from(args)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    let force = args.force;
    match args.command {
        Command::Train(command) => train(command)?,
        Command::Fit { source, target, quality, seed, out } => {
            let recipe = retarget::fit::Recipe::named(&quality)?;
            let (source_rig, target_rig) = (source.load()?, target.load()?);
            let started = std::time::Instant::now();
            let run = retarget::pipeline::RunOptions {
                resume: true,
                progress: TerminalBars::sink(),
                stop: Some(stop_flag()),
            };
            let bundle = retarget::fit::fit(
                retarget::fit::FitRig { spec: &source, rig: &source_rig },
                retarget::fit::FitRig { spec: &target, rig: &target_rig },
                &recipe,
                seed,
                &out,
                &run,
                |stage| println!("[{}/{}] {}", stage.index, stage.count, stage.name),
            )?;
            println!(
                "fitted {} → {} ({} recipe, seed {seed}) in {:.0} s: {}\n\
                 retarget a take with: faceretarget retarget --model {} --animation TAKE.csv --out RESULT.csv",
                source_rig.name(),
                target_rig.name(),
                recipe.name,
                started.elapsed().as_secs_f32(),
                bundle.dir.join(retarget::fit::BUNDLE_FILE).display(),
                out.display()
            );
        }
        Command::Demo { source, target, frames, seed, out, quality, no_networks } => {
            let networks = if no_networks { None } else { Some(retarget::pipeline::Scale::named(&quality)?) };
            let options = DemoOptions {
                source,
                target,
                frames,
                seed,
                out,
                networks,
                progress: TerminalBars::sink(),
                stop: Some(stop_flag()),
                ..DemoOptions::default()
            };
            let started = std::time::Instant::now();
            let report = demo(&options)?;
            print!("{}", report.match_report);
            print_scores(&report.scores);
            if let Some(n) = &report.networks {
                println!(
                    "cycle consistency: MAE {:.4}, SSIM {:.4} (neutral-pose reference: MAE {:.4}, SSIM {:.4}; \
                     where the expression shows: MAE {:.4} vs {:.4}); retarget {:.1} frames/s",
                    n.cycle_mae,
                    n.cycle_ssim,
                    n.cycle_neutral.0,
                    n.cycle_neutral.1,
                    n.cycle_region.0,
                    n.cycle_region.1,
                    n.retarget_fps
                );
                if let Some((reenacted, neutral)) = n.reenactment_region {
                    println!(
                        "ReenactNet alone against the ground-truth target renders, where the expression shows: \
                         MAE {reenacted:.4}, the target's neutral render {neutral:.4}"
                    );
                }
                for (mode, psnr, ssim) in &n.ablation {
                    println!("BPNet ablation {mode:>5}: PSNR {psnr:.2} dB, SSIM {ssim:.4}");
                }
            }
            println!(
                "wrote {} files to {} in {:.2} s",
                report.files.len(),
                options.out.display(),
                started.elapsed().as_secs_f32()
            );
        }
        Command::Eval {
            model,
            source: source_spec,
            target: target_spec,
            animation,
            suite,
            fps,
            frames,
            seed,
            truth,
            rbf_poses,
            reenact,
            bpnet,
            source_bpnet,
            ablation,
            test_data,
            no_shadows,
            smooth,
            profile,
            out: destination,
        } => {
            let mut inputs: Vec<&std::path::Path> =
                [&model, &animation, &reenact, &bpnet, &source_bpnet, &test_data, &profile]
                    .into_iter()
                    .filter_map(|p| p.as_deref())
                    .chain(suite.iter().map(PathBuf::as_path))
                    .chain(ablation.iter().map(PathBuf::as_path))
                    .collect();
            inputs.extend(source_spec.iter().chain(&target_spec).filter_map(|s| s.path()));
            let staged = retarget::StagedFolder::begin(&destination, force, &inputs)?;
            let profile = profile.as_deref().map(blendshape::Profile::read).transpose()?;
            let out = staged.path().to_path_buf();
            let bundle = model.as_deref().map(retarget::fit::Bundle::open).transpose()?;
            let ((source_spec, source), (target_spec, target)) = match &bundle {
                Some(bundle) => (
                    bundle.rig(retarget::fit::Role::Source, source_spec.as_ref())?,
                    bundle.rig(retarget::fit::Role::Target, target_spec.as_ref())?,
                ),
                None => {
                    let (s, t) = (source_spec.context("--source")?, target_spec.context("--target")?);
                    ((s.clone(), s.load()?), (t.clone(), t.load()?))
                }
            };
            let space = source_spec.expression_space(&source)?;
            let truth =
                retarget::eval::GroundTruth::choose(truth, &source_spec, &source, &target_spec, &target)?;
            let shadows = no_shadows.then_some(false);
            let models = match (bundle, reenact, bpnet) {
                (Some(bundle), ..) => Some(retarget::pipeline::TrainedModels {
                    ablation,
                    test_data,
                    shadows,
                    ..bundle.models()
                }),
                (None, Some(reenact), Some(target_bpnet)) => Some(retarget::pipeline::TrainedModels {
                    reenact,
                    target_bpnet,
                    source_bpnet,
                    ablation,
                    test_data,
                    shadows,
                }),
                _ => None,
            };
            if !suite.is_empty() {
                let Some(truth) = &truth else {
                    anyhow::bail!("a suite is scored against a ground truth: pass --truth names or builtin")
                };
                let found = retarget::suite::collect_takes(&suite, &source, &space, fps, seed)?;
                for (path, why) in &found.skipped {
                    println!("skipped {}: {why}", path.display());
                }
                println!("ground truth: {}", truth.description);
                let spec = retarget::suite::SuiteSpec {
                    source: &source,
                    target: &target,
                    pose_space: &space,
                    truth,
                    rbf_poses,
                    models: models.as_ref(),
                    seed,
                    smoothing: smooth,
                    profile: profile.as_ref(),
                    out: &out,
                };
                let started = std::time::Instant::now();
                let count = found.takes.len();
                let report = retarget::suite::evaluate_suite(&spec, &found.takes, |i, take| {
                    println!("[{}/{count}] {} ({} frames)", i + 1, take.name, take.animation.frame_count());
                })?;
                print_suite(&report);
                staged.commit()?;
                println!(
                    "wrote {} files to {} in {:.1} s (summary.md)",
                    report.files.len(),
                    destination.display(),
                    started.elapsed().as_secs_f32()
                );
                return Ok(());
            }
            let take = match &animation {
                Some(path) => {
                    let take = Animation::read(path, fps)?;
                    let names: Vec<&str> = source.shape_names().collect();
                    let map = ChannelMap::by_name(take.channels(), &names);
                    println!("source channels of {}:\n{}", path.display(), map.report);
                    if map.report.matched.is_empty() {
                        anyhow::bail!(
                            "{}: none of its channels matches a shape of the source rig {}: nothing to evaluate",
                            path.display(),
                            source.name()
                        );
                    }
                    take.map_to_rig(&map, &source, (0.0, 1.0), WeightPolicy::Clamp)?
                }
                None => space.sample_animation(frames, 30.0, AnimationStyle::default(), seed)?,
            };
            let title = format!("Evaluation: `{}` → `{}`", source.name(), target.name());
            let mut spec = retarget::eval::EvalSpec::new(&title, &source, &target, &take, &space, &out);
            spec.truth = truth.as_ref();
            spec.rbf_poses = rbf_poses;
            spec.models = models.as_ref();
            spec.seed = seed;
            spec.smoothing = smooth;
            spec.profile = profile.as_ref();
            let started = std::time::Instant::now();
            let report = retarget::eval::evaluate(&spec)?;
            match &truth {
                Some(t) => println!("ground truth: {}", t.description),
                None => println!("no ground truth for these rigs: cycle consistency and previews only"),
            }
            print_scores(&report.scores);
            if let Some(j) = report.truth_jitter {
                println!("{:<28} {:>63.3e}", "ground truth", j.vertices);
            }
            if let Some(n) = &report.networks {
                if let (Some(c), Some(z)) = (n.cycle, n.cycle_neutral) {
                    println!(
                        "cycle consistency: MAE {:.4}, SSIM {:.4} (neutral-pose reference: MAE {:.4}, SSIM {:.4})",
                        c.mae, c.ssim, z.mae, z.ssim
                    );
                    if let (Some(cr), Some(zr)) = (c.region_mae, z.region_mae) {
                        println!(
                            "  where the expression shows: cycle MAE {cr:.4}, neutral-pose reference {zr:.4}"
                        );
                    }
                }
                if let Some([r, z]) = n.reenactment {
                    println!(
                        "ReenactNet alone against the ground-truth target renders, where the expression shows: \
                         MAE {:.4}, the target's neutral render {:.4}",
                        r.region_mae.unwrap_or(f64::NAN),
                        z.region_mae.unwrap_or(f64::NAN)
                    );
                }
                let z = &n.neutral;
                println!(
                    "neutral in, neutral out: BPNet on the target's neutral render mean weight {:.4} (max {:.3} {}), \
                     the chain on the source's neutral {:.4} (max {:.3} {})",
                    z.bpnet_mean, z.bpnet_max.0, z.bpnet_max.1, z.ours_mean, z.ours_max.0, z.ours_max.1
                );
                println!("retarget {:.1} frames/s", n.retarget_fps);
                for (mode, a) in &n.ablation {
                    println!("BPNet ablation {mode:>5}: PSNR {:.2} dB, SSIM {:.4}", a.psnr, a.ssim);
                }
            }
            staged.commit()?;
            println!(
                "wrote {} files to {} in {:.1} s (report.md)",
                report.files.len(),
                destination.display(),
                started.elapsed().as_secs_f32()
            );
        }
        Command::Inspect { rig } => {
            if let Some(path) = rig.path().filter(|_| rig.is_gltf()) {
                print!("{}", retarget::describe_gltf(path)?);
            }
            println!("{}", describe(&rig.load()?));
        }
        Command::Render { rig, weights, animation, frame, fps, size, supersample, no_shadows, out } => {
            let inputs: Vec<&std::path::Path> = rig.path().into_iter().chain(animation.as_deref()).collect();
            retarget::check_output_is_not_an_input(&out, &inputs)?;
            retarget::check_output_is_new(&out, force)?;
            let rig = rig.load()?;
            let w = match animation {
                Some(path) => {
                    let take = Animation::read(&path, fps)?;
                    if frame >= take.frame_count() {
                        anyhow::bail!(
                            "{} has {} frames; --frame {frame} is past the end",
                            path.display(),
                            take.frame_count()
                        );
                    }
                    let names: Vec<&str> = rig.shape_names().collect();
                    let map = ChannelMap::by_name(take.channels(), &names);
                    take.map_to_rig(&map, &rig, (0.0, 1.0), WeightPolicy::Clamp)?.frame(frame).to_vec()
                }
                None => retarget::parse_weights(&rig, &weights)?,
            };
            let positions = rig.evaluate(&w)?;
            let (lo, hi) = rig.bounds();
            let scene = raster::Scene::framing(lo.into(), hi.into(), 0.5);
            let settings = raster::RenderSettings {
                shadows: !no_shadows,
                supersample,
                ..raster::RenderSettings::new(size, size)
            };
            let frame = raster::Renderer::new().render(
                &raster::Mesh::new(&positions, rig.triangles()),
                &scene,
                &settings,
            )?;
            if out.extension().is_some_and(|e| e.eq_ignore_ascii_case("exr")) {
                raster::write_exr(&frame, &out)?;
            } else {
                raster::write_png(&frame, &out, raster::ColorEncoding::Srgb)?;
            }
            println!("wrote {}", out.display());
        }
        Command::Dataset {
            rig: spec,
            frames,
            size,
            seed,
            animation,
            fps,
            poses,
            jitter,
            no_shadows,
            out,
        } => {
            if !(jitter.is_finite() && (0.0..=retarget::dataset::MAX_JITTER_SCALE).contains(&jitter)) {
                anyhow::bail!(
                    "--jitter must be a scale in [0, {}], got {jitter}",
                    retarget::dataset::MAX_JITTER_SCALE
                );
            }
            let rig = spec.load()?;
            let source = match animation {
                Some(path) => {
                    let take = Animation::read(&path, fps)?;
                    let names: Vec<&str> = rig.shape_names().collect();
                    let map = ChannelMap::by_name(take.channels(), &names);
                    print!("{}", map.report);
                    retarget::dataset::FrameSource::Animation(take.map_to_rig(
                        &map,
                        &rig,
                        (0.0, 1.0),
                        WeightPolicy::Clamp,
                    )?)
                }
                None => retarget::dataset::FrameSource::Mixture(spec.expression_space(&rig)?, poses),
            };
            let jitter = retarget::dataset::RelativeJitter::default().scaled(jitter);
            let view = retarget::dataset::View::new(size, !no_shadows).with_jitter(jitter);
            let options = retarget::dataset::DatasetSpec { frames, seed, view };
            let progress = TerminalBars::sink();
            let bar = trainkit::Reporter::start(&progress, "frames", frames as u64, 0);
            let manifest = retarget::dataset::build(&rig, &source, &options, &out, None, |done, _| {
                bar.update(done as u64, "")
            })?;
            drop(bar);
            println!(
                "{} frames of {} ({}) in {}",
                manifest.frames_done,
                manifest.rig,
                manifest.view,
                out.display()
            );
        }
        Command::Sample { rig: spec, frames, fps, seed, style, out } => {
            retarget::check_output_is_not_an_input(&out, &spec.path().into_iter().collect::<Vec<_>>())?;
            retarget::check_output_is_new(&out, force)?;
            let rig = spec.load()?;
            let space = spec.expression_space(&rig)?;
            let animation = match style {
                Some(style) => style.sample(&space, frames, fps, seed)?,
                None => space.sample_animation(frames, fps, AnimationStyle::default(), seed)?,
            };
            animation.write(&out)?;
            println!("wrote {} frames of {} channels to {}", frames, rig.shape_count(), out.display());
        }
        Command::Map { animation, rig, fps, policy, out } => {
            let inputs: Vec<&std::path::Path> = rig.path().into_iter().chain([animation.as_path()]).collect();
            retarget::check_output_is_not_an_input(&out, &inputs)?;
            retarget::check_output_is_new(&out, force)?;
            let rig = rig.load()?;
            let take = Animation::read(&animation, fps)?;
            let names: Vec<&str> = rig.shape_names().collect();
            let map = ChannelMap::by_name(take.channels(), &names);
            print!("{}", map.report);
            let policy = match policy {
                Policy::Clamp => WeightPolicy::Clamp,
                Policy::Reject => WeightPolicy::Reject,
            };
            let mapped = take
                .map_to_rig(&map, &rig, (0.0, 1.0), policy)
                .with_context(|| format!("mapping {}", animation.display()))?
                .with_rotations_of(&take)?;
            mapped.write(&out)?;
            println!("wrote {} frames to {}", mapped.frame_count(), out.display());
        }
        Command::Retarget {
            model,
            reenact,
            bpnet,
            animation,
            source,
            target,
            fps,
            out,
            preview,
            smooth,
            profile,
        } if model.is_some() || reenact.is_some() => {
            let bundle = model.as_deref().map(retarget::fit::Bundle::open).transpose()?;
            let models = match &bundle {
                Some(bundle) => bundle.models(),
                None => retarget::pipeline::TrainedModels {
                    reenact: reenact.context("--reenact")?,
                    target_bpnet: bpnet.context("--bpnet")?,
                    ..Default::default()
                },
            };
            let (reenact, bpnet) = (&models.reenact, &models.target_bpnet);
            let mut inputs = vec![animation.as_path(), reenact.as_path(), bpnet.as_path()];
            inputs.extend(profile.as_deref());
            inputs.extend(source.iter().chain(&target).filter_map(|s| s.path()));
            for written in [Some(&out), preview.as_ref()].into_iter().flatten() {
                retarget::check_output_is_not_an_input(written, &inputs)?;
                retarget::check_output_is_new(written, force)?;
            }
            preview.as_deref().map(retarget::preview_is_animated).transpose()?;
            let take = Animation::read(&animation, fps)?;
            let ((_, source), (target_spec, target)) = match &bundle {
                Some(bundle) => (
                    bundle.rig(retarget::fit::Role::Source, source.as_ref())?,
                    bundle.rig(retarget::fit::Role::Target, target.as_ref())?,
                ),
                None => {
                    let Some(source) = source else {
                        anyhow::bail!("retargeting through the networks needs --source")
                    };
                    let target = target.context("--target")?;
                    ((source.clone(), source.load()?), (target.clone(), target.load()?))
                }
            };
            let profile = profile.as_deref().map(blendshape::Profile::read).transpose()?;
            if let Some(p) = &profile {
                p.check_channels(&target.shape_names().collect::<Vec<_>>())?;
            }
            let names: Vec<&str> = source.shape_names().collect();
            let map = ChannelMap::by_name(take.channels(), &names);
            print!("{}", map.report);
            let on_source = take.map_to_rig(&map, &source, (0.0, 1.0), WeightPolicy::Clamp)?;
            let mut nets =
                retarget::pipeline::NetworkRetargeter::load(&source, &target, reenact, bpnet, None, None)?;
            nets.smoothing = smooth;
            let nodes = profile.as_ref().map(|p| p.nodes.clone()).unwrap_or_default();
            if let Some(p) = profile {
                nets.profile = p;
            }
            let result = nets.retarget(&on_source)?;
            if let Some(path) = &preview {
                if retarget::preview_is_animated(path)? {
                    let frames = retarget::write_take_animation(
                        &[(&source, &on_source), (&target, &result.animation)],
                        path,
                    )?;
                    println!("wrote {frames} frames to {} (source | target)", path.display());
                } else {
                    let frames = retarget::preview_frames(&result.animation, 8);
                    let renders = nets.render_target(&result.animation)?;
                    let rows: Vec<Vec<Vec<u8>>> = frames
                        .iter()
                        .map(|&f| {
                            vec![
                                result.source_images[f].clone(),
                                result.reenacted[f].clone(),
                                renders[f].clone(),
                            ]
                        })
                        .collect();
                    trainkit::write_grid(&rows, nets.reenactor.image_size(), path)?;
                }
            }
            let output = result.animation.with_rotations_of(&take)?;
            retarget::write_take(&output, &target_spec, &target, &nodes, &out)?;
            if let Some(rotations) = take.rotations() {
                println!("passed through {} head and eye rotation channels", rotations.channels().len());
            }
            println!(
                "wrote {} frames to {} ({:.0} frames/s through ReenactNet + BPNet, neutral-calibrated, smoothing {}){}",
                output.frame_count(),
                out.display(),
                result.frames_per_second,
                smooth,
                preview
                    .filter(|p| !retarget::preview_is_animated(p).unwrap_or(false))
                    .map(|p| format!(", preview {} (source | reenacted | target)", p.display()))
                    .unwrap_or_default()
            );
        }
        Command::Retarget { animation, source, target, fps, out, preview, profile, .. } => {
            let target = target.context("--target")?;
            let mut inputs = vec![animation.as_path()];
            inputs.extend(profile.as_deref());
            inputs.extend(source.iter().chain([&target]).filter_map(|s| s.path()));
            for written in [Some(&out), preview.as_ref()].into_iter().flatten() {
                retarget::check_output_is_not_an_input(written, &inputs)?;
                retarget::check_output_is_new(written, force)?;
            }
            preview.as_deref().map(retarget::preview_is_animated).transpose()?;
            let take = Animation::read(&animation, fps)?;
            let source = source.map(|s| s.load()).transpose()?;
            let target_spec = target.clone();
            let target = target.load()?;
            let profile = profile.as_deref().map(blendshape::Profile::read).transpose()?;
            if let Some(p) = &profile {
                p.check_channels(&target.shape_names().collect::<Vec<_>>())?;
            }
            let result = retarget::retarget_by_name(
                &take,
                source.as_ref(),
                &target,
                profile.as_ref(),
                preview.as_deref(),
            )?;
            print!("{}", result.report);
            let animation = result.animation;
            let nodes = profile.as_ref().map(|p| p.nodes.clone()).unwrap_or_default();
            retarget::write_take(&animation, &target_spec, &target, &nodes, &out)?;
            println!(
                "wrote {} frames to {} ({:.0} frames/s){}",
                animation.frame_count(),
                out.display(),
                result.frames_per_second,
                preview.map(|p| format!(", preview {}", p.display())).unwrap_or_default()
            );
        }
        Command::Export { rig, animation, fps, out, .. } if out.extension().is_some_and(|e| e == "glb") => {
            let inputs: Vec<&std::path::Path> = rig.path().into_iter().chain(animation.as_deref()).collect();
            retarget::check_output_is_not_an_input(&out, &inputs)?;
            retarget::check_output_is_new(&out, force)?;
            let loaded = rig.load()?;
            let take = match &animation {
                Some(path) => {
                    let take = Animation::read(path, fps)?;
                    let names: Vec<&str> = loaded.shape_names().collect();
                    let map = ChannelMap::by_name(take.channels(), &names);
                    Some(take.map_to_rig(&map, &loaded, (0.0, 1.0), WeightPolicy::Clamp)?)
                }
                None => None,
            };
            blendshape::gltf::write_glb(&loaded, take.as_ref(), &out)?;
            println!(
                "wrote {} ({} vertices, {} morph targets{})",
                out.display(),
                loaded.vertex_count(),
                loaded.shape_count(),
                take.map(|t| format!(", {} animated frames", t.frame_count())).unwrap_or_default()
            );
        }
        Command::Export { rig, animation, fps, every, out: destination } => {
            let Some(animation) = animation else {
                anyhow::bail!("exporting OBJ frames needs --animation (or --out FILE.glb to write the rig)")
            };
            let inputs: Vec<&std::path::Path> = rig.path().into_iter().chain([animation.as_path()]).collect();
            let staged = retarget::StagedFolder::begin(&destination, force, &inputs)?;
            let out = staged.path().to_path_buf();
            let rig = rig.load()?;
            let take = Animation::read(&animation, fps)?;
            let names: Vec<&str> = rig.shape_names().collect();
            let map = ChannelMap::by_name(take.channels(), &names);
            let mapped = take.map_to_rig(&map, &rig, (0.0, 1.0), WeightPolicy::Clamp)?;
            let mut written = 0;
            for f in (0..mapped.frame_count()).step_by(every.max(1)) {
                let path = out.join(format!("frame{f:05}.obj"));
                blendshape::obj::write_obj(
                    &path,
                    &rig.evaluate(mapped.frame(f))?,
                    rig.triangles(),
                    rig.uvs(),
                )?;
                written += 1;
            }
            staged.commit()?;
            println!("wrote {written} OBJ files to {}", destination.display());
        }
    }
    Ok(())
}
