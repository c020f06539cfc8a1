//! Qwen2.5-VL: the vision tower feeding image tokens into the M-RoPE LLM.
//!
//! Shapes: `input_ids: (s)` holding one run of `image_token_id` per image, `pixel_values:
//! (n_patches, C·T·p·p)`, one `(t, h, w)` grid per image -> a [`Prefix`] with `embeds: (1, s,
//! hidden)` (image rows replaced by the vision tower's output) and the M-RoPE positions, ->
//! `logits: (1, s, vocab)`. Greedy generation runs the prefix once into a [`KvCache`] and then one
//! token at a time.

use candle_core::{Device, IndexOp, Tensor};
use candle_nn::VarBuilder;

use super::config::Qwen25VlConfig;
use super::mrope::{MRope, mrope_positions};
use super::text::{KvCache, TextModel};
use super::vision::VisionTower;
use crate::error::{ModelError, Result};
use crate::layers::{RotaryTable, causal_mask};

/// Where the two halves of the weights live in a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NameLayout {
    /// `model.layers.*`, `visual.*`, `lm_head.*` (the hub's Qwen2.5-VL checkpoints).
    Flat,
    /// `model.language_model.*`, `model.visual.*`, `lm_head.*` (transformers ≥ 4.52 in memory).
    Nested,
}

impl NameLayout {
    pub fn text_prefix(self) -> &'static str {
        match self {
            NameLayout::Flat => "model",
            NameLayout::Nested => "model.language_model",
        }
    }
    pub fn vision_prefix(self) -> &'static str {
        match self {
            NameLayout::Flat => "visual",
            NameLayout::Nested => "model.visual",
        }
    }
}

/// The prompt ready for the LLM.
#[derive(Debug, Clone)]
pub struct Prefix {
    /// `(1, s, hidden)`.
    pub embeds: Tensor,
    /// `(t, h, w)` ids of every token.
    pub positions: Vec<[u32; 3]>,
    /// One past the largest position id: where generated tokens (and an action suffix) continue.
    pub next_position: u32,
}

/// The whole vision-language model.
#[derive(Debug, Clone)]
pub struct Qwen25Vl {
    pub vision: VisionTower,
    pub text: TextModel,
    mrope: MRope,
    cfg: Qwen25VlConfig,
    device: Device,
}

impl Qwen25Vl {
    /// Builds from a `VarBuilder` rooted at the checkpoint's top level (or a `VarMap` for random
    /// weights, which are then all trainable variables).
    pub fn new(vb: VarBuilder, cfg: &Qwen25VlConfig, layout: NameLayout) -> candle_core::Result<Self> {
        let vision = VisionTower::new(vb.pp(layout.vision_prefix()), &cfg.vision)?;
        let text = TextModel::new(vb.pp(layout.text_prefix()), vb.clone(), &cfg.text)?;
        Ok(Self {
            vision,
            text,
            mrope: MRope::new(&cfg.text),
            cfg: cfg.clone(),
            device: vb.device().clone(),
        })
    }

    pub fn config(&self) -> &Qwen25VlConfig {
        &self.cfg
    }

    /// Packs the decoder's linear layers for inference on the CPU
    /// ([`crate::layers::Linear::pack_for_inference`]): the same outputs, bit for bit, in the same
    /// memory; gradients no longer flow through them. Trainable variables and other devices are
    /// left as they are. Returns how many layers were packed.
    ///
    /// The vision tower keeps its weights: its products have a row per patch (768 for three
    /// 224×224 views), enough to hide the packing on the fly. Packed it measured slower with blocks
    /// of 512 columns (A re-read twice as often as with the unpacked path's 1024), and no faster
    /// with blocks of 1024.
    pub fn pack_for_inference(&mut self) -> candle_core::Result<usize> {
        self.text.pack_for_inference()
    }

    pub fn mrope(&self) -> &MRope {
        &self.mrope
    }

    /// Embeds the prompt and splices the image features into the image-token rows.
    pub fn prefix(
        &self,
        input_ids: &[u32],
        pixel_values: Option<&Tensor>,
        grids: &[[usize; 3]],
    ) -> Result<Prefix> {
        let feats = match pixel_values {
            Some(px) if !grids.is_empty() => Some(self.vision.forward(px, grids)?),
            _ => None,
        };
        self.prefix_with_features(input_ids, feats.as_ref(), grids)
    }

    /// [`Qwen25Vl::prefix`] with the vision tower's output for this prompt's images already computed
    /// (`(tokens of grids, hidden)`), so that one tower pass can serve a whole batch of prompts.
    pub fn prefix_with_features(
        &self,
        input_ids: &[u32],
        features: Option<&Tensor>,
        grids: &[[usize; 3]],
    ) -> Result<Prefix> {
        let device = self.device();
        let ids = Tensor::new(input_ids, &device)?;
        let text = self.text.embed(&ids)?; // (s, hidden)
        let image_rows: Vec<usize> = input_ids
            .iter()
            .enumerate()
            .filter(|(_, t)| **t == self.cfg.image_token_id)
            .map(|(i, _)| i)
            .collect();
        let merge = self.cfg.vision.spatial_merge_size;
        let expected: usize = grids.iter().map(|g| self.cfg.tokens_per_image(*g)).sum();
        if image_rows.len() != expected {
            return Err(ModelError::Shape {
                op: "Qwen25Vl::prefix",
                expected: format!("{expected} image tokens for grids {grids:?}"),
                got: format!("{}", image_rows.len()),
            });
        }
        let embeds = match features {
            Some(feats) if !grids.is_empty() => {
                if feats.dim(0)? != expected {
                    return Err(ModelError::Shape {
                        op: "Qwen25Vl::prefix_with_features",
                        expected: format!("{expected} feature rows for grids {grids:?}"),
                        got: format!("{:?}", feats.dims()),
                    });
                }
                // Differentiable splice: gather from [text rows; image rows].
                let s = input_ids.len();
                let mut index: Vec<u32> = (0..s as u32).collect();
                for (k, &r) in image_rows.iter().enumerate() {
                    index[r] = (s + k) as u32;
                }
                let all = Tensor::cat(&[&text, &feats.to_dtype(text.dtype())?], 0)?;
                all.index_select(&Tensor::new(index.as_slice(), &device)?, 0)?
            }
            _ => text,
        };
        let (positions, next_position) = mrope_positions(input_ids, self.cfg.image_token_id, grids, merge)?;
        Ok(Prefix {
            embeds: embeds.unsqueeze(0)?,
            positions,
            next_position,
        })
    }

    /// M-RoPE positions of a prompt and one past the largest.
    pub fn prefix_positions(&self, input_ids: &[u32], grids: &[[usize; 3]]) -> Result<Vec<[u32; 3]>> {
        let merge = self.cfg.vision.spatial_merge_size;
        Ok(mrope_positions(input_ids, self.cfg.image_token_id, grids, merge)?.0)
    }

    /// Rotary table for a prefix's positions.
    pub fn rope_for(&self, positions: &[[u32; 3]]) -> Result<RotaryTable> {
        self.mrope.table(positions, 1, &self.device())
    }

    /// Logits of every prompt position, `(1, s, vocab)` (no cache).
    pub fn forward_logits(&self, prefix: &Prefix) -> Result<Tensor> {
        let s = prefix.positions.len();
        let rope = self.rope_for(&prefix.positions)?;
        let mask = causal_mask(s, 0, &self.device())?;
        let h = self
            .text
            .forward_embeds(&prefix.embeds, &rope, Some(&mask), None)?;
        Ok(self.text.logits(&h)?)
    }

    /// Runs the prefix into `cache` and returns the hidden states `(1, s, hidden)` (after the norm).
    pub fn fill_cache(&self, prefix: &Prefix, cache: &mut KvCache) -> Result<Tensor> {
        let s = prefix.positions.len();
        let rope = self.rope_for(&prefix.positions)?;
        let mask = causal_mask(s, cache.len(), &self.device())?;
        Ok(self
            .text
            .forward_embeds(&prefix.embeds, &rope, Some(&mask), Some(cache))?)
    }

    /// Greedy decoding with a KV cache: at most `max_new_tokens`, stopping after an EOS token.
    pub fn generate_greedy(&self, prefix: &Prefix, max_new_tokens: usize, eos: &[u32]) -> Result<Vec<u32>> {
        let device = self.device();
        let mut cache = KvCache::new(self.text.layers().len());
        let h = self.fill_cache(prefix, &mut cache)?;
        let s = prefix.positions.len();
        let mut logits = self.text.logits(&h.i((.., s - 1..s, ..))?)?;
        let mut out = Vec::new();
        for pos in (prefix.next_position..).take(max_new_tokens) {
            let next = logits.flatten_all()?.argmax(0)?.to_scalar::<u32>()?;
            out.push(next);
            if eos.contains(&next) {
                break;
            }
            let emb = self.text.embed(&Tensor::new(&[[next]], &device)?)?;
            let rope = self.mrope.table(&[[pos; 3]], 1, &device)?;
            let h = self.text.forward_embeds(&emb, &rope, None, Some(&mut cache))?;
            logits = self.text.logits(&h)?;
        }
        Ok(out)
    }

    pub fn device(&self) -> Device {
        self.device.clone()
    }
}
