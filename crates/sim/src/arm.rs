//! The robot's two 7-DoF arms: geometry, joint limits, the nominal posture, and their procedural MJCF
//! (each arm ends in the parallel-jaw gripper with its wrist camera).
//!
//! Each arm is a generic anthropomorphic S-R-S chain (a spherical shoulder of three revolute joints, an
//! elbow, a spherical wrist of three), mounted on a torso behind the table's front edge at
//! [`shoulder`]. In its own base frame (x forward, y left, z up, as the world) the zero posture points
//! straight up; joint axes alternate z (roll about the link) and y (pitch):
//!
//! ```text
//! joint  1 z  2 y  3 z  |L1|  4 y  5 z  |L2|  6 y  7 z  |L3| flange -> eef body (z = approach)
//!        shoulder         upper   elbow   fore   wrist        gripper palm, fingers along its y
//! ```
//!
//! The end-effector frame is the body `eef_l` / `eef_r` with a site of the same frame (`eef_site_l`,
//! `eef_site_r`) that the IK tracks with MuJoCo's `mj_jacSite` (see `ik.rs`). Arm links are visual (they
//! collide with nothing); the fingers collide with graspable geoms only (collision bit 2, see
//! [`GRASPABLE_CONAFFINITY`]), with a contact margin equal to their gap so that MuJoCo reports a touch a
//! few millimetres before any force acts.
//!
//! The arm bases are mocap bodies that never move during an episode; they exist so that a render can
//! move a whole arm out of view (see `Sim::set_effectors_hidden`).
//!
//! ```
//! use bridgevla_sim::arm::{JOINTS, LIMITS, NOMINAL, joint_name};
//! assert_eq!(JOINTS, 7);
//! assert_eq!(joint_name("l", 3), "arm_l_j4");
//! for s in 0..2 {
//!     for j in 0..JOINTS {
//!         assert!(LIMITS[j].0 < NOMINAL[s][j] && NOMINAL[s][j] < LIMITS[j].1);
//!     }
//! }
//! ```

use std::fmt::Write as _;

use nalgebra::Vector3;

use crate::scene::{GRASP_OFFSET, TABLE_Z, WRIST_FOVY_DEG};

/// Joints per arm.
pub const JOINTS: usize = 7;
/// Shoulder to elbow, elbow to wrist centre, wrist centre to flange (metres).
pub const L1: f64 = 0.47;
pub const L2: f64 = 0.45;
pub const L3: f64 = 0.06;
/// Flange to the end-effector (palm) frame.
pub const PALM: f64 = 0.03;

/// Joint limits (radians), the same for both arms. The elbow bends one way only, so the IK never flips
/// between elbow branches; the rolls get most of a turn.
pub const LIMITS: [(f64, f64); JOINTS] = [
    (-2.9, 2.9),
    (-1.5, 3.0),
    (-2.9, 2.9),
    (-0.1, 2.9),
    (-2.9, 2.9),
    (-2.5, 2.5),
    (-3.0, 3.0),
];

/// The posture the IK's null-space term pulls towards, per side [left, right] (mirror images about the
/// x–z plane): panned towards the rest pose, upper arm raised, elbow bent so the forearm points down and
/// forward, the flange pointing straight down with the wrist roll centred — the robot's rest pose.
pub const NOMINAL: [[f64; JOINTS]; 2] = [
    [0.36, 0.86, 0.0, 2.28, 0.0, 0.0, 0.0],
    [-0.36, 0.86, 0.0, 2.28, 0.0, 0.0, 0.0],
];

/// Shoulder (arm base) position per side: 0 = left (+y), 1 = right.
pub fn shoulder(side: usize) -> Vector3<f64> {
    // High shoulders keep the targets near the torso (the opened microwave door's handle) within the
    // arm's comfortable range while the far side of the microwave top stays reachable.
    let y = if side == 0 { 0.18 } else { -0.18 };
    Vector3::new(0.15, y, TABLE_Z + 0.45)
}

pub fn side_tag(side: usize) -> &'static str {
    if side == 0 { "l" } else { "r" }
}

/// MJCF name of joint `j` (0-based) of arm `tag` ("l" / "r").
pub fn joint_name(tag: &str, j: usize) -> String {
    format!("arm_{tag}_j{}", j + 1)
}

pub fn site_name(tag: &str) -> String {
    format!("eef_site_{tag}")
}

pub fn base_name(tag: &str) -> String {
    format!("arm_{tag}")
}

/// Object and handle geoms take this `conaffinity` (bit 1: the world's usual contacts, bit 2: fingers).
pub const GRASPABLE_CONAFFINITY: u32 = 3;

/// The torso both arms hang from (visual only).
pub fn torso_mjcf(x: &mut String) {
    let s = shoulder(0);
    let _ = writeln!(
        x,
        r#"  <geom class="visual" type="box" pos="{:.3} 0 {:.3}" size="0.07 0.2 {:.3}" rgba="0.3 0.32 0.36 1"/>
  <geom class="visual" type="capsule" fromto="{:.3} {:.3} {:.3} {:.3} {:.3} {:.3}" size="0.05" rgba="0.3 0.32 0.36 1"/>"#,
        s.x - 0.1,
        s.z / 2.0,
        s.z / 2.0,
        s.x - 0.1,
        s.y,
        s.z,
        s.x - 0.1,
        -s.y,
        s.z,
    );
}

/// One arm with its gripper, as a `<body>` tree under the world body.
pub fn arm_mjcf(x: &mut String, side: usize) {
    let tag = side_tag(side);
    let s = shoulder(side);
    let link = "0.78 0.79 0.82 1";
    let joint_rgba = "0.35 0.37 0.42 1";
    let axes = ["0 0 1", "0 1 0", "0 0 1", "0 1 0", "0 0 1", "0 1 0", "0 0 1"];
    // Offsets of each joint's body from its parent's frame, along the parent's z.
    let offsets = [0.0, 0.0, 0.0, L1, 0.0, L2, 0.0];
    let _ = writeln!(
        x,
        r#"  <body name="{base}" mocap="true" pos="{:.4} {:.4} {:.4}">
    <geom class="visual" type="capsule" fromto="-0.1 0 0 0 0 0" size="0.045" rgba="{joint_rgba}"/>"#,
        s.x,
        s.y,
        s.z,
        base = base_name(tag),
    );
    let mut depth = 2;
    for j in 0..JOINTS {
        let pad = " ".repeat(depth * 2);
        let (lo, hi) = LIMITS[j];
        let _ = writeln!(
            x,
            r#"{pad}<body name="arm_{tag}_l{n}" pos="0 0 {off}">
{pad}  <joint name="{jn}" type="hinge" axis="{axis}" range="{lo} {hi}" damping="1" armature="0.01"/>"#,
            n = j + 1,
            off = offsets[j],
            jn = joint_name(tag, j),
            axis = axes[j],
        );
        // Link geometry: the long links after joints 3 and 5, a joint housing otherwise.
        match j {
            2 => {
                let _ = writeln!(
                    x,
                    r#"{pad}  <geom class="visual" type="capsule" fromto="0 0 0.04 0 0 {:.3}" size="0.04" rgba="{link}" mass="2"/>"#,
                    L1 - 0.04
                );
            }
            4 => {
                let _ = writeln!(
                    x,
                    r#"{pad}  <geom class="visual" type="capsule" fromto="0 0 0.04 0 0 {:.3}" size="0.033" rgba="{link}" mass="1.5"/>"#,
                    L2 - 0.04
                );
            }
            6 => {
                let _ = writeln!(
                    x,
                    r#"{pad}  <geom class="visual" type="cylinder" pos="0 0 {:.3}" size="0.035 {:.3}" rgba="{joint_rgba}" mass="0.4"/>"#,
                    L3 / 2.0,
                    L3 / 2.0
                );
            }
            _ => {
                let _ = writeln!(
                    x,
                    r#"{pad}  <geom class="visual" type="sphere" size="0.045" rgba="{joint_rgba}" mass="0.8"/>"#
                );
            }
        }
        depth += 1;
    }
    let pad = " ".repeat(depth * 2);
    gripper_mjcf(x, tag, &pad);
    for d in (1..depth).rev() {
        let _ = writeln!(x, "{}</body>", " ".repeat(d * 2));
    }
}

/// The parallel-jaw gripper at the flange: palm frame `eef_{tag}` with z the approach direction and the
/// fingers sliding along ±y (the slide value is the half-opening); grasp site at [`GRASP_OFFSET`] along
/// z; wrist camera on the palm. The palm is mounted turned half a turn about the flange axis, so that
/// the top-down grasps of the tasks (fingers across world y) sit at the middle of the wrist roll's range.
fn gripper_mjcf(x: &mut String, tag: &str, pad: &str) {
    let palm = "0.85 0.12 0.7 1";
    let finger = |n: u8, axis: &str| {
        format!(
            r#"{pad}  <body name="finger_{tag}{n}" pos="0 0 0">
{pad}    <joint name="finger_{tag}{n}" type="slide" axis="{axis}" range="0 0.05"/>
{pad}    <geom name="finger_{tag}{n}" type="box" pos="0 0 0.038" size="0.012 0.006 0.026" rgba="0.25 0.25 0.28 1" mass="0.02" contype="2" conaffinity="0" margin="0.004" gap="0.004"/>
{pad}  </body>"#
        )
    };
    let _ = writeln!(
        x,
        r#"{pad}<body name="eef_{tag}" pos="0 0 {z:.3}" quat="0 0 0 1">
{pad}  <site name="{site}" size="0.004"/>
{pad}  <geom class="visual" type="box" size="0.022 0.05 0.014" rgba="{palm}" mass="0.3"/>
{pad}  <site name="grasp_{tag}" pos="0 0 {GRASP_OFFSET}" size="0.006" rgba="0 0 0 0"/>
{pad}  <camera name="wrist_{tag}" pos="0.055 0 -0.02" xyaxes="0 1 0 1 0 0.35" fovy="{WRIST_FOVY_DEG}"/>
{f1}
{f2}
{pad}</body>"#,
        z = L3 + PALM,
        site = site_name(tag),
        f1 = finger(1, "0 1 0"),
        f2 = finger(2, "0 -1 0"),
    );
}
