//! Benchmarks with random weights (SPEC §8): the VLM prefix forward that fills the KV cache, and a
//! training step (forward + backward of the next-token loss). `bridgevla bench prefix` and
//! `bench train-step` call these; `tools/qwen/bench_transformers.py` times transformers on the
//! same shapes for the ratio.
//!
//! Shapes: `views` images of `image_size`² (already a valid size: no resize), a prompt of
//! `prompt_tokens` text tokens, laid out like the chat template's user turn.

use std::time::Instant;

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use serde::Serialize;

use super::config::Qwen25VlConfig;
use super::model::{NameLayout, Qwen25Vl};
use super::text::KvCache;
use crate::error::Result;
use crate::layers::causal_mask;

/// Random tensors that are *not* variables, so inference runs the fused kernels as a loaded
/// checkpoint would.
/// Random weights drawn as the layers' init hints ask, as plain (untracked) tensors: inference-speed
/// benchmarks without variables or gradient bookkeeping.
pub struct RandomBackend;

impl SimpleBackend for RandomBackend {
    fn get(&self, s: Shape, _: &str, h: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        match h {
            Init::Const(c) => (Tensor::ones(s, DType::F32, dev)? * c)?.to_dtype(dtype),
            Init::Randn { mean, stdev } => Tensor::randn(mean as f32, stdev as f32, s, dev)?.to_dtype(dtype),
            _ => Tensor::randn(0f32, 0.02, s, dev)?.to_dtype(dtype),
        }
    }
    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("random backend cannot produce {name} without a shape")
    }
    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

/// A model with random, untracked weights.
pub fn random_model(cfg: &Qwen25VlConfig, device: &Device) -> Result<Qwen25Vl> {
    let vb = VarBuilder::from_backend(Box::new(RandomBackend), DType::F32, device.clone());
    Ok(Qwen25Vl::new(vb, cfg, NameLayout::Flat)?)
}

/// Token ids of a user turn with `views` images of `tokens_per_image` and `prompt_tokens` text.
pub fn synthetic_prompt(
    cfg: &Qwen25VlConfig,
    views: usize,
    tokens_per_image: usize,
    prompt_tokens: usize,
) -> Vec<u32> {
    // <|im_start|>user\n (3) ... <|im_end|>\n<|im_start|>assistant\n (5); text ids are arbitrary.
    let mut ids = vec![1, 2, 3];
    for _ in 0..views {
        ids.push(cfg.vision_start_token_id);
        ids.extend(std::iter::repeat_n(cfg.image_token_id, tokens_per_image));
        ids.push(cfg.vision_end_token_id);
    }
    ids.extend((0..prompt_tokens as u32).map(|i| 10 + i % 100));
    ids.extend([4, 5, 1, 6, 5]);
    ids
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The `bench prefix` result.
#[derive(Debug, Clone, Serialize)]
pub struct PrefixBench {
    pub prefix_ms: f64,
    pub iters: usize,
    pub tokens: usize,
}

/// Median time of the prefix forward (vision tower, splice, LLM filling the KV cache), with the
/// linear layers packed for inference ([`Qwen25Vl::pack_for_inference`]) unless `unpacked`.
#[allow(clippy::too_many_arguments)]
pub fn bench_prefix(
    cfg: &Qwen25VlConfig,
    views: usize,
    image_size: usize,
    prompt_tokens: usize,
    iters: usize,
    unpacked: bool,
    device: &Device,
) -> Result<PrefixBench> {
    let mut model = random_model(cfg, device)?;
    if !unpacked {
        model.pack_for_inference()?;
    }
    let p = cfg.vision.patch_size;
    let grid = [1, image_size / p, image_size / p];
    let grids = vec![grid; views];
    let rows = views * grid[1] * grid[2];
    let px = Tensor::randn(0f32, 1.0, (rows, cfg.vision.patch_dim()), device)?;
    let ids = synthetic_prompt(cfg, views, cfg.tokens_per_image(grid), prompt_tokens);
    let run = || -> Result<()> {
        let prefix = model.prefix(&ids, Some(&px), &grids)?;
        let mut cache = KvCache::new(cfg.text.num_hidden_layers);
        let h = model.fill_cache(&prefix, &mut cache)?;
        device.synchronize()?;
        drop(h);
        Ok(())
    };
    run()?; // warm-up
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters.max(1) {
        let t = Instant::now();
        run()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(PrefixBench {
        prefix_ms: median(times),
        iters: iters.max(1),
        tokens: ids.len(),
    })
}

/// The `bench train-step` result.
#[derive(Debug, Clone, Serialize)]
pub struct TrainStepBench {
    pub step_ms: f64,
    pub samples_per_s: f64,
}

/// Mean next-token cross-entropy of a batch of prompts sharing one layout (one image each).
pub fn lm_loss_batch(model: &Qwen25Vl, ids: &[u32], px: &Tensor, grids: &[[usize; 3]]) -> Result<Tensor> {
    let b = grids.len();
    let s = ids.len();
    let feats = model.vision.forward(px, grids)?; // (b · n_img, hidden)
    let n_img = feats.dim(0)? / b;
    let device = model.device();
    let text = model.text.embed(&Tensor::new(ids, &device)?)?; // (s, hidden)
    let image_rows: Vec<usize> = ids
        .iter()
        .enumerate()
        .filter(|(_, t)| **t == model.config().image_token_id)
        .map(|(i, _)| i)
        .collect();
    // Gather rows from [text; all image features] per sample.
    let mut index = Vec::with_capacity(b * s);
    for bi in 0..b {
        let mut row: Vec<u32> = (0..s as u32).collect();
        for (k, &r) in image_rows.iter().enumerate() {
            row[r] = (s + bi * n_img + k) as u32;
        }
        index.extend(row);
    }
    let all = Tensor::cat(&[&text, &feats], 0)?;
    let embeds = all
        .index_select(&Tensor::new(index.as_slice(), &device)?, 0)?
        .reshape((b, s, ()))?;
    let single = model.prefix_positions(ids, &grids[..1])?;
    let positions: Vec<[u32; 3]> = (0..b).flat_map(|_| single.iter().copied()).collect();
    let rope = model.mrope().table(&positions, b, &device)?;
    let mask = causal_mask(s, 0, &device)?;
    let h = model.text.forward_embeds(&embeds, &rope, Some(&mask), None)?;
    let logits = model.text.logits(&h.narrow(1, 0, s - 1)?)?;
    let targets = Tensor::new(&ids[1..], &device)?.unsqueeze(0)?.repeat((b, 1))?;
    let v = logits.dim(2)?;
    Ok(candle_nn::loss::cross_entropy(
        &logits.reshape((b * (s - 1), v))?,
        &targets.flatten_all()?,
    )?)
}

/// Median time of forward + backward on a batch of `batch` samples (one `image_size`² image and
/// `prompt_tokens` text each) with every weight a trainable variable.
pub fn bench_train_step(
    cfg: &Qwen25VlConfig,
    batch: usize,
    image_size: usize,
    prompt_tokens: usize,
    iters: usize,
    device: &Device,
) -> Result<TrainStepBench> {
    let vm = VarMap::new();
    let model = Qwen25Vl::new(
        VarBuilder::from_varmap(&vm, DType::F32, device),
        cfg,
        NameLayout::Flat,
    )?;
    let p = cfg.vision.patch_size;
    let grid = [1, image_size / p, image_size / p];
    let grids = vec![grid; batch];
    let px = Tensor::randn(
        0f32,
        1.0,
        (batch * grid[1] * grid[2], cfg.vision.patch_dim()),
        device,
    )?;
    let ids = synthetic_prompt(cfg, 1, cfg.tokens_per_image(grid), prompt_tokens);
    let step = || -> Result<()> {
        let loss = lm_loss_batch(&model, &ids, &px, &grids)?;
        let grads = loss.backward()?;
        device.synchronize()?;
        drop(grads);
        Ok(())
    };
    step()?;
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters.max(1) {
        let t = Instant::now();
        step()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let step_ms = median(times);
    Ok(TrainStepBench {
        step_ms,
        samples_per_s: batch as f64 / (step_ms / 1e3),
    })
}
