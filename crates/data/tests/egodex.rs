//! The EgoDex reader against the fixtures of `tools/data/make_egodex_fixture.py` (numpy/scipy
//! reference chunks), the camera convention through a projection test on a video the test encodes,
//! and bad inputs: truncated file, missing dataset, NaN pose, video/pose frame-count mismatch.

use std::path::{Path, PathBuf};

use bridgevla_actions::{Component, ComponentSet};
use bridgevla_data::DataError;
use bridgevla_data::chunks::{chunk_at, default_components};
use bridgevla_data::egodex::{EgoDexOptions, read_egodex};
use bridgevla_data::image::RgbImage;
use bridgevla_data::video::encode_frames;
use serde_json::Value;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/egodex")
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixtures().join("expected.json")).unwrap()).unwrap()
}

fn no_video() -> EgoDexOptions {
    EgoDexOptions {
        video: false,
        ..EgoDexOptions::default()
    }
}

fn angle_close(a: f64, b: f64, tol: f64) -> bool {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d) < tol
}

#[test]
fn chunks_match_the_numpy_reference() {
    let exp = expected();
    for ep_exp in exp["episodes"].as_array().unwrap() {
        let path = fixtures().join(ep_exp["file"].as_str().unwrap());
        let opts = EgoDexOptions {
            hand_closure: true,
            ..no_video()
        };
        let ep = read_egodex(&path, &opts).unwrap();
        assert_eq!(ep.len(), ep_exp["frames"].as_u64().unwrap() as usize);
        assert_eq!(ep.instruction, ep_exp["instruction"].as_str().unwrap());
        let set = ComponentSet::ALL.without(if ep.gripper.is_some() {
            Component::Eef6d
        } else {
            Component::Gripper
        });
        for case in ep_exp["cases"].as_array().unwrap() {
            let (t, k) = (
                case["frame"].as_u64().unwrap() as usize,
                case["horizon"].as_u64().unwrap() as usize,
            );
            let all = set.with(Component::Eef6d);
            let c = chunk_at(&ep, &path, t, k, None, all).unwrap();
            let pads: Vec<bool> = case["is_pad"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_bool().unwrap())
                .collect();
            assert_eq!(c.is_pad, pads, "{} t={t}", path.display());
            let flat = |v: &Value| -> Vec<f64> {
                v.as_array()
                    .unwrap()
                    .iter()
                    .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
                    .collect()
            };
            let w3 = c.wrist3d.as_ref().unwrap();
            for (a, b) in w3.iter().zip(flat(&case["wrist3d"])) {
                assert!((a - b).abs() < 2e-6, "wrist3d t={t}: {a} vs {b}");
            }
            let e6 = c.eef6d.as_ref().unwrap();
            for (j, (a, b)) in e6.iter().zip(flat(&case["eef6d"])).enumerate() {
                let ok = if j % 6 < 3 {
                    (a - b).abs() < 2e-6
                } else {
                    angle_close(*a, b, 2e-5)
                };
                assert!(ok, "eef6d t={t} entry {j}: {a} vs {b}");
            }
            if !case["gripper"].is_null() {
                assert_eq!(
                    c.gripper.as_ref().unwrap(),
                    &flat(&case["gripper"]),
                    "gripper t={t}"
                );
            }
        }
    }
}

#[test]
fn instruction_confidence_and_defaults() {
    let ep = read_egodex(&fixtures().join("part1/fold_towel/0.hdf5"), &no_video()).unwrap();
    // Reversible with which_llm_description "2": the second description.
    assert_eq!(ep.instruction, "Unfold the towel.");
    let valid = ep.valid.as_ref().unwrap();
    assert_eq!(valid[12], [false, true]);
    assert!(
        valid
            .iter()
            .enumerate()
            .all(|(i, v)| i == 12 || v == &[true, true])
    );
    // Human-wild data without the closure opt-in supervises wrist3d only.
    assert!(ep.gripper.is_none());
    assert_eq!(default_components(&ep), ComponentSet::single(Component::Wrist3d));
    let k = ep.head_intrinsics.unwrap();
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (60.0, 60.0, 32.0, 24.0));
    let ep1 = read_egodex(&fixtures().join("part1/fold_towel/1.hdf5"), &no_video()).unwrap();
    assert!(ep1.valid.as_ref().unwrap().iter().all(|v| v == &[true, true]));
    assert_eq!(ep1.instruction, "Fold the towel in half.");
}

/// A copy of fixture `i` in a temp dir, with an mp4 of `frames` frames showing a white 3×3 square
/// at the reference pixel of the right wrist (from the numpy script, not from our reader).
fn with_video(dir: &Path, i: usize, frames: usize) -> PathBuf {
    let exp = expected();
    let ep = &exp["episodes"][i];
    let dst = dir.join(format!("{i}.hdf5"));
    std::fs::copy(fixtures().join(ep["file"].as_str().unwrap()), &dst).unwrap();
    let px = ep["right_wrist_pixels"].as_array().unwrap().clone();
    let imgs = (0..frames).map(move |f| {
        let mut img = RgbImage::black(64, 48);
        let (u, v) = (px[f][0].as_f64().unwrap(), px[f][1].as_f64().unwrap());
        for y in (v.round() as i64 - 1)..=(v.round() as i64 + 1) {
            for x in (u.round() as i64 - 1)..=(u.round() as i64 + 1) {
                if (0..64).contains(&x) && (0..48).contains(&y) {
                    let o = (y as usize * 64 + x as usize) * 3;
                    img.data[o..o + 3].copy_from_slice(&[255, 255, 255]);
                }
            }
        }
        Ok(img)
    });
    encode_frames(&dst.with_extension("mp4"), imgs, 30.0).unwrap();
    dst
}

#[test]
fn the_right_wrist_projects_where_the_video_shows_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = with_video(dir.path(), 0, 40);
    let ep = read_egodex(&path, &EgoDexOptions::default()).unwrap();
    let k = ep.head_intrinsics.unwrap();
    assert_eq!((k.width, k.height), (64, 48));
    let frames = [3usize, 21, 39];
    let imgs = ep.cameras.head.as_ref().unwrap().frames(&frames).unwrap();
    for (&f, img) in frames.iter().zip(&imgs) {
        // Our projection: the wrist in the camera frame of our pose rows, through our intrinsics.
        let cam = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(
                ep.head_camera[f][0] as f64,
                ep.head_camera[f][1] as f64,
                ep.head_camera[f][2] as f64,
            ),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                ep.head_camera[f][6] as f64,
                ep.head_camera[f][3] as f64,
                ep.head_camera[f][4] as f64,
                ep.head_camera[f][5] as f64,
            )),
        );
        let w = nalgebra::Point3::new(
            ep.right_wrist[f][0] as f64,
            ep.right_wrist[f][1] as f64,
            ep.right_wrist[f][2] as f64,
        );
        let p = cam.inverse_transform_point(&w);
        let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
        // Where the image shows it: the centroid of bright pixels.
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
        for y in 0..48 {
            for x in 0..64 {
                if img.pixel(x, y)[0] > 128 {
                    sx += x as f64;
                    sy += y as f64;
                    n += 1.0;
                }
            }
        }
        assert!(n > 0.0, "frame {f}: no bright pixel");
        let (cu, cv) = (sx / n, sy / n);
        assert!(
            (cu - u).abs() < 1.5 && (cv - v).abs() < 1.5,
            "frame {f}: projected ({u:.1}, {v:.1}), seen ({cu:.1}, {cv:.1})"
        );
    }
}

#[test]
fn video_with_fewer_frames_than_poses_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let path = with_video(dir.path(), 1, 37);
    let err = read_egodex(&path, &EgoDexOptions::default()).unwrap_err();
    assert!(
        matches!(
            err,
            DataError::FrameCountMismatch {
                expected: 40,
                got: 37,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("1.mp4"), "{err}");
}

#[test]
fn truncated_hdf5_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let dst = dir.path().join("0.hdf5");
    let bytes = std::fs::read(fixtures().join("part1/fold_towel/0.hdf5")).unwrap();
    std::fs::write(&dst, &bytes[..bytes.len() / 3]).unwrap();
    let err = read_egodex(&dst, &no_video()).unwrap_err();
    assert!(matches!(err, DataError::Hdf5 { .. }), "{err}");
    assert!(err.to_string().contains("0.hdf5"), "{err}");
}

fn edited(dir: &Path, edit: impl FnOnce(&hdf5::File)) -> PathBuf {
    let dst = dir.join("1.hdf5");
    std::fs::copy(fixtures().join("part1/fold_towel/1.hdf5"), &dst).unwrap();
    let f = hdf5::File::open_rw(&dst).unwrap();
    edit(&f);
    f.close().unwrap();
    dst
}

#[test]
fn missing_wrist_dataset_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = edited(dir.path(), |f| f.unlink("transforms/rightHand").unwrap());
    let err = read_egodex(&path, &no_video()).unwrap_err();
    assert!(
        matches!(&err, DataError::MissingField { field, .. } if field == "transforms/rightHand"),
        "{err}"
    );
}

#[test]
fn nan_pose_is_named_with_its_frame() {
    let dir = tempfile::tempdir().unwrap();
    let path = edited(dir.path(), |f| {
        let mut v: Vec<f32> = f.dataset("transforms/leftHand").unwrap().read_raw().unwrap();
        v[7 * 16 + 3] = f32::NAN;
        f.unlink("transforms/leftHand").unwrap();
        f.new_dataset::<f32>()
            .shape((40, 4, 4))
            .create("transforms/leftHand")
            .unwrap()
            .write_raw(&v)
            .unwrap();
    });
    let err = read_egodex(&path, &no_video()).unwrap_err();
    assert!(
        matches!(&err, DataError::NonFinite { field, frame: 7, .. } if field == "transforms/leftHand"),
        "{err}"
    );
}

/// EgoDex → v3.0 (video copied) → LeRobot reader: the wrist still projects, with the stored
/// intrinsics, onto the pixel the numpy script computed, in the frames the reader decodes.
#[test]
fn converted_episode_keeps_the_projection() {
    use bridgevla_data::convert::convert;
    use bridgevla_data::lerobot::{ImageStorage, LeRobotDataset};
    use bridgevla_data::source::DatasetSource;
    let dir = tempfile::tempdir().unwrap();
    let src_dir = dir.path().join("egodex");
    std::fs::create_dir_all(&src_dir).unwrap();
    with_video(&src_dir, 0, 40);
    let src = DatasetSource::open(&src_dir, None, EgoDexOptions::default()).unwrap();
    let out = dir.path().join("v30");
    let report = convert(
        &src,
        &src_dir,
        &out,
        ImageStorage::Video,
        &indicatif::ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!(report.written.episodes, 1);
    let ds = LeRobotDataset::open(&out).unwrap();
    assert_eq!(ds.source_kind(), bridgevla_data::SourceKind::HumanWild);
    let ep = ds.read_episode(0, true).unwrap();
    let k = ep.head_intrinsics.unwrap();
    assert_eq!((k.fx, k.cx, k.width, k.height), (60.0, 32.0, 64, 48));
    let px = expected()["episodes"][0]["right_wrist_pixels"].clone();
    for f in [0usize, 17, 39] {
        let img = ep.cameras.head.as_ref().unwrap().frame(f).unwrap();
        let c = &ep.head_camera[f];
        let cam = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(c[0] as f64, c[1] as f64, c[2] as f64),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                c[6] as f64,
                c[3] as f64,
                c[4] as f64,
                c[5] as f64,
            )),
        );
        let w = &ep.right_wrist[f];
        let p = cam.inverse_transform_point(&nalgebra::Point3::new(w[0] as f64, w[1] as f64, w[2] as f64));
        let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
        let (eu, ev) = (px[f][0].as_f64().unwrap(), px[f][1].as_f64().unwrap());
        assert!(
            (u - eu).abs() < 1e-3 && (v - ev).abs() < 1e-3,
            "frame {f}: ({u}, {v}) vs numpy ({eu}, {ev})"
        );
        let (x, y) = (eu.round() as usize, ev.round() as usize);
        assert!(
            img.pixel(x, y)[0] > 128,
            "frame {f}: the blob is not at ({x}, {y})"
        );
    }
}
