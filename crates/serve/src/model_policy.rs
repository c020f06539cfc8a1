//! The trained policy behind the server: a checkpoint folder loaded once, every request's views letterboxed
//! to the policy's square size by the same function the training loader uses (missing wrist views black),
//! one batched prediction per model-thread batch, and the metadata frame of SPEC §9.

use std::path::Path;

use bridgevla_actions::{NormMode, NormStatsFile, Normalizer};
use bridgevla_data::image::square_view;
use bridgevla_model::policy::{BridgePolicy, ChunkRequest, inference_policy};
use rmpv::Value;

use crate::protocol::{
    ACTION_COLUMNS, ImageU8, KEY_HEAD, KEY_LEFT_WRIST, KEY_RIGHT_WRIST, Observation, PolicyOutput,
};
use crate::server::Policy;

/// A loaded checkpoint and its statistics.
pub struct ModelPolicy {
    policy: BridgePolicy,
    normalizer: Normalizer,
    /// Each batch draws new noise; the counter makes a server run reproducible from its start.
    batches: u64,
}

impl ModelPolicy {
    /// Loads `dir` (memory-mapped, untracked weights); without `norm_stats.json` actions pass through unnormalized.
    pub fn load(dir: &Path, device: &candle_core::Device) -> Result<Self, String> {
        let policy = inference_policy(dir, device).map_err(|e| format!("{}: {e}", dir.display()))?;
        let stats = NormStatsFile::load_from_dir(dir).map_err(|e| e.to_string())?;
        Ok(ModelPolicy {
            policy,
            normalizer: Normalizer::new(stats, NormMode::Quantile),
            batches: 0,
        })
    }

    fn square(&self, img: Option<&ImageU8>) -> Vec<u8> {
        let s = self.policy.cfg.image_size;
        img.map_or_else(
            || vec![0; s * s * 3],
            |i| square_view(i.width, i.height, &i.data, s),
        )
    }
}

impl Policy for ModelPolicy {
    fn metadata(&self) -> Value {
        let c = &self.policy.cfg;
        let s = |v: &str| Value::from(v);
        Value::Map(vec![
            (s("model"), s("bridgevla")),
            (s("preset"), s(&c.preset)),
            (s("horizon"), Value::from(c.horizon as u64)),
            (s("action_hz"), Value::F64(c.action_hz)),
            (
                s("action_columns"),
                Value::Array(ACTION_COLUMNS.iter().map(|c| s(c)).collect()),
            ),
            (
                s("camera_keys"),
                Value::Array(
                    [KEY_HEAD, KEY_LEFT_WRIST, KEY_RIGHT_WRIST]
                        .iter()
                        .map(|k| s(k))
                        .collect(),
                ),
            ),
            (s("image_size"), Value::from(c.image_size as u64)),
            (
                s("inference_targets"),
                Value::Array(vec![s("eef6d"), s("gripper")]),
            ),
            (s("missing_views"), s("blank")),
        ])
    }

    fn infer_batch(&mut self, batch: &[Observation]) -> Vec<Result<PolicyOutput, String>> {
        // Real-time chunking needs inpainting inside the sampler, which is not there yet: refuse rather than
        // silently ignore what the robot sent.
        if batch.iter().any(|o| o.prev_actions.is_some()) {
            return batch
                .iter()
                .map(|_| {
                    Err("prev_actions (real-time chunking) is not supported by this server yet".to_string())
                })
                .collect();
        }
        let views: Vec<[Vec<u8>; 3]> = batch
            .iter()
            .map(|o| {
                [
                    self.square(Some(&o.head)),
                    self.square(o.left_wrist.as_ref()),
                    self.square(o.right_wrist.as_ref()),
                ]
            })
            .collect();
        let requests: Vec<ChunkRequest<'_>> = views
            .iter()
            .zip(batch)
            .map(|(v, o)| ChunkRequest {
                views: [&v[0], &v[1], &v[2]],
                prompt: &o.prompt,
            })
            .collect();
        let with_wrist3d = batch.iter().any(|o| o.return_wrist3d);
        self.batches += 1;
        match self
            .policy
            .predict(&requests, &self.normalizer, self.batches << 20, with_wrist3d)
        {
            Ok(chunks) => chunks
                .into_iter()
                .map(|c| {
                    let f = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
                    Ok(PolicyOutput {
                        eef6d: f(c.eef6d),
                        gripper: f(c.gripper),
                        wrist3d: c.wrist3d.map(f),
                    })
                })
                .collect(),
            Err(e) => batch.iter().map(|_| Err(e.to_string())).collect(),
        }
    }
}
