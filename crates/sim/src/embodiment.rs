//! The human embodiment (paper §3.1's two objections to 6-DoF human actions, made concrete):
//!
//! - **A hand grasps differently.** The human wrist pose is the expert gripper's pose times a per-side
//!   rotation `X_side` (a hand mimicking a gripper holds its palm turned and tilted; left and right are
//!   mirrored), drawn per episode, plus a slow wobble; its translation is then shifted so that the hand's
//!   grasp point coincides with the gripper's, so the *translations* of the two agree to a few centimetres
//!   while their *rotations* differ by tens of degrees.
//! - **Estimates are noisy.** Recorded human wrist poses are the true ones composed with estimator-like
//!   noise (a per-episode bias plus an AR(1) process): rotation σ ≈ 4°, translation σ ≈ 3 mm.
//! - **The head moves.** A human's head camera sways and drifts every frame; a robot's stays put.
//!
//! ```
//! use bridgevla_sim::embodiment::HumanStyle;
//! use bridgevla_sim::{rng::SimRng, scene::rest_poses};
//! let style = HumanStyle::sample(&mut SimRng::new(3));
//! let g = rest_poses()[0];
//! let h = style.hand_pose(0, &g, 10);
//! // Same grasp point, different rotation.
//! let gp = |p: &nalgebra::Isometry3<f64>| p * nalgebra::Point3::new(0.0, 0.0, bridgevla_sim::scene::GRASP_OFFSET);
//! assert!((gp(&h) - gp(&g)).norm() < 1e-9);
//! assert!(h.rotation.angle_to(&g.rotation) > 0.3);
//! ```

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::rng::SimRng;
use crate::scene::GRASP_OFFSET;

/// Per-episode parameters of how a human performs (hand rotation, wobble, head motion).
#[derive(Debug, Clone)]
pub struct HumanStyle {
    x_side: [UnitQuaternion<f64>; 2],
    wobble_amp: f64,
    wobble_freq: [f64; 3],
    wobble_phase: [f64; 6],
    head_amp: [f64; 5],
    head_freq: [f64; 5],
    head_phase: [f64; 5],
}

impl HumanStyle {
    pub fn sample(rng: &mut SimRng) -> Self {
        let roll = rng.uniform(0.9, 1.4); // palm turned about the approach axis
        let pitch = rng.uniform(0.15, 0.45);
        let yaw = rng.uniform(-0.2, 0.2);
        let left = UnitQuaternion::from_euler_angles(pitch, yaw, roll);
        let right = UnitQuaternion::from_euler_angles(pitch, -yaw, -roll);
        let mut ph = || rng.uniform(0.0, std::f64::consts::TAU);
        let wobble_phase = [ph(), ph(), ph(), ph(), ph(), ph()];
        let head_phase = [ph(), ph(), ph(), ph(), ph()];
        Self {
            x_side: [left, right],
            wobble_amp: rng.uniform(0.02, 0.05),
            wobble_freq: [
                rng.uniform(0.2, 0.5),
                rng.uniform(0.2, 0.5),
                rng.uniform(0.2, 0.5),
            ],
            wobble_phase,
            head_amp: [
                rng.uniform(0.01, 0.03),
                rng.uniform(0.01, 0.04),
                rng.uniform(0.005, 0.02),
                rng.uniform(0.02, 0.06),
                rng.uniform(0.02, 0.06),
            ],
            head_freq: [
                rng.uniform(0.1, 0.3),
                rng.uniform(0.1, 0.3),
                rng.uniform(0.2, 0.4),
                rng.uniform(0.1, 0.3),
                rng.uniform(0.1, 0.3),
            ],
            head_phase,
        }
    }

    /// The hand pose a human uses where the expert gripper would be at `g`, at frame `t`.
    pub fn hand_pose(&self, side: usize, g: &Isometry3<f64>, t: usize) -> Isometry3<f64> {
        self.hand_pose_at(side, g, t as f64 / crate::physics::FRAME_HZ)
    }

    /// [`HumanStyle::hand_pose`] at `s` seconds into the episode (for scenes at other frame rates).
    pub fn hand_pose_at(&self, side: usize, g: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
        let w = |i: usize| {
            self.wobble_amp
                * (std::f64::consts::TAU * self.wobble_freq[i] * s + self.wobble_phase[side * 3 + i]).sin()
        };
        let rot = g.rotation * self.x_side[side] * UnitQuaternion::from_euler_angles(w(0), w(1), w(2));
        let gp = Vector3::new(0.0, 0.0, GRASP_OFFSET);
        let t = g.translation.vector + g.rotation * gp - rot * gp;
        Isometry3::from_parts(Translation3::from(t), rot)
    }

    /// The head camera pose at frame `t` (MuJoCo convention), swaying about `base`.
    pub fn head_pose(&self, base: &Isometry3<f64>, t: usize) -> Isometry3<f64> {
        self.head_pose_at(base, t as f64 / crate::physics::FRAME_HZ)
    }

    /// [`HumanStyle::head_pose`] at `s` seconds into the episode.
    pub fn head_pose_at(&self, base: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
        let v = |i: usize| {
            self.head_amp[i] * (std::f64::consts::TAU * self.head_freq[i] * s + self.head_phase[i]).sin()
        };
        let shift = Vector3::new(v(0), v(1), v(2));
        // Look around a little: yaw about world z, pitch about the camera's own x axis.
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), v(3));
        let pitch = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), v(4));
        Isometry3::from_parts(
            Translation3::from(base.translation.vector + shift),
            yaw * base.rotation * pitch,
        )
    }
}

/// Estimator-like observation noise on human wrist poses.
#[derive(Debug, Clone)]
pub struct WristEstimator {
    rng: SimRng,
    bias: [[f64; 6]; 2],
    state: [[f64; 6]; 2],
}

/// Noise levels (radians, metres): bias, AR(1) innovation and white parts.
const ROT_BIAS: f64 = 0.03;
const ROT_AR: f64 = 0.025;
const ROT_WHITE: f64 = 0.03;
const TRANS_BIAS: f64 = 0.002;
const TRANS_AR: f64 = 0.0012;
const TRANS_WHITE: f64 = 0.0015;
const AR_RHO: f64 = 0.9;

impl WristEstimator {
    pub fn new(mut rng: SimRng) -> Self {
        let mut bias = [[0.0; 6]; 2];
        for b in &mut bias {
            for (i, v) in b.iter_mut().enumerate() {
                *v = rng.normal() * if i < 3 { ROT_BIAS } else { TRANS_BIAS };
            }
        }
        Self {
            rng,
            bias,
            state: [[0.0; 6]; 2],
        }
    }

    /// The pose an estimator reports for the true wrist pose `p` of `side`.
    pub fn observe(&mut self, side: usize, p: &Isometry3<f64>) -> Isometry3<f64> {
        let mut e = [0.0; 6];
        for (i, v) in e.iter_mut().enumerate() {
            let (ar, white) = if i < 3 {
                (ROT_AR, ROT_WHITE)
            } else {
                (TRANS_AR, TRANS_WHITE)
            };
            let sd = ar * (1.0 - AR_RHO * AR_RHO).sqrt();
            self.state[side][i] = AR_RHO * self.state[side][i] + sd * self.rng.normal();
            *v = self.bias[side][i] + self.state[side][i] + white * self.rng.normal();
        }
        let rot = p.rotation * UnitQuaternion::from_scaled_axis(Vector3::new(e[0], e[1], e[2]));
        Isometry3::from_parts(
            Translation3::from(p.translation.vector + Vector3::new(e[3], e[4], e[5])),
            rot,
        )
    }
}

/// The grasp point of an effector pose (where it holds things), world frame.
pub fn grasp_point(p: &Isometry3<f64>) -> Vector3<f64> {
    (p * Point3::new(0.0, 0.0, GRASP_OFFSET)).coords
}
