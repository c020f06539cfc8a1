//! A policy checkpoint driving the simulated benchmark: the sim's [`Policy`] trait on top of the model's
//! batched prediction, with every view letterboxed by the data layer's function (as in training and
//! serving) and the checkpoint's statistics undoing the normalization. Three views of any size
//! `(height, width, 3)` in, one chunk `eef6d: (horizon, 12)` + `gripper: (horizon, 2)` out.

use std::path::Path;

use bridgevla_actions::{ChunkErrorReport, NormMode, NormStatsFile, Normalizer};
use bridgevla_data::image::square_view;
use bridgevla_data::recipe::DataEntry;
use bridgevla_model::policy::{BridgePolicy, ChunkRequest, PredictedChunk, inference_policy};
use bridgevla_sim::policy::{ActionChunk, EpisodeContext, Observation, Policy};
use bridgevla_sim::render::Rgb;
use bridgevla_sim::{Result as SimResult, SimError};
use bridgevla_train::open_loop::{OpenLoopConfig, open_loop_error};

use crate::error::{PipelineError, Result};

/// A checkpoint as the simulator's [`Policy`]; each trial reseeds its flow-matching noise from the
/// trial's seed.
pub struct CheckpointPolicy {
    name: String,
    policy: BridgePolicy,
    normalizer: Normalizer,
    seed: u64,
    calls: u64,
}

impl CheckpointPolicy {
    /// `dir` is a checkpoint folder or a training run folder (its newest checkpoint).
    pub fn load(dir: &Path, name: &str) -> Result<Self> {
        let dir = &bridgevla_train::trainer::resolve_checkpoint(dir)
            .map_err(|e| PipelineError::Checkpoint(Box::new(e)))?;
        let device = bridgevla_model::default_device().map_err(PipelineError::Device)?;
        let policy = inference_policy(dir, &device).map_err(|source| PipelineError::LoadPolicy {
            path: dir.clone(),
            source,
        })?;
        let stats = NormStatsFile::load_from_dir(dir).map_err(|source| PipelineError::NormStats {
            path: dir.clone(),
            source,
        })?;
        Ok(CheckpointPolicy {
            name: name.to_string(),
            policy,
            normalizer: Normalizer::new(stats, NormMode::Quantile),
            seed: 0,
            calls: 0,
        })
    }

    /// The open-loop error of this checkpoint's chunks on the recorded episodes of `entry`.
    pub fn open_loop(&self, entry: &DataEntry, cfg: &OpenLoopConfig) -> Result<ChunkErrorReport> {
        open_loop_error(&self.policy, &self.normalizer, entry, cfg).map_err(|source| {
            PipelineError::OpenLoop {
                policy: self.name.clone(),
                dataset: entry.path.clone(),
                source: Box::new(source),
            }
        })
    }

    fn square(&self, img: &Rgb) -> Vec<u8> {
        square_view(
            img.width as usize,
            img.height as usize,
            &img.pixels,
            self.policy.cfg.image_size,
        )
    }
}

impl Policy for CheckpointPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn reset(&mut self, ctx: &EpisodeContext<'_>) -> SimResult<()> {
        self.seed = ctx.seed;
        self.calls = 0;
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> SimResult<ActionChunk> {
        let chunk = self.predict(obs, false)?;
        Ok(ActionChunk {
            eef6d: chunk.eef6d,
            gripper: chunk.gripper,
        })
    }
}

impl CheckpointPolicy {
    /// One chunk for `obs`; with `wrist3d`, also the separate `{wrist3d}` draw (the actions are the same).
    pub fn predict(&mut self, obs: &Observation<'_>, wrist3d: bool) -> SimResult<PredictedChunk> {
        let views: Vec<Vec<u8>> = obs.images.iter().map(|i| self.square(i)).collect();
        let req = ChunkRequest {
            views: [&views[0], &views[1], &views[2]],
            prompt: obs.instruction,
        };
        self.calls += 1;
        let seed = self.seed.wrapping_mul(1_000_003).wrapping_add(self.calls);
        self.policy
            .predict(&[req], &self.normalizer, seed, wrist3d)
            .map_err(|e| SimError::Policy {
                message: e.to_string(),
            })?
            .pop()
            .ok_or_else(|| SimError::Policy {
                message: "the policy returned no chunk".into(),
            })
    }
}
