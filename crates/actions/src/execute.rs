//! The inverse of chunk extraction, for execution (SPEC §2): an `eef6d` step `a_i` becomes the absolute
//! end-effector target `W[t]·a_i`; a `wrist3d` step becomes a wrist position in the head-camera frame at t,
//! `t((T_wc[t])⁻¹·W[t]) + a_i` (what the alignment figure projects onto the image).
//!
//! ```
//! use bridgevla_actions::{execute_eef6d, Pose};
//! let w = Pose::from_xyz_euler([1.0, 0.0, 0.0], [0.0, 0.0, std::f64::consts::FRAC_PI_2]);
//! // One step: move 0.1 m along the end-effector's own x axis, which points along world +y.
//! let mut step = [0.0; 12];
//! step[0] = 0.1;
//! let targets = execute_eef6d([&w, &Pose::identity()], &step)?;
//! let t = targets[0][0].translation();
//! assert!((t.x - 1.0).abs() < 1e-12 && (t.y - 0.1).abs() < 1e-12);
//! # Ok::<(), bridgevla_actions::ActionError>(())
//! ```

use nalgebra::Vector3;

use crate::error::{ActionError, Result};
use crate::pose::Pose;

fn check_rows(op: &str, values: &[f64], dim: usize) -> Result<usize> {
    if values.is_empty() || !values.len().is_multiple_of(dim) {
        return Err(ActionError::ShapeMismatch {
            op: op.into(),
            expected: format!("k×{dim} values with k ≥ 1"),
            got: format!("{} values", values.len()),
        });
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(ActionError::NonFinite {
            field: op.into(),
            frame: i / dim,
        });
    }
    Ok(values.len() / dim)
}

/// Absolute targets `[left, right]` for each of the k steps of an `eef6d` chunk (k×12, row-major).
pub fn execute_eef6d(current: [&Pose; 2], chunk: &[f64]) -> Result<Vec<[Pose; 2]>> {
    check_rows("eef6d chunk", chunk, 12)?;
    Ok(chunk
        .chunks_exact(12)
        .map(|step| {
            std::array::from_fn(|side| {
                let a = &step[side * 6..side * 6 + 6];
                current[side] * &Pose::from_xyz_euler([a[0], a[1], a[2]], [a[3], a[4], a[5]])
            })
        })
        .collect())
}

/// Re-expresses an `eef6d` chunk (k×12, relative to the arm poses `old` of its anchor t') in the frame of
/// the poses `new` (anchor t): `W[t]⁻¹ · W[t'] · a` per step and arm, as real-time chunking needs for the
/// unexecuted remainder of the previous chunk.
pub fn reexpress_eef6d(chunk: &[f64], old: [&Pose; 2], new: [&Pose; 2]) -> Result<Vec<f64>> {
    Ok(execute_eef6d(old, chunk)?
        .iter()
        .flat_map(|targets| (0..2).flat_map(move |side| new[side].relative(&targets[side]).to_xyz_euler()))
        .collect())
}

/// Wrist positions `[left, right]` in the head-camera frame at t for each step of a `wrist3d` chunk (k×6).
pub fn wrist3d_positions(head: &Pose, wrists: [&Pose; 2], chunk: &[f64]) -> Result<Vec<[Vector3<f64>; 2]>> {
    check_rows("wrist3d chunk", chunk, 6)?;
    let cam_inv = head.inverse();
    let origin = wrists.map(|w| (&cam_inv * w).translation());
    Ok(chunk
        .chunks_exact(6)
        .map(|step| {
            std::array::from_fn(|side| {
                origin[side] + Vector3::from_column_slice(&step[side * 3..side * 3 + 3])
            })
        })
        .collect())
}
