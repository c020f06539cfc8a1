//! Vision-language samples of the co-training mixture (SPEC §5): LLaVA-style datasets drawn by weight,
//! deterministically per global VL sample id (like the action loader), images letterboxed to the preset's
//! view size. A record trains its first question and answer.
//!
//! A record that cannot be used (an unreadable image, no question or no answer) is reported once
//! ([`VlMixture::skipped`]) and its draw moves on to the next record of the same seeded stream, so a run
//! keeps every good record and stays a function of the seed and the data (a resumed run draws the same).

use bridgevla_actions::rng::{DrawKey, Stream};
use bridgevla_data::image::letterbox;
use bridgevla_data::vl::{Role, VlDataset};

use std::path::PathBuf;
use std::sync::Mutex;

use crate::error::{Result, TrainError};
use crate::objective::VlItem;
use crate::recipe::VlEntry;

/// Draws in a row that may find unusable records before a VL sample is an error: a mixture this
/// damaged is a wrong path or a broken copy, not a few bad files.
const MAX_DRAWS: usize = 64;

/// A VL record left out of the mixture, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct SkippedVlRecord {
    pub dataset: PathBuf,
    pub record: usize,
    pub error: String,
}

pub struct VlMixture {
    datasets: Vec<VlDataset>,
    paths: Vec<PathBuf>,
    weights: Vec<f64>,
    seed: u64,
    image_size: usize,
    skipped: Mutex<Vec<SkippedVlRecord>>,
}

impl VlMixture {
    pub fn open(entries: &[VlEntry], seed: u64, image_size: usize) -> Result<Self> {
        let mut datasets = Vec::new();
        for e in entries {
            let ds = VlDataset::open(&e.path, e.image_root.as_deref())?;
            if ds.is_empty() {
                return Err(TrainError::Config(format!(
                    "VL dataset {} has no records",
                    e.path.display()
                )));
            }
            datasets.push(ds);
        }
        Ok(VlMixture {
            datasets,
            paths: entries.iter().map(|e| e.path.clone()).collect(),
            weights: entries.iter().map(|e| e.weight.max(0.0)).collect(),
            seed,
            image_size,
            skipped: Mutex::default(),
        })
    }

    /// The records left out so far, each once.
    pub fn skipped(&self) -> Vec<SkippedVlRecord> {
        self.skipped.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// VL sample `g` of the run: the first usable record of its seeded draws.
    pub fn item(&self, g: u64) -> Result<VlItem> {
        let mut rng = DrawKey {
            seed: self.seed,
            step: 0,
            sample: g,
            repeat: 0,
        }
        .stream(Stream::Data);
        let mut last = None;
        for _ in 0..MAX_DRAWS {
            let d = rng.categorical(&self.weights);
            let i = rng.below(self.datasets[d].len());
            match self.record(d, i, g) {
                Ok(item) => return Ok(item),
                Err(e) => {
                    let skipped = SkippedVlRecord {
                        dataset: self.paths[d].clone(),
                        record: i,
                        error: e.to_string(),
                    };
                    if let Ok(mut s) = self.skipped.lock()
                        && !s.contains(&skipped)
                    {
                        s.push(skipped);
                    }
                    last = Some(e);
                }
            }
        }
        Err(TrainError::Config(format!(
            "VL sample {g}: {MAX_DRAWS} draws in a row found no usable record; the last: {}",
            last.map(|e| e.to_string()).unwrap_or_default()
        )))
    }

    /// Record `i` of dataset `d` as VL sample `g`.
    fn record(&self, d: usize, i: usize, g: u64) -> Result<VlItem> {
        let s = self.datasets[d].get(i)?;
        let question = s.turns.iter().position(|t| t.role == Role::User);
        let (question, answer) = match question {
            Some(q) => (
                &s.turns[q],
                s.turns[q + 1..].iter().find(|t| t.role == Role::Assistant),
            ),
            None => {
                return Err(TrainError::Config(format!("VL record {} has no user turn", s.id)));
            }
        };
        let answer = answer.ok_or_else(|| {
            TrainError::Config(format!("VL record {} has no answer after its question", s.id))
        })?;
        Ok(VlItem {
            global_id: g,
            images: s
                .images
                .iter()
                .map(|img| letterbox(img, self.image_size).data)
                .collect(),
            // The images are in the user turn already; LLaVA's `<image>` placeholders are not text.
            question: question.text.replace("<image>", "").trim().to_string(),
            answer: answer.text.clone(),
        })
    }
}
