//! LoRA against the plain path: a fresh adapter changes no output bit; the adapters' gradients equal those of
//! the explicit composite `W + (alpha/r)·B·A` built from plain candle ops; the frozen base weights get no
//! gradient while every adapter, the vision tower and the expert do; merging (as `serve` loads a checkpoint)
//! gives the adapted outputs; the parameter counts the README quotes.

use bridgevla_actions::{ComponentSet, NormMode, NormStatsFile, Normalizer};
use bridgevla_model::layers::{Linear, LoraConfig, LoraLinear, LoraTarget};
use bridgevla_model::policy::{
    BridgePolicy, ChunkRequest, PolicyBundle, inference_policy, parameter_count, preset_config,
};
use bridgevla_model::qwen2_5_vl::{NameLayout, Qwen25Vl, Qwen25VlConfig};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

/// Deterministic values in [-1, 1) (a 64-bit LCG).
fn values(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

fn tensor(shape: &[usize], seed: u64, dtype: DType) -> Tensor {
    let t = Tensor::from_vec(values(shape.iter().product(), seed), shape, &Device::Cpu).unwrap();
    t.to_dtype(dtype).unwrap()
}

/// Rank 4 with alpha 8: a scale of 2, so a missing or doubled scale shows.
fn lora(targets: &[LoraTarget]) -> LoraConfig {
    LoraConfig {
        rank: 4,
        alpha: 8.0,
        targets: targets.to_vec(),
    }
}

fn max_rel_diff(a: &Tensor, b: &Tensor) -> f64 {
    let a = a
        .flatten_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    let b = b
        .flatten_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max) / scale
}

fn bits(t: &Tensor) -> Vec<u32> {
    t.flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

/// Sets every adapter's B to nonzero values (a fresh B is zero, which would leave A without a gradient and
/// the adapted model equal to the base): what a few training steps do.
fn train_adapters(bundle: &PolicyBundle) {
    let vars = bundle.varmap.data().lock().unwrap();
    for (i, (name, var)) in vars.iter().enumerate() {
        if name.ends_with(".lora_b") {
            let v = tensor(var.dims(), 100 + i as u64, DType::F32)
                .affine(0.05, 0.)
                .unwrap();
            var.set(&v).unwrap();
        }
    }
}

fn prompt_logits(policy: &BridgePolicy, views: &[&[u8]]) -> Tensor {
    let prefix = policy.prefix(views, "put the cup into the bowl").unwrap();
    policy.vlm.forward_logits(&prefix).unwrap()
}

fn view(s: usize, seed: usize) -> Vec<u8> {
    (0..s * s * 3)
        .map(|i| ((i * 7 + seed * 31) % 251) as u8)
        .collect()
}

#[test]
fn a_fresh_adapter_changes_no_output_bit() {
    let cfg = preset_config("tiny").unwrap();
    let dev = Device::Cpu;
    let plain = PolicyBundle::init_config(cfg.clone(), None, 5, &dev).unwrap();
    let adapted = PolicyBundle::init_lora(cfg, None, Some(lora(&LoraTarget::ALL)), 5, &dev).unwrap();
    let names: Vec<String> = adapted.varmap.data().lock().unwrap().keys().cloned().collect();
    // Two decoder layers × seven projections × (A, B), each under its layer's own prefix.
    assert_eq!(names.iter().filter(|n| n.ends_with(".lora_a")).count(), 14);
    assert!(
        names.iter().any(|n| n == "model.layers.1.mlp.down_proj.lora_b"),
        "{names:?}"
    );
    let a = view(56, 3);
    let views: [&[u8]; 3] = [&a, &a, &a];
    assert_eq!(
        bits(&prompt_logits(&adapted.policy, &views)),
        bits(&prompt_logits(&plain.policy, &views))
    );
    let req = [ChunkRequest {
        views,
        prompt: "put the cup into the bowl",
        state: None,
    }];
    let n = Normalizer::new(NormStatsFile::default(), NormMode::Quantile);
    let x = adapted.policy.predict(&req, &n, 7, true).unwrap();
    let y = plain.policy.predict(&req, &n, 7, true).unwrap();
    assert_eq!(
        (&x[0].eef6d, &x[0].gripper, &x[0].wrist3d),
        (&y[0].eef6d, &y[0].gripper, &y[0].wrist3d)
    );
}

/// `Σ r ⊙ f(x)` and its gradients with respect to x, A and B (vars), W and bias plain tensors.
fn grads_of(
    dtype: DType,
    f: impl Fn(&Tensor, &Tensor, &Tensor, &Tensor, &Tensor) -> Tensor,
) -> (Vec<Tensor>, bool) {
    let (rows, d_in, d_out, r) = (6, 9, 7, 3);
    let w = tensor(&[d_out, d_in], 1, dtype);
    let bias = tensor(&[d_out], 2, dtype);
    let vars: Vec<Var> = [(vec![rows, d_in], 3), (vec![r, d_in], 4), (vec![d_out, r], 5)]
        .iter()
        .map(|(shape, seed)| Var::from_tensor(&tensor(shape, *seed, dtype)).unwrap())
        .collect();
    let (x, a, b) = (vars[0].as_tensor(), vars[1].as_tensor(), vars[2].as_tensor());
    let y = f(x, &w, &bias, a, b);
    let weights = tensor(y.dims(), 6, dtype);
    let grads = (y * weights).unwrap().sum_all().unwrap().backward().unwrap();
    let base_has_grad = grads.get(&w).is_some() || grads.get(&bias).is_some();
    (
        vars.iter().map(|v| grads.get(v).unwrap().clone()).collect(),
        base_has_grad,
    )
}

#[test]
fn adapter_gradients_equal_those_of_the_explicit_composite() {
    let scale = 2.0 / 3.0; // alpha 2, rank 3
    let adapted = |x: &Tensor, w: &Tensor, bias: &Tensor, a: &Tensor, b: &Tensor| {
        let mut lin = LoraLinear::from(Linear::from_weights(w.clone(), Some(bias.clone())));
        lin.set_adapter(a.clone(), b.clone(), scale);
        lin.forward(x).unwrap()
    };
    // Plain candle ops: y = x · (W + s·B·A)ᵀ + bias.
    let composite = |x: &Tensor, w: &Tensor, bias: &Tensor, a: &Tensor, b: &Tensor| {
        let w_eff = (w + b.matmul(a).unwrap().affine(scale, 0.).unwrap()).unwrap();
        x.matmul(&w_eff.t().unwrap())
            .unwrap()
            .broadcast_add(bias)
            .unwrap()
    };
    // f64 runs candle's matmul, f32 our GEMM with its own backward (which also skips the frozen base).
    for (dtype, tol) in [(DType::F64, 1e-13), (DType::F32, 1e-6)] {
        let (got, base_has_grad) = grads_of(dtype, adapted);
        let (want, _) = grads_of(dtype, composite);
        for (name, (g, w)) in ["x", "lora_a", "lora_b"].iter().zip(got.iter().zip(&want)) {
            let d = max_rel_diff(g, w);
            assert!(d < tol, "{dtype:?} ∂{name}: max relative difference {d}");
        }
        if dtype == DType::F32 {
            assert!(!base_has_grad, "the frozen base weight or bias got a gradient");
        }
    }
}

/// Flow matching on two draws plus next-token prediction on a VL sample, as training combines them.
fn policy_loss(policy: &BridgePolicy) -> Tensor {
    let s = policy.cfg.image_size;
    let (a, blank) = (view(s, 1), vec![0u8; s * s * 3]);
    let p0 = policy.prefix(&[&a, &blank, &blank], "open the drawer").unwrap();
    let (p1, labels) = policy
        .vl_prefix(&[&a], "what is in the drawer?", "a cup")
        .unwrap();
    let (ctx, hidden) = policy.context_with_hidden(&[p0, p1]).unwrap();
    let mut all_labels = vec![vec![None; hidden.dim(1).unwrap()], labels];
    all_labels[1].resize(hidden.dim(1).unwrap(), None);
    let k = policy.cfg.horizon;
    let comp =
        |seed: u64| -> [Tensor; 3] { [6, 12, 2].map(|d| tensor(&[2, k, d], seed + d as u64, DType::F32)) };
    let tau = Tensor::new(&[0.3f32, 0.7], &Device::Cpu).unwrap();
    let fm = policy
        .suffix
        .flow_loss(
            &ctx,
            &comp(10),
            &comp(20),
            &tau,
            &vec![vec![false; k]; 2],
            &[ComponentSet::ALL; 2],
        )
        .unwrap();
    let ntp = policy.next_token_loss(&hidden, &all_labels).unwrap();
    (fm.per_draw.mean_all().unwrap() + ntp).unwrap()
}

/// Which variables got a nonzero gradient where they should not, or none where they should; and whether a
/// projection weight or bias the LLM holds (frozen under LoRA) got any gradient or is tracked at all.
fn gradient_mismatches(bundle: &PolicyBundle) -> (Vec<String>, usize) {
    let grads = policy_loss(&bundle.policy).backward().unwrap();
    let vars = bundle.varmap.data().lock().unwrap();
    let mut wrong = Vec::new();
    for (name, var) in vars.iter() {
        let g = grads.get(var.as_tensor());
        let nonzero =
            g.is_some_and(|g| g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0);
        if bundle.is_trainable(name) != nonzero {
            wrong.push(format!(
                "{name} (trainable {}, gradient {nonzero})",
                bundle.is_trainable(name)
            ));
        }
    }
    // A clone of a layer holds the very tensors the model multiplies by (the same ids).
    let mut frozen = 0;
    for (i, layer) in bundle.policy.vlm.text.layers().iter().enumerate() {
        let mut layer = layer.clone();
        for (module, target, lin) in layer.projections_mut() {
            for t in lin.base().weight().into_iter().chain(lin.base().bias()) {
                if bundle.lora.is_some() {
                    frozen += 1;
                    if t.track_op() || grads.get(t).is_some() {
                        wrong.push(format!(
                            "layer {i} {module}.{} base (frozen) got a gradient",
                            target.name()
                        ));
                    }
                }
            }
        }
    }
    (wrong, frozen)
}

#[test]
fn every_adapter_gets_a_gradient_and_the_frozen_base_none() {
    for preset in ["tiny", "sim-s"] {
        let cfg = preset_config(preset).unwrap();
        let dev = Device::Cpu;
        let plain = PolicyBundle::init_config(cfg.clone(), None, 2, &dev).unwrap();
        let (wrong, _) = gradient_mismatches(&plain);
        assert!(wrong.is_empty(), "{preset} without LoRA: {wrong:?}");
        let adapted = PolicyBundle::init_lora(cfg, None, Some(lora(&LoraTarget::ALL)), 2, &dev).unwrap();
        train_adapters(&adapted);
        let (wrong, frozen) = gradient_mismatches(&adapted);
        assert!(wrong.is_empty(), "{preset} with LoRA: {wrong:?}");
        // Four layers (sim-s) or two (tiny) × seven weights and three biases (q, k, v).
        assert_eq!(frozen, adapted.policy.vlm.text.layers().len() * 10, "{preset}");
        let vars = adapted.varmap.data().lock().unwrap();
        let trainable = vars.keys().filter(|n| adapted.is_trainable(n)).count();
        let adapters = vars.keys().filter(|n| n.contains(".lora_")).count();
        assert_eq!(adapters, adapted.policy.vlm.text.layers().len() * 14, "{preset}");
        assert!(
            trainable > adapters && trainable < vars.len(),
            "{preset}: {trainable} of {}",
            vars.len()
        );
    }
}

#[test]
fn every_bridge_4b_adapter_gets_a_gradient_on_a_two_layer_clone() {
    // SPEC §11: Qwen2.5-VL-3B's shapes with two LLM layers (and two vision blocks, unused by a text prompt).
    let mut cfg = Qwen25VlConfig::qwen2_5_vl_3b();
    cfg.vision.depth = 2;
    cfg.vision.fullatt_block_indexes = vec![1];
    cfg.text.num_hidden_layers = 2;
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let mut model = Qwen25Vl::new(vb.clone(), &cfg, NameLayout::Flat).unwrap();
    let attached = model
        .text
        .attach_lora(vb.pp("model"), &lora(&LoraTarget::ALL))
        .unwrap();
    assert_eq!(attached, 14);
    let adapters: Vec<(String, Var)> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .filter(|(n, _)| n.contains(".lora_"))
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    for (i, (name, var)) in adapters.iter().enumerate() {
        if name.ends_with(".lora_b") {
            var.set(&tensor(var.dims(), i as u64, DType::F32).affine(0.05, 0.).unwrap())
                .unwrap();
        }
    }
    let ids: Vec<u32> = (0..12).map(|i| 100 + 37 * i).collect();
    let prefix = model.prefix(&ids, None, &[]).unwrap();
    let logits = model.forward_logits(&prefix).unwrap().squeeze(0).unwrap();
    let targets = Tensor::new(&ids[1..], &Device::Cpu).unwrap();
    let loss =
        candle_nn::loss::cross_entropy(&logits.narrow(0, 0, ids.len() - 1).unwrap(), &targets).unwrap();
    let grads = loss.backward().unwrap();
    let missing: Vec<&String> = adapters
        .iter()
        .filter(|(_, v)| {
            !grads
                .get(v.as_tensor())
                .is_some_and(|g| g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0)
        })
        .map(|(n, _)| n)
        .collect();
    assert_eq!(adapters.len(), 28);
    assert!(missing.is_empty(), "no gradient reached {missing:?}");
}

#[test]
fn merged_adapters_give_the_adapted_outputs_and_serve_loads_them() {
    let dev = Device::Cpu;
    let cfg = preset_config("tiny").unwrap();
    let some = [LoraTarget::QProj, LoraTarget::VProj, LoraTarget::DownProj];
    let bundle = PolicyBundle::init_lora(cfg, None, Some(lora(&some)), 4, &dev).unwrap();
    let base = prompt_logits(&bundle.policy, &[&view(56, 2)]);
    train_adapters(&bundle);
    let adapted = prompt_logits(&bundle.policy, &[&view(56, 2)]);
    let mut merged_vlm = bundle.policy.vlm.clone();
    assert_eq!(merged_vlm.text.merge_lora().unwrap(), 6);
    let prefix = bundle
        .policy
        .prefix(&[&view(56, 2)], "put the cup into the bowl")
        .unwrap();
    let merged = merged_vlm.forward_logits(&prefix).unwrap();
    // f32: x·Wᵀ + s·(x·Aᵀ)·Bᵀ against x·(W + s·B·A)ᵀ differ by rounding alone.
    let d = max_rel_diff(&merged, &adapted);
    assert!(d < 1e-5, "merged vs adapted: {d}");
    assert!(
        max_rel_diff(&base, &adapted) > 1e-3,
        "the adapters changed nothing"
    );

    // A checkpoint keeps `lora.json` and the adapters; the server's loader merges them.
    let dir = tempfile_dir("merge");
    bundle.save(&dir, None).unwrap();
    let st = candle_core::safetensors::load(dir.join("model.safetensors"), &dev).unwrap();
    assert!(st.contains_key("model.layers.0.self_attn.q_proj.lora_a"));
    assert!(!st.contains_key("model.layers.0.self_attn.k_proj.lora_a"));
    let reloaded = PolicyBundle::load(&dir, &dev).unwrap();
    assert_eq!(reloaded.lora, bundle.lora);
    assert_eq!(
        bits(&prompt_logits(&reloaded.policy, &[&view(56, 2)])),
        bits(&adapted)
    );
    let served = inference_policy(&dir, &dev).unwrap();
    let a = view(56, 2);
    let req = [ChunkRequest {
        views: [&a, &a, &a],
        prompt: "put the cup into the bowl",
        state: None,
    }];
    let n = Normalizer::new(NormStatsFile::default(), NormMode::Quantile);
    let x = bundle.policy.predict(&req, &n, 3, false).unwrap();
    let y = served.predict(&req, &n, 3, false).unwrap();
    let diff = x[0]
        .eef6d
        .iter()
        .zip(&y[0].eef6d)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // The same bound as the plain policy's trainable-vs-memory-mapped test (fused kernels there too).
    assert!(diff < 1e-4, "served vs adapted: {diff}");

    // A checkpoint's adapters cannot be silently dropped or reshaped.
    let err = PolicyBundle::load_lora(&dir, None, 0, &dev)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("lora.json"), "{err}");
    std::fs::write(
        dir.join("lora.json"),
        r#"{"rank": 0, "alpha": 1.0, "targets": ["q_proj"]}"#,
    )
    .unwrap();
    let err = inference_policy(&dir, &dev).err().unwrap().to_string();
    assert!(err.contains("lora.json") && err.contains("rank"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn tempfile_dir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("bridgevla-lora-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn parameter_counts_match_the_built_policy_and_the_readme() {
    let dev = Device::Cpu;
    let all = LoraConfig {
        rank: 16,
        alpha: 16.0,
        targets: LoraTarget::ALL.to_vec(),
    };
    // The shape-only count against a real bundle's variables.
    let bundle =
        PolicyBundle::init_lora(preset_config("tiny").unwrap(), None, Some(all.clone()), 0, &dev).unwrap();
    let vars = bundle.varmap.data().lock().unwrap();
    let total: usize = vars.values().map(|v| v.elem_count()).sum();
    let trainable: usize = vars
        .iter()
        .filter(|(n, _)| bundle.is_trainable(n))
        .map(|(_, v)| v.elem_count())
        .sum();
    let count = parameter_count("tiny", Some(&all)).unwrap();
    assert_eq!((count.total, count.trainable), (total, trainable));
    for preset in ["sim-s", "bridge-4b"] {
        let plain = parameter_count(preset, None).unwrap();
        let lora = parameter_count(preset, Some(&all)).unwrap();
        // Adapters: r·(in + out) per projection, seven per decoder layer.
        let t = &Qwen25VlConfig::preset(preset).unwrap().text;
        let (h, m, q, kv) = (
            t.hidden_size,
            t.intermediate_size,
            t.num_attention_heads * t.head_dim(),
            t.num_key_value_heads * t.head_dim(),
        );
        let per_layer = 16 * ((h + q) + 2 * (h + kv) + (q + h) + 2 * (h + m) + (m + h));
        assert_eq!(
            lora.total,
            plain.total + t.num_hidden_layers * per_layer,
            "{preset}"
        );
        assert!(lora.trainable < plain.total / 2, "{preset}: {lora:?}");
        println!(
            "{preset}: {} parameters, {} trainable at LoRA rank 16 ({} in adapters)",
            plain.total,
            lora.trainable,
            t.num_hidden_layers * per_layer
        );
    }
}
