//! The bridging VLA policy (SPEC §4–§5): the Qwen2.5-VL prefix, the action expert sharing its attention,
//! the interleaved `wrist3d → eef6d → gripper` suffix with masks for absent blocks, flow matching and
//! cached sampling, and real-time chunking's inpainting of the previous chunk.

pub mod bench;
pub mod checkpoint;
pub mod expert;
pub mod flow;
pub mod infer;
pub mod inpaint;
pub mod model;
pub mod suffix;
pub mod tokenizer;

pub use checkpoint::{
    ParameterCount, PolicyBundle, frozen_by_lora, inference_policy, parameter_count, parameter_shapes,
    preset_config, random_inference_policy,
};
pub use expert::{ActionExpert, ExpertDims, ExpertLayer};
pub use flow::{FlowLoss, PrefixContext, SuffixModel};
pub use infer::{ChunkRequest, PredictedChunk};
pub use inpaint::{Inpaint, InpaintMask, PrevChunk, inpaint_weights};
pub use model::{BridgePolicy, PolicyConfig};
pub use suffix::{ActionTokens, SuffixAttention, sincos_time, suffix_mask, suffix_rope};
