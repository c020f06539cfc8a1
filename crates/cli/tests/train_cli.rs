//! `bridgevla train` end to end on simulated data, with the vision-language stream on: a run SIGKILLed at
//! moments spread over it (inside each phase of a checkpoint save, and after delays drawn from a seeded
//! generator) and resumed each time ends with the same bytes as an uninterrupted run (weights, optimizer
//! state, logged losses), and every checkpoint folder a kill leaves verifies against its manifest; the same
//! holds for two local ranks, where the surviving rank stops with an error naming the killed or hung one;
//! two ranks all-reducing over TCP match one process with the combined batch, gradient norm included. The
//! runs also use image augmentation and the state input.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bridgevla_actions::rng::CounterRng;
use bridgevla_data::image::{RgbImage, encode_png};
use bridgevla_train::checkpoint::{PAUSE_ENV, Verified, verify};
use bridgevla_train::distributed::TIMEOUT_ENV;
use serde_json::Value;

mod common;
use common::{bin, collect_robot, ok};

fn recipe() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes/sim/stage2_cotrain.toml")
}

/// Two robot pick-and-place episodes from the simulator.
fn robot_data(dir: &Path) -> PathBuf {
    let out = dir.join("robot");
    collect_robot(&out, "pick_place", 2);
    out
}

/// A two-record vision-language dataset (one image), so that runs train the VL stream too.
fn vl_data(dir: &Path) -> PathBuf {
    let vl = dir.join("vl");
    std::fs::create_dir_all(&vl).unwrap();
    let img = RgbImage::new(8, 6, [30, 60, 90].repeat(48)).unwrap();
    std::fs::write(vl.join("a.png"), encode_png(&img).unwrap()).unwrap();
    let json = vl.join("vl.jsonl");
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

/// What a run trains on: robot episodes, and VL data when `vl` is set.
struct Data {
    robot: PathBuf,
    vl: Option<PathBuf>,
}

fn overrides(data: &Data, out: &Path, steps: u64, batch: usize) -> Vec<String> {
    let mut o = vec![
        "preset=tiny".into(),
        format!("steps={steps}"),
        format!("batch_size={batch}"),
        "kv_repeat=2".into(),
        "init.checkpoint=\"\"".into(),
        "norm_stats=\"\"".into(),
        "log_every=1".into(),
        "checkpoint.every=5".into(),
        "checkpoint.keep_last=10".into(),
        // Augmentation and the state input ride along: both must resume and split across ranks exactly.
        "augment={shift = 2, brightness = 0.1, contrast = 0.1}".into(),
        "state_input=true".into(),
        format!("data=[{{path = {:?}}}]", data.robot.display().to_string()),
        format!("out={:?}", out.display().to_string()),
    ];
    match &data.vl {
        Some(vl) => o.extend([
            "vl_batch_size=2".into(),
            format!("vl=[{{path = {:?}}}]", vl.display().to_string()),
        ]),
        None => o.push("vl_batch_size=0".into()),
    }
    o
}

fn train(args: &[String]) -> Command {
    let mut c = bin();
    c.arg("train").arg("--config").arg(recipe());
    for a in args {
        c.arg("--set").arg(a);
    }
    c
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

/// Every checkpoint folder of a run, by step.
fn checkpoints(run: &Path) -> Vec<(u64, PathBuf)> {
    let mut steps: Vec<(u64, PathBuf)> = std::fs::read_dir(run.join("checkpoints"))
        .map(|d| {
            d.filter_map(|e| {
                let e = e.ok()?;
                let n = e.file_name().to_str()?.strip_prefix("step_")?.parse().ok()?;
                Some((n, e.path()))
            })
            .collect()
        })
        .unwrap_or_default();
    steps.sort();
    steps
}

/// What a kill must leave: every `step_*` folder complete, i.e. verifying against its manifest.
fn assert_all_verify(run: &Path, after: &str) {
    for (_, c) in checkpoints(run) {
        match verify(&c) {
            Ok(Verified::Manifest { .. }) => {}
            other => panic!("{} after {after}: {other:?}", c.display()),
        }
    }
}

/// Reads `child`'s stderr until the pause hook says it stopped inside a save (panics if it exits first).
fn wait_for_pause(child: &mut Child) {
    let stderr = child.stderr.take().unwrap();
    for line in BufReader::new(stderr).lines() {
        if line.unwrap().starts_with(&format!("{PAUSE_ENV}: paused at")) {
            return;
        }
    }
    panic!("the run ended without reaching its pause point");
}

/// Waits up to `delay` for `child` to end; kills it (SIGKILL) if it is still running. True if it was killed.
fn kill_after(child: &mut Child, delay: Duration) -> bool {
    let until = Instant::now() + delay;
    while Instant::now() < until {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    true
}

/// Kill delays drawn from a seeded generator: moments spread over 10–90 % of `span` (how long an
/// uninterrupted run took on this machine, so that the kills land inside runs on fast and slow machines).
fn kill_delays(seed: u64, n: usize, span: Duration) -> Vec<Duration> {
    let mut rng = CounterRng::from_seed(seed);
    (0..n)
        .map(|_| span.mul_f64(0.1 + 0.8 * (rng.next_u64() % 1000) as f64 / 1000.0))
        .collect()
}

/// The files of `run`'s last checkpoint and its losses equal `reference`'s.
fn assert_same_bytes(reference: &Path, run: &Path, steps: u64, what: &str) {
    let (ca, cb) = (checkpoints(reference), checkpoints(run));
    assert_eq!(
        ca.iter().map(|c| c.0).collect::<Vec<_>>(),
        cb.iter().map(|c| c.0).collect::<Vec<_>>(),
        "the checkpoints kept after {what}"
    );
    let ((sa, ca), (sb, cb)) = (ca.last().unwrap(), cb.last().unwrap());
    assert_eq!((*sa, *sb), (steps, steps));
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
        assert!(x == y, "{f} differs after {what}");
    }
    assert_eq!(losses(reference), losses(run), "the logged losses after {what}");
    assert_eq!(losses(reference).len(), steps as usize);
}

#[test]
fn sigkill_inside_saves_and_at_random_moments_resumes_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let data = Data {
        robot: robot_data(dir.path()),
        vl: Some(vl_data(dir.path())),
    };
    let steps = 30;
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let args = |out: &Path| {
        let mut o = overrides(&data, out, steps, 2);
        // Few kept, so that kills also land around pruning.
        o.push("checkpoint.keep_last=2".into());
        o
    };
    let started = Instant::now();
    ok(&mut train(&args(&a)));
    let span = started.elapsed();

    // A kill in each phase of a save (the hook stops the run there), each run resuming the last one.
    for pause in ["5:files", "10:manifest", "15:rename", "15:prune"] {
        let mut c = train(&args(&b));
        c.arg("--resume")
            .env(PAUSE_ENV, pause)
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = c.spawn().unwrap();
        wait_for_pause(&mut child);
        child.kill().unwrap();
        child.wait().unwrap();
        assert_all_verify(&b, &format!("a kill at {pause}"));
    }
    let kept: Vec<u64> = checkpoints(&b).iter().map(|c| c.0).collect();
    assert_eq!(kept, [5, 10, 15], "the kill before pruning left step 5");
    let mut c = train(&args(&b));
    c.arg("--resume");
    ok(&mut c);
    assert_same_bytes(&a, &b, steps, "kills inside each phase of a save");

    // Another run killed at moments drawn from a seeded generator, wherever they land.
    let r = dir.path().join("r");
    let mut killed = Vec::new();
    for delay in kill_delays(21, 4, span) {
        let mut c = train(&args(&r));
        c.arg("--resume").stdout(Stdio::null()).stderr(Stdio::null());
        let mut child = c.spawn().unwrap();
        if kill_after(&mut child, delay) {
            assert_all_verify(&r, &format!("a kill after {delay:?}"));
            killed.push((delay, checkpoints(&r).last().map(|c| c.0)));
        }
    }
    // Where the kills land depends on the machine's speed; the test holds wherever that is.
    eprintln!("killed at random moments (delay, newest checkpoint left): {killed:?}");
    let mut c = train(&args(&r));
    c.arg("--resume");
    ok(&mut c);
    assert_same_bytes(
        &a,
        &r,
        steps,
        &format!("{} kills at random moments", killed.len()),
    );
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Rank `r` of a two-process job on `port` (stderr piped: the tests read what a failing rank says).
fn rank(args: &[String], r: usize, port: u16) -> Command {
    let mut c = train(args);
    c.env("RANK", r.to_string())
        .env("WORLD_SIZE", "2")
        .env("MASTER_ADDR", "127.0.0.1")
        .env("MASTER_PORT", port.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// Waits for a rank and returns whether it succeeded, with its stderr.
fn finish(c: Child) -> (bool, String) {
    let out = c.wait_with_output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs both ranks to completion.
fn both_ranks(args: &[String], resume: bool) {
    let port = free_port();
    let ranks: Vec<Child> = (0..2)
        .map(|r| {
            let mut c = rank(args, r, port);
            if resume {
                c.arg("--resume");
            }
            c.spawn().unwrap()
        })
        .collect();
    for c in ranks {
        let (success, stderr) = finish(c);
        assert!(success, "{stderr}");
    }
}

#[test]
fn two_ranks_over_tcp_match_one_process_with_the_combined_batch() {
    let dir = tempfile::tempdir().unwrap();
    let data = Data {
        robot: robot_data(dir.path()),
        vl: None,
    };
    let one = dir.path().join("one");
    ok(&mut train(&overrides(&data, &one, 3, 4)));
    let two = dir.path().join("two");
    both_ranks(&overrides(&data, &two, 3, 4), false);
    let load = |run: &Path| {
        let (_, ckpt) = checkpoints(run).pop().unwrap();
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
    assert_eq!(l1.len(), l2.len());
    // The loss and the (pre-clipping) gradient norm of the global batch: an all-reduce that averaged
    // instead of summed would halve both, which Adam's update alone would hardly show.
    for key in ["loss", "grad_norm"] {
        for (x, y) in l1.iter().zip(&l2) {
            let (x, y) = (x[key].as_f64().unwrap(), y[key].as_f64().unwrap());
            assert!((x - y).abs() < 1e-5 * x.abs().max(1.0), "{key}: {x} vs {y}");
        }
    }
}

#[test]
fn two_ranks_killed_or_hung_stop_naming_the_rank_and_resume_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let data = Data {
        robot: robot_data(dir.path()),
        vl: Some(vl_data(dir.path())),
    };
    let steps = 20;
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    // A short timeout so that the hung rank is given up on quickly (tiny steps take milliseconds).
    let timeout = "8";
    let started = Instant::now();
    both_ranks(&overrides(&data, &a, steps, 4), false);
    let span = started.elapsed();
    let args = overrides(&data, &b, steps, 4);

    // Rank 0 is killed inside a save: rank 1, waiting in the next all-reduce, stops naming rank 0.
    let port = free_port();
    let mut r0 = rank(&args, 0, port).env(PAUSE_ENV, "10:rename").spawn().unwrap();
    let r1 = rank(&args, 1, port).env(TIMEOUT_ENV, timeout).spawn().unwrap();
    wait_for_pause(&mut r0);
    r0.kill().unwrap();
    r0.wait().unwrap();
    let (success, stderr) = finish(r1);
    assert!(
        !success && stderr.contains("rank 0 closed the connection"),
        "{stderr}"
    );
    assert_eq!(checkpoints(&b).iter().map(|c| c.0).collect::<Vec<_>>(), [5]);

    // Rank 1 stops responding (SIGSTOP) once step 10 is saved: rank 0 gives up on it after the timeout.
    let port = free_port();
    let spawn = |r: usize, port: u16| {
        rank(&args, r, port)
            .arg("--resume")
            .env(TIMEOUT_ENV, timeout)
            .spawn()
            .unwrap()
    };
    let (r0, mut r1) = (spawn(0, port), spawn(1, port));
    let deadline = Instant::now() + Duration::from_secs(120);
    while checkpoints(&b).last().is_none_or(|c| c.0 < 10) {
        assert!(Instant::now() < deadline, "no step-10 checkpoint appeared");
        std::thread::sleep(Duration::from_millis(5));
    }
    let stopped = Command::new("kill")
        .args(["-STOP", &r1.id().to_string()])
        .status()
        .unwrap();
    assert!(stopped.success());
    let (success, stderr) = finish(r0);
    assert!(
        !success && stderr.contains(&format!("rank 1 did not answer within {timeout} s")),
        "{stderr}"
    );
    r1.kill().unwrap();
    r1.wait().unwrap();
    assert_all_verify(&b, "a hung rank 1");

    // Rank 0 killed at a moment drawn from a seeded generator, wherever it lands.
    // The resumed run starts halfway (step 10 of 20): moments over the first half of a full run's time.
    for delay in kill_delays(7, 1, span / 2) {
        let port = free_port();
        let (mut r0, r1) = (spawn(0, port), spawn(1, port));
        if kill_after(&mut r0, delay) {
            let (success, stderr) = finish(r1);
            // Killed before the rendezvous, rank 1 finds no rank 0 to connect to.
            assert!(
                success || stderr.contains("rank 0") || stderr.contains("rendezvous"),
                "{stderr}"
            );
            eprintln!(
                "rank 0 killed after {delay:?}: rank 1 said {:?}",
                stderr.lines().last()
            );
            assert_all_verify(&b, &format!("a kill of rank 0 after {delay:?}"));
        } else {
            finish(r1);
        }
    }
    both_ranks(&args, true);
    assert_same_bytes(&a, &b, steps, "two-rank kills and a hang");
}

#[test]
fn a_damaged_checkpoint_is_named_by_the_commands_that_load_it() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("init");
    ok(bin().args(["init", "--preset", "tiny", "--out"]).arg(&ckpt));
    assert!(
        matches!(verify(&ckpt), Ok(Verified::Manifest { .. })),
        "init seals its folder"
    );
    // A copy cut short.
    let model = ckpt.join("model.safetensors");
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() - 1000]).unwrap();
    let said = format!(
        "{}: {} bytes, the manifest says {} (truncated or cut short)",
        model.display(),
        bytes.len() - 1000,
        bytes.len()
    );
    let data = Data {
        robot: robot_data(dir.path()),
        vl: None,
    };
    let mut args = overrides(&data, &dir.path().join("run"), 1, 2);
    args.push(format!("init.checkpoint={:?}", ckpt.display().to_string()));
    let mut serve = bin();
    serve.args(["serve", "--port", "0", "--checkpoint"]).arg(&ckpt);
    for mut cmd in [train(&args), serve] {
        let out = cmd.output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            // Said once: the error chain does not repeat it.
            !out.status.success() && stderr.matches(&said).count() == 1,
            "{cmd:?}:\n{stderr}"
        );
    }
}
