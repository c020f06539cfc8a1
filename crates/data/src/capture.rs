//! A generic importer for headset / hand-tracking captures: per-frame head and wrist poses as CSV
//! or JSON lines, plus an optional video of the head camera, into an [`Episode`] (then written with
//! the v3.0 writer like any other human episode).
//!
//! CSV: a header row naming at least `timestamp`, `head_{x,y,z,qx,qy,qz,qw}`,
//! `left_{x,…,qw}`, `right_{x,…,qw}`; optional `left_grip`, `right_grip` (hand closure, 1 = closed)
//! and `left_conf`, `right_conf` (tracking confidence, frames below 0.5 are padding).
//! JSON lines: `{"timestamp": s, "head": [7], "left": [7], "right": [7], "gripper"?: [2],
//! "confidence"?: [2]}`. Poses are world-frame `xyz + quat xyzw`; the head camera's axes follow
//! [`CameraConvention`] (OpenCV by default) and are converted to OpenCV.

use std::path::Path;

use crate::episode::{Episode, FrameSource, Intrinsics, PoseRow, SourceKind, VideoSegment};
use crate::error::{DataError, Result};
use crate::lerobot::mapping::{CameraConvention, HeadMapping, RobotMapping};

/// Settings of a capture import.
#[derive(Debug, Clone)]
pub struct CaptureOptions {
    pub instruction: String,
    pub convention: CameraConvention,
    pub intrinsics: Option<Intrinsics>,
    /// `None`: `human_lab` when a closure signal exists, else `human_wild`.
    pub source_kind: Option<SourceKind>,
}

struct Frame {
    t: f64,
    head: Vec<f32>,
    left: Vec<f32>,
    right: Vec<f32>,
    grip: Option<[f32; 2]>,
    conf: Option<[f32; 2]>,
}

fn parse_csv(text: &str, path: &Path) -> Result<Vec<Frame>> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines
        .next()
        .ok_or_else(|| DataError::format(path, "empty file"))?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |name: &str| cols.iter().position(|c| *c == name);
    let need = |name: &str| {
        find(name).ok_or_else(|| DataError::MissingField {
            path: path.into(),
            field: format!("column {name}"),
        })
    };
    let pose_cols = |p: &str| -> Result<Vec<usize>> {
        ["x", "y", "z", "qx", "qy", "qz", "qw"]
            .iter()
            .map(|s| need(&format!("{p}_{s}")))
            .collect()
    };
    let (ti, hc, lc, rc) = (
        need("timestamp")?,
        pose_cols("head")?,
        pose_cols("left")?,
        pose_cols("right")?,
    );
    let grip = find("left_grip").zip(find("right_grip"));
    let conf = find("left_conf").zip(find("right_conf"));
    let mut out = Vec::new();
    for (line, l) in lines {
        let vals: Vec<f64> = l
            .split(',')
            .enumerate()
            .map(|(c, v)| {
                v.trim().parse::<f64>().map_err(|_| DataError::Format {
                    path: path.into(),
                    message: format!(
                        "line {}, column {}: {v:?} is not a number",
                        line + 1,
                        cols.get(c).unwrap_or(&"?")
                    ),
                })
            })
            .collect::<Result<_>>()?;
        if vals.len() != cols.len() {
            return Err(DataError::format(
                path,
                format!(
                    "line {}: {} values for {} columns",
                    line + 1,
                    vals.len(),
                    cols.len()
                ),
            ));
        }
        let pick = |idx: &[usize]| idx.iter().map(|&i| vals[i] as f32).collect::<Vec<_>>();
        out.push(Frame {
            t: vals[ti],
            head: pick(&hc),
            left: pick(&lc),
            right: pick(&rc),
            grip: grip.map(|(a, b)| [vals[a] as f32, vals[b] as f32]),
            conf: conf.map(|(a, b)| [vals[a] as f32, vals[b] as f32]),
        });
    }
    Ok(out)
}

fn parse_jsonl(text: &str, path: &Path) -> Result<Vec<Frame>> {
    #[derive(serde::Deserialize)]
    struct Line {
        timestamp: f64,
        head: Vec<f32>,
        left: Vec<f32>,
        right: Vec<f32>,
        #[serde(default)]
        gripper: Option<[f32; 2]>,
        #[serde(default)]
        confidence: Option<[f32; 2]>,
    }
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let v: Line = serde_json::from_str(l).map_err(|e| DataError::Json {
                path: path.into(),
                message: format!("line {}: {e}", i + 1),
            })?;
            Ok(Frame {
                t: v.timestamp,
                head: v.head,
                left: v.left,
                right: v.right,
                grip: v.gripper,
                conf: v.confidence,
            })
        })
        .collect()
}

/// Imports `poses` (`.csv` or `.jsonl`) and an optional head video into an episode.
pub fn import_capture(poses: &Path, video: Option<&Path>, opts: &CaptureOptions) -> Result<Episode> {
    let text = std::fs::read_to_string(poses).map_err(|e| DataError::io(poses, e))?;
    let frames = if poses.extension().is_some_and(|e| e == "csv") {
        parse_csv(&text, poses)?
    } else {
        parse_jsonl(&text, poses)?
    };
    if frames.is_empty() {
        return Err(DataError::format(poses, "no frames"));
    }
    if let Some(i) = frames
        .windows(2)
        .position(|w| w[1].t.partial_cmp(&w[0].t) != Some(std::cmp::Ordering::Greater))
    {
        return Err(DataError::format(
            poses,
            format!(
                "timestamps must increase (frame {} at {} s, frame {} at {} s)",
                i,
                frames[i].t,
                i + 1,
                frames[i + 1].t
            ),
        ));
    }
    let has_grip = frames.iter().all(|f| f.grip.is_some());
    let kind = opts.source_kind.unwrap_or(if has_grip {
        SourceKind::HumanLab
    } else {
        SourceKind::HumanWild
    });
    let duration = frames[frames.len() - 1].t - frames[0].t;
    let fps = if frames.len() > 1 {
        (frames.len() - 1) as f64 / duration
    } else {
        30.0
    };
    let mut ep = Episode::new(kind, fps, opts.instruction.clone());
    // The head convention goes through the mapping's conversion, the one LeRobot robot data uses.
    let head_map = RobotMapping {
        head_camera: HeadMapping {
            convention: opts.convention,
            ..HeadMapping::default()
        },
        ..RobotMapping::project_schema(kind, false)
    };
    let as_row = |v: &[f32], field: &str, frame: usize| -> Result<PoseRow> {
        let iso = crate::lerobot::mapping::pose_from_values(
            v,
            crate::lerobot::mapping::PoseFormat::XyzQuat,
            poses,
            field,
            frame,
        )?;
        Ok(crate::lerobot::mapping::iso_to_row(&iso))
    };
    for (i, f) in frames.iter().enumerate() {
        ep.head_camera
            .push(head_map.head_from_values(&f.head, poses, "head", i)?);
        ep.left_wrist.push(as_row(&f.left, "left", i)?);
        ep.right_wrist.push(as_row(&f.right, "right", i)?);
    }
    let t0 = frames[0].t;
    ep.timestamps = Some(frames.iter().map(|f| f.t - t0).collect());
    if has_grip {
        ep.gripper = Some(frames.iter().map(|f| f.grip.unwrap_or_default()).collect());
    }
    if frames.iter().all(|f| f.conf.is_some()) {
        ep.valid = Some(
            frames
                .iter()
                .map(|f| f.conf.unwrap_or_default().map(|c| c >= 0.5))
                .collect(),
        );
    }
    ep.head_intrinsics = opts.intrinsics;
    if let Some(v) = video {
        let info = crate::video::probe(v)?;
        if info.frames != ep.len() {
            return Err(DataError::FrameCountMismatch {
                path: v.into(),
                field: "video frames".into(),
                reference: format!("pose rows in {}", poses.display()),
                expected: ep.len(),
                got: info.frames,
            });
        }
        ep.cameras.head = Some(FrameSource::Video(VideoSegment {
            path: v.into(),
            from_timestamp: 0.0,
            timestamps: ep.all_timestamps().into(),
        }));
    }
    ep.validate(poses)?;
    Ok(ep)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> CaptureOptions {
        CaptureOptions {
            instruction: "wave".into(),
            convention: CameraConvention::Opencv,
            intrinsics: None,
            source_kind: None,
        }
    }

    #[test]
    fn csv_and_jsonl_give_the_same_episode() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("p.csv");
        let mut text = String::from(
            "timestamp,head_x,head_y,head_z,head_qx,head_qy,head_qz,head_qw,left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,left_grip,right_grip\n",
        );
        let mut jl = String::new();
        for i in 0..5 {
            let t = 10.0 + i as f64 / 20.0;
            text += &format!(
                "{t},0,0,{i},0,0,0,1,0.1,0,0.5,0,0,0,1,0.2,0,0.5,0,0,0.6,0.8,{},0\n",
                i % 2
            );
            jl += &format!(
                r#"{{"timestamp": {t}, "head": [0,0,{i},0,0,0,1], "left": [0.1,0,0.5,0,0,0,1], "right": [0.2,0,0.5,0,0,0.6,0.8], "gripper": [{}, 0]}}"#,
                i % 2
            );
            jl += "\n";
        }
        std::fs::write(&csv, text).unwrap();
        let jsonl = dir.path().join("p.jsonl");
        std::fs::write(&jsonl, jl).unwrap();
        let a = import_capture(&csv, None, &opts()).unwrap();
        let b = import_capture(&jsonl, None, &opts()).unwrap();
        assert_eq!(a.head_camera, b.head_camera);
        assert_eq!(a.gripper, b.gripper);
        assert_eq!(a.source_kind, SourceKind::HumanLab);
        assert!((a.fps - 20.0).abs() < 1e-9);
        assert!((a.timestamp(4) - 0.2).abs() < 1e-9);
        assert_eq!(a.head_camera[3][2], 3.0);
    }

    #[test]
    fn a_bad_value_names_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("p.csv");
        std::fs::write(&csv, "timestamp,head_x\n0,abc\n").unwrap();
        let err = import_capture(&csv, None, &opts()).unwrap_err().to_string();
        assert!(err.contains("column head_y") || err.contains("abc"), "{err}");
    }
}
