//! GFLOPS of our CPU GEMM (`layers::gemm::matmul`) against candle's `Tensor::matmul` on the
//! shapes of the Qwen2.5-VL-3B prefix, both in this one process:
//!
//! ```text
//! cargo run --release -p bridgevla-model --example gemm_bench -- [seconds per case]
//! python3 tools/qwen/bench_matmul.py [seconds per case]    # torch.matmul, 2 threads, same shapes
//! ```
//!
//! `RAYON_NUM_THREADS=1` gives single-thread figures (the Python script reads it too);
//! `GEMM_CASE=<substring>` picks cases (both sides), `GEMM_OURS_ONLY=1` skips candle.
//!
//! Each case is `name batch m k n layout`: `linear` is `x (m, k) · Wᵀ` with `W (n, k)` (the layers'
//! `Linear`; `packed_*` is the same product with W packed for inference, `PackedLinear`), `nn` is `a (batch, m, k) · b (batch, k, n)` with both contiguous, `nt` is
//! `a · bᵀ` with `b (batch, n, k)` (attention scores). Prints one JSON object per case (the median of
//! the timed runs) and a summary line.

use std::time::Instant;

use bridgevla_model::layers::gemm;
use candle_core::{Device, Tensor};

/// `(name, batch, m, k, n, layout)`: the 3B prefix's products (226 LLM tokens, 768 vision patches).
const CASES: &[(&str, usize, usize, usize, usize, &str)] = &[
    ("llm q/o proj", 1, 226, 2048, 2048, "linear"),
    ("llm k/v proj", 1, 226, 2048, 256, "linear"),
    ("llm gate/up", 1, 226, 2048, 11008, "linear"),
    ("llm down", 1, 226, 11008, 2048, "linear"),
    ("vision qkv", 1, 768, 1280, 3840, "linear"),
    ("vision proj", 1, 768, 1280, 1280, "linear"),
    ("vision 1296 square", 1, 1296, 1280, 1280, "linear"),
    ("vision mlp up", 1, 768, 1280, 3420, "linear"),
    ("vision mlp down", 1, 768, 3420, 1280, "linear"),
    ("merger fc1", 1, 192, 5120, 5120, "linear"),
    ("llm scores q·kᵀ", 2, 1808, 128, 226, "nt"),
    ("llm probs·v", 2, 1808, 226, 128, "nn"),
    ("vision window scores", 192, 64, 80, 64, "nt"),
    ("vision window probs·v", 192, 64, 64, 80, "nn"),
    ("vision full scores", 48, 256, 80, 256, "nt"),
    ("sim-s linear", 1, 1024, 256, 768, "linear"),
    ("sim-s linear back", 1, 256, 1024, 768, "nn"),
    ("square 1024", 1, 1024, 1024, 1024, "nn"),
    ("square 2048", 1, 2048, 2048, 2048, "nn"),
];

fn time(seconds: f64, mut f: impl FnMut() -> candle_core::Result<Tensor>) -> candle_core::Result<f64> {
    f()?; // warm-up: page faults, packing buffers, thread pool
    let mut runs = Vec::new();
    let start = Instant::now();
    while runs.len() < 3 || (start.elapsed().as_secs_f64() < seconds && runs.len() < 200) {
        let t = Instant::now();
        f()?;
        runs.push(t.elapsed().as_secs_f64());
    }
    runs.sort_by(f64::total_cmp);
    Ok(runs[runs.len() / 2])
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seconds: f64 = std::env::args().nth(1).map_or(Ok(1.0), |s| s.parse())?;
    let dev = Device::Cpu;
    let (mut ours_total, mut candle_total) = (0.0, 0.0);
    let only = std::env::var("GEMM_CASE").ok();
    let skip_candle = std::env::var("GEMM_OURS_ONLY").is_ok();
    for &(name, batch, m, k, n, layout) in CASES {
        if only.as_ref().is_some_and(|o| !name.contains(o.as_str())) {
            continue;
        }
        let a = Tensor::randn(0f32, 1., (batch, m, k), &dev)?;
        let b = match layout {
            "linear" | "nt" => Tensor::randn(0f32, 1., (batch, n, k), &dev)?.transpose(1, 2)?,
            _ => Tensor::randn(0f32, 1., (batch, k, n), &dev)?,
        };
        let (a, b) = if layout == "linear" {
            (a.squeeze(0)?, b.squeeze(0)?)
        } else {
            (a, b)
        };
        let flops = 2.0 * (batch * m * k * n) as f64;
        let ours = time(seconds, || gemm::matmul(&a, &b))?;
        // A linear layer's weight packed once for inference (`b` is the view Wᵀ of W (n, k)).
        let packed = match layout {
            "linear" => match gemm::PackedLinear::new(&b.t()?, None)? {
                Some(w) => time(seconds, || w.forward(&a))?,
                None => f64::NAN,
            },
            _ => f64::NAN,
        };
        let candle = if skip_candle {
            f64::NAN
        } else {
            time(seconds, || a.matmul(&b))?
        };
        ours_total += ours;
        candle_total += candle;
        println!(
            "{}",
            serde_json::json!({
                "case": name, "batch": batch, "m": m, "k": k, "n": n, "layout": layout,
                "ours_ms": ours * 1e3, "candle_ms": candle * 1e3,
                "ours_gflops": flops / ours / 1e9, "candle_gflops": flops / candle / 1e9,
                "packed_ms": packed * 1e3, "packed_gflops": flops / packed / 1e9,
                "ours_kernel": gemm::uses_kernel(&a, &b),
            })
        );
    }
    println!(
        "{}",
        serde_json::json!({"summary": "sum of medians", "ours_ms": ours_total * 1e3, "candle_ms": candle_total * 1e3,
            "threads": bridgevla_model::layers::gemm::kernel::pool_threads()})
    );
    Ok(())
}
