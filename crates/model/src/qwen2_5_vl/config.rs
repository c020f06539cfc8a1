//! Qwen2.5-VL configuration: the on-disk `config.json` (both layouts) and the runtime config.
//!
//! The hub's flat layout (Qwen/Qwen2.5-VL-3B-Instruct) keeps the LLM fields at the top level next
//! to `vision_config`; newer transformers write them under `text_config`. [`ConfigFile`] reads
//! either, with the files' own field names and defaults, and [`ConfigFile::into_runtime`] turns it
//! into a [`Qwen25VlConfig`] with nothing optional left. Named presets sit on the runtime type.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{ModelError, Result};

fn d_silu() -> String {
    "silu".into()
}
fn d_3() -> usize {
    3
}
fn d_14() -> usize {
    14
}
fn d_2() -> usize {
    2
}
fn d_112() -> usize {
    112
}
fn d_fullatt() -> Vec<usize> {
    vec![7, 15, 23, 31]
}
fn d_eps() -> f64 {
    1e-6
}
fn d_theta() -> f64 {
    1_000_000.0
}

/// `vision_config` as stored.
#[derive(Debug, Clone, Deserialize)]
pub struct VisionConfigFile {
    pub depth: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_heads: usize,
    #[serde(default = "d_3", alias = "in_chans")]
    pub in_channels: usize,
    pub out_hidden_size: usize,
    #[serde(default = "d_14")]
    pub patch_size: usize,
    #[serde(default = "d_2")]
    pub spatial_merge_size: usize,
    #[serde(default = "d_2")]
    pub temporal_patch_size: usize,
    /// Window side in pixels (112 = 4×4 merged tokens at 14 px patches).
    #[serde(default = "d_112")]
    pub window_size: usize,
    /// Blocks that attend over the whole image instead of within windows.
    #[serde(default = "d_fullatt")]
    pub fullatt_block_indexes: Vec<usize>,
    #[serde(default = "d_silu")]
    pub hidden_act: String,
}

/// `rope_scaling` as stored; only M-RoPE's sections matter for Qwen2.5-VL.
#[derive(Debug, Clone, Deserialize)]
pub struct RopeScalingFile {
    pub mrope_section: Option<Vec<usize>>,
}

/// The LLM fields, either at the top level (hub layout) or under `text_config`.
#[derive(Debug, Clone, Deserialize)]
pub struct TextConfigFile {
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub num_key_value_heads: Option<usize>,
    #[serde(default = "d_eps")]
    pub rms_norm_eps: f64,
    #[serde(default = "d_theta")]
    pub rope_theta: f64,
    pub rope_scaling: Option<RopeScalingFile>,
    pub vocab_size: usize,
    pub tie_word_embeddings: Option<bool>,
    #[serde(default = "d_silu")]
    pub hidden_act: String,
}

/// `config.json` as stored, in either layout.
#[derive(Debug, Clone)]
pub struct ConfigFile {
    pub model_type: String,
    pub text: TextConfigFile,
    pub vision: VisionConfigFile,
    pub image_token_id: u32,
    pub video_token_id: u32,
    pub vision_start_token_id: u32,
    pub vision_end_token_id: u32,
    pub eos_token_ids: Vec<u32>,
    /// Top-level `tie_word_embeddings` as written (informational: see `into_runtime`).
    pub tie_word_embeddings: Option<bool>,
}

/// Vision tower sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct VisionConfig {
    pub depth: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_heads: usize,
    pub in_channels: usize,
    pub out_hidden_size: usize,
    pub patch_size: usize,
    pub spatial_merge_size: usize,
    pub temporal_patch_size: usize,
    pub window_size: usize,
    pub fullatt_block_indexes: Vec<usize>,
}

impl VisionConfig {
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_heads
    }
    /// Length of one flattened patch: `C · T · p · p`.
    pub fn patch_dim(&self) -> usize {
        self.in_channels * self.temporal_patch_size * self.patch_size * self.patch_size
    }
    /// Window side in merged tokens (`window_size / merge / patch`).
    pub fn merged_window(&self) -> usize {
        self.window_size / self.spatial_merge_size / self.patch_size
    }
}

/// LLM sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct TextConfig {
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub num_key_value_heads: usize,
    pub rms_norm_eps: f64,
    pub rope_theta: f64,
    /// Frequencies per M-RoPE axis (t, h, w); sums to `head_dim / 2`.
    pub mrope_section: Vec<usize>,
    pub vocab_size: usize,
    pub tie_word_embeddings: bool,
}

impl TextConfig {
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }
}

/// The runtime configuration of a Qwen2.5-VL model: nothing optional.
#[derive(Debug, Clone, PartialEq)]
pub struct Qwen25VlConfig {
    pub vision: VisionConfig,
    pub text: TextConfig,
    pub image_token_id: u32,
    pub video_token_id: u32,
    pub vision_start_token_id: u32,
    pub vision_end_token_id: u32,
    /// Generation stops at any of these.
    pub eos_token_ids: Vec<u32>,
}

fn invalid(path: &Path, field: &str, reason: impl Into<String>) -> ModelError {
    ModelError::InvalidConfig {
        path: path.to_path_buf(),
        field: field.into(),
        reason: reason.into(),
    }
}

fn token_ids(v: Option<&serde_json::Value>) -> Vec<u32> {
    match v {
        Some(serde_json::Value::Number(n)) => n.as_u64().map(|x| vec![x as u32]).unwrap_or_default(),
        Some(serde_json::Value::Array(a)) => a.iter().filter_map(|x| x.as_u64()).map(|x| x as u32).collect(),
        _ => Vec::new(),
    }
}

impl ConfigFile {
    /// Reads `config.json`, checking `model_type` first so an unrelated model fails clearly.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|error| ModelError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        Self::from_json_str(&text, path)
    }

    /// Parses the JSON text of a `config.json`; `path` only names the file in errors.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Self> {
        let json = |error| ModelError::Json {
            path: path.to_path_buf(),
            error,
        };
        let value: serde_json::Value = serde_json::from_str(text).map_err(json)?;
        let model_type = value
            .get("model_type")
            .and_then(|m| m.as_str())
            .unwrap_or("")
            .to_string();
        if model_type != "qwen2_5_vl" {
            return Err(ModelError::UnknownModelType {
                path: path.to_path_buf(),
                found: model_type,
            });
        }
        let text_value = value.get("text_config").unwrap_or(&value);
        let text_cfg: TextConfigFile = serde_json::from_value(text_value.clone()).map_err(json)?;
        let vision_value = value
            .get("vision_config")
            .ok_or_else(|| invalid(path, "vision_config", "missing"))?;
        let vision: VisionConfigFile = serde_json::from_value(vision_value.clone()).map_err(json)?;
        let id = |key: &str, default: u32| -> u32 {
            value
                .get(key)
                .or_else(|| text_value.get(key))
                .and_then(|v| v.as_u64())
                .map(|v| v as u32)
                .unwrap_or(default)
        };
        let mut eos = token_ids(value.get("eos_token_id"));
        if eos.is_empty() {
            eos = token_ids(text_value.get("eos_token_id"));
        }
        Ok(Self {
            model_type,
            text: text_cfg,
            vision,
            // Defaults are the values Qwen2_5_VLConfig uses when a field is absent.
            image_token_id: id("image_token_id", 151_655),
            video_token_id: id("video_token_id", 151_656),
            vision_start_token_id: id("vision_start_token_id", 151_652),
            vision_end_token_id: id("vision_end_token_id", 151_653),
            eos_token_ids: eos,
            tie_word_embeddings: value.get("tie_word_embeddings").and_then(|v| v.as_bool()),
        })
    }

    /// Validates the sizes and fills every derived value; `path` names the file in errors.
    pub fn into_runtime(self, path: &Path) -> Result<Qwen25VlConfig> {
        let t = self.text;
        let v = self.vision;
        let p = |f: &str, r: String| invalid(path, f, r);
        if t.num_attention_heads == 0 || !t.hidden_size.is_multiple_of(t.num_attention_heads) {
            return Err(p(
                "num_attention_heads",
                format!("must divide hidden_size {}", t.hidden_size),
            ));
        }
        let kv = t.num_key_value_heads.unwrap_or(t.num_attention_heads);
        if kv == 0 || !t.num_attention_heads.is_multiple_of(kv) {
            return Err(p(
                "num_key_value_heads",
                format!("{kv} must divide {}", t.num_attention_heads),
            ));
        }
        let head_dim = t.hidden_size / t.num_attention_heads;
        if !head_dim.is_multiple_of(2) {
            return Err(p(
                "hidden_size",
                format!("head dim {head_dim} must be even for rotary"),
            ));
        }
        let section = t.rope_scaling.and_then(|r| r.mrope_section).unwrap_or_else(|| {
            // Qwen2.5-VL always ships M-RoPE; without sections every frequency follows t (= 1-D RoPE).
            vec![head_dim / 2, 0, 0]
        });
        if section.len() != 3 || section.iter().sum::<usize>() != head_dim / 2 {
            return Err(p(
                "rope_scaling.mrope_section",
                format!(
                    "{section:?} must have 3 entries summing to head_dim/2 = {}",
                    head_dim / 2
                ),
            ));
        }
        if t.hidden_act != "silu" {
            return Err(p(
                "hidden_act",
                format!("{:?} is not supported (only \"silu\")", t.hidden_act),
            ));
        }
        if v.hidden_act != "silu" {
            return Err(p(
                "vision_config.hidden_act",
                format!("{:?} is not supported", v.hidden_act),
            ));
        }
        if v.num_heads == 0
            || !v.hidden_size.is_multiple_of(v.num_heads)
            || !(v.hidden_size / v.num_heads).is_multiple_of(4)
        {
            return Err(p(
                "vision_config.num_heads",
                format!(
                    "head dim of hidden_size {} must be a multiple of 4 (2-D rotary)",
                    v.hidden_size
                ),
            ));
        }
        let unit = v.spatial_merge_size * v.patch_size;
        if !v.window_size.is_multiple_of(unit) || v.window_size < unit {
            return Err(p(
                "vision_config.window_size",
                format!(
                    "{} must be a positive multiple of patch·merge = {unit}",
                    v.window_size
                ),
            ));
        }
        if let Some(&b) = v.fullatt_block_indexes.iter().find(|&&b| b >= v.depth) {
            return Err(p(
                "vision_config.fullatt_block_indexes",
                format!("{b} >= depth {}", v.depth),
            ));
        }
        // transformers 4.57 reads the flag from the text config only (the flat layout's top-level
        // fields *are* the text config) and defaults it to false; a nested file's top-level flag is
        // shadowed by the text config's default, so it is ignored here too.
        let tie = t.tie_word_embeddings.unwrap_or(false);
        Ok(Qwen25VlConfig {
            vision: VisionConfig {
                depth: v.depth,
                hidden_size: v.hidden_size,
                intermediate_size: v.intermediate_size,
                num_heads: v.num_heads,
                in_channels: v.in_channels,
                out_hidden_size: v.out_hidden_size,
                patch_size: v.patch_size,
                spatial_merge_size: v.spatial_merge_size,
                temporal_patch_size: v.temporal_patch_size,
                window_size: v.window_size,
                fullatt_block_indexes: v.fullatt_block_indexes,
            },
            text: TextConfig {
                hidden_size: t.hidden_size,
                intermediate_size: t.intermediate_size,
                num_hidden_layers: t.num_hidden_layers,
                num_attention_heads: t.num_attention_heads,
                num_key_value_heads: kv,
                rms_norm_eps: t.rms_norm_eps,
                rope_theta: t.rope_theta,
                mrope_section: section,
                vocab_size: t.vocab_size,
                tie_word_embeddings: tie,
            },
            image_token_id: self.image_token_id,
            video_token_id: self.video_token_id,
            vision_start_token_id: self.vision_start_token_id,
            vision_end_token_id: self.vision_end_token_id,
            eos_token_ids: self.eos_token_ids,
        })
    }
}

impl Qwen25VlConfig {
    /// Reads and validates `config.json`.
    pub fn from_file(path: &Path) -> Result<Self> {
        ConfigFile::from_file(path)?.into_runtime(path)
    }

    /// Qwen/Qwen2.5-VL-3B-Instruct (the `bridge-4b` backbone).
    pub fn qwen2_5_vl_3b() -> Self {
        Self {
            vision: VisionConfig {
                depth: 32,
                hidden_size: 1280,
                intermediate_size: 3420,
                num_heads: 16,
                in_channels: 3,
                out_hidden_size: 2048,
                patch_size: 14,
                spatial_merge_size: 2,
                temporal_patch_size: 2,
                window_size: 112,
                fullatt_block_indexes: vec![7, 15, 23, 31],
            },
            text: TextConfig {
                hidden_size: 2048,
                intermediate_size: 11008,
                num_hidden_layers: 36,
                num_attention_heads: 16,
                num_key_value_heads: 2,
                rms_norm_eps: 1e-6,
                rope_theta: 1_000_000.0,
                mrope_section: vec![16, 24, 24],
                vocab_size: 151_936,
                tie_word_embeddings: true,
            },
            image_token_id: 151_655,
            video_token_id: 151_656,
            vision_start_token_id: 151_652,
            vision_end_token_id: 151_653,
            eos_token_ids: vec![151_645, 151_643],
        }
    }

    /// `tiny` preset (SPEC §4): ViT 2×32, LLM 2×64, a 320-row vocabulary; unit tests.
    pub fn tiny() -> Self {
        Self::small(2, 32, 2, 64, 320)
    }

    /// `sim-s` preset (SPEC §4): ViT 4×128, LLM 4×256, a 1,024-row vocabulary.
    pub fn sim_s() -> Self {
        Self::small(4, 128, 4, 256, 1024)
    }

    /// A small model with the real geometry (14 px patches, 112 px windows) and the special
    /// tokens at the top of the vocabulary, like the project's small tokenizer lays them out.
    fn small(vit_depth: usize, vit_width: usize, llm_depth: usize, llm_width: usize, vocab: usize) -> Self {
        let heads = (llm_width / 32).max(2);
        let head_dim = llm_width / heads;
        let half = head_dim / 2;
        let (t_sec, h_sec) = (half / 4, (half - half / 4) / 2);
        let top = vocab as u32;
        Self {
            vision: VisionConfig {
                depth: vit_depth,
                hidden_size: vit_width,
                intermediate_size: vit_width * 2,
                num_heads: (vit_width / 16).max(2),
                in_channels: 3,
                out_hidden_size: llm_width,
                patch_size: 14,
                spatial_merge_size: 2,
                temporal_patch_size: 2,
                window_size: 112,
                fullatt_block_indexes: vec![vit_depth - 1],
            },
            text: TextConfig {
                hidden_size: llm_width,
                intermediate_size: llm_width * 3,
                num_hidden_layers: llm_depth,
                num_attention_heads: heads,
                num_key_value_heads: (heads / 2).max(1),
                rms_norm_eps: 1e-6,
                rope_theta: 1_000_000.0,
                // Same proportions as the 3B model's [16, 24, 24] of 64.
                mrope_section: vec![t_sec, h_sec, half - t_sec - h_sec],
                vocab_size: vocab,
                tie_word_embeddings: true,
            },
            image_token_id: top - 2,
            video_token_id: top - 1,
            vision_start_token_id: top - 4,
            vision_end_token_id: top - 3,
            eos_token_ids: vec![top - 5],
        }
    }

    /// A preset by its CLI name (`tiny`, `sim-s`, `bridge-4b`).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "tiny" => Some(Self::tiny()),
            "sim-s" => Some(Self::sim_s()),
            "bridge-4b" | "qwen2.5-vl-3b" => Some(Self::qwen2_5_vl_3b()),
            _ => None,
        }
    }

    /// Tokens one image of `grid = (t, h, w)` patches occupies in the prompt.
    pub fn tokens_per_image(&self, grid: [usize; 3]) -> usize {
        let m = self.vision.spatial_merge_size;
        grid[0] * grid[1] * grid[2] / (m * m)
    }
}

/// Where a model folder's `config.json` is.
pub fn config_path(folder: &Path) -> PathBuf {
    folder.join("config.json")
}
