//! `meta/info.json` of a LeRobot dataset (v2.1 and v3.0), with the project's extra top-level
//! `"bridgevla"` object (SPEC §7), and the Python-style path templates it holds
//! (`"data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"`).
//!
//! ```
//! use bridgevla_data::lerobot::info::format_template;
//! let p = format_template("data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
//!     &[("chunk_index", "0".into()), ("file_index", "12".into())]).unwrap();
//! assert_eq!(p, "data/chunk-000/file-012.parquet");
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::episode::{Intrinsics, SourceKind};
use crate::error::{DataError, Result};

/// Codebase versions this crate reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Version {
    V21,
    V30,
}

/// The project's extra metadata object in `info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BridgevlaMeta {
    pub source_kind: SourceKind,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head_intrinsics: Option<Intrinsics>,
}

/// One entry of `features`. `shape` and `names` come in many forms in published datasets
/// (`[7]`, `7`, `null`, a list of names, `{"motors": [...]}`), so they are kept as raw JSON and
/// interpreted by [`Feature::dims`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    #[serde(default)]
    pub shape: Value,
    #[serde(default)]
    pub names: Value,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<Value>,
}

impl Feature {
    /// The shape as a list of sizes (`7` and `[7]` both give `[7]`; a missing shape gives `[]`).
    pub fn dims(&self) -> Vec<usize> {
        match &self.shape {
            Value::Number(n) => n.as_u64().map(|v| vec![v as usize]).unwrap_or_default(),
            Value::Array(a) => a.iter().filter_map(Value::as_u64).map(|v| v as usize).collect(),
            _ => Vec::new(),
        }
    }

    /// Whether the feature holds camera frames (`image` in parquet, or `video`).
    pub fn is_visual(&self) -> bool {
        self.dtype == "image" || self.dtype == "video"
    }
}

fn default_chunks_size() -> usize {
    1000
}

/// `meta/info.json`. Unknown keys are kept and written back unchanged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InfoJson {
    pub codebase_version: String,
    #[serde(default)]
    pub robot_type: Option<String>,
    pub total_episodes: usize,
    pub total_frames: usize,
    #[serde(default)]
    pub total_tasks: usize,
    #[serde(default = "default_chunks_size")]
    pub chunks_size: usize,
    pub fps: f64,
    #[serde(default)]
    pub splits: BTreeMap<String, String>,
    pub data_path: String,
    #[serde(default)]
    pub video_path: Option<String>,
    pub features: BTreeMap<String, Feature>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bridgevla: Option<BridgevlaMeta>,
    #[serde(flatten)]
    pub other: serde_json::Map<String, Value>,
}

impl InfoJson {
    /// Reads and parses `root/meta/info.json`; a missing key or a value of the wrong type is an
    /// error naming the key.
    pub fn read(root: &Path) -> Result<Self> {
        let path = root.join("meta").join("info.json");
        let text = std::fs::read_to_string(&path).map_err(|e| DataError::io(&path, e))?;
        let json = |message: String| DataError::Json {
            path: path.clone(),
            message,
        };
        let value: Value = serde_json::from_str(&text).map_err(|e| json(e.to_string()))?;
        check_keys(&value, &path)?;
        serde_json::from_value(value).map_err(|e| json(e.to_string()))
    }

    /// Writes `root/meta/info.json` (pretty, as LeRobot does).
    pub fn write(&self, root: &Path) -> Result<()> {
        let path = root.join("meta").join("info.json");
        let text = serde_json::to_string_pretty(self).map_err(|e| DataError::Json {
            path: path.clone(),
            message: e.to_string(),
        })?;
        std::fs::write(&path, text).map_err(|e| DataError::io(&path, e))
    }

    /// The codebase version, or an error naming the file for versions this crate cannot read.
    pub fn version(&self, root: &Path) -> Result<Version> {
        match self.codebase_version.as_str() {
            "v2.0" | "v2.1" => Ok(Version::V21),
            "v3.0" => Ok(Version::V30),
            other => Err(DataError::format(
                root.join("meta/info.json"),
                format!("codebase_version {other:?} is not supported (v2.1 and v3.0 are)"),
            )),
        }
    }
}

/// Checks the keys [`InfoJson`] reads before serde does: with `#[serde(flatten)]` serde's own type
/// errors name neither the key nor the line.
fn check_keys(value: &Value, path: &Path) -> Result<()> {
    let obj = value.as_object().ok_or_else(|| DataError::Json {
        path: path.into(),
        message: "expected a JSON object at the top level".into(),
    })?;
    let count = |v: &Value| v.is_u64();
    let text = |v: &Value| v.is_string();
    let text_or_null = |v: &Value| v.is_string() || v.is_null();
    let fps = |v: &Value| v.as_f64().is_some_and(|f| f.is_finite() && f > 0.0);
    type Check = fn(&Value) -> bool;
    let keys: [(&str, bool, Check, &str); 10] = [
        ("codebase_version", true, text, "a string"),
        ("total_episodes", true, count, "a non-negative integer"),
        ("total_frames", true, count, "a non-negative integer"),
        ("total_tasks", false, count, "a non-negative integer"),
        ("chunks_size", false, count, "a non-negative integer"),
        ("fps", true, fps, "a positive number"),
        ("data_path", true, text, "a string"),
        ("video_path", false, text_or_null, "a string or null"),
        ("robot_type", false, text_or_null, "a string or null"),
        ("features", true, Value::is_object, "an object"),
    ];
    let bad = |field: String, expected: &str, got: &Value| {
        let mut got = got.to_string();
        if got.len() > 40 {
            got = format!("{}…", &got[..got.floor_char_boundary(40)]);
        }
        DataError::BadShape {
            path: path.into(),
            field,
            expected: expected.into(),
            got,
        }
    };
    for (key, required, ok, expected) in keys {
        match obj.get(key) {
            None if required => {
                return Err(DataError::MissingField {
                    path: path.into(),
                    field: key.into(),
                });
            }
            Some(v) if !ok(v) => return Err(bad(key.into(), expected, v)),
            _ => {}
        }
    }
    for (name, f) in obj["features"].as_object().into_iter().flatten() {
        match f.get("dtype") {
            Some(d) if d.is_string() => {}
            Some(d) => return Err(bad(format!("features.{name}.dtype"), "a string", d)),
            None => return Err(bad(format!("features.{name}"), "an object with a `dtype`", f)),
        }
    }
    Ok(())
}

/// Fills a Python `str.format` template holding `{name}` and `{name:0Nd}` fields.
pub fn format_template(template: &str, values: &[(&str, String)]) -> std::result::Result<String, String> {
    let mut out = String::with_capacity(template.len() + 16);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..]
            .find('}')
            .ok_or_else(|| format!("unclosed '{{' in {template:?}"))?
            + open;
        let field = &rest[open + 1..close];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let value = values
            .iter()
            .find(|(k, _)| *k == name)
            .map(|(_, v)| v.as_str())
            .ok_or_else(|| format!("template {template:?} names unknown field {name:?}"))?;
        let width: usize = spec
            .trim_start_matches('0')
            .trim_end_matches('d')
            .parse()
            .unwrap_or(0);
        if spec.starts_with('0') && value.len() < width {
            out.extend(std::iter::repeat_n('0', width - value.len()));
        }
        out.push_str(value);
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn v21_template() {
        let p = format_template(
            "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            &[
                ("episode_chunk", "1".into()),
                ("video_key", "observation.images.top".into()),
                ("episode_index", "1042".into()),
            ],
        )
        .unwrap();
        assert_eq!(p, "videos/chunk-001/observation.images.top/episode_001042.mp4");
    }

    #[test]
    fn shapes_in_all_forms() {
        let f = |s: &str| serde_json::from_str::<Feature>(s).unwrap().dims();
        assert_eq!(f(r#"{"dtype": "float32", "shape": [7], "names": null}"#), vec![7]);
        assert_eq!(
            f(r#"{"dtype": "float32", "shape": 7, "names": {"motors": ["a"]}}"#),
            vec![7]
        );
        assert_eq!(
            f(r#"{"dtype": "video", "shape": [480, 640, 3], "names": ["height", "width", "channel"]}"#),
            vec![480, 640, 3]
        );
        assert_eq!(f(r#"{"dtype": "int64"}"#), Vec::<usize>::new());
    }
}
