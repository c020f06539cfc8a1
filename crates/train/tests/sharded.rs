//! ZeRO-1 (`optim.shard_state`) on `tiny` with two local ranks over TCP, each keeping AdamW's moments for its
//! half of the parameters: the run ends with the bytes of two unsharded ranks (weights, `optimizer.safetensors`
//! — rank 0 gathers the whole state, so the file is the unsharded one — trainer state, logged losses), and
//! close to one process with the combined batch; a sharded run SIGKILLed inside a checkpoint save and
//! resumed ends with the bytes of an uninterrupted one. The test binary re-runs itself as the ranks
//! (`BRIDGEVLA_SHARDED_WORKER` selects the worker path, `BRIDGEVLA_SHARDED_JOB` carries its recipe).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;

use bridgevla_train::checkpoint::PAUSE_ENV;
use bridgevla_train::distributed::WorldConfig;
use bridgevla_train::metrics::MetricsLog;
use bridgevla_train::recipe::TrainRecipe;
use bridgevla_train::trainer::{Trainer, resolve_checkpoint};
use candle_core::{Device, Tensor};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use serde_json::Value;

#[allow(dead_code)] // each test binary uses part of the shared data helpers
mod common;
mod ranks;
use common::{Data, FROM_VLM, data, recipes, tiny};

const WORKER: &str = "BRIDGEVLA_SHARDED_WORKER";
const JOB: &str = "BRIDGEVLA_SHARDED_JOB";

/// What a rank runs: the recipe overrides, and whether it resumes.
#[derive(Debug, Serialize, Deserialize)]
struct Job {
    overrides: Vec<String>,
    resume: bool,
}

fn recipe(overrides: &[String]) -> TrainRecipe {
    TrainRecipe::load(&recipes().join("stage2_cotrain.toml"), overrides).unwrap()
}

#[test]
fn sharded_worker() {
    // Only does something when launched as a rank by the tests below.
    let Ok(out) = std::env::var(WORKER) else {
        return;
    };
    let job: Job = serde_json::from_str(&std::env::var(JOB).unwrap()).unwrap();
    let world = WorldConfig::from_env().unwrap();
    let summary = Trainer::new(recipe(&job.overrides), &world, job.resume)
        .unwrap()
        .run(&ProgressBar::hidden())
        .unwrap();
    std::fs::write(out, summary.steps.to_string()).unwrap();
}

/// A `steps`-step Stage II run into `out` with VL data; Adam steps of lr 2e-4 from the first step on.
fn overrides(d: &Data, out: &str, steps: u64, shard: bool) -> Vec<String> {
    let extra = [
        format!("steps={steps}"),
        "vl_batch_size=2".into(),
        "optim.warmup_steps=1".into(),
        "checkpoint.every=2".into(),
        "checkpoint.keep_last=10".into(),
        format!("optim.shard_state={shard}"),
        FROM_VLM.into(),
    ];
    tiny(d, out, &[&d.robot, &d.human_lab], &extra)
}

/// Runs two ranks of `job` to completion; the steps each ran.
fn two_ranks(job: &Job, dir: &Path) -> Vec<u64> {
    let json = serde_json::to_string(job).unwrap();
    ranks::spawn_ranks("sharded_worker", WORKER, 2, dir, |_, c| {
        c.env(JOB, &json);
    })
    .into_iter()
    .map(|(mut child, out)| {
        assert!(child.wait().unwrap().success(), "a rank failed");
        std::fs::read_to_string(out).unwrap().parse().unwrap()
    })
    .collect()
}

fn checkpoint_files(run: &Path) -> Vec<(String, Vec<u8>)> {
    let ckpt = resolve_checkpoint(run).unwrap();
    ["model.safetensors", "optimizer.safetensors", "trainer_state.json"]
        .iter()
        .map(|f| (f.to_string(), std::fs::read(ckpt.join(f)).unwrap()))
        .collect()
}

/// The logged losses, gradient norms and learning rates (timings differ between runs; these must not).
fn losses(run: &Path) -> Vec<Value> {
    MetricsLog::read(&run.join("metrics.jsonl"))
        .unwrap()
        .iter()
        .map(|line| {
            let keep = line
                .as_object()
                .unwrap()
                .iter()
                .filter(|(k, _)| k.starts_with("loss") || ["step", "grad_norm", "lr"].contains(&k.as_str()))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            Value::Object(keep)
        })
        .collect()
}

fn tensors(run: &Path, file: &str) -> std::collections::HashMap<String, Tensor> {
    candle_core::safetensors::load(resolve_checkpoint(run).unwrap().join(file), &Device::Cpu).unwrap()
}

#[test]
fn two_sharded_ranks_equal_two_unsharded_ranks_and_one_process_with_the_combined_batch() {
    let d = data();
    let dir = d.dir.path().to_path_buf();
    let steps = 3;
    for shard in [true, false] {
        let out = if shard { "sharded" } else { "unsharded" };
        let job = Job {
            overrides: overrides(&d, out, steps, shard),
            resume: false,
        };
        assert_eq!(two_ranks(&job, &dir.join(format!("{out}-ranks"))), vec![steps; 2]);
    }
    let mut one = Trainer::new(recipe(&overrides(&d, "one", steps, true)), &WorldConfig::single(), false).unwrap();
    one.run(&ProgressBar::hidden()).unwrap();

    let (sharded, unsharded, one) = (dir.join("sharded"), dir.join("unsharded"), dir.join("one"));
    for ((f, a), (_, b)) in checkpoint_files(&sharded).iter().zip(checkpoint_files(&unsharded)) {
        assert!(*a == b, "{f}: the sharded run's differs from the unsharded ranks'");
    }
    assert_eq!(losses(&sharded), losses(&unsharded));
    assert_eq!(losses(&sharded).len(), steps as usize);

    // One process sums the batch's gradient in another order than the ranks' reduction (which also sends
    // the losses as f32): close, not equal. Three Adam steps of lr 2e-4 move weights far more than 1e-5.
    for file in ["model.safetensors", "optimizer.safetensors"] {
        let (a, b) = (tensors(&sharded, file), tensors(&one, file));
        assert_eq!(a.len(), b.len(), "{file}");
        for (name, x) in &a {
            let x = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let y = b[name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let scale = y.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
            let diff = x.iter().zip(&y).fold(0f32, |m, (p, q)| m.max((p - q).abs()));
            assert!(diff <= 1e-4 * scale + 1e-7, "{file} {name}: max |Δ| {diff}, max |x| {scale}");
        }
    }
    let (l2, l1) = (losses(&sharded), losses(&one));
    for key in ["loss", "grad_norm"] {
        for (x, y) in l2.iter().zip(&l1) {
            let (x, y) = (x[key].as_f64().unwrap(), y[key].as_f64().unwrap());
            assert!((x - y).abs() < 1e-5 * y.abs().max(1.0), "{key}: {x} vs {y}");
        }
    }
}

fn run_dir(d: &Data, name: &str) -> PathBuf {
    d.dir.path().join(name)
}

#[test]
fn a_sharded_run_killed_inside_a_save_resumes_to_the_bytes_of_an_uninterrupted_one() {
    let d = data();
    let steps = 6;
    let job = |out: &str, resume: bool| Job {
        overrides: overrides(&d, out, steps, true),
        resume,
    };
    assert_eq!(two_ranks(&job("a", false), &run_dir(&d, "ranks-a")), vec![steps; 2]);

    // Rank 0 stops inside the save of step 4, after the ranks' moments were gathered to it; SIGKILL.
    let json = serde_json::to_string(&job("b", false)).unwrap();
    let mut children = ranks::spawn_ranks("sharded_worker", WORKER, 2, &run_dir(&d, "ranks-b"), |r, c| {
        c.env(JOB, &json).stderr(Stdio::piped());
        if r == 0 {
            c.env(PAUSE_ENV, "4:files");
        }
    });
    let stderr = children[0].0.stderr.take().unwrap();
    let paused = BufReader::new(stderr)
        .lines()
        .any(|l| l.unwrap().starts_with(&format!("{PAUSE_ENV}: paused at")));
    assert!(paused, "rank 0 ended without reaching its pause point");
    children[0].0.kill().unwrap();
    for (child, _) in &mut children {
        child.wait().unwrap();
    }
    let kept: Vec<String> = std::fs::read_dir(run_dir(&d, "b").join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with("step_"))
        .collect();
    assert_eq!(kept, ["step_000000002"], "the kill left step 2 only");

    assert_eq!(two_ranks(&job("b", true), &run_dir(&d, "ranks-c")), vec![steps - 2; 2]);
    for ((f, a), (_, b)) in checkpoint_files(&run_dir(&d, "a"))
        .iter()
        .zip(checkpoint_files(&run_dir(&d, "b")))
    {
        assert!(*a == b, "{f} differs from the uninterrupted run's");
    }
    assert_eq!(losses(&run_dir(&d, "a")), losses(&run_dir(&d, "b")));
}
