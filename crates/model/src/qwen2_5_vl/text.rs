//! The Qwen2.5 decoder LLM with M-RoPE: GQA attention with q/k/v bias, RMSNorm, SwiGLU, tied or
//! untied LM head, and a per-layer KV cache.
//!
//! Shapes: `embeds: (b, s, hidden)` + a [`RotaryTable`] `(b, s, head_dim/2)` + an additive mask
//! `(b or 1, 1, s, past + s)` -> `hidden: (b, s, hidden)` -> `logits: (b, s, vocab)`.
//!
//! Each [`DecoderLayer`] exposes its steps separately — [`DecoderLayer::qkv`] (norm, projections,
//! rotary), [`attend`] over any K/V and mask, [`DecoderLayer::post_attention`] (output projection,
//! residual, MLP) — so a Mixture-of-Transformers partner (the action expert) can compute its own
//! q/k/v with its own weights and attend jointly with the prefix K/V kept in a [`KvCache`].
//!
//! [`TextModel::attach_lora`] puts LoRA adapters on the decoder's projections (`lora_a`/`lora_b` under each
//! projection's own prefix, as `layers.0.self_attn.q_proj.lora_a`); [`TextModel::merge_lora`] folds them in.

use candle_core::{Result, Tensor};
use candle_nn::{Embedding, Init, VarBuilder};

use super::config::TextConfig;
use crate::layers::{
    Linear, LoraConfig, LoraLinear, LoraTarget, RmsNorm, RotaryTable, SwiGlu, pack_all_lora,
    scaled_dot_product_attention,
};

/// K and V of one layer, `(b, kv_heads, s, head_dim)` each.
#[derive(Debug, Clone)]
pub struct LayerKv {
    pub k: Tensor,
    pub v: Tensor,
}

/// Per-layer K/V of everything processed so far (the prefix, then generated tokens).
#[derive(Debug, Clone, Default)]
pub struct KvCache {
    pub layers: Vec<Option<LayerKv>>,
}

impl KvCache {
    pub fn new(num_layers: usize) -> Self {
        Self {
            layers: vec![None; num_layers],
        }
    }

    /// Tokens cached so far (0 when empty).
    pub fn len(&self) -> usize {
        self.layers
            .first()
            .and_then(|l| l.as_ref())
            .map(|l| l.k.dims()[2])
            .unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Appends new K/V to layer `i` and returns the full K/V to attend over.
    pub fn append(&mut self, i: usize, k: Tensor, v: Tensor) -> Result<LayerKv> {
        let kv = match self.layers[i].take() {
            Some(old) => LayerKv {
                k: Tensor::cat(&[&old.k, &k], 2)?,
                v: Tensor::cat(&[&old.v, &v], 2)?,
            },
            None => LayerKv { k, v },
        };
        self.layers[i] = Some(kv.clone());
        Ok(kv)
    }
}

/// The attention projections of one layer.
#[derive(Debug, Clone)]
pub struct TextAttention {
    q_proj: LoraLinear,
    k_proj: LoraLinear,
    v_proj: LoraLinear,
    o_proj: LoraLinear,
    num_heads: usize,
    num_kv_heads: usize,
    head_dim: usize,
}

impl TextAttention {
    pub fn new(vb: VarBuilder, cfg: &TextConfig) -> Result<Self> {
        let (h, hd) = (cfg.hidden_size, cfg.head_dim());
        let (nh, nkv) = (cfg.num_attention_heads, cfg.num_key_value_heads);
        Ok(Self {
            q_proj: LoraLinear::new(vb.pp("q_proj"), h, nh * hd, true)?,
            k_proj: LoraLinear::new(vb.pp("k_proj"), h, nkv * hd, true)?,
            v_proj: LoraLinear::new(vb.pp("v_proj"), h, nkv * hd, true)?,
            o_proj: LoraLinear::new(vb.pp("o_proj"), nh * hd, h, false)?,
            num_heads: nh,
            num_kv_heads: nkv,
            head_dim: hd,
        })
    }

    pub fn head_dim(&self) -> usize {
        self.head_dim
    }

    /// The four projections with the [`LoraTarget`] each is.
    pub fn projections_mut(&mut self) -> [(LoraTarget, &mut LoraLinear); 4] {
        [
            (LoraTarget::QProj, &mut self.q_proj),
            (LoraTarget::KProj, &mut self.k_proj),
            (LoraTarget::VProj, &mut self.v_proj),
            (LoraTarget::OProj, &mut self.o_proj),
        ]
    }
}

/// `softmax(q·kᵀ/√d + mask)·v` for one layer: `q: (b, h, s_q, d)`, `kv: (b, h_kv, s_k, d)`.
pub fn attend(q: &Tensor, kv: &LayerKv, mask: Option<&Tensor>) -> Result<Tensor> {
    let d = q.dim(3)?;
    scaled_dot_product_attention(q, &kv.k, &kv.v, mask, 1.0 / (d as f64).sqrt())
}

/// One decoder layer.
#[derive(Debug, Clone)]
pub struct DecoderLayer {
    input_layernorm: RmsNorm,
    self_attn: TextAttention,
    post_attention_layernorm: RmsNorm,
    mlp: SwiGlu,
}

impl DecoderLayer {
    pub fn new(vb: VarBuilder, cfg: &TextConfig) -> Result<Self> {
        Ok(Self {
            input_layernorm: RmsNorm::new(vb.pp("input_layernorm"), cfg.hidden_size, cfg.rms_norm_eps)?,
            self_attn: TextAttention::new(vb.pp("self_attn"), cfg)?,
            post_attention_layernorm: RmsNorm::new(
                vb.pp("post_attention_layernorm"),
                cfg.hidden_size,
                cfg.rms_norm_eps,
            )?,
            mlp: SwiGlu::new(vb.pp("mlp"), cfg.hidden_size, cfg.intermediate_size, false)?,
        })
    }

    /// Packs the layer's projections for inference ([`LoraLinear::pack_for_inference`]); returns how
    /// many were packed.
    pub fn pack_for_inference(&mut self) -> Result<usize> {
        let a = &mut self.self_attn;
        let attention = pack_all_lora(&mut [&mut a.q_proj, &mut a.k_proj, &mut a.v_proj, &mut a.o_proj])?;
        Ok(attention + self.mlp.pack_for_inference()?)
    }

    /// Every projection with its target and its prefix under the layer (`self_attn` or `mlp`).
    pub fn projections_mut(&mut self) -> impl Iterator<Item = (&'static str, LoraTarget, &mut LoraLinear)> {
        let attention = self
            .self_attn
            .projections_mut()
            .into_iter()
            .map(|(t, l)| ("self_attn", t, l));
        let mlp = self.mlp.projections_mut().into_iter().map(|(t, l)| ("mlp", t, l));
        attention.chain(mlp)
    }

    /// Attaches an adapter to each projection `lora` targets, from `vb` (the layer's prefix); returns how
    /// many.
    pub fn attach_lora(&mut self, vb: &VarBuilder, lora: &LoraConfig) -> Result<usize> {
        let mut attached = 0;
        for (module, target, layer) in self.projections_mut() {
            if lora.targets(target) {
                layer.attach(vb.pp(module).pp(target.name()), lora.rank, lora.alpha)?;
                attached += 1;
            }
        }
        Ok(attached)
    }

    /// Folds every adapter into its base weight ([`LoraLinear::merge`]); returns how many.
    pub fn merge_lora(&mut self) -> Result<usize> {
        let mut merged = 0;
        for (_, _, layer) in self.projections_mut() {
            merged += usize::from(layer.merge()?);
        }
        Ok(merged)
    }

    /// `x: (b, s, hidden)` -> rotated `q: (b, h, s, d)` and `k, v: (b, h_kv, s, d)`.
    pub fn qkv(&self, x: &Tensor, rope: &RotaryTable) -> Result<(Tensor, Tensor, Tensor)> {
        let a = &self.self_attn;
        let (b, s, _) = x.dims3()?;
        let xn = self.input_layernorm.forward(x)?;
        let heads = |t: Tensor, n: usize| t.reshape((b, s, n, a.head_dim))?.transpose(1, 2);
        let q = heads(a.q_proj.forward(&xn)?, a.num_heads)?;
        let k = heads(a.k_proj.forward(&xn)?, a.num_kv_heads)?;
        let v = heads(a.v_proj.forward(&xn)?, a.num_kv_heads)?.contiguous()?;
        Ok((rope.apply(&q)?, rope.apply(&k)?, v))
    }

    /// `x` (the layer input, for the residual) and `attn: (b, h, s, d)` -> the layer output.
    pub fn post_attention(&self, x: &Tensor, attn: &Tensor) -> Result<Tensor> {
        let (b, h, s, d) = attn.dims4()?;
        let attn = attn.transpose(1, 2)?.reshape((b, s, h * d))?;
        let x = (x + self.self_attn.o_proj.forward(&attn)?)?;
        &x + self.mlp.forward(&self.post_attention_layernorm.forward(&x)?)?
    }

    /// The whole layer; with a cache, K/V are appended and attention covers everything cached.
    pub fn forward(
        &self,
        x: &Tensor,
        rope: &RotaryTable,
        mask: Option<&Tensor>,
        cache: Option<(&mut KvCache, usize)>,
    ) -> Result<Tensor> {
        let (q, k, v) = self.qkv(x, rope)?;
        let kv = match cache {
            Some((c, i)) => c.append(i, k, v)?,
            None => LayerKv { k, v },
        };
        let o = attend(&q, &kv, mask)?;
        self.post_attention(x, &o)
    }
}

/// The LLM: embeddings, decoder layers, final norm, LM head.
#[derive(Debug, Clone)]
pub struct TextModel {
    embed_tokens: Embedding,
    layers: Vec<DecoderLayer>,
    norm: RmsNorm,
    lm_head: Linear,
    cfg: TextConfig,
}

impl TextModel {
    /// `vb` is the LLM's prefix (`model` or `model.language_model`); `head_vb` holds `lm_head`.
    pub fn new(vb: VarBuilder, head_vb: VarBuilder, cfg: &TextConfig) -> Result<Self> {
        let emb = vb.pp("embed_tokens").get_with_hints(
            (cfg.vocab_size, cfg.hidden_size),
            "weight",
            Init::Randn {
                mean: 0.,
                stdev: 0.02,
            },
        )?;
        let embed_tokens = Embedding::new(emb.clone(), cfg.hidden_size);
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| DecoderLayer::new(vb.pp("layers").pp(i), cfg))
            .collect::<Result<Vec<_>>>()?;
        let norm = RmsNorm::new(vb.pp("norm"), cfg.hidden_size, cfg.rms_norm_eps)?;
        let lm_head = if cfg.tie_word_embeddings {
            Linear::from_weights(emb, None)
        } else {
            Linear::new(head_vb.pp("lm_head"), cfg.hidden_size, cfg.vocab_size, false)?
        };
        Ok(Self {
            embed_tokens,
            layers,
            norm,
            lm_head,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &TextConfig {
        &self.cfg
    }

    /// Packs every decoder layer's projections for inference ([`Linear::pack_for_inference`]);
    /// returns how many were packed. The LM head is left as it is: tied to the embedding it would
    /// be stored twice, and it only ever multiplies the one row of a decoding step.
    pub fn pack_for_inference(&mut self) -> Result<usize> {
        let mut packed = 0;
        for layer in &mut self.layers {
            packed += layer.pack_for_inference()?;
        }
        Ok(packed)
    }

    pub fn layers(&self) -> &[DecoderLayer] {
        &self.layers
    }

    /// Attaches LoRA adapters to the decoder's projections that `lora` targets, loading (or, from a
    /// `VarMap`, creating) them from `vb`, the LLM's prefix as in [`TextModel::new`]; returns how many.
    pub fn attach_lora(&mut self, vb: VarBuilder, lora: &LoraConfig) -> Result<usize> {
        let mut attached = 0;
        for (i, layer) in self.layers.iter_mut().enumerate() {
            attached += layer.attach_lora(&vb.pp("layers").pp(i), lora)?;
        }
        Ok(attached)
    }

    /// Folds every adapter into its base weight (for inference and export); returns how many.
    pub fn merge_lora(&mut self) -> Result<usize> {
        let mut merged = 0;
        for layer in &mut self.layers {
            merged += layer.merge_lora()?;
        }
        Ok(merged)
    }

    /// `ids: (b, s)` u32 -> `(b, s, hidden)`.
    pub fn embed(&self, ids: &Tensor) -> Result<Tensor> {
        candle_nn::Module::forward(&self.embed_tokens, ids)
    }

    /// Runs every layer and the final norm: `(b, s, hidden) -> (b, s, hidden)`.
    pub fn forward_embeds(
        &self,
        embeds: &Tensor,
        rope: &RotaryTable,
        mask: Option<&Tensor>,
        mut cache: Option<&mut KvCache>,
    ) -> Result<Tensor> {
        let mut x = embeds.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let c = cache.as_deref_mut().map(|c| (c, i));
            x = layer.forward(&x, rope, mask, c)?;
        }
        self.norm.forward(&x)
    }

    /// Fills `cache` with every layer's K/V of `embeds` and nothing more: the last layer stops at its
    /// K/V, whose attention output, MLP and the final norm only the hidden states would need (an action
    /// expert reads the prefix through its K/V alone).
    pub fn fill_cache(
        &self,
        embeds: &Tensor,
        rope: &RotaryTable,
        mask: Option<&Tensor>,
        cache: &mut KvCache,
    ) -> Result<()> {
        let Some((last, others)) = self.layers.split_last() else {
            return Ok(());
        };
        let mut x = embeds.clone();
        for (i, layer) in others.iter().enumerate() {
            x = layer.forward(&x, rope, mask, Some((&mut *cache, i)))?;
        }
        let (_, k, v) = last.qkv(&x, rope)?;
        cache.append(others.len(), k, v)?;
        Ok(())
    }

    /// The final norm alone (for a partner that ran the layers itself).
    pub fn final_norm(&self, x: &Tensor) -> Result<Tensor> {
        self.norm.forward(x)
    }

    /// `(b, s, hidden) -> (b, s, vocab)`.
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor> {
        self.lm_head.forward(hidden)
    }
}
