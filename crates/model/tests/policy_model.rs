//! The whole tiny policy: views + instruction → prefix → chunk; batching right-padded prefixes changes
//! nothing; every trainable tensor of the `tiny` preset gets a gradient from flow matching plus next-token
//! prediction.

use bridgevla_actions::{Component, ComponentSet};
use bridgevla_model::policy::tokenizer::small_chat_tokenizer;
use bridgevla_model::policy::{BridgePolicy, PolicyConfig};
use bridgevla_model::qwen2_5_vl::config::Qwen25VlConfig;
use bridgevla_model::qwen2_5_vl::model::NameLayout;
use bridgevla_model::qwen2_5_vl::processor::ImageProcessor;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

fn tiny() -> (VarMap, BridgePolicy) {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let vlm = Qwen25VlConfig::tiny();
    let chat = small_chat_tokenizer(&vlm).unwrap();
    let cfg = PolicyConfig::preset("tiny").unwrap();
    let policy = BridgePolicy::new(vb, &vlm, NameLayout::Flat, cfg, chat, ImageProcessor::default()).unwrap();
    (varmap, policy)
}

fn view(seed: u8) -> Vec<u8> {
    (0..56 * 56 * 3)
        .map(|i| ((i * 7 + seed as usize * 31) % 251) as u8)
        .collect()
}

fn noise(b: usize, k: usize, seed: f32) -> [Tensor; 3] {
    let t = |d: usize, s: f32| {
        Tensor::arange(0f32, (b * k * d) as f32, &Device::Cpu)
            .unwrap()
            .affine(0.37, s as f64)
            .unwrap()
            .sin()
            .unwrap()
            .reshape((b, k, d))
            .unwrap()
    };
    [t(6, seed), t(12, seed + 1.0), t(2, seed + 2.0)]
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

#[test]
fn views_and_prompt_become_a_chunk_and_padding_changes_nothing() {
    let (_vm, policy) = tiny();
    let (a, b, blank) = (view(1), view(2), vec![0u8; 56 * 56 * 3]);
    let p0 = policy.prefix(&[&a, &blank, &blank], "open the drawer").unwrap();
    let p1 = policy
        .prefix(
            &[&b, &a, &b],
            "put the red cup into the bowl, then close the microwave",
        )
        .unwrap();
    assert!(
        p1.positions.len() > p0.positions.len(),
        "different prompt lengths exercise padding"
    );
    let k = policy.cfg.horizon;
    let targets: ComponentSet = [Component::Eef6d, Component::Gripper].into_iter().collect();
    let ctx = policy.context(&[p0.clone(), p1.clone()]).unwrap();
    // The K/V alone (the last layer stops at them) are those of the full forward, to the bit.
    let (full, _) = policy.context_with_hidden(&[p0.clone(), p1]).unwrap();
    assert_eq!(ctx.kv.len(), full.kv.len());
    for (a, b) in ctx.kv.iter().zip(&full.kv) {
        assert_eq!(max_abs_diff(&a.k, &b.k), 0.0);
        assert_eq!(max_abs_diff(&a.v, &b.v), 0.0);
    }
    let both = policy.sample(&ctx, &noise(2, k, 0.0), targets).unwrap();
    assert_eq!(both[1].dims(), &[2, k, 12]);
    assert!(
        both[1]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .all(|v| v.is_finite())
    );
    // Sample 0 alone, with no padding: the same chunk.
    let ctx0 = policy.context(&[p0]).unwrap();
    let n = noise(2, k, 0.0).map(|t| t.narrow(0, 0, 1).unwrap());
    let alone = policy.sample(&ctx0, &n, targets).unwrap();
    for c in 1..3 {
        let d = max_abs_diff(&both[c].narrow(0, 0, 1).unwrap(), &alone[c]);
        assert!(d < 1e-5, "component {c}: padded batch differs by {d}");
    }
}

/// One vision-tower pass over a batch gives each sample the prefix it gets alone: the same positions and
/// (up to summation order in the larger products) the same embeddings, for samples with different prompts
/// and numbers of views.
#[test]
fn a_batch_of_prefixes_is_each_prefix_alone() {
    let (_vm, policy) = tiny();
    let (a, b, c) = (view(1), view(2), view(3));
    let samples: [(&[&[u8]], &str); 3] = [
        (&[&a, &b, &c], "open the drawer"),
        (&[&c], "put the red cup into the bowl"),
        (&[&b, &a], "close the microwave"),
    ];
    let batch = policy.prefixes(&samples).unwrap();
    assert_eq!(batch.len(), 3);
    for (i, (views, prompt)) in samples.iter().enumerate() {
        let alone = policy.prefix(views, prompt).unwrap();
        assert_eq!(batch[i].positions, alone.positions, "sample {i}");
        assert_eq!(batch[i].next_position, alone.next_position, "sample {i}");
        let d = max_abs_diff(&batch[i].embeds, &alone.embeds);
        assert!(d < 1e-5, "sample {i}: batched prefix differs by {d}");
    }
    // The image rows really hold the images: another view changes the sample's prefix.
    let other = policy
        .prefixes(&[(&[&b], "put the red cup into the bowl")])
        .unwrap();
    let d = max_abs_diff(&other[0].embeds, &batch[1].embeds);
    assert!(d > 1e-4, "the view does not reach the prefix");
}

#[test]
fn every_trainable_tensor_of_tiny_and_sim_s_gets_a_gradient() {
    for (preset, state) in [("tiny", false), ("sim-s", false), ("tiny", true)] {
        gradient_coverage(preset, state);
    }
}

fn gradient_coverage(preset: &str, state: bool) {
    let mut cfg = bridgevla_model::policy::preset_config(preset).unwrap();
    cfg.state_input = state;
    let bridgevla_model::policy::PolicyBundle { policy, varmap, .. } =
        bridgevla_model::policy::PolicyBundle::init_config(cfg, None, 0, &Device::Cpu).unwrap();
    let s = policy.cfg.image_size;
    let a: Vec<u8> = (0..s * s * 3).map(|i| ((i * 7 + 93) % 251) as u8).collect();
    let blank = vec![0u8; s * s * 3];
    let p0 = policy
        .prefix(&[&a, &a, &a], "hang the left mug on the mug holder")
        .unwrap();
    let p1 = policy
        .prefix(&[&a, &blank, &blank], "wipe the microwave top from left to right")
        .unwrap();
    let ids_len = p1.positions.len();
    let (mut ctx, hidden) = policy.context_with_hidden(&[p0, p1]).unwrap();
    // A robot sample with a state and a human one without (a policy without state input ignores both).
    let pose = bridgevla_actions::Pose::from_xyz_euler([0.3, -0.2, 0.5], [0.1, 0.2, 0.3]);
    let robot = bridgevla_actions::robot_state(&pose, &pose.inverse(), [1.0, 0.0]);
    policy.attach_state(&mut ctx, &[Some(robot), None]).unwrap();
    assert_eq!(ctx.state.is_some(), state);
    let k = policy.cfg.horizon;
    let ctx = ctx.repeat(2).unwrap();
    let targets = vec![
        ComponentSet::ALL,
        [Component::Wrist3d, Component::Gripper].into_iter().collect(),
        [Component::Eef6d, Component::Gripper].into_iter().collect(),
        ComponentSet::single(Component::Wrist3d),
    ];
    let tau = Tensor::new(&[0.2f32, 0.4, 0.6, 0.8], &Device::Cpu).unwrap();
    let fm = policy
        .suffix
        .flow_loss(
            &ctx,
            &noise(4, k, 5.0),
            &noise(4, k, 9.0),
            &tau,
            &vec![vec![false; k]; 4],
            &targets,
        )
        .unwrap();
    // Sample 1 as a vision-language sample: its last few positions predict some tokens.
    let mut labels = vec![vec![None; hidden.dim(1).unwrap()]; 2];
    for (i, l) in labels[1].iter_mut().enumerate().take(ids_len).skip(ids_len - 4) {
        *l = Some((i % 250) as u32);
    }
    let ntp = policy.next_token_loss(&hidden, &labels).unwrap();
    let loss = (fm.per_draw.mean_all().unwrap() + ntp).unwrap();
    let grads = loss.backward().unwrap();
    let vars = varmap.data().lock().unwrap();
    let missing: Vec<&String> = vars
        .iter()
        .filter(|(_, v)| {
            !grads
                .get(v.as_tensor())
                .is_some_and(|g| g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0)
        })
        .map(|(n, _)| n)
        .collect();
    assert!(vars.len() > 50, "{preset}: {} tensors", vars.len());
    assert!(missing.is_empty(), "{preset}: no gradient reached {missing:?}");
    assert_eq!(
        vars.keys().any(|n| n.contains("state_proj")),
        state,
        "{preset}: the state projection exists exactly when the policy takes a state"
    );
}

#[test]
fn the_state_conditions_the_chunk_of_a_policy_that_takes_it_and_noise_scale_zero_is_deterministic() {
    use bridgevla_actions::{NormMode, NormStatsFile, Normalizer, Pose, robot_state};
    use bridgevla_model::policy::{ChunkRequest, PolicyBundle, preset_config};
    let identity = Normalizer::new(NormStatsFile::default(), NormMode::Quantile);
    let (a, blank) = (view(5), vec![0u8; 56 * 56 * 3]);
    let pose = |x: f64| Pose::from_xyz_euler([x, 0.1, 0.4], [0.0, 0.3, 0.0]);
    let state = |x: f64| Some(robot_state(&pose(x), &pose(-x), [0.0, 1.0]));
    let req = |s| ChunkRequest {
        views: [&a, &blank, &blank],
        prompt: "open the drawer",
        state: s,
    };
    let reqs = [req(state(0.3)), req(state(-0.2)), req(None)];
    for takes in [false, true] {
        let mut cfg = preset_config("tiny").unwrap();
        cfg.state_input = takes;
        let policy = PolicyBundle::init_config(cfg, None, 3, &Device::Cpu)
            .unwrap()
            .policy;
        // Each request alone, so that every one draws the same noise.
        let chunks: Vec<Vec<f64>> = reqs
            .iter()
            .map(|r| {
                policy
                    .predict(std::slice::from_ref(r), &identity, 11, false)
                    .unwrap()[0]
                    .eef6d
                    .clone()
            })
            .collect();
        if takes {
            assert_ne!(chunks[0], chunks[1], "another state, another chunk");
            assert_ne!(chunks[0], chunks[2], "a state against none");
        } else {
            assert!(
                chunks.iter().all(|c| c == &chunks[0]),
                "a policy without state input ignores it"
            );
        }
    }
    // Noise scaled to zero: the draw no longer depends on the seed.
    let mut policy = PolicyBundle::init("tiny", None, &Device::Cpu).unwrap().policy;
    let draw = |p: &bridgevla_model::policy::BridgePolicy, seed| {
        p.predict(&reqs[2..], &identity, seed, false).unwrap()
    };
    assert_ne!(draw(&policy, 1)[0].eef6d, draw(&policy, 2)[0].eef6d);
    policy.cfg.noise_scale = 0.0;
    assert_eq!(draw(&policy, 1)[0].eef6d, draw(&policy, 2)[0].eef6d);
}

#[test]
fn checkpoints_round_trip_and_init_reads_a_hub_folder() {
    use bridgevla_model::policy::PolicyBundle;
    let dev = Device::Cpu;
    let dir = std::env::temp_dir().join(format!("bridgevla-policy-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let a = PolicyBundle::init("tiny", None, &dev).unwrap();
    a.save(&dir, Some("{\"norm_stats\": {}}")).unwrap();
    let b = PolicyBundle::load(&dir, &dev).unwrap();
    assert_eq!(b.policy.cfg, a.policy.cfg);
    assert_eq!(b.vlm_config, a.vlm_config);
    let (va, vb) = (a.varmap.data().lock().unwrap(), b.varmap.data().lock().unwrap());
    assert_eq!(va.len(), vb.len());
    for (name, v) in va.iter() {
        let w = &vb[name];
        let (x, y): (Vec<f32>, Vec<f32>) = (
            v.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
            w.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
        );
        assert_eq!(x, y, "{name} changed through save/load");
    }
    drop((va, vb));
    // A missing tensor is named.
    let weights = dir.join("model.safetensors");
    let st = candle_core::safetensors::load(&weights, &dev).unwrap();
    let mut fewer = st.clone();
    fewer.remove("action.action_in_proj.eef6d.weight");
    candle_core::safetensors::save(&fewer, &weights).unwrap();
    let err = PolicyBundle::load(&dir, &dev).err().expect("missing tensor");
    assert!(
        err.to_string().contains("action.action_in_proj.eef6d.weight"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn init_takes_the_vlm_from_hub_folders_in_both_layouts() {
    use bridgevla_model::policy::PolicyBundle;
    let dev = Device::Cpu;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/qwen");
    for (folder, prefix) in [("tiny_flat", "model."), ("tiny_nested", "model.language_model.")] {
        let folder = root.join(folder);
        let bundle = PolicyBundle::init("tiny", Some(&folder), &dev).unwrap();
        let files = bridgevla_model::qwen2_5_vl::loader::weight_files(&folder).unwrap();
        let st = unsafe { candle_core::safetensors::MmapedSafetensors::multi(&files).unwrap() };
        let want = st
            .load(&format!("{prefix}layers.0.self_attn.q_proj.weight"), &dev)
            .unwrap();
        let vars = bundle.varmap.data().lock().unwrap();
        let got = vars["model.layers.0.self_attn.q_proj.weight"].as_tensor();
        let d = max_abs_diff(got, &want.to_dtype(DType::F32).unwrap());
        assert_eq!(d, 0.0, "{folder:?}");
        assert!(vars.keys().any(|k| k.starts_with("action.expert.")));
    }
    let err = PolicyBundle::init("huge", None, &dev)
        .err()
        .expect("unknown preset");
    assert!(err.to_string().contains("huge"), "{err}");
}

#[test]
fn predictions_are_unnormalized_and_asking_for_wrist3d_changes_nothing() {
    use bridgevla_actions::{NormMode, NormStats, NormStatsFile, Normalizer};
    use bridgevla_model::policy::ChunkRequest;
    let (_vm, policy) = tiny();
    let (a, blank) = (view(5), vec![0u8; 56 * 56 * 3]);
    let reqs = [
        ChunkRequest {
            views: [&a, &blank, &blank],
            prompt: "open the drawer",
            state: None,
        },
        ChunkRequest {
            views: [&a, &a, &a],
            prompt: "close the drawer",
            state: None,
        },
    ];
    let identity = Normalizer::new(NormStatsFile::default(), NormMode::Quantile);
    let mut stats = NormStatsFile::default();
    let s = |d: usize| NormStats {
        mean: vec![0.0; d],
        std: vec![1.0; d],
        q01: vec![-0.5; d],
        q99: vec![1.5; d],
        per_step: None,
    };
    stats.insert(Component::Eef6d, s(12));
    let scaled = Normalizer::new(stats, NormMode::Quantile);
    let plain = policy.predict(&reqs, &identity, 7, false).unwrap();
    let with_w = policy.predict(&reqs, &scaled, 7, true).unwrap();
    let k = policy.cfg.horizon;
    for (p, q) in plain.iter().zip(&with_w) {
        assert_eq!(p.eef6d.len(), k * 12);
        assert!(p.wrist3d.is_none());
        assert_eq!(q.wrist3d.as_ref().map(Vec::len), Some(k * 6));
        // Same draw; the statistics map y to (y + 1)/2·(2 + 1e-6) − 0.5, and the gripper to (y + 1)/2 both times.
        for (y, x) in p.eef6d.iter().zip(&q.eef6d) {
            assert!(
                (x - ((y + 1.0) / 2.0 * (2.0 + 1e-6) - 0.5)).abs() < 1e-5,
                "{y} -> {x}"
            );
        }
        assert_eq!(p.gripper, q.gripper);
    }
    // The seed decides the draw.
    let other = policy.predict(&reqs, &identity, 8, false).unwrap();
    assert_ne!(other[0].eef6d, plain[0].eef6d);
}

#[test]
fn a_memory_mapped_inference_policy_predicts_what_the_trainable_one_does() {
    use bridgevla_actions::{NormMode, NormStatsFile, Normalizer};
    use bridgevla_model::policy::{ChunkRequest, PolicyBundle, inference_policy};
    let dev = Device::Cpu;
    let dir = std::env::temp_dir().join(format!("bridgevla-policy-infer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bundle = PolicyBundle::init("tiny", None, &dev).unwrap();
    bundle.save(&dir, None).unwrap();
    let frozen = inference_policy(&dir, &dev).unwrap();
    let (a, blank) = (view(9), vec![0u8; 56 * 56 * 3]);
    let req = [ChunkRequest {
        views: [&a, &blank, &blank],
        prompt: "unplug the charger",
        state: None,
    }];
    let n = Normalizer::new(NormStatsFile::default(), NormMode::Quantile);
    // The trainable policy runs the composite layers, the frozen one candle's fused kernels.
    let x = bundle.policy.predict(&req, &n, 3, true).unwrap();
    let y = frozen.predict(&req, &n, 3, true).unwrap();
    let diff = |p: &[f64], q: &[f64]| p.iter().zip(q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(
        diff(&x[0].eef6d, &y[0].eef6d) < 1e-4,
        "{}",
        diff(&x[0].eef6d, &y[0].eef6d)
    );
    assert!(diff(x[0].wrist3d.as_ref().unwrap(), y[0].wrist3d.as_ref().unwrap()) < 1e-4);
    std::fs::remove_file(dir.join("model.safetensors")).unwrap();
    let err = inference_policy(&dir, &dev).err().expect("no weights");
    assert!(err.to_string().contains("model.safetensors"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
