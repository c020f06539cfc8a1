//! The training loader: determinism across worker counts, sharding by rank, mixture weights, views
//! (letterbox, blank wrists for human data), chunks equal to the action library's, bad episodes, and a
//! bad frame that costs only the draws needing it.

mod common;

use std::path::Path;

use bridgevla_actions::{ComponentSet, WristViews, extract_chunk, robot_state};
use bridgevla_data::augment::Augment;
use bridgevla_data::chunks::{chunk_track, default_components};
use bridgevla_data::episode::{Episode, FrameSource, SourceKind};
use bridgevla_data::image::RgbImage;
use bridgevla_data::lerobot::{DatasetMeta, LeRobotDataset, LeRobotWriter};
use bridgevla_data::loader::{Loader, LoaderConfig};
use bridgevla_data::recipe::DataEntry;

fn episode(kind: SourceKind, seed: usize, n: usize) -> Episode {
    let mut ep = Episode::new(kind, 15.0, format!("task {seed}"));
    for i in 0..n {
        let a = (i * (seed + 1)) as f32 * 0.05;
        ep.push_frame(
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            [0.1 * a, 0.0, 0.5, 0.0, 0.0, (a * 0.3).sin(), (a * 0.3).cos()],
            [0.2, 0.05 * a, 0.5, 0.0, 0.0, 0.0, 1.0],
        );
    }
    // 8×6 frames whose red channel encodes the frame index, so the test can tell which was picked.
    let frames: Vec<RgbImage> = (0..n)
        .map(|i| RgbImage::new(8, 6, [i as u8 * 4, 100, 200].repeat(48)).unwrap())
        .collect();
    ep.cameras.head = Some(FrameSource::Decoded(frames.clone().into()));
    if kind == SourceKind::Robot {
        ep.gripper = Some((0..n).map(|i| [(i % 7 < 3) as u8 as f32, 1.0]).collect());
        ep.cameras.left_wrist = Some(FrameSource::Decoded(frames.into()));
    }
    ep
}

fn dataset(dir: &Path, kind: SourceKind, lens: &[usize]) {
    let mut w = LeRobotWriter::create(dir, &DatasetMeta::new(kind, 15.0)).unwrap();
    for (i, n) in lens.iter().enumerate() {
        w.write_episode(&episode(kind, i, *n)).unwrap();
    }
    w.finish().unwrap();
}

fn entry(path: &Path, weight: f64) -> DataEntry {
    DataEntry {
        weight,
        ..DataEntry::new(path)
    }
}

struct Fixture {
    _dir: tempfile::TempDir,
    human: DataEntry,
    robot: DataEntry,
}

fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let (h, r) = (dir.path().join("human"), dir.path().join("robot"));
    dataset(&h, SourceKind::HumanWild, &[20, 30]);
    dataset(&r, SourceKind::Robot, &[25, 12, 18]);
    Fixture {
        human: entry(&h, 1.0),
        robot: entry(&r, 1.0),
        _dir: dir,
    }
}

fn ids(loader: &mut Loader, batches: usize) -> Vec<(u64, usize, usize, usize, Vec<f64>)> {
    let mut out = Vec::new();
    for _ in 0..batches {
        for s in loader.next_batch().unwrap().samples {
            out.push((
                s.global_id,
                s.dataset,
                s.episode,
                s.step,
                s.chunk.wrist3d.clone().unwrap(),
            ));
        }
    }
    out
}

#[test]
fn same_seed_same_stream_for_any_worker_count() {
    let f = fixture();
    let entries = [f.human.clone(), f.robot.clone()];
    let mut cfg = LoaderConfig::new(16, 4, 5);
    cfg.seed = 7;
    let a = ids(&mut Loader::new(&entries, cfg.clone(), None, 0).unwrap(), 4);
    cfg.workers = 3;
    let b = ids(&mut Loader::new(&entries, cfg.clone(), None, 0).unwrap(), 4);
    assert_eq!(a, b);
    cfg.seed = 8;
    let c = ids(&mut Loader::new(&entries, cfg, None, 0).unwrap(), 4);
    assert_ne!(a, c);
}

#[test]
fn ranks_split_the_global_batch() {
    let f = fixture();
    let entries = [f.human.clone(), f.robot.clone()];
    let single = ids(
        &mut Loader::new(&entries, LoaderConfig::new(16, 4, 6), None, 0).unwrap(),
        3,
    );
    let mut sharded = Vec::new();
    for rank in 0..2 {
        let mut cfg = LoaderConfig::new(16, 4, 3);
        cfg.rank = rank;
        cfg.world_size = 2;
        sharded.extend(ids(&mut Loader::new(&entries, cfg, None, 0).unwrap(), 3));
    }
    sharded.sort_by_key(|s| s.0);
    assert_eq!(single, sharded);
    // Resuming at step 2 gives the same batch 2 as running through.
    let resumed = ids(
        &mut Loader::new(&entries, LoaderConfig::new(16, 4, 6), None, 2).unwrap(),
        1,
    );
    assert_eq!(resumed, single[12..].to_vec());
}

#[test]
fn weights_set_the_mixture() {
    let f = fixture();
    let entries = [entry(&f.human.path, 3.0), f.robot.clone()];
    let mut cfg = LoaderConfig::new(8, 2, 100);
    cfg.images = false;
    let mut l = Loader::new(&entries, cfg, None, 0).unwrap();
    let mut human = 0;
    for _ in 0..8 {
        human += l
            .next_batch()
            .unwrap()
            .samples
            .iter()
            .filter(|s| s.dataset == 0)
            .count();
    }
    let frac = human as f64 / 800.0;
    assert!((frac - 0.75).abs() < 0.05, "human fraction {frac}");
}

#[test]
fn views_and_chunks() {
    let f = fixture();
    let entries = [f.human.clone(), f.robot.clone()];
    let mut l = Loader::new(&entries, LoaderConfig::new(16, 4, 40), None, 0).unwrap();
    let batch = l.next_batch().unwrap();
    let robot_ds = LeRobotDataset::open(&f.robot.path).unwrap();
    let human_ds = LeRobotDataset::open(&f.human.path).unwrap();
    let (mut saw_h, mut saw_r) = (false, false);
    for s in &batch.samples {
        assert_eq!(s.images.len(), 3);
        assert!(s.images.iter().all(|i| (i.width, i.height) == (16, 16)));
        // 8×6 letterboxed to 16: rows 0 and 15 are padding, the middle holds the frame.
        let head = &s.images[0];
        assert_eq!(head.pixel(8, 0), [0, 0, 0]);
        assert_eq!(
            head.pixel(8, 8),
            [s.step as u8 * 4, 100, 200],
            "head frame of step {}",
            s.step
        );
        let ds = if s.dataset == 0 { &human_ds } else { &robot_ds };
        let ep = ds.read_episode(s.episode, false).unwrap();
        let track = chunk_track(&ep, Path::new("x"), Some(15.0)).unwrap();
        let want = extract_chunk(&track, s.step, 4, default_components(&ep)).unwrap();
        assert_eq!(s.chunk, want);
        if s.dataset == 0 {
            saw_h = true;
            assert_eq!(s.image_present, [true, false, false]);
            assert!(s.images[1].data.iter().all(|&b| b == 0));
            assert!(s.chunk.eef6d.is_none() && s.chunk.gripper.is_none());
        } else {
            saw_r = true;
            assert_eq!(s.image_present, [true, true, false]);
            assert!(s.chunk.eef6d.is_some() && s.chunk.gripper.is_some());
        }
        // The proprioceptive state: the robot's poses and gripper at the sample's step; none for humans.
        match s.dataset {
            0 => assert!(s.state.is_none()),
            _ => {
                let g = track.gripper().unwrap()[s.step];
                let want = robot_state(&track.left()[s.step], &track.right()[s.step], g);
                assert_eq!(s.state, Some(want));
            }
        }
    }
    assert!(saw_h && saw_r);
}

#[test]
fn augmentation_changes_the_real_views_only_and_is_deterministic() {
    let f = fixture();
    let entries = [f.human.clone(), f.robot.clone()];
    let plain_cfg = LoaderConfig::new(16, 4, 40);
    let mut aug_cfg = plain_cfg.clone();
    aug_cfg.augment = Augment {
        shift: 2,
        brightness: 0.2,
        contrast: 0.2,
    };
    let batch = |cfg: &LoaderConfig| {
        Loader::new(&entries, cfg.clone(), None, 0)
            .unwrap()
            .next_batch()
            .unwrap()
    };
    let (plain, aug, again) = (batch(&plain_cfg), batch(&aug_cfg), batch(&aug_cfg));
    let mut changed = 0;
    for ((p, a), b) in plain.samples.iter().zip(&aug.samples).zip(&again.samples) {
        // The same draw, the same chunk; only the pixels differ.
        assert_eq!((p.global_id, p.step, &p.chunk), (a.global_id, a.step, &a.chunk));
        assert_eq!(a.images, b.images, "the augmentation is keyed by the sample");
        for v in 0..3 {
            if p.image_present[v] {
                changed += usize::from(p.images[v] != a.images[v]);
            } else {
                assert!(
                    a.images[v].data.iter().all(|&x| x == 0),
                    "a blank view stays blank"
                );
            }
        }
    }
    assert!(changed > 30, "only {changed} real views changed");
}

#[test]
fn stage_set_and_overrides_apply() {
    let f = fixture();
    let mut robot = f.robot.clone();
    robot.supervise = Some(
        ["wrist3d", "gripper"]
            .iter()
            .map(|c| c.parse().unwrap())
            .collect(),
    );
    robot.wrist_views = Some(WristViews::Blank);
    let mut cfg = LoaderConfig::new(8, 3, 10);
    cfg.stage_components = ComponentSet::ALL;
    let mut l = Loader::new(&[robot], cfg, None, 0).unwrap();
    for s in l.next_batch().unwrap().samples {
        assert!(s.chunk.eef6d.is_none() && s.chunk.gripper.is_some());
        assert_eq!(s.image_present, [true, false, false]);
    }
}

#[test]
fn a_corrupt_episode_is_skipped_and_reported() {
    let f = fixture();
    // Break the robot dataset's data file: every robot episode fails, the human ones carry on.
    let data = f.robot.path.join("data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&data).unwrap();
    std::fs::write(&data, &bytes[..bytes.len() - 100]).unwrap();
    let entries = [f.human.clone(), f.robot.clone()];
    let mut l = Loader::new(&entries, LoaderConfig::new(8, 2, 20), None, 0).unwrap();
    for _ in 0..3 {
        assert!(l.next_batch().unwrap().samples.iter().all(|s| s.dataset == 0));
    }
    let skipped = l.skipped();
    assert!(!skipped.is_empty());
    assert!(
        skipped
            .iter()
            .all(|s| s.dataset == f.robot.path && s.error.contains("file-000.parquet")),
        "{skipped:?}"
    );
}

#[test]
fn six_dof_human_baseline_supervises_eef6d_from_rotated_wrists() {
    let f = fixture();
    let mut cfg = LoaderConfig::new(8, 3, 10);
    cfg.images = false;
    cfg.human_actions = bridgevla_actions::HumanActions::SixDof;
    cfg.hand_to_gripper = bridgevla_actions::HandToGripper::from_euler([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]);
    let mut l = Loader::new(std::slice::from_ref(&f.human), cfg, None, 0).unwrap();
    let ds = LeRobotDataset::open(&f.human.path).unwrap();
    for s in l.next_batch().unwrap().samples {
        assert!(s.chunk.wrist3d.is_none() && s.chunk.gripper.is_none());
        let e6 = s.chunk.eef6d.as_ref().unwrap();
        // Reference: the same episode's track with the rotation applied by the action library.
        let ep = ds.read_episode(s.episode, false).unwrap();
        let track = bridgevla_actions::HandToGripper::from_euler([0.0, 0.0, 1.0], [0.0; 3])
            .apply(chunk_track(&ep, Path::new("x"), Some(15.0)).unwrap());
        let want = extract_chunk(
            &track,
            s.step,
            3,
            ComponentSet::single(bridgevla_actions::Component::Eef6d),
        )
        .unwrap();
        for (a, b) in e6.iter().zip(want.eef6d.as_ref().unwrap()) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
        // And the rotation matters: without it the chunk differs.
        let plain = extract_chunk(
            &chunk_track(&ep, Path::new("x"), Some(15.0)).unwrap(),
            s.step,
            3,
            ComponentSet::single(bridgevla_actions::Component::Eef6d),
        )
        .unwrap();
        assert!(
            e6.iter()
                .zip(plain.eef6d.as_ref().unwrap())
                .any(|(a, b)| (a - b).abs() > 1e-3)
                || s.step + 1 >= ep.len()
        );
    }
}

#[test]
fn resampling_at_the_recording_rate_keeps_the_frames() {
    let f = fixture();
    let ds = LeRobotDataset::open(&f.human.path).unwrap();
    let ep = ds.read_episode(1, false).unwrap();
    let a = chunk_track(&ep, Path::new("x"), None).unwrap();
    let b = chunk_track(&ep, Path::new("x"), Some(15.0)).unwrap();
    assert_eq!(a.len(), b.len());
    for t in 0..a.len() {
        let d = (a.left()[t].translation() - b.left()[t].translation()).norm();
        assert!(d < 1e-6, "frame {t}: {d}");
    }
}

#[test]
fn egodex_folder_streams_and_never_draws_a_fully_padded_frame() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/egodex/part1");
    let mut cfg = LoaderConfig::new(8, 2, 50);
    cfg.action_hz = 30.0;
    let mut l = Loader::new(&[entry(&root, 1.0)], cfg, None, 0).unwrap();
    assert_eq!(l.steps_per_dataset(), vec![80]);
    let mut seen = 0;
    for _ in 0..4 {
        for s in l.next_batch().unwrap().samples {
            assert_eq!(s.source_kind, SourceKind::HumanWild);
            assert!(s.chunk.wrist3d.is_some() && s.chunk.eef6d.is_none() && s.chunk.gripper.is_none());
            // No mp4 beside these files: every view is blank.
            assert_eq!(s.image_present, [false, false, false]);
            // File 0, frame 12 has a low left-hand confidence: its chunk is all padding.
            assert!(!(s.episode == 0 && s.step == 12));
            assert!(s.chunk.is_pad.iter().any(|p| !p));
            seen += 1;
        }
    }
    assert_eq!(seen, 200);
    assert!(l.skipped().is_empty());
}

/// What identifies a sample and everything it holds.
type Drawn = (
    u64,
    usize,
    usize,
    usize,
    bridgevla_actions::ActionChunk,
    Vec<RgbImage>,
);

fn drawn(loader: &mut Loader, batches: usize) -> Vec<Drawn> {
    let mut out = Vec::new();
    for _ in 0..batches {
        for s in loader.next_batch().unwrap().samples {
            out.push((s.global_id, s.dataset, s.episode, s.step, s.chunk, s.images));
        }
    }
    out
}

#[test]
fn a_bad_frame_fails_only_the_draws_that_need_it_and_the_stream_stays_the_same() {
    let clean = fixture();
    let bad = fixture();
    // Robot episode 1, frame 5 (file row 25 + 5) cut short; at 15 Hz step 5 shows frame 5.
    let data = bad.robot.path.join("data/chunk-000/file-000.parquet");
    common::damage_image(&data, "observation.images.head", 30, common::cut60);
    let mut cfg = LoaderConfig::new(8, 3, 8);
    cfg.seed = 11;
    let want = drawn(
        &mut Loader::new(std::slice::from_ref(&clean.robot), cfg.clone(), None, 0).unwrap(),
        20,
    );
    let mut one = Loader::new(std::slice::from_ref(&bad.robot), cfg.clone(), None, 0).unwrap();
    let got = drawn(&mut one, 20);
    cfg.workers = 3;
    let mut three = Loader::new(std::slice::from_ref(&bad.robot), cfg, None, 0).unwrap();
    let by_three = drawn(&mut three, 20);
    // Compared without printing every image on failure: the first sample that differs is named.
    let first_diff = |a: &[Drawn], b: &[Drawn]| {
        a.iter()
            .zip(b)
            .position(|(x, y)| x != y)
            .map(|i| (a[i].0, a[i].2, a[i].3))
    };
    assert_eq!(
        first_diff(&by_three, &got),
        None,
        "the stream depends on the worker count"
    );
    let needs_bad = |s: &Drawn| (s.2, s.3) == (1, 5);
    let hits = want.iter().filter(|s| needs_bad(s)).count();
    assert!(
        hits > 0,
        "seed 11 draws the bad frame in the clean run, so this test exercises it"
    );
    for (g, w) in got.iter().zip(&want) {
        assert!(!needs_bad(g), "sample {} shows the bad frame", g.0);
        if !needs_bad(w) {
            assert!(
                g == w,
                "sample {} changed although it does not need the bad frame",
                w.0
            );
        }
    }
    // The rest of episode 1 is still drawn.
    assert!(got.iter().any(|s| s.2 == 1));
    for l in [&one, &three] {
        let skipped = l.skipped();
        assert_eq!(skipped.len(), 1, "{skipped:?}");
        let e = &skipped[0].error;
        assert!(
            skipped[0].episode == 1 && skipped[0].dataset == bad.robot.path,
            "{skipped:?}"
        );
        assert!(
            e.contains("file-000.parquet") && e.contains("observation.images.head") && e.contains("frame 5"),
            "{e}"
        );
    }
}
