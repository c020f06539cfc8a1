//! SwiGLU feed-forward `down(silu(gate(x)) ⊙ up(x))` with `gate_proj`, `up_proj`, `down_proj`.
//!
//! Shapes: `x: (..., d) -> (..., d)` through an intermediate width `m`. The LLM's projections have
//! no bias, the vision tower's have one.

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use super::{Linear, pack_all, silu_mul};

/// Qwen's gated MLP.
#[derive(Debug, Clone)]
pub struct SwiGlu {
    gate_proj: Linear,
    up_proj: Linear,
    down_proj: Linear,
}

impl SwiGlu {
    pub fn new(vb: VarBuilder, dim: usize, inter: usize, bias: bool) -> Result<Self> {
        Ok(Self {
            gate_proj: Linear::new(vb.pp("gate_proj"), dim, inter, bias)?,
            up_proj: Linear::new(vb.pp("up_proj"), dim, inter, bias)?,
            down_proj: Linear::new(vb.pp("down_proj"), inter, dim, bias)?,
        })
    }

    /// Packs the three projections for inference ([`Linear::pack_for_inference`]); returns how
    /// many were packed.
    pub fn pack_for_inference(&mut self) -> Result<usize> {
        pack_all(&mut [&mut self.gate_proj, &mut self.up_proj, &mut self.down_proj])
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let gated = silu_mul(&self.gate_proj.forward(x)?, &self.up_proj.forward(x)?)?;
        self.down_proj.forward(&gated)
    }
}
