//! `metrics.jsonl`: one JSON object per logged step (`{"step": N, "loss": .., "loss/wrist3d": .., ...}`),
//! flushed line by line so that a killed run keeps everything it logged. Reopened for a resumed run, it drops
//! the lines past the checkpoint's step, which the resumed run logs again.
//!
//! ```
//! use bridgevla_train::metrics::MetricsLog;
//! let path = std::env::temp_dir().join(format!("metrics-doc-{}.jsonl", std::process::id()));
//! let mut log = MetricsLog::open(&path, None)?;
//! for step in 1..=4 { log.write(step, &[("loss", 1.0 / step as f64)])?; }
//! drop(log);
//! let log = MetricsLog::open(&path, Some(2))?; // resumed from the step-2 checkpoint
//! assert_eq!(MetricsLog::read(&path)?.len(), 2);
//! # drop(log); std::fs::remove_file(&path)?;
//! # Ok::<(), std::io::Error>(())
//! ```

use std::fs::{File, OpenOptions};
use std::io::{self, BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

pub struct MetricsLog {
    path: PathBuf,
    file: File,
}

impl MetricsLog {
    /// Opens for appending; with `resume_from`, first keeps only the lines with `step ≤ resume_from`.
    pub fn open(path: &Path, resume_from: Option<u64>) -> io::Result<Self> {
        match resume_from {
            Some(step) if path.exists() => {
                let kept: Vec<Value> = Self::read(path)?
                    .into_iter()
                    .filter(|v| v.get("step").and_then(Value::as_u64).is_some_and(|s| s <= step))
                    .collect();
                let mut text = String::new();
                for v in kept {
                    text.push_str(&v.to_string());
                    text.push('\n');
                }
                // Through a temporary file and a rename, so a kill while trimming keeps the old log whole.
                let tmp = path.with_extension("jsonl.tmp");
                std::fs::write(&tmp, text)?;
                std::fs::rename(&tmp, path)?;
            }
            None if path.exists() => std::fs::write(path, "")?,
            _ => {}
        }
        let file = OpenOptions::new().create(true).append(true).open(path)?;
        Ok(MetricsLog {
            path: path.to_path_buf(),
            file,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn write(&mut self, step: u64, values: &[(&str, f64)]) -> io::Result<()> {
        let mut m = Map::new();
        m.insert("step".into(), step.into());
        for (k, v) in values {
            // JSON has no NaN: a non-finite value is logged as null rather than breaking the file.
            m.insert(
                (*k).into(),
                serde_json::Number::from_f64(*v).map_or(Value::Null, Value::Number),
            );
        }
        writeln!(self.file, "{}", Value::Object(m))?;
        self.file.flush()
    }

    /// Every complete line of a metrics file; a torn last line (a crash mid-write) is ignored.
    pub fn read(path: &Path) -> io::Result<Vec<Value>> {
        let reader = BufReader::new(File::open(path)?);
        let mut out = Vec::new();
        for line in reader.lines() {
            if let Ok(v) = serde_json::from_str::<Value>(&line?) {
                out.push(v);
            }
        }
        Ok(out)
    }
}
