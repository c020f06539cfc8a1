//! The action expert: a Mixture-of-Transformers partner of the LLM (SPEC §4). It has the LLM's number of
//! layers, heads, KV heads and head dim, and its own width, MLP width, norms and q/k/v/o. Per layer, the
//! suffix's q/k/v come from the expert's weights and attend jointly over `[prefix K/V ; suffix K/V]`; the
//! prefix K/V are the LLM's own (cached, since the prefix never attends to the suffix).
//!
//! Shapes: suffix `x: (b, n, width)`, prefix K/V per layer `(b, kv_heads, p, head_dim)`, mask
//! `(b, 1, n, p + n)` -> `(b, n, width)`.

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use crate::layers::{Linear, RmsNorm, RotaryTable, SwiGlu};
use crate::qwen2_5_vl::text::{LayerKv, attend};

/// Sizes of the expert; heads and head dim are the LLM's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertDims {
    pub layers: usize,
    pub width: usize,
    pub mlp: usize,
    pub heads: usize,
    pub kv_heads: usize,
    pub head_dim: usize,
    pub rms_eps: f64,
}

/// One expert layer: the LLM layer's structure at the expert's width, with an explicit head dim (the
/// expert is narrower than the LLM, so `width / heads` would not be the LLM's head dim).
#[derive(Debug, Clone)]
pub struct ExpertLayer {
    input_layernorm: RmsNorm,
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    o_proj: Linear,
    post_attention_layernorm: RmsNorm,
    mlp: SwiGlu,
    dims: ExpertDims,
}

impl ExpertLayer {
    pub fn new(vb: VarBuilder, dims: ExpertDims) -> Result<Self> {
        let (w, hd, eps) = (dims.width, dims.head_dim, dims.rms_eps);
        let att = vb.pp("self_attn");
        Ok(ExpertLayer {
            input_layernorm: RmsNorm::new(vb.pp("input_layernorm"), w, eps)?,
            q_proj: Linear::new(att.pp("q_proj"), w, dims.heads * hd, true)?,
            k_proj: Linear::new(att.pp("k_proj"), w, dims.kv_heads * hd, true)?,
            v_proj: Linear::new(att.pp("v_proj"), w, dims.kv_heads * hd, true)?,
            o_proj: Linear::new(att.pp("o_proj"), dims.heads * hd, w, false)?,
            post_attention_layernorm: RmsNorm::new(vb.pp("post_attention_layernorm"), w, eps)?,
            mlp: SwiGlu::new(vb.pp("mlp"), w, dims.mlp, false)?,
            dims,
        })
    }

    /// `x: (b, n, width)` -> rotated `q: (b, h, n, d)`, `k, v: (b, h_kv, n, d)`.
    pub fn qkv(&self, x: &Tensor, rope: &RotaryTable) -> Result<(Tensor, Tensor, Tensor)> {
        let (b, n, _) = x.dims3()?;
        let xn = self.input_layernorm.forward(x)?;
        let d = self.dims.head_dim;
        let heads = |t: Tensor, h: usize| t.reshape((b, n, h, d))?.transpose(1, 2);
        let q = heads(self.q_proj.forward(&xn)?, self.dims.heads)?;
        let k = heads(self.k_proj.forward(&xn)?, self.dims.kv_heads)?;
        let v = heads(self.v_proj.forward(&xn)?, self.dims.kv_heads)?.contiguous()?;
        Ok((rope.apply(&q)?, rope.apply(&k)?, v))
    }

    pub fn post_attention(&self, x: &Tensor, attn: &Tensor) -> Result<Tensor> {
        let (b, h, n, d) = attn.dims4()?;
        let attn = attn.transpose(1, 2)?.reshape((b, n, h * d))?;
        let x = (x + self.o_proj.forward(&attn)?)?;
        &x + self.mlp.forward(&self.post_attention_layernorm.forward(&x)?)?
    }

    /// The layer over the suffix, attending to `prefix` K/V and itself under `mask`.
    pub fn forward(&self, x: &Tensor, prefix: &LayerKv, rope: &RotaryTable, mask: &Tensor) -> Result<Tensor> {
        let (q, k, v) = self.qkv(x, rope)?;
        let kv = LayerKv {
            k: Tensor::cat(&[&prefix.k, &k], 2)?,
            v: Tensor::cat(&[&prefix.v, &v], 2)?,
        };
        let o = attend(&q, &kv, Some(mask))?;
        self.post_attention(x, &o)
    }
}

/// All expert layers and the final norm.
#[derive(Debug, Clone)]
pub struct ActionExpert {
    layers: Vec<ExpertLayer>,
    norm: RmsNorm,
}

impl ActionExpert {
    pub fn new(vb: VarBuilder, dims: ExpertDims) -> Result<Self> {
        let layers = (0..dims.layers)
            .map(|i| ExpertLayer::new(vb.pp("layers").pp(i), dims))
            .collect::<Result<_>>()?;
        Ok(ActionExpert {
            layers,
            norm: RmsNorm::new(vb.pp("norm"), dims.width, dims.rms_eps)?,
        })
    }

    pub fn layers(&self) -> &[ExpertLayer] {
        &self.layers
    }

    /// Every layer over the suffix with the cached prefix K/V (one entry per layer), then the final norm.
    pub fn forward(
        &self,
        x: &Tensor,
        prefix: &[LayerKv],
        rope: &RotaryTable,
        mask: &Tensor,
    ) -> Result<Tensor> {
        let mut x = x.clone();
        for (layer, kv) in self.layers.iter().zip(prefix) {
            x = layer.forward(&x, kv, rope, mask)?;
        }
        self.norm.forward(&x)
    }

    pub fn final_norm(&self, x: &Tensor) -> Result<Tensor> {
        self.norm.forward(x)
    }
}
