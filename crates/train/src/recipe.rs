//! Training recipes (SPEC §6): one TOML file per stage, every field overridable with `--set key=value`.
//!
//! A recipe may name a `base` recipe whose fields it inherits (tables merge key by key, anything else is
//! replaced), so that the paper's ablations are a few lines on top of a stage. Paths written in a file are
//! relative to that file; paths given with `--set` are relative to the working directory.
//!
//! ```
//! use bridgevla_train::recipe::TrainRecipe;
//! let dir = tempfile::tempdir()?;
//! std::fs::write(dir.path().join("stage2.toml"), r#"
//!     preset = "tiny"
//!     out = "runs/stage2"
//!     steps = 100
//!     batch_size = 8
//!     supervise = ["wrist3d", "eef6d", "gripper"]
//!     [binding]
//!     [[data]]
//!     path = "data/robot"
//! "#)?;
//! std::fs::write(dir.path().join("no_binding.toml"), r#"
//!     base = "stage2.toml"
//!     out = "runs/no_binding"
//!     binding = { predict = 1.0, include = 0.0, substitute = 0.0 }
//! "#)?;
//! let r = TrainRecipe::load(&dir.path().join("no_binding.toml"), &["steps=10".into()])?;
//! assert_eq!((r.steps, r.batch_size), (10, 8));
//! assert_eq!(r.binding.unwrap().include, 0.0);
//! assert_eq!(r.out, dir.path().join("runs/no_binding"));
//! assert_eq!(r.data[0].path, dir.path().join("data/robot"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::{Path, PathBuf};

use bridgevla_actions::{ComponentSet, HumanActions, Normalization};
use bridgevla_data::augment::Augment;
use bridgevla_data::recipe::DataEntry;
use bridgevla_model::layers::{LoraConfig, LoraTarget};
use bridgevla_model::policy::SuffixAttention;
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::error::{Result, TrainError};
use crate::optim::AdamWConfig;
use crate::overrides::apply_overrides;
use crate::targets::Binding;

/// Where the weights of a run come from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Init {
    /// A previous stage: its run folder (the newest checkpoint in it) or one checkpoint folder.
    pub checkpoint: Option<PathBuf>,
    /// A Hugging Face Qwen2.5-VL folder for the VLM (the expert starts random).
    pub vlm: Option<PathBuf>,
}

/// Optimizer and schedule (openpi's defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimRecipe {
    #[serde(default = "d_lr")]
    pub lr: f64,
    #[serde(default = "d_warmup")]
    pub warmup_steps: u64,
    /// The step the cosine reaches `end_lr`; default: the run's `steps`.
    #[serde(default)]
    pub decay_steps: Option<u64>,
    #[serde(default = "d_end_lr")]
    pub end_lr: f64,
    /// Global gradient-norm clip (None: no clipping).
    #[serde(default = "d_clip")]
    pub clip: Option<f64>,
    /// EMA decay of the weights (None: no EMA). With EMA the checkpoint's `model.safetensors` holds the EMA
    /// weights (what is deployed) and `params.safetensors` the raw ones (what training resumes from).
    #[serde(default)]
    pub ema: Option<f64>,
    #[serde(default = "d_beta1")]
    pub beta1: f64,
    #[serde(default = "d_beta2")]
    pub beta2: f64,
    #[serde(default = "d_eps")]
    pub eps: f64,
    #[serde(default = "d_decay")]
    pub weight_decay: f64,
    /// ZeRO-1: each data-parallel rank keeps AdamW's moments for its own share of the parameters only
    /// (8 bytes per parameter over the ranks instead of on each), and the updated weights are exchanged
    /// after every step. The checkpoint is the same as without it.
    #[serde(default)]
    pub shard_state: bool,
}

fn d_beta1() -> f64 {
    AdamWConfig::default().beta1
}
fn d_beta2() -> f64 {
    AdamWConfig::default().beta2
}
fn d_eps() -> f64 {
    AdamWConfig::default().eps
}
fn d_decay() -> f64 {
    AdamWConfig::default().weight_decay
}

impl OptimRecipe {
    pub fn adamw(&self) -> AdamWConfig {
        AdamWConfig {
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            weight_decay: self.weight_decay,
        }
    }
}

fn d_lr() -> f64 {
    2.5e-5
}
fn d_warmup() -> u64 {
    1000
}
fn d_end_lr() -> f64 {
    2.5e-6
}
fn d_clip() -> Option<f64> {
    Some(1.0)
}

impl Default for OptimRecipe {
    fn default() -> Self {
        OptimRecipe {
            lr: d_lr(),
            warmup_steps: d_warmup(),
            decay_steps: None,
            end_lr: d_end_lr(),
            clip: d_clip(),
            ema: None,
            beta1: d_beta1(),
            beta2: d_beta2(),
            eps: d_eps(),
            weight_decay: d_decay(),
            shard_state: false,
        }
    }
}

/// What the forward and backward products run in. The variables, the optimizer state and the checkpoints
/// are f32 either way.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    /// bf16 autocast with f32 master weights (GPUs; on a CPU it is slower than f32).
    Bf16,
}

impl std::str::FromStr for Precision {
    type Err = String;

    /// The recipe's spellings, for command-line flags.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" => Ok(Precision::F32),
            "bf16" => Ok(Precision::Bf16),
            other => Err(format!("{other:?} is not a precision (f32 or bf16)")),
        }
    }
}

impl Precision {
    /// The autocast dtype of the products (None: full f32).
    pub fn compute_dtype(self) -> Option<candle_core::DType> {
        match self {
            Precision::F32 => None,
            Precision::Bf16 => Some(candle_core::DType::BF16),
        }
    }
}

/// Checkpointing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointRecipe {
    /// Steps between checkpoints (the last step is always saved).
    #[serde(default = "d_every")]
    pub every: u64,
    #[serde(default = "d_keep")]
    pub keep_last: usize,
}

fn d_every() -> u64 {
    1000
}
fn d_keep() -> usize {
    2
}

impl Default for CheckpointRecipe {
    fn default() -> Self {
        CheckpointRecipe {
            every: d_every(),
            keep_last: d_keep(),
        }
    }
}

/// LoRA fine-tuning (`[lora] rank = 16, alpha = 16, targets = [...]`, openpi's `gemma_2b_lora`): rank-r
/// adapters on the LLM's linear layers, whose own weights (and embeddings and norms) stay frozen; the
/// vision tower and the action expert train in full, as under openpi's freeze filter. Absent: no LoRA.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoraRecipe {
    #[serde(default = "d_lora_rank")]
    pub rank: usize,
    /// The update is scaled by `alpha / rank`.
    #[serde(default = "d_lora_alpha")]
    pub alpha: f64,
    /// The adapted layers of every decoder layer: `q_proj`, `k_proj`, `v_proj`, `o_proj`, `gate_proj`,
    /// `up_proj`, `down_proj` (default: all seven).
    #[serde(default = "d_lora_targets")]
    pub targets: Vec<String>,
}

fn d_lora_rank() -> usize {
    16
}
fn d_lora_alpha() -> f64 {
    16.0
}
fn d_lora_targets() -> Vec<String> {
    LoraTarget::ALL.iter().map(|t| t.name().to_string()).collect()
}

impl Default for LoraRecipe {
    fn default() -> Self {
        LoraRecipe {
            rank: d_lora_rank(),
            alpha: d_lora_alpha(),
            targets: d_lora_targets(),
        }
    }
}

impl LoraRecipe {
    /// The model's adapter settings, or an error naming the bad `lora.*` key.
    pub fn into_runtime(&self) -> std::result::Result<LoraConfig, String> {
        if self.rank == 0 {
            return Err("lora.rank must be at least 1, got 0".into());
        }
        if !(self.alpha.is_finite() && self.alpha > 0.0) {
            return Err(format!("lora.alpha must be positive, got {}", self.alpha));
        }
        if self.targets.is_empty() {
            return Err("lora.targets names no layer".into());
        }
        let mut targets = Vec::with_capacity(self.targets.len());
        for name in &self.targets {
            let t = LoraTarget::parse(name).ok_or_else(|| {
                format!(
                    "lora.targets: unknown layer {name:?} (expected any of {})",
                    d_lora_targets().join(", ")
                )
            })?;
            if targets.contains(&t) {
                return Err(format!("lora.targets names {name:?} twice"));
            }
            targets.push(t);
        }
        Ok(LoraConfig {
            rank: self.rank,
            alpha: self.alpha,
            targets,
        })
    }
}

/// A vision-language dataset of the mixture (LLaVA-style JSON/JSONL).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VlEntry {
    pub path: PathBuf,
    /// Folder the records' image paths are relative to (default: the file's folder).
    #[serde(default)]
    pub image_root: Option<PathBuf>,
    #[serde(default = "one")]
    pub weight: f64,
}

fn one() -> f64 {
    1.0
}
fn d_preset() -> String {
    "sim-s".into()
}
fn d_name() -> String {
    "run".into()
}
fn d_repeat() -> usize {
    4
}
fn d_hz() -> f64 {
    15.0
}
fn d_log() -> u64 {
    10
}
fn d_nonfinite() -> u64 {
    10
}
fn d_workers() -> usize {
    1
}
fn all() -> ComponentSet {
    ComponentSet::ALL
}

/// One training run (a stage of the paper's recipe or an ablation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainRecipe {
    #[serde(default = "d_name")]
    pub name: String,
    /// The paper's stage this run is (`I`, `II`, `III`), for reports.
    #[serde(default)]
    pub stage: Option<String>,
    #[serde(default = "d_preset")]
    pub preset: String,
    /// The run folder: checkpoints, `metrics.jsonl`, plots, the resolved recipe.
    pub out: PathBuf,
    #[serde(default)]
    pub init: Init,
    #[serde(default)]
    pub seed: u64,
    pub steps: u64,
    /// Action samples per optimizer step over all ranks (the global batch).
    pub batch_size: usize,
    /// Action samples per forward pass on one rank; the rest is gradient accumulation (default: all).
    #[serde(default)]
    pub micro_batch: Option<usize>,
    /// Noise/time/target draws per prefix (paper: 4).
    #[serde(default = "d_repeat")]
    pub kv_repeat: usize,
    #[serde(default = "d_hz")]
    pub action_hz: f64,
    /// Steps per chunk (default: the preset's).
    #[serde(default)]
    pub horizon: Option<usize>,
    /// Side of the square views of a fresh policy (default: the preset's; a multiple of the vision tower's
    /// patch × merge, 28). A chain must agree with its init checkpoint.
    #[serde(default)]
    pub image_size: Option<usize>,
    /// The stage's supervised components.
    #[serde(default = "all")]
    pub supervise: ComponentSet,
    /// Binding target sets for robot samples (absent: none, robot samples train all they supervise).
    #[serde(default)]
    pub binding: Option<Binding>,
    /// Bridging (the paper) or the 6-DoF human baseline (Table 3).
    #[serde(default)]
    pub human_actions: HumanActions,
    #[serde(default)]
    pub suffix_attention: Option<SuffixAttention>,
    /// Whether the policy takes the proprioceptive state (an ablation; the paper's model has none). Set
    /// for a fresh policy; a chain must agree with its init checkpoint. Absent: the init's, else off.
    #[serde(default)]
    pub state_input: Option<bool>,
    /// `norm_stats.json` for the whole chain; default: the init checkpoint's, else computed from `data`.
    #[serde(default)]
    pub norm_stats: Option<PathBuf>,
    /// `pooled` or `per_step` statistics (SPEC §3); absent: whatever the statistics file says (a chain
    /// keeps its first stage's choice).
    #[serde(default)]
    pub normalization: Option<Normalization>,
    #[serde(default)]
    pub optim: OptimRecipe,
    #[serde(default)]
    pub precision: Precision,
    #[serde(default)]
    pub lora: Option<LoraRecipe>,
    #[serde(default)]
    pub checkpoint: CheckpointRecipe,
    #[serde(default = "d_log")]
    pub log_every: u64,
    /// Steps with a non-finite loss or gradient that are skipped before the run stops.
    #[serde(default = "d_nonfinite")]
    pub max_nonfinite: u64,
    /// Loader threads (SPEC §10: one on CPU).
    #[serde(default = "d_workers")]
    pub workers: usize,
    #[serde(default)]
    pub data: Vec<DataEntry>,
    #[serde(default)]
    pub vl: Vec<VlEntry>,
    /// VL samples per optimizer step over all ranks (next-token loss).
    #[serde(default)]
    pub vl_batch_size: usize,
    /// Loss weight of a VL sample (an action sample weighs 1).
    #[serde(default = "one")]
    pub vl_weight: f64,
    /// A control, not a method: pair every sample's views with another sample's actions (the learning
    /// test's broken variant, which must not fit).
    #[serde(default)]
    pub shuffle_targets: bool,
    /// Training-time image augmentation (`[augment] shift = 4, brightness = 0.1, contrast = 0.1`).
    #[serde(default)]
    pub augment: Augment,
}

fn toml_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Recipe {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Reads a recipe table, merging its `base` chain, with file paths resolved against each file's folder.
fn read_table(path: &Path, depth: usize) -> Result<Table> {
    if depth > 8 {
        return Err(toml_err(path, "`base` recipes nest more than 8 deep (a cycle?)"));
    }
    let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
    let mut table: Table = toml::from_str(&text).map_err(|e| toml_err(path, e))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    resolve_paths(&mut table, dir);
    match table.remove("base") {
        Some(Value::String(base)) => {
            let mut merged = read_table(&dir.join(base), depth + 1)?;
            merge(&mut merged, table);
            Ok(merged)
        }
        Some(other) => Err(toml_err(path, format!("`base` must be a file name, got {other}"))),
        None => Ok(table),
    }
}

/// Tables merge key by key; any other value (arrays included) replaces the base's.
fn merge(base: &mut Table, over: Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(Value::Table(b)), Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn resolve(v: &mut Value, dir: &Path) {
    // An empty path is kept: it clears a base recipe's value (`checkpoint = ""`: start from the VLM).
    if let Value::String(s) = v
        && !s.is_empty()
        && Path::new(s.as_str()).is_relative()
    {
        *s = dir.join(&*s).to_string_lossy().into_owned();
    }
}

fn resolve_paths(t: &mut Table, dir: &Path) {
    for key in ["out", "norm_stats"] {
        if let Some(v) = t.get_mut(key) {
            resolve(v, dir);
        }
    }
    if let Some(Value::Table(init)) = t.get_mut("init") {
        for key in ["checkpoint", "vlm"] {
            if let Some(v) = init.get_mut(key) {
                resolve(v, dir);
            }
        }
    }
    for (list, keys) in [("data", &["path", "mapping"]), ("vl", &["path", "image_root"])] {
        if let Some(Value::Array(entries)) = t.get_mut(list) {
            for e in entries.iter_mut().filter_map(Value::as_table_mut) {
                for key in keys {
                    if let Some(v) = e.get_mut(*key) {
                        resolve(v, dir);
                    }
                }
            }
        }
    }
}

impl TrainRecipe {
    /// Reads `path` (and its `base` chain), applies `--set` overrides and validates the result.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self> {
        let mut table = read_table(path, 0)?;
        apply_overrides(&mut table, overrides).map_err(|e| toml_err(path, e))?;
        let mut recipe: TrainRecipe = table.try_into().map_err(|e| toml_err(path, e))?;
        for p in [
            &mut recipe.init.checkpoint,
            &mut recipe.init.vlm,
            &mut recipe.norm_stats,
        ] {
            if p.as_ref().is_some_and(|p| p.as_os_str().is_empty()) {
                *p = None;
            }
        }
        recipe.validate().map_err(|e| toml_err(path, e))?;
        Ok(recipe)
    }

    /// The recipe as TOML (what the run folder keeps as `recipe.toml`).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// The same recipe with every file path absolute, so that a run folder's `recipe.toml` trains again
    /// from wherever it is read (relative paths are resolved against the recipe file's folder, and those
    /// given by `--set` against the working directory).
    pub fn with_absolute_paths(&self) -> Self {
        let abs = |p: &mut PathBuf| {
            if let Ok(a) = std::path::absolute(&*p) {
                *p = a;
            }
        };
        let mut r = self.clone();
        abs(&mut r.out);
        for p in [&mut r.norm_stats, &mut r.init.checkpoint, &mut r.init.vlm]
            .into_iter()
            .flatten()
        {
            abs(p);
        }
        for e in &mut r.data {
            abs(&mut e.path);
            if let Some(m) = &mut e.mapping {
                abs(m);
            }
        }
        for e in &mut r.vl {
            abs(&mut e.path);
            if let Some(root) = &mut e.image_root {
                abs(root);
            }
        }
        r
    }

    fn validate(&self) -> std::result::Result<(), String> {
        if self.steps == 0 || self.batch_size == 0 || self.kv_repeat == 0 {
            return Err("steps, batch_size and kv_repeat must be positive".into());
        }
        if self.data.is_empty() {
            return Err("the recipe has no [[data]] entries".into());
        }
        if self.micro_batch == Some(0) {
            return Err("micro_batch must be positive".into());
        }
        if self.vl_batch_size > 0 && self.vl.is_empty() {
            return Err(format!(
                "vl_batch_size = {} but there are no [[vl]] entries",
                self.vl_batch_size
            ));
        }
        if let Some(b) = &self.binding {
            b.validate()?;
        }
        if self.supervise.is_empty() {
            return Err("supervise names no component".into());
        }
        if !(self.action_hz.is_finite() && self.action_hz > 0.0) {
            return Err(format!("action_hz must be positive, got {}", self.action_hz));
        }
        self.augment.validate()?;
        if let Some(lora) = &self.lora {
            lora.into_runtime()?;
            // openpi turns EMA off for LoRA too; here the EMA checkpoint would hold the trained tensors only.
            if self.optim.ema.is_some() {
                return Err(
                    "optim.ema cannot be combined with [lora] (openpi turns EMA off for LoRA)".into(),
                );
            }
        }
        Ok(())
    }

    /// The `[lora]` section as the model's adapter settings (None: no LoRA).
    pub fn lora_config(&self) -> Result<Option<LoraConfig>> {
        self.lora
            .as_ref()
            .map(|l| l.into_runtime().map_err(TrainError::Config))
            .transpose()
    }

    /// Gradient-accumulation steps and per-micro-batch VL samples for `world` ranks.
    pub fn split(&self, world: usize) -> Result<Split> {
        let err = |m: String| TrainError::Config(m);
        if !self.batch_size.is_multiple_of(world) {
            return Err(err(format!(
                "batch_size {} is not divisible by {world} ranks",
                self.batch_size
            )));
        }
        let per_rank = self.batch_size / world;
        let micro = self.micro_batch.unwrap_or(per_rank).min(per_rank);
        if !per_rank.is_multiple_of(micro) {
            return Err(err(format!(
                "the per-rank batch {per_rank} is not a multiple of micro_batch {micro}"
            )));
        }
        let accum = per_rank / micro;
        if !self.vl_batch_size.is_multiple_of(world * accum) {
            return Err(err(format!(
                "vl_batch_size {} is not divisible by ranks × accumulation steps ({world} × {accum})",
                self.vl_batch_size
            )));
        }
        Ok(Split {
            micro,
            accum,
            vl_micro: self.vl_batch_size / (world * accum),
        })
    }
}

/// How a global batch is cut into forward passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Split {
    /// Action samples per forward pass.
    pub micro: usize,
    /// Forward passes per optimizer step on each rank.
    pub accum: usize,
    /// VL samples per forward pass.
    pub vl_micro: usize,
}
