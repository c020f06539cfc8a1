//! Loading a Hugging Face Qwen2.5-VL folder: `config.json` (flat or nested), safetensors weights
//! (one file or shards listed in `model.safetensors.index.json`, memory-mapped) under either name
//! layout, `preprocessor_config.json`, `tokenizer.json` and the chat template.
//!
//! Weights go through a checking backend: a missing name or a wrong shape stops the load with an
//! error naming the weight, and weights the model never asked for are reported as unused (an
//! error too, except a tied checkpoint's redundant `lm_head.weight` and stale rotary buffers).

use std::collections::{BTreeSet, HashSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use candle_core::safetensors::MmapedSafetensors;
use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{VarBuilder, VarMap};

use super::chat::ChatTokenizer;
use super::config::Qwen25VlConfig;
use super::model::{NameLayout, Qwen25Vl};
use super::processor::ImageProcessor;
use crate::error::{ModelError, Result};

/// The safetensors files of a folder: the index's shards, else `model.safetensors`, else every
/// `*.safetensors` in name order.
pub fn weight_files(folder: &Path) -> Result<Vec<PathBuf>> {
    let index = folder.join("model.safetensors.index.json");
    if index.exists() {
        let text = std::fs::read_to_string(&index).map_err(|error| ModelError::Io {
            path: index.clone(),
            error,
        })?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|error| ModelError::Json {
            path: index.clone(),
            error,
        })?;
        let map =
            v.get("weight_map")
                .and_then(|m| m.as_object())
                .ok_or_else(|| ModelError::InvalidConfig {
                    path: index.clone(),
                    field: "weight_map".into(),
                    reason: "missing or not an object".into(),
                })?;
        let files: BTreeSet<&str> = map.values().filter_map(|f| f.as_str()).collect();
        return Ok(files.into_iter().map(|f| folder.join(f)).collect());
    }
    let single = folder.join("model.safetensors");
    if single.exists() {
        return Ok(vec![single]);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(folder)
        .map_err(|error| ModelError::Io {
            path: folder.to_path_buf(),
            error,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(ModelError::NoWeights {
            folder: folder.to_path_buf(),
        });
    }
    Ok(files)
}

struct Inner {
    st: MmapedSafetensors,
    folder: PathBuf,
    used: Mutex<HashSet<String>>,
    problem: Mutex<Option<ModelError>>,
}

/// A `VarBuilder` backend over memory-mapped shards that records what was asked for and why a
/// request failed, so the loader can report it as a typed error.
#[derive(Clone)]
struct CheckedBackend(Arc<Inner>);

impl CheckedBackend {
    fn fail(&self, e: ModelError) -> candle_core::Error {
        let msg = e.to_string();
        if let Ok(mut p) = self.0.problem.lock()
            && p.is_none()
        {
            *p = Some(e);
        }
        candle_core::Error::Msg(msg)
    }
}

impl SimpleBackend for CheckedBackend {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let view = match self.0.st.get(name) {
            Ok(v) => v,
            Err(_) => {
                return Err(self.fail(ModelError::MissingWeight {
                    folder: self.0.folder.clone(),
                    name: name.into(),
                }));
            }
        };
        if view.shape() != s.dims() {
            return Err(self.fail(ModelError::WeightShape {
                folder: self.0.folder.clone(),
                name: name.into(),
                expected: s.dims().to_vec(),
                got: view.shape().to_vec(),
            }));
        }
        if let Ok(mut u) = self.0.used.lock() {
            u.insert(name.to_string());
        }
        self.0.st.load(name, dev)?.to_dtype(dtype)
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        if let Ok(mut u) = self.0.used.lock() {
            u.insert(name.to_string());
        }
        self.0.st.load(name, dev)?.to_dtype(dtype)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.0.st.get(name).is_ok()
    }
}

/// Builds the model from a folder's `config.json` and safetensors; returns the layout found.
pub fn load_model(folder: &Path, device: &Device, dtype: DType) -> Result<(Qwen25Vl, NameLayout)> {
    let config = Qwen25VlConfig::from_file(&folder.join("config.json"))?;
    load_model_with_config(folder, &config, device, dtype)
}

/// As [`load_model`] with a config already read.
pub fn load_model_with_config(
    folder: &Path,
    config: &Qwen25VlConfig,
    device: &Device,
    dtype: DType,
) -> Result<(Qwen25Vl, NameLayout)> {
    let files = weight_files(folder)?;
    for f in &files {
        if !f.exists() {
            return Err(ModelError::Io {
                path: f.clone(),
                error: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "shard listed in the index is missing",
                ),
            });
        }
    }
    // SAFETY: the files are memory-mapped read-only; like every safetensors reader we assume
    // nobody truncates them while the model is alive.
    let st = unsafe { MmapedSafetensors::multi(&files) }.map_err(|e| ModelError::InvalidConfig {
        path: folder.to_path_buf(),
        field: "safetensors".into(),
        reason: e.to_string(),
    })?;
    let names: Vec<String> = st.tensors().into_iter().map(|(n, _)| n).collect();
    let layout = if names
        .iter()
        .any(|n| n.starts_with("model.language_model.") || n.starts_with("model.visual."))
    {
        NameLayout::Nested
    } else {
        NameLayout::Flat
    };
    let inner = Arc::new(Inner {
        st,
        folder: folder.to_path_buf(),
        used: Mutex::new(HashSet::new()),
        problem: Mutex::new(None),
    });
    let backend = CheckedBackend(inner.clone());
    let vb = VarBuilder::from_backend(Box::new(backend), dtype, device.clone());
    let model = match Qwen25Vl::new(vb, config, layout) {
        Ok(m) => m,
        Err(e) => {
            let recorded = inner.problem.lock().ok().and_then(|mut p| p.take());
            return Err(recorded.unwrap_or(ModelError::Candle(e)));
        }
    };
    let used = inner.used.lock().map(|u| u.clone()).unwrap_or_default();
    let mut unused: Vec<String> = names
        .into_iter()
        .filter(|n| !used.contains(n))
        .filter(|n| !(config.text.tie_word_embeddings && n == "lm_head.weight"))
        .filter(|n| !n.ends_with("rotary_emb.inv_freq"))
        .collect();
    if !unused.is_empty() {
        unused.sort();
        return Err(ModelError::UnusedWeights {
            folder: folder.to_path_buf(),
            names: unused,
        });
    }
    Ok((model, layout))
}

/// Builds the model on fresh variables of `varmap` (so every weight is trainable) and copies the
/// folder's weights into them; the variable names are the checkpoint's own (either layout).
/// This is how a policy starts from a pre-trained VLM: gradients then flow into every weight.
pub fn load_trainable(folder: &Path, varmap: &VarMap, device: &Device) -> Result<(Qwen25Vl, NameLayout)> {
    let config = Qwen25VlConfig::from_file(&folder.join("config.json"))?;
    // Check names and shapes (and find the layout) with the checking backend first.
    let (_, layout) = load_model_with_config(folder, &config, device, DType::F32)?;
    let model = Qwen25Vl::new(
        VarBuilder::from_varmap(varmap, DType::F32, device),
        &config,
        layout,
    )?;
    let files = weight_files(folder)?;
    // SAFETY: as in `load_model_with_config`.
    let st = unsafe { MmapedSafetensors::multi(&files) }.map_err(|e| ModelError::InvalidConfig {
        path: folder.to_path_buf(),
        field: "safetensors".into(),
        reason: e.to_string(),
    })?;
    let data = varmap.data().lock().map_err(|_| ModelError::InvalidConfig {
        path: folder.to_path_buf(),
        field: "varmap".into(),
        reason: "poisoned lock".into(),
    })?;
    for (name, var) in data.iter() {
        let t = st
            .load(name, device)
            .map_err(|_| ModelError::MissingWeight {
                folder: folder.to_path_buf(),
                name: name.clone(),
            })?
            .to_dtype(var.dtype())?;
        if t.dims() != var.dims() {
            return Err(ModelError::WeightShape {
                folder: folder.to_path_buf(),
                name: name.clone(),
                expected: var.dims().to_vec(),
                got: t.dims().to_vec(),
            });
        }
        var.set(&t)?;
    }
    Ok((model, layout))
}

/// Everything `vlm generate` needs from a folder.
#[derive(Debug)]
pub struct VlmBundle {
    pub model: Qwen25Vl,
    pub processor: ImageProcessor,
    pub tokenizer: ChatTokenizer,
    pub layout: NameLayout,
    /// Generation stops at these: `generation_config.json`'s `eos_token_id`, else the config's.
    pub eos_token_ids: Vec<u32>,
}

/// Loads a whole Hugging Face Qwen2.5-VL folder in f32.
pub fn load_folder(folder: &Path, device: &Device) -> Result<VlmBundle> {
    let config = Qwen25VlConfig::from_file(&folder.join("config.json"))?;
    let (model, layout) = load_model_with_config(folder, &config, device, DType::F32)?;
    let pre = folder.join("preprocessor_config.json");
    let processor = if pre.exists() {
        ImageProcessor::from_file(&pre)?
    } else {
        ImageProcessor::default()
    };
    if processor.patch_size != config.vision.patch_size
        || processor.merge_size != config.vision.spatial_merge_size
    {
        return Err(ModelError::InvalidConfig {
            path: pre,
            field: "patch_size/merge_size".into(),
            reason: format!(
                "{}/{} disagree with config.json's vision_config {}/{}",
                processor.patch_size,
                processor.merge_size,
                config.vision.patch_size,
                config.vision.spatial_merge_size
            ),
        });
    }
    let tokenizer = ChatTokenizer::from_folder(folder)?;
    let mut eos = Vec::new();
    let gen_cfg = folder.join("generation_config.json");
    if gen_cfg.exists() {
        let text = std::fs::read_to_string(&gen_cfg).map_err(|error| ModelError::Io {
            path: gen_cfg.clone(),
            error,
        })?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|error| ModelError::Json {
            path: gen_cfg.clone(),
            error,
        })?;
        match v.get("eos_token_id") {
            Some(serde_json::Value::Number(n)) => eos.extend(n.as_u64().map(|x| x as u32)),
            Some(serde_json::Value::Array(a)) => {
                eos.extend(a.iter().filter_map(|x| x.as_u64()).map(|x| x as u32))
            }
            _ => {}
        }
    }
    if eos.is_empty() {
        eos = config.eos_token_ids.clone();
    }
    Ok(VlmBundle {
        model,
        processor,
        tokenizer,
        layout,
        eos_token_ids: eos,
    })
}

/// Downloads a model folder from the Hugging Face hub (feature `hub`) and returns its local path.
#[cfg(feature = "hub")]
pub fn download(repo: &str) -> Result<PathBuf> {
    let api = hf_hub::api::sync::Api::new().map_err(|e| ModelError::InvalidConfig {
        path: repo.into(),
        field: "hub".into(),
        reason: e.to_string(),
    })?;
    let repo_api = api.model(repo.to_string());
    let hub_err = |e: hf_hub::api::sync::ApiError| ModelError::InvalidConfig {
        path: repo.into(),
        field: "hub".into(),
        reason: e.to_string(),
    };
    let config = repo_api.get("config.json").map_err(hub_err)?;
    for f in [
        "tokenizer.json",
        "tokenizer_config.json",
        "preprocessor_config.json",
        "generation_config.json",
    ] {
        let _ = repo_api.get(f);
    }
    let _ = repo_api.get("chat_template.json");
    match repo_api.get("model.safetensors.index.json") {
        Ok(index) => {
            let folder = index.parent().map(Path::to_path_buf).unwrap_or_default();
            for f in weight_files(&folder)? {
                if let Some(name) = f.file_name().and_then(|n| n.to_str()) {
                    repo_api.get(name).map_err(hub_err)?;
                }
            }
        }
        Err(_) => {
            repo_api.get("model.safetensors").map_err(hub_err)?;
        }
    }
    Ok(config.parent().map(Path::to_path_buf).unwrap_or_default())
}
