//! Typed errors of the simulation crate: each names the operation and the offending value (a task name,
//! a body name, a file path), so the CLI can print one useful line.

use std::path::PathBuf;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum SimError {
    #[error("MuJoCo could not compile the generated scene: {message}")]
    Compile { message: String },
    #[error("scene has no {kind} named `{name}`")]
    MissingName { kind: &'static str, name: String },
    #[error("offscreen renderer: {message}")]
    Render { message: String },
    #[error("unknown task `{name}` (known: {known})")]
    UnknownTask { name: String, known: String },
    #[error("unknown embodiment `{name}` (expected robot, human_lab or human_wild)")]
    UnknownEmbodiment { name: String },
    #[error("policy returned a chunk of shape {got}, expected {expected}")]
    ChunkShape { expected: String, got: String },
    #[error("policy failed: {message}")]
    Policy { message: String },
    #[error("{op}: {message}")]
    Invalid { op: &'static str, message: String },
    #[error("I/O on {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{what} not found at {path}: run {script} to fetch them (or point {env} at an unpacked copy)")]
    MissingAssets {
        what: &'static str,
        path: PathBuf,
        script: &'static str,
        env: &'static str,
    },
    #[error("writing {path}: {message}")]
    Write { path: PathBuf, message: String },
}

pub type Result<T, E = SimError> = std::result::Result<T, E>;

impl SimError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> SimError {
        let path = path.into();
        move |source| SimError::Io { path, source }
    }
}
