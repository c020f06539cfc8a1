//! A deterministic policy for transport tests: its outputs are a function of the request, so a reply that
//! reaches the wrong client, or a lost one, is detected.

use std::sync::{Arc, Mutex};

use bridgevla_serve::{Observation, Policy, PolicyOutput};
use rmpv::Value;

pub const K: usize = 4;

#[derive(Clone)]
pub struct EchoPolicy {
    /// Sizes of the batches the model thread formed.
    pub batches: Arc<Mutex<Vec<usize>>>,
    pub delay_ms: u64,
    /// Steps per chunk (a long horizon makes big replies).
    pub horizon: usize,
}

impl Default for EchoPolicy {
    fn default() -> Self {
        EchoPolicy {
            batches: Arc::default(),
            delay_ms: 0,
            horizon: K,
        }
    }
}

/// The value the policy writes into every eef6d entry: the number in the prompt, plus the head image's
/// first byte / 1000.
pub fn expected_value(obs: &Observation) -> f32 {
    let n: f32 = obs
        .prompt
        .split_whitespace()
        .last()
        .and_then(|w| w.parse().ok())
        .unwrap_or(0.0);
    n + obs.head.data[0] as f32 / 1000.0
}

impl Policy for EchoPolicy {
    fn metadata(&self) -> Value {
        Value::Map(vec![
            ("model".into(), "echo".into()),
            ("horizon".into(), Value::from(self.horizon as u64)),
            ("action_hz".into(), Value::F64(15.0)),
        ])
    }

    fn infer_batch(&mut self, batch: &[Observation]) -> Vec<Result<PolicyOutput, String>> {
        self.batches.lock().expect("lock").push(batch.len());
        if self.delay_ms > 0 {
            std::thread::sleep(std::time::Duration::from_millis(self.delay_ms));
        }
        batch
            .iter()
            .map(|obs| {
                if obs.prompt == "fail" {
                    return Err("the policy refused".to_string());
                }
                let (v, k) = (expected_value(obs), self.horizon);
                Ok(PolicyOutput {
                    eef6d: vec![v * 1e-3; k * 12],
                    gripper: (0..k * 2).map(|i| i as f32 / (k * 2) as f32).collect(),
                    wrist3d: obs.return_wrist3d.then(|| vec![v; k * 6]),
                })
            })
            .collect()
    }
}

// Shared by several test binaries; not every one uses it.
#[allow(dead_code)]
pub fn observation(prompt: &str, first_byte: u8) -> Observation {
    let mut data = vec![0u8; 8 * 6 * 3];
    data[0] = first_byte;
    Observation {
        head: bridgevla_serve::ImageU8 {
            height: 8,
            width: 6,
            data,
        },
        left_wrist: None,
        right_wrist: None,
        prompt: prompt.into(),
        eef_pose: None,
        gripper: None,
        return_wrist3d: false,
        prev_actions: None,
        delay: 0,
        inpaint: Default::default(),
    }
}
