//! A validated per-frame pose track of one episode: head camera `T_wc[t]` (camera-to-world, OpenCV axes),
//! left and right wrist `W[t]` in the same world frame, an optional gripper / hand-closure signal and an
//! optional validity mask (e.g. EgoDex wrist confidence ≥ 0.5). Lengths: all N frames.
//!
//! ```
//! use bridgevla_actions::{Pose, PoseTrack};
//! let poses = vec![Pose::identity(); 3];
//! let track = PoseTrack::new(poses.clone(), poses.clone(), poses)?
//!     .with_gripper(vec![[0.0, 1.0]; 3])?;
//! assert_eq!(track.len(), 3);
//! assert!(PoseTrack::new(vec![], vec![], vec![]).is_err());
//! # Ok::<(), bridgevla_actions::ActionError>(())
//! ```

use crate::error::{ActionError, Result};
use crate::pose::Pose;

/// The poses of one episode, checked once so that chunk extraction cannot fail on bad frames.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseTrack {
    head: Vec<Pose>,
    left: Vec<Pose>,
    right: Vec<Pose>,
    gripper: Option<Vec<[f64; 2]>>,
    valid: Option<Vec<bool>>,
}

fn check_len(field: &str, expected: usize, got: usize) -> Result<()> {
    if expected != got {
        return Err(ActionError::ShapeMismatch {
            op: format!("PoseTrack {field}"),
            expected: format!("{expected} frames (as the head camera)"),
            got: format!("{got} frames"),
        });
    }
    Ok(())
}

impl PoseTrack {
    /// Head camera, left wrist and right wrist, one pose per frame each.
    pub fn new(head: Vec<Pose>, left: Vec<Pose>, right: Vec<Pose>) -> Result<Self> {
        if head.is_empty() {
            return Err(ActionError::EmptyEpisode);
        }
        check_len("left_wrist", head.len(), left.len())?;
        check_len("right_wrist", head.len(), right.len())?;
        Ok(PoseTrack {
            head,
            left,
            right,
            gripper: None,
            valid: None,
        })
    }

    /// Adds the gripper (1 = closed) or hand-closure signal, left then right per frame.
    pub fn with_gripper(mut self, gripper: Vec<[f64; 2]>) -> Result<Self> {
        check_len("gripper", self.len(), gripper.len())?;
        if let Some(frame) = gripper.iter().position(|g| !g.iter().all(|v| v.is_finite())) {
            return Err(ActionError::NonFinite {
                field: "gripper".into(),
                frame,
            });
        }
        self.gripper = Some(gripper);
        Ok(self)
    }

    /// Marks frames whose poses are unreliable; their steps count as padded (SPEC §3).
    pub fn with_valid(mut self, valid: Vec<bool>) -> Result<Self> {
        check_len("valid", self.len(), valid.len())?;
        self.valid = Some(valid);
        Ok(self)
    }

    pub fn len(&self) -> usize {
        self.head.len()
    }

    /// Always false: a track has at least one frame.
    pub fn is_empty(&self) -> bool {
        self.head.is_empty()
    }

    pub fn head(&self) -> &[Pose] {
        &self.head
    }
    pub fn left(&self) -> &[Pose] {
        &self.left
    }
    pub fn right(&self) -> &[Pose] {
        &self.right
    }
    pub fn gripper(&self) -> Option<&[[f64; 2]]> {
        self.gripper.as_deref()
    }
    pub fn valid_mask(&self) -> Option<&[bool]> {
        self.valid.as_deref()
    }

    /// Whether frame `t` has reliable poses.
    pub fn is_valid(&self, t: usize) -> bool {
        t < self.len() && self.valid.as_ref().is_none_or(|v| v[t])
    }

    /// Applies `f(side, pose)` to every wrist pose (side 0 = left, 1 = right): the 6-DoF human baseline's
    /// hand-to-gripper rotation, or a world-frame change together with [`PoseTrack::map_head`].
    pub fn map_wrists(mut self, f: impl Fn(usize, &Pose) -> Pose) -> Self {
        for (side, poses) in [&mut self.left, &mut self.right].into_iter().enumerate() {
            poses.iter_mut().for_each(|p| *p = f(side, p));
        }
        self
    }

    /// Applies `f` to every head-camera pose.
    pub fn map_head(mut self, f: impl Fn(&Pose) -> Pose) -> Self {
        self.head.iter_mut().for_each(|p| *p = f(p));
        self
    }
}
