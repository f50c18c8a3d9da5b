//! The training loop every network shares: resume, checkpoints, loss log and curve, samples,
//! progress, NaN guard, interruption.

use crate::checkpoint::{Checkpoint, CheckpointMeta};
use crate::log::LossLog;
use crate::TrainError;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// A network with its optimizer and data, advanced one step at a time by [`train`].
pub trait Trainable {
    /// Network name stored in checkpoints (`reenactnet`, `bpnet`).
    fn kind(&self) -> &'static str;
    /// Everything a checkpoint must agree with to be resumed or loaded.
    fn config(&self) -> serde_json::Value;
    /// Loss columns; the first is the optimised total.
    fn loss_names(&self) -> Vec<String>;
    /// Images consumed per step (for images/s).
    fn images_per_step(&self) -> usize;
    /// Runs step `step` (0-based): loss, backward, optimizer update, and returns the losses.
    /// Must call [`check_finite`] before updating, so a NaN step leaves the parameters alone.
    fn train_step(&mut self, step: u64) -> Result<Vec<f64>, TrainError>;
    /// The model and optimizer records.
    fn save_state(&self) -> Result<(Vec<u8>, Vec<u8>), TrainError>;
    /// Restores what [`Trainable::save_state`] returned; `path` names the file in errors.
    fn load_state(&mut self, model: &[u8], optimizer: &[u8], path: &Path) -> Result<(), TrainError>;
    /// Writes a PNG of what the network currently does.
    fn write_samples(&mut self, step: u64, path: &Path) -> Result<(), TrainError>;
    /// A checkpoint's stored [`Trainable::config`] as this build would write it, before it is
    /// compared with this run's: settings added since the checkpoint was written read as their
    /// defaults (see [`upgrade_train_config`]), so a run from an older build resumes. The
    /// default returns it unchanged.
    fn upgrade_config(&self, stored: serde_json::Value) -> serde_json::Value {
        stored
    }
}

/// `stored` with its `train` entry read as a `T` and written back: fields `T` gained since
/// (`#[serde(default)]`) appear with their defaults. Left as it is when `train` does not parse,
/// so the comparison then names what differs.
pub fn upgrade_train_config<T: serde::Serialize + serde::de::DeserializeOwned>(
    mut stored: serde_json::Value,
) -> serde_json::Value {
    let upgraded = stored
        .get("train")
        .and_then(|train| serde_json::from_value::<T>(train.clone()).ok())
        .and_then(|config| serde_json::to_value(config).ok());
    if let Some(train) = upgraded {
        stored["train"] = train;
    }
    stored
}

/// Errors with [`TrainError::NonFinite`] if any loss is NaN or infinite.
pub fn check_finite(step: u64, names: &[String], losses: &[f64]) -> Result<(), TrainError> {
    match losses.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(TrainError::NonFinite {
            step,
            name: names.get(i).cloned().unwrap_or_default(),
            value: losses[i],
            last_checkpoint: None,
        }),
        None => Ok(()),
    }
}

/// How to run [`train`].
#[derive(Debug, Clone)]
pub struct LoopOptions {
    /// Output folder: `checkpoint.ckpt`, `loss.csv`, `loss.png`, `samples/`.
    pub dir: PathBuf,
    /// Total optimizer steps of the run (a resumed run counts the steps already done).
    pub steps: u64,
    /// Write a checkpoint every this many steps (and always at the end); 0 = only at the end.
    pub checkpoint_every: u64,
    /// Write a sample strip every this many steps (and at the end); 0 = only at the end.
    pub sample_every: u64,
    /// Continue from `dir/checkpoint.ckpt` if it exists; without it an existing checkpoint is an
    /// error (nothing is overwritten).
    pub resume: bool,
    /// Where to report the steps done (none: silent).
    pub progress: crate::ProgressSink,
    /// Set to stop after the current step; a checkpoint is written first.
    pub stop: Option<Arc<AtomicBool>>,
    /// Title of the loss curve.
    pub title: String,
}

impl LoopOptions {
    /// Defaults for `dir`: checkpoints and samples every 500 steps, no resume, no bar.
    pub fn new(dir: impl Into<PathBuf>, steps: u64) -> Self {
        Self {
            dir: dir.into(),
            steps,
            checkpoint_every: 500,
            sample_every: 500,
            resume: false,
            progress: None,
            stop: None,
            title: "loss".into(),
        }
    }

    /// The checkpoint file.
    pub fn checkpoint_path(&self) -> PathBuf {
        self.dir.join("checkpoint.ckpt")
    }
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// The step this run started from (0, or the resumed checkpoint's).
    pub start_step: u64,
    /// Steps completed in total.
    pub steps: u64,
    /// Losses of the first step run in this invocation (`None` if none ran).
    pub first_losses: Option<Vec<f64>>,
    /// Losses of the last completed step.
    pub last_losses: Vec<f64>,
    /// Training throughput of this invocation.
    pub images_per_second: f64,
    /// The final checkpoint.
    pub checkpoint: PathBuf,
}

/// Runs `trainable` to `options.steps` steps.
pub fn train(trainable: &mut impl Trainable, options: &LoopOptions) -> Result<TrainSummary, TrainError> {
    std::fs::create_dir_all(&options.dir).map_err(TrainError::io(&options.dir))?;
    let ckpt_path = options.checkpoint_path();
    // A run killed while writing its checkpoint left the temporary copy beside it.
    atomicfile::remove_stale(&ckpt_path).map_err(TrainError::io(&ckpt_path))?;
    let names = trainable.loss_names();
    let config = trainable.config();
    let mut start = 0;
    let mut last_losses = Vec::new();
    if ckpt_path.exists() {
        if !options.resume {
            return Err(TrainError::Config(format!(
                "{} exists: resume it, or train into another folder",
                ckpt_path.display()
            )));
        }
        let mut ckpt = Checkpoint::read(&ckpt_path)?;
        ckpt.meta.config = trainable.upgrade_config(ckpt.meta.config);
        ckpt.check(trainable.kind(), &config, &ckpt_path)?;
        trainable.load_state(&ckpt.model, &ckpt.optimizer, &ckpt_path)?;
        start = ckpt.meta.step;
        last_losses = ckpt.meta.last_losses;
    }
    let mut log = LossLog::open(&options.dir.join("loss.csv"), &names, start)?;
    let samples = options.dir.join("samples");
    let mut have_checkpoint = start > 0;
    let bar = crate::Reporter::start(&options.progress, &options.title, options.steps, start);
    let started = Instant::now();
    let mut first_losses = None;
    for step in start..options.steps {
        if options.stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed)) {
            if step > start || !have_checkpoint {
                write_checkpoint(trainable, &config, step, &last_losses, &ckpt_path, &mut log)?;
            }
            return Err(TrainError::Interrupted { step, total: options.steps, checkpoint: ckpt_path });
        }
        let losses = trainable.train_step(step).map_err(|e| match e {
            TrainError::NonFinite { step, name, value, .. } => TrainError::NonFinite {
                step,
                name,
                value,
                last_checkpoint: have_checkpoint.then(|| ckpt_path.clone()),
            },
            other => other,
        })?;
        log.push(step + 1, &losses)?;
        if first_losses.is_none() {
            first_losses = Some(losses.clone());
        }
        last_losses = losses;
        let done = step + 1;
        let rate =
            (done - start) as f64 * trainable.images_per_step() as f64 / started.elapsed().as_secs_f64();
        bar.update(done, &format!("{} {:.5} · {rate:.0} img/s", names[0], last_losses[0]));
        let last = done == options.steps;
        if last || (options.checkpoint_every > 0 && done % options.checkpoint_every == 0) {
            write_checkpoint(trainable, &config, done, &last_losses, &ckpt_path, &mut log)?;
            log.plot(&options.title, &options.dir.join("loss.png"))?;
            have_checkpoint = true;
        }
        if last || (options.sample_every > 0 && done % options.sample_every == 0) {
            trainable.write_samples(done, &samples.join(format!("step-{done:07}.png")))?;
        }
    }
    drop(bar);
    if start == options.steps && !ckpt_path.exists() {
        // Zero steps asked of a fresh run: still leave a loadable checkpoint.
        write_checkpoint(trainable, &config, 0, &last_losses, &ckpt_path, &mut log)?;
    }
    let ran = options.steps.saturating_sub(start);
    Ok(TrainSummary {
        start_step: start,
        steps: options.steps.max(start),
        first_losses,
        last_losses,
        images_per_second: ran as f64 * trainable.images_per_step() as f64
            / started.elapsed().as_secs_f64().max(1e-9),
        checkpoint: ckpt_path,
    })
}

fn write_checkpoint(
    trainable: &mut impl Trainable,
    config: &serde_json::Value,
    step: u64,
    losses: &[f64],
    path: &Path,
    log: &mut LossLog,
) -> Result<(), TrainError> {
    let (model, optimizer) = trainable.save_state()?;
    // The log is flushed first: after a crash it may run ahead of the checkpoint (resume trims
    // it), never behind.
    log.sync()?;
    Checkpoint {
        meta: CheckpointMeta {
            kind: trainable.kind().into(),
            config: config.clone(),
            step,
            last_losses: losses.to_vec(),
        },
        model,
        optimizer,
    }
    .write(path)
}
