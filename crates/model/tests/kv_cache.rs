//! The prefix KV cache and the split layer API the action expert builds on: running a prompt's
//! head into a [`KvCache`] and its tail against it (causal mask with an offset) gives the same
//! logits as one pass over the whole prompt, and so does calling each layer's
//! `qkv` / `attend` / `post_attention` by hand over concatenated K/V.

use std::path::Path;

use bridgevla_model::layers::causal_mask;
use bridgevla_model::qwen2_5_vl::generate::prepare;
use bridgevla_model::qwen2_5_vl::loader::load_folder;
use bridgevla_model::qwen2_5_vl::text::{KvCache, LayerKv, attend};
use candle_core::{Device, IndexOp, Tensor};

fn max_rel(a: &Tensor, b: &Tensor) -> f32 {
    let d = (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let m = b
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    d / m
}

#[test]
fn cached_prefix_plus_tail_equals_one_pass() {
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/qwen/tiny_flat");
    let bundle = load_folder(&folder, &Device::Cpu).unwrap();
    let m = &bundle.model;
    let (ids, px, grids) = prepare(
        &bundle,
        &[&folder.join("image.png")],
        "Describe this image.",
        &Device::Cpu,
    )
    .unwrap();
    let prefix = m.prefix(&ids, Some(&px), &grids).unwrap();
    let full = m.forward_logits(&prefix).unwrap();
    let s = ids.len();
    let tail = 5;
    let head = s - tail;

    // 1. Through the cache.
    let mut cache = KvCache::new(m.text.layers().len());
    let head_prefix = bridgevla_model::qwen2_5_vl::Prefix {
        embeds: prefix.embeds.i((.., ..head, ..)).unwrap(),
        positions: prefix.positions[..head].to_vec(),
        next_position: 0,
    };
    m.fill_cache(&head_prefix, &mut cache).unwrap();
    assert_eq!(cache.len(), head);
    let rope = m.rope_for(&prefix.positions[head..]).unwrap();
    let mask = causal_mask(tail, head, &Device::Cpu).unwrap();
    let h = m
        .text
        .forward_embeds(
            &prefix.embeds.i((.., head.., ..)).unwrap(),
            &rope,
            Some(&mask),
            Some(&mut cache),
        )
        .unwrap();
    let cached = m.text.logits(&h).unwrap();
    let e = max_rel(&cached, &full.i((.., head.., ..)).unwrap());
    assert!(e < 1e-5, "cached tail logits differ: {e}");

    // 2. By hand with the split layer API, the way a Mixture-of-Transformers partner attends to
    //    the prefix K/V plus its own.
    let mut prefix_cache = KvCache::new(m.text.layers().len());
    m.fill_cache(&head_prefix, &mut prefix_cache).unwrap();
    let mut x = prefix.embeds.i((.., head.., ..)).unwrap();
    for (i, layer) in m.text.layers().iter().enumerate() {
        let (q, k, v) = layer.qkv(&x, &rope).unwrap();
        let p = prefix_cache.layers[i].as_ref().unwrap();
        let kv = LayerKv {
            k: Tensor::cat(&[&p.k, &k], 2).unwrap(),
            v: Tensor::cat(&[&p.v, &v], 2).unwrap(),
        };
        let o = attend(&q, &kv, Some(&mask)).unwrap();
        x = layer.post_attention(&x, &o).unwrap();
    }
    let by_hand = m.text.logits(&m.text.final_norm(&x).unwrap()).unwrap();
    let e = max_rel(&by_hand, &full.i((.., head.., ..)).unwrap());
    assert!(e < 1e-5, "split-API tail logits differ: {e}");
}

#[test]
fn trainable_load_matches_the_reference_and_gets_gradients() {
    use bridgevla_model::qwen2_5_vl::loader::load_trainable;
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/qwen/tiny_nested");
    let bundle = load_folder(&folder, &Device::Cpu).unwrap();
    let vm = candle_nn::VarMap::new();
    let (trainable, _) = load_trainable(&folder, &vm, &Device::Cpu).unwrap();
    let (ids, px, grids) = prepare(&bundle, &[&folder.join("image.png")], "hi", &Device::Cpu).unwrap();
    let a = bundle
        .model
        .forward_logits(&bundle.model.prefix(&ids, Some(&px), &grids).unwrap())
        .unwrap();
    let b = trainable
        .forward_logits(&trainable.prefix(&ids, Some(&px), &grids).unwrap())
        .unwrap();
    // Same weights: the composite (tracked) path agrees with the fused one.
    assert!(max_rel(&b, &a) < 1e-5);
    let grads = b.sqr().unwrap().sum_all().unwrap().backward().unwrap();
    let data = vm.data().lock().unwrap();
    assert!(data.len() > 40);
    for (name, var) in data.iter() {
        assert!(grads.get(var.as_tensor()).is_some(), "{name} got no gradient");
    }
}
