//! Differentiable layers on `candle-core` / `candle-nn`, one concept per file.
//!
//! candle 0.11.1's fused `softmax_last_dim`, `rms_norm`, `layer_norm` and `rope` record no backward
//! pass: a gradient through them is silently lost. Each layer here therefore checks whether any
//! input is tracked ([`is_tracked`]) and then uses our fused CPU kernels, candle custom ops with a
//! backward pass of their own ([`rows`]), or on other devices a composite form built from ops that
//! do have one; untracked inference (weights loaded from safetensors) keeps candle's fused kernels.
//!
//! Every large product (each [`Linear`], attention's scores and values) goes through
//! [`gemm::matmul`]: our f32 GEMM on the CPU (AVX-512 or AVX2 + FMA micro-kernels), a candle op with
//! its own backward pass, and candle's matmul elsewhere (CUDA, other dtypes, the `portable` CPU
//! path), and in bf16 inside an [`autocast`] scope (mixed-precision training on GPUs). Which CPU
//! kernels run is chosen once per process from the CPU's features ([`cpu_kernels`]).
//!
//! [`LoraLinear`] is a [`Linear`] that can carry a trainable low-rank adapter beside its frozen weight
//! (LoRA fine-tuning of the LLM); without one it is its `Linear`.
//!
//! Two fusions candle has no form of run on the CPU whether tracked or not: a linear layer's bias is
//! added in the GEMM's store ([`gemm::matmul_bias`]), and the SwiGLU gate `silu(g) ⊙ u` is one pass
//! ([`silu_mul`]).

pub mod attention;
pub mod autocast;
pub mod cpu_kernels;
mod exp;
pub mod gemm;
pub mod linear;
pub mod lora;
pub mod mlp;
pub mod rms_norm;
pub mod rotary;
pub mod rows;
pub mod silu_mul;
pub mod softmax;

pub use attention::{causal_mask, scaled_dot_product_attention};
pub use autocast::{AutocastGuard, autocast};
pub use gemm::{matmul, matmul_bias};
pub use linear::{Linear, pack_all};
pub use lora::{LoraConfig, LoraLinear, LoraTarget, pack_all_lora};
pub use mlp::SwiGlu;
pub use rms_norm::RmsNorm;
pub use rotary::RotaryTable;
pub use silu_mul::silu_mul;
pub use softmax::softmax_last_dim;

use candle_core::Tensor;

/// True when a gradient would flow through `t` (a variable, or computed from one with grad tracking).
pub fn is_tracked(t: &Tensor) -> bool {
    t.track_op()
}
