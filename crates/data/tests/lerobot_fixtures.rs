//! Robot LeRobot datasets written independently by `tools/data/make_lerobot_fixtures.py`
//! (pyarrow, PyAV H.264, Pillow PNG), read through the mapping file: v2.1 and v3.0 (packed
//! episodes, list-typed state, row groups straddling episodes), video by timestamp, PNG in parquet,
//! and conversion into the project's schema.

use std::path::{Path, PathBuf};

use bridgevla_data::convert::convert;
use bridgevla_data::egodex::EgoDexOptions;
use bridgevla_data::episode::{PoseRow, SourceKind, View};
use bridgevla_data::lerobot::info::Version;
use bridgevla_data::lerobot::{ImageStorage, LeRobotDataset, RobotMapping};
use bridgevla_data::source::DatasetSource;
use serde_json::Value;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixtures().join("lerobot_expected.json")).unwrap()).unwrap()
}

fn mapping() -> RobotMapping {
    RobotMapping::read(&fixtures().join("robot_mapping.toml")).unwrap()
}

fn row(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Poses equal up to the quaternion's sign.
fn pose_close(got: &PoseRow, want: &[f64], what: &str) {
    let sign = if (0..4).map(|k| got[3 + k] as f64 * want[3 + k]).sum::<f64>() < 0.0 {
        -1.0
    } else {
        1.0
    };
    for k in 0..7 {
        let w = if k >= 3 { sign * want[k] } else { want[k] };
        assert!((got[k] as f64 - w).abs() < 2e-6, "{what}: {got:?} vs {want:?}");
    }
}

fn colour_close(got: [u8; 3], want: &[f64], tol: f64, what: &str) {
    for c in 0..3 {
        assert!(
            (got[c] as f64 - want[c]).abs() <= tol,
            "{what}: {got:?} vs {want:?}"
        );
    }
}

fn check(ds: &LeRobotDataset) {
    let exp = expected();
    assert_eq!(ds.len(), 2);
    assert_eq!(ds.source_kind(), SourceKind::Robot);
    for (i, e) in exp["episodes"].as_array().unwrap().iter().enumerate() {
        let ep = ds.read_episode(i, true).unwrap();
        let n = e["length"].as_u64().unwrap() as usize;
        assert_eq!(ep.len(), n);
        assert_eq!(ep.instruction, e["task"].as_str().unwrap());
        for f in 0..n {
            pose_close(
                &ep.left_wrist[f],
                &row(&e["left"][f]),
                &format!("ep {i} left {f}"),
            );
            pose_close(
                &ep.right_wrist[f],
                &row(&e["right"][f]),
                &format!("ep {i} right {f}"),
            );
            pose_close(&ep.head_camera[f], &row(&exp["head_camera"]), "head");
            let g = row(&e["gripper"][f]);
            assert_eq!(
                ep.gripper.as_ref().unwrap()[f],
                [g[0] as f32, g[1] as f32],
                "ep {i} gripper {f}"
            );
        }
        let picks = [0, n / 2, n - 1];
        let head = ep.cameras.head.as_ref().unwrap().frames(&picks).unwrap();
        let left = ep.cameras.left_wrist.as_ref().unwrap().frames(&picks).unwrap();
        for (j, &f) in picks.iter().enumerate() {
            // Flat colours survive H.264 within a few levels; PNG is exact.
            colour_close(
                head[j].pixel(16, 12),
                &row(&e["head_colour"][f]),
                6.0,
                &format!("ep {i} head frame {f}"),
            );
            colour_close(
                left[j].pixel(16, 12),
                &row(&e["left_colour"][f]),
                0.0,
                &format!("ep {i} left frame {f}"),
            );
        }
        let one = ds
            .read_frames(i, View::Head, &[n - 2], ep.timestamps.as_deref())
            .unwrap()
            .unwrap();
        colour_close(
            one[0].pixel(3, 3),
            &row(&e["head_colour"][n - 2]),
            6.0,
            "read_frames head",
        );
        assert!(ds.read_frames(i, View::RightWrist, &[0], None).unwrap().is_none());
    }
}

#[test]
fn v21_with_mapping() {
    let ds = LeRobotDataset::open_with(fixtures().join("lerobot_v21"), Some(mapping())).unwrap();
    assert_eq!(ds.version(), Version::V21);
    check(&ds);
}

#[test]
fn v30_with_mapping() {
    let ds = LeRobotDataset::open_with(fixtures().join("lerobot_v30"), Some(mapping())).unwrap();
    assert_eq!(ds.version(), Version::V30);
    assert_eq!(ds.episodes()[1].row_offset, 12);
    assert!((ds.episodes()[1].videos["observation.images.cam_high"].1 - 1.2).abs() < 1e-9);
    check(&ds);
}

#[test]
fn without_a_mapping_the_error_says_what_to_do() {
    let err = LeRobotDataset::open(fixtures().join("lerobot_v21"))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("info.json") && err.contains("mapping"), "{err}");
}

#[test]
fn convert_robot_v30_to_the_project_schema() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("converted");
    let src = DatasetSource::open(
        &fixtures().join("lerobot_v30"),
        Some(mapping()),
        EgoDexOptions::default(),
    )
    .unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let report = convert(&src, &fixtures(), &out, ImageStorage::Video, &bar).unwrap();
    assert_eq!(
        (
            report.written.episodes,
            report.written.frames,
            report.skipped.len()
        ),
        (2, 21, 0)
    );
    // The converted dataset needs no mapping and holds the same poses and (re-encoded) frames.
    let back = LeRobotDataset::open(&out).unwrap();
    let orig = LeRobotDataset::open_with(fixtures().join("lerobot_v30"), Some(mapping())).unwrap();
    for i in 0..2 {
        let (a, b) = (
            back.read_episode(i, true).unwrap(),
            orig.read_episode(i, true).unwrap(),
        );
        // Equal up to f32 rounding: each read renormalizes the quaternion.
        for (x, y) in a
            .left_wrist
            .iter()
            .zip(&b.left_wrist)
            .chain(a.head_camera.iter().zip(&b.head_camera))
        {
            pose_close(x, &y.map(f64::from), "converted pose");
        }
        assert_eq!(a.gripper, b.gripper);
        let n = a.len();
        let fa = a.cameras.head.as_ref().unwrap().frame(n - 1).unwrap();
        let fb = b.cameras.head.as_ref().unwrap().frame(n - 1).unwrap();
        colour_close(
            fa.pixel(16, 12),
            &fb.pixel(16, 12).map(f64::from),
            6.0,
            "re-encoded head",
        );
        // Video storage re-encodes the PNG view too: close, not equal.
        let (la, lb) = (
            a.cameras.left_wrist.as_ref().unwrap().frame(3).unwrap(),
            b.cameras.left_wrist.as_ref().unwrap().frame(3).unwrap(),
        );
        colour_close(
            la.pixel(5, 5),
            &lb.pixel(5, 5).map(f64::from),
            6.0,
            "re-encoded left wrist",
        );
    }
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let p = e.unwrap().path();
        let d = dst.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &d)
        } else {
            std::fs::copy(&p, &d).map(|_| ()).unwrap()
        }
    }
}

#[test]
fn a_short_video_is_a_frame_count_error_naming_the_mp4() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("v21");
    copy_dir(&fixtures().join("lerobot_v21"), &root);
    let mp4 = root.join("videos/chunk-000/observation.images.cam_high/episode_000000.mp4");
    let frames = (0..5).map(|_| Ok(bridgevla_data::image::RgbImage::black(32, 24)));
    bridgevla_data::video::encode_frames(&mp4, frames, 10.0).unwrap();
    let ds = LeRobotDataset::open_with(&root, Some(mapping())).unwrap();
    let err = ds.read_episode(0, true).unwrap_err();
    assert!(
        matches!(
            err,
            bridgevla_data::DataError::FrameCountMismatch {
                expected: 12,
                got: 5,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("episode_000000.mp4"), "{err}");
    // Poses alone still read, and the other episode is intact.
    assert_eq!(ds.read_episode(0, false).unwrap().len(), 12);
    assert_eq!(ds.read_episode(1, true).unwrap().len(), 9);
    // A corrupt mp4 is an error naming it too.
    std::fs::write(&mp4, b"\0\0\0\x18ftypmp42 garbage").unwrap();
    let ds = LeRobotDataset::open_with(&root, Some(mapping())).unwrap();
    let err = ds.read_episode(0, true).unwrap_err().to_string();
    assert!(err.contains("episode_000000.mp4"), "{err}");
}
