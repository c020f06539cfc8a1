//! The robot mapping file (TOML): which columns of a LeRobot dataset hold the end-effector poses,
//! the grippers (with polarity and threshold), the head-camera extrinsics and the camera views
//! (SPEC §7). A dataset in the project's own schema needs none ([`RobotMapping::project_schema`]).
//!
//! ```toml
//! source_kind = "robot"
//! [left]
//! column = "observation.state"   # float vector column
//! offset = 0                     # first value of the pose inside the vector
//! format = "xyz_rpy"             # "xyz_quat" (x y z qx qy qz qw), "xyz_rpy" (extrinsic x-y-z) or "matrix4" (row-major)
//! gripper = { column = "observation.state", index = 6, closed = "high", threshold = 0.5 }
//! [right]
//! column = "observation.state"
//! offset = 7
//! format = "xyz_rpy"
//! gripper = { column = "observation.state", index = 13, closed = "low", threshold = 0.02 }
//! [head_camera]
//! static_pose = [0.0, 0.0, 1.2, 0.0, 0.0, 0.0, 1.0]   # or column = "...", format = ...
//! convention = "opencv"           # "opencv", "ros_link" (x forward, z up) or "mujoco" (looks down -z, y up)
//! [cameras]
//! head = "observation.images.cam_high"
//! left_wrist = "observation.images.cam_left_wrist"
//! right_wrist = "observation.images.cam_right_wrist"
//! ```
//!
//! Rotations within 1e-3 of orthonormal are re-orthonormalized; beyond that a typed error names
//! the column and frame.

use std::path::Path;

use bridgevla_actions::{Pose, PoseError};
use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::episode::{PoseRow, SourceKind};
use crate::error::{DataError, Result, pose_error};
use crate::lerobot::keys;

/// How a pose is laid out inside its float vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseFormat {
    /// `x y z qx qy qz qw` (7 values).
    #[default]
    XyzQuat,
    /// `x y z roll pitch yaw`, extrinsic x-y-z: R = Rz(yaw)·Ry(pitch)·Rx(roll) (6 values).
    XyzRpy,
    /// A row-major 4×4 homogeneous matrix (16 values).
    Matrix4,
}

impl PoseFormat {
    /// Number of floats the format takes.
    pub fn value_count(self) -> usize {
        match self {
            PoseFormat::XyzQuat => 7,
            PoseFormat::XyzRpy => 6,
            PoseFormat::Matrix4 => 16,
        }
    }
}

/// Which raw gripper value means "closed".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Polarity {
    /// Values above the threshold are closed.
    #[default]
    High,
    /// Values below the threshold are closed (e.g. a gripper opening width).
    Low,
}

fn default_threshold() -> f64 {
    0.5
}

/// A gripper signal: one value of a column, thresholded to 1 = closed / 0 = open.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperMapping {
    pub column: String,
    #[serde(default)]
    pub index: usize,
    #[serde(default)]
    pub closed: Polarity,
    #[serde(default = "default_threshold")]
    pub threshold: f64,
    /// Keep the raw value instead of thresholding (the project schema stores closure as-is).
    #[serde(default)]
    pub raw: bool,
}

impl GripperMapping {
    /// Maps a raw value to the stored one.
    pub fn apply(&self, v: f32) -> f32 {
        if self.raw {
            return v;
        }
        let closed = match self.closed {
            Polarity::High => v as f64 > self.threshold,
            Polarity::Low => (v as f64) < self.threshold,
        };
        if closed { 1.0 } else { 0.0 }
    }
}

/// One arm: its end-effector pose and optional gripper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmMapping {
    pub column: String,
    #[serde(default)]
    pub offset: usize,
    #[serde(default)]
    pub format: PoseFormat,
    #[serde(default)]
    pub gripper: Option<GripperMapping>,
}

/// The camera-axis convention of the head-camera pose as stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraConvention {
    /// x right, y down, z forward (also a ROS optical frame).
    #[default]
    Opencv,
    /// ROS `camera_link`: x forward, y left, z up.
    RosLink,
    /// MuJoCo camera: looks down −z with y up.
    Mujoco,
}

impl CameraConvention {
    /// The rotation from OpenCV camera axes to the stored axes: `T_wc = T_stored · R`.
    fn to_opencv(self) -> UnitQuaternion<f64> {
        let m = match self {
            CameraConvention::Opencv => Matrix3::identity(),
            // Columns are the OpenCV axes written in link axes: x_cv = −y, y_cv = −z, z_cv = x.
            CameraConvention::RosLink => Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0),
            CameraConvention::Mujoco => Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
        };
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
    }
}

/// The head camera: a pose column, or a static calibration (xyz + quat xyzw, or a row-major 4×4).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadMapping {
    #[serde(default)]
    pub column: Option<String>,
    #[serde(default)]
    pub offset: usize,
    #[serde(default)]
    pub format: PoseFormat,
    #[serde(default)]
    pub static_pose: Option<Vec<f64>>,
    #[serde(default)]
    pub convention: CameraConvention,
}

/// Column keys of the three views.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMapping {
    #[serde(default)]
    pub head: Option<String>,
    #[serde(default)]
    pub left_wrist: Option<String>,
    #[serde(default)]
    pub right_wrist: Option<String>,
}

/// A robot mapping file; see the module docs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotMapping {
    #[serde(default = "default_kind")]
    pub source_kind: SourceKind,
    pub left: ArmMapping,
    pub right: ArmMapping,
    #[serde(default)]
    pub head_camera: HeadMapping,
    #[serde(default)]
    pub cameras: CameraMapping,
}

fn default_kind() -> SourceKind {
    SourceKind::Robot
}

impl RobotMapping {
    /// Reads a mapping TOML file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        toml::from_str(&text).map_err(|e| DataError::Toml {
            path: path.into(),
            message: e.to_string(),
        })
    }

    /// The mapping of the project's own schema (SPEC §7): no file needed.
    pub fn project_schema(source_kind: SourceKind, has_gripper: bool) -> Self {
        let arm = |column: &str, index: usize| ArmMapping {
            column: column.into(),
            offset: 0,
            format: PoseFormat::XyzQuat,
            gripper: has_gripper.then(|| GripperMapping {
                column: keys::GRIPPER.into(),
                index,
                closed: Polarity::High,
                threshold: 0.5,
                raw: true,
            }),
        };
        RobotMapping {
            source_kind,
            left: arm(keys::LEFT_POSE, 0),
            right: arm(keys::RIGHT_POSE, 1),
            head_camera: HeadMapping {
                column: Some(keys::HEAD_POSE.into()),
                ..HeadMapping::default()
            },
            cameras: CameraMapping {
                head: Some("observation.images.head".into()),
                left_wrist: Some("observation.images.left_wrist".into()),
                right_wrist: Some("observation.images.right_wrist".into()),
            },
        }
    }

    /// The static head pose as a row in OpenCV convention, if configured.
    pub fn static_head(&self, path: &Path) -> Result<Option<PoseRow>> {
        let Some(v) = &self.head_camera.static_pose else {
            return Ok(None);
        };
        let format = match v.len() {
            7 => PoseFormat::XyzQuat,
            16 => PoseFormat::Matrix4,
            n => {
                return Err(DataError::BadShape {
                    path: path.into(),
                    field: "head_camera.static_pose".into(),
                    expected: "7 (xyz + quat xyzw) or 16 (row-major 4×4) values".into(),
                    got: format!("{n} values"),
                });
            }
        };
        let vals: Vec<f32> = v.iter().map(|&x| x as f32).collect();
        let iso = pose_from_values(&vals, format, path, "head_camera.static_pose", 0)?;
        Ok(Some(iso_to_row(&(iso * self.head_camera.convention.to_opencv()))))
    }

    /// The head pose of one frame from its stored values, converted to OpenCV axes.
    pub fn head_from_values(&self, vals: &[f32], path: &Path, field: &str, frame: usize) -> Result<PoseRow> {
        let iso = pose_from_values(vals, self.head_camera.format, path, field, frame)?;
        Ok(iso_to_row(&(iso * self.head_camera.convention.to_opencv())))
    }
}

/// `xyz + quat xyzw` row of an isometry.
pub fn iso_to_row(iso: &Isometry3<f64>) -> PoseRow {
    let t = iso.translation.vector;
    let q = iso.rotation.coords; // nalgebra stores (i, j, k, w) = (x, y, z, w)
    [
        t.x as f32, t.y as f32, t.z as f32, q.x as f32, q.y as f32, q.z as f32, q.w as f32,
    ]
}

/// Parses one pose from `vals` (already sliced at the mapping's offset) in `format`.
pub fn pose_from_values(
    vals: &[f32],
    format: PoseFormat,
    path: &Path,
    field: &str,
    frame: usize,
) -> Result<Isometry3<f64>> {
    let need = format.value_count();
    if vals.len() < need {
        return Err(DataError::BadShape {
            path: path.into(),
            field: field.into(),
            expected: format!("{need} values for {format:?}"),
            got: format!("{} values", vals.len()),
        });
    }
    let v: Vec<f64> = vals[..need].iter().map(|&x| x as f64).collect();
    let pose = match format {
        PoseFormat::XyzQuat => Pose::from_xyz_quat(&v),
        PoseFormat::XyzRpy => {
            if v.iter().any(|x| !x.is_finite()) {
                Err(PoseError::NonFinite)
            } else {
                Ok(Pose::from_xyz_euler([v[0], v[1], v[2]], [v[3], v[4], v[5]]))
            }
        }
        PoseFormat::Matrix4 => Pose::from_row_major(&v),
    };
    pose.map(|p| *p.isometry())
        .map_err(|e| pose_error(path, field, frame, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn example_in_docs_parses() {
        let doc = include_str!("mapping.rs");
        let start = doc.find("//! ```toml").unwrap() + "//! ```toml\n".len();
        let end = start + doc[start..].find("//! ```").unwrap();
        let toml: String = doc[start..end]
            .lines()
            .map(|l| l.trim_start_matches("//!").trim_start())
            .collect::<Vec<_>>()
            .join("\n");
        let m: RobotMapping = toml::from_str(&toml).unwrap();
        assert_eq!(m.right.offset, 7);
        assert_eq!(m.right.gripper.as_ref().unwrap().closed, Polarity::Low);
        assert_eq!(m.right.gripper.as_ref().unwrap().apply(0.01), 1.0);
        assert_eq!(m.left.gripper.as_ref().unwrap().apply(0.4), 0.0);
    }

    #[test]
    fn rpy_is_extrinsic_xyz() {
        // Pure yaw of 90°: the x axis goes to y.
        let iso = pose_from_values(
            &[0., 0., 0., 0., 0., std::f32::consts::FRAC_PI_2],
            PoseFormat::XyzRpy,
            Path::new("f"),
            "c",
            0,
        )
        .unwrap();
        let x = iso.rotation * Vector3::x();
        assert!((x - Vector3::y()).norm() < 1e-6);
    }

    #[test]
    fn matrix_slightly_off_is_repaired_and_far_off_is_an_error() {
        let mut m = [1., 0., 0., 0.5, 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.];
        m[1] = 5e-4;
        let iso = pose_from_values(&m, PoseFormat::Matrix4, Path::new("f"), "c", 3).unwrap();
        assert!((iso.translation.vector.x - 0.5).abs() < 1e-9);
        m[1] = 0.05;
        let err = pose_from_values(&m, PoseFormat::Matrix4, Path::new("f"), "c", 3)
            .unwrap_err()
            .to_string();
        assert!(err.contains("frame 3") && err.contains("orthonormal"), "{err}");
    }

    #[test]
    fn ros_link_camera_looks_along_its_x() {
        let m = RobotMapping {
            head_camera: HeadMapping {
                static_pose: Some(vec![0., 0., 0., 0., 0., 0., 1.]),
                convention: CameraConvention::RosLink,
                ..HeadMapping::default()
            },
            ..RobotMapping::project_schema(SourceKind::Robot, false)
        };
        let row = m.static_head(Path::new("f")).unwrap().unwrap();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            row[6] as f64,
            row[3] as f64,
            row[4] as f64,
            row[5] as f64,
        ));
        // OpenCV forward (z) is the link's x.
        assert!((q * Vector3::z() - Vector3::x()).norm() < 1e-6);
        assert!((q * Vector3::y() + Vector3::z()).norm() < 1e-6);
    }
}
