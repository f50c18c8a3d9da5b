//! [`Error`]: what can go wrong in this crate, by kind, with the lower crates' errors kept whole.
//!
//! Every message names what is at fault (the file, the checkpoint, the channel, the setting).
//! Context added on the way up ([`ResultExt::context`]) is an [`Error::Context`] whose
//! [`std::error::Error::source`] is the cause, so `anyhow`'s `{:#}` (or any chain printer)
//! shows the whole story, one cause per step.

use std::path::{Path, PathBuf};

/// This crate's result.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of the retargeting pipeline.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file's content is not what it should be: a dataset, a checkpoint, a bundle, a take, a
    /// rig that does not fit (the message names the file and what is wrong).
    #[error("{0}")]
    Input(String),
    /// Settings that cannot work (sizes, counts, options that exclude each other).
    #[error("{0}")]
    Settings(String),
    /// Networks or a bundle used with rigs, or rendering in a view, they were not trained for;
    /// the message names both sides.
    #[error("{0}")]
    Mismatch(String),
    /// An output that is an input, or that cannot be written where it was asked for.
    #[error("{0}")]
    Output(String),
    /// An output that exists and was not asked to be replaced (the message names it).
    #[error("{0}")]
    Exists(String),
    /// A long run stopped on request (Ctrl-C); what is on disk resumes.
    #[error("{0}")]
    Stopped(String),
    /// Reading or writing a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// An operating-system error whose file the surrounding [`Error::Context`] names.
    #[error(transparent)]
    System(#[from] std::io::Error),
    /// A rig, shape or animation file could not be read.
    #[error(transparent)]
    Load(#[from] blendshape::LoadError),
    /// A rig evaluated with bad weights, or rigs that do not fit together.
    #[error(transparent)]
    Rig(#[from] blendshape::RigError),
    /// An animation that is inconsistent or does not fit its rig.
    #[error(transparent)]
    Animation(#[from] blendshape::AnimationError),
    /// A render with bad inputs, or an image that could not be written.
    #[error(transparent)]
    Render(#[from] raster::RenderError),
    /// Training, a checkpoint or a network.
    #[error(transparent)]
    Train(#[from] trainkit::TrainError),
    /// An image metric on bad images.
    #[error(transparent)]
    Metric(#[from] metrics::MetricError),
    /// JSON that does not read as what it should be (or, rarely, a value that cannot be
    /// written as JSON): serde's message names the line and column.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// What was being done when the cause (its source) happened.
    #[error("{context}")]
    Context {
        /// What was being done.
        context: String,
        /// The cause.
        #[source]
        source: Box<Error>,
    },
}

/// What kind of failure an [`Error`] is, seen through any [`Error::Context`] around it
/// ([`Error::kind`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ErrorKind {
    /// [`Error::Input`].
    Input,
    /// [`Error::Settings`].
    Settings,
    /// [`Error::Mismatch`].
    Mismatch,
    /// [`Error::Output`].
    Output,
    /// [`Error::Exists`].
    Exists,
    /// [`Error::Stopped`].
    Stopped,
    /// [`Error::Io`] and [`Error::System`].
    Io,
    /// [`Error::Load`].
    Load,
    /// [`Error::Rig`].
    Rig,
    /// [`Error::Animation`].
    Animation,
    /// [`Error::Render`].
    Render,
    /// [`Error::Train`].
    Train,
    /// [`Error::Metric`].
    Metric,
    /// [`Error::Json`].
    Json,
}

impl Error {
    /// The kind of the innermost cause: what went wrong, whatever context was added on the way
    /// up (a caller matches on this, not on the outer [`Error::Context`]).
    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::Context { source, .. } => source.kind(),
            Error::Input(_) => ErrorKind::Input,
            Error::Settings(_) => ErrorKind::Settings,
            Error::Mismatch(_) => ErrorKind::Mismatch,
            Error::Output(_) => ErrorKind::Output,
            Error::Exists(_) => ErrorKind::Exists,
            Error::Stopped(_) => ErrorKind::Stopped,
            Error::Io { .. } | Error::System(_) => ErrorKind::Io,
            Error::Load(_) => ErrorKind::Load,
            Error::Rig(_) => ErrorKind::Rig,
            Error::Animation(_) => ErrorKind::Animation,
            Error::Render(_) => ErrorKind::Render,
            Error::Train(_) => ErrorKind::Train,
            Error::Metric(_) => ErrorKind::Metric,
            Error::Json(_) => ErrorKind::Json,
        }
    }

    /// An I/O error on `path`, for `map_err`.
    pub fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
        move |source| Error::Io { path: path.to_path_buf(), source }
    }

    /// The message and every cause, joined by `: ` (what `anyhow` prints with `{:#}`).
    pub fn chain(&self) -> String {
        let mut text = self.to_string();
        let mut cause = std::error::Error::source(self);
        while let Some(e) = cause {
            text.push_str(": ");
            text.push_str(&e.to_string());
            cause = e.source();
        }
        text
    }
}

/// Context on the way up: `.context("loading x")` wraps an error as [`Error::Context`].
pub trait ResultExt<T> {
    /// Wraps the error with `context`.
    fn context(self, context: impl Into<String>) -> Result<T>;
    /// Wraps the error with the context `f` makes (only on error).
    fn with_context<S: Into<String>>(self, f: impl FnOnce() -> S) -> Result<T>;
}

impl<T, E: Into<Error>> ResultExt<T> for std::result::Result<T, E> {
    fn context(self, context: impl Into<String>) -> Result<T> {
        self.map_err(|e| Error::Context { context: context.into(), source: Box::new(e.into()) })
    }
    fn with_context<S: Into<String>>(self, f: impl FnOnce() -> S) -> Result<T> {
        self.map_err(|e| Error::Context { context: f().into(), source: Box::new(e.into()) })
    }
}

/// `return Err(Error::KIND(format!(…)))`; the kind defaults to [`Error::Input`].
macro_rules! fail {
    (Settings, $($arg:tt)+) => { return Err($crate::Error::Settings(format!($($arg)+))) };
    (Mismatch, $($arg:tt)+) => { return Err($crate::Error::Mismatch(format!($($arg)+))) };
    (Output, $($arg:tt)+) => { return Err($crate::Error::Output(format!($($arg)+))) };
    (Exists, $($arg:tt)+) => { return Err($crate::Error::Exists(format!($($arg)+))) };
    (Stopped, $($arg:tt)+) => { return Err($crate::Error::Stopped(format!($($arg)+))) };
    ($($arg:tt)+) => { return Err($crate::Error::Input(format!($($arg)+))) };
}
pub(crate) use fail;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn context_keeps_the_cause_as_its_source() {
        let inner: Result<()> = Err(Error::Input("weights.f32 is short".into()));
        let err = inner.context("dataset out/data").unwrap_err();
        assert_eq!(err.to_string(), "dataset out/data");
        assert_eq!(err.chain(), "dataset out/data: weights.f32 is short");
        assert!(matches!(err, Error::Context { ref source, .. } if matches!(**source, Error::Input(_))));
        assert_eq!(err.kind(), ErrorKind::Input);
        let deep: Result<()> = Err(Error::Mismatch("trained on another rig".into()));
        let deep = deep.context("loading the bundle").context("retargeting").unwrap_err();
        assert_eq!(deep.kind(), ErrorKind::Mismatch, "the kind is the innermost cause's");
        let io = std::fs::read("/no/such/file").map_err(Error::io(Path::new("/no/such/file"))).unwrap_err();
        assert!(io.to_string().starts_with("/no/such/file: "), "{io}");
    }
}
