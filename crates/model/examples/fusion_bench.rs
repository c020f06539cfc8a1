//! The CPU fusions of `layers` against the candle ops they replace, on the Qwen2.5-VL-3B prefix's
//! shapes, alternating the two forms in one process (the shared machines' speed drifts between
//! runs):
//!
//! ```text
//! cargo run --release -p bridgevla-model --example fusion_bench -- [rounds]
//! ```
//!
//! - `bias`: a linear layer's `x · Wᵀ + b` as `matmul` then `broadcast_add`, against
//!   `matmul_bias` (the bias added in the GEMM's store);
//! - `silu_mul`: the SwiGLU gate as candle's `silu` then `mul`, against `silu_mul` (one pass).
//!
//! Prints one JSON object per case: the median milliseconds of each form, and their ratio
//! (fused / candle), and how many times the 3B prefix runs the case.

use std::time::Instant;

use bridgevla_model::layers::{matmul, matmul_bias, silu_mul};
use candle_core::{Device, Tensor};

type BoxError = Box<dyn std::error::Error>;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Times `candle` and `fused` alternately, `rounds` times each after one warm-up.
fn ab(
    rounds: usize,
    candle: impl Fn() -> candle_core::Result<Tensor>,
    fused: impl Fn() -> candle_core::Result<Tensor>,
) -> Result<(f64, f64), BoxError> {
    let (want, got) = (candle()?, fused()?);
    let diff = (want - got)?.abs()?.max_all()?.to_scalar::<f32>()?;
    assert!(diff < 1e-3, "the fused form differs from candle's by {diff}");
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        let t = Instant::now();
        candle()?;
        a.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        fused()?;
        b.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok((median(a), median(b)))
}

fn main() -> Result<(), BoxError> {
    let rounds: usize = std::env::args().nth(1).map_or(Ok(15), |s| s.parse())?;
    let dev = Device::Cpu;
    let report = |case: &str, per_prefix: usize, (candle, fused): (f64, f64)| {
        println!(
            "{}",
            serde_json::json!({
                "case": case, "candle_ms": candle, "fused_ms": fused, "ratio": fused / candle,
                "per_prefix": per_prefix, "saved_ms_per_prefix": (candle - fused) * per_prefix as f64,
            })
        );
    };
    // (name, rows, in, out, calls per prefix): the vision tower's biased layers (32 blocks).
    for (name, m, k, n, calls) in [
        ("bias vision qkv", 768, 1280, 3840, 32),
        ("bias vision mlp gate/up", 768, 1280, 3420, 64),
        ("bias vision mlp down", 768, 3420, 1280, 32),
        ("bias vision proj", 768, 1280, 1280, 32),
    ] {
        let x = Tensor::randn(0f32, 1., (m, k), &dev)?;
        let w = Tensor::randn(0f32, 0.02, (n, k), &dev)?;
        let b = Tensor::randn(0f32, 1., n, &dev)?;
        let wt = w.t()?;
        let times = ab(
            rounds,
            || matmul(&x, &wt)?.broadcast_add(&b),
            || matmul_bias(&x, &wt, &b),
        )?;
        report(name, calls, times);
    }
    for (name, m, n, calls) in [
        ("silu_mul llm", 226, 11008, 36),
        ("silu_mul vision", 768, 3420, 32),
    ] {
        let g = Tensor::randn(0f32, 2., (m, n), &dev)?;
        let u = Tensor::randn(0f32, 1., (m, n), &dev)?;
        let times = ab(rounds, || g.silu()? * &u, || silu_mul(&g, &u))?;
        report(name, calls, times);
    }
    Ok(())
}
