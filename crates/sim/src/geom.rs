//! Pose helpers shared by the scene generator, the physics wrapper and the recorders: MuJoCo's
//! `(w, x, y, z)` quaternions to nalgebra and back, MJCF attribute strings, and the MuJoCo → OpenCV camera
//! flip of SPEC §1 (`T_wc = T_mujoco · diag(1, −1, −1, 1)`).
//!
//! ```
//! use bridgevla_sim::geom::{mujoco_to_opencv, iso};
//! use nalgebra::Vector3;
//! // A MuJoCo camera at the origin with identity orientation looks down −z; in OpenCV axes it looks down +z
//! // of its own frame, which is world −z.
//! let t_wc = mujoco_to_opencv(&iso([0.0, 0.0, 0.0], 0.0, 0.0, 0.0));
//! let forward = t_wc.rotation * Vector3::z();
//! assert!((forward - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
//! ```

use nalgebra::{Isometry3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A pose from a translation and extrinsic x-y-z Euler angles (`R = Rz(yaw)·Ry(pitch)·Rx(roll)`).
pub fn iso(t: [f64; 3], roll: f64, pitch: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

pub fn from_mujoco(pos: &[f64; 3], quat_wxyz: &[f64; 4]) -> Isometry3<f64> {
    let q = UnitQuaternion::from_quaternion(Quaternion::new(
        quat_wxyz[0],
        quat_wxyz[1],
        quat_wxyz[2],
        quat_wxyz[3],
    ));
    Isometry3::from_parts(Translation3::new(pos[0], pos[1], pos[2]), q)
}

/// `(w, x, y, z)` as MuJoCo stores quaternions.
pub fn quat_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

pub fn pos_of(p: &Isometry3<f64>) -> [f64; 3] {
    let t = p.translation.vector;
    [t.x, t.y, t.z]
}

/// `pos="…" quat="…"` attributes for an MJCF element.
pub fn mjcf_pose(p: &Isometry3<f64>) -> String {
    let t = p.translation.vector;
    let q = quat_wxyz(&p.rotation);
    format!(
        r#"pos="{:.6} {:.6} {:.6}" quat="{:.8} {:.8} {:.8} {:.8}""#,
        t.x, t.y, t.z, q[0], q[1], q[2], q[3]
    )
}

/// The OpenCV-convention camera-to-world pose of a MuJoCo camera (which looks down its −z with y up).
pub fn mujoco_to_opencv(t_mujoco: &Isometry3<f64>) -> Isometry3<f64> {
    let flip = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
    ));
    Isometry3::from_parts(t_mujoco.translation, t_mujoco.rotation * flip)
}

/// A MuJoCo camera orientation (body frame = camera frame, looking down −z) that looks from `eye` at
/// `target` with world +z as "up".
pub fn look_at(eye: Vector3<f64>, target: Vector3<f64>) -> Isometry3<f64> {
    let back = (eye - target).normalize(); // MuJoCo camera +z points away from the view direction
    let mut right = Vector3::z().cross(&back);
    if right.norm() < 1e-9 {
        right = Vector3::x();
    }
    let right = right.normalize();
    let up = back.cross(&right);
    let m = nalgebra::Matrix3::from_columns(&[right, up, back]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Isometry3::from_parts(Translation3::from(eye), rot)
}

/// Smoothstep timing `3u² − 2u³` (zero velocity at both ends of a segment).
pub fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// Interpolates two poses: translation by `s`, rotation by slerp.
pub fn lerp_pose(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r =
        a.rotation
            .try_slerp(&b.rotation, s, 1e-9)
            .unwrap_or(if s < 0.5 { a.rotation } else { b.rotation });
    Isometry3::from_parts(Translation3::from(t), r)
}

/// The angle in radians between the z axes of a rotation and world z (0 = upright).
pub fn tilt(r: &UnitQuaternion<f64>) -> f64 {
    (r * Vector3::z()).z.clamp(-1.0, 1.0).acos()
}
