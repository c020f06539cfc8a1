//! The trainer tests' data: small LeRobot datasets of each source kind, a two-record VL dataset, the
//! statistics pooled over them, and the overrides that turn a committed recipe into a seconds-long `tiny`
//! run over them.

use std::path::{Path, PathBuf};

use bridgevla_actions::SourceKind;
use bridgevla_data::episode::{Episode, FrameSource};
use bridgevla_data::image::{RgbImage, encode_png};
use bridgevla_data::lerobot::{DatasetMeta, LeRobotWriter};
use bridgevla_data::recipe::DataEntry;
use bridgevla_data::stats::pooled_stats;
use indicatif::ProgressBar;

pub fn recipes() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes/sim")
}

pub fn episode(kind: SourceKind, seed: usize, n: usize) -> Episode {
    let mut ep = Episode::new(kind, 15.0, format!("put the cup {seed} into the bowl"));
    for i in 0..n {
        let a = (i * (seed + 1)) as f32 * 0.05;
        ep.push_frame(
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            [0.1 * a, 0.0, 0.5, 0.0, 0.0, (a * 0.3).sin(), (a * 0.3).cos()],
            [0.2, 0.05 * a, 0.5, 0.0, 0.0, 0.0, 1.0],
        );
    }
    let frames: Vec<RgbImage> = (0..n)
        .map(|i| RgbImage::new(8, 6, [i as u8 * 4, 100, 200].repeat(48)).unwrap())
        .collect();
    ep.cameras.head = Some(FrameSource::Decoded(frames.clone().into()));
    if kind != SourceKind::HumanWild {
        ep.gripper = Some((0..n).map(|i| [(i % 7 < 3) as u8 as f32, 1.0]).collect());
    }
    if kind == SourceKind::Robot {
        ep.cameras.left_wrist = Some(FrameSource::Decoded(frames.into()));
    }
    ep
}

pub fn dataset(dir: &Path, kind: SourceKind, lens: &[usize]) {
    let mut w = LeRobotWriter::create(dir, &DatasetMeta::new(kind, 15.0)).unwrap();
    for (i, n) in lens.iter().enumerate() {
        w.write_episode(&episode(kind, i, *n)).unwrap();
    }
    w.finish().unwrap();
}

pub fn vl_dataset(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let img = RgbImage::new(8, 6, [30, 60, 90].repeat(48)).unwrap();
    std::fs::write(dir.join("a.png"), encode_png(&img).unwrap()).unwrap();
    let json = dir.join("vl.jsonl");
    std::fs::write(
        &json,
        concat!(
            r#"{"id": 1, "image": "a.png", "conversations": [{"from": "human", "value": "<image>\nIs the drawer open?"}, {"from": "gpt", "value": "No."}]}"#,
            "\n",
            r#"{"id": 2, "image": "a.png", "conversations": [{"from": "human", "value": "<image>\nWhat is left of the bowl?"}, {"from": "gpt", "value": "A cup."}]}"#,
        ),
    )
    .unwrap();
    json
}

pub struct Data {
    pub dir: tempfile::TempDir,
    pub robot: PathBuf,
    pub fewshot: PathBuf,
    pub human_lab: PathBuf,
    pub human_wild: PathBuf,
    pub vl: PathBuf,
    pub stats: PathBuf,
}

pub fn data() -> Data {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    dataset(&p("robot"), SourceKind::Robot, &[20, 14]);
    dataset(&p("fewshot"), SourceKind::Robot, &[12]);
    dataset(&p("human_lab"), SourceKind::HumanLab, &[16, 10]);
    dataset(&p("human_wild"), SourceKind::HumanWild, &[18]);
    let vl = vl_dataset(&p("vl"));
    // Statistics pooled over the whole chain, as `bridgevla stats --config recipes/sim/chain.toml` does.
    let entries: Vec<DataEntry> = ["robot", "fewshot", "human_lab", "human_wild"]
        .iter()
        .map(|n| DataEntry::new(p(n)))
        .collect();
    let refs: Vec<&DataEntry> = entries.iter().collect();
    let report = pooled_stats(&refs, 15.0, 4, &ProgressBar::hidden()).unwrap();
    let stats = p("norm_stats.json");
    report.stats.save(&stats).unwrap();
    Data {
        robot: p("robot"),
        fewshot: p("fewshot"),
        human_lab: p("human_lab"),
        human_wild: p("human_wild"),
        vl,
        stats,
        dir,
    }
}

pub fn data_list(paths: &[&Path]) -> String {
    let items: Vec<String> = paths
        .iter()
        .map(|p| format!("{{path = {:?}, weight = 1.0}}", p.display().to_string()))
        .collect();
    format!("data=[{}]", items.join(", "))
}

/// Overrides that turn a committed `sim-s` recipe into a seconds-long `tiny` run over the test's data.
pub fn tiny(d: &Data, out: &str, data: &[&Path], extra: &[String]) -> Vec<String> {
    let mut v = vec![
        "preset=tiny".to_string(),
        "steps=2".into(),
        "batch_size=4".into(),
        "kv_repeat=2".into(),
        "log_every=1".into(),
        "checkpoint.every=1".into(),
        format!("out={:?}", d.dir.path().join(out).display().to_string()),
        format!("norm_stats={:?}", d.stats.display().to_string()),
        data_list(data),
        format!("vl=[{{path = {:?}}}]", d.vl.display().to_string()),
    ];
    v.extend_from_slice(extra);
    v
}

/// Stage II recipes start from Stage I; these tests start from fresh weights instead.
pub const FROM_VLM: &str = "init.checkpoint=\"\"";
