//! Open-loop action error of a policy on recorded episodes: every `stride`-th step's views and
//! instruction, assembled exactly as the training loader does, go through the policy's inference
//! (target set `{eef6d, gripper}`, the checkpoint's statistics undone), and the chunk is compared with the
//! recorded one ([`ChunkErrorSums`]: translation, rotation, gripper agreement, beside the recorded motion).
//!
//! This separates "fits its data" from "executes": the learning ladder's first rung and the CI learning
//! test read it.

use bridgevla_actions::{ChunkErrorReport, ChunkErrorSums, Component, ComponentSet, Normalizer};
use bridgevla_data::loader::{LoaderConfig, Sample, SampleReader};
use bridgevla_data::recipe::DataEntry;
use bridgevla_model::policy::{BridgePolicy, ChunkRequest};

use crate::error::{Result, TrainError};

/// Which steps to compare.
#[derive(Debug, Clone)]
pub struct OpenLoopConfig {
    /// Episodes of the dataset (`None`: every episode).
    pub episodes: Option<Vec<usize>>,
    /// Every `stride`-th step of each episode.
    pub stride: usize,
    /// Observations per inference batch.
    pub batch: usize,
    /// Noise seed of the sampler.
    pub seed: u64,
}

impl Default for OpenLoopConfig {
    fn default() -> Self {
        OpenLoopConfig {
            episodes: None,
            stride: 4,
            batch: 8,
            seed: 0,
        }
    }
}

/// The open-loop error of `policy` on the episodes of `entry` (a robot dataset: it must record `eef6d`).
pub fn open_loop_error(
    policy: &BridgePolicy,
    normalizer: &Normalizer,
    entry: &DataEntry,
    cfg: &OpenLoopConfig,
) -> Result<ChunkErrorReport> {
    let pc = &policy.cfg;
    let mut lc = LoaderConfig::new(pc.image_size, pc.horizon, 1);
    lc.action_hz = pc.action_hz;
    lc.stage_components = [Component::Eef6d, Component::Gripper]
        .into_iter()
        .collect::<ComponentSet>();
    let reader = SampleReader::new(std::slice::from_ref(entry), lc, None)?;
    let episodes = cfg
        .episodes
        .clone()
        .unwrap_or_else(|| (0..reader.episodes(0)).collect());
    // Samples are read and predicted a batch at a time, so a long dataset's views are never all in memory.
    let batch = cfg.batch.max(1);
    let mut sums = ChunkErrorSums::default();
    let mut pending = Vec::with_capacity(batch);
    // Each batch's noise is seeded by the samples compared before it.
    let mut done = 0;
    let mut flush = |pending: &mut Vec<Sample>, sums: &mut ChunkErrorSums| -> Result<()> {
        compare(policy, normalizer, pending, cfg.seed.wrapping_add(done), sums)?;
        done += pending.len() as u64;
        pending.clear();
        Ok(())
    };
    for &e in &episodes {
        for t in (0..reader.steps(0, e)?).step_by(cfg.stride.max(1)) {
            let Some(sample) = reader.sample_at(0, e, t)? else {
                continue;
            };
            if sample.chunk.eef6d.is_none() {
                return Err(TrainError::Config(format!(
                    "{}: open-loop error needs recorded eef6d (a robot dataset)",
                    entry.path.display()
                )));
            }
            pending.push(sample);
            if pending.len() == batch {
                flush(&mut pending, &mut sums)?;
            }
        }
    }
    if !pending.is_empty() {
        flush(&mut pending, &mut sums)?;
    }
    sums.report()
        .ok_or_else(|| TrainError::Config(format!("{}: no step to compare", entry.path.display())))
}

/// Predicts one batch of samples (noise from `seed`) and adds their errors to `sums`.
fn compare(
    policy: &BridgePolicy,
    normalizer: &Normalizer,
    samples: &[Sample],
    seed: u64,
    sums: &mut ChunkErrorSums,
) -> Result<()> {
    let requests: Vec<ChunkRequest> = samples
        .iter()
        .map(|s| ChunkRequest {
            views: [&s.images[0].data, &s.images[1].data, &s.images[2].data],
            prompt: &s.instruction,
            state: s.state,
        })
        .collect();
    let chunks = policy.predict(&requests, normalizer, seed, false)?;
    for (s, c) in samples.iter().zip(&chunks) {
        sums.add(&s.chunk, &c.eef6d, &c.gripper)?;
    }
    Ok(())
}
