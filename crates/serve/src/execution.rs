//! Executing action chunks smoothly on a robot (SPEC §9).
//!
//! - `TemporalEnsemble` (from `bridgevla_actions`, where `bridgevla eval` uses it too): the target executed
//!   at a step is the weighted average of every chunk's prediction for it, as in ACT.
//! - [`reexpress_remainder`]: the unexecuted rest of the previous chunk in the current end-effector frame,
//!   `W[t]⁻¹·W[t']·a`, which a real-time-chunking request sends as `prev_actions`.

use bridgevla_actions::{ActionError, Pose, reexpress_eef6d};

/// Re-expresses the unexecuted remainder of a chunk (m×14 rows of `actions`, relative to the arm poses
/// `old` at the chunk's anchor t') in the frame of the current poses `new` (anchor t): `W[t]⁻¹·W[t']·a`.
/// Gripper columns are copied.
pub fn reexpress_remainder(
    remainder: &[f32],
    old: [&Pose; 2],
    new: [&Pose; 2],
) -> Result<Vec<f32>, ActionError> {
    if remainder.is_empty() || !remainder.len().is_multiple_of(14) {
        return Err(ActionError::ShapeMismatch {
            op: "reexpress_remainder".into(),
            expected: "m×14 values with m ≥ 1".into(),
            got: format!("{} values", remainder.len()),
        });
    }
    let eef: Vec<f64> = remainder
        .chunks_exact(14)
        .flat_map(|r| r[..12].iter().map(|&v| v as f64))
        .collect();
    let moved = reexpress_eef6d(&eef, old, new)?;
    let mut out = Vec::with_capacity(remainder.len());
    for (row, eef) in remainder.chunks_exact(14).zip(moved.chunks_exact(12)) {
        out.extend(eef.iter().map(|&v| v as f32));
        out.extend_from_slice(&row[12..]);
    }
    Ok(out)
}
