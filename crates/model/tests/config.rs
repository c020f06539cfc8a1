//! `config.json` in the hub's flat layout (Qwen/Qwen2.5-VL-3B-Instruct's own file) and in the
//! nested `text_config` layout newer transformers write both give the `qwen2_5_vl_3b` preset.

use std::path::Path;

use bridgevla_model::ModelError;
use bridgevla_model::qwen2_5_vl::Qwen25VlConfig;
use bridgevla_model::qwen2_5_vl::config::ConfigFile;

/// The hub file, verbatim.
const HUB_3B: &str = r#"{
  "architectures": ["Qwen2_5_VLForConditionalGeneration"],
  "attention_dropout": 0.0, "bos_token_id": 151643, "eos_token_id": 151645,
  "vision_start_token_id": 151652, "vision_end_token_id": 151653, "vision_token_id": 151654,
  "image_token_id": 151655, "video_token_id": 151656, "hidden_act": "silu", "hidden_size": 2048,
  "initializer_range": 0.02, "intermediate_size": 11008, "max_position_embeddings": 128000,
  "max_window_layers": 70, "model_type": "qwen2_5_vl", "num_attention_heads": 16,
  "num_hidden_layers": 36, "num_key_value_heads": 2, "rms_norm_eps": 1e-06, "rope_theta": 1000000.0,
  "sliding_window": 32768, "tie_word_embeddings": true, "torch_dtype": "bfloat16",
  "transformers_version": "4.41.2", "use_cache": true, "use_sliding_window": false,
  "vision_config": {"depth": 32, "hidden_act": "silu", "hidden_size": 1280, "intermediate_size": 3420,
    "num_heads": 16, "in_chans": 3, "out_hidden_size": 2048, "patch_size": 14, "spatial_merge_size": 2,
    "spatial_patch_size": 14, "window_size": 112, "fullatt_block_indexes": [7, 15, 23, 31],
    "tokens_per_second": 2, "temporal_patch_size": 2},
  "rope_scaling": {"type": "mrope", "mrope_section": [16, 24, 24]}, "vocab_size": 151936
}"#;

const NESTED_3B: &str = r#"{
  "architectures": ["Qwen2_5_VLForConditionalGeneration"], "model_type": "qwen2_5_vl",
  "image_token_id": 151655, "video_token_id": 151656, "vision_start_token_id": 151652,
  "vision_end_token_id": 151653, "eos_token_id": 151645,
  "text_config": {"model_type": "qwen2_5_vl_text", "hidden_size": 2048, "intermediate_size": 11008,
    "num_hidden_layers": 36, "num_attention_heads": 16, "num_key_value_heads": 2, "rms_norm_eps": 1e-06,
    "rope_theta": 1000000.0, "vocab_size": 151936, "tie_word_embeddings": true, "hidden_act": "silu",
    "rope_scaling": {"type": "default", "rope_type": "default", "mrope_section": [16, 24, 24]}},
  "vision_config": {"depth": 32, "hidden_size": 1280, "intermediate_size": 3420, "num_heads": 16,
    "in_channels": 3, "out_hidden_size": 2048, "patch_size": 14, "spatial_merge_size": 2,
    "window_size": 112, "fullatt_block_indexes": [7, 15, 23, 31], "temporal_patch_size": 2}
}"#;

fn parse(text: &str) -> Result<Qwen25VlConfig, ModelError> {
    let p = Path::new("config.json");
    ConfigFile::from_json_str(text, p)?.into_runtime(p)
}

#[test]
fn flat_hub_layout_gives_the_3b_preset() {
    let mut expected = Qwen25VlConfig::qwen2_5_vl_3b();
    expected.eos_token_ids = vec![151_645]; // the second EOS comes from generation_config.json
    assert_eq!(parse(HUB_3B).unwrap(), expected);
}

#[test]
fn nested_layout_gives_the_same_config() {
    assert_eq!(parse(NESTED_3B).unwrap(), parse(HUB_3B).unwrap());
}

#[test]
fn bad_sections_and_model_type_are_named() {
    let bad = HUB_3B.replace("[16, 24, 24]", "[16, 24, 20]");
    let err = parse(&bad).unwrap_err();
    assert!(
        matches!(&err, ModelError::InvalidConfig { field, .. } if field == "rope_scaling.mrope_section"),
        "{err}"
    );
    let err = parse(&HUB_3B.replace("\"qwen2_5_vl\"", "\"qwen2_vl\"")).unwrap_err();
    assert!(
        matches!(&err, ModelError::UnknownModelType { found, .. } if found == "qwen2_vl"),
        "{err}"
    );
}

#[test]
fn presets_are_valid_and_named() {
    for name in ["tiny", "sim-s", "bridge-4b"] {
        let c = Qwen25VlConfig::preset(name).unwrap();
        assert_eq!(
            c.text.mrope_section.iter().sum::<usize>(),
            c.text.head_dim() / 2,
            "{name}"
        );
        assert_eq!(c.vision.head_dim() % 4, 0, "{name}");
        assert!(c.image_token_id < c.text.vocab_size as u32, "{name}");
    }
    assert!(Qwen25VlConfig::preset("huge").is_none());
}

#[test]
fn tie_flag_follows_transformers() {
    // Absent means untied (Qwen2_5_VLTextConfig's default), in both layouts.
    let flat = HUB_3B.replace("\"tie_word_embeddings\": true,", "");
    assert!(!parse(&flat).unwrap().text.tie_word_embeddings);
    let nested = NESTED_3B.replace("\"tie_word_embeddings\": true,", "");
    assert!(!parse(&nested).unwrap().text.tie_word_embeddings);
    // A nested file's top-level flag is shadowed by the text config's (checked with 4.57.6).
    let top_only = nested.replacen(
        "\"model_type\": \"qwen2_5_vl\",",
        "\"model_type\": \"qwen2_5_vl\", \"tie_word_embeddings\": true,",
        1,
    );
    assert!(!parse(&top_only).unwrap().text.tie_word_embeddings);
    assert!(parse(HUB_3B).unwrap().text.tie_word_embeddings);
}
