//! # bridgevla-actions
//!
//! The action representation of the paper, with no model or file format in sight: poses in, action chunks
//! out, and back again for execution.
//!
//! Brief overview:
//! - [`Pose`] — an SE(3) element over nalgebra, validated from matrices or `xyz + quaternion (x, y, z, w)`.
//! - [`PoseTrack`] — one episode's head-camera `T_wc[t]`, wrist `W_l[t]`, `W_r[t]`, gripper and validity.
//! - [`Component`] — `wrist3d` (the bridging action, k×6), `eef6d` (k×12), `gripper` (k×2);
//!   [`extract_chunk`] builds them for frame t with hold-last padding and `is_pad` (SPEC §2–§3).
//! - [`SourceKind`] and [`Supervision`] — which components each kind of data supervises (paper Table 1),
//!   with the 6-DoF human baseline switch [`HumanActions`].
//! - [`execute_eef6d`] — the inverse for execution, `W[t]·a_i`; [`TemporalEnsemble`] — overlapping chunks
//!   averaged per control step, as ACT executes them.
//! - [`resample`] — a track at the recipe's `action_hz`.
//! - [`ChunkErrorSums`] — open-loop error of predicted chunks against recorded ones, beside the recorded motion.
//! - [`robot_state`] — the optional proprioceptive state input (end-effector poses and grippers).
//! - [`rng`] — counter-based randomness keyed by (seed, step, sample, repeat) for noise, τ and target draws.
//! - [`StatsAccumulator`], [`NormStatsFile`], [`Normalizer`] — pooled, mergeable statistics and the quantile /
//!   z-score transforms, stored as `norm_stats.json`.
//!
//! ```
//! use bridgevla_actions::*;
//! let cam = Pose::from_xyz_euler([0.0, 0.0, 1.0], [0.0; 3]);
//! let wrist = |x: f64| Pose::from_xyz_euler([x, 0.0, 0.0], [0.0; 3]);
//! let track = PoseTrack::new(vec![cam; 3], vec![wrist(0.0), wrist(0.1), wrist(0.2)], vec![wrist(0.5); 3])?;
//! let chunk = extract_chunk(&track, 0, 2, SourceKind::HumanWild.supervision(HumanActions::Bridging).components)?;
//! let w = chunk.wrist3d.unwrap();
//! assert!((w[6] - 0.2).abs() < 1e-12); // step 2, left x: the wrist moved 0.2 m to the camera's right
//! assert!(chunk.eef6d.is_none() && chunk.gripper.is_none());
//! # Ok::<(), ActionError>(())
//! ```

mod chunk;
mod chunk_error;
mod component;
mod ensemble;
mod error;
mod execute;
mod normalize;
mod pose;
mod resample;
pub mod rng;
mod sketch;
mod state;
mod stats;
mod supervision;
mod track;

pub use chunk::{ActionChunk, eef6d_chunk, extract_chunk, gripper_chunk, is_sample, pad_mask, wrist3d_chunk};
pub use chunk_error::{ChunkErrorReport, ChunkErrorSums};
pub use component::{Component, ComponentSet};
pub use ensemble::TemporalEnsemble;
pub use error::{ActionError, Result};
pub use execute::{execute_eef6d, reexpress_eef6d, wrist3d_positions};
pub use normalize::{HOLD_SPAN, NormMode, NormStats, NormStatsFile, Normalization, Normalizer, StepStats};
pub use pose::{ORTHONORMAL_TOLERANCE, Pose, PoseError};
pub use resample::{Resampled, resample};
pub use sketch::{QuantileSketch, RELATIVE_ACCURACY};
pub use state::{STATE_DIM, robot_state};
pub use stats::{ComponentStats, StatsAccumulator};
pub use supervision::{HandToGripper, HumanActions, SourceKind, Supervision, WristViews};
pub use track::PoseTrack;
