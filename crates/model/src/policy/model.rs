//! The bridging VLA policy: a Qwen2.5-VL backbone whose LLM fills the prefix K/V, and the action expert
//! ([`SuffixModel`]) that attends to them (SPEC §4–§5).
//!
//! Prefix of one sample: one user turn rendered with the policy's chat template holding the head, left-wrist
//! and right-wrist views (each already letterboxed to `image_size`², blank black where a view is missing),
//! then the instruction, then the assistant's generation prompt. A batch of prefixes is right-padded; the
//! LLM's causal mask keeps real tokens from seeing the padding, and the suffix mask hides it from the
//! suffix.

use bridgevla_actions::{ComponentSet, STATE_DIM};
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::expert::ExpertDims;
use super::flow::{PrefixContext, SuffixModel};
use super::inpaint::Inpaint;
use super::suffix::SuffixAttention;
use crate::layers::causal_mask;
use crate::qwen2_5_vl::chat::ChatTokenizer;
use crate::qwen2_5_vl::config::Qwen25VlConfig;
use crate::qwen2_5_vl::model::{NameLayout, Prefix, Qwen25Vl};
use crate::qwen2_5_vl::processor::ImageProcessor;
use crate::qwen2_5_vl::text::KvCache;

/// The policy's own settings (the VLM's are its `config.json`). Stored in the checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// `tiny`, `sim-s`, `bridge-4b`.
    pub preset: String,
    /// Steps per chunk, k.
    pub horizon: usize,
    /// The rate the chunk's steps are at.
    pub action_hz: f64,
    /// Side of the square every view is letterboxed to.
    pub image_size: usize,
    pub expert_width: usize,
    pub expert_mlp: usize,
    #[serde(default)]
    pub suffix_attention: SuffixAttention,
    /// Euler steps at inference.
    #[serde(default = "five")]
    pub num_steps: usize,
    /// Scale of the Gaussian noise the sampler starts from at inference (1 = the flow's own prior; below
    /// 1 draws chunks nearer the flow's mean, as a sampling temperature).
    #[serde(default = "one")]
    pub noise_scale: f64,
    /// Whether the action tokens take the proprioceptive state (an ablation; the paper's model has none).
    #[serde(default)]
    pub state_input: bool,
}

fn five() -> usize {
    5
}

fn one() -> f64 {
    1.0
}

impl PolicyConfig {
    /// The named presets of SPEC §4 (horizons of SPEC §2).
    pub fn preset(name: &str) -> Option<Self> {
        let (horizon, image_size, expert_width, expert_mlp) = match name {
            "tiny" => (4, 56, 32, 64),
            "sim-s" => (16, 112, 128, 384),
            "bridge-4b" => (32, 224, 1024, 4096),
            _ => return None,
        };
        Some(PolicyConfig {
            preset: name.into(),
            horizon,
            action_hz: 15.0,
            image_size,
            expert_width,
            expert_mlp,
            suffix_attention: SuffixAttention::BlockCausal,
            num_steps: 5,
            noise_scale: 1.0,
            state_input: false,
        })
    }

    /// The expert's sizes: the LLM's layers, heads, KV heads and head dim at the expert's width.
    pub fn expert_dims(&self, vlm: &Qwen25VlConfig) -> ExpertDims {
        let t = &vlm.text;
        ExpertDims {
            layers: t.num_hidden_layers,
            width: self.expert_width,
            mlp: self.expert_mlp,
            heads: t.num_attention_heads,
            kv_heads: t.num_key_value_heads,
            head_dim: t.head_dim(),
            rms_eps: t.rms_norm_eps,
        }
    }
}

/// The whole policy.
pub struct BridgePolicy {
    pub vlm: Qwen25Vl,
    pub suffix: SuffixModel,
    pub chat: ChatTokenizer,
    pub processor: ImageProcessor,
    pub cfg: PolicyConfig,
}

impl BridgePolicy {
    /// VLM weights under their Hugging Face names (`layout`), the suffix under `action.*`.
    pub fn new(
        vb: VarBuilder,
        vlm_cfg: &Qwen25VlConfig,
        layout: NameLayout,
        cfg: PolicyConfig,
        chat: ChatTokenizer,
        processor: ImageProcessor,
    ) -> Result<Self> {
        let vlm = Qwen25Vl::new(vb.clone(), vlm_cfg, layout)?;
        let suffix = SuffixModel::new(
            vb.pp("action"),
            cfg.expert_dims(vlm_cfg),
            cfg.horizon,
            cfg.suffix_attention,
            vlm.mrope().clone(),
            cfg.state_input,
        )?;
        Ok(BridgePolicy {
            vlm,
            suffix,
            chat,
            processor,
            cfg,
        })
    }

    pub fn device(&self) -> Device {
        self.vlm.device()
    }

    /// One sample's prefix from its views (each `image_size × image_size × 3` u8, already letterboxed) and
    /// instruction.
    pub fn prefix(&self, views: &[&[u8]], prompt: &str) -> crate::Result<Prefix> {
        Ok(self.prompt_prefix(views, prompt, None)?.0)
    }

    /// The prefixes of a batch of samples (views and instruction each), with one vision-tower pass
    /// over every sample's views: the same prefixes as [`BridgePolicy::prefix`] one at a time (images
    /// attend only within themselves), in a few large products instead of many small ones.
    pub fn prefixes(&self, samples: &[(&[&[u8]], &str)]) -> crate::Result<Vec<Prefix>> {
        let all: Vec<&[u8]> = samples
            .iter()
            .flat_map(|(views, _)| views.iter().copied())
            .collect();
        let (feats, grids) = self.image_features(&all)?;
        let mut out = Vec::with_capacity(samples.len());
        let (mut image, mut row) = (0, 0);
        for (views, prompt) in samples {
            let own = &grids[image..image + views.len()];
            image += views.len();
            let per_image = self.tokens_per_image(own);
            let rows: usize = per_image.iter().sum();
            let f = match &feats {
                Some(f) if rows > 0 => Some(f.narrow(0, row, rows)?),
                _ => None,
            };
            row += rows;
            let ids = self.chat.prompt_ids(&per_image, prompt)?;
            out.push(self.vlm.prefix_with_features(&ids, f.as_ref(), own)?);
        }
        Ok(out)
    }

    /// A vision-language co-training sample (SPEC §5): the user turn holding `images` (each
    /// `image_size² × 3`, letterboxed) and `question`, then `answer` and `<|im_end|>` as the assistant's
    /// reply. The labels (one per prefix position, for [`BridgePolicy::next_token_loss`]) mark the reply's
    /// tokens, so only the answer is trained.
    pub fn vl_prefix(
        &self,
        images: &[&[u8]],
        question: &str,
        answer: &str,
    ) -> crate::Result<(Prefix, Vec<Option<u32>>)> {
        let mut reply = self.chat.encode(answer)?;
        let im_end = self
            .chat
            .token_id("<|im_end|>")
            .ok_or_else(|| crate::ModelError::Tokenizer {
                path: "<chat tokenizer>".into(),
                reason: "the vocabulary has no <|im_end|>".into(),
            })?;
        reply.push(im_end);
        let (prefix, prompt_len) = self.prompt_prefix(images, question, Some(&reply))?;
        let n = prefix.positions.len();
        // Position i predicts token i + 1: the last prompt token predicts the reply's first token.
        let labels = (0..n)
            .map(|i| (i + 1 >= prompt_len && i + 1 < n).then(|| reply[i + 1 - prompt_len]))
            .collect();
        Ok((prefix, labels))
    }

    /// The prefix of a user turn, optionally followed by reply tokens; also the prompt's length.
    fn prompt_prefix(
        &self,
        views: &[&[u8]],
        prompt: &str,
        reply: Option<&[u32]>,
    ) -> crate::Result<(Prefix, usize)> {
        let (feats, grids) = self.image_features(views)?;
        let mut ids = self.chat.prompt_ids(&self.tokens_per_image(&grids), prompt)?;
        let prompt_len = ids.len();
        ids.extend_from_slice(reply.unwrap_or_default());
        Ok((
            self.vlm.prefix_with_features(&ids, feats.as_ref(), &grids)?,
            prompt_len,
        ))
    }

    /// The vision tower's output for `views` (each letterboxed to `image_size²`), in one pass, and their
    /// grids; nothing for no views (a text-only VL record has no pixels at all).
    fn image_features(&self, views: &[&[u8]]) -> crate::Result<(Option<Tensor>, Vec<[usize; 3]>)> {
        if views.is_empty() {
            return Ok((None, Vec::new()));
        }
        let s = self.cfg.image_size;
        let images = views
            .iter()
            .map(|v| self.processor.preprocess(v, s, s))
            .collect::<crate::Result<Vec<_>>>()?;
        let (px, grids) = self.processor.batch(&images, &self.device())?;
        Ok((Some(self.vlm.vision.forward(&px, &grids)?), grids))
    }

    fn tokens_per_image(&self, grids: &[[usize; 3]]) -> Vec<usize> {
        grids
            .iter()
            .map(|g| self.vlm.config().tokens_per_image(*g))
            .collect()
    }

    /// Runs a batch of prefixes through the LLM once for their per-layer K/V, all the suffix reads: the
    /// last layer stops at its K/V ([`TextModel::fill_cache`](crate::qwen2_5_vl::text::TextModel::fill_cache)).
    pub fn context(&self, prefixes: &[Prefix]) -> Result<PrefixContext> {
        Ok(self.run_prefixes(prefixes, false)?.0)
    }

    /// [`BridgePolicy::context`] and the final hidden states `(b, s_max, hidden)`, for the next-token loss.
    pub fn context_with_hidden(&self, prefixes: &[Prefix]) -> Result<(PrefixContext, Tensor)> {
        let (ctx, hidden) = self.run_prefixes(prefixes, true)?;
        let hidden = hidden.ok_or_else(|| candle_core::Error::Msg("no hidden states".into()))?;
        Ok((ctx, hidden))
    }

    /// The prefixes padded to one length and run through the LLM; the hidden states if `want_hidden`.
    fn run_prefixes(
        &self,
        prefixes: &[Prefix],
        want_hidden: bool,
    ) -> Result<(PrefixContext, Option<Tensor>)> {
        let device = self.device();
        let b = prefixes.len();
        let s_max = prefixes.iter().map(|p| p.positions.len()).max().unwrap_or(0);
        let hidden = self.vlm.config().text.hidden_size;
        let mut embeds = Vec::with_capacity(b);
        let mut positions = Vec::with_capacity(b * s_max);
        let mut valid = Vec::with_capacity(b);
        for p in prefixes {
            let s = p.positions.len();
            let e = p.embeds.squeeze(0)?;
            embeds.push(if s < s_max {
                Tensor::cat(&[&e, &Tensor::zeros((s_max - s, hidden), e.dtype(), &device)?], 0)?
            } else {
                e
            });
            let last = p.positions.last().copied().unwrap_or([0; 3]);
            positions.extend(
                p.positions
                    .iter()
                    .copied()
                    .chain(std::iter::repeat_n(last, s_max - s)),
            );
            valid.push((0..s_max).map(|i| i < s).collect());
        }
        let embeds = Tensor::stack(&embeds, 0)?;
        let rope = self
            .vlm
            .mrope()
            .table(&positions, b, &device)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let mask = causal_mask(s_max, 0, &device)?;
        let mut cache = KvCache::new(self.vlm.text.layers().len());
        let h = if want_hidden {
            Some(
                self.vlm
                    .text
                    .forward_embeds(&embeds, &rope, Some(&mask), Some(&mut cache))?,
            )
        } else {
            self.vlm
                .text
                .fill_cache(&embeds, &rope, Some(&mask), &mut cache)?;
            None
        };
        let kv = cache
            .layers
            .into_iter()
            .map(|l| l.ok_or_else(|| candle_core::Error::Msg("empty layer cache".into())))
            .collect::<Result<_>>()?;
        let next_position = prefixes.iter().map(|p| p.next_position).collect();
        Ok((
            PrefixContext {
                kv,
                valid,
                next_position,
                state: None,
            },
            h,
        ))
    }

    /// Gives `ctx` its samples' proprioceptive states (`states[j]` for sample j; `None` where a sample has
    /// none, as human data). A policy that takes no state ignores them.
    pub fn attach_state(&self, ctx: &mut PrefixContext, states: &[Option<[f32; STATE_DIM]>]) -> Result<()> {
        if !self.suffix.tokens.takes_state() {
            return Ok(());
        }
        if states.len() != ctx.batch() {
            return Err(candle_core::Error::Msg(format!(
                "{} states for a batch of {}",
                states.len(),
                ctx.batch()
            )));
        }
        let mut v = Vec::with_capacity(states.len() * (STATE_DIM + 1));
        for s in states {
            match s {
                Some(s) => {
                    v.extend_from_slice(s);
                    v.push(1.0);
                }
                None => v.extend(std::iter::repeat_n(0.0, STATE_DIM + 1)),
            }
        }
        // f32, as the noisy actions and τ the tokens are also built from.
        ctx.state = Some(Tensor::from_vec(
            v,
            (states.len(), STATE_DIM + 1),
            &self.device(),
        )?);
        Ok(())
    }

    /// Next-token cross-entropy through the LM head: `labels[j][i]` is the token that should follow
    /// position i of sample j (None: not a response token). Mean over the labelled positions.
    pub fn next_token_loss(&self, hidden: &Tensor, labels: &[Vec<Option<u32>>]) -> Result<Tensor> {
        let device = hidden.device();
        let (b, s, _) = hidden.dims3()?;
        let mut rows = Vec::new();
        let mut targets = Vec::new();
        for (j, l) in labels.iter().enumerate().take(b) {
            for (i, t) in l.iter().enumerate().take(s) {
                if let Some(t) = t {
                    rows.push((j * s + i) as u32);
                    targets.push(*t);
                }
            }
        }
        if rows.is_empty() {
            return Tensor::zeros((), DType::F32, device);
        }
        let flat = hidden.reshape((b * s, hidden.dim(2)?))?;
        let picked = flat.index_select(&Tensor::new(rows.as_slice(), device)?, 0)?;
        let logits = self.vlm.text.logits(&picked)?;
        // log-softmax from differentiable ops (candle's fused softmax records no backward).
        let max = logits.max_keepdim(1)?.detach();
        let shifted = logits.broadcast_sub(&max)?;
        let lse = shifted.exp()?.sum_keepdim(1)?.log()?;
        let logp = shifted.broadcast_sub(&lse)?;
        let t = Tensor::new(targets.as_slice(), device)?.unsqueeze(1)?;
        logp.gather(&t, 1)?.neg()?.mean_all()
    }

    /// One action chunk per prefix: `noise` per component `(b, k, d_c)`, only `targets` present.
    pub fn sample(
        &self,
        ctx: &PrefixContext,
        noise: &[Tensor; 3],
        targets: ComponentSet,
    ) -> Result<[Tensor; 3]> {
        self.suffix.sample(ctx, noise, targets, self.cfg.num_steps)
    }

    /// [`BridgePolicy::sample`] with real-time chunking's inpainting of the previous chunk's remainder.
    pub fn sample_inpainted(
        &self,
        ctx: &PrefixContext,
        noise: &[Tensor; 3],
        targets: ComponentSet,
        inpaint: &Inpaint,
    ) -> Result<[Tensor; 3]> {
        self.suffix
            .sample_inpainted(ctx, noise, targets, self.cfg.num_steps, inpaint)
    }
}
