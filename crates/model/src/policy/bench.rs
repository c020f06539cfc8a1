//! `bridgevla bench chunk`: the latency of one action chunk with random weights — the prefix (3 views +
//! instruction through the vision tower and the LLM, filling the K/V cache) and the 5 Euler steps of the
//! expert, reported separately (medians over `iters` after a warm-up).

use std::time::Instant;

use bridgevla_actions::{Component, ComponentSet};
use candle_core::Device;
use serde::Serialize;

use super::checkpoint::random_inference_policy;
use crate::error::Result;

#[derive(Debug, Clone, Serialize)]
pub struct ChunkBench {
    pub prefix_ms: f64,
    pub steps_ms: f64,
    pub total_ms: f64,
    pub iters: usize,
    pub prefix_tokens: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn bench_chunk(preset: &str, iters: usize, device: &Device) -> Result<ChunkBench> {
    let policy = random_inference_policy(preset, device)?;
    let p = &policy;
    let s = p.cfg.image_size;
    let views: Vec<Vec<u8>> = (0..3)
        .map(|v| (0..s * s * 3).map(|i| ((i * 13 + v * 71) % 256) as u8).collect())
        .collect();
    let prompt = "put the red cup into the bowl";
    let targets: ComponentSet = [Component::Eef6d, Component::Gripper].into_iter().collect();
    let mut prefix_times = Vec::new();
    let mut step_times = Vec::new();
    let mut tokens = 0;
    for i in 0..=iters.max(1) {
        let t0 = Instant::now();
        let prefix = p.prefix(&[&views[0], &views[1], &views[2]], prompt)?;
        tokens = prefix.positions.len();
        let ctx = p.context(&[prefix])?;
        device.synchronize()?;
        let t1 = Instant::now();
        let k = p.cfg.horizon;
        let zeros = |d: usize| candle_core::Tensor::zeros((1, k, d), candle_core::DType::F32, device);
        let noise = [zeros(6)?, zeros(12)?, zeros(2)?];
        let out = p.sample(&ctx, &noise, targets)?;
        device.synchronize()?;
        drop(out);
        let t2 = Instant::now();
        // The first round warms caches and allocators up.
        if i > 0 {
            prefix_times.push((t1 - t0).as_secs_f64() * 1e3);
            step_times.push((t2 - t1).as_secs_f64() * 1e3);
        }
    }
    let (prefix_ms, steps_ms) = (median(prefix_times), median(step_times));
    Ok(ChunkBench {
        prefix_ms,
        steps_ms,
        total_ms: prefix_ms + steps_ms,
        iters: iters.max(1),
        prefix_tokens: tokens,
    })
}
