//! Runs the Qwen2.5-VL benchmarks by hand until the CLI's `bench` wires them:
//!
//! ```text
//! cargo run -p bridgevla-model --example qwen_bench -- prefix bridge-4b 3 224 20 3
//! cargo run -p bridgevla-model --example qwen_bench -- train-step tiny 8 112 20 10
//! ```
//! Arguments: mode, preset, views|batch, image size, prompt tokens, iterations; `UNPACKED=1` keeps
//! the prefix's weights unpacked (`bench prefix --unpacked`). Prints one JSON
//! object as its last line. Compare with `python3 tools/qwen/bench_transformers.py` on the same
//! machine, one after the other (a 3B f32 model takes ~15 GB).

use bridgevla_model::qwen2_5_vl::Qwen25VlConfig;
use bridgevla_model::qwen2_5_vl::bench::{bench_prefix, bench_train_step};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |i: usize, d: &str| args.get(i).cloned().unwrap_or_else(|| d.to_string());
    let mode = get(0, "prefix");
    let preset = get(1, "tiny");
    let cfg = Qwen25VlConfig::preset(&preset).ok_or_else(|| format!("unknown preset {preset}"))?;
    let n: usize = get(2, "3").parse()?;
    let size: usize = get(3, "224").parse()?;
    let prompt: usize = get(4, "20").parse()?;
    let iters: usize = get(5, "3").parse()?;
    let device = bridgevla_model::default_device()?;
    let json = match mode.as_str() {
        "prefix" => serde_json::to_string(&bench_prefix(
            &cfg,
            n,
            size,
            prompt,
            iters,
            std::env::var_os("UNPACKED").is_some(),
            &device,
        )?)?,
        "train-step" => serde_json::to_string(&bench_train_step(&cfg, n, size, prompt, iters, &device)?)?,
        other => return Err(format!("unknown mode {other} (prefix | train-step)").into()),
    };
    println!("{json}");
    Ok(())
}
