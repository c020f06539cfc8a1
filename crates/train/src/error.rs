//! Training errors: each names the file, key or step it is about.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::checkpoint::CheckpointError;
use crate::distributed::DistError;

#[derive(Debug, Error)]
pub enum TrainError {
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("recipe {}: {message}", path.display())]
    Recipe { path: PathBuf, message: String },
    #[error("{0}")]
    Config(String),
    #[error("checkpoint {}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    /// A checkpoint file that does not match the folder's manifest (the error names the file). Not a
    /// `source`: the message already says it all, and `{:#}` would print it twice.
    #[error("checkpoint {0}")]
    Verify(CheckpointError),
    #[error(
        "{count} steps had a non-finite loss or gradient (the last at step {step}); stopping (max_nonfinite = {max})"
    )]
    NonFinite { step: u64, count: u64, max: u64 },
    #[error(transparent)]
    Data(#[from] bridgevla_data::DataError),
    #[error(transparent)]
    Model(#[from] bridgevla_model::ModelError),
    #[error(transparent)]
    Actions(#[from] bridgevla_actions::ActionError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Dist(#[from] DistError),
}

impl From<CheckpointError> for TrainError {
    fn from(e: CheckpointError) -> Self {
        TrainError::Verify(e)
    }
}

impl TrainError {
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        TrainError::Io {
            path: path.to_path_buf(),
            error,
        }
    }
}

pub type Result<T, E = TrainError> = std::result::Result<T, E>;
