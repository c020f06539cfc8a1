//! Recovery demonstrations (in the spirit of DART, Laskey et al. 2017): the expert's run is pushed off its
//! plan once, in free space, and the episode is recorded from the push on. The arms start off the
//! demonstrated path; the recording shows them brought back (the offset decays linearly to zero over
//! `recovery_frames`) and the task finished. Scripted demonstrations otherwise never show a recovery, so a
//! policy cloned from them has never seen how to come back from its own small errors.
//!
//! The recording starts *after* the push, so no recorded chunk contains the push itself: every chunk
//! label is the expert's correction and continuation from the state the chunk starts in (SPEC §7: actions
//! are computed from the recorded poses).
//!
//! ```
//! use bridgevla_sim::perturb::Perturb;
//! let p = Perturb::default();
//! assert!(p.validate().is_ok());
//! assert!(Perturb { max_translation: -1.0, ..p }.validate().is_err());
//! ```

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::rng::SimRng;
use crate::tasks::Plan;

/// How hard and how long the push is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Perturb {
    /// Largest displacement of an effector (metres); each push draws a magnitude in `[1/4, 1]` of it.
    pub max_translation: f64,
    /// Largest rotation of an effector (radians, about a uniformly drawn axis).
    pub max_rotation: f64,
    /// Frames over which the offset decays back to zero.
    pub recovery_frames: usize,
}

impl Default for Perturb {
    /// 3 cm and 0.1 rad, recovered over 10 frames (⅔ s): the size of the closed-loop drift of a policy
    /// that fits its demonstrations to about a centimetre per chunk.
    fn default() -> Self {
        Perturb {
            max_translation: 0.03,
            max_rotation: 0.1,
            recovery_frames: 10,
        }
    }
}

/// One drawn push: at loop frame `onset` both effectors jump by their offsets, which then decay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Push {
    pub onset: usize,
    /// Per arm: translation (world frame, metres) and rotation (world-frame axis × angle).
    pub offsets: [(Vector3<f64>, Vector3<f64>); 2],
    pub recovery_frames: usize,
}

fn unit_vector(rng: &mut SimRng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let n = v.norm();
        if n > 1e-6 {
            return v / n;
        }
    }
}

impl Perturb {
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !ok(self.max_translation) || !ok(self.max_rotation) {
            return Err(format!(
                "perturbation sizes must be finite and ≥ 0, got {} m and {} rad",
                self.max_translation, self.max_rotation
            ));
        }
        if self.recovery_frames == 0 {
            return Err("the recovery needs at least one frame".into());
        }
        Ok(())
    }

    /// Frames (loop indices t ≥ 2: frame t executes plan frame t − 1) where a push may start: both grippers
    /// open and unchanged from the push through the recovery and a few frames past it, so the push never
    /// meets a grasp, a held object or a release.
    pub fn eligible_onsets(&self, plan: &Plan) -> Vec<usize> {
        let n = plan.frames.len();
        let span = self.recovery_frames + 4;
        (2..=n.saturating_sub(span))
            .filter(|&t| {
                plan.frames[t - 1..t - 1 + span]
                    .iter()
                    .all(|f| f.grip == [false, false])
            })
            .collect()
    }

    /// Draws a push for `plan`; `None` when the plan has no free-space stretch long enough.
    pub fn draw(&self, plan: &Plan, rng: &mut SimRng) -> Option<Push> {
        let onsets = self.eligible_onsets(plan);
        if onsets.is_empty() {
            return None;
        }
        let onset = onsets[rng.below(onsets.len())];
        let mut arm = || {
            let t = unit_vector(rng) * self.max_translation * rng.uniform(0.25, 1.0);
            let r = unit_vector(rng) * self.max_rotation * rng.unit();
            (t, r)
        };
        let offsets = [arm(), arm()];
        Some(Push {
            onset,
            offsets,
            recovery_frames: self.recovery_frames,
        })
    }
}

impl Push {
    /// The share of the offset left at loop frame `t`: 0 before the push, 1 at it, decaying linearly to 0
    /// `recovery_frames` later.
    pub fn weight(&self, t: usize) -> f64 {
        if t < self.onset {
            return 0.0;
        }
        (1.0 - (t - self.onset) as f64 / self.recovery_frames as f64).max(0.0)
    }

    /// Arm `s`'s commanded pose at loop frame `t`: the plan's pose, moved by the offset still left.
    pub fn apply(&self, s: usize, t: usize, pose: &Isometry3<f64>) -> Isometry3<f64> {
        let w = self.weight(t);
        if w == 0.0 {
            return *pose;
        }
        let (dt, dr) = self.offsets[s];
        Isometry3::from_parts(
            Translation3::from(pose.translation.vector + dt * w),
            UnitQuaternion::from_scaled_axis(dr * w) * pose.rotation,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::PlanFrame;

    fn plan(grips: &[[bool; 2]]) -> Plan {
        Plan {
            frames: grips
                .iter()
                .map(|&grip| PlanFrame {
                    pose: [Isometry3::identity(); 2],
                    grip,
                })
                .collect(),
        }
    }

    #[test]
    fn pushes_start_only_where_both_grippers_stay_open() {
        let p = Perturb {
            recovery_frames: 3,
            ..Default::default()
        };
        // Open for frames 0..10, closed 10..20, open 20..30.
        let grips: Vec<[bool; 2]> = (0..30).map(|i| [(10..20).contains(&i), false]).collect();
        let onsets = p.eligible_onsets(&plan(&grips));
        // A push at loop frame t covers plan frames t-1 .. t-1+7.
        for &t in &onsets {
            assert!(
                grips[t - 1..t + 6].iter().all(|g| g == &[false, false]),
                "onset {t}"
            );
        }
        assert_eq!(onsets.first(), Some(&2));
        assert!(onsets.contains(&4) && !onsets.contains(&5) && onsets.contains(&21));
        assert!(p.eligible_onsets(&plan(&[[true, false]; 30])).is_empty());
    }

    #[test]
    fn the_offset_jumps_at_the_onset_and_decays_to_the_plan() {
        let p = Perturb::default();
        let mut rng = SimRng::new(3);
        let push = p.draw(&plan(&[[false, false]; 40]), &mut rng).unwrap();
        let pose = Isometry3::translation(0.3, -0.1, 0.5);
        assert_eq!(push.apply(0, push.onset - 1, &pose), pose);
        let at = push.apply(0, push.onset, &pose);
        let moved = (at.translation.vector - pose.translation.vector).norm();
        assert!((0.25 * p.max_translation - 1e-12..=p.max_translation + 1e-12).contains(&moved));
        assert!(at.rotation.angle_to(&pose.rotation) <= p.max_rotation + 1e-12);
        let half = push.apply(0, push.onset + 5, &pose);
        let half_moved = (half.translation.vector - pose.translation.vector).norm();
        assert!((half_moved - 0.5 * moved).abs() < 1e-12);
        assert_eq!(push.apply(0, push.onset + 10, &pose), pose);
        // The two arms draw their own offsets.
        assert_ne!(push.offsets[0], push.offsets[1]);
    }
}
