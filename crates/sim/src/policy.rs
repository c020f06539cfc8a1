//! The closed-loop policy interface the evaluator drives, and the scripted expert wrapped as one.
//!
//! Shapes: an [`Observation`] holds three `H × W × 3` u8 views (head, left wrist, right wrist), the
//! instruction, the current end-effector poses `W[t]` and gripper states; a policy answers an
//! [`ActionChunk`] of k steps: `eef6d` k×12 (`(W[t])⁻¹·W[t+i]` as `x y z roll pitch yaw`, left then right,
//! SPEC §2) and `gripper` k×2 (thresholded at 0.5). The evaluator executes `W[t]·a_i` with the actions
//! crate's [`bridgevla_actions::execute_eef6d`].
//!
//! ```
//! use bridgevla_sim::policy::ActionChunk;
//! let c = ActionChunk { eef6d: vec![0.0; 4 * 12], gripper: vec![0.0; 4 * 2] };
//! assert_eq!(c.horizon().unwrap(), 4);
//! assert!(ActionChunk { eef6d: vec![0.0; 12], gripper: vec![] }.horizon().is_err());
//! ```

use bridgevla_actions::Pose;

use nalgebra::Isometry3;

use crate::error::{Result, SimError};
use crate::geom::mujoco_to_opencv;
use crate::physics::Sim;
use crate::render::Rgb;
use crate::tasks::{Plan, Setup};

#[derive(Debug, Clone)]
pub struct Observation<'a> {
    /// Head, left-wrist, right-wrist views; empty (0×0) when the policy asked for no images.
    pub images: &'a [Rgb; 3],
    pub instruction: &'a str,
    /// Current end-effector poses [left, right], world (robot base) frame.
    pub eef: [Pose; 2],
    /// Current gripper states [left, right], 1 = closed.
    pub gripper: [f64; 2],
    /// Head camera `T_wc` (OpenCV axes).
    pub head: Pose,
    /// Frames executed so far in this episode.
    pub frame: usize,
}

impl<'a> Observation<'a> {
    /// What a policy sees of a simulator's state: the reached world poses and gripper states (closed →
    /// 1), and the head camera from its MuJoCo pose, turned to OpenCV axes (SPEC §1).
    pub fn of_state(
        images: &'a [Rgb; 3],
        instruction: &'a str,
        eef: [Isometry3<f64>; 2],
        grip: [bool; 2],
        head_mujoco: &Isometry3<f64>,
        frame: usize,
    ) -> Self {
        Observation {
            images,
            instruction,
            eef: eef.map(Pose::from_isometry),
            gripper: grip.map(|g| g as u8 as f64),
            head: Pose::from_isometry(mujoco_to_opencv(head_mujoco)),
            frame,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ActionChunk {
    /// k×12 row-major.
    pub eef6d: Vec<f64>,
    /// k×2 row-major.
    pub gripper: Vec<f64>,
}

impl ActionChunk {
    /// k, after checking that both parts agree.
    pub fn horizon(&self) -> Result<usize> {
        let k = self.eef6d.len() / 12;
        if k == 0 || self.eef6d.len() != k * 12 || self.gripper.len() != k * 2 {
            return Err(SimError::ChunkShape {
                expected: "eef6d k×12 and gripper k×2 with k ≥ 1".into(),
                got: format!(
                    "eef6d {} values, gripper {} values",
                    self.eef6d.len(),
                    self.gripper.len()
                ),
            });
        }
        Ok(k)
    }
}

/// What a policy learns at the start of an episode. `setup` and `sim` are privileged (the scripted
/// expert plans from them); a learned policy must only use `instruction` and `seed`.
pub struct EpisodeContext<'a> {
    pub instruction: &'a str,
    pub seed: u64,
    pub setup: &'a Setup,
    pub sim: &'a Sim,
}

pub trait Policy {
    /// A name for reports.
    fn name(&self) -> String;

    /// Whether observations need rendered images (the scripted expert does not).
    fn needs_images(&self) -> bool {
        true
    }

    fn reset(&mut self, ctx: &EpisodeContext<'_>) -> Result<()>;

    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionChunk>;
}

/// A policy that sees only what a robot's policy would: the episode's seed and its observations. It drives
/// both the benchmark's scenes ([`Policy`]) and ALOHA's ([`crate::aloha::eval::AlohaPolicy`]), whose resets
/// differ only in the privileged state it never reads.
pub trait LearnedPolicy {
    /// A name for reports.
    fn name(&self) -> String;

    /// A new episode: sampling reseeded from `seed`, nothing carried over from the last one.
    fn start(&mut self, seed: u64);

    fn chunk(&mut self, obs: &Observation<'_>) -> Result<ActionChunk>;
}

impl<P: LearnedPolicy> Policy for P {
    fn name(&self) -> String {
        LearnedPolicy::name(self)
    }

    fn reset(&mut self, ctx: &EpisodeContext<'_>) -> Result<()> {
        self.start(ctx.seed);
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionChunk> {
        self.chunk(obs)
    }
}

/// The scripted expert as a policy: it plans at reset and, at frame t, answers the next k steps of its own
/// plan as relative poses of the *observed* current poses — so chunked execution, replanning and the
/// `eef6d` round trip are exercised exactly as for a learned policy.
#[derive(Debug, Clone)]
pub struct ExpertPolicy {
    pub horizon: usize,
    plan: Plan,
}

impl ExpertPolicy {
    pub fn new(horizon: usize) -> Self {
        Self {
            horizon: horizon.max(1),
            plan: Plan::default(),
        }
    }
}

impl Policy for ExpertPolicy {
    fn name(&self) -> String {
        "scripted_expert".into()
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn reset(&mut self, ctx: &EpisodeContext<'_>) -> Result<()> {
        self.plan = ctx.setup.plan(ctx.sim);
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionChunk> {
        Ok(plan_chunk(&self.plan, self.horizon, obs))
    }
}

/// The next `horizon` steps of `plan` from `obs.frame` on, relative to the *observed* poses (what a scripted
/// expert answers, here and on the ALOHA scenes). Past the plan's end it holds the plan's last command, or
/// the current pose if there is no plan.
pub fn plan_chunk(plan: &Plan, horizon: usize, obs: &Observation<'_>) -> ActionChunk {
    let mut eef6d = Vec::with_capacity(horizon * 12);
    let mut gripper = Vec::with_capacity(horizon * 2);
    let n = plan.len();
    for i in 0..horizon {
        let (pose, grip) = match plan.frames.get((obs.frame + i).min(n.saturating_sub(1))) {
            Some(f) => (
                [Pose::from_isometry(f.pose[0]), Pose::from_isometry(f.pose[1])],
                [f.grip[0] as u8 as f64, f.grip[1] as u8 as f64],
            ),
            None => (obs.eef, obs.gripper),
        };
        for (now, next) in obs.eef.iter().zip(&pose) {
            eef6d.extend_from_slice(&now.relative(next).to_xyz_euler());
        }
        gripper.extend_from_slice(&grip);
    }
    ActionChunk { eef6d, gripper }
}
