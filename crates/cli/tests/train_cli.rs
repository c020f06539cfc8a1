//! `bridgevla train` end to end on simulated data: a run killed with SIGKILL and resumed ends with the same
//! bytes as an uninterrupted run (weights, optimizer state, logged losses); two local ranks all-reducing
//! over TCP match one process with the combined batch. Both runs use image augmentation and the state input.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{bin, ok};

fn recipe() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes/sim/stage2_cotrain.toml")
}

/// Two robot pick-and-place episodes from the simulator.
fn robot_data(dir: &Path) -> PathBuf {
    let out = dir.join("robot");
    ok(bin()
        .args([
            "sim",
            "collect",
            "--embodiment",
            "robot",
            "--tasks",
            "pick_place",
            "--episodes",
            "2",
        ])
        .arg("--out")
        .arg(&out));
    out
}

fn overrides(data: &Path, out: &Path, steps: u64, batch: usize) -> Vec<String> {
    vec![
        "preset=tiny".into(),
        format!("steps={steps}"),
        format!("batch_size={batch}"),
        "kv_repeat=2".into(),
        "vl_batch_size=0".into(),
        "init.checkpoint=\"\"".into(),
        "norm_stats=\"\"".into(),
        "log_every=1".into(),
        "checkpoint.every=5".into(),
        "checkpoint.keep_last=10".into(),
        // Augmentation and the state input ride along: both must resume and split across ranks exactly.
        "augment={shift = 2, brightness = 0.1, contrast = 0.1}".into(),
        "state_input=true".into(),
        format!("data=[{{path = {:?}}}]", data.display().to_string()),
        format!("out={:?}", out.display().to_string()),
    ]
}

fn train(args: &[String]) -> Command {
    let mut c = bin();
    c.arg("train").arg("--config").arg(recipe());
    for a in args {
        c.arg("--set").arg(a);
    }
    c
}

fn last_checkpoint(run: &Path) -> Option<(u64, PathBuf)> {
    let mut steps: Vec<(u64, PathBuf)> = std::fs::read_dir(run.join("checkpoints"))
        .ok()?
        .filter_map(|e| {
            let e = e.ok()?;
            let n = e.file_name().to_str()?.strip_prefix("step_")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    steps.sort();
    steps.pop()
}

fn losses(run: &Path) -> Vec<Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            // Timings differ between runs; the losses must not.
            let keep: serde_json::Map<String, Value> = v
                .as_object()
                .unwrap()
                .iter()
                .filter(|(k, _)| k.starts_with("loss") || *k == "step" || *k == "grad_norm" || *k == "lr")
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            Value::Object(keep)
        })
        .collect()
}

#[test]
fn a_run_killed_with_sigkill_resumes_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let data = robot_data(dir.path());
    let steps = 40;
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    ok(&mut train(&overrides(&data, &a, steps, 2)));

    let mut child = train(&overrides(&data, &b, steps, 2))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(300);
    while last_checkpoint(&b).is_none_or(|(s, _)| s < 5) {
        assert!(Instant::now() < deadline, "no checkpoint appeared");
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    let (killed_at, _) = last_checkpoint(&b).unwrap();
    assert!(killed_at < steps, "the run finished before the kill");

    let mut c = train(&overrides(&data, &b, steps, 2));
    c.arg("--resume");
    ok(&mut c);

    let (sa, ca) = last_checkpoint(&a).unwrap();
    let (sb, cb) = last_checkpoint(&b).unwrap();
    assert_eq!((sa, sb), (steps, steps));
    for f in [
        "model.safetensors",
        "optimizer.safetensors",
        "trainer_state.json",
        "norm_stats.json",
    ] {
        let (x, y) = (
            std::fs::read(ca.join(f)).unwrap(),
            std::fs::read(cb.join(f)).unwrap(),
        );
        assert!(
            x == y,
            "{f} differs after kill -9 at step {killed_at} and --resume"
        );
    }
    assert_eq!(losses(&a), losses(&b));
    assert_eq!(losses(&a).len(), steps as usize);
}

#[test]
fn two_ranks_over_tcp_match_one_process_with_the_combined_batch() {
    let dir = tempfile::tempdir().unwrap();
    let data = robot_data(dir.path());
    let one = dir.path().join("one");
    ok(&mut train(&overrides(&data, &one, 3, 4)));

    let two = dir.path().join("two");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let ranks: Vec<_> = (0..2)
        .map(|r| {
            train(&overrides(&data, &two, 3, 4))
                .env("RANK", r.to_string())
                .env("WORLD_SIZE", "2")
                .env("MASTER_ADDR", "127.0.0.1")
                .env("MASTER_PORT", port.to_string())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in ranks {
        let out = c.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let load = |run: &Path| {
        let (_, ckpt) = last_checkpoint(run).unwrap();
        candle_core::safetensors::load(ckpt.join("model.safetensors"), &candle_core::Device::Cpu).unwrap()
    };
    let (w1, w2) = (load(&one), load(&two));
    assert_eq!(w1.len(), w2.len());
    for (name, a) in &w1 {
        let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = w2[name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let diff = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        // Three Adam steps of lr ≤ 3e-4: summation order alone moves a weight far less than this.
        assert!(diff < 1e-5, "{name}: max |Δ| {diff}");
    }
    let (l1, l2) = (losses(&one), losses(&two));
    for (x, y) in l1.iter().zip(&l2) {
        let (x, y) = (x["loss"].as_f64().unwrap(), y["loss"].as_f64().unwrap());
        assert!((x - y).abs() < 1e-5 * x.abs().max(1.0), "{x} vs {y}");
    }
}
