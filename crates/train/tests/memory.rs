//! The memory model against the heap: a counting global allocator measures the peak bytes of one real
//! training step on the CPU (`micro_step`'s forward and backward, then AdamW with clipping, as
//! `Trainer::train_step` runs them), after a warm-up step, for `tiny`, `sim-s` and a mid-size policy with
//! `bridge-4b`'s shapes cut to two layers, and LoRA runs (`tiny` in f32, `sim-s` in bf16); the prediction of `memory::estimate` must be within ±15 %
//! (SPEC §10). `--nocapture` prints the predicted and measured figures.
//!
//! Every case holds one lock for its whole run: the allocator counts the whole process, so two cases at
//! once would count each other.

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use bridgevla_actions::ComponentSet;
use bridgevla_actions::rng::CounterRng;
use bridgevla_model::layers::{LoraConfig, LoraTarget, autocast};
use bridgevla_model::policy::tokenizer::small_chat_tokenizer;
use bridgevla_model::policy::{BridgePolicy, PolicyBundle, PolicyConfig};
use bridgevla_model::qwen2_5_vl::config::Qwen25VlConfig;
use bridgevla_model::qwen2_5_vl::model::NameLayout;
use bridgevla_model::qwen2_5_vl::processor::ImageProcessor;
use bridgevla_train::bench::synthetic_samples;
use bridgevla_train::memory::{MemoryConfig, MemoryEstimate, estimate, estimate_preset, parameters};
use bridgevla_train::objective::{DrawSettings, VlItem};
use bridgevla_train::optim::{AdamW, AdamWConfig};
use bridgevla_train::recipe::Precision;
use bridgevla_train::targets::Binding;
use bridgevla_train::trainer::{micro_step, params_of};
use candle_core::{DType, Device, Var};
use candle_nn::{VarBuilder, VarMap};

/// The system allocator, counting the bytes live now and the most live since the last reset.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grew(bytes: usize) {
    let now = LIVE.fetch_add(bytes, Ordering::Relaxed) + bytes;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

// SAFETY: every call goes to the system allocator unchanged; only the counters are added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            // Counted as the new block arriving before the old one leaves, as a moving realloc does.
            grew(new_size);
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// What one case measured.
struct Measured {
    /// Live bytes when the measured step starts (weights, moments, buffers kept from the warm-up).
    before: usize,
    peak: usize,
}

fn vl_items(n: usize, image_size: usize, cfg: &MemoryConfig) -> Vec<VlItem> {
    let mut rng = CounterRng::from_seed(7);
    (0..n)
        .map(|j| VlItem {
            global_id: j as u64,
            images: (0..cfg.vl_images)
                .map(|_| {
                    (0..image_size * image_size * 3)
                        .map(|_| (rng.next_u64() >> 56) as u8)
                        .collect()
                })
                .collect(),
            question: cfg.vl_question.clone(),
            answer: cfg.vl_answer.clone(),
        })
        .collect()
}

/// Two training steps of a fresh policy; the peak of the second. With `cfg.lora_rank` the policy is built
/// as a LoRA run builds it ([`PolicyBundle::init_lora`], every projection adapted) and trains what the
/// trainer trains ([`params_of`]); a preset's own VLM config is then used.
fn measure(policy_cfg: &PolicyConfig, vlm: &Qwen25VlConfig, cfg: &MemoryConfig) -> Measured {
    let (policy, params): (BridgePolicy, Vec<(String, Var)>) = match cfg.lora_rank {
        Some(rank) => {
            let lora = LoraConfig {
                rank,
                alpha: rank as f64,
                targets: LoraTarget::ALL.to_vec(),
            };
            let bundle =
                PolicyBundle::init_lora(policy_cfg.clone(), None, Some(lora), 0, &Device::Cpu).unwrap();
            let params = params_of(&bundle).unwrap();
            (bundle.policy, params)
        }
        None => {
            let varmap = VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
            let chat = small_chat_tokenizer(vlm).unwrap();
            let policy = BridgePolicy::new(
                vb,
                vlm,
                NameLayout::Flat,
                policy_cfg.clone(),
                chat,
                ImageProcessor::default(),
            )
            .unwrap();
            let params = varmap
                .data()
                .lock()
                .unwrap()
                .iter()
                .map(|(n, v)| (n.clone(), v.clone()))
                .collect();
            (policy, params)
        }
    };
    let mut opt = AdamW::new(params, AdamWConfig::default()).unwrap();
    let samples = synthetic_samples(cfg.batch, policy_cfg.horizon, policy_cfg.image_size, 0);
    let vl = vl_items(cfg.vl_batch, policy_cfg.image_size, cfg);
    let settings = DrawSettings {
        seed: 0,
        kv_repeat: cfg.kv_repeat,
        supervise: ComponentSet::ALL,
        binding: Some(Binding::default()),
    };
    let b_global = (cfg.batch + cfg.vl_batch) as f64;
    let mut step = |it: u64| {
        let _autocast = autocast(cfg.precision.compute_dtype());
        let (grads, ..) = micro_step(
            &policy,
            opt.params(),
            &samples,
            &vl,
            it,
            &settings,
            1.0,
            1.0 / b_global,
        )
        .unwrap();
        let report = opt.step_clipped(&grads, 1e-4, Some(1.0)).unwrap();
        assert!(report.applied, "step {it} was not applied");
    };
    step(0);
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    step(1);
    Measured {
        before,
        peak: PEAK.load(Ordering::Relaxed),
    }
}

fn mib(b: u64) -> f64 {
    b as f64 / (1u64 << 20) as f64
}

fn report(name: &str, e: &MemoryEstimate, m: &Measured) -> f64 {
    let b = &e.breakdown;
    let ratio = e.peak_bytes as f64 / m.peak as f64;
    println!(
        "{name}: predicted {:.1} MiB (weights {:.1}, master weights {:.1}, moments {:.1}, gradients {:.1}, activations {:.1}, \
         workspace {:.1}; peak in {}) vs measured {:.1} MiB ({:.1} before the step): {:+.1} %",
        mib(e.peak_bytes),
        mib(b.weights),
        mib(b.master_weights),
        mib(b.moments),
        mib(b.gradients),
        mib(b.activations),
        mib(b.workspace),
        e.peak_phase,
        mib(m.peak as u64),
        mib(m.before as u64),
        100.0 * (ratio - 1.0)
    );
    for (part, bytes) in &e.activation_parts {
        println!("  activations/{part}: {:.1} MiB", mib(*bytes));
    }
    ratio
}

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn check(name: &str, policy_cfg: &PolicyConfig, vlm: &Qwen25VlConfig, cfg: MemoryConfig) {
    let _one = one_at_a_time();
    let cfg = MemoryConfig {
        threads: candle_core::utils::get_num_threads(),
        ..cfg
    };
    let e = estimate(policy_cfg, vlm, &cfg).unwrap();
    let m = measure(policy_cfg, vlm, &cfg);
    let ratio = report(name, &e, &m);
    assert!(
        (0.85..=1.15).contains(&ratio),
        "{name}: predicted {} bytes, measured {} (ratio {ratio:.3})",
        e.peak_bytes,
        m.peak
    );
}

fn preset(name: &str) -> (PolicyConfig, Qwen25VlConfig) {
    (
        PolicyConfig::preset(name).unwrap(),
        Qwen25VlConfig::preset(name).unwrap(),
    )
}

/// Every measured case, smallest first, in one test: the GEMMs keep their packing buffers between calls,
/// grown to the largest operand packed so far, so a case measured after a larger one would carry the larger
/// one's. The `tiny` cases are sized so that the few MiB a smaller case leaves behind stay well inside the
/// tolerance.
#[test]
fn every_step_peak_is_predicted() {
    let tiny = preset("tiny");
    let sim_s = preset("sim-s");
    let cases = [
        (
            "tiny b4 r2 vl4",
            &tiny,
            MemoryConfig {
                batch: 4,
                kv_repeat: 2,
                vl_batch: 4,
                ..MemoryConfig::default()
            },
        ),
        // candle autocast as training runs it on a GPU: bf16 copies of every product's operands.
        (
            "tiny bf16 b8 r4",
            &tiny,
            MemoryConfig {
                batch: 8,
                precision: Precision::Bf16,
                ..MemoryConfig::default()
            },
        ),
        ("tiny b8 r4", &tiny, MemoryConfig::default()),
        // The LLM frozen (no gradients, no moments), adapters on its seven projections.
        (
            "tiny lora4 b8 r4",
            &tiny,
            MemoryConfig {
                lora_rank: Some(4),
                ..MemoryConfig::default()
            },
        ),
        // Under autocast a frozen base is an f32 variable beside the bf16 copy its product reads.
        (
            "sim-s lora8 bf16 b2 r4",
            &sim_s,
            MemoryConfig {
                lora_rank: Some(8),
                precision: Precision::Bf16,
                batch: 2,
                ..MemoryConfig::default()
            },
        ),
        ("sim-s b8 r4", &sim_s, MemoryConfig::default()),
    ];
    for (name, (p, v), cfg) in cases {
        check(name, p, v, cfg);
    }
    // One sample (four draws) keeps the mid-size case near a minute on one core.
    let (p, v) = mid_size();
    let cfg = MemoryConfig {
        batch: 1,
        ..MemoryConfig::default()
    };
    check("mid b1 r4", &p, &v, cfg);
}

/// A policy between `sim-s` and `bridge-4b`: bridge-4b's geometry (224 px views, 128-wide heads, GQA 4:1,
/// M-RoPE sections, a windowed and a full-attention vision block) at widths of 512 (ViT, expert) and 1024
/// (LLM), 4 LLM layers and a 4,096-row vocabulary.
fn mid_size() -> (PolicyConfig, Qwen25VlConfig) {
    let (mut p, mut v) = preset("bridge-4b");
    v.vision.depth = 2;
    v.vision.fullatt_block_indexes = vec![1];
    v.vision.hidden_size = 512;
    v.vision.intermediate_size = 1368;
    v.vision.num_heads = 8;
    v.vision.out_hidden_size = 1024;
    let t = &mut v.text;
    t.hidden_size = 1024;
    t.intermediate_size = 2816;
    t.num_hidden_layers = 4;
    t.num_attention_heads = 8;
    t.num_key_value_heads = 2;
    t.vocab_size = 4096;
    // The special tokens at the top of the vocabulary, as the small tokenizer lays them out.
    let top = t.vocab_size as u32;
    (v.image_token_id, v.video_token_id) = (top - 2, top - 1);
    (v.vision_start_token_id, v.vision_end_token_id) = (top - 4, top - 3);
    v.eos_token_ids = vec![top - 5];
    (p.expert_width, p.expert_mlp) = (512, 2048);
    (p, v)
}

/// bridge-4b's own shapes (its 151,936-row vocabulary included) cut to two vision blocks and two LLM
/// layers, at 112 px views: about 17 GB and several minutes, so by hand
/// (`cargo test --test memory -- --ignored`). Its peak is in the optimizer (the embedding's AdamW
/// temporaries).
#[test]
#[ignore]
fn bridge_4b_two_layer_clone_peak_is_predicted() {
    let (mut p, mut v) = preset("bridge-4b");
    v.vision.depth = 2;
    v.vision.fullatt_block_indexes = vec![1];
    v.text.num_hidden_layers = 2;
    p.image_size = 112;
    let cfg = MemoryConfig {
        batch: 2,
        kv_repeat: 2,
        ..MemoryConfig::default()
    };
    check("bridge-4b 2-layer clone b2 r2", &p, &v, cfg);
}

#[test]
fn parameters_are_the_real_models_variables() {
    let _one = one_at_a_time();
    for name in ["tiny", "sim-s"] {
        let bundle = PolicyBundle::init(name, None, &Device::Cpu).unwrap();
        let real: BTreeMap<String, Vec<usize>> = bundle
            .varmap
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(n, v)| (n.clone(), v.dims().to_vec()))
            .collect();
        let (p, v) = preset(name);
        let ours: BTreeMap<String, Vec<usize>> = parameters(&p, &v)
            .unwrap()
            .0
            .into_iter()
            .map(|p| (p.name, p.shape))
            .collect();
        assert_eq!(ours, real, "{name}");
    }
}

#[test]
fn modelled_options_follow_the_standard_accounting() {
    let _one = one_at_a_time();
    let base_cfg = MemoryConfig::default();
    let base = estimate_preset("sim-s", &base_cfg).unwrap();
    let with = |cfg: MemoryConfig| estimate_preset("sim-s", &cfg).unwrap();
    let (trainable, total) = (base.params.trainable, base.params.total);
    assert_eq!(base.breakdown.moments, 8 * trainable);
    assert_eq!(base.breakdown.weights, 4 * total);
    assert!(base.modelled_only.is_empty());

    // ZeRO-1: the moments (and, in bf16, the f32 masters) divided over the ranks; f32 weights stay whole.
    let zero = with(MemoryConfig {
        world_size: 4,
        ..base_cfg.clone()
    });
    assert_eq!(zero.breakdown.moments, 8 * trainable / 4);
    assert_eq!(zero.breakdown.weights, base.breakdown.weights);
    assert_eq!(zero.breakdown.gradients, base.breakdown.gradients);
    // f32 sharding is what `optim.shard_state` runs; bf16 replicas with sharded masters are modelled only.
    assert!(zero.modelled_only.is_empty(), "{:?}", zero.modelled_only);
    let zero_bf16 = with(MemoryConfig {
        world_size: 4,
        precision: Precision::Bf16,
        ..base_cfg.clone()
    });
    assert_eq!(zero_bf16.breakdown.master_weights, 4 * trainable / 4);
    assert_eq!(zero_bf16.breakdown.weights, 2 * total);
    assert_eq!(zero_bf16.modelled_only, ["zero1_sharding"]);

    // Checkpointing: each expert layer keeps its input, one layer's activations are live at a time.
    let ckpt = with(MemoryConfig {
        checkpointing: true,
        ..base_cfg.clone()
    });
    let (p, v) = preset("sim-s");
    let layers = v.text.num_hidden_layers as u64;
    let rows = (base_cfg.batch * base_cfg.kv_repeat * 3 * p.horizon) as u64;
    let row_bytes = 4 * rows * p.expert_width as u64;
    let full = base.activation_parts["expert"];
    let one_layer = (full - row_bytes) / layers; // all but the final norm
    assert_eq!(
        ckpt.activation_parts["expert"],
        layers * row_bytes + one_layer + row_bytes
    );
    assert!(ckpt.breakdown.activations < base.breakdown.activations / 2);
    assert_eq!(ckpt.modelled_only, ["checkpointing"]);

    // LoRA: the LLM frozen, rank-r adapters A (r × in) and B (out × r) on its seven projections of every
    // layer, counted here from the real weights' shapes.
    let r = 8;
    let lora = with(MemoryConfig {
        lora_rank: Some(r),
        ..base_cfg.clone()
    });
    let (params, _) = parameters(&p, &v).unwrap();
    let projections = [
        "q_proj",
        "k_proj",
        "v_proj",
        "o_proj",
        "gate_proj",
        "up_proj",
        "down_proj",
    ];
    let adapters: u64 = params
        .iter()
        .filter(|q| q.name.starts_with("model.layers.") && q.name.ends_with(".weight"))
        .filter(|q| projections.iter().any(|j| q.name.contains(&format!(".{j}."))))
        .map(|q| (r * (q.shape[0] + q.shape[1])) as u64)
        .sum();
    let llm: u64 = params
        .iter()
        .filter(|q| q.name.starts_with("model.") || q.name.starts_with("lm_head."))
        .map(|q| q.elems())
        .sum();
    assert_eq!(lora.params.adapters, adapters);
    assert_eq!(lora.params.trainable, total - llm + adapters);
    assert_eq!(lora.breakdown.moments, 8 * lora.params.trainable);
    // Everything trainable gets a gradient (the vision tower, the expert, the adapters), the LLM none.
    assert_eq!(lora.breakdown.gradients, 4 * lora.params.trainable);
    // LoRA is what the code runs (`tiny_lora_step_peak_is_predicted` measures it), not modelled only.
    assert!(lora.modelled_only.is_empty(), "{:?}", lora.modelled_only);
}

#[test]
fn bad_configurations_name_the_flag() {
    let _one = one_at_a_time();
    for (cfg, flag) in [
        (
            MemoryConfig {
                kv_repeat: 0,
                ..MemoryConfig::default()
            },
            "--kv-repeat",
        ),
        (
            MemoryConfig {
                world_size: 0,
                ..MemoryConfig::default()
            },
            "--world-size",
        ),
        (
            MemoryConfig {
                lora_rank: Some(0),
                ..MemoryConfig::default()
            },
            "--lora",
        ),
        (
            MemoryConfig {
                batch: 0,
                ..MemoryConfig::default()
            },
            "--batch",
        ),
    ] {
        let err = estimate_preset("tiny", &cfg).unwrap_err().to_string();
        assert!(err.contains(flag), "{err}");
    }
    let err = estimate_preset("huge", &MemoryConfig::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("huge"), "{err}");
}
