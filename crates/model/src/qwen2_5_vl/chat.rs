//! The tokenizer (`tokenizer.json`, via the `tokenizers` crate) and the chat template rendered with
//! `minijinja` the way transformers renders it (`trim_blocks`, `lstrip_blocks`).
//!
//! The prompt of `vlm generate` and of the policy prefix is one user turn holding the images, then
//! the text, with the generation prompt appended. Each `<|image_pad|>` the template writes is then
//! expanded to the number of merged patches of its image, as `Qwen2_5_VLProcessor` does.
//!
//! Shapes: `(n images, text)` -> rendered string -> token ids `(s)`.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{ModelError, Result};

/// The image placeholder token the template writes once per image.
pub const IMAGE_PAD: &str = "<|image_pad|>";

/// Tokenizer plus chat template of one model folder.
pub struct ChatTokenizer {
    tokenizer: tokenizers::Tokenizer,
    template: String,
    template_path: PathBuf,
    tokenizer_path: PathBuf,
}

impl std::fmt::Debug for ChatTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChatTokenizer")
            .field("tokenizer_path", &self.tokenizer_path)
            .field("template_path", &self.template_path)
            .finish()
    }
}

#[derive(Serialize)]
struct Content<'a> {
    #[serde(rename = "type")]
    kind: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    text: Option<&'a str>,
}

#[derive(Serialize)]
struct Message<'a> {
    role: &'a str,
    content: Vec<Content<'a>>,
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|error| ModelError::Io {
        path: path.to_path_buf(),
        error,
    })
}

fn template_from_json(path: &Path) -> Result<Option<String>> {
    let text = read(path)?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|error| ModelError::Json {
        path: path.to_path_buf(),
        error,
    })?;
    Ok(match v.get("chat_template") {
        Some(serde_json::Value::String(s)) => Some(s.clone()),
        // A list of named templates: take "default".
        Some(serde_json::Value::Array(list)) => list
            .iter()
            .find(|t| t.get("name").and_then(|n| n.as_str()) == Some("default"))
            .and_then(|t| t.get("template"))
            .and_then(|t| t.as_str())
            .map(str::to_string),
        _ => None,
    })
}

/// Finds the chat template: `chat_template.jinja`, else `chat_template.json`, else
/// `tokenizer_config.json` (SPEC §8).
pub fn find_template(folder: &Path) -> Result<(String, PathBuf)> {
    let jinja = folder.join("chat_template.jinja");
    if jinja.exists() {
        return Ok((read(&jinja)?, jinja));
    }
    for name in ["chat_template.json", "tokenizer_config.json"] {
        let p = folder.join(name);
        if p.exists()
            && let Some(t) = template_from_json(&p)?
        {
            return Ok((t, p));
        }
    }
    Err(ModelError::Template {
        path: folder.to_path_buf(),
        reason: "no chat template in chat_template.jinja, chat_template.json or tokenizer_config.json".into(),
    })
}

impl ChatTokenizer {
    /// Loads `tokenizer.json` and the chat template of a model folder.
    pub fn from_folder(folder: &Path) -> Result<Self> {
        let tokenizer_path = folder.join("tokenizer.json");
        if !tokenizer_path.exists() {
            return Err(ModelError::Tokenizer {
                path: tokenizer_path,
                reason: "file not found".into(),
            });
        }
        let tokenizer =
            tokenizers::Tokenizer::from_file(&tokenizer_path).map_err(|e| ModelError::Tokenizer {
                path: tokenizer_path.clone(),
                reason: e.to_string(),
            })?;
        let (template, template_path) = find_template(folder)?;
        Ok(Self {
            tokenizer,
            template,
            template_path,
            tokenizer_path,
        })
    }

    /// From parts already in memory (the project's own small tokenizers).
    pub fn new(tokenizer: tokenizers::Tokenizer, template: String) -> Self {
        Self {
            tokenizer,
            template,
            template_path: PathBuf::from("<memory>"),
            tokenizer_path: PathBuf::from("<memory>"),
        }
    }

    pub fn tokenizer(&self) -> &tokenizers::Tokenizer {
        &self.tokenizer
    }

    fn template_err(&self, e: impl std::fmt::Display) -> ModelError {
        ModelError::Template {
            path: self.template_path.clone(),
            reason: format!("{e:#}"),
        }
    }

    /// One user turn with `n_images` images then `text`, plus the assistant's generation prompt.
    pub fn render_user_turn(&self, n_images: usize, text: &str) -> Result<String> {
        let mut content: Vec<Content> = (0..n_images)
            .map(|_| Content {
                kind: "image",
                text: None,
            })
            .collect();
        content.push(Content {
            kind: "text",
            text: Some(text),
        });
        let messages = vec![Message {
            role: "user",
            content,
        }];
        let mut env = minijinja::Environment::new();
        // transformers compiles chat templates with these two set.
        env.set_trim_blocks(true);
        env.set_lstrip_blocks(true);
        env.add_function(
            "raise_exception",
            |msg: String| -> std::result::Result<String, minijinja::Error> {
                Err(minijinja::Error::new(minijinja::ErrorKind::InvalidOperation, msg))
            },
        );
        env.add_template("chat", &self.template)
            .map_err(|e| self.template_err(e))?;
        let tmpl = env.get_template("chat").map_err(|e| self.template_err(e))?;
        tmpl.render(minijinja::context! {
            messages => messages,
            add_generation_prompt => true,
            add_vision_id => false,
        })
        .map_err(|e| self.template_err(e))
    }

    /// Replaces the i-th `<|image_pad|>` with `tokens_per_image[i]` copies.
    pub fn expand_image_pads(&self, rendered: &str, tokens_per_image: &[usize]) -> Result<String> {
        let parts: Vec<&str> = rendered.split(IMAGE_PAD).collect();
        if parts.len() != tokens_per_image.len() + 1 {
            return Err(self.template_err(format!(
                "the template wrote {} image placeholder(s) for {} image(s)",
                parts.len() - 1,
                tokens_per_image.len()
            )));
        }
        let mut out = String::from(parts[0]);
        for (n, part) in tokens_per_image.iter().zip(&parts[1..]) {
            out.push_str(&IMAGE_PAD.repeat(*n));
            out.push_str(part);
        }
        Ok(out)
    }

    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let enc = self
            .tokenizer
            .encode(text, true)
            .map_err(|e| ModelError::Tokenizer {
                path: self.tokenizer_path.clone(),
                reason: e.to_string(),
            })?;
        Ok(enc.get_ids().to_vec())
    }

    /// Decodes, skipping special tokens (what `batch_decode(..., skip_special_tokens=True)` prints).
    pub fn decode(&self, ids: &[u32]) -> Result<String> {
        self.tokenizer
            .decode(ids, true)
            .map_err(|e| ModelError::Tokenizer {
                path: self.tokenizer_path.clone(),
                reason: e.to_string(),
            })
    }

    /// The token ids of a user turn with images of `tokens_per_image` merged patches each.
    pub fn prompt_ids(&self, tokens_per_image: &[usize], text: &str) -> Result<Vec<u32>> {
        let rendered = self.render_user_turn(tokens_per_image.len(), text)?;
        self.encode(&self.expand_image_pads(&rendered, tokens_per_image)?)
    }

    /// The id of a token such as `<|image_pad|>`, if the vocabulary has it.
    pub fn token_id(&self, token: &str) -> Option<u32> {
        self.tokenizer.token_to_id(token)
    }
}
