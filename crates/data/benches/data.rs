//! Data-layer benchmarks (run by hand, never in CI):
//!
//! ```text
//! python3 tools/data/bench_extraction.py make /tmp/bench_egodex     # the files both sides read
//! python3 tools/data/bench_extraction.py run /tmp/bench_egodex      # NumPy + h5py reference
//! cargo bench -p bridgevla-data --bench data -- /tmp/bench_egodex   # this file
//! ```
//!
//! 1. Action extraction: every frame of every EgoDex file → `wrist3d` (k×6) + `eef6d` (k×12) +
//!    `is_pad`, k = 16, HDF5 reading included, one thread — the same work as the Python script.
//! 2. Loader throughput: samples/s with images (three 160×120 PNG views letterboxed to 112,
//!    `sim-s`), k = 16, batch 32, one worker thread.
//!
//! Each prints one JSON object per line.

use std::path::{Path, PathBuf};
use std::time::Instant;

use bridgevla_actions::{Component, ComponentSet, extract_chunk};
use bridgevla_data::chunks::pose_track;
use bridgevla_data::egodex::{EgoDexOptions, find_egodex_files, read_egodex};
use bridgevla_data::episode::{Episode, FrameSource, SourceKind};
use bridgevla_data::image::RgbImage;
use bridgevla_data::lerobot::{DatasetMeta, LeRobotWriter};
use bridgevla_data::loader::{Loader, LoaderConfig};
use bridgevla_data::recipe::DataEntry;

fn extraction(dir: &Path, k: usize) {
    let files = find_egodex_files(dir).expect("benchmark folder (run bench_extraction.py make first)");
    let set = ComponentSet::single(Component::Wrist3d).with(Component::Eef6d);
    let opts = EgoDexOptions {
        video: false,
        ..EgoDexOptions::default()
    };
    let mut best = f64::INFINITY;
    let mut samples = 0;
    for _ in 0..3 {
        let t0 = Instant::now();
        samples = 0;
        let mut checksum = 0.0;
        for f in &files {
            let ep = read_egodex(f, &opts).expect("readable file");
            let track = pose_track(&ep, f).expect("valid poses");
            for t in 0..track.len() {
                let c = extract_chunk(&track, t, k, set).expect("chunk");
                checksum += c.wrist3d.as_ref().map_or(0.0, |w| w[0]);
                samples += 1;
            }
        }
        std::hint::black_box(checksum);
        best = best.min(t0.elapsed().as_secs_f64());
    }
    println!(
        "{}",
        serde_json::json!({"bench": "extraction", "impl": "rust", "files": files.len(), "samples": samples, "seconds": best, "samples_per_s": samples as f64 / best})
    );
}

fn loader(k: usize) {
    let dir = tempfile::tempdir().expect("temp dir");
    let root: PathBuf = dir.path().join("robot");
    let mut w = LeRobotWriter::create(&root, &DatasetMeta::new(SourceKind::Robot, 15.0)).expect("writer");
    for e in 0..6 {
        let n = 150;
        let mut ep = Episode::new(SourceKind::Robot, 15.0, "put the cube into the bowl");
        for i in 0..n {
            let a = i as f32 * 0.02 + e as f32;
            ep.push_frame(
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                [0.1 * a.sin(), 0.0, 0.5, 0.0, 0.0, 0.0, 1.0],
                [0.2, 0.1 * a.cos(), 0.5, 0.0, 0.0, 0.0, 1.0],
            );
        }
        ep.gripper = Some(vec![[0.0, 1.0]; n]);
        // Textured frames, so PNG decoding costs what a rendered scene costs.
        let frames: Vec<RgbImage> = (0..n)
            .map(|i| {
                RgbImage::new(
                    160,
                    120,
                    (0..160 * 120 * 3)
                        .map(|p| ((p * 31 + i * 7) % 256) as u8 ^ ((p / 480) as u8))
                        .collect(),
                )
                .expect("size")
            })
            .collect();
        let src = FrameSource::Decoded(frames.into());
        ep.cameras.head = Some(src.clone());
        ep.cameras.left_wrist = Some(src.clone());
        ep.cameras.right_wrist = Some(src);
        w.write_episode(&ep).expect("episode");
    }
    w.finish().expect("finish");
    let entry = DataEntry::new(root);
    let cfg = LoaderConfig::new(112, k, 32);
    let mut l = Loader::new(&[entry], cfg, None, 0).expect("loader");
    l.next_batch().expect("warm-up batch");
    let batches = 20;
    let t0 = Instant::now();
    for _ in 0..batches {
        std::hint::black_box(l.next_batch().expect("batch"));
    }
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "{}",
        serde_json::json!({"bench": "loader", "views": 3, "image_size": 112, "source": "160x120 PNG", "batch": 32, "workers": 1, "samples_per_s": (batches * 32) as f64 / dt, "batch_ms": dt * 1e3 / batches as f64})
    );
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let dir = args
        .first()
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/tmp/bench_egodex"));
    extraction(&dir, 16);
    loader(16);
}
