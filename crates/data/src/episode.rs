//! The in-memory episode every reader produces and every writer consumes (SPEC §2, §7).
//!
//! Shapes, for an episode of `n` frames:
//! - `head_camera`, `left_wrist`, `right_wrist`: `n × [f32; 7]` = `x, y, z, qx, qy, qz, qw`, world
//!   frame; the head camera is camera-to-world with OpenCV axes (x right, y down, z forward).
//! - `gripper`: optional `n × [f32; 2]` (left, right), 1 = closed, 0 = open (robot gripper or human
//!   hand closure).
//! - `valid`: optional `n × [bool; 2]` (left, right wrist); `false` marks a frame whose wrist pose is
//!   untrustworthy (EgoDex confidence < 0.5) and is treated as padding by the action library.
//! - `cameras`: head, left-wrist and right-wrist streams of `n` RGB frames each, decoded lazily.
//! - `extra`: other per-frame float vectors carried through unchanged (e.g. `observation.state`).
//!
//! ```
//! use bridgevla_data::episode::{Episode, SourceKind};
//! let mut ep = Episode::new(SourceKind::HumanWild, 30.0, "pick up the cup");
//! let id = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
//! ep.push_frame(id, id, id);
//! ep.push_frame(id, id, id);
//! assert_eq!(ep.len(), 2);
//! assert_eq!(ep.timestamp(1), 1.0 / 30.0);
//! ep.validate("mem").unwrap();
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};
use crate::image::{RgbImage, decode_image};

/// One pose row: `x, y, z, qx, qy, qz, qw` (metres; quaternion xyzw, as LeRobot and SPEC §7 store it).
pub type PoseRow = [f32; 7];

/// Where an episode comes from (`human_wild`, `human_lab`, `robot`); the action library owns it.
pub use bridgevla_actions::SourceKind;

/// Head-camera pinhole intrinsics in pixels, for images of `width × height`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

/// The three camera views of SPEC §4, in prefix order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum View {
    Head,
    LeftWrist,
    RightWrist,
}

impl View {
    /// All views in prefix order.
    pub const ALL: [View; 3] = [View::Head, View::LeftWrist, View::RightWrist];

    /// The LeRobot feature key of this view in the project's schema.
    pub fn feature_key(self) -> &'static str {
        match self {
            View::Head => "observation.images.head",
            View::LeftWrist => "observation.images.left_wrist",
            View::RightWrist => "observation.images.right_wrist",
        }
    }
}

/// A video file segment holding one episode's frames of one view.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoSegment {
    pub path: PathBuf,
    /// Timestamp (seconds) of the episode's frame 0 inside the file (LeRobot v3.0 packs episodes).
    pub from_timestamp: f64,
    /// Frame timestamps relative to frame 0, one per frame of the episode.
    pub timestamps: Arc<[f64]>,
}

/// Where a view's frames come from. Decoding happens on access, so an episode can be opened for its
/// poses without touching pixels.
#[derive(Debug, Clone)]
pub enum FrameSource {
    /// Already decoded frames.
    Decoded(Arc<[RgbImage]>),
    /// PNG (or JPEG) bytes per frame (LeRobot `image` features), decoded on access.
    Png {
        path: PathBuf,
        field: String,
        frames: Arc<[Vec<u8>]>,
    },
    /// Frames of a video segment, decoded through FFmpeg by timestamp.
    Video(VideoSegment),
}

impl FrameSource {
    /// Number of frames.
    pub fn len(&self) -> usize {
        match self {
            FrameSource::Decoded(f) => f.len(),
            FrameSource::Png { frames, .. } => frames.len(),
            FrameSource::Video(v) => v.timestamps.len(),
        }
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Decodes frame `i`.
    pub fn frame(&self, i: usize) -> Result<RgbImage> {
        Ok(self.frames(&[i])?.remove(0))
    }

    /// Decodes the given frames (sorted or not), in the order asked. Video decodes sequentially
    /// from the nearest keyframe, so asking for several frames at once is much cheaper.
    pub fn frames(&self, indices: &[usize]) -> Result<Vec<RgbImage>> {
        let n = self.len();
        if let Some(&bad) = indices.iter().find(|&&i| i >= n) {
            return Err(DataError::Invalid {
                what: "frame source".into(),
                message: format!("frame {bad} out of range ({n} frames)"),
            });
        }
        match self {
            FrameSource::Decoded(f) => Ok(indices.iter().map(|&i| f[i].clone()).collect()),
            FrameSource::Png { path, field, frames } => indices
                .iter()
                .map(|&i| {
                    decode_image(&frames[i]).map_err(|message| DataError::Image {
                        path: path.clone(),
                        field: field.clone(),
                        frame: i,
                        message,
                    })
                })
                .collect(),
            FrameSource::Video(seg) => crate::video::decode_segment_frames(seg, indices),
        }
    }
}

/// The camera streams of an episode; `None` where the view was not recorded (human wrists).
#[derive(Debug, Clone, Default)]
pub struct Cameras {
    pub head: Option<FrameSource>,
    pub left_wrist: Option<FrameSource>,
    pub right_wrist: Option<FrameSource>,
}

impl Cameras {
    /// The stream of one view.
    pub fn get(&self, view: View) -> Option<&FrameSource> {
        match view {
            View::Head => self.head.as_ref(),
            View::LeftWrist => self.left_wrist.as_ref(),
            View::RightWrist => self.right_wrist.as_ref(),
        }
    }

    /// Sets the stream of one view.
    pub fn set(&mut self, view: View, source: Option<FrameSource>) {
        match view {
            View::Head => self.head = source,
            View::LeftWrist => self.left_wrist = source,
            View::RightWrist => self.right_wrist = source,
        }
    }
}

/// One recorded episode (human or robot), see the module docs for shapes.
#[derive(Debug, Clone)]
pub struct Episode {
    pub source_kind: SourceKind,
    /// Frames per second of the recording.
    pub fps: f64,
    pub instruction: String,
    pub head_camera: Vec<PoseRow>,
    pub left_wrist: Vec<PoseRow>,
    pub right_wrist: Vec<PoseRow>,
    pub gripper: Option<Vec<[f32; 2]>>,
    pub valid: Option<Vec<[bool; 2]>>,
    /// Per-frame timestamps in seconds from frame 0; `None` means `i / fps`.
    pub timestamps: Option<Vec<f64>>,
    pub head_intrinsics: Option<Intrinsics>,
    pub cameras: Cameras,
    /// Other per-frame float features, stored as-is by the writer (name → `n` rows of equal length).
    pub extra: BTreeMap<String, Vec<Vec<f32>>>,
}

impl Episode {
    /// An empty episode; fill it with [`Episode::push_frame`] or by setting the fields.
    pub fn new(source_kind: SourceKind, fps: f64, instruction: impl Into<String>) -> Self {
        Episode {
            source_kind,
            fps,
            instruction: instruction.into(),
            head_camera: Vec::new(),
            left_wrist: Vec::new(),
            right_wrist: Vec::new(),
            gripper: None,
            valid: None,
            timestamps: None,
            head_intrinsics: None,
            cameras: Cameras::default(),
            extra: BTreeMap::new(),
        }
    }

    /// Appends one frame's three poses.
    pub fn push_frame(&mut self, head_camera: PoseRow, left_wrist: PoseRow, right_wrist: PoseRow) {
        self.head_camera.push(head_camera);
        self.left_wrist.push(left_wrist);
        self.right_wrist.push(right_wrist);
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.head_camera.len()
    }

    /// Whether the episode has no frames.
    pub fn is_empty(&self) -> bool {
        self.head_camera.is_empty()
    }

    /// Timestamp of frame `i` in seconds from frame 0.
    pub fn timestamp(&self, i: usize) -> f64 {
        match &self.timestamps {
            Some(ts) => ts[i],
            None => i as f64 / self.fps,
        }
    }

    /// All frame timestamps.
    pub fn all_timestamps(&self) -> Vec<f64> {
        (0..self.len()).map(|i| self.timestamp(i)).collect()
    }

    /// Checks frame counts, finiteness and unit quaternions; `path` names the source in errors.
    /// Quaternions whose norm is within 1e-3 of one are accepted (they are renormalized on use).
    pub fn validate(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let n = self.len();
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(DataError::format(
                path,
                format!("fps must be positive, got {}", self.fps),
            ));
        }
        let counts = [
            ("observation.pose.left_wrist", self.left_wrist.len()),
            ("observation.pose.right_wrist", self.right_wrist.len()),
            ("observation.gripper", self.gripper.as_ref().map_or(n, Vec::len)),
            ("valid", self.valid.as_ref().map_or(n, Vec::len)),
            ("timestamp", self.timestamps.as_ref().map_or(n, Vec::len)),
        ];
        let views = View::ALL
            .iter()
            .filter_map(|&v| self.cameras.get(v).map(|s| (v.feature_key(), s.len())));
        let extras = self.extra.iter().map(|(k, v)| (k.as_str(), v.len()));
        for (field, got) in counts.into_iter().chain(views).chain(extras) {
            if got != n {
                return Err(DataError::FrameCountMismatch {
                    path: path.into(),
                    field: field.into(),
                    reference: "observation.pose.head_camera".into(),
                    expected: n,
                    got,
                });
            }
        }
        for (field, rows) in [
            ("observation.pose.head_camera", &self.head_camera),
            ("observation.pose.left_wrist", &self.left_wrist),
            ("observation.pose.right_wrist", &self.right_wrist),
        ] {
            for (frame, row) in rows.iter().enumerate() {
                check_pose_row(path, field, frame, row)?;
            }
        }
        if let Some(g) = &self.gripper
            && let Some(frame) = g.iter().position(|r| r.iter().any(|x| !x.is_finite()))
        {
            return Err(DataError::NonFinite {
                path: path.into(),
                field: "observation.gripper".into(),
                frame,
            });
        }
        Ok(())
    }
}

/// Checks one `xyz + quat` row: finite, and a quaternion within 1e-3 of unit norm.
pub fn check_pose_row(path: &Path, field: &str, frame: usize, row: &PoseRow) -> Result<()> {
    if row.iter().any(|x| !x.is_finite()) {
        return Err(DataError::NonFinite {
            path: path.into(),
            field: field.into(),
            frame,
        });
    }
    let norm = row[3..]
        .iter()
        .map(|&q| (q as f64) * (q as f64))
        .sum::<f64>()
        .sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(DataError::BadPose {
            path: path.into(),
            field: field.into(),
            frame,
            message: format!("quaternion norm {norm:.6} is not within 1e-3 of 1"),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(n: usize) -> Episode {
        let mut e = Episode::new(SourceKind::Robot, 10.0, "t");
        let id = [0., 0., 0., 0., 0., 0., 1.];
        for _ in 0..n {
            e.push_frame(id, id, id);
        }
        e
    }

    #[test]
    fn validate_names_the_frame_of_a_nan_pose() {
        let mut e = ep(3);
        e.right_wrist[2][1] = f32::NAN;
        let err = e.validate("x.parquet").unwrap_err().to_string();
        assert!(
            err.contains("x.parquet") && err.contains("right_wrist") && err.contains("frame 2"),
            "{err}"
        );
    }

    #[test]
    fn validate_rejects_frame_count_mismatch() {
        let mut e = ep(3);
        e.gripper = Some(vec![[0.0, 1.0]; 2]);
        let err = e.validate("x").unwrap_err();
        assert!(
            matches!(
                err,
                DataError::FrameCountMismatch {
                    expected: 3,
                    got: 2,
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn validate_rejects_non_unit_quaternion() {
        let mut e = ep(2);
        e.head_camera[1] = [0., 0., 0., 0., 0., 0., 1.01];
        assert!(matches!(
            e.validate("x").unwrap_err(),
            DataError::BadPose { frame: 1, .. }
        ));
    }
}
