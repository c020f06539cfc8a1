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
    let mut trainer = Trainer::new(recipe(&job.overrides), &world, job.resume).unwrap();
    let steps = trainer.run(&ProgressBar::hidden()).unwrap().steps;
    let opt = trainer.optimizer();
    let owned = opt.owned();
    let done = Done {
        steps,
        owned: (owned.start, owned.end),
        params: opt.params().len(),
        state_values: opt.flat_state().unwrap().len(),
    };
    std::fs::write(out, serde_json::to_string(&done).unwrap()).unwrap();
}

/// What a rank reports when it is done.
#[derive(Debug, PartialEq, Serialize, Deserialize)]
struct Done {
    /// Steps this invocation ran.
    steps: u64,
    /// The parameters (indices in sorted order) whose moments it kept.
    owned: (usize, usize),
    params: usize,
    /// The moments it kept, in f32 values.
    state_values: usize,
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

/// Runs two ranks of `job` to completion; what each reported.
fn two_ranks(job: &Job, dir: &Path) -> Vec<Done> {
    let json = serde_json::to_string(job).unwrap();
    ranks::run_ranks("sharded_worker", WORKER, 2, dir, |_, c| {
        c.env(JOB, &json);
    })
    .iter()
    .map(|out| serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap())
    .collect()
}

fn steps_of(done: &[Done]) -> Vec<u64> {
    done.iter().map(|d| d.steps).collect()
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
    let mut done = Vec::new();
    for shard in [true, false] {
        let out = if shard { "sharded" } else { "unsharded" };
        let job = Job {
            overrides: overrides(&d, out, steps, shard),
            resume: false,
        };
        done.push(two_ranks(&job, &dir.join(format!("{out}-ranks"))));
        assert_eq!(steps_of(&done[done.len() - 1]), vec![steps; 2]);
    }
    // Sharded, rank 0 kept the moments of the first parameters and rank 1 of the rest, together what each
    // unsharded rank kept.
    let ([s0, s1], [u0, u1]) = (&done[0][..], &done[1][..]) else {
        panic!("two ranks each");
    };
    let n = s0.params;
    assert!(
        s0.owned.0 == 0 && s0.owned.1 == s1.owned.0 && s1.owned.1 == n,
        "{s0:?} {s1:?}"
    );
    assert!(0 < s0.owned.1 && s0.owned.1 < n, "{s0:?}");
    assert_eq!((u0.owned, u1.owned), ((0, n), (0, n)));
    assert_eq!(s0.state_values + s1.state_values, u0.state_values);
    assert!(s0.state_values < u0.state_values && s1.state_values < u0.state_values);
    let mut one = Trainer::new(
        recipe(&overrides(&d, "one", steps, true)),
        &WorldConfig::single(),
        false,
    )
    .unwrap();
    one.run(&ProgressBar::hidden()).unwrap();

    let (sharded, unsharded, one) = (dir.join("sharded"), dir.join("unsharded"), dir.join("one"));
    for ((f, a), (_, b)) in checkpoint_files(&sharded)
        .iter()
        .zip(checkpoint_files(&unsharded))
    {
        assert!(
            *a == b,
            "{f}: the sharded run's differs from the unsharded ranks'"
        );
    }
    assert_eq!(losses(&sharded), losses(&unsharded));
    assert_eq!(losses(&sharded).len(), steps as usize);

    // One process sums the batch's gradient in another order than the ranks' reduction (which also sends
    // the losses as f32): close, not equal. Weights as in the CLI's two-rank test: three Adam steps of lr
    // 2e-4 move a weight by up to 6e-4, the summation order by far less than 1e-5 (3e-7 seen). Moments
    // relative to their tensor's largest (2e-6 seen).
    let max_diff = |x: &Tensor, y: &Tensor| {
        let (x, y) = (x.flatten_all().unwrap(), y.flatten_all().unwrap());
        let (x, y) = (x.to_vec1::<f32>().unwrap(), y.to_vec1::<f32>().unwrap());
        let scale = y.iter().fold(0f32, |m, v| m.max(v.abs()));
        (
            x.iter().zip(&y).fold(0f32, |m, (p, q)| m.max((p - q).abs())),
            scale,
        )
    };
    for (file, relative, tol) in [
        ("model.safetensors", false, 1e-5),
        ("optimizer.safetensors", true, 1e-4),
    ] {
        let (a, b) = (tensors(&sharded, file), tensors(&one, file));
        assert_eq!(a.len(), b.len(), "{file}");
        for (name, x) in &a {
            let (diff, scale) = max_diff(x, &b[name]);
            let bound = if relative { tol * scale } else { tol };
            assert!(
                diff <= bound,
                "{file} {name}: max |Δ| {diff}, largest value {scale}"
            );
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
    assert_eq!(
        steps_of(&two_ranks(&job("a", false), &run_dir(&d, "ranks-a"))),
        vec![steps; 2]
    );

    // Rank 0 stops inside the save of step 4, after the ranks' moments were gathered to it; SIGKILL.
    let json = serde_json::to_string(&job("b", false)).unwrap();
    let mut children = ranks::spawn_ranks("sharded_worker", WORKER, 2, &run_dir(&d, "ranks-b"), |r, c| {
        // Rank 1's test harness would report its failure (rank 0 went away): not this test's.
        c.env(JOB, &json).stdout(Stdio::null()).stderr(Stdio::piped());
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

    assert_eq!(
        steps_of(&two_ranks(&job("b", true), &run_dir(&d, "ranks-c"))),
        vec![steps - 2; 2]
    );
    for ((f, a), (_, b)) in checkpoint_files(&run_dir(&d, "a"))
        .iter()
        .zip(checkpoint_files(&run_dir(&d, "b")))
    {
        assert!(*a == b, "{f} differs from the uninterrupted run's");
    }
    assert_eq!(losses(&run_dir(&d, "a")), losses(&run_dir(&d, "b")));
}
