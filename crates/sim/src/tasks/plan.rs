//! Scripted-expert plans: via-points for the acting effector, interpolated (smoothstep timing, slerp) into
//! one target per control frame. `Plan::frames[j]` is what the j-th executed frame commands: effector
//! poses [left, right] and grippers (true = closed).
//!
//! ```
//! use bridgevla_sim::tasks::PlanBuilder;
//! use bridgevla_sim::scene::rest_poses;
//! use nalgebra::Vector3;
//! let rest = rest_poses();
//! let mut b = PlanBuilder::new(rest);
//! b.shift(0, Vector3::new(0.1, 0.0, 0.0));
//! b.grip(0, true);
//! let plan = b.finish();
//! let last = plan.frames.last().unwrap();
//! assert!((last.pose[0].translation.x - rest[0].translation.x - 0.1).abs() < 1e-12);
//! assert!(last.grip[0] && !last.grip[1]);
//! ```

use nalgebra::{Isometry3, Translation3, Vector3};

use crate::geom::{lerp_pose, smoothstep};
use crate::physics::FRAME_HZ;

/// Expert speeds: fast enough for short episodes, slow enough that 15 Hz frames stay a few cm apart.
pub const SPEED: f64 = 0.35;
pub const TURN_SPEED: f64 = 1.6;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanFrame {
    pub pose: [Isometry3<f64>; 2],
    pub grip: [bool; 2],
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Plan {
    pub frames: Vec<PlanFrame>,
}

impl Plan {
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

pub struct PlanBuilder {
    current: PlanFrame,
    plan: Plan,
}

impl PlanBuilder {
    pub fn new(start: [Isometry3<f64>; 2]) -> Self {
        Self {
            current: PlanFrame {
                pose: start,
                grip: [false, false],
            },
            plan: Plan::default(),
        }
    }

    pub fn pose(&self, side: usize) -> Isometry3<f64> {
        self.current.pose[side]
    }

    /// Moves `side` to `target` over a duration set by the expert speeds (at least 4 frames).
    pub fn go(&mut self, side: usize, target: Isometry3<f64>) {
        let from = self.current.pose[side];
        let dist = (target.translation.vector - from.translation.vector).norm();
        let angle = from.rotation.angle_to(&target.rotation);
        let secs = (dist / SPEED).max(angle / TURN_SPEED);
        let n = ((secs * FRAME_HZ).ceil() as usize).max(4);
        self.go_frames(side, target, n);
    }

    pub fn go_frames(&mut self, side: usize, target: Isometry3<f64>, n: usize) {
        let from = self.current.pose[side];
        for k in 1..=n {
            let s = smoothstep(k as f64 / n as f64);
            self.current.pose[side] = lerp_pose(&from, &target, s);
            self.plan.frames.push(self.current);
        }
        self.current.pose[side] = target;
    }

    /// Follows a path of via-points at constant speed (no stop at each point), e.g. along a door's arc.
    pub fn follow(&mut self, side: usize, path: &[Isometry3<f64>], frames_per_point: usize) {
        for p in path {
            let from = self.current.pose[side];
            for k in 1..=frames_per_point {
                let s = k as f64 / frames_per_point as f64;
                self.current.pose[side] = lerp_pose(&from, p, s);
                self.plan.frames.push(self.current);
            }
            self.current.pose[side] = *p;
        }
    }

    /// Moves by a world-frame offset.
    pub fn shift(&mut self, side: usize, d: Vector3<f64>) {
        let p = self.current.pose[side];
        self.go(
            side,
            Isometry3::from_parts(Translation3::from(p.translation.vector + d), p.rotation),
        );
    }

    /// Closes or opens a gripper and waits for it (4 frames).
    pub fn grip(&mut self, side: usize, closed: bool) {
        self.current.grip[side] = closed;
        self.wait(4);
    }

    pub fn wait(&mut self, n: usize) {
        for _ in 0..n {
            self.plan.frames.push(self.current);
        }
    }

    pub fn finish(self) -> Plan {
        self.plan
    }
}
