//! `bridgevla vlm generate`: one image and a prompt through a Hugging Face folder, greedy.
//!
//! Shapes: image file -> Qwen's smart resize (no letterbox) -> patches; prompt -> the folder's chat
//! template as one user turn (image, then text) with the generation prompt -> token ids -> greedy
//! tokens with a KV cache -> [`Generation`] `{token_ids, text}` (new tokens only).

use std::path::Path;

use candle_core::Device;
use serde::Serialize;

use super::loader::VlmBundle;
use super::processor::load_rgb;
use crate::error::Result;

/// The result line of `vlm generate --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Generation {
    pub token_ids: Vec<u32>,
    pub text: String,
}

/// Token ids of the prompt, the pixel values and grids for `images` (files) and `prompt`.
pub fn prepare(
    bundle: &VlmBundle,
    images: &[&Path],
    prompt: &str,
    device: &Device,
) -> Result<(Vec<u32>, candle_core::Tensor, Vec<[usize; 3]>)> {
    let mut processed = Vec::with_capacity(images.len());
    for path in images {
        let (rgb, h, w) = load_rgb(path)?;
        processed.push(bundle.processor.preprocess(&rgb, h, w)?);
    }
    let (pixels, grids) = bundle.processor.batch(&processed, device)?;
    let cfg = bundle.model.config();
    let counts: Vec<usize> = grids.iter().map(|g| cfg.tokens_per_image(*g)).collect();
    let ids = bundle.tokenizer.prompt_ids(&counts, prompt)?;
    Ok((ids, pixels, grids))
}

/// Greedy generation of at most `max_new_tokens` after one image and a prompt.
pub fn generate(bundle: &VlmBundle, image: &Path, prompt: &str, max_new_tokens: usize) -> Result<Generation> {
    let device = bundle.model.device();
    let (ids, pixels, grids) = prepare(bundle, &[image], prompt, &device)?;
    let prefix = bundle.model.prefix(&ids, Some(&pixels), &grids)?;
    let token_ids = bundle
        .model
        .generate_greedy(&prefix, max_new_tokens, &bundle.eos_token_ids)?;
    let text = bundle.tokenizer.decode(&token_ids)?;
    Ok(Generation { token_ids, text })
}
