//! The memory model of one training step (`bridgevla bench memory`, SPEC §8, §10): the peak bytes per rank
//! of weights, master weights, AdamW moments, gradients, activations (what the autograd graph keeps alive
//! until backward) and workspace (the largest transient buffers), for a policy configuration, batch,
//! `kv_repeat`, VL batch, precision and world size, with per-layer activation checkpointing, ZeRO-1
//! optimizer sharding and LoRA modelled.
//!
//! The parameters are counted from the real model: [`parameters`] builds the policy's layers on a backend
//! that records every variable's name and shape and allocates nothing. The activations follow the code of
//! the training step tensor by tensor (`qwen2_5_vl::vision`, `qwen2_5_vl::text`, `policy::{model, flow,
//! expert, suffix}`, `layers::*`): candle's graph keeps every tensor a tracked op read until the loss is
//! dropped, so each layer counts the outputs it allocates (a view such as a reshape of a contiguous tensor
//! or a transpose costs nothing; a `contiguous` of a view, a `cat`, an `index_select` costs its size).
//! The peak of a step is at the end of the backward pass, when the whole graph and (nearly) every gradient
//! are alive, or in the optimizer, whichever is larger.
//!
//! What the code does not implement yet is modelled with the standard accounting, and
//! [`MemoryEstimate::modelled_only`] names it: checkpointing (per layer: each layer's input is kept, plus
//! one layer's activations while it is recomputed), ZeRO-1 (moments and f32 master weights divided by the
//! world size, a bf16 replica of every weight on each rank). LoRA is what the code does
//! (`layers::lora`): the LLM frozen as f32 variables that record no gradient, rank-r adapters on its seven
//! projections of every layer, the vision tower and the action expert trained, as in openpi's freeze
//! filter. bf16 at world size 1 is candle autocast today: f32 variables as the master weights, a bf16 copy
//! of each product's operands, weights (frozen ones included) among them, kept for backward.
//!
//! ```
//! use bridgevla_train::memory::{MemoryConfig, estimate_preset};
//! let e = estimate_preset("tiny", &MemoryConfig { batch: 2, kv_repeat: 2, ..MemoryConfig::default() })?;
//! let b = &e.breakdown;
//! // f32 at world size 1: the two AdamW moments are twice the weights, and the peak is the sum.
//! assert_eq!(b.moments, 2 * b.weights);
//! assert_eq!(e.peak_bytes, b.weights + b.master_weights + b.moments + b.gradients + b.activations + b.workspace);
//! # Ok::<(), bridgevla_train::error::TrainError>(())
//! ```

use std::collections::BTreeMap;

use bridgevla_model::layers::lora::is_adapter_name;
use bridgevla_model::layers::{LoraConfig, LoraTarget};
use bridgevla_model::policy::{BridgePolicy, PolicyConfig, frozen_by_lora, parameter_shapes, preset_config};
use bridgevla_model::qwen2_5_vl::config::Qwen25VlConfig;
use bridgevla_model::qwen2_5_vl::model::NameLayout;
use bridgevla_model::qwen2_5_vl::vision::window_layout;
use serde::Serialize;

use crate::error::{Result, TrainError};
use crate::recipe::Precision;

/// The instruction of the synthetic samples (`bench train-step`'s).
pub const DEFAULT_PROMPT: &str = "put the cup into the bowl";

/// Our CPU GEMM keeps a whole packing of A up to this many bytes for the next product (`gemm::kernel`'s
/// `SHARED_A_KEEP`, 16 Mi f32), and packs A and B blocks per thread: at most 240 × 256 and 256 × 1024 f32.
const GEMM_SHARED_A_KEEP: u64 = 64 << 20;
const GEMM_BLOCKS_PER_THREAD: u64 = (240 * 256 + 256 * 1024) * 4;

/// What one training step of one rank looks like.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MemoryConfig {
    /// Action samples per rank and step (one micro-batch).
    pub batch: usize,
    /// Draws per prefix.
    pub kv_repeat: usize,
    /// Vision-language samples per rank (each: [`MemoryConfig::vl_images`] images, a question, an answer).
    pub vl_batch: usize,
    pub vl_images: usize,
    pub vl_question: String,
    pub vl_answer: String,
    pub precision: Precision,
    /// Ranks the optimizer state is sharded over (ZeRO-1); 1: not sharded.
    pub world_size: usize,
    /// Per-layer activation checkpointing (modelled).
    pub checkpointing: bool,
    /// LoRA rank on the LLM (every projection targeted); None: full fine-tuning.
    pub lora_rank: Option<usize>,
    /// Views per action sample (missing ones are blank images, so always all of them).
    pub views: usize,
    pub prompt: String,
    /// CPU threads of the GEMM (each packs its own blocks).
    pub threads: usize,
}

impl Default for MemoryConfig {
    fn default() -> Self {
        MemoryConfig {
            batch: 8,
            kv_repeat: 4,
            vl_batch: 0,
            vl_images: 1,
            vl_question: "what is on the table?".into(),
            vl_answer: "a red cup and a bowl".into(),
            precision: Precision::F32,
            world_size: 1,
            checkpointing: false,
            lora_rank: None,
            views: 3,
            prompt: DEFAULT_PROMPT.into(),
            threads: 1,
        }
    }
}

/// Peak bytes per rank by kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Breakdown {
    /// What the products read: the f32 variables, or in bf16 their bf16 copies (and frozen LoRA bases).
    pub weights: u64,
    /// f32 master weights kept apart from the compute weights (bf16 only).
    pub master_weights: u64,
    /// AdamW's m and v.
    pub moments: u64,
    /// f32 gradients of the parameters the step reaches.
    pub gradients: u64,
    /// What the autograd graph keeps until the backward pass is over.
    pub activations: u64,
    /// Transient buffers at the peak: GEMM packing, backward temporaries, the optimizer's temporaries.
    pub workspace: u64,
}

impl Breakdown {
    pub fn total(&self) -> u64 {
        self.weights + self.master_weights + self.moments + self.gradients + self.activations + self.workspace
    }
}

/// The peak of each phase of the step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PhasePeaks {
    /// The end of the backward pass: the whole graph, the gradients, the backward's transients.
    pub backward: u64,
    /// AdamW: the gradients and the update's temporaries of the largest parameter.
    pub optimizer: u64,
}

/// Parameter counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ParamCounts {
    pub total: u64,
    /// Optimizer parameters (LoRA: the adapters, the vision tower and the expert).
    pub trainable: u64,
    /// Trainable parameters a gradient reaches in this step.
    pub with_gradient: u64,
    /// Of `trainable`, the LoRA adapters.
    pub adapters: u64,
}

/// The prediction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MemoryEstimate {
    pub peak_bytes: u64,
    pub breakdown: Breakdown,
    /// `activations` by part of the model (`inputs`, `vision`, `prefix`, `llm`, `kv_repeat`, `suffix`,
    /// `expert`, `loss`, `vl`).
    pub activation_parts: BTreeMap<String, u64>,
    /// Which phase has the peak: `backward` (graph + gradients) or `optimizer` (then `activations` is 0:
    /// the graph is gone, and `activation_parts` describe the backward phase).
    pub peak_phase: String,
    pub phase_peaks: PhasePeaks,
    pub params: ParamCounts,
    pub prefix_tokens: usize,
    /// Suffix tokens per draw (3 blocks × horizon) and draws per rank (batch × kv_repeat).
    pub suffix_tokens: usize,
    pub draws: usize,
    /// The options that are modelled with the standard accounting, not run by today's code.
    pub modelled_only: Vec<String>,
    pub config: MemoryConfig,
}

/// One variable of the policy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Param {
    pub name: String,
    pub shape: Vec<usize>,
}

impl Param {
    pub fn elems(&self) -> u64 {
        self.shape.iter().product::<usize>() as u64
    }

    /// The LLM's own weights (what LoRA freezes).
    fn is_llm(&self) -> bool {
        frozen_by_lora(&self.name)
    }
}

/// The policy's variables (sorted by name) and the policy itself (for its tokenizer, image processor and
/// configs), built on a backend that allocates nothing ([`parameter_shapes`]).
pub fn parameters(cfg: &PolicyConfig, vlm: &Qwen25VlConfig) -> Result<(Vec<Param>, BridgePolicy)> {
    let (shapes, policy) = parameter_shapes(cfg, vlm, None)?;
    let params = shapes
        .into_iter()
        .map(|(name, shape)| Param { name, shape })
        .collect();
    Ok((params, policy))
}

/// [`estimate`] for a named preset.
pub fn estimate_preset(preset: &str, cfg: &MemoryConfig) -> Result<MemoryEstimate> {
    let policy = preset_config(preset)?;
    let vlm = Qwen25VlConfig::preset(preset)
        .ok_or_else(|| TrainError::Config(format!("unknown preset {preset:?}")))?;
    estimate(&policy, &vlm, cfg)
}

/// Bytes of live tensors by part, as the forward pass allocates them.
#[derive(Debug, Clone, Default)]
struct Tally {
    bf16: bool,
    parts: BTreeMap<&'static str, u64>,
    /// Elements of trainable weights read by products (their bf16 copies under autocast).
    weight_reads: u64,
    /// The largest left-hand operand of a product, forward or backward (bytes, f32).
    largest_operand: u64,
    /// The largest attention score tensor (bytes).
    largest_scores: u64,
}

impl Tally {
    fn new(bf16: bool) -> Self {
        Tally {
            bf16,
            ..Tally::default()
        }
    }

    fn keep(&mut self, part: &'static str, elems: usize) {
        self.keep_bytes(part, 4 * elems as u64);
    }

    fn keep_bytes(&mut self, part: &'static str, bytes: u64) {
        *self.parts.entry(part).or_default() += bytes;
    }

    fn total(&self) -> u64 {
        self.parts.values().sum()
    }

    /// `layers::gemm::matmul` of `batch` products `(m, k) · (k, n)`: the f32 output; under autocast also
    /// the bf16 copies of the operands (a weight's is counted with the weights), the bf16 output and, with
    /// a bias, the separate broadcast add (our CPU kernel adds it in its store in f32).
    #[allow(clippy::too_many_arguments)]
    fn product(
        &mut self,
        part: &'static str,
        batch: usize,
        m: usize,
        k: usize,
        n: usize,
        bias: bool,
        weight: bool,
    ) {
        let (out, a, b) = (
            (batch * m * n) as u64,
            (batch * m * k) as u64,
            (batch * k * n) as u64,
        );
        self.keep_bytes(part, 4 * out);
        // Backward: ∂b = aᵀ·g packs aᵀ (a's size), ∂a = g·bᵀ packs g (the output's size).
        self.largest_operand = self.largest_operand.max(4 * a.max(out));
        if weight {
            self.weight_reads += (k * n) as u64;
        }
        if self.bf16 {
            self.keep_bytes(part, 2 * a + 2 * out + if weight { 0 } else { 2 * b });
            if bias {
                self.keep_bytes(part, 4 * out);
            }
        }
    }

    /// A `Linear` over `rows` rows.
    fn linear(&mut self, part: &'static str, rows: usize, inp: usize, out: usize, bias: bool) {
        self.product(part, 1, rows, inp, out, bias, true);
    }

    /// A LoRA-adapted linear layer: the frozen base product, `x·Aᵀ`, its scaling, `(x·Aᵀ)·Bᵀ` and the sum.
    fn adapted(
        &mut self,
        part: &'static str,
        rows: usize,
        inp: usize,
        out: usize,
        bias: bool,
        lora: Option<usize>,
    ) {
        self.linear(part, rows, inp, out, bias);
        if let Some(r) = lora {
            // The frozen base is an f32 variable like any other weight (handed out detached), so under
            // autocast its product reads a bf16 copy of it too.
            self.linear(part, rows, inp, r, false);
            self.keep(part, rows * r);
            self.linear(part, rows, r, out, false);
            self.keep(part, rows * out);
        }
    }

    /// `scaled_dot_product_attention` with `g = heads / kv_heads` query heads folded into the rows:
    /// scores and probabilities `(b, heads, s_q, s_k)` and the output.
    #[allow(clippy::too_many_arguments)]
    fn attention(
        &mut self,
        part: &'static str,
        b: usize,
        heads: usize,
        kv_heads: usize,
        s_q: usize,
        s_k: usize,
        d: usize,
    ) {
        let g = heads / kv_heads.max(1);
        self.product(part, b * kv_heads, g * s_q, d, s_k, false, false);
        self.keep(part, b * heads * s_q * s_k); // the softmax's output
        self.largest_scores = self.largest_scores.max(4 * (b * heads * s_q * s_k) as u64);
        self.product(part, b * kv_heads, g * s_q, s_k, d, false, false);
    }

    fn absorb(&mut self, o: &Tally) {
        for (k, v) in &o.parts {
            *self.parts.entry(k).or_default() += v;
        }
        self.weight_reads += o.weight_reads;
        self.largest_operand = self.largest_operand.max(o.largest_operand);
        self.largest_scores = self.largest_scores.max(o.largest_scores);
    }

    /// A stack of layers: all of them kept, or with checkpointing each layer's input (`input_elems` f32)
    /// and the largest layer's activations (alive while it is recomputed).
    fn stack(&mut self, part: &'static str, layers: &[Tally], input_elems: usize, checkpointing: bool) {
        if !checkpointing {
            layers.iter().for_each(|l| self.absorb(l));
            return;
        }
        let largest = layers.iter().map(Tally::total).max().unwrap_or(0);
        for l in layers {
            self.weight_reads += l.weight_reads;
            self.largest_operand = self.largest_operand.max(l.largest_operand);
            self.largest_scores = self.largest_scores.max(l.largest_scores);
        }
        self.keep(part, input_elems * layers.len());
        self.keep_bytes(part, largest);
    }
}

/// A decoder layer (`qwen2_5_vl::text::DecoderLayer`, `policy::expert::ExpertLayer`): `b` sequences of
/// `s` rows at `width`, attending over `s_k` keys (`s` for the LLM; the prefix K/V concatenated with the
/// suffix's own for the expert). `full = false` is the LLM's last layer when only its K/V are read
/// (`TextModel::fill_cache`).
struct DecoderShape {
    b: usize,
    s: usize,
    width: usize,
    mlp: usize,
    heads: usize,
    kv_heads: usize,
    head_dim: usize,
    /// Prefix keys the layer concatenates before its own (the expert).
    prefix_keys: Option<usize>,
    lora: Option<usize>,
}

fn decoder_layer(t: &mut Tally, part: &'static str, d: &DecoderShape, full: bool) {
    let rows = d.b * d.s;
    let (q_w, kv_w) = (d.heads * d.head_dim, d.kv_heads * d.head_dim);
    t.keep(part, rows * d.width); // input_layernorm
    t.adapted(part, rows, d.width, kv_w, true, d.lora); // k_proj
    t.adapted(part, rows, d.width, kv_w, true, d.lora); // v_proj
    // v made contiguous after the head transpose; k copied and rotated.
    t.keep(part, 3 * rows * kv_w);
    if !full {
        return;
    }
    t.adapted(part, rows, d.width, q_w, true, d.lora); // q_proj
    t.keep(part, 2 * rows * q_w); // q copied and rotated
    let s_k = match d.prefix_keys {
        Some(p) => {
            t.keep(part, 2 * d.b * d.kv_heads * (p + d.s) * d.head_dim); // cat of K and of V
            p + d.s
        }
        None => d.s,
    };
    t.attention(part, d.b, d.heads, d.kv_heads, d.s, s_k, d.head_dim);
    t.keep(part, rows * q_w); // the heads transposed back, contiguous
    t.adapted(part, rows, q_w, d.width, false, d.lora); // o_proj
    t.keep(part, 2 * rows * d.width); // residual, post_attention_layernorm
    t.adapted(part, rows, d.width, d.mlp, false, d.lora); // gate_proj
    t.adapted(part, rows, d.width, d.mlp, false, d.lora); // up_proj
    t.keep(part, rows * d.mlp); // silu(gate)·up
    t.adapted(part, rows, d.mlp, d.width, false, d.lora); // down_proj
    t.keep(part, rows * d.width); // residual
}

/// The vision tower over `grids` (`qwen2_5_vl::vision::VisionTower::forward`).
fn vision_tower(t: &mut Tally, vlm: &Qwen25VlConfig, grids: &[[usize; 3]], checkpointing: bool) {
    let c = &vlm.vision;
    let part = "vision";
    let n: usize = grids.iter().map(|g| g[0] * g[1] * g[2]).sum();
    let (h, heads) = (c.hidden_size, c.num_heads);
    let hd = h / heads;
    t.keep("inputs", n * c.patch_dim()); // pixel_values, read by the patch embedding's backward
    t.linear(part, n, c.patch_dim(), h, false);
    t.keep(part, n * h); // window permutation (index_select)
    t.keep(part, n * hd); // 2-D rotary tables (cos, sin: n × hd/2 each)
    let layout = window_layout(grids, c.spatial_merge_size, c.merged_window());
    let blocks: Vec<Tally> = (0..c.depth)
        .map(|i| {
            let segs = if c.fullatt_block_indexes.contains(&i) {
                &layout.frames
            } else {
                &layout.windows
            };
            let mut b = Tally::new(t.bf16);
            b.keep(part, n * h); // norm1
            b.linear(part, n, h, 3 * h, true);
            b.keep(part, 5 * n * h); // q, k copied out of qkv and rotated; v copied
            let groups = equal_length_runs(segs);
            for &(count, len) in &groups {
                // `take`: a narrow that is not the whole sequence is copied by its reshape, then the
                // transpose is made contiguous.
                let copies = if groups.len() == 1 { 1 } else { 2 };
                b.keep(part, 3 * copies * count * len * h);
                b.attention(part, count, heads, heads, len, len, hd);
                b.keep(part, count * len * h); // (n, heads, len, hd) -> (n·len, hidden), copied
            }
            if groups.len() > 1 {
                b.keep(part, n * h); // cat of the groups
            }
            b.linear(part, n, h, h, true); // proj
            b.keep(part, 2 * n * h); // residual, norm2
            b.linear(part, n, h, c.intermediate_size, true);
            b.linear(part, n, h, c.intermediate_size, true);
            b.keep(part, n * c.intermediate_size);
            b.linear(part, n, c.intermediate_size, h, true);
            b.keep(part, n * h); // residual
            b
        })
        .collect();
    t.stack(part, &blocks, n * h, checkpointing);
    let group = c.spatial_merge_size * c.spatial_merge_size;
    let merged = n / group;
    t.keep(part, n * h); // ln_q
    t.linear(part, merged, group * h, group * h, true);
    t.keep(part, n * h); // GELU
    t.linear(part, merged, group * h, c.out_hidden_size, true);
    t.keep(part, merged * c.out_hidden_size); // the window permutation undone
}

/// `(count, len)` of each run of consecutive equal-length segments (the vision block batches them).
fn equal_length_runs(segs: &[(usize, usize)]) -> Vec<(usize, usize)> {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for &(_, len) in segs {
        match runs.last_mut() {
            Some((count, l)) if *l == len => *count += 1,
            _ => runs.push((1, len)),
        }
    }
    runs
}

/// One prefix pass of the LLM (`BridgePolicy::run_prefixes`) over `b` prompts of `lens` tokens each with
/// `image_tokens` image rows: embeddings, splice, padding, every layer (`hidden`: all of the last one and
/// the final norm, else its K/V only).
#[allow(clippy::too_many_arguments)]
fn llm_pass(
    t: &mut Tally,
    vlm: &Qwen25VlConfig,
    lens: &[usize],
    image_tokens: usize,
    hidden: bool,
    checkpointing: bool,
    lora: Option<usize>,
    part: &'static str,
) -> usize {
    let tc = &vlm.text;
    let hsz = tc.hidden_size;
    let b = lens.len();
    let s = lens.iter().copied().max().unwrap_or(0);
    for &len in lens {
        t.keep_bytes("inputs", 8 * len as u64); // ids and the splice index (u32)
        t.keep(part, len * hsz); // text embedding
        if image_tokens > 0 {
            t.keep(part, 2 * len * hsz + image_tokens * hsz); // cat [text; image], index_select
        }
        if len < s {
            t.keep(part, s * hsz); // padded
        }
    }
    t.keep(part, b * s * hsz); // stack
    t.keep(part, b * s * tc.head_dim() + s * s); // M-RoPE tables, causal mask
    let shape = DecoderShape {
        b,
        s,
        width: hsz,
        mlp: tc.intermediate_size,
        heads: tc.num_attention_heads,
        kv_heads: tc.num_key_value_heads,
        head_dim: tc.head_dim(),
        prefix_keys: None,
        lora,
    };
    let layers: Vec<Tally> = (0..tc.num_hidden_layers)
        .map(|i| {
            let mut l = Tally::new(t.bf16);
            decoder_layer(&mut l, part, &shape, hidden || i + 1 < tc.num_hidden_layers);
            l
        })
        .collect();
    if checkpointing {
        // The suffix reads every layer's K/V (rotated k, contiguous v): kept beside the layer inputs.
        t.keep(
            part,
            tc.num_hidden_layers * 2 * b * s * tc.num_key_value_heads * tc.head_dim(),
        );
    }
    t.stack(part, &layers, b * s * hsz, checkpointing);
    if hidden {
        t.keep(part, b * s * hsz); // final norm
    }
    s
}

/// The action suffix over the prefix's K/V (`SuffixModel::flow_loss`): `draws` draws of `3·horizon` tokens.
fn suffix(
    t: &mut Tally,
    policy: &PolicyConfig,
    vlm: &Qwen25VlConfig,
    draws: usize,
    prefix: usize,
    checkpointing: bool,
) {
    let tc = &vlm.text;
    let (k, w) = (policy.horizon, policy.expert_width);
    let n = 3 * k;
    let rows = draws * n;
    let dims: usize = 20; // wrist3d 6 + eef6d 12 + gripper 2
    let (hd, kvh) = (tc.head_dim(), tc.num_key_value_heads);
    if policy.state_input {
        t.keep("suffix", 2 * draws * w);
    }
    // Noisy actions, targets and loss masks (untracked, read by the graph), the suffix mask, rotary tables.
    t.keep(
        "inputs",
        3 * draws * k * dims + draws * n * (prefix + n) + rows * hd,
    );
    t.keep("suffix", draws * w); // sin-cos of τ
    for d in [6usize, 12, 2] {
        let r = draws * k;
        t.linear("suffix", r, d, w, true); // action_in_proj
        t.keep("suffix", 2 * r * w); // cat [action ; time]
        t.linear("suffix", r, 2 * w, w, true); // action_time_mlp_in
        t.keep("suffix", 2 * r * w); // swish: sigmoid, product
        t.linear("suffix", r, w, w, true); // action_time_mlp_out
        t.keep("suffix", r * w); // + component embedding
    }
    t.keep("suffix", rows * w); // cat of the blocks
    let shape = DecoderShape {
        b: draws,
        s: n,
        width: w,
        mlp: policy.expert_mlp,
        heads: tc.num_attention_heads,
        kv_heads: kvh,
        head_dim: hd,
        prefix_keys: Some(prefix),
        lora: None,
    };
    let layers: Vec<Tally> = (0..tc.num_hidden_layers)
        .map(|_| {
            let mut l = Tally::new(t.bf16);
            decoder_layer(&mut l, "expert", &shape, true);
            l
        })
        .collect();
    t.stack("expert", &layers, rows * w, checkpointing);
    t.keep("expert", rows * w); // final norm
    t.keep("suffix", rows * w); // each block narrowed out and made contiguous by its Linear
    for d in [6usize, 12, 2] {
        t.linear("suffix", draws * k, w, d, true); // action_out_proj
    }
    t.keep("loss", 3 * draws * k * dims); // v − u, its square, the masked square
}

/// Predicts one training step's peak bytes per rank.
pub fn estimate(policy: &PolicyConfig, vlm: &Qwen25VlConfig, cfg: &MemoryConfig) -> Result<MemoryEstimate> {
    let bad = |field: &str, why: &str| Err(TrainError::Config(format!("bench memory: {field} {why}")));
    if cfg.batch == 0 && cfg.vl_batch == 0 {
        return bad("--batch", "and the VL batch are both 0: nothing to train on");
    }
    if cfg.kv_repeat == 0 {
        return bad("--kv-repeat", "must be at least 1");
    }
    if cfg.world_size == 0 {
        return bad("--world-size", "must be at least 1");
    }
    if cfg.lora_rank == Some(0) {
        return bad("--lora", "rank must be at least 1");
    }
    let (params, built) = parameters(policy, vlm)?;
    let bf16 = cfg.precision == Precision::Bf16;
    let sharded = cfg.world_size > 1;
    let lora = cfg.lora_rank;

    // The image grid and the prompt, through the policy's own processor and chat template.
    let s = policy.image_size;
    let grid = built.processor.preprocess(&vec![0u8; s * s * 3], s, s)?.grid;
    let per_image = vlm.tokens_per_image(grid);
    let prefix_len = built
        .chat
        .prompt_ids(&vec![per_image; cfg.views], &cfg.prompt)?
        .len();

    let mut t = Tally::new(bf16);
    let draws = cfg.batch * cfg.kv_repeat;
    let tc = &vlm.text;
    if cfg.batch > 0 {
        t.keep_bytes("inputs", (cfg.batch * cfg.views * s * s * 3) as u64); // the samples' views (u8)
        vision_tower(&mut t, vlm, &vec![grid; cfg.batch * cfg.views], cfg.checkpointing);
        let lens = vec![prefix_len; cfg.batch];
        llm_pass(
            &mut t,
            vlm,
            &lens,
            cfg.views * per_image,
            false,
            cfg.checkpointing,
            lora,
            "llm",
        );
        if cfg.kv_repeat > 1 {
            // `PrefixContext::repeat`: every layer's K and V index_selected r times.
            t.keep(
                "kv_repeat",
                tc.num_hidden_layers * 2 * draws * tc.num_key_value_heads * prefix_len * tc.head_dim(),
            );
        }
        suffix(&mut t, policy, vlm, draws, prefix_len, cfg.checkpointing);
    }
    if cfg.vl_batch > 0 {
        let images = cfg.vl_batch * cfg.vl_images;
        t.keep_bytes("inputs", (images * s * s * 3) as u64);
        if images > 0 {
            // One tower pass per VL sample (`BridgePolicy::vl_prefix`).
            for _ in 0..cfg.vl_batch {
                vision_tower(&mut t, vlm, &vec![grid; cfg.vl_images], cfg.checkpointing);
            }
        }
        let answer = built.chat.encode(&cfg.vl_answer)?.len() + 1; // and <|im_end|>
        let question = built
            .chat
            .prompt_ids(&vec![per_image; cfg.vl_images], &cfg.vl_question)?
            .len();
        let lens = vec![question + answer; cfg.vl_batch];
        llm_pass(
            &mut t,
            vlm,
            &lens,
            cfg.vl_images * per_image,
            true,
            cfg.checkpointing,
            lora,
            "vl",
        );
        // Per sample: the answer rows picked, their logits, the shifted logits, exp and log-softmax.
        let v = tc.vocab_size;
        for _ in 0..cfg.vl_batch {
            t.keep("vl", answer * tc.hidden_size);
            t.linear("vl", answer, tc.hidden_size, v, false);
            t.keep("vl", 3 * answer * v);
        }
    }

    // Parameters: who trains, who gets a gradient, who is read by products.
    let text = NameLayout::Flat.text_prefix();
    let last = tc.num_hidden_layers.saturating_sub(1);
    let no_grad_without_vl = |p: &Param| {
        let in_last = p.name.starts_with(&format!("{text}.layers.{last}."));
        let kv =
            p.name.contains("input_layernorm") || p.name.contains(".k_proj.") || p.name.contains(".v_proj.");
        (in_last && !kv) || p.name == format!("{text}.norm.weight") || p.name.starts_with("lm_head.")
    };
    let reached = |p: &Param| {
        if cfg.batch == 0 && p.name.starts_with("action.") {
            return false;
        }
        cfg.vl_batch > 0 || !no_grad_without_vl(p)
    };
    let frozen = |p: &Param| lora.is_some() && p.is_llm();
    // The adapters as the model attaches them (every projection targeted), counted from their shapes.
    let adapters: u64 = match lora {
        Some(rank) => {
            let all = LoraConfig {
                rank,
                alpha: rank as f64,
                targets: LoraTarget::ALL.to_vec(),
            };
            parameter_shapes(policy, vlm, Some(&all))?
                .0
                .iter()
                .filter(|(name, _)| is_adapter_name(name))
                .map(|(_, shape)| shape.iter().product::<usize>() as u64)
                .sum()
        }
        None => 0,
    };
    let total: u64 = params.iter().map(Param::elems).sum();
    let frozen_elems: u64 = params.iter().filter(|p| frozen(p)).map(Param::elems).sum();
    let trainable = total - frozen_elems + adapters;
    // Every adapter counts as reached (without a VL pass the last layer's q/o/MLP adapters are not: a
    // small over-count).
    let with_gradient = params
        .iter()
        .filter(|p| !frozen(p) && reached(p))
        .map(Param::elems)
        .sum::<u64>()
        + adapters;
    // The optimizer's largest parameter (a frozen LoRA base is none of its).
    let largest_param = params
        .iter()
        .filter(|p| !frozen(p))
        .map(Param::elems)
        .max()
        .unwrap_or(0);

    let compute_bytes: u64 = if bf16 { 2 } else { 4 };
    let n = cfg.world_size as u64;
    let mut b = Breakdown {
        moments: 8 * trainable / n,
        gradients: 4 * with_gradient,
        activations: t.total(),
        ..Breakdown::default()
    };
    if bf16 && sharded {
        // ZeRO-1: a bf16 replica of every weight, the f32 masters sharded with the moments.
        b.weights = 2 * (total - frozen_elems + adapters) + compute_bytes * frozen_elems;
        b.master_weights = 4 * trainable / n;
    } else if bf16 {
        // Autocast: the f32 variables are the masters; each product reads a bf16 copy of its weight. A
        // frozen LoRA base stays an f32 variable beside its copy.
        b.weights = 2 * t.weight_reads + 4 * frozen_elems;
        b.master_weights = 4 * trainable;
    } else {
        b.weights = 4 * (total + adapters);
    }
    // Workspace. Backward: the softmax's gradient and the gradient of its input for the largest score
    // tensor, and the GEMM's packing of the largest operand; at the very end, the embedding's gradient
    // is accumulated by index_add into a new tensor beside the old one.
    let embed = params
        .iter()
        .find(|p| p.name.ends_with("embed_tokens.weight"))
        .map(Param::elems)
        .unwrap_or(0);
    // Our GEMM runs the f32 products (bf16 ones go to candle's, whose packing is its own and small).
    let (gemm, packed_operand) = if bf16 {
        (0, 0)
    } else {
        let kept = t.largest_operand.min(GEMM_SHARED_A_KEEP);
        (
            GEMM_BLOCKS_PER_THREAD * cfg.threads as u64 + kept,
            t.largest_operand,
        )
    };
    let embed_grad = if frozen_elems > 0 { 0 } else { 4 * embed };
    let backward_ws = gemm + (2 * t.largest_scores).max(packed_operand).max(embed_grad);
    // Optimizer (the graph is gone by then): on a GPU, `AdamW::apply`'s tensor ops on the largest parameter
    // hold at most seven tensors of its size at once (the scaled gradient, the new m and v, the decayed
    // weight, and the denominator's three steps while its first is a temporary of the statement). The
    // CPU's fused in-place pass holds none, so there this term is an upper bound. Sharded, a rank owns
    // whole parameters, the largest one included.
    let optimizer_ws = gemm + 4 * 7 * largest_param;
    let states = b.weights + b.master_weights + b.moments + b.gradients;
    let phase_peaks = PhasePeaks {
        backward: states + b.activations + backward_ws,
        optimizer: states + optimizer_ws,
    };
    let phase = if phase_peaks.backward >= phase_peaks.optimizer {
        b.workspace = backward_ws;
        "backward"
    } else {
        b.activations = 0;
        b.workspace = optimizer_ws;
        "optimizer"
    };

    let mut modelled_only = Vec::new();
    if cfg.checkpointing {
        modelled_only.push("checkpointing".to_string());
    }
    if sharded && bf16 {
        // `optim.shard_state` shards the moments of f32 variables today; bf16 replicas with sharded f32
        // masters are the GPU recipe's, not yet run.
        modelled_only.push("zero1_sharding".to_string());
    }
    Ok(MemoryEstimate {
        peak_bytes: b.total(),
        breakdown: b,
        activation_parts: t.parts.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        peak_phase: phase.into(),
        phase_peaks,
        params: ParamCounts {
            total,
            trainable,
            with_gradient,
            adapters,
        },
        prefix_tokens: prefix_len,
        suffix_tokens: 3 * policy.horizon,
        draws,
        modelled_only,
        config: cfg.clone(),
    })
}
