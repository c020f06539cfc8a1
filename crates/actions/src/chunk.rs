//! Action chunks (SPEC §2–§3): for frame t and horizon k, steps i = 1..k of each component, row-major.
//!
//! - `wrist3d` (k×6): `t((T_wc[t])⁻¹·W[t+i]) − t((T_wc[t])⁻¹·W[t])`, left xyz then right xyz — the camera frame
//!   is the one at t for every i.
//! - `eef6d` (k×12): `(W[t])⁻¹·W[t+i]` as `x, y, z, roll, pitch, yaw` per arm, left then right.
//! - `gripper` (k×2): the signal at t+i, left then right.
//!
//! Past the last frame the last pose is held and the step is marked in `is_pad`; steps at frames whose
//! poses are invalid are padded too, and when frame t itself is invalid every step is (the chunk is
//! relative to W[t], so an unreliable W[t] spoils all of it).
//!
//! ```
//! use bridgevla_actions::{extract_chunk, ComponentSet, Pose, PoseTrack};
//! let head = vec![Pose::identity(); 2];
//! let left = vec![Pose::identity(), Pose::from_xyz_euler([0.1, 0.0, 0.0], [0.0; 3])];
//! let right = vec![Pose::identity(); 2];
//! let track = PoseTrack::new(head, left, right)?;
//! let chunk = extract_chunk(&track, 0, 2, ComponentSet::ALL.without(bridgevla_actions::Component::Gripper))?;
//! assert_eq!(chunk.wrist3d.as_deref().unwrap()[..6], [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]);
//! assert_eq!(chunk.is_pad, vec![false, true]); // frame 2 is past the end: held and padded
//! assert_eq!(chunk.wrist3d.as_deref().unwrap()[6..], [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]);
//! # Ok::<(), bridgevla_actions::ActionError>(())
//! ```

use crate::component::{Component, ComponentSet};
use crate::error::{ActionError, Result};
use crate::track::PoseTrack;

/// The components of one sample at one frame. Absent components are `None`.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionChunk {
    pub horizon: usize,
    /// k×6, row-major.
    pub wrist3d: Option<Vec<f64>>,
    /// k×12, row-major.
    pub eef6d: Option<Vec<f64>>,
    /// k×2, row-major.
    pub gripper: Option<Vec<f64>>,
    /// k entries; true where the step is past the end or at an invalid frame.
    pub is_pad: Vec<bool>,
}

impl ActionChunk {
    pub fn get(&self, c: Component) -> Option<&[f64]> {
        match c {
            Component::Wrist3d => self.wrist3d.as_deref(),
            Component::Eef6d => self.eef6d.as_deref(),
            Component::Gripper => self.gripper.as_deref(),
        }
    }

    pub fn get_mut(&mut self, c: Component) -> Option<&mut Vec<f64>> {
        match c {
            Component::Wrist3d => self.wrist3d.as_mut(),
            Component::Eef6d => self.eef6d.as_mut(),
            Component::Gripper => self.gripper.as_mut(),
        }
    }

    /// The components present in this chunk.
    pub fn components(&self) -> ComponentSet {
        Component::ALL
            .into_iter()
            .filter(|&c| self.get(c).is_some())
            .collect()
    }

    /// Number of steps that count (not padded).
    pub fn valid_steps(&self) -> usize {
        self.is_pad.iter().filter(|p| !**p).count()
    }
}

/// The padding mask of frame t's chunk.
pub fn pad_mask(track: &PoseTrack, t: usize, k: usize) -> Result<Vec<bool>> {
    check_frame(track, t, k)?;
    let anchor_ok = track.is_valid(t);
    Ok((1..=k).map(|i| !(anchor_ok && track.is_valid(t + i))).collect())
}

/// Whether frame t is a training sample: at least one of its k steps is valid (SPEC §3).
pub fn is_sample(track: &PoseTrack, t: usize, k: usize) -> Result<bool> {
    Ok(pad_mask(track, t, k)?.iter().any(|p| !p))
}

fn check_frame(track: &PoseTrack, t: usize, k: usize) -> Result<()> {
    if k == 0 {
        return Err(ActionError::ZeroHorizon);
    }
    if t >= track.len() {
        return Err(ActionError::FrameOutOfRange {
            frame: t,
            len: track.len(),
        });
    }
    Ok(())
}

/// The frame that step i of frame t reads (held at the last frame).
fn step_frame(track: &PoseTrack, t: usize, i: usize) -> usize {
    (t + i).min(track.len() - 1)
}

/// `wrist3d` of frame t: k×6.
pub fn wrist3d_chunk(track: &PoseTrack, t: usize, k: usize) -> Result<Vec<f64>> {
    check_frame(track, t, k)?;
    let cam_inv = track.head()[t].inverse();
    let mut out = Vec::with_capacity(k * 6);
    for i in 1..=k {
        let f = step_frame(track, t, i);
        for side in [track.left(), track.right()] {
            let d = (cam_inv * side[f]).translation() - (cam_inv * side[t]).translation();
            out.extend_from_slice(d.as_slice());
        }
    }
    Ok(out)
}

/// `eef6d` of frame t: k×12.
pub fn eef6d_chunk(track: &PoseTrack, t: usize, k: usize) -> Result<Vec<f64>> {
    check_frame(track, t, k)?;
    let mut out = Vec::with_capacity(k * 12);
    for i in 1..=k {
        let f = step_frame(track, t, i);
        for side in [track.left(), track.right()] {
            out.extend_from_slice(&side[t].relative(&side[f]).to_xyz_euler());
        }
    }
    Ok(out)
}

/// `gripper` of frame t: k×2. Errors when the episode carries no gripper signal.
pub fn gripper_chunk(track: &PoseTrack, t: usize, k: usize) -> Result<Vec<f64>> {
    check_frame(track, t, k)?;
    let g = track.gripper().ok_or_else(|| ActionError::ShapeMismatch {
        op: "gripper chunk".into(),
        expected: "an episode with a gripper or hand-closure signal".into(),
        got: "none".into(),
    })?;
    Ok((1..=k).flat_map(|i| g[step_frame(track, t, i)]).collect())
}

/// The requested components of frame t's chunk, with its padding mask.
pub fn extract_chunk(track: &PoseTrack, t: usize, k: usize, components: ComponentSet) -> Result<ActionChunk> {
    let is_pad = pad_mask(track, t, k)?;
    let get = |c: Component, f: fn(&PoseTrack, usize, usize) -> Result<Vec<f64>>| {
        components.contains(c).then(|| f(track, t, k)).transpose()
    };
    Ok(ActionChunk {
        horizon: k,
        wrist3d: get(Component::Wrist3d, wrist3d_chunk)?,
        eef6d: get(Component::Eef6d, eef6d_chunk)?,
        gripper: get(Component::Gripper, gripper_chunk)?,
        is_pad,
    })
}
