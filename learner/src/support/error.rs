//! Error types of the learner library (cold path: file formats, CLI input).
use std::path::PathBuf;

/// Errors from reading or validating a calibration, sketch, dataset or
/// play-data file, and from the model code.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file did not parse.
    #[error("{path}: bad JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse error.
        #[source]
        source: serde_json::Error,
    },
    /// The calibration file is inconsistent.
    #[error("calibration: {0}")]
    Calibration(String),
    /// A user sketch (JSON or PNG) was refused.
    #[error("sketch refused: {0}")]
    Sketch(String),
    /// A PNG file could not be decoded or encoded.
    #[error("{path}: PNG: {msg}")]
    Png {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        msg: String,
    },
    /// A play-data recording was refused.
    #[error("play data {path}: {msg}")]
    PlayData {
        /// The file.
        path: PathBuf,
        /// What went wrong (with the line where known).
        msg: String,
    },
    /// A dataset file is missing a tensor or has the wrong shape.
    #[error("dataset {path}: {msg}")]
    Dataset {
        /// The dataset folder.
        path: PathBuf,
        /// What went wrong.
        msg: String,
    },
    /// A checkpoint could not be resumed.
    #[error("checkpoint {path}: {msg}")]
    Checkpoint {
        /// The checkpoint folder.
        path: PathBuf,
        /// What went wrong.
        msg: String,
    },
    /// An invalid argument or configuration value.
    #[error("invalid {field}: {msg}")]
    Invalid {
        /// The offending field.
        field: &'static str,
        /// Why.
        msg: String,
    },
    /// A plot could not be drawn.
    #[error("plot {path}: {msg}")]
    Plot {
        /// The PNG file.
        path: PathBuf,
        /// What went wrong.
        msg: String,
    },
    /// Options or input refused, with the reason (naming the flag where
    /// there is one).
    #[error("{0}")]
    Refused(String),
    /// A file that does not follow its format (`learner/FORMATS.md`): what
    /// is wrong, naming the file.
    #[error("{0}")]
    Format(String),
    /// A fused kernel's inputs did not fit together (`s2s-kernels`).
    #[error(transparent)]
    Kernel(#[from] s2s_kernels::ShapeError),
    /// An error from libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, LearnerError>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> LearnerError {
    let path = path.into();
    move |source| LearnerError::Io { path, source }
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|source| LearnerError::Json {
        path: path.to_path_buf(),
        source,
    })
}

pub(crate) fn write_json<T: serde::Serialize>(path: &std::path::Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|source| LearnerError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text).map_err(io_err(path))
}

/// Writes `text` to `path` through a temporary file and a rename, so a
/// reader never sees a half-written file.
pub(crate) fn write_atomic(path: &std::path::Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("json.part");
    std::fs::write(&tmp, text).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}
