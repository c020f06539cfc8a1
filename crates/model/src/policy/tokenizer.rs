//! The small tokenizer of the `tiny` and `sim-s` presets (SPEC §4): byte-level, one token per byte (ids
//! 0–255, GPT-2's byte-to-character map, as Qwen's tokenizer uses), and Qwen's seven special tokens in the
//! last rows of the preset's vocabulary (320 or 1,024 rows instead of Qwen's 151,936), where the presets'
//! `image_token_id` & co. expect them. Any prompt tokenizes.
//!
//! The chat template is Qwen2.5-VL's structure without the default system turn (which would cost every
//! prefix some 40 byte tokens): `<|im_start|>user\n` + per image `<|vision_start|><|image_pad|><|vision_end|>`
//! + the text + `<|im_end|>\n<|im_start|>assistant\n`.
//!
//! ```
//! use bridgevla_model::policy::tokenizer::{small_chat_tokenizer, SPECIAL_TOKENS};
//! let chat = small_chat_tokenizer(320).unwrap();
//! assert_eq!(chat.encode("hi").unwrap(), vec![b'h' as u32, b'i' as u32]);
//! assert_eq!(chat.token_id("<|image_pad|>"), Some(320 - 2));
//! assert_eq!(SPECIAL_TOKENS.len(), 7);
//! ```

use serde_json::json;

use crate::error::{ModelError, Result};
use crate::qwen2_5_vl::chat::ChatTokenizer;

/// Qwen's special tokens, in the last seven rows of the vocabulary.
pub const SPECIAL_TOKENS: [&str; 7] = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
];

/// The id of a special token in a small vocabulary of `vocab` rows.
pub fn special_id(token: &str, vocab: usize) -> Option<u32> {
    let first = vocab.checked_sub(SPECIAL_TOKENS.len())?;
    SPECIAL_TOKENS
        .iter()
        .position(|t| *t == token)
        .map(|i| (first + i) as u32)
}

pub const SMALL_CHAT_TEMPLATE: &str = "{% for message in messages %}<|im_start|>{{ message['role'] }}\n\
{% if message['content'] is string %}{{ message['content'] }}{% else %}{% for content in message['content'] %}\
{% if content['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>\
{% elif content['type'] == 'text' %}{{ content['text'] }}{% endif %}{% endfor %}{% endif %}<|im_end|>\n\
{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}";

/// GPT-2's reversible map from bytes to printable characters (what byte-level BPE vocabularies spell).
fn byte_chars() -> Vec<char> {
    let printable = |b: u32| (33..=126).contains(&b) || (161..=172).contains(&b) || (174..=255).contains(&b);
    let mut extra = 0;
    (0u32..256)
        .map(|b| {
            if printable(b) {
                char::from_u32(b).unwrap_or('?')
            } else {
                extra += 1;
                char::from_u32(255 + extra).unwrap_or('?')
            }
        })
        .collect()
}

/// `tokenizer.json` of the small tokenizer with `vocab` rows (at least 263).
pub fn small_tokenizer_json(vocab: usize) -> String {
    let first = vocab.saturating_sub(SPECIAL_TOKENS.len()).max(256);
    // Rows between the bytes and the special tokens are placeholders (without merges no input reaches
    // them); they keep the special tokens at the ids the preset's config expects.
    let vocab: serde_json::Map<String, serde_json::Value> = byte_chars()
        .into_iter()
        .map(|c| c.to_string())
        .chain((256..first).map(|i| format!("<|unused_{i}|>")))
        .enumerate()
        .map(|(i, t)| (t, json!(i)))
        .collect();
    let added: Vec<_> = SPECIAL_TOKENS
        .iter()
        .enumerate()
        .map(|(i, t)| {
            json!({"id": first + i, "content": t, "single_word": false, "lstrip": false, "rstrip": false,
                   "normalized": false, "special": true})
        })
        .collect();
    json!({
        "version": "1.0",
        "truncation": null,
        "padding": null,
        "added_tokens": added,
        "normalizer": null,
        "pre_tokenizer": {"type": "ByteLevel", "add_prefix_space": false, "trim_offsets": false, "use_regex": true},
        "post_processor": null,
        "decoder": {"type": "ByteLevel", "add_prefix_space": false, "trim_offsets": false, "use_regex": true},
        "model": {"type": "BPE", "dropout": null, "unk_token": null, "continuing_subword_prefix": null,
                  "end_of_word_suffix": null, "fuse_unk": false, "byte_fallback": false, "ignore_merges": false,
                  "vocab": vocab, "merges": []}
    })
    .to_string()
}

/// `tokenizer_config.json` carrying the chat template (what a checkpoint folder stores).
pub fn small_tokenizer_config_json() -> String {
    json!({"chat_template": SMALL_CHAT_TEMPLATE, "eos_token": "<|im_end|>", "pad_token": "<|endoftext|>"})
        .to_string()
}

pub fn small_chat_tokenizer(vocab: usize) -> Result<ChatTokenizer> {
    if vocab < 256 + SPECIAL_TOKENS.len() {
        return Err(ModelError::Tokenizer {
            path: "<small tokenizer>".into(),
            reason: format!("a byte-level vocabulary needs at least 263 rows, the preset has {vocab}"),
        });
    }
    let tok = small_tokenizer_json(vocab)
        .parse::<tokenizers::Tokenizer>()
        .map_err(|e| ModelError::Tokenizer {
            path: "<small tokenizer>".into(),
            reason: e.to_string(),
        })?;
    Ok(ChatTokenizer::new(tok, SMALL_CHAT_TEMPLATE.to_string()))
}
