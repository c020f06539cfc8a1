//! Vision-language samples of the co-training mixture (SPEC §5): LLaVA-style datasets drawn by weight,
//! deterministically per global VL sample id (like the action loader), images letterboxed to the preset's
//! view size. A record trains its first question and answer.

use bridgevla_actions::rng::{DrawKey, Stream};
use bridgevla_data::image::letterbox;
use bridgevla_data::vl::{Role, VlDataset};

use crate::error::{Result, TrainError};
use crate::objective::VlItem;
use crate::recipe::VlEntry;

pub struct VlMixture {
    datasets: Vec<VlDataset>,
    weights: Vec<f64>,
    seed: u64,
    image_size: usize,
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
            weights: entries.iter().map(|e| e.weight.max(0.0)).collect(),
            seed,
            image_size,
        })
    }

    /// VL sample `g` of the run.
    pub fn item(&self, g: u64) -> Result<VlItem> {
        let mut rng = DrawKey {
            seed: self.seed,
            step: 0,
            sample: g,
            repeat: 0,
        }
        .stream(Stream::Data);
        let d = rng.categorical(&self.weights);
        let ds = &self.datasets[d];
        let i = rng.below(ds.len());
        let s = ds.get(i)?;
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
