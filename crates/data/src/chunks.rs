//! Episodes to action chunks, through the action library (SPEC §2–§3): an [`Episode`]'s pose rows
//! become a `PoseTrack` (a frame is valid only when both wrists are), optionally resampled by
//! timestamp to an `action_hz`, and `extract_chunk` gives `wrist3d` k×6, `eef6d` k×12, `gripper`
//! k×2 and `is_pad` k. [`chunk_json`] is the `dataset actions` output object of SPEC §8.

use std::path::Path;

use bridgevla_actions::{
    ActionChunk, Component, ComponentSet, HumanActions, Pose, PoseTrack, extract_chunk, resample,
};
use serde_json::{Value, json};

use crate::episode::{Episode, PoseRow};
use crate::error::{DataError, Result, pose_error};

fn poses(path: &Path, field: &str, rows: &[PoseRow]) -> Result<Vec<Pose>> {
    rows.iter()
        .enumerate()
        .map(|(frame, r)| {
            let v: Vec<f64> = r.iter().map(|&x| x as f64).collect();
            Pose::from_xyz_quat(&v).map_err(|e| pose_error(path, field, frame, e))
        })
        .collect()
}

/// The episode's poses as the action library's track. `path` names the source in errors.
pub fn pose_track(ep: &Episode, path: &Path) -> Result<PoseTrack> {
    let act = |source| DataError::Action {
        path: path.into(),
        source,
    };
    let mut track = PoseTrack::new(
        poses(path, "observation.pose.head_camera", &ep.head_camera)?,
        poses(path, "observation.pose.left_wrist", &ep.left_wrist)?,
        poses(path, "observation.pose.right_wrist", &ep.right_wrist)?,
    )
    .map_err(act)?;
    if let Some(g) = &ep.gripper {
        track = track
            .with_gripper(g.iter().map(|r| [r[0] as f64, r[1] as f64]).collect())
            .map_err(act)?;
    }
    if let Some(v) = &ep.valid {
        track = track
            .with_valid(v.iter().map(|m| m[0] && m[1]).collect())
            .map_err(act)?;
    }
    Ok(track)
}

/// The components this episode supervises by default: its source kind's (bridging treatment),
/// without `gripper` when it has no gripper signal.
pub fn default_components(ep: &Episode) -> ComponentSet {
    components_for(ep, HumanActions::Bridging)
}

/// The components this episode supervises under a treatment of human actions (the 6-DoF human
/// baseline of paper Table 3 supervises `eef6d` instead of `wrist3d`).
pub fn components_for(ep: &Episode, human: HumanActions) -> ComponentSet {
    let set = ep.source_kind.supervision(human).components;
    if ep.gripper.is_none() {
        set.without(Component::Gripper)
    } else {
        set
    }
}

/// A track ready for chunking: at the dataset's own frames, or resampled to `action_hz`.
pub fn chunk_track(ep: &Episode, path: &Path, action_hz: Option<f64>) -> Result<PoseTrack> {
    let track = pose_track(ep, path)?;
    match action_hz {
        None => Ok(track),
        Some(hz) => resample(&track, &ep.all_timestamps(), hz)
            .map(|r| r.track)
            .map_err(|source| DataError::Action {
                path: path.into(),
                source,
            }),
    }
}

/// A track at `action_hz` and the source frame of each of its steps (the nearest by timestamp, as the
/// loader picks images); at the dataset's own rate the frames are the steps.
pub fn track_at_rate(ep: &Episode, path: &Path, action_hz: f64) -> Result<(PoseTrack, Vec<usize>)> {
    let track = pose_track(ep, path)?;
    if (ep.fps - action_hz).abs() < 1e-6 {
        let n = track.len();
        return Ok((track, (0..n).collect()));
    }
    let r = resample(&track, &ep.all_timestamps(), action_hz).map_err(|source| DataError::Action {
        path: path.into(),
        source,
    })?;
    Ok((r.track, r.source_frame))
}

/// The chunk of step `t` with horizon `k`; with `action_hz`, `t` and the steps count at that rate.
pub fn chunk_at(
    ep: &Episode,
    path: &Path,
    t: usize,
    k: usize,
    action_hz: Option<f64>,
    components: ComponentSet,
) -> Result<ActionChunk> {
    let track = chunk_track(ep, path, action_hz)?;
    extract_chunk(&track, t, k, components).map_err(|source| DataError::Action {
        path: path.into(),
        source,
    })
}

/// `{"wrist3d": [[6] × k] | null, "eef6d": [[12] × k] | null, "gripper": [[2] × k] | null, "is_pad": [k]}`.
pub fn chunk_json(chunk: &ActionChunk) -> Value {
    let rows = |c: Component| -> Value {
        match chunk.get(c) {
            Some(v) => Value::Array(v.chunks(c.dim()).map(|r| json!(r)).collect()),
            None => Value::Null,
        }
    };
    json!({
        "wrist3d": rows(Component::Wrist3d),
        "eef6d": rows(Component::Eef6d),
        "gripper": rows(Component::Gripper),
        "is_pad": chunk.is_pad,
    })
}
