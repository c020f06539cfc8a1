//! Resampling a pose track to a fixed rate by timestamp (SPEC §2): linear interpolation of translations,
//! slerp of rotations (nalgebra), nearest frame for the gripper signal, validity and images.
//!
//! Output step j is at `timestamps[0] + j / hz`, for every such time not after the last timestamp. A resampled
//! frame is valid only if both source frames it interpolates are.
//!
//! ```
//! use bridgevla_actions::{resample, Pose, PoseTrack};
//! let left = vec![Pose::identity(), Pose::from_xyz_euler([0.3, 0.0, 0.0], [0.0; 3])];
//! let track = PoseTrack::new(vec![Pose::identity(); 2], left, vec![Pose::identity(); 2])?;
//! let r = resample(&track, &[0.0, 0.1], 30.0)?;
//! assert_eq!(r.track.len(), 4); // 0, 1/30, 2/30, 3/30 s
//! assert!((r.track.left()[1].translation().x - 0.1).abs() < 1e-12);
//! assert_eq!(r.source_frame, vec![0, 0, 1, 1]);
//! # Ok::<(), bridgevla_actions::ActionError>(())
//! ```

use crate::error::{ActionError, Result};
use crate::pose::Pose;
use crate::track::PoseTrack;

/// A track at the new rate, with the nearest source frame of every output step (to pick images).
#[derive(Debug, Clone, PartialEq)]
pub struct Resampled {
    pub track: PoseTrack,
    pub source_frame: Vec<usize>,
    pub timestamps: Vec<f64>,
}

fn interpolate(poses: &[Pose], i: usize, alpha: f64, field: &str) -> Result<Pose> {
    if alpha == 0.0 || i + 1 == poses.len() {
        return Ok(poses[i]);
    }
    // try_lerp_slerp picks the shorter of q and −q; None would mean antipodal quaternions, which that excludes,
    // but the error keeps a degenerate input from ever panicking.
    poses[i]
        .isometry()
        .try_lerp_slerp(poses[i + 1].isometry(), alpha, 1e-9)
        .map(Pose::from_isometry)
        .ok_or_else(|| {
            ActionError::Resample(format!(
                "{field}: no interpolation between frames {i} and {}",
                i + 1
            ))
        })
}

/// Resamples `track` (one timestamp per frame, seconds, strictly increasing) to `hz`.
pub fn resample(track: &PoseTrack, timestamps: &[f64], hz: f64) -> Result<Resampled> {
    if !(hz.is_finite() && hz > 0.0) {
        return Err(ActionError::Resample(format!("rate must be positive, got {hz}")));
    }
    if timestamps.len() != track.len() {
        return Err(ActionError::ShapeMismatch {
            op: "resample timestamps".into(),
            expected: format!("{} timestamps", track.len()),
            got: format!("{}", timestamps.len()),
        });
    }
    if let Some(i) = timestamps
        .windows(2)
        .position(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater) || !w[0].is_finite())
    {
        return Err(ActionError::Resample(format!(
            "timestamps must increase: frame {} at {} s, frame {} at {} s",
            i,
            timestamps[i],
            i + 1,
            timestamps[i + 1]
        )));
    }
    let (t0, t_end) = (timestamps[0], timestamps[timestamps.len() - 1]);
    // A small slack keeps the last frame when the duration is a whole number of periods up to rounding.
    let steps = ((t_end - t0) * hz + 1e-9).floor() as usize + 1;
    let (mut head, mut left, mut right) = (Vec::new(), Vec::new(), Vec::new());
    let (mut source_frame, mut valid, mut times) = (Vec::new(), Vec::new(), Vec::new());
    let mut i = 0;
    for j in 0..steps {
        let t = t0 + j as f64 / hz;
        while i + 1 < timestamps.len() && timestamps[i + 1] <= t {
            i += 1;
        }
        let alpha = if i + 1 < timestamps.len() {
            ((t - timestamps[i]) / (timestamps[i + 1] - timestamps[i])).clamp(0.0, 1.0)
        } else {
            0.0
        };
        head.push(interpolate(track.head(), i, alpha, "head_camera")?);
        left.push(interpolate(track.left(), i, alpha, "left_wrist")?);
        right.push(interpolate(track.right(), i, alpha, "right_wrist")?);
        let nearest = if alpha < 0.5 { i } else { i + 1 };
        source_frame.push(nearest);
        valid.push(track.is_valid(i) && (alpha == 0.0 || track.is_valid(i + 1)));
        times.push(t);
    }
    let mut out = PoseTrack::new(head, left, right)?;
    if let Some(g) = track.gripper() {
        out = out.with_gripper(source_frame.iter().map(|&f| g[f]).collect())?;
    }
    if track.valid_mask().is_some() {
        out = out.with_valid(valid)?;
    }
    Ok(Resampled {
        track: out,
        source_frame,
        timestamps: times,
    })
}
