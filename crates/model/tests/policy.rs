//! The action suffix and expert (SPEC §4–§5) on a tiny random LLM: masks are real (bit-identical outputs
//! when absent or later blocks, or padded prefix tokens, change), the cached Mixture-of-Transformers pass
//! equals one joint pass over `[prefix; suffix]` with the combined mask, cached sampling equals recomputing
//! everything at every Euler step, `kv_repeat` equals repeating the batch, every suffix weight gets a
//! gradient, and a tiny model overfits a fixed batch of mixed block sets.

use bridgevla_actions::{Component, ComponentSet};
use bridgevla_model::layers::{RotaryTable, causal_mask, scaled_dot_product_attention};
use bridgevla_model::policy::{ExpertDims, PrefixContext, SuffixAttention, SuffixModel, suffix_mask};
use bridgevla_model::qwen2_5_vl::config::TextConfig;
use bridgevla_model::qwen2_5_vl::mrope::MRope;
use bridgevla_model::qwen2_5_vl::text::{KvCache, TextModel};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

const K: usize = 3;
const P: usize = 5;

fn text_config() -> TextConfig {
    TextConfig {
        hidden_size: 64,
        intermediate_size: 96,
        num_hidden_layers: 2,
        num_attention_heads: 4,
        num_key_value_heads: 2,
        rms_norm_eps: 1e-6,
        rope_theta: 10000.0,
        mrope_section: vec![2, 3, 3],
        vocab_size: 32,
        tie_word_embeddings: true,
    }
}

struct Fixture {
    varmap: VarMap,
    llm: TextModel,
    suffix: SuffixModel,
    mrope: MRope,
}

fn fixture(attention: SuffixAttention) -> Fixture {
    fixture_in(attention, DType::F32)
}

/// The equivalence tests run in f64, so that they check the algebra rather than f32 summation order.
fn fixture_in(attention: SuffixAttention, dtype: DType) -> Fixture {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, dtype, &dev);
    let cfg = text_config();
    let llm = TextModel::new(vb.pp("model"), vb.clone(), &cfg).unwrap();
    let mrope = MRope::new(&cfg);
    let dims = ExpertDims {
        layers: 2,
        width: 32,
        mlp: 48,
        heads: 4,
        kv_heads: 2,
        head_dim: 16,
        rms_eps: 1e-6,
    };
    let suffix = SuffixModel::new(vb.pp("action"), dims, K, attention, mrope.clone(), false).unwrap();
    Fixture {
        varmap,
        llm,
        suffix,
        mrope,
    }
}

fn randn(shape: &[usize], seed: u64) -> Tensor {
    // A deterministic pseudo-random tensor (no global RNG state between tests).
    let n: usize = shape.iter().product();
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64 * 2.0 - 1.0) as f32
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// Prefix positions: plain text positions 0..P for every sample.
fn prefix_rope(mrope: &MRope, b: usize) -> RotaryTable {
    let pos: Vec<[u32; 3]> = (0..b).flat_map(|_| (0..P as u32).map(|i| [i; 3])).collect();
    mrope.table(&pos, b, &Device::Cpu).unwrap()
}

fn prefix_context(f: &Fixture, embeds: &Tensor, valid: Vec<Vec<bool>>) -> PrefixContext {
    let b = embeds.dim(0).unwrap();
    let mut cache = KvCache::new(2);
    let mask = causal_mask(P, 0, &Device::Cpu).unwrap();
    f.llm
        .forward_embeds(embeds, &prefix_rope(&f.mrope, b), Some(&mask), Some(&mut cache))
        .unwrap();
    let kv = cache.layers.into_iter().map(|l| l.unwrap()).collect();
    PrefixContext {
        kv,
        valid,
        next_position: vec![P as u32; b],
        state: None,
    }
}

fn inputs(b: usize, seed: u64) -> [Tensor; 3] {
    [
        randn(&[b, K, 6], seed),
        randn(&[b, K, 12], seed + 1),
        randn(&[b, K, 2], seed + 2),
    ]
}

fn set(cs: &[Component]) -> ComponentSet {
    cs.iter().copied().collect()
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

fn f64s(t: Tensor) -> Tensor {
    t.to_dtype(DType::F64).unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_dtype(DType::F32)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

#[test]
fn absent_and_later_blocks_and_padding_do_not_leak() {
    use Component::*;
    let f = fixture(SuffixAttention::BlockCausal);
    let embeds = randn(&[2, P, 64], 1);
    let valid = vec![vec![true; P], vec![true, true, true, true, false]];
    let ctx = prefix_context(&f, &embeds, valid.clone());
    let present = vec![set(&[Wrist3d, Eef6d]), set(&[Wrist3d, Gripper])];
    let tau = Tensor::new(&[0.3f32, 0.8], &Device::Cpu).unwrap();
    let x = inputs(2, 10);
    let base = f.suffix.velocity(&ctx, &x, &tau, &present).unwrap();

    // Sample 0 lacks the gripper block, sample 1 the eef6d block: change their inputs.
    let mut y = x.clone();
    y[2] = (&x[2] + randn(&[2, K, 2], 99)).unwrap();
    let out = f.suffix.velocity(&ctx, &y, &tau, &present).unwrap();
    assert_eq!(
        bits(&out[0]),
        bits(&base[0]),
        "an absent/later gripper block changed wrist3d"
    );
    assert_eq!(
        bits(&out[1].narrow(0, 0, 1).unwrap()),
        bits(&base[1].narrow(0, 0, 1).unwrap())
    );
    let mut y = x.clone();
    y[1] = (&x[1] + randn(&[2, K, 12], 98)).unwrap();
    let out = f.suffix.velocity(&ctx, &y, &tau, &present).unwrap();
    assert_eq!(
        bits(&out[0]),
        bits(&base[0]),
        "a later eef6d block changed wrist3d"
    );
    let g1 = |t: &Tensor| t.narrow(0, 1, 1).unwrap();
    assert_eq!(
        bits(&g1(&out[2])),
        bits(&g1(&base[2])),
        "an absent eef6d block changed sample 1's gripper"
    );

    // A padded prefix token (sample 1, last position) can hold anything.
    let mut e = embeds.to_vec3::<f32>().unwrap();
    e[1][P - 1].iter_mut().for_each(|v| *v += 5.0);
    let ctx2 = prefix_context(&f, &Tensor::new(e, &Device::Cpu).unwrap(), valid);
    let out = f.suffix.velocity(&ctx2, &x, &tau, &present).unwrap();
    for c in 0..3 {
        assert_eq!(
            bits(&out[c]),
            bits(&base[c]),
            "a padded prefix token changed component {c}"
        );
    }
}

/// One pass over `[prefix; suffix]` through both weight sets with the combined mask: the reference the
/// cached path must equal.
fn joint_velocity(
    f: &Fixture,
    embeds: &Tensor,
    valid: &[Vec<bool>],
    x: &[Tensor; 3],
    tau: &Tensor,
    present: &[ComponentSet],
) -> [Tensor; 3] {
    let dev = Device::Cpu;
    let b = embeds.dim(0).unwrap();
    let n = 3 * K;
    // Combined mask: prefix rows causal over the prefix only; suffix rows as the suffix mask.
    let sm = suffix_mask(valid, present, K, f.suffix.attention, &dev).unwrap(); // (b, 1, n, P + n)
    let causal = causal_mask(P, 0, &dev)
        .unwrap()
        .broadcast_as((b, 1, P, P))
        .unwrap();
    let blocked = Tensor::full(f32::NEG_INFINITY, (b, 1, P, n), &dev).unwrap();
    let top = Tensor::cat(&[&causal, &blocked], 3).unwrap();
    let mask = Tensor::cat(&[&top, &sm], 2).unwrap();
    // Positions of the joint sequence: the prefix's 0..P, then token i of every block at P + i.
    let pos: Vec<[u32; 3]> = (0..b)
        .flat_map(|_| {
            (0..P as u32)
                .map(|i| [i; 3])
                .chain((0..3).flat_map(|_| (0..K as u32).map(|i| [P as u32 + i; 3])))
        })
        .collect();
    let rope = f.mrope.table(&pos, b, &dev).unwrap();
    let mut xp = embeds.clone();
    let mut xs = f.suffix.tokens.embed(x, tau, None).unwrap();
    for (lp, ls) in f.llm.layers().iter().zip(f.suffix.expert.layers()) {
        let (qp, kp, vp) = lp.qkv(&xp, &rope.narrow(0, P).unwrap()).unwrap();
        let (qs, ks, vs) = ls.qkv(&xs, &rope.narrow(P, n).unwrap()).unwrap();
        let q = Tensor::cat(&[&qp, &qs], 2).unwrap();
        let k = Tensor::cat(&[&kp, &ks], 2).unwrap();
        let v = Tensor::cat(&[&vp, &vs], 2).unwrap();
        let o = scaled_dot_product_attention(&q, &k, &v, Some(&mask), 0.25).unwrap();
        xp = lp.post_attention(&xp, &o.narrow(2, 0, P).unwrap()).unwrap();
        xs = ls.post_attention(&xs, &o.narrow(2, P, n).unwrap()).unwrap();
    }
    let h = f.suffix.expert.final_norm(&xs).unwrap();
    f.suffix.tokens.project_out(&h).unwrap()
}

#[test]
fn cached_mot_pass_equals_the_joint_pass() {
    use Component::*;
    for attention in [SuffixAttention::BlockCausal, SuffixAttention::Bidirectional] {
        let f = fixture_in(attention, DType::F64);
        let embeds = f64s(randn(&[3, P, 64], 4));
        let valid = vec![vec![true; P], vec![true, true, true, false, false], vec![true; P]];
        let ctx = prefix_context(&f, &embeds, valid.clone());
        let present = vec![ComponentSet::ALL, set(&[Eef6d, Gripper]), set(&[Wrist3d])];
        let tau = Tensor::new(&[0.1f64, 0.5, 0.9], &Device::Cpu).unwrap();
        let x = inputs(3, 20).map(f64s);
        let cached = f.suffix.velocity(&ctx, &x, &tau, &present).unwrap();
        let joint = joint_velocity(&f, &embeds, &valid, &x, &tau, &present);
        for c in 0..3 {
            let d = max_diff(&cached[c], &joint[c]);
            assert!(d < 1e-5, "{attention:?} component {c}: max |Δ| = {d}");
        }
    }
}

#[test]
fn cached_sampling_equals_recomputing_every_step() {
    use Component::*;
    let f = fixture_in(SuffixAttention::BlockCausal, DType::F64);
    let embeds = f64s(randn(&[2, P, 64], 7));
    let valid = vec![vec![true; P]; 2];
    let ctx = prefix_context(&f, &embeds, valid.clone());
    let targets = set(&[Eef6d, Gripper]);
    let noise = inputs(2, 30).map(f64s);
    let got = f.suffix.sample(&ctx, &noise, targets, 5).unwrap();
    // Reference: Euler steps with the whole sequence recomputed each time.
    let present = vec![targets; 2];
    let mut x = [(&noise[0] * 0.0).unwrap(), noise[1].clone(), noise[2].clone()];
    for s in 0..5 {
        let tau = Tensor::full(1.0f64 - 0.2 * s as f64, 2, &Device::Cpu).unwrap();
        let v = joint_velocity(&f, &embeds, &valid, &x, &tau, &present);
        x[1] = (&x[1] + (&v[1] * -0.2).unwrap()).unwrap();
        x[2] = (&x[2] + (&v[2] * -0.2).unwrap()).unwrap();
    }
    for c in 1..3 {
        let d = max_diff(&got[c], &x[c]);
        assert!(d < 1e-5, "component {c}: max |Δ| = {d}");
    }
    assert_eq!(
        got[0]
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_dtype(DType::F32)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
        0.0,
        "wrist3d stays absent"
    );
}

#[test]
fn kv_repeat_equals_repeating_the_batch() {
    use Component::*;
    let f = fixture(SuffixAttention::BlockCausal);
    let r = 3;
    let embeds = randn(&[2, P, 64], 11);
    let valid = vec![vec![true; P], vec![true, true, true, true, false]];
    let ctx = prefix_context(&f, &embeds, valid.clone());
    let draws = 2 * r;
    let targets: Vec<ComponentSet> = (0..draws)
        .map(|i| {
            [
                ComponentSet::ALL,
                set(&[Wrist3d, Gripper]),
                set(&[Eef6d, Gripper]),
            ][i % 3]
        })
        .collect();
    let is_pad: Vec<Vec<bool>> = (0..draws).map(|i| vec![false, i % 2 == 0, i == 5]).collect();
    let actions = inputs(draws, 40);
    let noise = inputs(draws, 50);
    let tau = Tensor::new(&[0.2f32, 0.4, 0.6, 0.8, 0.95, 0.05], &Device::Cpu).unwrap();
    let a = f
        .suffix
        .flow_loss(&ctx.repeat(r).unwrap(), &actions, &noise, &tau, &is_pad, &targets)
        .unwrap();
    // The batch repeated r times, each copy's prefix computed on its own.
    let idx = Tensor::new(&[0u32, 0, 0, 1, 1, 1], &Device::Cpu).unwrap();
    let rep_embeds = embeds.index_select(&idx, 0).unwrap();
    let rep_valid: Vec<Vec<bool>> = (0..draws).map(|i| valid[i / r].clone()).collect();
    let ctx_b = prefix_context(&f, &rep_embeds, rep_valid);
    let b = f
        .suffix
        .flow_loss(&ctx_b, &actions, &noise, &tau, &is_pad, &targets)
        .unwrap();
    let d = max_diff(&a.per_draw, &b.per_draw);
    assert!(d < 1e-6, "per-draw losses differ by {d}");
    for c in 0..3 {
        assert!((a.per_component[c].0 - b.per_component[c].0).abs() < 1e-4);
        assert_eq!(a.per_component[c].1, b.per_component[c].1);
    }
}

#[test]
fn every_suffix_weight_gets_a_gradient_and_the_prefix_too() {
    use Component::*;
    let f = fixture(SuffixAttention::BlockCausal);
    let embeds = randn(&[2, P, 64], 13);
    let ctx = prefix_context(&f, &embeds, vec![vec![true; P]; 2])
        .repeat(2)
        .unwrap();
    let targets = vec![
        ComponentSet::ALL,
        set(&[Wrist3d]),
        set(&[Eef6d, Gripper]),
        set(&[Wrist3d, Gripper]),
    ];
    let is_pad = vec![vec![false; K]; 4];
    let tau = Tensor::new(&[0.3f32, 0.5, 0.7, 0.9], &Device::Cpu).unwrap();
    let loss = f
        .suffix
        .flow_loss(&ctx, &inputs(4, 60), &inputs(4, 70), &tau, &is_pad, &targets)
        .unwrap();
    let grads = loss.per_draw.mean_all().unwrap().backward().unwrap();
    let vars = f.varmap.data().lock().unwrap();
    let mut missing = Vec::new();
    for (name, var) in vars.iter() {
        let has = grads
            .get(var.as_tensor())
            .is_some_and(|g| g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0);
        // The suffix reads the prefix's K/V only: the LLM's last MLP/o_proj, final norm and (tied) embedding
        // head are trained by the next-token loss, not by flow matching.
        let prefix_only = name.starts_with("model.")
            && !name.starts_with("model.layers.0.")
            && !name.contains("self_attn.k_proj")
            && !name.contains("self_attn.v_proj")
            && !name.contains("input_layernorm");
        if !has && !prefix_only && name != "model.embed_tokens.weight" {
            missing.push(name.clone());
        }
    }
    assert!(missing.is_empty(), "no gradient reached {missing:?}");
    assert!(
        vars.keys().any(|n| n.starts_with("action.expert.layers.1.mlp")),
        "the expert is in the VarMap"
    );
}

#[test]
fn a_tiny_model_overfits_a_fixed_batch_of_mixed_block_sets() {
    use Component::*;
    use candle_nn::Optimizer;
    let f = fixture(SuffixAttention::BlockCausal);
    let embeds = randn(&[4, P, 64], 17);
    let targets = vec![
        ComponentSet::ALL,
        set(&[Wrist3d]),
        set(&[Eef6d, Gripper]),
        set(&[Wrist3d, Gripper]),
    ];
    let is_pad = vec![
        vec![false, false, true],
        vec![false; K],
        vec![false; K],
        vec![false, true, true],
    ];
    let actions = inputs(4, 80).map(|t| (t * 0.5).unwrap());
    let noise = inputs(4, 90);
    let tau = Tensor::new(&[0.3f32, 0.5, 0.7, 0.9], &Device::Cpu).unwrap();
    let mut opt = candle_nn::AdamW::new(
        f.varmap.all_vars(),
        candle_nn::ParamsAdamW {
            lr: 3e-3,
            ..Default::default()
        },
    )
    .unwrap();
    let mut first = None;
    let mut last = 0.0;
    for _ in 0..150 {
        let ctx = prefix_context(&f, &embeds, vec![vec![true; P]; 4]);
        let loss = f
            .suffix
            .flow_loss(&ctx, &actions, &noise, &tau, &is_pad, &targets)
            .unwrap()
            .per_draw
            .mean_all()
            .unwrap();
        last = loss.to_scalar::<f32>().unwrap();
        first.get_or_insert(last);
        opt.backward_step(&loss).unwrap();
    }
    let first = first.unwrap();
    assert!(last < 0.05 * first, "loss {first} -> {last}");
}
