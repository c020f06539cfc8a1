//! Rigid poses (SE(3)) over `nalgebra`'s `Isometry3<f64>`, with the validated conversions the readers need:
//! 4×4 matrices (row-major), `xyz + quaternion (x, y, z, w)` and `xyz + extrinsic xyz Euler` (SPEC §1–§2).
//!
//! All rotation math is nalgebra's; this file only validates input and fixes conventions:
//! Euler angles are extrinsic x-y-z, `R = Rz(yaw)·Ry(pitch)·Rx(roll)`, roll and yaw in (−π, π], pitch in
//! [−π/2, π/2], yaw = 0 at gimbal lock.
//!
//! ```
//! use bridgevla_actions::Pose;
//! let p = Pose::from_xyz_euler([1.0, 2.0, 3.0], [0.0, 0.0, std::f64::consts::FRAC_PI_2]);
//! let q = p.to_xyz_quat();
//! assert!((q[5] - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12 && (q[6] - q[5]).abs() < 1e-12);
//! // The x axis of the pose points along world +y.
//! let m = p.to_row_major();
//! assert!((m[4] - 1.0).abs() < 1e-12 && m[0].abs() < 1e-12);
//! assert_eq!(m[3], 1.0);
//! ```

use std::f64::consts::PI;
use std::ops::Mul;

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

use crate::error::ActionError;

/// How far from orthonormal a rotation may be and still count as one written with rounding error
/// (SPEC §7): such rotations are re-orthonormalized, anything further is rejected.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

/// Why a value is not a pose. Readers turn it into an [`ActionError`] naming the field and frame with
/// [`PoseError::at`].
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PoseError {
    #[error("non-finite value")]
    NonFinite,
    #[error("rotation not orthonormal (max |RᵀR − I| = {deviation:.3e}, det = {det:.4})")]
    NotOrthonormal { deviation: f64, det: f64 },
    #[error("quaternion norm {norm:.6}")]
    NotUnitQuaternion { norm: f64 },
    #[error("last row {row:?} is not [0, 0, 0, 1]")]
    NotRigid { row: [f64; 4] },
    #[error("expected {expected} values, got {got}")]
    WrongLength { expected: usize, got: usize },
}

impl PoseError {
    /// Attaches the field name (e.g. `observation.pose.left_wrist`) and the frame index.
    pub fn at(self, field: &str, frame: usize) -> ActionError {
        let field = field.to_string();
        match self {
            PoseError::NonFinite => ActionError::NonFinite { field, frame },
            PoseError::NotOrthonormal { deviation, det } => ActionError::NotOrthonormal {
                field,
                frame,
                deviation,
                det,
                tolerance: ORTHONORMAL_TOLERANCE,
            },
            PoseError::NotUnitQuaternion { norm } => ActionError::NotUnitQuaternion {
                field,
                frame,
                norm,
                tolerance: ORTHONORMAL_TOLERANCE,
            },
            PoseError::NotRigid { row } => ActionError::NotRigid { field, frame, row },
            PoseError::WrongLength { expected, got } => ActionError::ShapeMismatch {
                op: format!("{field} at frame {frame}"),
                expected: format!("{expected} values"),
                got: format!("{got} values"),
            },
        }
    }
}

/// An SE(3) element: a rotation and a translation, mapping points of the local frame into the parent
/// frame (camera-to-world for `T_wc`, wrist-to-world for `W`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose(Isometry3<f64>);

impl Pose {
    pub fn identity() -> Self {
        Pose(Isometry3::identity())
    }

    pub fn from_isometry(iso: Isometry3<f64>) -> Self {
        Pose(iso)
    }

    pub fn isometry(&self) -> &Isometry3<f64> {
        &self.0
    }

    pub fn from_parts(translation: Vector3<f64>, rotation: UnitQuaternion<f64>) -> Self {
        Pose(Isometry3::from_parts(Translation3::from(translation), rotation))
    }

    /// From a 4×4 homogeneous matrix. Rotations within [`ORTHONORMAL_TOLERANCE`] of orthonormal are
    /// projected onto the nearest rotation (SVD); reflections and anything further are errors.
    pub fn from_matrix4(m: &Matrix4<f64>) -> Result<Self, PoseError> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(PoseError::NonFinite);
        }
        let row = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        let last_ok = row[..3].iter().all(|v| v.abs() <= ORTHONORMAL_TOLERANCE)
            && (row[3] - 1.0).abs() <= ORTHONORMAL_TOLERANCE;
        if !last_ok {
            return Err(PoseError::NotRigid { row });
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let rotation = rotation_from_matrix(&r)?;
        let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        Ok(Pose::from_parts(
            t,
            UnitQuaternion::from_rotation_matrix(&rotation),
        ))
    }

    /// From 16 values of a row-major 4×4 matrix.
    pub fn from_row_major(values: &[f64]) -> Result<Self, PoseError> {
        if values.len() != 16 {
            return Err(PoseError::WrongLength {
                expected: 16,
                got: values.len(),
            });
        }
        Pose::from_matrix4(&Matrix4::from_row_slice(values))
    }

    /// From `[x, y, z, qx, qy, qz, qw]`. A quaternion whose norm is within the tolerance of one is
    /// normalized; `q` and `−q` give the same pose.
    pub fn from_xyz_quat(values: &[f64]) -> Result<Self, PoseError> {
        if values.len() != 7 {
            return Err(PoseError::WrongLength {
                expected: 7,
                got: values.len(),
            });
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(PoseError::NonFinite);
        }
        let q = nalgebra::Quaternion::new(values[6], values[3], values[4], values[5]);
        let norm = q.norm();
        if (norm - 1.0).abs() > ORTHONORMAL_TOLERANCE {
            return Err(PoseError::NotUnitQuaternion { norm });
        }
        let t = Vector3::new(values[0], values[1], values[2]);
        Ok(Pose::from_parts(t, UnitQuaternion::from_quaternion(q)))
    }

    /// From a translation and extrinsic x-y-z Euler angles `[roll, pitch, yaw]`.
    pub fn from_xyz_euler(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        Pose::from_parts(
            Vector3::from(xyz),
            UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        )
    }

    /// `[x, y, z, qx, qy, qz, qw]`, with `qw ≥ 0` so that equal poses print equal.
    pub fn to_xyz_quat(&self) -> [f64; 7] {
        let t = self.0.translation.vector;
        let mut q = *self.0.rotation.quaternion();
        if q.w < 0.0 {
            q = -q;
        }
        [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
    }

    pub fn to_matrix4(&self) -> Matrix4<f64> {
        self.0.to_homogeneous()
    }

    pub fn to_row_major(&self) -> [f64; 16] {
        let m = self.to_matrix4();
        std::array::from_fn(|i| m[(i / 4, i % 4)])
    }

    pub fn translation(&self) -> Vector3<f64> {
        self.0.translation.vector
    }

    pub fn rotation(&self) -> &UnitQuaternion<f64> {
        &self.0.rotation
    }

    /// Extrinsic x-y-z Euler angles `[roll, pitch, yaw]` in the ranges of SPEC §2.
    pub fn euler_xyz(&self) -> [f64; 3] {
        let (roll, pitch, yaw) = self.0.rotation.euler_angles();
        [wrap_angle(roll), pitch, wrap_angle(yaw)]
    }

    /// `[x, y, z, roll, pitch, yaw]`: one arm's slice of an `eef6d` step.
    pub fn to_xyz_euler(&self) -> [f64; 6] {
        let t = self.translation();
        let [r, p, y] = self.euler_xyz();
        [t.x, t.y, t.z, r, p, y]
    }

    pub fn inverse(&self) -> Pose {
        Pose(self.0.inverse())
    }

    /// `self⁻¹ · other`: `other` expressed in this pose's frame.
    pub fn relative(&self, other: &Pose) -> Pose {
        Pose(self.0.inv_mul(&other.0))
    }

    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.0.transform_point(&(*p).into()).coords
    }
}

impl Mul for Pose {
    type Output = Pose;
    fn mul(self, rhs: Pose) -> Pose {
        Pose(self.0 * rhs.0)
    }
}

impl Mul<&Pose> for &Pose {
    type Output = Pose;
    fn mul(self, rhs: &Pose) -> Pose {
        Pose(self.0 * rhs.0)
    }
}

/// Checks a 3×3 rotation and projects it onto SO(3) (`U·Vᵀ` of its SVD, the nearest rotation in the
/// Frobenius norm).
fn rotation_from_matrix(r: &Matrix3<f64>) -> Result<Rotation3<f64>, PoseError> {
    let deviation = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if deviation > ORTHONORMAL_TOLERANCE || det <= 0.0 {
        return Err(PoseError::NotOrthonormal { deviation, det });
    }
    let svd = r.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => Ok(Rotation3::from_matrix_unchecked(u * v_t)),
        _ => Err(PoseError::NotOrthonormal { deviation, det }),
    }
}

/// Maps an angle from atan2's [−π, π] into (−π, π] (atan2(−0, −1) is −π).
fn wrap_angle(a: f64) -> f64 {
    if a <= -PI { a + 2.0 * PI } else { a }
}
