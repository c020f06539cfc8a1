//! Parity with transformers on the tiny random checkpoints written by
//! `tools/qwen/make_fixtures.py` (transformers 4.57.6, eager attention, f32): prompt ids, pixel
//! values, vision-tower output, LLM logits (max|Δ| / max|ref| ≤ 1e-4) and greedy tokens.
//!
//! `tiny_flat`: hub layout, one f32 file, tied head, a 3×5 merged grid (partial windows).
//! `tiny_nested`: nested config, `model.language_model.*` names, three bf16 shards, untied head,
//! two images (one whole window, one partial).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use bridgevla_model::qwen2_5_vl::NameLayout;
use bridgevla_model::qwen2_5_vl::generate::{generate, prepare};
use bridgevla_model::qwen2_5_vl::loader::{VlmBundle, load_folder};
use candle_core::{DType, Device, Tensor};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/qwen")
}

fn reference(name: &str) -> (HashMap<String, Tensor>, serde_json::Value) {
    let dir = fixtures();
    let t = candle_core::safetensors::load(dir.join(format!("{name}.reference.safetensors")), &Device::Cpu)
        .expect("reference tensors");
    let meta = std::fs::read_to_string(dir.join(format!("{name}.reference.json"))).expect("reference json");
    (t, serde_json::from_str(&meta).expect("json"))
}

fn rel_err(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "shapes differ");
    let a = a
        .to_dtype(DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let b = b
        .to_dtype(DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let max_d = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    let max_r = b.iter().map(|y| y.abs()).fold(0f32, f32::max);
    max_d / max_r
}

fn ids(t: &Tensor) -> Vec<u32> {
    t.to_dtype(DType::I64)
        .unwrap()
        .to_vec1::<i64>()
        .unwrap()
        .into_iter()
        .map(|x| x as u32)
        .collect()
}

fn check(name: &str, layout: NameLayout) -> VlmBundle {
    let folder = fixtures().join(name);
    let (r, meta) = reference(name);
    let bundle = load_folder(&folder, &Device::Cpu).expect("load folder");
    assert_eq!(bundle.layout, layout);
    let images: Vec<PathBuf> = meta["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| folder.join(i.as_str().unwrap()))
        .collect();
    let image_refs: Vec<&Path> = images.iter().map(|p| p.as_path()).collect();
    let prompt = meta["prompt"].as_str().unwrap();
    let (input_ids, pixels, grids) = prepare(&bundle, &image_refs, prompt, &Device::Cpu).expect("prepare");

    // Rendering + tokenization + image-pad expansion.
    assert_eq!(
        bundle.tokenizer.render_user_turn(images.len(), prompt).unwrap(),
        meta["rendered"].as_str().unwrap()
    );
    assert_eq!(input_ids, ids(&r["input_ids"]), "prompt token ids");
    let ref_grid: Vec<i64> = r["image_grid_thw"].flatten_all().unwrap().to_vec1().unwrap();
    let grid_flat: Vec<i64> = grids.iter().flatten().map(|&g| g as i64).collect();
    assert_eq!(grid_flat, ref_grid, "image grids");
    assert!(rel_err(&pixels, &r["pixel_values"]) < 1e-6, "pixel values");

    // M-RoPE positions.
    let prefix = bundle
        .model
        .prefix(&input_ids, Some(&pixels), &grids)
        .expect("prefix");
    let pos: Vec<Vec<i64>> = r["position_ids"].to_vec2().unwrap();
    for axis in 0..3 {
        let mine: Vec<i64> = prefix.positions.iter().map(|p| p[axis] as i64).collect();
        assert_eq!(mine, pos[axis], "position ids, axis {axis}");
    }

    let vision = bundle.model.vision.forward(&pixels, &grids).expect("vision");
    let e = rel_err(&vision, &r["vision_output"]);
    eprintln!("{name}: vision rel err {e:.2e}, {:?}", vision.dims());
    assert!(e < 1e-4, "vision output rel err {e}");

    let logits = bundle
        .model
        .forward_logits(&prefix)
        .expect("logits")
        .squeeze(0)
        .unwrap();
    let e = rel_err(&logits, &r["logits"]);
    eprintln!("{name}: logits rel err {e:.2e}, {:?}", logits.dims());
    assert!(e < 1e-4, "logits rel err {e}");

    let max_new = meta["max_new_tokens"].as_u64().unwrap() as usize;
    let out = generate(&bundle, &images[0], prompt, max_new);
    if images.len() == 1 {
        let out = out.expect("generate");
        assert_eq!(out.token_ids, ids(&r["greedy_tokens"]), "greedy tokens");
        assert_eq!(out.text, meta["text"].as_str().unwrap());
    }
    let greedy = bundle
        .model
        .generate_greedy(&prefix, max_new, &bundle.eos_token_ids)
        .expect("greedy");
    assert_eq!(greedy, ids(&r["greedy_tokens"]), "greedy tokens (prefix API)");
    bundle
}

#[test]
fn flat_hub_layout_single_file_partial_windows() {
    check("tiny_flat", NameLayout::Flat);
}

#[test]
fn nested_layout_bf16_shards_two_images() {
    check("tiny_nested", NameLayout::Nested);
}
