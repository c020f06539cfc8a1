//! LeRobot datasets: `info.json` ([`info`]), typed column access ([`columns`]), the robot mapping
//! file ([`mapping`]), the v2.1 / v3.0 reader ([`reader`]) and the v3.0 writer ([`writer`]).

pub mod columns;
pub mod info;
pub mod mapping;
pub mod reader;
pub mod writer;

pub use mapping::RobotMapping;
pub use reader::LeRobotDataset;
pub use writer::{DatasetMeta, ImageStorage, LeRobotWriter, WriteSummary};

/// Feature names of the project's episode schema (SPEC §7).
pub mod keys {
    pub const HEAD_POSE: &str = "observation.pose.head_camera";
    pub const LEFT_POSE: &str = "observation.pose.left_wrist";
    pub const RIGHT_POSE: &str = "observation.pose.right_wrist";
    pub const GRIPPER: &str = "observation.gripper";
    /// Per-frame wrist validity (1 = trusted), from EgoDex confidences; not in SPEC §7's minimum.
    pub const WRIST_VALID: &str = "observation.wrist_valid";
    /// Names an `extra` feature may not take.
    pub const RESERVED: [&str; 10] = [
        HEAD_POSE,
        LEFT_POSE,
        RIGHT_POSE,
        GRIPPER,
        WRIST_VALID,
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
    ];
}
