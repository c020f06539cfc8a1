//! Vision-language co-training data (SPEC §5): LLaVA-style conversation JSON, an array of
//! `{"id", "image": "a.jpg" | ["a.jpg", "b.png"], "conversations": [{"from": "human" | "gpt",
//! "value": "<image>\n..."}]}` (JSON lines also accepted). Each record becomes one next-token
//! sample: the images (decoded RGB, PNG or JPEG) and the turns; the model crate renders the chat
//! template and puts the loss on the assistant turns.
//!
//! ```
//! use bridgevla_data::vl::{parse_records, Role};
//! let recs = parse_records(r#"[{"id": "1", "image": "x.png", "conversations": [
//!     {"from": "human", "value": "<image>\nWhat is this?"}, {"from": "gpt", "value": "A cup."}]}]"#,
//!     "mem".as_ref()).unwrap();
//! assert_eq!(recs[0].images, vec!["x.png".to_string()]);
//! assert_eq!(recs[0].turns[1].role, Role::Assistant);
//! assert_eq!(recs[0].turns[0].text, "<image>\nWhat is this?");
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{DataError, Result};
use crate::image::{RgbImage, decode_image};

/// Who speaks a turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    User,
    Assistant,
    System,
}

/// One turn of a conversation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Turn {
    pub role: Role,
    pub text: String,
}

/// One record: image paths (relative to the image root) and turns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VlRecord {
    pub id: String,
    pub images: Vec<String>,
    pub turns: Vec<Turn>,
}

/// A record with its images decoded.
#[derive(Debug, Clone)]
pub struct VlSample {
    pub id: String,
    pub images: Vec<RgbImage>,
    pub turns: Vec<Turn>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

#[derive(Deserialize)]
struct RawTurn {
    from: String,
    value: String,
}

#[derive(Deserialize)]
struct RawRecord {
    #[serde(default)]
    id: Option<serde_json::Value>,
    #[serde(default)]
    image: Option<OneOrMany>,
    #[serde(default)]
    images: Option<Vec<String>>,
    conversations: Vec<RawTurn>,
}

fn convert(raw: RawRecord, index: usize, path: &Path) -> Result<VlRecord> {
    let mut images = match raw.image {
        Some(OneOrMany::One(s)) => vec![s],
        Some(OneOrMany::Many(v)) => v,
        None => Vec::new(),
    };
    images.extend(raw.images.unwrap_or_default());
    let turns = raw
        .conversations
        .into_iter()
        .enumerate()
        .map(|(t, r)| {
            let role = match r.from.as_str() {
                "human" | "user" => Role::User,
                "gpt" | "assistant" | "model" => Role::Assistant,
                "system" => Role::System,
                other => {
                    return Err(DataError::Format {
                        path: path.into(),
                        message: format!(
                            "record {index}, turn {t}: unknown speaker {other:?} (human, gpt, system)"
                        ),
                    });
                }
            };
            Ok(Turn { role, text: r.value })
        })
        .collect::<Result<Vec<_>>>()?;
    if !turns.iter().any(|t| t.role == Role::Assistant) {
        return Err(DataError::format(
            path,
            format!("record {index}: no assistant turn to learn from"),
        ));
    }
    let placeholders: usize = turns.iter().map(|t| t.text.matches("<image>").count()).sum();
    if placeholders != 0 && placeholders != images.len() {
        return Err(DataError::format(
            path,
            format!(
                "record {index}: {placeholders} <image> placeholders for {} images",
                images.len()
            ),
        ));
    }
    let id = match raw.id {
        Some(serde_json::Value::String(s)) => s,
        Some(v) => v.to_string(),
        None => index.to_string(),
    };
    Ok(VlRecord { id, images, turns })
}

/// Parses a JSON array or JSON lines of records; `path` names the source in errors.
pub fn parse_records(text: &str, path: &Path) -> Result<Vec<VlRecord>> {
    let jerr = |m: String| DataError::Json {
        path: path.into(),
        message: m,
    };
    let raws: Vec<RawRecord> = if text.trim_start().starts_with('[') {
        serde_json::from_str(text).map_err(|e| jerr(e.to_string()))?
    } else {
        text.lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| serde_json::from_str(l).map_err(|e| jerr(format!("line {}: {e}", i + 1))))
            .collect::<Result<_>>()?
    };
    raws.into_iter()
        .enumerate()
        .map(|(i, r)| convert(r, i, path))
        .collect()
}

/// Decodes a PNG or JPEG file to RGB.
pub fn read_image(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    let bad = |message: String| DataError::Image {
        path: path.into(),
        field: "image".into(),
        frame: 0,
        message,
    };
    decode_image(&bytes).map_err(bad)
}

/// A conversation file with its image folder.
pub struct VlDataset {
    path: PathBuf,
    image_root: PathBuf,
    records: Vec<VlRecord>,
}

impl VlDataset {
    /// Reads `json`; image paths resolve against `image_root` (default: the file's folder).
    pub fn open(json: &Path, image_root: Option<&Path>) -> Result<Self> {
        let text = std::fs::read_to_string(json).map_err(|e| DataError::io(json, e))?;
        let records = parse_records(&text, json)?;
        let image_root = image_root
            .map(Path::to_path_buf)
            .unwrap_or_else(|| json.parent().unwrap_or(Path::new(".")).to_path_buf());
        Ok(VlDataset {
            path: json.to_path_buf(),
            image_root,
            records,
        })
    }

    /// Number of records.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Whether there are no records.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// The records, undecoded.
    pub fn records(&self) -> &[VlRecord] {
        &self.records
    }

    /// Record `i` with its images decoded.
    pub fn get(&self, i: usize) -> Result<VlSample> {
        let r = self.records.get(i).ok_or_else(|| DataError::NoSuchEpisode {
            path: self.path.clone(),
            episode: i,
            count: self.records.len(),
        })?;
        let images = r
            .images
            .iter()
            .map(|p| read_image(&self.image_root.join(p)))
            .collect::<Result<_>>()?;
        Ok(VlSample {
            id: r.id.clone(),
            images,
            turns: r.turns.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::encode_png;

    #[test]
    fn reads_records_and_images() {
        let dir = tempfile::tempdir().unwrap();
        let img = RgbImage::new(2, 1, vec![1, 2, 3, 4, 5, 6]).unwrap();
        std::fs::write(dir.path().join("a.png"), encode_png(&img).unwrap()).unwrap();
        let json = dir.path().join("vl.jsonl");
        std::fs::write(
            &json,
            r#"{"id": 7, "image": "a.png", "conversations": [{"from": "human", "value": "<image>\nColour?"}, {"from": "gpt", "value": "Dark."}]}"#,
        )
        .unwrap();
        let ds = VlDataset::open(&json, None).unwrap();
        let s = ds.get(0).unwrap();
        assert_eq!(s.id, "7");
        assert_eq!(s.images, vec![img]);
        assert_eq!(s.turns.len(), 2);
    }

    #[test]
    fn placeholder_count_must_match_images() {
        let err = parse_records(
            r#"[{"image": ["a", "b"], "conversations": [{"from": "human", "value": "<image>"}, {"from": "gpt", "value": "x"}]}]"#,
            Path::new("f.json"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("f.json") && err.contains("record 0") && err.contains("placeholders"),
            "{err}"
        );
    }

    #[test]
    fn unknown_speaker_and_missing_image_are_named() {
        let err = parse_records(
            r#"[{"conversations": [{"from": "bot", "value": "x"}]}]"#,
            Path::new("f.json"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("bot"));
        let dir = tempfile::tempdir().unwrap();
        let json = dir.path().join("vl.json");
        std::fs::write(&json, r#"[{"image": "nope.jpg", "conversations": [{"from": "human", "value": "<image>"}, {"from": "gpt", "value": "x"}]}]"#).unwrap();
        let err = VlDataset::open(&json, None)
            .unwrap()
            .get(0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("nope.jpg"), "{err}");
    }
}
