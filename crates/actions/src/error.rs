//! Errors of the action library. Each variant names the operation or field and carries the bad value,
//! so that a reader can add the file name on top and a user can act on the message.

use thiserror::Error;

/// Everything that can go wrong when turning poses into actions and back.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ActionError {
    /// A pose value is NaN or infinite.
    #[error("{field}: non-finite value at frame {frame}")]
    NonFinite { field: String, frame: usize },
    /// A rotation is further than the tolerance from orthonormal (or is a reflection).
    #[error(
        "{field}: rotation at frame {frame} is not orthonormal (max |RᵀR − I| = {deviation:.3e}, det = {det:.4}, tolerance {tolerance:.0e})"
    )]
    NotOrthonormal {
        field: String,
        frame: usize,
        deviation: f64,
        det: f64,
        tolerance: f64,
    },
    /// A quaternion's norm is too far from one to be a rotation written with rounding error.
    #[error("{field}: quaternion at frame {frame} has norm {norm:.6}, expected 1 within {tolerance:.0e}")]
    NotUnitQuaternion {
        field: String,
        frame: usize,
        norm: f64,
        tolerance: f64,
    },
    /// A 4×4 pose whose last row is not `[0, 0, 0, 1]`.
    #[error("{field}: frame {frame} is not a rigid transform (last row {row:?}, expected [0, 0, 0, 1])")]
    NotRigid {
        field: String,
        frame: usize,
        row: [f64; 4],
    },
    /// A buffer of the wrong length or shape.
    #[error("{op}: expected {expected}, got {got}")]
    ShapeMismatch {
        op: String,
        expected: String,
        got: String,
    },
    /// The chunk horizon k must be at least one step.
    #[error("horizon must be at least 1, got 0")]
    ZeroHorizon,
    /// An episode with no frames.
    #[error("episode has no frames")]
    EmptyEpisode,
    /// A frame index past the episode's end.
    #[error("frame {frame} is out of range for an episode of {len} frames")]
    FrameOutOfRange { frame: usize, len: usize },
    /// A component name that is none of `wrist3d`, `eef6d`, `gripper`.
    #[error("unknown action component {0:?} (expected wrist3d, eef6d or gripper)")]
    UnknownComponent(String),
    /// Statistics asked for a component they do not hold, or of the wrong dimension.
    #[error("normalization statistics: {0}")]
    Stats(String),
    /// Timestamps that do not increase, or a resampling rate that is not positive.
    #[error("resample: {0}")]
    Resample(String),
    /// `norm_stats.json` that could not be read or written.
    #[error("{path}: {message}")]
    StatsFile { path: String, message: String },
}

pub type Result<T, E = ActionError> = std::result::Result<T, E>;
