//! Open-loop error of predicted chunks against recorded ones: per valid step and arm, the translation
//! `‖p̂ − p‖` of the relative end-effector pose (metres), the geodesic angle between the predicted and
//! recorded relative rotations (radians; never Euler differences), and the agreement of the thresholded
//! gripper with the recorded 0/1. Beside them, the recorded motion `‖p‖` over the same steps, so an error
//! reads as a fraction of how far the arms move.
//!
//! ```
//! use bridgevla_actions::{ActionChunk, ChunkErrorSums};
//! let mut eef = vec![0.0; 12];
//! eef[6] = 0.02; // the right arm moves 2 cm along x
//! let truth = ActionChunk { horizon: 1, wrist3d: None, eef6d: Some(eef.clone()), gripper: Some(vec![0.0, 1.0]), is_pad: vec![false] };
//! let mut pred = eef.clone();
//! pred[6] = 0.01; // half as far
//! let mut sums = ChunkErrorSums::default();
//! sums.add(&truth, &pred, &[0.2, 0.9])?;
//! let r = sums.report().unwrap();
//! assert!((r.first_step_translation_m.unwrap() - 0.005).abs() < 1e-12); // (1 cm + 0) / 2 arms
//! assert!((r.first_step_motion_m.unwrap() - 0.01).abs() < 1e-12);
//! assert_eq!(r.gripper_accuracy, Some(1.0));
//! # Ok::<(), bridgevla_actions::ActionError>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::chunk::ActionChunk;
use crate::error::{ActionError, Result};
use crate::pose::Pose;

/// Running sums over compared steps.
#[derive(Debug, Clone, Default)]
pub struct ChunkErrorSums {
    steps: usize,
    trans: Mean,
    rot: Mean,
    motion: Mean,
    first_trans: Mean,
    first_rot: Mean,
    first_motion: Mean,
    grip: (usize, usize),
}

#[derive(Debug, Clone, Copy, Default)]
struct Mean(f64, usize);

impl Mean {
    fn push(&mut self, x: f64) {
        self.0 += x;
        self.1 += 1;
    }

    fn get(self) -> Option<f64> {
        (self.1 > 0).then(|| self.0 / self.1 as f64)
    }
}

/// Mean errors over the compared steps (`None` where nothing was compared).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkErrorReport {
    /// Valid (step, chunk) pairs compared.
    pub steps: usize,
    /// Mean `‖p̂ − p‖` of the relative end-effector translation over steps and both arms, metres.
    pub translation_m: Option<f64>,
    /// Mean geodesic angle between predicted and recorded relative rotations, radians.
    pub rotation_rad: Option<f64>,
    /// The same two for the first step of each chunk only (what executes first).
    pub first_step_translation_m: Option<f64>,
    pub first_step_rotation_rad: Option<f64>,
    /// Fraction of (step, arm) gripper values where the thresholded prediction matches the recording.
    pub gripper_accuracy: Option<f64>,
    /// Mean recorded `‖p‖` over the same steps and arms: how far the arms move.
    #[serde(default)]
    pub motion_m: Option<f64>,
    #[serde(default)]
    pub first_step_motion_m: Option<f64>,
}

impl ChunkErrorReport {
    /// Translation error as a fraction of the recorded motion (all steps).
    pub fn translation_fraction(&self) -> Option<f64> {
        Some(self.translation_m? / self.motion_m?.max(1e-9))
    }
}

impl ChunkErrorSums {
    /// Compares one chunk: `pred_eef6d` k×12, `pred_gripper` k×2 (raw; thresholded at 0.5). Components the
    /// recording lacks are not compared; padded steps are skipped.
    pub fn add(&mut self, truth: &ActionChunk, pred_eef6d: &[f64], pred_gripper: &[f64]) -> Result<()> {
        let k = truth.horizon;
        for (name, got, per) in [
            ("eef6d", pred_eef6d.len(), 12),
            ("gripper", pred_gripper.len(), 2),
        ] {
            if got != k * per {
                return Err(ActionError::ShapeMismatch {
                    op: format!("chunk error of {name}"),
                    expected: format!("{k}×{per} values"),
                    got: format!("{got} values"),
                });
            }
        }
        for j in (0..k).filter(|&j| !truth.is_pad.get(j).copied().unwrap_or(true)) {
            self.steps += 1;
            if let Some(eef) = &truth.eef6d {
                for arm in 0..2 {
                    let at = j * 12 + arm * 6;
                    let pose = |v: &[f64]| Pose::from_xyz_euler([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
                    let (p, q) = (pose(&pred_eef6d[at..at + 6]), pose(&eef[at..at + 6]));
                    let dt = (p.translation() - q.translation()).norm();
                    let dr = p.rotation().angle_to(q.rotation());
                    let motion = q.translation().norm();
                    self.trans.push(dt);
                    self.rot.push(dr);
                    self.motion.push(motion);
                    if j == 0 {
                        self.first_trans.push(dt);
                        self.first_rot.push(dr);
                        self.first_motion.push(motion);
                    }
                }
            }
            if let Some(g) = &truth.gripper {
                for arm in 0..2 {
                    let agree = (pred_gripper[j * 2 + arm] > 0.5) == (g[j * 2 + arm] >= 0.5);
                    self.grip = (self.grip.0 + usize::from(agree), self.grip.1 + 1);
                }
            }
        }
        Ok(())
    }

    /// The means so far; `None` before any step was compared.
    pub fn report(&self) -> Option<ChunkErrorReport> {
        (self.steps > 0).then(|| ChunkErrorReport {
            steps: self.steps,
            translation_m: self.trans.get(),
            rotation_rad: self.rot.get(),
            first_step_translation_m: self.first_trans.get(),
            first_step_rotation_rad: self.first_rot.get(),
            gripper_accuracy: (self.grip.1 > 0).then(|| self.grip.0 as f64 / self.grip.1 as f64),
            motion_m: self.motion.get(),
            first_step_motion_m: self.first_motion.get(),
        })
    }
}
