//! The model: Qwen2.5-VL in candle with differentiable layers, the action expert that shares its
//! attention (Mixture-of-Transformers), the interleaved `wrist3d → eef6d → gripper` suffix, flow
//! matching and cached sampling (SPEC §4–§5).
//!
//! Owned by the Qwen2.5-VL and policy issues; this crate is a placeholder until they land.
