//! The model: Qwen2.5-VL in candle with differentiable layers, the action expert that shares its
//! attention (Mixture-of-Transformers), the interleaved `wrist3d → eef6d → gripper` suffix, flow
//! matching and cached sampling (SPEC §4–§5).
//!
//! Brief overview:
//! - [`layers`]: the differentiable building blocks (linear, RMSNorm, softmax, rotary, attention,
//!   SwiGLU). candle's fused `softmax_last_dim` / `rms_norm` / `rope` record no backward pass, so each
//!   layer uses them only when nothing in its inputs is tracked for gradients and falls back to a
//!   composite, differentiable form otherwise. [`layers::gemm`] is the CPU matrix product they all
//!   use (AVX-512 or AVX2 + FMA, chosen at run time, with a backward pass), faster than candle's on f32.
//! - [`qwen2_5_vl`]: the Qwen2.5-VL backbone (config, image processor, vision tower, M-RoPE LLM,
//!   loader for Hugging Face folders, tokenizer + chat template, greedy generation, benchmarks).
//! - [`policy`]: the bridging VLA — the action expert sharing each attention layer with the LLM, the
//!   `wrist3d → eef6d → gripper` suffix with its masks, flow matching, cached sampling, the small tokenizer
//!   of the `tiny` / `sim-s` presets, checkpoint folders and `init`, and real-time chunking as inpainting
//!   inside the sampler ([`policy::inpaint`]).

pub mod error;
pub mod layers;
pub mod policy;
pub mod qwen2_5_vl;
pub mod testing;

pub use error::{ModelError, Result};

/// The GPU when this crate was built with `cuda` and one is present, else the CPU.
pub fn default_device() -> Result<candle_core::Device> {
    device_for(0)
}

/// GPU `ordinal` when this crate was built with `cuda` and GPUs are present, else the CPU (data-parallel
/// ranks on one node each take their own GPU).
pub fn device_for(ordinal: usize) -> Result<candle_core::Device> {
    Ok(candle_core::Device::cuda_if_available(ordinal)?)
}
