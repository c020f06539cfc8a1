//! Typed errors of the model crate. Every variant names the file, field, weight or op at fault.

use std::path::PathBuf;

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, ModelError>;

/// What can go wrong while loading or running a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    // The cause is part of the message and deliberately not a source: `{:#}` would print it twice.
    #[error("reading {path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error("parsing {path}: {error}")]
    Json { path: PathBuf, error: serde_json::Error },
    #[error("{path}: unknown model_type {found:?} (expected \"qwen2_5_vl\")")]
    UnknownModelType { path: PathBuf, found: String },
    #[error("{path}: invalid field `{field}`: {reason}")]
    InvalidConfig {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error(
        "{folder}: no safetensors weights found (looked for model.safetensors.index.json, model.safetensors, *.safetensors)"
    )]
    NoWeights { folder: PathBuf },
    #[error("{folder}: missing weight `{name}`")]
    MissingWeight { folder: PathBuf, name: String },
    #[error("{folder}: weight `{name}` has shape {got:?}, expected {expected:?}")]
    WeightShape {
        folder: PathBuf,
        name: String,
        expected: Vec<usize>,
        got: Vec<usize>,
    },
    #[error("{folder}: {} weight(s) the model does not use, e.g. `{}`", .names.len(), .names.first().map(String::as_str).unwrap_or(""))]
    UnusedWeights { folder: PathBuf, names: Vec<String> },
    #[error("image {path}: {reason}")]
    Image { path: PathBuf, reason: String },
    #[error("tokenizer {path}: {reason}")]
    Tokenizer { path: PathBuf, reason: String },
    #[error("chat template from {path}: {reason}")]
    Template { path: PathBuf, reason: String },
    #[error("{op}: expected {expected}, got {got}")]
    Shape {
        op: &'static str,
        expected: String,
        got: String,
    },
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
