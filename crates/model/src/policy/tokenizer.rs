//! The small tokenizer of the presets without a Qwen tokenizer (SPEC §4; `tiny`, `sim-s`, and a random
//! `bridge-4b`): byte-level, one token per byte (ids 0–255, GPT-2's byte-to-character map, as Qwen's
//! tokenizer uses), and Qwen's seven special tokens at the ids the VLM config names (`image_token_id`,
//! `vision_start_token_id`, ... and `<|im_end|>` as the first EOS id, with `<|im_start|>` and
//! `<|endoftext|>` just below it, as in Qwen's vocabulary). The other rows are placeholders that no input
//! reaches, so the embedding keeps the config's size (320 or 1,024 rows for the small presets). Any prompt
//! tokenizes.
//!
//! The chat template is Qwen2.5-VL's structure without the default system turn (which would cost every
//! prefix some 40 byte tokens): `<|im_start|>user\n` + per image `<|vision_start|><|image_pad|><|vision_end|>`
//! + the text + `<|im_end|>\n<|im_start|>assistant\n`.
//!
//! ```
//! use bridgevla_model::policy::tokenizer::small_chat_tokenizer;
//! use bridgevla_model::qwen2_5_vl::config::Qwen25VlConfig;
//! let cfg = Qwen25VlConfig::tiny();
//! let chat = small_chat_tokenizer(&cfg).unwrap();
//! assert_eq!(chat.encode("hi").unwrap(), vec![b'h' as u32, b'i' as u32]);
//! assert_eq!(chat.token_id("<|image_pad|>"), Some(cfg.image_token_id));
//! let big = small_chat_tokenizer(&Qwen25VlConfig::qwen2_5_vl_3b()).unwrap();
//! assert_eq!(big.token_id("<|image_pad|>"), Some(151_655));
//! assert_eq!(big.token_id("<|im_start|>"), Some(151_644));
//! ```

use serde_json::json;

use crate::error::{ModelError, Result};
use crate::qwen2_5_vl::chat::ChatTokenizer;
use crate::qwen2_5_vl::config::Qwen25VlConfig;

/// Qwen's special tokens and their ids in `cfg`'s vocabulary.
pub fn special_tokens(cfg: &Qwen25VlConfig) -> Result<Vec<(&'static str, u32)>> {
    let err = |reason: String| ModelError::Tokenizer {
        path: "<small tokenizer>".into(),
        reason,
    };
    let im_end = *cfg
        .eos_token_ids
        .first()
        .ok_or_else(|| err("the VLM config names no EOS token".into()))?;
    let specials = vec![
        ("<|endoftext|>", im_end.wrapping_sub(2)),
        ("<|im_start|>", im_end.wrapping_sub(1)),
        ("<|im_end|>", im_end),
        ("<|vision_start|>", cfg.vision_start_token_id),
        ("<|vision_end|>", cfg.vision_end_token_id),
        ("<|image_pad|>", cfg.image_token_id),
        ("<|video_pad|>", cfg.video_token_id),
    ];
    let vocab = cfg.text.vocab_size as u32;
    for (t, id) in &specials {
        if *id < 256 || *id >= vocab {
            return Err(err(format!(
                "{t} would get id {id}, outside the non-byte rows 256..{vocab}"
            )));
        }
    }
    let mut ids: Vec<u32> = specials.iter().map(|s| s.1).collect();
    ids.sort_unstable();
    ids.dedup();
    if ids.len() != specials.len() {
        return Err(err(format!("special token ids collide: {specials:?}")));
    }
    Ok(specials)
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

/// `tokenizer.json` of the small tokenizer for `cfg`'s vocabulary.
pub fn small_tokenizer_json(cfg: &Qwen25VlConfig) -> Result<String> {
    let specials = special_tokens(cfg)?;
    let bytes = byte_chars();
    // Special tokens sit in the model's vocabulary at their ids too, so that tokenizers keeps those ids
    // when it registers them as added tokens.
    let vocab: serde_json::Map<String, serde_json::Value> = (0..cfg.text.vocab_size as u32)
        .map(|id| {
            let token = match specials.iter().find(|s| s.1 == id) {
                Some((t, _)) => t.to_string(),
                None if id < 256 => bytes[id as usize].to_string(),
                None => format!("<|unused_{id}|>"),
            };
            (token, json!(id))
        })
        .collect();
    let added: Vec<_> = specials
        .iter()
        .map(|(t, id)| {
            json!({"id": id, "content": t, "single_word": false, "lstrip": false, "rstrip": false,
                   "normalized": false, "special": true})
        })
        .collect();
    Ok(json!({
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
    .to_string())
}

/// The small tokenizer with the policy's chat template.
pub fn small_chat_tokenizer(cfg: &Qwen25VlConfig) -> Result<ChatTokenizer> {
    let tok = small_tokenizer_json(cfg)?
        .parse::<tokenizers::Tokenizer>()
        .map_err(|e| ModelError::Tokenizer {
            path: "<small tokenizer>".into(),
            reason: e.to_string(),
        })?;
    for (t, id) in special_tokens(cfg)? {
        if tok.token_to_id(t) != Some(id) {
            return Err(ModelError::Tokenizer {
                path: "<small tokenizer>".into(),
                reason: format!("{t} got id {:?}, expected {id}", tok.token_to_id(t)),
            });
        }
    }
    Ok(ChatTokenizer::new(tok, SMALL_CHAT_TEMPLATE.to_string()))
}
