//! A policy checkpoint driving the simulated benchmark and the ALOHA scenes: the sim's [`LearnedPolicy`]
//! on top of the model's
//! batched prediction, with every view letterboxed by the data layer's function (as in training and
//! serving) and the checkpoint's statistics undoing the normalization. Three views of any size
//! `(height, width, 3)` in, one chunk `eef6d: (horizon, 12)` + `gripper: (horizon, 2)` out.

use std::path::Path;

use bridgevla_actions::{
    ChunkErrorReport, NormMode, NormStatsFile, Normalizer, Pose, reexpress_eef6d, robot_state,
};
use bridgevla_data::image::square_view;
use bridgevla_data::recipe::DataEntry;
use bridgevla_model::policy::{
    BridgePolicy, ChunkRequest, InpaintMask, PolicyConfig, PredictedChunk, PrevChunk, inference_policy,
};
use bridgevla_sim::policy::{ActionChunk, LearnedPolicy, Observation};
use bridgevla_sim::render::Rgb;
use bridgevla_sim::{Result as SimResult, SimError};
use bridgevla_train::open_loop::{OpenLoopConfig, open_loop_error};

use crate::error::{PipelineError, Result};

/// A checkpoint as the simulator's [`LearnedPolicy`]; each trial reseeds its flow-matching noise from the
/// trial's seed.
pub struct CheckpointPolicy {
    name: String,
    policy: BridgePolicy,
    normalizer: Normalizer,
    seed: u64,
    calls: u64,
    /// Real-time chunking in the loop (None: every chunk is drawn afresh).
    inpaint: Option<InpaintMask>,
    last: Option<LastChunk>,
}

/// The chunk last returned, with the arm poses and frame it is relative to.
struct LastChunk {
    eef6d: Vec<f64>,
    gripper: Vec<f64>,
    poses: [Pose; 2],
    frame: usize,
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
            inpaint: None,
            last: None,
        })
    }

    /// Draws each chunk with the unexecuted remainder of the previous one as a real-time-chunking
    /// constraint (SPEC §9; the simulator waits for the policy, so the delay is 0 and only a soft mask
    /// constrains anything), as a robot driven through `serve` with `prev_actions` would.
    pub fn with_inpainting(mut self, mask: InpaintMask) -> Self {
        self.inpaint = Some(mask);
        self
    }

    /// Starts the sampler from noise scaled by `scale` instead of the checkpoint's `noise_scale`.
    pub fn with_noise_scale(mut self, scale: f64) -> Self {
        self.policy.cfg.noise_scale = scale;
        self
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

impl LearnedPolicy for CheckpointPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    /// A new episode: the flow-matching noise reseeded from `seed`, no previous chunk.
    fn start(&mut self, seed: u64) {
        self.seed = seed;
        self.calls = 0;
        self.last = None;
    }

    fn chunk(&mut self, obs: &Observation<'_>) -> SimResult<ActionChunk> {
        let chunk = self.predict(obs, false)?;
        Ok(ActionChunk {
            eef6d: chunk.eef6d,
            gripper: chunk.gripper,
        })
    }
}

impl CheckpointPolicy {
    /// The settings the checkpoint was trained with (its horizon, `action_hz`, view size).
    pub fn config(&self) -> &PolicyConfig {
        &self.policy.cfg
    }

    /// One chunk for `obs`; with `wrist3d`, also the separate `{wrist3d}` draw (the actions are the same).
    pub fn predict(&mut self, obs: &Observation<'_>, wrist3d: bool) -> SimResult<PredictedChunk> {
        let views: Vec<Vec<u8>> = obs.images.iter().map(|i| self.square(i)).collect();
        let req = ChunkRequest {
            views: [&views[0], &views[1], &views[2]],
            prompt: obs.instruction,
            state: Some(robot_state(&obs.eef[0], &obs.eef[1], obs.gripper)),
        };
        self.calls += 1;
        let seed = self.seed.wrapping_mul(1_000_003).wrapping_add(self.calls);
        let policy_error = |e: &dyn std::fmt::Display| SimError::Policy {
            message: e.to_string(),
        };
        let remainder = match (&self.inpaint, &self.last) {
            (Some(_), Some(last)) => remainder(last, obs).map_err(|e| policy_error(&e))?,
            _ => None,
        };
        let prev = remainder
            .as_ref()
            .zip(self.inpaint)
            .map(|((eef6d, gripper), mask)| PrevChunk {
                eef6d,
                gripper,
                delay: 0,
                mask,
            });
        let chunk = self
            .policy
            .predict_with(&[req], &[prev], &self.normalizer, seed, wrist3d)
            .map_err(|e| policy_error(&e))?
            .pop()
            .ok_or_else(|| SimError::Policy {
                message: "the policy returned no chunk".into(),
            })?;
        if self.inpaint.is_some() {
            self.last = Some(LastChunk {
                eef6d: chunk.eef6d.clone(),
                gripper: chunk.gripper.clone(),
                poses: obs.eef,
                frame: obs.frame,
            });
        }
        Ok(chunk)
    }
}

/// The steps of `last` not yet executed at `obs` (frames since it was drawn), re-expressed in the arm
/// frames of `obs`; None when it has run out.
fn remainder(
    last: &LastChunk,
    obs: &Observation<'_>,
) -> bridgevla_actions::Result<Option<(Vec<f64>, Vec<f64>)>> {
    let k = last.gripper.len() / 2;
    let done = obs.frame.saturating_sub(last.frame);
    if done >= k {
        return Ok(None);
    }
    let eef6d = reexpress_eef6d(
        &last.eef6d[done * 12..],
        [&last.poses[0], &last.poses[1]],
        [&obs.eef[0], &obs.eef[1]],
    )?;
    Ok(Some((eef6d, last.gripper[done * 2..].to_vec())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use bridgevla_actions::execute_eef6d;

    fn observation<'a>(images: &'a [Rgb; 3], eef: [Pose; 2], frame: usize) -> Observation<'a> {
        Observation {
            images,
            instruction: "open the drawer",
            eef,
            gripper: [0.0, 0.0],
            head: Pose::identity(),
            frame,
        }
    }

    #[test]
    fn the_remainder_is_what_was_not_executed_in_the_new_frames() {
        let k = 4;
        let poses = [
            Pose::from_xyz_euler([0.3, 0.2, 0.1], [0.1, -0.2, 0.3]),
            Pose::from_xyz_euler([-0.3, 0.2, 0.1], [0.0, 0.2, -0.1]),
        ];
        let last = LastChunk {
            eef6d: (0..k * 12).map(|i| 0.01 * (i % 7) as f64).collect(),
            gripper: (0..k * 2).map(|i| (i % 3) as f64 / 2.0).collect(),
            poses,
            frame: 10,
        };
        let moved = [
            poses[0] * Pose::from_xyz_euler([0.02, 0.0, -0.01], [0.0, 0.05, 0.0]),
            poses[1] * Pose::from_xyz_euler([0.0, 0.01, 0.0], [0.02, 0.0, 0.0]),
        ];
        let images = [Rgb::black(0, 0), Rgb::black(0, 0), Rgb::black(0, 0)];
        let (eef6d, gripper) = remainder(&last, &observation(&images, moved, 13))
            .unwrap()
            .unwrap();
        // One step is left: the same world targets, relative to the new poses.
        assert_eq!(gripper, last.gripper[3 * 2..]);
        let want = execute_eef6d([&poses[0], &poses[1]], &last.eef6d[3 * 12..]).unwrap();
        let got = execute_eef6d([&moved[0], &moved[1]], &eef6d).unwrap();
        for side in 0..2 {
            let d = want[0][side].relative(&got[0][side]).to_xyz_euler();
            assert!(d.iter().all(|v| v.abs() < 1e-9), "{d:?}");
        }
        assert!(
            remainder(&last, &observation(&images, moved, 14))
                .unwrap()
                .is_none()
        );
    }
}
