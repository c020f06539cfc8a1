//! Our GEMM against candle's matmul end to end, alternating the two on one model in one process
//! (the shared machines' load drifts between separate runs; building a 3B random model takes
//! minutes):
//!
//! ```text
//! cargo run --release -p bridgevla-model --example gemm_ab -- prefix bridge-4b 3 224 20 3
//! cargo run --release -p bridgevla-model --example gemm_ab -- train-step sim-s 16 112 20 3
//! ```
//! Arguments as `qwen_bench` (mode, preset, views|batch, image size, prompt tokens, rounds). Each
//! round times one run with our kernel and one with candle's (after one warm-up each) and prints
//! a JSON line; the last line has the medians and the median of the per-round ratios
//! (ours / candle). `prefix` is `bench prefix`'s forward; `train-step` calls `bench_train_step`
//! (one iteration after a warm-up, a fresh sim-s-sized model each time).

use std::time::Instant;

use bridgevla_model::layers::gemm;
use bridgevla_model::qwen2_5_vl::Qwen25VlConfig;
use bridgevla_model::qwen2_5_vl::bench::{bench_train_step, random_model, synthetic_prompt};
use bridgevla_model::qwen2_5_vl::text::KvCache;
use candle_core::Tensor;

type BoxError = Box<dyn std::error::Error>;
/// One timed run in milliseconds, with our kernel on (`true`) or candle's matmul.
type Run = Box<dyn FnMut(bool) -> Result<f64, BoxError>>;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), BoxError> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |i: usize, d: &str| args.get(i).cloned().unwrap_or_else(|| d.to_string());
    let mode = get(0, "prefix");
    let preset = get(1, "sim-s");
    let cfg = Qwen25VlConfig::preset(&preset).ok_or_else(|| format!("unknown preset {preset}"))?;
    let n: usize = get(2, "3").parse()?;
    let size: usize = get(3, "112").parse()?;
    let prompt: usize = get(4, "20").parse()?;
    let rounds: usize = get(5, "3").parse()?;
    let device = bridgevla_model::default_device()?;
    if !gemm::available() {
        return Err(
            "our GEMM is not available here (the portable CPU kernels, or BRIDGEVLA_GEMM=candle)".into(),
        );
    }
    let mut run: Run = match mode.as_str() {
        "prefix" => {
            let model = random_model(&cfg, &device)?;
            let p = cfg.vision.patch_size;
            let grid = [1, size / p, size / p];
            let grids = vec![grid; n];
            let px = Tensor::randn(
                0f32,
                1.0,
                (n * grid[1] * grid[2], cfg.vision.patch_dim()),
                &device,
            )?;
            let ids = synthetic_prompt(&cfg, n, cfg.tokens_per_image(grid), prompt);
            Box::new(move |ours| {
                gemm::set_enabled(ours);
                let t = Instant::now();
                let prefix = model.prefix(&ids, Some(&px), &grids)?;
                let mut cache = KvCache::new(cfg.text.num_hidden_layers);
                drop(model.fill_cache(&prefix, &mut cache)?);
                Ok(t.elapsed().as_secs_f64() * 1e3)
            })
        }
        "train-step" => Box::new(move |ours| {
            gemm::set_enabled(ours);
            Ok(bench_train_step(&cfg, n, size, prompt, 1, &device)?.step_ms)
        }),
        other => return Err(format!("unknown mode {other} (prefix | train-step)").into()),
    };
    run(true)?;
    run(false)?;
    let (mut ours, mut candle, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..rounds.max(1) {
        let o = run(true)?;
        let c = run(false)?;
        println!(
            "{}",
            serde_json::json!({"round": round, "ours_ms": o, "candle_ms": c, "ratio": o / c})
        );
        ours.push(o);
        candle.push(c);
        ratios.push(o / c);
    }
    gemm::set_enabled(true);
    println!(
        "{}",
        serde_json::json!({
            "mode": mode, "preset": preset, "ours_ms": median(ours), "candle_ms": median(candle),
            "median_ratio": median(ratios), "rounds": rounds.max(1),
        })
    );
    Ok(())
}
