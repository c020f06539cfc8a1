//! EgoDex reader (SPEC §7): `<split>/<task>/<i>.hdf5` with its `<i>.mp4` beside it.
//!
//! Datasets used (everything else is ignored, so partial files read as long as these exist):
//! - `/transforms/camera`, `/transforms/leftHand`, `/transforms/rightHand`: `(N, 4, 4)`
//!   camera/joint-to-world in the ARKit frame, already OpenCV-style for the camera (used as stored);
//! - `/camera/intrinsic`: `(3, 3)`;
//! - optional `/confidences/leftHand`, `/confidences/rightHand`: `(N,)`, a frame is valid when ≥ 0.5;
//! - optional `/transforms/{left,right}{ThumbTip,IndexFingerTip}`: `(N, 4, 4)`, for the hand-closure
//!   estimate (closed when thumb and index tips are closer than a threshold).
//!
//! The instruction is the root attribute `llm_description`, or `llm_description2` when `llm_type`
//! is "reversible" and `which_llm_description` is "2". Frames are 30 fps.

use std::path::{Path, PathBuf};

use bridgevla_actions::Pose;

use crate::episode::{Episode, FrameSource, Intrinsics, PoseRow, SourceKind, VideoSegment};
use crate::error::{DataError, Result, pose_error};

/// EgoDex's frame rate.
pub const EGODEX_FPS: f64 = 30.0;

/// Options of [`read_egodex`].
#[derive(Debug, Clone, PartialEq)]
pub struct EgoDexOptions {
    /// Estimate hand closure from the thumb–index tip distance (stored as the gripper).
    pub hand_closure: bool,
    /// Tips closer than this (metres) count as a closed hand.
    pub closure_distance_m: f64,
    /// Confidence below which a wrist pose is treated as padding.
    pub min_confidence: f32,
    /// Attach the mp4 beside the file (and check its frame count against the poses).
    pub video: bool,
}

impl Default for EgoDexOptions {
    fn default() -> Self {
        EgoDexOptions {
            hand_closure: false,
            closure_distance_m: 0.04,
            min_confidence: 0.5,
            video: true,
        }
    }
}

fn h5err(path: &Path, field: &str, e: impl std::fmt::Display) -> DataError {
    DataError::Hdf5 {
        path: path.into(),
        field: field.into(),
        message: e.to_string(),
    }
}

/// Reads an `(N, 4, 4)` transform dataset into `N` row-major matrices of 16 values.
fn read_transforms(file: &hdf5::File, path: &Path, name: &str) -> Result<Vec<[f64; 16]>> {
    let ds = file.dataset(name).map_err(|e| {
        if file.link_exists(name) {
            h5err(path, name, e)
        } else {
            DataError::MissingField {
                path: path.into(),
                field: name.into(),
            }
        }
    })?;
    let shape = ds.shape();
    if shape.len() != 3 || shape[1] != 4 || shape[2] != 4 {
        return Err(DataError::BadShape {
            path: path.into(),
            field: name.into(),
            expected: "(N, 4, 4)".into(),
            got: format!("{shape:?}"),
        });
    }
    let raw: Vec<f64> = ds.read_raw().map_err(|e| h5err(path, name, e))?;
    Ok(raw
        .chunks_exact(16)
        .map(|c| c.try_into().expect("chunks of 16"))
        .collect())
}

fn to_rows(path: &Path, field: &str, mats: &[[f64; 16]]) -> Result<Vec<PoseRow>> {
    mats.iter()
        .enumerate()
        .map(|(frame, m)| {
            let p = Pose::from_row_major(m).map_err(|e| pose_error(path, field, frame, e))?;
            Ok(p.to_xyz_quat().map(|v| v as f32))
        })
        .collect()
}

fn read_string_attr(file: &hdf5::File, name: &str) -> Option<String> {
    let a = file.attr(name).ok()?;
    if let Ok(s) = a.read_scalar::<hdf5::types::VarLenUnicode>() {
        return Some(s.as_str().to_string());
    }
    if let Ok(s) = a.read_scalar::<hdf5::types::VarLenAscii>() {
        return Some(s.as_str().to_string());
    }
    if let Ok(v) = a.read_scalar::<i64>() {
        return Some(v.to_string());
    }
    None
}

/// The task instruction of an EgoDex file, by its attribute rules.
fn instruction(file: &hdf5::File, path: &Path) -> Result<String> {
    let reversible = read_string_attr(file, "llm_type").is_some_and(|t| t == "reversible");
    let second = read_string_attr(file, "which_llm_description").is_some_and(|w| w.trim() == "2");
    let key = if reversible && second {
        "llm_description2"
    } else {
        "llm_description"
    };
    read_string_attr(file, key).ok_or_else(|| DataError::MissingField {
        path: path.into(),
        field: format!("@{key}"),
    })
}

/// Reads one EgoDex episode. The video (if wanted and present) is attached lazily; a frame-count
/// mismatch between poses and video is an error naming both.
pub fn read_egodex(hdf5_path: &Path, opts: &EgoDexOptions) -> Result<Episode> {
    let path = hdf5_path;
    let file = hdf5::File::open(path).map_err(|e| h5err(path, "<file>", e))?;
    let head = read_transforms(&file, path, "transforms/camera")?;
    let left = read_transforms(&file, path, "transforms/leftHand")?;
    let right = read_transforms(&file, path, "transforms/rightHand")?;
    let n = head.len();
    for (name, m) in [("transforms/leftHand", &left), ("transforms/rightHand", &right)] {
        if m.len() != n {
            return Err(DataError::FrameCountMismatch {
                path: path.into(),
                field: name.into(),
                reference: "transforms/camera".into(),
                expected: n,
                got: m.len(),
            });
        }
    }
    let mut ep = Episode::new(SourceKind::HumanWild, EGODEX_FPS, instruction(&file, path)?);
    ep.head_camera = to_rows(path, "transforms/camera", &head)?;
    ep.left_wrist = to_rows(path, "transforms/leftHand", &left)?;
    ep.right_wrist = to_rows(path, "transforms/rightHand", &right)?;

    let kname = "camera/intrinsic";
    let k: Vec<f64> = file
        .dataset(kname)
        .map_err(|_| DataError::MissingField {
            path: path.into(),
            field: kname.into(),
        })?
        .read_raw()
        .map_err(|e| h5err(path, kname, e))?;
    if k.len() != 9 || k.iter().any(|v| !v.is_finite()) {
        return Err(DataError::BadShape {
            path: path.into(),
            field: kname.into(),
            expected: "3×3 finite".into(),
            got: format!("{} values", k.len()),
        });
    }
    // EgoDex video is 1920×1080; the real size replaces this once the video is probed.
    let mut intr = Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        width: 1920,
        height: 1080,
    };

    let conf = |name: &str| -> Result<Option<Vec<f32>>> {
        if !file.link_exists(name) {
            return Ok(None);
        }
        let v: Vec<f32> = file
            .dataset(name)
            .and_then(|d| d.read_raw())
            .map_err(|e| h5err(path, name, e))?;
        if v.len() != n {
            return Err(DataError::FrameCountMismatch {
                path: path.into(),
                field: name.into(),
                reference: "transforms/camera".into(),
                expected: n,
                got: v.len(),
            });
        }
        Ok(Some(v))
    };
    let (cl, cr) = (conf("confidences/leftHand")?, conf("confidences/rightHand")?);
    // Always a mask (all valid without confidences), so files with and without confidences
    // convert into one dataset with one schema.
    let ok = |c: &Option<Vec<f32>>, i: usize| c.as_ref().is_none_or(|c| c[i] >= opts.min_confidence);
    ep.valid = Some((0..n).map(|i| [ok(&cl, i), ok(&cr, i)]).collect());

    if opts.hand_closure {
        let tips = [
            "transforms/leftThumbTip",
            "transforms/leftIndexFingerTip",
            "transforms/rightThumbTip",
            "transforms/rightIndexFingerTip",
        ];
        if tips.iter().all(|t| file.link_exists(t)) {
            let m: Vec<Vec<[f64; 16]>> = tips
                .iter()
                .map(|t| read_transforms(&file, path, t))
                .collect::<Result<_>>()?;
            if let Some((t, got)) = tips.iter().zip(&m).find(|(_, v)| v.len() != n) {
                return Err(DataError::FrameCountMismatch {
                    path: path.into(),
                    field: t.to_string(),
                    reference: "transforms/camera".into(),
                    expected: n,
                    got: got.len(),
                });
            }
            let dist = |a: &[f64; 16], b: &[f64; 16]| {
                ((a[3] - b[3]).powi(2) + (a[7] - b[7]).powi(2) + (a[11] - b[11]).powi(2)).sqrt()
            };
            let closed = |d: f64| if d < opts.closure_distance_m { 1.0 } else { 0.0 };
            ep.gripper = Some(
                (0..n)
                    .map(|i| [closed(dist(&m[0][i], &m[1][i])), closed(dist(&m[2][i], &m[3][i]))])
                    .collect(),
            );
        }
    }

    if opts.video {
        let mp4 = path.with_extension("mp4");
        if mp4.exists() {
            let info = crate::video::probe(&mp4)?;
            if info.frames != n {
                return Err(DataError::FrameCountMismatch {
                    path: mp4,
                    field: "video frames".into(),
                    reference: format!("transforms/camera in {}", path.display()),
                    expected: n,
                    got: info.frames,
                });
            }
            intr.width = info.width;
            intr.height = info.height;
            ep.cameras.head = Some(FrameSource::Video(VideoSegment {
                path: mp4,
                from_timestamp: 0.0,
                timestamps: ep.all_timestamps().into(),
            }));
        }
    }
    ep.head_intrinsics = Some(intr);
    ep.validate(path)?;
    Ok(ep)
}

/// Frame count of an EgoDex file from the shape of `/transforms/camera`, without reading poses
/// (the loader sizes hundreds of thousands of files this way).
pub fn frame_count(path: &Path) -> Result<usize> {
    let file = hdf5::File::open(path).map_err(|e| h5err(path, "<file>", e))?;
    let ds = file
        .dataset("transforms/camera")
        .map_err(|_| DataError::MissingField {
            path: path.into(),
            field: "transforms/camera".into(),
        })?;
    Ok(ds.shape().first().copied().unwrap_or(0))
}

/// All `.hdf5` files under `root` (or `root` itself when it is one), sorted.
pub fn find_egodex_files(root: &Path) -> Result<Vec<PathBuf>> {
    if root.is_file() {
        return Ok(vec![root.to_path_buf()]);
    }
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).map_err(|e| DataError::io(&d, e))? {
            let p = entry.map_err(|e| DataError::io(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == "hdf5") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}
