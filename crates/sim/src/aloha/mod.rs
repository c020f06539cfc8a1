//! The ALOHA bimanual simulation tasks of the ACT paper (transfer cube, insertion) on the original
//! scenes: two ViperX 300s 6-DoF arms, table, cube / peg and socket, loaded from the MJCF files and
//! meshes of PyPI's `gym-aloha` 0.1.5 wheel (fetched by `scripts/setup_aloha.sh`, see [`assets`]).
//!
//! Brief overview:
//! - [`assets::AssetDir`] — where the wheel's `gym_aloha/assets` are (`BRIDGEVLA_ALOHA_DIR` overrides);
//!   a typed [`crate::SimError::MissingAssets`] names the path and the script when they are absent.
//! - [`sim::AlohaSim`] — the compiled scene stepped at the original 50 Hz from end-effector targets and
//!   gripper commands, like [`crate::physics::Sim::frame`]: 6-DoF IK on the real ViperX chain through
//!   the shared solver ([`crate::ik::ChainIk`]), the real finger joints, kinematic grasps on contact
//!   (why: see `sim.rs`).
//! - [`task`] — initial-state distributions, the original contact-based reward stages (0..=4), ACT's
//!   scripted experts, and [`task::run_expert`].
//! - [`rollout`] — closed-loop episodes through the policy interface (relative `eef6d` chunks executed
//!   as world targets), with ACT's expert as one actor ([`rollout::ExpertChunks`]) and its success sweep
//!   ([`rollout::expert_sweep`]; example `aloha_sweep`).
//! - [`collect`] — the expert's episodes as a 50 fps LeRobot robot dataset (`sim collect`); [`eval`] —
//!   closed-loop trials on held-out initial states ([`AlohaSetup::heldout`]) into the benchmark's
//!   [`crate::eval::EvalReport`] (`bridgevla eval`).
//! - [`human`] — a human embodiment of the same scenes (hands and a swaying head camera drawn, the arms
//!   hidden but still moving the objects), for `sim collect --embodiment human_lab`.
//! - [`render::AlohaRenderer`] — the original `top` camera and the two wrist cameras (`left_wrist`,
//!   `right_wrist`), the views in SPEC order (head, left wrist, right wrist).
//!
//! ```
//! use bridgevla_sim::aloha::AlohaTask;
//! let t: AlohaTask = "aloha_insertion".parse().unwrap();
//! assert_eq!(t, AlohaTask::Insertion);
//! assert_eq!(t.scene_file(), "bimanual_viperx_insertion.xml");
//! assert!("aloha_peg".parse::<AlohaTask>().is_err());
//! ```

pub mod assets;
pub mod collect;
pub mod eval;
pub mod human;
pub mod render;
pub mod rollout;
pub mod sim;
pub mod task;

use std::str::FromStr;

pub use assets::AssetDir;
pub use render::AlohaRenderer;
pub use rollout::{ExpertChunks, RolloutConfig, SweepReport, expert_rollout, expert_sweep, rollout};
pub use sim::AlohaSim;
pub use task::{AlohaSetup, EpisodeOutcome, run_expert};

use crate::error::SimError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum AlohaTask {
    TransferCube,
    Insertion,
}

impl AlohaTask {
    pub const ALL: [AlohaTask; 2] = [AlohaTask::TransferCube, AlohaTask::Insertion];

    pub fn name(self) -> &'static str {
        match self {
            AlohaTask::TransferCube => "aloha_transfer_cube",
            AlohaTask::Insertion => "aloha_insertion",
        }
    }

    /// The wheel's joint-controlled scene of the task (the end-effector variants add mocap welds, which
    /// our IK replaces).
    pub fn scene_file(self) -> &'static str {
        match self {
            AlohaTask::TransferCube => "bimanual_viperx_transfer_cube.xml",
            AlohaTask::Insertion => "bimanual_viperx_insertion.xml",
        }
    }

    /// (body, free joint) of each object, in the wheel's qpos order.
    pub fn objects(self) -> &'static [(&'static str, &'static str)] {
        match self {
            AlohaTask::TransferCube => &[("box", "red_box_joint")],
            AlohaTask::Insertion => &[("peg", "red_peg_joint"), ("socket", "blue_socket_joint")],
        }
    }

    pub fn instruction(self) -> &'static str {
        match self {
            AlohaTask::TransferCube => "pick up the red cube with the right arm and hand it to the left arm",
            AlohaTask::Insertion => "pick up the peg and the socket and insert the peg into the socket",
        }
    }
}

impl FromStr for AlohaTask {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        AlohaTask::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| SimError::UnknownTask {
                name: s.to_string(),
                known: AlohaTask::ALL.map(|t| t.name()).join(", "),
            })
    }
}

impl std::fmt::Display for AlohaTask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
