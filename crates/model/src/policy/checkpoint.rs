//! Policy checkpoint folders and initialisation (SPEC §4, `bridgevla init`).
//!
//! A folder holds: `policy.json` ([`PolicyConfig`]), `config.json` (the VLM's, in the hub's flat layout, so
//! the folder is also a Qwen2.5-VL folder), `model.safetensors` (VLM under its Hugging Face names, the
//! expert under `action.*`), `tokenizer.json` and `tokenizer_config.json` (with the chat template),
//! `preprocessor_config.json`, and `norm_stats.json` once statistics exist. Training adds its resume state
//! next to these.
//!
//! A LoRA policy also holds `lora.json` ([`LoraConfig`]), and `model.safetensors` its adapters beside the base
//! weights, under each adapted layer's own prefix (`model.layers.0.self_attn.q_proj.lora_a`, `.lora_b`).
//! Following openpi's freeze filter (`.*llm.*` but not `.*lora.*`), LoRA freezes the LLM's own weights
//! (`model.*`, `lm_head.*`: embeddings, norms and projections) and trains its adapters, the vision tower
//! (`visual.*`) and the action expert (`action.*`). A frozen weight is still a variable (so it is saved and
//! loaded), but the model holds it detached: no gradient is computed for it, and the optimizer never sees
//! it. [`inference_policy`] merges the adapters into the base weights as it loads, so serving a LoRA policy
//! costs nothing extra.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use bridgevla_actions::rng::CounterRng;
use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use serde_json::json;

use super::model::{BridgePolicy, PolicyConfig};
use super::tokenizer::{SMALL_CHAT_TEMPLATE, small_chat_tokenizer};
use crate::error::{ModelError, Result};
use crate::layers::LoraConfig;
use crate::layers::lora::is_adapter_name;
use crate::qwen2_5_vl::chat::{ChatTokenizer, find_template};
use crate::qwen2_5_vl::config::Qwen25VlConfig;
use crate::qwen2_5_vl::loader::weight_files;
use crate::qwen2_5_vl::model::NameLayout;
use crate::qwen2_5_vl::processor::ImageProcessor;

/// A policy whose weights are plain tensors (memory-mapped from a checkpoint, or random for benchmarks):
/// no variables, no gradient bookkeeping, the layers' fused kernels, and on the CPU the VLM's linear
/// layers packed for inference ([`crate::qwen2_5_vl::Qwen25Vl::pack_for_inference`]).
pub fn inference_policy(dir: &Path, device: &Device) -> Result<BridgePolicy> {
    let (cfg, vlm, chat, processor) = read_folder(dir)?;
    let lora = read_lora(dir)?;
    let weights = dir.join("model.safetensors");
    // SAFETY: a read-only map of the checkpoint's own file.
    let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&weights], DType::F32, device)? };
    let missing = |e: candle_core::Error| match e {
        candle_core::Error::CannotFindTensor { path } => ModelError::MissingWeight {
            name: path,
            folder: dir.to_path_buf(),
        },
        e => e.into(),
    };
    let mut policy =
        BridgePolicy::new(vb.clone(), &vlm, NameLayout::Flat, cfg, chat, processor).map_err(missing)?;
    if let Some(lora) = &lora {
        let text = &mut policy.vlm.text;
        text.attach_lora(vb.pp(NameLayout::Flat.text_prefix()), lora)
            .map_err(missing)?;
        text.merge_lora()?;
    }
    policy.vlm.pack_for_inference()?;
    Ok(policy)
}

/// A random policy of a preset with untracked weights (for `bench chunk`).
pub fn random_inference_policy(preset: &str, device: &Device) -> Result<BridgePolicy> {
    let cfg = preset_config(preset)?;
    let vlm = Qwen25VlConfig::preset(preset).unwrap_or_else(Qwen25VlConfig::tiny);
    let chat = small_chat_tokenizer(&vlm)?;
    let vb = VarBuilder::from_backend(
        Box::new(crate::qwen2_5_vl::bench::RandomBackend),
        DType::F32,
        device.clone(),
    );
    let mut policy = BridgePolicy::new(vb, &vlm, NameLayout::Flat, cfg, chat, ImageProcessor::default())?;
    policy.vlm.pack_for_inference()?;
    Ok(policy)
}

/// How many parameters a policy has, and how many of them train.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParameterCount {
    pub total: usize,
    pub trainable: usize,
}

/// [`ParameterCount`] of a preset with `lora`'s adapters (None: no LoRA), from the shapes alone
/// ([`parameter_shapes`]).
pub fn parameter_count(preset: &str, lora: Option<&LoraConfig>) -> Result<ParameterCount> {
    let cfg = preset_config(preset)?;
    let vlm = Qwen25VlConfig::preset(preset).unwrap_or_else(Qwen25VlConfig::tiny);
    let (shapes, _) = parameter_shapes(&cfg, &vlm, lora)?;
    let count = |s: &Vec<usize>| s.iter().product::<usize>();
    let trains = |name: &str| lora.is_none() || !frozen_by_lora(name);
    Ok(ParameterCount {
        total: shapes.values().map(count).sum(),
        trainable: shapes
            .iter()
            .filter(|(n, _)| trains(n))
            .map(|(_, s)| count(s))
            .sum(),
    })
}

/// Every variable of a policy with `lora`'s adapters (None: no LoRA), by name, with its shape, and the
/// policy itself: the real layers are built on a backend that hands out a broadcast zero of each shape, so
/// `bridge-4b` is walked without its 16 GB.
pub fn parameter_shapes(
    cfg: &PolicyConfig,
    vlm: &Qwen25VlConfig,
    lora: Option<&LoraConfig>,
) -> Result<(BTreeMap<String, Vec<usize>>, BridgePolicy)> {
    let chat = small_chat_tokenizer(vlm)?;
    let shapes = ShapeRecorder::default();
    let vb = VarBuilder::from_backend(Box::new(shapes.clone()), DType::F32, Device::Cpu);
    let mut policy = BridgePolicy::new(
        vb.clone(),
        vlm,
        NameLayout::Flat,
        cfg.clone(),
        chat,
        ImageProcessor::default(),
    )?;
    if let Some(lora) = lora {
        policy
            .vlm
            .text
            .attach_lora(vb.pp(NameLayout::Flat.text_prefix()), lora)?;
    }
    let seen = shapes
        .0
        .lock()
        .map_err(|_| candle_core::Error::Msg("shape recorder lock poisoned".into()))?
        .clone();
    Ok((seen, policy))
}

/// A backend that records each variable's shape and hands out a broadcast zero of it.
#[derive(Clone, Default)]
struct ShapeRecorder(std::sync::Arc<std::sync::Mutex<BTreeMap<String, Vec<usize>>>>);

impl SimpleBackend for ShapeRecorder {
    fn get(&self, s: Shape, name: &str, _: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        self.0
            .lock()
            .map_err(|_| candle_core::Error::Msg("shape recorder lock poisoned".into()))?
            .insert(name.to_string(), s.dims().to_vec());
        Tensor::zeros((), dtype, dev)?.broadcast_as(s)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("variable {name} needs a shape")
    }

    fn contains_tensor(&self, _: &str) -> bool {
        false
    }
}

/// A preset's policy configuration, or an error naming the unknown preset.
pub fn preset_config(preset: &str) -> Result<PolicyConfig> {
    PolicyConfig::preset(preset).ok_or_else(|| ModelError::InvalidConfig {
        path: "--preset".into(),
        field: "preset".into(),
        reason: format!("unknown preset {preset:?} (expected tiny, sim-s or bridge-4b)"),
    })
}

/// The name of a LoRA policy's adapter settings in its folder.
pub const LORA_FILE: &str = "lora.json";

/// A folder's `lora.json`, if it has one (a policy without adapters has none).
pub fn read_lora(dir: &Path) -> Result<Option<LoraConfig>> {
    let path = dir.join(LORA_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| io(&path, e))?;
    let lora: LoraConfig = serde_json::from_str(&text).map_err(|error| ModelError::Json {
        path: path.clone(),
        error,
    })?;
    if lora.rank == 0 {
        return Err(ModelError::InvalidConfig {
            path,
            field: "rank".into(),
            reason: "must be at least 1".into(),
        });
    }
    Ok(Some(lora))
}

/// With LoRA on, whether a variable is one of the LLM's own (frozen) weights rather than an adapter, the
/// vision tower or the action expert (see the module doc).
pub fn frozen_by_lora(name: &str) -> bool {
    let llm = [NameLayout::Flat.text_prefix(), "lm_head"]
        .iter()
        .any(|p| name.strip_prefix(p).is_some_and(|rest| rest.starts_with('.')));
    llm && !is_adapter_name(name)
}

/// The configs, tokenizer and image processor of a checkpoint folder.
fn read_folder(dir: &Path) -> Result<(PolicyConfig, Qwen25VlConfig, ChatTokenizer, ImageProcessor)> {
    let cfg_path = dir.join("policy.json");
    let text = std::fs::read_to_string(&cfg_path).map_err(|e| io(&cfg_path, e))?;
    let cfg: PolicyConfig = serde_json::from_str(&text).map_err(|error| ModelError::Json {
        path: cfg_path,
        error,
    })?;
    let vlm = Qwen25VlConfig::from_file(&dir.join("config.json"))?;
    let chat = ChatTokenizer::from_folder(dir)?;
    let processor = ImageProcessor::from_file(&dir.join("preprocessor_config.json"))?;
    Ok((cfg, vlm, chat, processor))
}

/// A policy with its trainable variables and what a checkpoint folder needs to rebuild it.
pub struct PolicyBundle {
    pub policy: BridgePolicy,
    /// Every variable, frozen ones included (what the checkpoint holds); [`PolicyBundle::is_trainable`]
    /// says which ones train.
    pub varmap: VarMap,
    pub vlm_config: Qwen25VlConfig,
    pub chat_template: String,
    /// The LLM's adapters (None: no LoRA, everything trains).
    pub lora: Option<LoraConfig>,
}

fn io(path: &Path, error: std::io::Error) -> ModelError {
    ModelError::Io {
        path: path.to_path_buf(),
        error,
    }
}

fn write_json(path: &Path, v: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v).unwrap_or_default();
    std::fs::write(path, text).map_err(|e| io(path, e))
}

/// The VLM config in the hub's flat `config.json` layout (what `Qwen25VlConfig::from_file` reads back).
pub fn vlm_config_json(c: &Qwen25VlConfig) -> serde_json::Value {
    let (t, v) = (&c.text, &c.vision);
    json!({
        "architectures": ["Qwen2_5_VLForConditionalGeneration"],
        "model_type": "qwen2_5_vl",
        "hidden_size": t.hidden_size,
        "intermediate_size": t.intermediate_size,
        "num_hidden_layers": t.num_hidden_layers,
        "num_attention_heads": t.num_attention_heads,
        "num_key_value_heads": t.num_key_value_heads,
        "rms_norm_eps": t.rms_norm_eps,
        "rope_theta": t.rope_theta,
        "rope_scaling": {"type": "mrope", "mrope_section": t.mrope_section},
        "vocab_size": t.vocab_size,
        "tie_word_embeddings": t.tie_word_embeddings,
        "hidden_act": "silu",
        "image_token_id": c.image_token_id,
        "video_token_id": c.video_token_id,
        "vision_start_token_id": c.vision_start_token_id,
        "vision_end_token_id": c.vision_end_token_id,
        "eos_token_id": c.eos_token_ids,
        "vision_config": {
            "depth": v.depth,
            "hidden_size": v.hidden_size,
            "intermediate_size": v.intermediate_size,
            "num_heads": v.num_heads,
            "in_channels": v.in_channels,
            "out_hidden_size": v.out_hidden_size,
            "patch_size": v.patch_size,
            "spatial_merge_size": v.spatial_merge_size,
            "temporal_patch_size": v.temporal_patch_size,
            "window_size": v.window_size,
            "fullatt_block_indexes": v.fullatt_block_indexes,
            "hidden_act": "silu"
        }
    })
}

fn preprocessor_json(p: &ImageProcessor) -> serde_json::Value {
    json!({
        "image_processor_type": "Qwen2VLImageProcessor",
        "min_pixels": p.min_pixels,
        "max_pixels": p.max_pixels,
        "patch_size": p.patch_size,
        "temporal_patch_size": p.temporal_patch_size,
        "merge_size": p.merge_size,
        "image_mean": p.mean,
        "image_std": p.std,
        "rescale_factor": p.rescale_factor,
        "do_rescale": true,
        "do_normalize": true
    })
}

/// A [`VarMap`] whose new variables are drawn from a counter RNG keyed by `(seed, name)` with the
/// distribution each layer asks for (candle's CPU RNG cannot be seeded), so that a fresh policy is the same
/// on every run and every rank.
///
/// With `freeze`, the LLM's own weights are handed out detached ([`frozen_by_lora`]): the same storage as
/// the variable, so loading and [`Var::set`] reach the model, but untracked, so no gradient is computed.
struct SeededVarMap {
    varmap: VarMap,
    seed: u64,
    freeze: bool,
}

impl SeededVarMap {
    fn hand_out(&self, name: &str, var: &Var) -> Tensor {
        if self.freeze && frozen_by_lora(name) {
            var.as_tensor().detach()
        } else {
            var.as_tensor().clone()
        }
    }
}

/// FNV-1a: a stable hash of a variable's name.
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

fn seeded_init(shape: &Shape, init: Init, rng: &mut CounterRng) -> Vec<f32> {
    let n = shape.elem_count();
    let uniform = |lo: f64, up: f64, rng: &mut CounterRng| -> Vec<f32> {
        (0..n).map(|_| (lo + (up - lo) * rng.uniform()) as f32).collect()
    };
    let normal = |mean: f64, std: f64, rng: &mut CounterRng| -> Vec<f32> {
        rng.normals(n)
            .into_iter()
            .map(|x| (mean + std * x as f64) as f32)
            .collect()
    };
    match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => uniform(lo, up, rng),
        Init::Randn { mean, stdev } => normal(mean, stdev, rng),
        Init::Kaiming {
            dist,
            fan,
            non_linearity,
        } => {
            // As candle's `Init::var`: std = gain / sqrt(fan).
            let std = non_linearity.gain() / (fan.for_shape(shape) as f64).sqrt();
            match dist {
                candle_nn::init::NormalOrUniform::Uniform => {
                    let bound = 3f64.sqrt() * std;
                    uniform(-bound, bound, rng)
                }
                candle_nn::init::NormalOrUniform::Normal => normal(0.0, std, rng),
            }
        }
    }
}

impl SimpleBackend for SeededVarMap {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let mut vars = self
            .varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("VarMap lock poisoned".into()))?;
        if let Some(v) = vars.get(name) {
            if v.shape() != &s {
                candle_core::bail!("variable {name}: shape {:?}, asked for {:?}", v.shape(), s);
            }
            return Ok(self.hand_out(name, v));
        }
        let mut rng = CounterRng::from_seed(self.seed ^ name_hash(name));
        let values = seeded_init(&s, h, &mut rng);
        let var = Var::from_tensor(&Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?)?;
        vars.insert(name.to_string(), var.clone());
        Ok(self.hand_out(name, &var))
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("variable {name} needs a shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap.data().lock().is_ok_and(|v| v.contains_key(name))
    }
}

/// What a bundle is built from besides its weights.
struct Parts {
    cfg: PolicyConfig,
    vlm_config: Qwen25VlConfig,
    chat: ChatTokenizer,
    chat_template: String,
    processor: ImageProcessor,
}

impl PolicyBundle {
    fn build(parts: Parts, lora: Option<LoraConfig>, seed: u64, device: &Device) -> Result<Self> {
        let Parts {
            cfg,
            vlm_config,
            chat,
            chat_template,
            processor,
        } = parts;
        let varmap = VarMap::new();
        let backend = SeededVarMap {
            varmap: varmap.clone(),
            seed,
            freeze: lora.is_some(),
        };
        let vb = VarBuilder::from_backend(Box::new(backend), DType::F32, device.clone());
        let mut policy = BridgePolicy::new(vb.clone(), &vlm_config, NameLayout::Flat, cfg, chat, processor)?;
        if let Some(lora) = &lora {
            policy
                .vlm
                .text
                .attach_lora(vb.pp(NameLayout::Flat.text_prefix()), lora)?;
        }
        Ok(PolicyBundle {
            policy,
            varmap,
            vlm_config,
            chat_template,
            lora,
        })
    }

    /// Whether the variable `name` trains: every one without LoRA; with LoRA all but the LLM's own
    /// weights (see the module doc).
    pub fn is_trainable(&self, name: &str) -> bool {
        self.lora.is_none() || !frozen_by_lora(name)
    }

    /// A fresh policy of a preset: random weights, or the VLM's weights, tokenizer, template and image
    /// processor from a Hugging Face Qwen2.5-VL folder (the expert stays random).
    pub fn init(preset: &str, vlm_folder: Option<&Path>, device: &Device) -> Result<Self> {
        Self::init_seeded(preset, vlm_folder, 0, device)
    }

    /// [`PolicyBundle::init`] with the random weights drawn from `seed` (the same on every run).
    pub fn init_seeded(preset: &str, vlm_folder: Option<&Path>, seed: u64, device: &Device) -> Result<Self> {
        Self::init_config(preset_config(preset)?, vlm_folder, seed, device)
    }

    /// [`PolicyBundle::init_seeded`] from a preset's configuration changed by the caller (a recipe's
    /// horizon-independent switches, such as the state input, which adds weights).
    pub fn init_config(
        cfg: PolicyConfig,
        vlm_folder: Option<&Path>,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        Self::init_lora(cfg, vlm_folder, None, seed, device)
    }

    /// [`PolicyBundle::init_config`] with LoRA adapters on the LLM (fresh: the outputs are the base's).
    pub fn init_lora(
        cfg: PolicyConfig,
        vlm_folder: Option<&Path>,
        lora: Option<LoraConfig>,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        let preset = cfg.preset.clone();
        let preset = preset.as_str();
        let Some(folder) = vlm_folder else {
            let vlm = Qwen25VlConfig::preset(preset).unwrap_or_else(Qwen25VlConfig::tiny);
            let chat = small_chat_tokenizer(&vlm)?;
            let parts = Parts {
                cfg,
                vlm_config: vlm,
                chat,
                chat_template: SMALL_CHAT_TEMPLATE.into(),
                processor: ImageProcessor::default(),
            };
            return Self::build(parts, lora, seed, device);
        };
        let vlm = Qwen25VlConfig::from_file(&folder.join("config.json"))?;
        let chat = ChatTokenizer::from_folder(folder)?;
        let (template, _) = find_template(folder)?;
        let pre = folder.join("preprocessor_config.json");
        let processor = if pre.exists() {
            ImageProcessor::from_file(&pre)?
        } else {
            ImageProcessor::default()
        };
        let parts = Parts {
            cfg,
            vlm_config: vlm,
            chat,
            chat_template: template,
            processor,
        };
        let bundle = Self::build(parts, lora, seed, device)?;
        bundle.load_vlm_weights(folder)?;
        Ok(bundle)
    }

    /// Copies every VLM tensor from a Hugging Face folder (flat or nested names, one or many shards).
    fn load_vlm_weights(&self, folder: &Path) -> Result<()> {
        let files = weight_files(folder)?;
        // SAFETY: memory-mapping a file the user pointed at; it is only read.
        let st = unsafe { candle_core::safetensors::MmapedSafetensors::multi(&files)? };
        let nested = st
            .tensors()
            .iter()
            .any(|(n, _)| n.starts_with("model.language_model.") || n.starts_with("model.visual."));
        // The policy's names are the hub's flat ones; a nested folder stores the same tensors elsewhere.
        self.copy_weights(&st, folder, |name| {
            if name.starts_with("action.") || is_adapter_name(name) {
                None
            } else if nested && name.starts_with("visual.") {
                Some(format!("model.{name}"))
            } else if nested && name.starts_with("model.") {
                Some(name.replacen("model.", "model.language_model.", 1))
            } else {
                Some(name.to_string())
            }
        })
    }

    /// Sets every variable from the tensor `file_name(var)` names in `st` (None: leave the variable
    /// alone); a missing tensor or a wrong shape is an error naming it and `folder`.
    fn copy_weights(
        &self,
        st: &candle_core::safetensors::MmapedSafetensors,
        folder: &Path,
        file_name: impl Fn(&str) -> Option<String>,
    ) -> Result<()> {
        let stored: std::collections::HashSet<String> = st.tensors().into_iter().map(|(n, _)| n).collect();
        let vars = self
            .varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("VarMap lock poisoned".into()))?;
        for (name, var) in vars.iter() {
            let Some(file_name) = file_name(name) else {
                continue;
            };
            if !stored.contains(&file_name) {
                return Err(ModelError::MissingWeight {
                    name: file_name,
                    folder: folder.to_path_buf(),
                });
            }
            let t = st.load(&file_name, var.device())?.to_dtype(DType::F32)?;
            if t.dims() != var.dims() {
                return Err(ModelError::WeightShape {
                    folder: folder.to_path_buf(),
                    name: file_name,
                    expected: var.dims().to_vec(),
                    got: t.dims().to_vec(),
                });
            }
            var.set(&t)?;
        }
        Ok(())
    }

    /// Writes the checkpoint files into `dir` (which must exist); `norm_stats` is the JSON text of
    /// `norm_stats.json`, when there is one.
    pub fn save(&self, dir: &Path, norm_stats: Option<&str>) -> Result<()> {
        let p = &self.policy;
        write_json(
            &dir.join("policy.json"),
            &serde_json::to_value(&p.cfg).unwrap_or_default(),
        )?;
        write_json(&dir.join("config.json"), &vlm_config_json(&self.vlm_config))?;
        write_json(
            &dir.join("preprocessor_config.json"),
            &preprocessor_json(&p.processor),
        )?;
        write_json(
            &dir.join("tokenizer_config.json"),
            &json!({"chat_template": self.chat_template}),
        )?;
        let tok_path = dir.join("tokenizer.json");
        let tok = p
            .chat
            .tokenizer()
            .to_string(false)
            .map_err(|e| ModelError::Tokenizer {
                path: tok_path.clone(),
                reason: e.to_string(),
            })?;
        std::fs::write(&tok_path, tok).map_err(|e| io(&tok_path, e))?;
        if let Some(lora) = &self.lora {
            write_json(
                &dir.join(LORA_FILE),
                &serde_json::to_value(lora).unwrap_or_default(),
            )?;
        }
        if let Some(stats) = norm_stats {
            let path = dir.join("norm_stats.json");
            std::fs::write(&path, stats).map_err(|e| io(&path, e))?;
        }
        let tensors: HashMap<String, Tensor> = {
            let vars = self
                .varmap
                .data()
                .lock()
                .map_err(|_| candle_core::Error::Msg("VarMap lock poisoned".into()))?;
            vars.iter()
                .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
                .collect()
        };
        candle_core::safetensors::save(&tensors, dir.join("model.safetensors"))?;
        Ok(())
    }

    /// Rebuilds a policy from a checkpoint folder, with the adapters its `lora.json` names; every tensor
    /// must be present with its shape.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let lora = read_lora(dir)?;
        Self::load_lora(dir, lora, 0, device)
    }

    /// [`PolicyBundle::load`] with the adapters `lora` asks for: the folder's own (as [`PolicyBundle::load`]),
    /// or fresh ones drawn from `seed` on a folder without adapters (LoRA fine-tuning of a fully trained
    /// policy). A folder whose adapters differ from `lora` (or that has adapters when `lora` is None) is an
    /// error naming its `lora.json`: its adapters cannot be dropped or reshaped silently.
    pub fn load_lora(dir: &Path, lora: Option<LoraConfig>, seed: u64, device: &Device) -> Result<Self> {
        let (cfg, vlm, chat, processor) = read_folder(dir)?;
        let own = read_lora(dir)?;
        if own.is_some() && own != lora {
            return Err(ModelError::InvalidConfig {
                path: dir.join(LORA_FILE),
                field: "lora".into(),
                reason: format!("the checkpoint's adapters {own:?} differ from the ones asked for, {lora:?}"),
            });
        }
        let (template, _) = find_template(dir)?;
        let parts = Parts {
            cfg,
            vlm_config: vlm,
            chat,
            chat_template: template,
            processor,
        };
        let fresh_adapters = own.is_none();
        let bundle = Self::build(parts, lora, seed, device)?;
        let weights = dir.join("model.safetensors");
        // SAFETY: as above, a read-only map of the checkpoint's own file.
        let st = unsafe { candle_core::safetensors::MmapedSafetensors::new(&weights)? };
        bundle.copy_weights(&st, dir, |name| {
            (!(fresh_adapters && is_adapter_name(name))).then(|| name.to_string())
        })?;
        Ok(bundle)
    }
}
