//! Bad inputs give typed errors that name what is wrong: a missing weight, a wrong shape, an
//! unknown `model_type`, an unreadable image, an unused weight, a missing tokenizer, and files cut
//! short or overwritten (`model.safetensors`, `config.json`, the shard index) in a Hugging Face folder
//! and in a policy checkpoint.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use bridgevla_model::ModelError;
use bridgevla_model::policy::PolicyBundle;
use bridgevla_model::qwen2_5_vl::loader::{load_folder, load_model};
use bridgevla_model::qwen2_5_vl::processor::load_rgb;
use candle_core::{DType, Device, Tensor};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/qwen/tiny_flat")
}

/// A scratch copy of the `tiny_flat` fixture, unique per test.
fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bridgevla-model-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for e in std::fs::read_dir(fixture()).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, dir.join(p.file_name().unwrap())).unwrap();
    }
    dir
}

fn rewrite_weights(dir: &Path, edit: impl FnOnce(&mut HashMap<String, Tensor>)) {
    let path = dir.join("model.safetensors");
    let mut w = candle_core::safetensors::load(&path, &Device::Cpu).unwrap();
    edit(&mut w);
    candle_core::safetensors::save(&w, &path).unwrap();
}

#[test]
fn missing_weight_is_named() {
    let dir = scratch("missing");
    rewrite_weights(&dir, |w| {
        w.remove("model.layers.1.mlp.up_proj.weight");
    });
    let err = load_model(&dir, &Device::Cpu, DType::F32).unwrap_err();
    assert!(
        matches!(&err, ModelError::MissingWeight { name, .. } if name == "model.layers.1.mlp.up_proj.weight"),
        "{err}"
    );
    assert!(err.to_string().contains("model.layers.1.mlp.up_proj.weight"));
}

#[test]
fn wrong_shape_is_named_with_both_shapes() {
    let dir = scratch("shape");
    rewrite_weights(&dir, |w| {
        w.insert(
            "visual.blocks.0.attn.qkv.bias".into(),
            Tensor::zeros(95, DType::F32, &Device::Cpu).unwrap(),
        );
    });
    let err = load_model(&dir, &Device::Cpu, DType::F32).unwrap_err();
    match &err {
        ModelError::WeightShape {
            name, expected, got, ..
        } => {
            assert_eq!(name, "visual.blocks.0.attn.qkv.bias");
            assert_eq!(expected, &vec![96]);
            assert_eq!(got, &vec![95]);
        }
        other => panic!("unexpected error {other}"),
    }
}

#[test]
fn unused_weight_is_reported() {
    let dir = scratch("unused");
    rewrite_weights(&dir, |w| {
        w.insert(
            "visual.extra_head.weight".into(),
            Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap(),
        );
    });
    let err = load_model(&dir, &Device::Cpu, DType::F32).unwrap_err();
    assert!(
        matches!(&err, ModelError::UnusedWeights { names, .. } if names == &vec!["visual.extra_head.weight".to_string()]),
        "{err}"
    );
}

#[test]
fn unknown_model_type_is_named() {
    let dir = scratch("model-type");
    let cfg = std::fs::read_to_string(dir.join("config.json")).unwrap();
    std::fs::write(
        dir.join("config.json"),
        cfg.replace("\"qwen2_5_vl\"", "\"llava\""),
    )
    .unwrap();
    let err = load_folder(&dir, &Device::Cpu).unwrap_err();
    assert!(
        matches!(&err, ModelError::UnknownModelType { found, .. } if found == "llava"),
        "{err}"
    );
    assert!(err.to_string().contains("config.json"));
}

#[test]
fn missing_config_field_names_the_file_and_field() {
    let dir = scratch("field");
    let cfg = std::fs::read_to_string(dir.join("config.json")).unwrap();
    std::fs::write(
        dir.join("config.json"),
        cfg.replace("\"vocab_size\"", "\"vocab_size_\""),
    )
    .unwrap();
    let err = load_folder(&dir, &Device::Cpu).unwrap_err().to_string();
    assert!(err.contains("config.json") && err.contains("vocab_size"), "{err}");
}

#[test]
fn unreadable_image_names_the_file() {
    let dir = scratch("image");
    let bad = dir.join("broken.png");
    std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot really a png").unwrap();
    let err = load_rgb(&bad).unwrap_err();
    assert!(
        matches!(&err, ModelError::Image { path, .. } if path == &bad),
        "{err}"
    );
    assert!(err.to_string().contains("broken.png"));
    let err = load_rgb(&dir.join("absent.png")).unwrap_err();
    assert!(
        matches!(&err, ModelError::Io { .. }) && err.to_string().contains("absent.png"),
        "{err}"
    );
}

#[test]
fn missing_tokenizer_is_named() {
    let dir = scratch("tokenizer");
    std::fs::remove_file(dir.join("tokenizer.json")).unwrap();
    let err = load_folder(&dir, &Device::Cpu).unwrap_err();
    assert!(
        matches!(&err, ModelError::Tokenizer { path, .. } if path.ends_with("tokenizer.json")),
        "{err}"
    );
}

#[test]
fn folder_without_weights_says_so() {
    let dir = scratch("no-weights");
    std::fs::remove_file(dir.join("model.safetensors")).unwrap();
    let err = load_model(&dir, &Device::Cpu, DType::F32).unwrap_err();
    assert!(matches!(&err, ModelError::NoWeights { .. }), "{err}");
}

/// Keeps the first `frac` of a file's bytes.
fn cut(path: &Path, frac: f64) {
    let bytes = std::fs::read(path).unwrap();
    std::fs::write(path, &bytes[..(bytes.len() as f64 * frac) as usize]).unwrap();
}

#[test]
fn truncated_weights_name_the_file() {
    let dir = scratch("cut-weights");
    cut(&dir.join("model.safetensors"), 0.6);
    let err = load_model(&dir, &Device::Cpu, DType::F32)
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.safetensors"), "{err}");
}

#[test]
fn a_weights_header_overwritten_with_garbage_names_the_file() {
    let dir = scratch("bad-header");
    let path = dir.join("model.safetensors");
    let mut bytes = std::fs::read(&path).unwrap();
    // The first 8 bytes give the JSON header's length; then the header itself is no JSON.
    bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let err = load_model(&dir, &Device::Cpu, DType::F32)
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.safetensors"), "{err}");
    bytes[..8].copy_from_slice(&16u64.to_le_bytes());
    bytes[8..24].copy_from_slice(b"{not json at all");
    std::fs::write(&path, &bytes).unwrap();
    let err = load_model(&dir, &Device::Cpu, DType::F32)
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.safetensors"), "{err}");
}

#[test]
fn a_truncated_or_non_json_config_names_the_file() {
    let dir = scratch("cut-config");
    let path = dir.join("config.json");
    cut(&path, 0.5);
    for err in [
        load_folder(&dir, &Device::Cpu).unwrap_err(),
        load_model(&dir, &Device::Cpu, DType::F32).unwrap_err(),
    ] {
        assert!(
            matches!(&err, ModelError::Json { path: p, .. } if p == &path),
            "{err}"
        );
        assert!(err.to_string().contains("config.json"), "{err}");
    }
    std::fs::write(&path, [0xff, 0xfe, 0x00, 0x7b]).unwrap();
    let err = load_folder(&dir, &Device::Cpu).unwrap_err().to_string();
    assert!(err.contains("config.json"), "{err}");
}

#[test]
fn a_broken_shard_index_names_the_index() {
    let dir = scratch("index");
    std::fs::write(dir.join("model.safetensors.index.json"), b"{\"weight_map\": {").unwrap();
    let err = load_model(&dir, &Device::Cpu, DType::F32)
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.safetensors.index.json"), "{err}");
}

/// A saved `tiny` policy checkpoint in a fresh scratch folder.
fn policy_checkpoint(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bridgevla-model-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let bundle = PolicyBundle::init_seeded("tiny", None, 1, &Device::Cpu).unwrap();
    bundle.save(&dir, None).unwrap();
    PolicyBundle::load(&dir, &Device::Cpu).expect("the checkpoint loads before it is damaged");
    dir
}

#[test]
fn a_damaged_policy_checkpoint_names_the_file() {
    let dir = policy_checkpoint("cut-policy");
    cut(&dir.join("model.safetensors"), 0.6);
    let err = PolicyBundle::load(&dir, &Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("model.safetensors"), "{err}");
    let err = bridgevla_model::policy::inference_policy(&dir, &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("model.safetensors"), "{err}");
    for file in ["policy.json", "config.json"] {
        let dir = policy_checkpoint(&format!("cut-{file}"));
        cut(&dir.join(file), 0.5);
        let err = PolicyBundle::load(&dir, &Device::Cpu).err().unwrap().to_string();
        assert!(err.contains(file), "{file}: {err}");
    }
}
