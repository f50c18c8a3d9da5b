//! Typed errors. Every error that comes from a file names the file and, where there is one, the
//! 1-based line; errors about weights name the channel.

use std::path::PathBuf;

/// Where in which file something went wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// The file at fault.
    pub path: PathBuf,
    /// 1-based line number, when the fault is on one line.
    pub line: Option<usize>,
}

impl Location {
    pub(crate) fn file(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into(), line: None }
    }
    pub(crate) fn line(path: impl Into<PathBuf>, line: usize) -> Self {
        Self { path: path.into(), line: Some(line) }
    }
    /// Where in TOML `text` (read from `path`) the parse error `e` is.
    pub(crate) fn of_toml_error(path: &std::path::Path, text: &str, e: &toml::de::Error) -> Self {
        let line = e
            .span()
            .map(|s| text.as_bytes()[..s.start.min(text.len())].iter().filter(|&&b| b == b'\n').count() + 1);
        Self { path: path.to_path_buf(), line }
    }
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{}", self.path.display(), line),
            None => write!(f, "{}", self.path.display()),
        }
    }
}

/// Errors from reading rigs (OBJ sets, MakeHuman targets, manifests).
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{at}: cannot read")]
    Io {
        at: Location,
        #[source]
        source: std::io::Error,
    },
    #[error("{at}: {message}")]
    Parse { at: Location, message: String },
    #[error("{at}: non-finite value ({value}) in {what}")]
    NonFinite { at: Location, what: &'static str, value: f32 },
    #[error("{at}: vertex index {index} is out of range (the mesh has {count} vertices)")]
    IndexOutOfRange { at: Location, index: i64, count: usize },
    #[error("{at}: has {found} vertices but the neutral {neutral} has {expected}")]
    VertexCountMismatch { at: Location, neutral: PathBuf, found: usize, expected: usize },
    #[error("{at}: faces differ from the neutral {neutral} (first difference at face {face})")]
    TopologyMismatch { at: Location, neutral: PathBuf, face: usize },
    #[error("{at}: shape `{shape}` moves no vertex{region} (set `empty_shapes = \"drop\"` in the manifest to skip such shapes)")]
    EmptyShape { at: Location, shape: String, region: &'static str },
    #[error("{at}: duplicate shape name `{name}`")]
    DuplicateShape { at: Location, name: String },
    #[error("{at}: no shape files match (dir {dir})")]
    NoShapes { at: Location, dir: PathBuf },
    #[error("{at}: the region keeps no triangle")]
    EmptyRegion { at: Location },
    #[error("{at}: invalid manifest: {message}")]
    Manifest { at: Location, message: String },
    #[error("{at}: glTF: {message}")]
    Gltf { at: Location, message: String },
    #[error(transparent)]
    Rig(#[from] RigError),
}

/// Errors from building or evaluating a [`crate::Rig`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    #[error("rig has no vertices")]
    NoVertices,
    #[error("triangle {triangle} refers to vertex {index}, but the rig has {count} vertices")]
    TriangleIndex { triangle: usize, index: u32, count: usize },
    #[error("shape `{shape}`: {message}")]
    Shape { shape: String, message: String },
    #[error("duplicate shape name `{0}`")]
    DuplicateShape(String),
    #[error("non-finite neutral position at vertex {0}")]
    NonFiniteNeutral(usize),
    #[error("expected {expected} {what}, got {found}")]
    Length { what: &'static str, expected: usize, found: usize },
    #[error("weight for shape `{shape}` is not finite ({value})")]
    NonFiniteWeight { shape: String, value: f32 },
    #[error("weight for shape `{shape}` is {value}, outside [{min}, {max}]")]
    WeightOutOfRange { shape: String, value: f32, min: f32, max: f32 },
    #[error("the region keeps no triangle")]
    EmptyRegion,
    #[error("uv data: {0}")]
    Uv(String),
}

/// Errors from reading or writing animations.
#[derive(Debug, thiserror::Error)]
pub enum AnimationError {
    #[error("{at}: cannot read or write")]
    Io {
        at: Location,
        #[source]
        source: std::io::Error,
    },
    #[error("{at}: {message}")]
    Parse { at: Location, message: String },
    #[error("{at}: row has {found} fields, the header has {expected}")]
    RowWidth { at: Location, found: usize, expected: usize },
    #[error("{at}: channel `{channel}`: cannot parse `{text}` as a number")]
    BadNumber { at: Location, channel: String, text: String },
    #[error("{at}: channel `{channel}`: value is not finite ({value})")]
    NonFinite { at: Location, channel: String, value: f32 },
    #[error("{at}: channel `{channel}`: value {value} outside [{min}, {max}]")]
    OutOfRange { at: Location, channel: String, value: f32, min: f32, max: f32 },
    #[error("{at}: duplicate channel `{channel}`")]
    DuplicateChannel { at: Location, channel: String },
    #[error("invalid animation: {0}")]
    Invalid(String),
}
