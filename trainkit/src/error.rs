use std::path::PathBuf;

/// Why training, a checkpoint or a data read failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file at fault.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint file is truncated, has a bad checksum or cannot be decoded.
    #[error("{}: not a usable checkpoint: {reason}", path.display())]
    CorruptCheckpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint was written for another network or configuration.
    #[error("{}: checkpoint does not fit this run: {differences}", path.display())]
    Mismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// Each differing setting as `name: checkpoint X, this run Y`.
        differences: String,
    },
    /// The loss became NaN or infinite; the parameters were not updated with it.
    #[error(
        "loss {name} became {value} at step {step}; training stopped without applying that step{}",
        match last_checkpoint { Some(p) => format!(", the last good checkpoint is {}", p.display()), None => String::new() }
    )]
    NonFinite {
        /// The step whose loss was not finite.
        step: u64,
        /// Which loss term.
        name: String,
        /// Its value.
        value: f64,
        /// The newest checkpoint on disk, if any.
        last_checkpoint: Option<PathBuf>,
    },
    /// Training was stopped on request; a checkpoint was written first.
    #[error("interrupted at step {step} of {total}; checkpoint {} written, run again with resume to continue", checkpoint.display())]
    Interrupted {
        /// Steps completed.
        step: u64,
        /// Steps planned.
        total: u64,
        /// The checkpoint holding them.
        checkpoint: PathBuf,
    },
    /// The training data is unusable (empty, wrong size, unreadable record).
    #[error("training data: {0}")]
    Data(String),
    /// A setting is out of range.
    #[error("invalid setting: {0}")]
    Config(String),
}

impl TrainError {
    /// An [`TrainError::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| TrainError::Io { path, source }
    }
}
