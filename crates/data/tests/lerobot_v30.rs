//! Writer → reader round trip of the LeRobot v3.0 episode schema (PNG images in parquet), and the
//! bad inputs of the issue: truncated parquet, missing column, NaN pose, frame-count mismatch.

mod common;

use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, FixedSizeListArray, Float32Array, RecordBatch};
use bridgevla_data::DataError;
use bridgevla_data::episode::{Episode, FrameSource, Intrinsics, SourceKind, View};
use bridgevla_data::image::RgbImage;
use bridgevla_data::lerobot::mapping::{ArmMapping, CameraMapping, PoseFormat, RobotMapping};
use bridgevla_data::lerobot::{DatasetMeta, LeRobotDataset, LeRobotWriter};
use common::{cut60, damage_image, read_batches};
use parquet::arrow::ArrowWriter;

/// A deterministic robot episode: wrists moving on circles, head fixed, gripper closing halfway.
fn episode(seed: usize, n: usize, with_images: bool) -> Episode {
    let mut ep = Episode::new(
        SourceKind::Robot,
        15.0,
        format!("put block {} into bowl", seed % 2),
    );
    for i in 0..n {
        let a = (i + seed) as f32 * 0.1;
        let (s, c) = (a * 0.5).sin_cos();
        ep.push_frame(
            [0.0, -0.3, 0.5, 0.0, 0.0, 0.0, 1.0],
            [0.1 * a.cos(), 0.1 * a.sin(), 0.4, 0.0, 0.0, s, c],
            [0.3, 0.02 * i as f32, 0.4, s, 0.0, 0.0, c],
        );
    }
    ep.gripper = Some((0..n).map(|i| [(i >= n / 2) as u8 as f32, 0.0]).collect());
    ep.extra.insert(
        "observation.state".into(),
        (0..n).map(|i| vec![i as f32, seed as f32, -1.0]).collect(),
    );
    ep.head_intrinsics = Some(Intrinsics {
        fx: 50.0,
        fy: 50.0,
        cx: 4.0,
        cy: 3.0,
        width: 8,
        height: 6,
    });
    if with_images {
        let frames: Vec<RgbImage> = (0..n)
            .map(|i| {
                RgbImage::new(
                    8,
                    6,
                    (0..8 * 6 * 3)
                        .map(|p| ((p + 7 * i + 31 * seed) % 251) as u8)
                        .collect(),
                )
                .unwrap()
            })
            .collect();
        ep.cameras.head = Some(FrameSource::Decoded(frames.clone().into()));
        ep.cameras.left_wrist = Some(FrameSource::Decoded(
            frames.into_iter().rev().collect::<Vec<_>>().into(),
        ));
    }
    ep
}

fn write(dir: &Path, eps: &[Episode], file_mb: f64) {
    let mut meta = DatasetMeta::new(SourceKind::Robot, 15.0);
    meta.data_file_size_mb = file_mb;
    let mut w = LeRobotWriter::create(dir, &meta).unwrap();
    for e in eps {
        w.write_episode(e).unwrap();
    }
    let s = w.finish().unwrap();
    assert_eq!(s.episodes, eps.len());
}

#[test]
fn round_trip_preserves_poses_gripper_images_and_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = (0..3).map(|s| episode(s, 10 + 3 * s, true)).collect();
    write(dir.path(), &eps, 100.0);

    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["total_frames"], 10 + 13 + 16);
    assert_eq!(info["total_tasks"], 2);
    assert_eq!(info["bridgevla"]["source_kind"], "robot");
    assert_eq!(info["bridgevla"]["head_intrinsics"]["fx"], 50.0);
    assert_eq!(info["features"]["observation.images.head"]["dtype"], "image");
    assert_eq!(
        info["features"]["observation.images.head"]["shape"],
        serde_json::json!([6, 8, 3])
    );

    let ds = LeRobotDataset::open(dir.path()).unwrap();
    assert_eq!(ds.len(), 3);
    assert_eq!(ds.source_kind(), SourceKind::Robot);
    assert_eq!(
        ds.views().iter().map(|v| v.0).collect::<Vec<_>>(),
        vec![View::Head, View::LeftWrist]
    );
    for (i, want) in eps.iter().enumerate() {
        let got = ds.read_episode(i, true).unwrap();
        assert_eq!(got.len(), want.len());
        assert_eq!(got.instruction, want.instruction);
        for (g, w) in [
            (&got.head_camera, &want.head_camera),
            (&got.left_wrist, &want.left_wrist),
            (&got.right_wrist, &want.right_wrist),
        ] {
            for (a, b) in g.iter().zip(w.iter()) {
                for k in 0..7 {
                    assert!((a[k] - b[k]).abs() < 1e-6, "episode {i}: {a:?} vs {b:?}");
                }
            }
        }
        assert_eq!(got.gripper, want.gripper);
        assert_eq!(got.head_intrinsics, want.head_intrinsics);
        assert!((got.timestamp(5) - 5.0 / 15.0).abs() < 1e-6);
        for v in [View::Head, View::LeftWrist] {
            let (g, w) = (got.cameras.get(v).unwrap(), want.cameras.get(v).unwrap());
            for f in 0..want.len() {
                assert_eq!(
                    g.frame(f).unwrap(),
                    w.frame(f).unwrap(),
                    "episode {i} {v:?} frame {f}"
                );
            }
        }
        assert!(got.cameras.right_wrist.is_none());
        // Single frames straight from the file, as the loader reads them.
        let one = ds
            .read_frames(i, View::LeftWrist, &[2, 7], None)
            .unwrap()
            .unwrap();
        assert_eq!(
            one[0],
            want.cameras.left_wrist.as_ref().unwrap().frame(2).unwrap()
        );
        assert_eq!(
            one[1],
            want.cameras.left_wrist.as_ref().unwrap().frame(7).unwrap()
        );
    }
}

#[test]
fn episodes_spread_over_several_data_files_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = (0..4).map(|s| episode(s, 6 + s, false)).collect();
    // A tiny size limit closes the data file after every episode.
    write(dir.path(), &eps, 1e-6);
    assert!(dir.path().join("data/chunk-000/file-003.parquet").exists());
    let ds = LeRobotDataset::open(dir.path()).unwrap();
    for (i, want) in eps.iter().enumerate() {
        let got = ds.read_episode(i, false).unwrap();
        assert_eq!(got.len(), want.len());
        assert!((got.left_wrist[3][0] - want.left_wrist[3][0]).abs() < 1e-7);
    }
}

#[test]
fn writer_refuses_a_nan_pose_and_keeps_the_other_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = LeRobotWriter::create(dir.path(), &DatasetMeta::new(SourceKind::Robot, 15.0)).unwrap();
    w.write_episode(&episode(0, 5, false)).unwrap();
    let mut bad = episode(1, 5, false);
    bad.left_wrist[3][2] = f32::NAN;
    let err = w.write_episode(&bad).unwrap_err();
    assert!(
        matches!(&err, DataError::NonFinite { field, frame: 3, .. } if field.contains("left_wrist")),
        "{err}"
    );
    w.write_episode(&episode(2, 7, false)).unwrap();
    w.finish().unwrap();
    let ds = LeRobotDataset::open(dir.path()).unwrap();
    assert_eq!(ds.len(), 2);
    assert_eq!(ds.read_episode(1, false).unwrap().len(), 7);
}

fn data_file(dir: &Path) -> std::path::PathBuf {
    dir.join("data/chunk-000/file-000.parquet")
}

#[test]
fn truncated_parquet_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &[episode(0, 8, true)], 100.0);
    let path = data_file(dir.path());
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let ds = LeRobotDataset::open(dir.path()).unwrap();
    let err = ds.read_episode(0, true).unwrap_err();
    assert!(matches!(err, DataError::Parquet { .. }), "{err}");
    assert!(err.to_string().contains("file-000.parquet"), "{err}");
}

#[test]
fn missing_column_names_file_and_column() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &[episode(0, 8, false)], 100.0);
    let mut m = RobotMapping::project_schema(SourceKind::Robot, true);
    // This dataset has no images: an explicit mapping may name only columns that exist.
    m.cameras = CameraMapping::default();
    m.right = ArmMapping {
        column: "observation.eef_right".into(),
        offset: 0,
        format: PoseFormat::XyzQuat,
        gripper: None,
    };
    let ds = LeRobotDataset::open_with(dir.path(), Some(m)).unwrap();
    let err = ds.read_episode(0, false).unwrap_err();
    assert!(
        matches!(&err, DataError::MissingField { field, .. } if field == "observation.eef_right"),
        "{err}"
    );
    assert!(err.to_string().contains("file-000.parquet"), "{err}");
}

/// Rewrites the data file with `column`'s row `frame` set to NaN (what a broken recorder leaves).
fn poison(path: &Path, column: &str, frame: usize) {
    let batches = read_batches(path);
    let schema = batches[0].schema();
    let mut out = Vec::new();
    let mut row0 = 0;
    for b in batches {
        let mut cols: Vec<ArrayRef> = b.columns().to_vec();
        let i = schema.index_of(column).unwrap();
        let list = cols[i].as_any().downcast_ref::<FixedSizeListArray>().unwrap();
        let vals = list.values().as_any().downcast_ref::<Float32Array>().unwrap();
        let mut v: Vec<f32> = vals.values().to_vec();
        if frame >= row0 && frame < row0 + b.num_rows() {
            v[(frame - row0) * 7] = f32::NAN;
        }
        let field = match list.data_type() {
            arrow_schema::DataType::FixedSizeList(f, _) => f.clone(),
            _ => unreachable!(),
        };
        cols[i] = Arc::new(FixedSizeListArray::new(
            field,
            7,
            Arc::new(Float32Array::from(v)),
            None,
        ));
        row0 += b.num_rows();
        out.push(RecordBatch::try_new(schema.clone(), cols).unwrap());
    }
    let mut w = ArrowWriter::try_new(std::fs::File::create(path).unwrap(), schema, None).unwrap();
    for b in &out {
        w.write(b).unwrap();
    }
    w.close().unwrap();
}

#[test]
fn nan_pose_in_the_file_names_file_field_and_frame() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &[episode(0, 9, false)], 100.0);
    poison(&data_file(dir.path()), "observation.pose.head_camera", 4);
    let ds = LeRobotDataset::open(dir.path()).unwrap();
    let err = ds.read_episode(0, false).unwrap_err();
    assert!(
        matches!(&err, DataError::NonFinite { field, frame: 4, .. } if field == "observation.pose.head_camera"),
        "{err}"
    );
    assert!(err.to_string().contains("file-000.parquet"));
}

#[test]
fn fewer_rows_than_the_metadata_says_is_a_frame_count_error() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &[episode(0, 6, false)], 100.0);
    // Replace the data file by one holding a different, shorter episode.
    let other = tempfile::tempdir().unwrap();
    write(other.path(), &[episode(0, 4, false)], 100.0);
    std::fs::copy(data_file(other.path()), data_file(dir.path())).unwrap();
    let ds = LeRobotDataset::open(dir.path()).unwrap();
    let err = ds.read_episode(0, false).unwrap_err();
    assert!(
        matches!(
            err,
            DataError::FrameCountMismatch {
                expected: 6,
                got: 4,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn a_dataset_without_the_schema_asks_for_a_mapping() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &[episode(0, 3, false)], 100.0);
    let p = dir.path().join("meta/info.json");
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("observation.pose.left_wrist", "observation.eef.left");
    std::fs::write(&p, text).unwrap();
    let err = LeRobotDataset::open(dir.path()).err().unwrap().to_string();
    assert!(
        err.contains("mapping") && err.contains("observation.pose.left_wrist"),
        "{err}"
    );
}

#[test]
fn a_mapping_naming_a_missing_camera_is_refused_at_open() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &[episode(0, 3, false)], 100.0);
    let mut m = RobotMapping::project_schema(SourceKind::Robot, true);
    m.cameras = CameraMapping {
        head: Some("observation.images.top".into()),
        ..CameraMapping::default()
    };
    let err = LeRobotDataset::open_with(dir.path(), Some(m)).err().unwrap();
    assert!(
        matches!(&err, DataError::MissingField { field, .. } if field.contains("observation.images.top") && field.contains("cameras.head")),
        "{err}"
    );
}

#[test]
fn a_corrupt_png_in_the_image_column_names_file_field_and_frame() {
    let dir = tempfile::tempdir().unwrap();
    let eps = [episode(0, 6, true), episode(1, 7, true)];
    write(dir.path(), &eps, 100.0);
    // Episode 1's frame 2 is file row 6 + 2.
    damage_image(&data_file(dir.path()), "observation.images.head", 8, cut60);
    let ds = LeRobotDataset::open(dir.path()).unwrap();
    let err = ds.read_frames(1, View::Head, &[1, 2], None).unwrap_err();
    assert!(
        matches!(&err, DataError::Image { field, frame: 2, message, .. }
            if field == "observation.images.head" && message.contains("truncated")),
        "{err}"
    );
    assert!(err.to_string().contains("file-000.parquet"), "{err}");
    let ep = ds.read_episode(1, true).unwrap();
    let err = ep.cameras.head.as_ref().unwrap().frame(2).unwrap_err();
    assert!(matches!(&err, DataError::Image { frame: 2, .. }), "{err}");
    // Every other frame and view is intact.
    let want = eps[1].cameras.head.as_ref().unwrap();
    assert_eq!(
        ds.read_frames(1, View::Head, &[1, 3], None).unwrap().unwrap(),
        vec![want.frame(1).unwrap(), want.frame(3).unwrap()]
    );
    assert_eq!(
        ds.read_frames(1, View::LeftWrist, &[2], None).unwrap().unwrap()[0],
        eps[1].cameras.left_wrist.as_ref().unwrap().frame(2).unwrap()
    );
}

/// Rewrites `meta/info.json` through `edit`.
fn edit_info(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("meta/info.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

#[test]
fn a_malformed_info_json_names_the_file_and_the_key() {
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit); 4] = [
        ("fps", |v| v["fps"] = "fast".into()),
        ("total_frames", |v| v["total_frames"] = (-3).into()),
        ("data_path", |v| {
            v.as_object_mut().unwrap().remove("data_path");
        }),
        ("features.observation.images.head.dtype", |v| {
            v["features"]["observation.images.head"]["dtype"] = 3.into()
        }),
    ];
    for (key, edit) in cases {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), &[episode(0, 4, true)], 100.0);
        edit_info(dir.path(), edit);
        let err = LeRobotDataset::open(dir.path()).err().unwrap().to_string();
        assert!(err.contains("info.json") && err.contains(key), "{key}: {err}");
    }
    // Cut short: invalid JSON, with the file named.
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &[episode(0, 4, false)], 100.0);
    let path = dir.path().join("meta/info.json");
    let text = std::fs::read(&path).unwrap();
    std::fs::write(&path, cut60(&text)).unwrap();
    let err = LeRobotDataset::open(dir.path()).err().unwrap();
    assert!(matches!(&err, DataError::Json { .. }), "{err}");
    assert!(err.to_string().contains("info.json"), "{err}");
}

fn episodes_file(dir: &Path) -> std::path::PathBuf {
    dir.join("meta/episodes/chunk-000/file-000.parquet")
}

#[test]
fn a_malformed_episodes_parquet_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &[episode(0, 5, false), episode(1, 6, false)], 100.0);
    let path = episodes_file(dir.path());
    let whole = std::fs::read(&path).unwrap();
    std::fs::write(&path, cut60(&whole)).unwrap();
    let err = LeRobotDataset::open(dir.path()).err().unwrap();
    assert!(matches!(&err, DataError::Parquet { .. }), "{err}");
    assert!(
        err.to_string()
            .contains("meta/episodes/chunk-000/file-000.parquet"),
        "{err}"
    );

    // A negative length (a row count) is refused by field and row, not wrapped to a huge one.
    std::fs::write(&path, &whole).unwrap();
    let batches = read_batches(&path);
    let schema = batches[0].schema();
    let i = schema.index_of("length").unwrap();
    let mut w = ArrowWriter::try_new(std::fs::File::create(&path).unwrap(), schema.clone(), None).unwrap();
    for b in batches {
        let mut cols: Vec<ArrayRef> = b.columns().to_vec();
        cols[i] = Arc::new(arrow_array::Int64Array::from(vec![5, -6]));
        w.write(&RecordBatch::try_new(schema.clone(), cols).unwrap())
            .unwrap();
    }
    w.close().unwrap();
    let err = LeRobotDataset::open(dir.path()).err().unwrap().to_string();
    assert!(
        err.contains("file-000.parquet") && err.contains("length (row 1)") && err.contains("-6"),
        "{err}"
    );
}

/// Poses and every decoded frame of two episodes are the same.
fn assert_same_episode(got: &Episode, want: &Episode, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (g, w) in got.left_wrist.iter().zip(&want.left_wrist) {
        assert!(
            (0..7).all(|k| (g[k] - w[k]).abs() < 1e-6),
            "{what}: {g:?} vs {w:?}"
        );
    }
    assert_eq!(got.gripper, want.gripper, "{what}");
    for v in [View::Head, View::LeftWrist] {
        let (g, w) = (got.cameras.get(v).unwrap(), want.cameras.get(v).unwrap());
        for f in 0..want.len() {
            assert_eq!(g.frame(f).unwrap(), w.frame(f).unwrap(), "{what} {v:?} frame {f}");
        }
    }
}

#[test]
fn convert_skips_an_episode_with_a_corrupt_frame_and_keeps_the_others_unchanged() {
    use bridgevla_data::convert::convert;
    use bridgevla_data::egodex::EgoDexOptions;
    use bridgevla_data::lerobot::ImageStorage;
    use bridgevla_data::source::DatasetSource;
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = (0..3).map(|s| episode(s, 5 + s, true)).collect();
    write(dir.path(), &eps, 100.0);
    // Episode 1's frame 3 (file row 5 + 3) cut short.
    damage_image(&data_file(dir.path()), "observation.images.head", 8, cut60);
    let src = DatasetSource::open(dir.path(), None, EgoDexOptions::default()).unwrap();
    let out = tempfile::tempdir().unwrap();
    let out = out.path().join("converted");
    let bar = indicatif::ProgressBar::hidden();
    let report = convert(&src, dir.path(), &out, ImageStorage::Png, &bar).unwrap();
    assert_eq!(report.skipped.len(), 1);
    let s = &report.skipped[0];
    assert_eq!(s.episode, 1);
    assert!(
        matches!(&s.error, DataError::Image { frame: 3, field, .. } if field == "observation.images.head"),
        "{}",
        s.error
    );
    assert!(s.error.to_string().contains("file-000.parquet"), "{}", s.error);
    assert_eq!(report.written.episodes, 2);
    let ds = LeRobotDataset::open(&out).unwrap();
    assert_eq!(ds.len(), 2);
    assert_same_episode(&ds.read_episode(0, true).unwrap(), &eps[0], "episode 0");
    assert_same_episode(&ds.read_episode(1, true).unwrap(), &eps[2], "episode 2 (now 1)");
}

#[test]
fn stats_skip_a_bad_episode_and_equal_the_stats_of_the_good_ones() {
    use bridgevla_data::recipe::DataEntry;
    use bridgevla_data::stats::pooled_stats;
    let entry = |path: &Path| DataEntry {
        path: path.into(),
        weight: 1.0,
        supervise: None,
        wrist_views: None,
        mapping: None,
        source_kind: None,
        hand_closure: false,
    };
    let eps: Vec<Episode> = (0..3).map(|s| episode(s, 8 + s, false)).collect();
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &eps, 100.0);
    // Episode 1's frame 4 (file row 8 + 4) becomes NaN.
    poison(&data_file(dir.path()), "observation.pose.head_camera", 12);
    let good = tempfile::tempdir().unwrap();
    write(good.path(), &[eps[0].clone(), eps[2].clone()], 100.0);
    let bar = indicatif::ProgressBar::hidden();
    let (bad_entry, good_entry) = (entry(dir.path()), entry(good.path()));
    let r = pooled_stats(&[&bad_entry], 15.0, 4, &bar).unwrap();
    let want = pooled_stats(&[&good_entry], 15.0, 4, &bar).unwrap();
    assert_eq!(r.skipped.len(), 1);
    assert_eq!(r.skipped[0].episode, 1);
    assert!(
        matches!(&r.skipped[0].error, DataError::NonFinite { frame: 4, field, .. } if field == "observation.pose.head_camera"),
        "{}",
        r.skipped[0].error
    );
    assert!(r.skipped[0].error.to_string().contains("file-000.parquet"));
    assert!(want.skipped.is_empty());
    assert_eq!(r.samples, want.samples);
    assert_eq!(r.stats, want.stats);
}

#[test]
fn convert_skips_an_episode_whose_video_is_cut_short_and_keeps_the_others() {
    use bridgevla_data::convert::convert;
    use bridgevla_data::egodex::EgoDexOptions;
    use bridgevla_data::lerobot::ImageStorage;
    use bridgevla_data::source::DatasetSource;
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = (0..3).map(|s| episode(s, 6 + s, true)).collect();
    let mut meta = DatasetMeta::new(SourceKind::Robot, 15.0);
    meta.image_storage = ImageStorage::Video;
    let mut w = LeRobotWriter::create(dir.path(), &meta).unwrap();
    for e in &eps {
        w.write_episode(e).unwrap();
    }
    w.finish().unwrap();
    // One mp4 per episode and view: episode 1's head view loses its last 40 %.
    let mp4 = dir
        .path()
        .join("videos/observation.images.head/chunk-000/file-001.mp4");
    let bytes = std::fs::read(&mp4).unwrap();
    std::fs::write(&mp4, cut60(&bytes)).unwrap();
    let src = DatasetSource::open(dir.path(), None, EgoDexOptions::default()).unwrap();
    let out = tempfile::tempdir().unwrap();
    let out = out.path().join("converted");
    let bar = indicatif::ProgressBar::hidden();
    let report = convert(&src, dir.path(), &out, ImageStorage::Png, &bar).unwrap();
    assert_eq!(report.skipped.len(), 1);
    assert_eq!(report.skipped[0].episode, 1);
    let err = report.skipped[0].error.to_string();
    assert!(err.contains("file-001.mp4") && err.contains("truncated"), "{err}");
    let ds = LeRobotDataset::open(&out).unwrap();
    assert_eq!(ds.len(), 2);
    for (got, want) in [(0, &eps[0]), (1, &eps[2])] {
        let got = ds.read_episode(got, true).unwrap();
        assert_eq!(got.len(), want.len());
        assert_eq!(got.gripper, want.gripper);
        assert!((got.left_wrist[3][0] - want.left_wrist[3][0]).abs() < 1e-6);
        // Every frame of the kept episodes decodes.
        assert_eq!(
            got.cameras
                .head
                .as_ref()
                .unwrap()
                .frames(&(0..want.len()).collect::<Vec<_>>())
                .unwrap()
                .len(),
            want.len()
        );
    }
}
