//! The data commands of SPEC §8 end to end: `dataset actions` (EgoDex file and a LeRobot robot
//! dataset with a mapping) against the numpy reference fixtures, `dataset info`, `convert egodex`
//! skipping a corrupt file, `stats` writing `norm_stats.json`, and `dataset frames` writing the decoded
//! frames of the episode asked for.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/tests/fixtures")
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_bridgevla"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn last_json(stdout: &str) -> Value {
    serde_json::from_str(stdout.lines().last().unwrap()).unwrap()
}

#[test]
fn dataset_actions_on_an_egodex_file_matches_the_reference() {
    let exp: Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("egodex/expected.json")).unwrap())
            .unwrap();
    let file = fixtures().join("egodex/part1/fold_towel/0.hdf5");
    for case in exp["episodes"][0]["cases"].as_array().unwrap() {
        let (t, k) = (case["frame"].to_string(), case["horizon"].to_string());
        let (ok, out, err) = run(&[
            "dataset",
            "actions",
            file.to_str().unwrap(),
            "--frame",
            &t,
            "--horizon",
            &k,
            "--json",
        ]);
        assert!(ok, "{err}");
        let v = last_json(&out);
        assert!(
            v["eef6d"].is_null() && v["gripper"].is_null(),
            "human_wild supervises wrist3d only: {v}"
        );
        assert_eq!(v["is_pad"], case["is_pad"]);
        let got = v["wrist3d"].as_array().unwrap();
        assert_eq!(got.len(), case["horizon"].as_u64().unwrap() as usize);
        for (g, w) in got.iter().zip(case["wrist3d"].as_array().unwrap()) {
            for (a, b) in g.as_array().unwrap().iter().zip(w.as_array().unwrap()) {
                assert!(
                    (a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 2e-6,
                    "t={t}: {a} vs {b}"
                );
            }
        }
    }
}

#[test]
fn dataset_actions_on_a_robot_dataset_has_all_three() {
    let ds = fixtures().join("lerobot_v21");
    let mapping = fixtures().join("robot_mapping.toml");
    let (ok, out, err) = run(&[
        "dataset",
        "actions",
        ds.to_str().unwrap(),
        "--episode",
        "1",
        "--frame",
        "7",
        "--horizon",
        "3",
        "--mapping",
        mapping.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let v = last_json(&out);
    assert_eq!(v["wrist3d"].as_array().unwrap().len(), 3);
    assert_eq!(v["eef6d"].as_array().unwrap()[0].as_array().unwrap().len(), 12);
    // Episode 1 has 9 frames: steps 8 is the last real frame, 9 and 10 are padded; the left
    // gripper closes from frame 4 (width 0.01 < 0.03 m), the right stays open.
    assert_eq!(v["is_pad"], serde_json::json!([false, true, true]));
    assert_eq!(
        v["gripper"],
        serde_json::json!([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    );
    // Out of range is a clear error, not a panic.
    let (ok, _, err) = run(&[
        "dataset",
        "actions",
        ds.to_str().unwrap(),
        "--episode",
        "5",
        "--frame",
        "0",
        "--horizon",
        "2",
        "--mapping",
        mapping.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("episode 5"), "{err}");
}

#[test]
fn dataset_info_reports_counts() {
    let ds = fixtures().join("lerobot_v30");
    let mapping = fixtures().join("robot_mapping.toml");
    let (ok, out, err) = run(&[
        "dataset",
        "info",
        ds.to_str().unwrap(),
        "--mapping",
        mapping.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let v = last_json(&out);
    assert_eq!(
        (v["episodes"].as_u64(), v["frames"].as_u64()),
        (Some(2), Some(21))
    );
    assert_eq!(v["format"], "lerobot v3.0");
    assert_eq!(v["source_kind"], "robot");
}

#[test]
fn convert_lerobot_skips_an_episode_whose_video_is_cut_short_and_keeps_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("lerobot_v21");
    copy_tree(&fixtures().join("lerobot_v21"), &src);
    let mp4 = src.join("videos/chunk-000/observation.images.cam_high/episode_000001.mp4");
    let bytes = std::fs::read(&mp4).unwrap();
    std::fs::write(&mp4, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let out = dir.path().join("out");
    let mapping = fixtures().join("robot_mapping.toml");
    let (ok, stdout, err) = run(&[
        "convert",
        "lerobot",
        src.to_str().unwrap(),
        "--mapping",
        mapping.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        err.contains("skipped episode 1") && err.contains("episode_000001.mp4") && err.contains("truncated"),
        "the skipped episode and its file are named: {err}"
    );
    let v = last_json(&stdout);
    assert_eq!(
        (v["episodes"].as_u64(), v["skipped"].as_u64()),
        (Some(1), Some(1)),
        "{v}"
    );
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dst = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
}

#[test]
fn convert_egodex_skips_a_corrupt_file_and_keeps_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("egodex/task");
    std::fs::create_dir_all(&src).unwrap();
    for i in 0..2 {
        std::fs::copy(
            fixtures().join(format!("egodex/part1/fold_towel/{i}.hdf5")),
            src.join(format!("{i}.hdf5")),
        )
        .unwrap();
    }
    std::fs::write(src.join("2.hdf5"), b"\x89HDF\r\n\x1a\ntruncated").unwrap();
    let out = dir.path().join("out");
    let (ok, stdout, err) = run(&[
        "convert",
        "egodex",
        dir.path().join("egodex").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(err.contains("2.hdf5"), "the skipped file is named: {err}");
    let v = last_json(&stdout);
    assert_eq!(
        (
            v["episodes"].as_u64(),
            v["frames"].as_u64(),
            v["skipped"].as_u64()
        ),
        (Some(2), Some(80), Some(1))
    );
    // The converted dataset opens without a mapping and gives the same chunk as the source file.
    let a = run(&[
        "dataset",
        "actions",
        out.to_str().unwrap(),
        "--episode",
        "0",
        "--frame",
        "10",
        "--horizon",
        "4",
        "--json",
    ]);
    let b = run(&[
        "dataset",
        "actions",
        src.join("0.hdf5").to_str().unwrap(),
        "--frame",
        "10",
        "--horizon",
        "4",
        "--json",
    ]);
    assert!(a.0 && b.0, "{} {}", a.2, b.2);
    let (va, vb) = (last_json(&a.1), last_json(&b.1));
    assert_eq!(va["is_pad"], vb["is_pad"]);
    for (x, y) in va["wrist3d"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r.as_array().unwrap())
        .zip(
            vb["wrist3d"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(|r| r.as_array().unwrap()),
        )
    {
        assert!((x.as_f64().unwrap() - y.as_f64().unwrap()).abs() < 1e-6);
    }
}

#[test]
fn stats_writes_norm_stats_for_the_pooled_mixture() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = dir.path().join("recipe.toml");
    std::fs::write(
        &recipe,
        format!(
            "action_hz = 10.0\nhorizon = 4\n[[data]]\npath = {:?}\n[[data]]\npath = {:?}\nmapping = {:?}\n",
            fixtures().join("egodex/part1/fold_towel").display().to_string(),
            fixtures().join("lerobot_v21").display().to_string(),
            fixtures().join("robot_mapping.toml").display().to_string(),
        ),
    )
    .unwrap();
    let out = dir.path().join("norm_stats.json");
    let (ok, _, err) = run(&[
        "stats",
        "--config",
        recipe.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let s = &v["norm_stats"];
    for (c, d) in [("wrist3d", 6), ("eef6d", 12), ("gripper", 2)] {
        for key in ["mean", "std", "q01", "q99"] {
            assert_eq!(s[c][key].as_array().map(Vec::len), Some(d), "{c}.{key}: {v}");
        }
    }
    // Without --out, the statistics go where the recipe reads them (relative to the recipe's folder).
    let text = std::fs::read_to_string(&recipe).unwrap();
    std::fs::write(&recipe, format!("norm_stats = \"runs/ns.json\"\n{text}")).unwrap();
    let (ok, _, err) = run(&["stats", "--config", recipe.to_str().unwrap()]);
    assert!(ok, "{err}");
    let w: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("runs/ns.json")).unwrap()).unwrap();
    assert_eq!(w, v, "the same statistics at the recipe's path");
}

#[test]
fn stats_reads_a_training_recipe_through_its_base_chain() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("recipes")).unwrap();
    // The base names the preset, the data and where the statistics go; the derived recipe only its run.
    std::fs::write(
        dir.path().join("recipes/base.toml"),
        format!(
            "name = \"base\"\nstage = \"III\"\npreset = \"tiny\"\nout = \"../runs/base\"\nsteps = 10\n\
             batch_size = 2\nsupervise = [\"eef6d\", \"gripper\"]\nnorm_stats = \"../runs/ns.json\"\n\
             [[data]]\npath = {:?}\nmapping = {:?}\n",
            fixtures().join("lerobot_v21").display().to_string(),
            fixtures().join("robot_mapping.toml").display().to_string(),
        ),
    )
    .unwrap();
    let derived = dir.path().join("recipes/derived.toml");
    std::fs::write(
        &derived,
        "base = \"base.toml\"\nname = \"derived\"\nout = \"../runs/derived\"\n",
    )
    .unwrap();
    let (ok, _, err) = run(&["stats", "--config", derived.to_str().unwrap()]);
    assert!(ok, "{err}");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("runs/ns.json")).unwrap()).unwrap();
    // Per-step statistics over `tiny`'s horizon (k = 4), not the default 16.
    let steps = v["norm_stats"]["eef6d"]["per_step"]["mean"]
        .as_array()
        .map(Vec::len);
    assert_eq!(steps, Some(4), "{v}");
}

#[test]
fn convert_capture_imports_a_headset_recording() {
    let dir = tempfile::tempdir().unwrap();
    let poses = dir.path().join("capture.jsonl");
    let mut text = String::new();
    for i in 0..12 {
        let x = 0.01 * i as f64;
        text += &format!(
            "{{\"timestamp\": {}, \"head\": [0,0,0,0,0,0,1], \"left\": [{x},0,0.5,0,0,0,1], \"right\": [0.2,0,0.5,0,0,0,1], \"gripper\": [{}, 0]}}\n",
            i as f64 / 30.0,
            (i > 5) as u8
        );
    }
    std::fs::write(&poses, text).unwrap();
    let out = dir.path().join("ds");
    let (ok, _, err) = run(&[
        "convert",
        "capture",
        poses.to_str().unwrap(),
        "--instruction",
        "wave",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let (ok, stdout, err) = run(&[
        "dataset",
        "actions",
        out.to_str().unwrap(),
        "--frame",
        "4",
        "--horizon",
        "2",
        "--json",
    ]);
    assert!(ok, "{err}");
    let v = last_json(&stdout);
    // A capture with hand closure is human_lab: wrist3d and gripper, no eef6d.
    assert!(v["eef6d"].is_null());
    assert_eq!(v["gripper"], serde_json::json!([[0.0, 0.0], [1.0, 0.0]]));
    let w = v["wrist3d"][1][0].as_f64().unwrap();
    assert!((w - 0.02).abs() < 1e-6, "{v}");
}

#[test]
fn dataset_frames_writes_the_decoded_frames_of_the_episode_asked_for() {
    use bridgevla_data::episode::{Episode, FrameSource, SourceKind};
    use bridgevla_data::image::{RgbImage, decode_png};
    use bridgevla_data::lerobot::{DatasetMeta, LeRobotWriter};

    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    // Two episodes of 6 frames whose pixels encode (episode, view, frame).
    let image = |e: usize, v: usize, f: usize| {
        RgbImage::new(
            20,
            12,
            (0..20 * 12 * 3)
                .map(|p| ((p + 40 * e + 7 * v + 3 * f) % 251) as u8)
                .collect(),
        )
        .unwrap()
    };
    let mut w = LeRobotWriter::create(&data, &DatasetMeta::new(SourceKind::Robot, 15.0)).unwrap();
    for e in 0..2 {
        let mut ep = Episode::new(SourceKind::Robot, 15.0, format!("open the drawer {e}"));
        for i in 0..6 {
            let x = 0.01 * i as f32;
            ep.push_frame(
                [0.0, -0.3, 0.5, 0.0, 0.0, 0.0, 1.0],
                [x, 0.1, 0.4, 0.0, 0.0, 0.0, 1.0],
                [0.3, x, 0.4, 0.0, 0.0, 0.0, 1.0],
            );
        }
        ep.gripper = Some(vec![[0.0, 1.0]; 6]);
        let frames =
            |v: usize| FrameSource::Decoded((0..6).map(|f| image(e, v, f)).collect::<Vec<_>>().into());
        ep.cameras.head = Some(frames(0));
        ep.cameras.left_wrist = Some(frames(1));
        w.write_episode(&ep).unwrap();
    }
    w.finish().unwrap();

    let out = tmp.path().join("frames");
    let (ok, stdout, stderr) = run(&[
        "dataset",
        "frames",
        data.to_str().unwrap(),
        "--episode",
        "1",
        "--frames",
        "0,5",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let v = last_json(&stdout);
    assert_eq!(
        (v["episode"].as_u64(), v["frames"].as_u64()),
        (Some(1), Some(6)),
        "{v}"
    );
    assert_eq!(v["instruction"], "open the drawer 1");
    let views = v["views"].as_array().unwrap();
    let keys: Vec<&str> = views.iter().map(|v| v["key"].as_str().unwrap()).collect();
    assert_eq!(keys, ["observation.images.head", "observation.images.left_wrist"]);
    for (vi, view) in views.iter().enumerate() {
        let files = view["files"].as_array().unwrap();
        assert_eq!(files.len(), 2);
        for (file, f) in files.iter().zip([0, 5]) {
            assert_eq!(
                (file["frame"].as_u64(), file["width"].as_u64()),
                (Some(f), Some(20))
            );
            let png = std::fs::read(file["file"].as_str().unwrap()).unwrap();
            assert_eq!(decode_png(&png).unwrap(), image(1, vi, f as usize), "{file}");
        }
    }

    let (ok, _, stderr) = run(&[
        "dataset",
        "frames",
        data.to_str().unwrap(),
        "--episode",
        "0",
        "--frames",
        "2,6",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !ok && stderr.contains("frame 6 is past the end of episode 0 (6 frames)"),
        "{stderr}"
    );
}
