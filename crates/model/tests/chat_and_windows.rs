//! The chat-template search order of SPEC §8 and the vision tower's window layout.

use std::path::{Path, PathBuf};

use bridgevla_model::qwen2_5_vl::chat::{ChatTokenizer, find_template};
use bridgevla_model::qwen2_5_vl::vision::window_layout;

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bridgevla-model-chat-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn template_search_order_is_jinja_then_json_then_tokenizer_config() {
    let dir = scratch("order");
    std::fs::write(
        dir.join("tokenizer_config.json"),
        r#"{"chat_template": "from tokenizer_config"}"#,
    )
    .unwrap();
    assert_eq!(find_template(&dir).unwrap().0, "from tokenizer_config");
    std::fs::write(
        dir.join("chat_template.json"),
        r#"{"chat_template": "from chat_template.json"}"#,
    )
    .unwrap();
    assert_eq!(find_template(&dir).unwrap().0, "from chat_template.json");
    std::fs::write(dir.join("chat_template.jinja"), "from jinja").unwrap();
    let (t, p) = find_template(&dir).unwrap();
    assert_eq!(
        (t.as_str(), p.file_name().unwrap().to_str().unwrap()),
        ("from jinja", "chat_template.jinja")
    );
    let empty = scratch("none");
    assert!(
        find_template(&empty)
            .unwrap_err()
            .to_string()
            .contains("no chat template")
    );
}

#[test]
fn user_turn_renders_like_qwen_with_images_first() {
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/qwen/tiny_nested");
    let tok = ChatTokenizer::from_folder(&folder).unwrap();
    let r = tok.render_user_turn(2, "hi").unwrap();
    assert_eq!(
        r,
        "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n<|im_start|>user\n\
         <|vision_start|><|image_pad|><|vision_end|><|vision_start|><|image_pad|><|vision_end|>hi<|im_end|>\n\
         <|im_start|>assistant\n"
    );
    let expanded = tok.expand_image_pads(&r, &[2, 3]).unwrap();
    assert_eq!(expanded.matches("<|image_pad|>").count(), 5);
    assert!(
        tok.expand_image_pads(&r, &[2]).is_err(),
        "pad count must match the images"
    );
    let ids = tok.prompt_ids(&[2, 3], "hi").unwrap();
    let pad = tok.token_id("<|image_pad|>").unwrap();
    assert_eq!(ids.iter().filter(|&&t| t == pad).count(), 5);
}

#[test]
fn windows_cover_partial_edges_in_transformers_order() {
    // 6×10 patches -> 3×5 merged units, windows of 4×4 units: a 3×4 window then a 3×1 window.
    let l = window_layout(&[[1, 6, 10]], 2, 4);
    assert_eq!(l.windows, vec![(0, 48), (48, 12)]);
    assert_eq!(l.frames, vec![(0, 60)]);
    assert_eq!(
        l.window_index,
        vec![0, 1, 2, 3, 5, 6, 7, 8, 10, 11, 12, 13, 4, 9, 14]
    );
    // Two images: the second image's units follow the first's.
    let l = window_layout(&[[1, 4, 4], [1, 2, 2]], 2, 4);
    assert_eq!(l.window_index, vec![0, 1, 2, 3, 4]);
    assert_eq!(l.windows, vec![(0, 16), (16, 4)]);
    assert_eq!(l.frames, vec![(0, 16), (16, 4)]);
}
