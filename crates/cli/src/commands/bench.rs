//! `bridgevla bench prefix|chunk|train-step|memory|serve`: random weights, this machine's threads; the last
//! line of each is one JSON object (SPEC §8), with the CPU's model (`"cpu"`) and the CPU kernel path in use
//! (`"kernels"`: `avx512`, `avx2` or `portable`, set with `BRIDGEVLA_CPU_KERNELS`; `cuda` on a GPU).
//!
//! `bench memory` runs nothing: it prints the memory model's prediction of one training step's peak bytes
//! per rank ([`bridgevla_train::memory`]), after a table unless `--json`.
//!
//! `bench serve` measures our server (in this process, the random-weight preset or `--checkpoint` behind
//! it; `--rtc`: real-time chunking requests) with one sequential client and then `--clients` concurrent
//! ones, reporting p50/p99 of `infer_ms` and of the round trip and every failed request (a failure makes
//! the exit code 1, after the JSON line); then, unless `--model-only`, our server around [`CheapPolicy`], a
//! policy that only costs the model's median time per request; with `--python`, then
//! `tools/serve/openpi_style_server.py` (openpi's `WebsocketPolicyServer` design: `websockets` +
//! `openpi_client.msgpack_numpy`) around the same cheap policy, driven by the same client and observation,
//! so both overheads come from one run on one machine and the ratios compare server designs only.

use std::process::ExitCode;

use anyhow::{Context, anyhow};
use bridgevla_model::layers::cpu_kernels;
use bridgevla_model::policy::bench::bench_chunk;
use bridgevla_model::qwen2_5_vl::bench::bench_prefix;
use bridgevla_model::qwen2_5_vl::config::Qwen25VlConfig;
use bridgevla_train::bench::bench_train_step;
use bridgevla_train::memory::{MemoryConfig, MemoryEstimate, estimate_preset};

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use bridgevla_actions::{NormMode, NormStatsFile, Normalizer};
use bridgevla_model::policy::random_inference_policy;
use bridgevla_serve::bench::{CheapPolicy, LoadConfig, LoadReport, RtcLoad, bench_observation, drive};
use bridgevla_serve::{ModelPolicy, ServerConfig, spawn};
use serde_json::json;

use crate::args::{BenchCommand, BenchMemoryArgs, BenchServeArgs};

fn vlm_preset(name: &str) -> anyhow::Result<Qwen25VlConfig> {
    Qwen25VlConfig::preset(name)
        .ok_or_else(|| anyhow!("unknown preset {name:?} (expected tiny, sim-s or bridge-4b)"))
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<ExitCode> {
    let device = bridgevla_model::default_device().context("opening the compute device")?;
    // SPEC §8: every benchmark names the CPU and the CPU kernel path (checked before the long part).
    let kernels = if device.is_cuda() {
        "cuda"
    } else {
        cpu_kernels::kernels_name().context("choosing the CPU kernels")?
    };
    let mut json = match cmd {
        BenchCommand::Prefix(a) => {
            let r = bench_prefix(
                &vlm_preset(&a.preset)?,
                a.views,
                a.image_size,
                a.prompt_tokens,
                a.iters,
                a.unpacked,
                &device,
            )?;
            serde_json::to_value(r)?
        }
        BenchCommand::Serve(a) => bench_serve(a, &device)?,
        BenchCommand::Chunk(a) => serde_json::to_value(bench_chunk(&a.preset, a.iters, &device)?)?,
        BenchCommand::TrainStep(a) => serde_json::to_value(bench_train_step(
            &a.preset,
            a.batch,
            a.kv_repeat,
            a.precision,
            a.iters,
            &device,
        )?)?,
        BenchCommand::Memory(a) => bench_memory(&a)?,
    };
    if let Some(fields) = json.as_object_mut() {
        fields.insert("cpu".into(), json!(cpu_kernels::cpu_model()));
        fields.insert("kernels".into(), json!(kernels));
    }
    println!("{json}");
    // Only `bench serve` counts failed requests; a load run with failures did not measure the server.
    let failed = json.get("failed_requests").and_then(|v| v.as_u64()).unwrap_or(0);
    if failed > 0 {
        eprintln!("{failed} requests failed (see first_error in the JSON line)");
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// The memory model's prediction for `a`, after a table unless `--json`.
fn bench_memory(a: &BenchMemoryArgs) -> anyhow::Result<serde_json::Value> {
    let cfg = MemoryConfig {
        batch: a.batch,
        kv_repeat: a.kv_repeat,
        vl_batch: a.vl_batch,
        precision: a.precision,
        world_size: a.world_size,
        checkpointing: a.checkpointing,
        lora_rank: a.lora,
        threads: candle_core::utils::get_num_threads(),
        ..MemoryConfig::default()
    };
    let e = estimate_preset(&a.preset, &cfg).with_context(|| format!("the memory model of {}", a.preset))?;
    if !a.json {
        print!("{}", memory_table(&a.preset, &e));
    }
    Ok(serde_json::to_value(e)?)
}

/// The prediction as a readable table (GiB).
fn memory_table(preset: &str, e: &MemoryEstimate) -> String {
    let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
    let b = &e.breakdown;
    let mut rows = vec![
        ("weights", b.weights),
        ("master weights", b.master_weights),
        ("moments", b.moments),
        ("gradients", b.gradients),
        ("activations", b.activations),
        ("workspace", b.workspace),
    ];
    rows.push(("peak per rank", e.peak_bytes));
    let mut out = format!(
        "{preset}: {} parameters ({} trainable), prefix {} tokens, {} draws of {} suffix tokens; peak in {}\n",
        e.params.total, e.params.trainable, e.prefix_tokens, e.draws, e.suffix_tokens, e.peak_phase
    );
    for (name, bytes) in rows {
        out.push_str(&format!("  {name:<16} {:>9.2} GiB\n", gib(bytes)));
    }
    for (part, bytes) in &e.activation_parts {
        out.push_str(&format!("    activations/{part:<12} {:>9.2} GiB\n", gib(*bytes)));
    }
    if !e.modelled_only.is_empty() {
        out.push_str(&format!("  modelled only: {}\n", e.modelled_only.join(", ")));
    }
    out
}

/// One sequential run and one concurrent run against `url`.
fn load_runs(
    url: &str,
    a: &BenchServeArgs,
    rtc: Option<RtcLoad>,
) -> anyhow::Result<(LoadReport, LoadReport)> {
    let obs = bench_observation(a.image_size, a.views as usize);
    let seq = LoadConfig {
        requests: a.requests,
        clients: 1,
        warmup: 5,
        rtc,
    };
    let conc = LoadConfig {
        clients: a.clients.max(1),
        warmup: 2,
        ..seq
    };
    let s = drive(url, &obs, seq).with_context(|| format!("sequential load on {url}"))?;
    let c = drive(url, &obs, conc).with_context(|| format!("concurrent load on {url}"))?;
    Ok((s, c))
}

fn bench_serve(a: BenchServeArgs, device: &candle_core::Device) -> anyhow::Result<serde_json::Value> {
    let (policy, checkpoint) = match &a.checkpoint {
        Some(dir) => {
            // A training run folder stands for its newest checkpoint.
            let dir = bridgevla_train::trainer::resolve_checkpoint(dir)?;
            let policy = ModelPolicy::load(&dir, device)
                .map_err(|e| anyhow!(e))
                .context("loading the policy")?;
            (policy, Some(dir))
        }
        None => {
            let policy = random_inference_policy(&a.preset, device)?;
            let normalizer = Normalizer::new(NormStatsFile::default(), NormMode::Quantile);
            (ModelPolicy::new(policy, normalizer), None)
        }
    };
    let (horizon, preset) = (policy.config().horizon, policy.config().preset.clone());
    let rtc = a.rtc.then(|| RtcLoad::for_horizon(horizon));
    let (model_seq, model_conc) = serve_and_load(policy, &a, rtc).context("the model behind our server")?;
    let summary = |r: &LoadReport| {
        json!({
            "clients": r.clients,
            "requests": r.requests,
            "failed": r.failed,
            "infer_ms_p50": r.infer_ms.map(|p| p.p50),
            "infer_ms_p99": r.infer_ms.map(|p| p.p99),
            "round_trip_ms_p50": r.round_trip_ms.map(|p| p.p50),
            "round_trip_ms_p99": r.round_trip_ms.map(|p| p.p99),
        })
    };
    let model_fields = json!({
        "preset": preset,
        "checkpoint": checkpoint.as_ref().map(|d| d.display().to_string()),
        "rtc": rtc,
        "image_size": a.image_size,
        "views": a.views,
        "bridgevla_model": {"sequential": model_seq, "concurrent": model_conc},
        // The concurrent run in brief: the figures a robot fleet on one server sees.
        "concurrent": summary(&model_conc),
    });
    if a.model_only {
        let mut v = model_fields;
        v["model_infer_ms_p50"] = json!(model_seq.infer_ms.map_or(0.0, |p| p.p50));
        v["failed_requests"] = json!(model_seq.failed + model_conc.failed);
        return Ok(v);
    }

    // The cheap policy costs what the model just cost per request (sequential median), behind both servers.
    let infer_ms = model_seq.infer_ms.map_or(0.0, |p| p.p50);
    let cheap = CheapPolicy {
        per_request: Duration::from_secs_f64(infer_ms / 1e3),
        horizon,
    };
    let (cheap_seq, cheap_conc) =
        serve_and_load(cheap, &a, None).context("the cheap policy behind our server")?;
    let python = match &a.python {
        None => None,
        Some(py) => Some(python_runs(py, a.python_server.clone(), infer_ms, horizon, &a)?),
    };
    let ratio = |num: Option<f64>, den: Option<f64>| match (num, den) {
        (Some(n), Some(d)) if d > 0.0 => json!(n / d),
        _ => json!(null),
    };
    let p50 = |r: &LoadReport| r.overhead_ms.map(|p| p.p50);
    let (py_seq, py_conc) = python
        .as_ref()
        .map(|(s, c)| (Some(s), Some(c)))
        .unwrap_or((None, None));
    let failed = [&model_seq, &model_conc, &cheap_seq, &cheap_conc]
        .into_iter()
        .chain(py_seq)
        .chain(py_conc)
        .map(|r| r.failed)
        .sum::<usize>();
    let mut v = model_fields;
    let comparison = json!({
        "model_infer_ms_p50": infer_ms,
        "failed_requests": failed,
        "bridgevla_cheap": {"sequential": cheap_seq, "concurrent": cheap_conc},
        "openpi_python": python.as_ref().map(|(s, c)| json!({"sequential": s, "concurrent": c})),
        // Both around the same cheap policy: how many times more overhead per request openpi's design adds
        // than ours (> 1: ours is leaner), and our requests/s over theirs.
        "overhead_ratio_p50": ratio(py_seq.and_then(p50), p50(&cheap_seq)),
        "throughput_ratio_sequential": ratio(Some(cheap_seq.requests_per_s), py_seq.map(|r| r.requests_per_s)),
        "throughput_ratio_concurrent": ratio(Some(cheap_conc.requests_per_s), py_conc.map(|r| r.requests_per_s)),
    });
    if let (Some(fields), serde_json::Value::Object(more)) = (v.as_object_mut(), comparison) {
        fields.extend(more);
    }
    Ok(v)
}

/// Serves `policy` on loopback in this process for one sequential and one concurrent run.
fn serve_and_load<P: bridgevla_serve::Policy>(
    policy: P,
    a: &BenchServeArgs,
    rtc: Option<RtcLoad>,
) -> anyhow::Result<(LoadReport, LoadReport)> {
    let server =
        spawn("127.0.0.1:0", policy, ServerConfig::default()).context("starting the server on loopback")?;
    let runs = load_runs(&format!("ws://{}", server.local_addr), a, rtc);
    server.shutdown();
    runs
}

/// Starts the Python server, waits for the port it prints, runs the same load, and stops it.
fn python_runs(
    py: &std::path::Path,
    script: Option<PathBuf>,
    infer_ms: f64,
    horizon: usize,
    a: &BenchServeArgs,
) -> anyhow::Result<(LoadReport, LoadReport)> {
    let script = script.unwrap_or_else(|| {
        let local = PathBuf::from("tools/serve/openpi_style_server.py");
        if local.exists() {
            local
        } else {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../tools/serve/openpi_style_server.py"
            ))
        }
    });
    let mut child = Command::new(py)
        .arg(&script)
        .args(["--host", "127.0.0.1", "--port", "0"])
        .args(["--infer-ms", &format!("{infer_ms}")])
        .args(["--horizon", &horizon.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {} {}", py.display(), script.display()))?;
    let port = child
        .stdout
        .take()
        .and_then(|out| BufReader::new(out).lines().next())
        .and_then(|l| l.ok())
        .and_then(|l| {
            l.strip_prefix("listening ")
                .and_then(|p| p.trim().parse::<u16>().ok())
        });
    let result = match port {
        Some(port) => load_runs(&format!("ws://127.0.0.1:{port}"), a, None),
        None => Err(anyhow!(
            "{} did not print `listening PORT` (is openpi-client installed for {}?)",
            script.display(),
            py.display()
        )),
    };
    // Our own child, stopped by its handle.
    let _ = child.kill();
    let _ = child.wait();
    result
}
