//! Pooled statistics: counts are valid steps over every sample frame of every dataset (padded
//! steps excluded), the gripper mean is the closed fraction, and a bad episode is skipped (all of them
//! bad is an error).

use bridgevla_actions::Component;
use bridgevla_data::episode::{Episode, SourceKind};
use bridgevla_data::lerobot::{DatasetMeta, LeRobotWriter};
use bridgevla_data::recipe::DataEntry;
use bridgevla_data::stats::pooled_stats;

fn entry(path: &std::path::Path) -> DataEntry {
    DataEntry {
        path: path.into(),
        weight: 5.0,
        supervise: None,
        wrist_views: None,
        mapping: None,
        source_kind: None,
        hand_closure: false,
    }
}

#[test]
fn counts_means_and_skips() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = LeRobotWriter::create(dir.path(), &DatasetMeta::new(SourceKind::Robot, 15.0)).unwrap();
    let id = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    for n in [10usize, 6] {
        let mut ep = Episode::new(SourceKind::Robot, 15.0, "t");
        for i in 0..n {
            ep.push_frame(id, [0.01 * i as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], id);
        }
        // Left gripper always closed, right always open.
        ep.gripper = Some(vec![[1.0, 0.0]; n]);
        w.write_episode(&ep).unwrap();
    }
    w.finish().unwrap();
    let k = 4;
    let bar = indicatif::ProgressBar::hidden();
    let e = entry(dir.path());
    let r = pooled_stats(&[&e], 15.0, k, &bar).unwrap();
    // Frame t of an n-frame episode has min(k, n-1-t) valid steps; the last frame is no sample.
    let valid = |n: usize| (0..n).map(|t| k.min(n - 1 - t)).sum::<usize>() as u64;
    assert_eq!(r.accumulator.count(Component::Wrist3d), valid(10) + valid(6));
    assert_eq!(r.samples, 9 + 5);
    let g = r.stats.get(Component::Gripper).unwrap();
    assert!(
        (g.mean[0] - 1.0).abs() < 1e-12 && g.mean[1].abs() < 1e-12,
        "{g:?}"
    );
    // wrist3d x of step i is 0.01·i (a steady 1 cm per frame): the largest value is 4 cm.
    let w3 = r.stats.get(Component::Wrist3d).unwrap();
    assert!((w3.q99[0] - 0.04).abs() < 2e-3, "{w3:?}");

    // Corrupt the data file: the episodes are reported as skipped, not fatal, while another dataset
    // still has readable ones; with none left, no statistics is an error naming the file.
    let other = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(other.path().join("x")).unwrap();
    copy_dir(dir.path(), &other.path().join("x"));
    let data = dir.path().join("data/chunk-000/file-000.parquet");
    std::fs::write(&data, b"PAR1 broken").unwrap();
    let good = entry(&other.path().join("x"));
    let r = pooled_stats(&[&e, &good], 15.0, k, &bar).unwrap();
    assert_eq!(r.skipped.len(), 2);
    assert!(r.skipped[0].error.to_string().contains("file-000.parquet"));
    assert_eq!(r.samples, 9 + 5);
    let err = pooled_stats(&[&e], 15.0, k, &bar).unwrap_err().to_string();
    assert!(
        err.contains("no episode could be read (2 skipped)") && err.contains("file-000.parquet"),
        "{err}"
    );
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dst = to.join(p.file_name().unwrap());
        if p.is_dir() {
            std::fs::create_dir_all(&dst).unwrap();
            copy_dir(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
}
