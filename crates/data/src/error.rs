//! The data layer's one error type. Every variant names the file, and where it applies the field
//! (dataset, column or key) and the frame, so a user can find the bad input without a debugger.

use std::path::PathBuf;

/// Errors from reading, writing, converting and loading datasets.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: invalid JSON: {message}")]
    Json { path: PathBuf, message: String },
    #[error("{path}: invalid TOML: {message}")]
    Toml { path: PathBuf, message: String },
    #[error("{path}: parquet: {message}")]
    Parquet { path: PathBuf, message: String },
    #[error("{path}: HDF5 dataset `{field}`: {message}")]
    Hdf5 {
        path: PathBuf,
        field: String,
        message: String,
    },
    #[error("{path}: video: {message}")]
    Video { path: PathBuf, message: String },
    #[error("{path}: missing field `{field}`")]
    MissingField { path: PathBuf, field: String },
    #[error("{path}: field `{field}`: expected {expected}, got {got}")]
    BadShape {
        path: PathBuf,
        field: String,
        expected: String,
        got: String,
    },
    #[error("{path}: field `{field}`, frame {frame}: non-finite value")]
    NonFinite {
        path: PathBuf,
        field: String,
        frame: usize,
    },
    #[error("{path}: field `{field}`, frame {frame}: {message}")]
    BadPose {
        path: PathBuf,
        field: String,
        frame: usize,
        message: String,
    },
    #[error("{path}: frame count mismatch: `{field}` has {got} frames, `{reference}` has {expected}")]
    FrameCountMismatch {
        path: PathBuf,
        field: String,
        reference: String,
        expected: usize,
        got: usize,
    },
    #[error("{path}: field `{field}`, frame {frame}: image: {message}")]
    Image {
        path: PathBuf,
        field: String,
        frame: usize,
        message: String,
    },
    #[error("{path}: episode {episode} out of range ({count} episodes)")]
    NoSuchEpisode {
        path: PathBuf,
        episode: usize,
        count: usize,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{what}: {message}")]
    Invalid { what: String, message: String },
    #[error("{path}: {source}")]
    Action {
        path: PathBuf,
        #[source]
        source: bridgevla_actions::ActionError,
    },
}

/// Result with [`DataError`].
pub type Result<T, E = DataError> = std::result::Result<T, E>;

impl DataError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.into(),
            source,
        }
    }

    /// A format problem in `path` that no more specific variant covers.
    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        DataError::Format {
            path: path.into(),
            message: message.into(),
        }
    }

    /// A parquet or arrow failure while reading or writing `path`.
    pub fn parquet(path: impl Into<PathBuf>, err: impl std::fmt::Display) -> Self {
        DataError::Parquet {
            path: path.into(),
            message: err.to_string(),
        }
    }

    /// The file the error is about, when it has one (the loader reports skipped episodes by file).
    pub fn path(&self) -> Option<&std::path::Path> {
        match self {
            DataError::Io { path, .. }
            | DataError::Json { path, .. }
            | DataError::Toml { path, .. }
            | DataError::Parquet { path, .. }
            | DataError::Hdf5 { path, .. }
            | DataError::Video { path, .. }
            | DataError::MissingField { path, .. }
            | DataError::BadShape { path, .. }
            | DataError::NonFinite { path, .. }
            | DataError::BadPose { path, .. }
            | DataError::FrameCountMismatch { path, .. }
            | DataError::Image { path, .. }
            | DataError::NoSuchEpisode { path, .. }
            | DataError::Format { path, .. }
            | DataError::Action { path, .. } => Some(path),
            DataError::Invalid { .. } => None,
        }
    }
}

/// A pose the action library rejected, at `field`/`frame` of `path`.
pub fn pose_error(
    path: &std::path::Path,
    field: &str,
    frame: usize,
    err: bridgevla_actions::PoseError,
) -> DataError {
    match err {
        bridgevla_actions::PoseError::NonFinite => DataError::NonFinite {
            path: path.into(),
            field: field.into(),
            frame,
        },
        other => DataError::BadPose {
            path: path.into(),
            field: field.into(),
            frame,
            message: other.to_string(),
        },
    }
}
