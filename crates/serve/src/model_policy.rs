//! The trained policy behind the server: a checkpoint folder loaded once, every request's views letterboxed
//! to the policy's square size by the same function the training loader uses (missing wrist views black),
//! one batched prediction per model-thread batch, and the metadata frame of SPEC §9.
//!
//! Real-time chunking: a request's `prev_actions` (m×14 rows of `actions`) become the model's
//! [`PrevChunk`] (eef6d columns 0–11, gripper columns 12–13) and are inpainted inside the sampler. A
//! remainder that does not fit this checkpoint (m > k) fails that request only, naming the key; the rest
//! of the batch is served.

use std::path::Path;

use bridgevla_actions::{NormMode, NormStatsFile, Normalizer, STATE_DIM, robot_state};
use bridgevla_data::image::square_view;
use bridgevla_model::policy::{BridgePolicy, ChunkRequest, PrevChunk, inference_policy};
use rmpv::Value;

use crate::protocol::{
    ACTION_COLUMNS, ImageU8, KEY_EEF_LEFT, KEY_GRIPPER, KEY_HEAD, KEY_LEFT_WRIST, KEY_RIGHT_WRIST,
    Observation, PolicyOutput,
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

    /// An already-built policy (e.g. random weights for `bench serve`) with its statistics.
    pub fn new(policy: BridgePolicy, normalizer: Normalizer) -> Self {
        ModelPolicy {
            policy,
            normalizer,
            batches: 0,
        }
    }

    pub fn config(&self) -> &bridgevla_model::policy::PolicyConfig {
        &self.policy.cfg
    }

    /// The proprioceptive state of `o` for a checkpoint that takes one (`None` for one that does not);
    /// such a checkpoint needs the request's poses and grippers, and says which key is missing.
    fn state(&self, o: &Observation) -> Result<Option<[f32; STATE_DIM]>, String> {
        if !self.policy.cfg.state_input {
            return Ok(None);
        }
        let missing = |key: &str| format!("{key}: missing (this checkpoint takes the proprioceptive state)");
        let [l, r] = o.eef_pose.as_ref().ok_or_else(|| missing(KEY_EEF_LEFT))?;
        let g = o.gripper.ok_or_else(|| missing(KEY_GRIPPER))?;
        Ok(Some(robot_state(l, r, g)))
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
            // A checkpoint trained with the proprioceptive state needs the poses and grippers.
            (s("state_input"), Value::Boolean(c.state_input)),
            // Real-time chunking (SPEC §9): what `prev_actions` / `delay` / `inpaint` mean to this server.
            (
                s("real_time_chunking"),
                Value::Map(vec![
                    (
                        s("prev_actions"),
                        s(
                            "m×14 rows in the layout of actions, 1 ≤ m ≤ horizon, row j = step t+j+1, re-expressed in the current end-effector frame",
                        ),
                    ),
                    (s("max_prev_rows"), Value::from(c.horizon as u64)),
                    (
                        s("delay"),
                        s("rows 0..delay of prev_actions are returned exactly (0 ≤ delay ≤ m)"),
                    ),
                    (s("inpaint"), Value::Array(vec![s("hard"), s("soft")])),
                ]),
            ),
        ])
    }

    fn infer_batch(&mut self, batch: &[Observation]) -> Vec<Result<PolicyOutput, String>> {
        // The remainders as f64 columns, then each checked against this checkpoint's horizon, so that one
        // robot's malformed remainder fails its own request and not its neighbours'.
        let remainders: Vec<Option<(Vec<f64>, Vec<f64>)>> = batch
            .iter()
            .map(|o| o.prev_actions.as_deref().map(split_remainder))
            .collect();
        let prev: Vec<Option<PrevChunk<'_>>> = remainders
            .iter()
            .zip(batch)
            .map(|(r, o)| {
                r.as_ref().map(|(eef6d, gripper)| PrevChunk {
                    eef6d,
                    gripper,
                    delay: o.delay,
                    mask: o.inpaint,
                })
            })
            .collect();
        let k = self.policy.cfg.horizon;
        let mut results: Vec<Option<Result<PolicyOutput, String>>> = prev
            .iter()
            .map(|p| match p.map(|p| p.validate(k)) {
                Some(Err(e)) => Some(Err(e.to_string())),
                _ => None,
            })
            .collect();
        let states: Vec<Option<[f32; STATE_DIM]>> = batch
            .iter()
            .zip(results.iter_mut())
            .map(|(o, r)| match self.state(o) {
                Ok(s) => s,
                Err(e) => {
                    r.get_or_insert(Err(e));
                    None
                }
            })
            .collect();
        let todo: Vec<usize> = (0..batch.len()).filter(|&i| results[i].is_none()).collect();
        if todo.is_empty() {
            return results.into_iter().flatten().collect();
        }
        let views: Vec<[Vec<u8>; 3]> = todo
            .iter()
            .map(|&i| {
                let o = &batch[i];
                [
                    self.square(Some(&o.head)),
                    self.square(o.left_wrist.as_ref()),
                    self.square(o.right_wrist.as_ref()),
                ]
            })
            .collect();
        let requests: Vec<ChunkRequest<'_>> = views
            .iter()
            .zip(&todo)
            .map(|(v, &i)| ChunkRequest {
                views: [&v[0], &v[1], &v[2]],
                prompt: &batch[i].prompt,
                state: states[i],
            })
            .collect();
        let todo_prev: Vec<Option<PrevChunk<'_>>> = todo.iter().map(|&i| prev[i]).collect();
        let with_wrist3d = todo.iter().any(|&i| batch[i].return_wrist3d);
        self.batches += 1;
        let predicted = self.policy.predict_with(
            &requests,
            &todo_prev,
            &self.normalizer,
            self.batches << 20,
            with_wrist3d,
        );
        match predicted {
            Ok(chunks) => {
                for (&i, c) in todo.iter().zip(chunks) {
                    let f = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
                    results[i] = Some(Ok(PolicyOutput {
                        eef6d: f(c.eef6d),
                        gripper: f(c.gripper),
                        wrist3d: c.wrist3d.map(f),
                    }));
                }
            }
            Err(e) => {
                for &i in &todo {
                    results[i] = Some(Err(e.to_string()));
                }
            }
        }
        results
            .into_iter()
            .map(|r| r.unwrap_or_else(|| Err("no result".to_string())))
            .collect()
    }
}

/// m×14 rows of `actions` → (m×12 eef6d, m×2 gripper) as f64.
fn split_remainder(rows: &[f32]) -> (Vec<f64>, Vec<f64>) {
    let n = ACTION_COLUMNS.len();
    let eef = rows
        .chunks(n)
        .flat_map(|r| r.iter().take(12).map(|&v| v as f64))
        .collect();
    let grip = rows
        .chunks(n)
        .flat_map(|r| r.iter().skip(12).map(|&v| v as f64))
        .collect();
    (eef, grip)
}
