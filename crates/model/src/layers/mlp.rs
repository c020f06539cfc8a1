//! SwiGLU feed-forward `down(silu(gate(x)) ⊙ up(x))` with `gate_proj`, `up_proj`, `down_proj`.
//!
//! Shapes: `x: (..., d) -> (..., d)` through an intermediate width `m`. The LLM's projections have
//! no bias, the vision tower's have one. Each projection may carry a LoRA adapter ([`LoraLinear`]).

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use super::{LoraLinear, LoraTarget, pack_all_lora, silu_mul};

/// Qwen's gated MLP.
#[derive(Debug, Clone)]
pub struct SwiGlu {
    gate_proj: LoraLinear,
    up_proj: LoraLinear,
    down_proj: LoraLinear,
}

impl SwiGlu {
    pub fn new(vb: VarBuilder, dim: usize, inter: usize, bias: bool) -> Result<Self> {
        Ok(Self {
            gate_proj: LoraLinear::new(vb.pp("gate_proj"), dim, inter, bias)?,
            up_proj: LoraLinear::new(vb.pp("up_proj"), dim, inter, bias)?,
            down_proj: LoraLinear::new(vb.pp("down_proj"), inter, dim, bias)?,
        })
    }

    /// The three projections with the [`LoraTarget`] each is.
    pub fn projections_mut(&mut self) -> [(LoraTarget, &mut LoraLinear); 3] {
        [
            (LoraTarget::GateProj, &mut self.gate_proj),
            (LoraTarget::UpProj, &mut self.up_proj),
            (LoraTarget::DownProj, &mut self.down_proj),
        ]
    }

    /// Packs the three projections for inference ([`LoraLinear::pack_for_inference`]); returns how
    /// many were packed.
    pub fn pack_for_inference(&mut self) -> Result<usize> {
        pack_all_lora(&mut [&mut self.gate_proj, &mut self.up_proj, &mut self.down_proj])
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let gated = silu_mul(&self.gate_proj.forward(x)?, &self.up_proj.forward(x)?)?;
        self.down_proj.forward(&gated)
    }
}
