//! Per-source supervision (paper Table 1, SPEC §2) as data: which components a source kind supervises and
//! whether its wrist cameras are real or blank, plus the 6-DoF-human baseline switch (paper Table 3).
//!
//! | source kind | wrist3d | eef6d | gripper | wrist cameras |
//! | --- | --- | --- | --- | --- |
//! | `human_wild` | ✓ | – | – | blank |
//! | `human_lab` | ✓ | – | ✓ | blank |
//! | `robot` | ✓ | ✓ | ✓ | real |
//!
//! ```
//! use bridgevla_actions::{Component, HumanActions, SourceKind};
//! let s = SourceKind::HumanLab.supervision(HumanActions::Bridging);
//! assert_eq!(s.components.to_string(), "{wrist3d, gripper}");
//! let s = SourceKind::HumanLab.supervision(HumanActions::SixDof);
//! assert_eq!(s.components.to_string(), "{eef6d, gripper}");
//! assert!(SourceKind::Robot.supervision(HumanActions::SixDof).components.contains(Component::Wrist3d));
//! ```

use std::fmt;
use std::str::FromStr;

use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};

use crate::component::{Component, ComponentSet};
use crate::pose::Pose;
use crate::track::PoseTrack;

/// Where a dataset's episodes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// EgoDex and outsourced recordings: wrist translation only.
    HumanWild,
    /// In-lab human recordings with annotated hand closure.
    HumanLab,
    /// Robot tele-operation.
    Robot,
}

impl SourceKind {
    pub const ALL: [SourceKind; 3] = [SourceKind::HumanWild, SourceKind::HumanLab, SourceKind::Robot];

    pub const fn name(self) -> &'static str {
        match self {
            SourceKind::HumanWild => "human_wild",
            SourceKind::HumanLab => "human_lab",
            SourceKind::Robot => "robot",
        }
    }

    pub const fn is_human(self) -> bool {
        !matches!(self, SourceKind::Robot)
    }

    /// The components this kind of data carries reliably enough to supervise, under the chosen treatment of
    /// human actions.
    pub fn supervision(self, human: HumanActions) -> Supervision {
        use Component::*;
        let components: ComponentSet = match (self, human) {
            (SourceKind::HumanWild, HumanActions::Bridging) => [Wrist3d].into_iter().collect(),
            (SourceKind::HumanLab, HumanActions::Bridging) => [Wrist3d, Gripper].into_iter().collect(),
            (SourceKind::HumanWild, HumanActions::SixDof) => [Eef6d].into_iter().collect(),
            (SourceKind::HumanLab, HumanActions::SixDof) => [Eef6d, Gripper].into_iter().collect(),
            (SourceKind::Robot, _) => ComponentSet::ALL,
        };
        let wrist_views = if self.is_human() {
            WristViews::Blank
        } else {
            WristViews::Real
        };
        Supervision {
            components,
            wrist_views,
        }
    }
}

impl fmt::Display for SourceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SourceKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        SourceKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown source kind {s:?} (expected human_wild, human_lab or robot)"))
    }
}

/// Whether a sample's wrist views are the recorded images or blank (black) images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WristViews {
    Real,
    Blank,
}

/// What one dataset supervises. A recipe entry may override either field (SPEC §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Supervision {
    pub components: ComponentSet,
    pub wrist_views: WristViews,
}

/// How human data is supervised: the paper's bridging action, or the 6-DoF baseline of Table 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HumanActions {
    #[default]
    Bridging,
    /// Human wrist poses (after [`HandToGripper`]) supervise `eef6d` instead of `wrist3d`.
    #[serde(rename = "6dof")]
    SixDof,
}

/// The fixed hand-to-gripper rotation per side used by the 6-DoF human baseline: `W_h · X_side`. The left
/// and right entries differ because hand-tracking frames of the two hands are mirrored (ARKit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandToGripper {
    pub left: UnitQuaternion<f64>,
    pub right: UnitQuaternion<f64>,
}

impl HandToGripper {
    /// From extrinsic x-y-z Euler angles (radians) per side.
    pub fn from_euler(left: [f64; 3], right: [f64; 3]) -> Self {
        let q = |a: [f64; 3]| UnitQuaternion::from_euler_angles(a[0], a[1], a[2]);
        HandToGripper {
            left: q(left),
            right: q(right),
        }
    }

    /// The wrist poses of `track` turned into gripper poses.
    pub fn apply(&self, track: PoseTrack) -> PoseTrack {
        let x = [self.left, self.right].map(|r| Pose::from_parts(nalgebra::Vector3::zeros(), r));
        track.map_wrists(|side, w| w * &x[side])
    }
}

impl Default for HandToGripper {
    fn default() -> Self {
        HandToGripper {
            left: UnitQuaternion::identity(),
            right: UnitQuaternion::identity(),
        }
    }
}
