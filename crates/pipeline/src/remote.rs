//! A policy server as the simulator's policy: `bridgevla eval --server ws://HOST:PORT` evaluates any
//! server that speaks openpi's websocket protocol (SPEC §9: `bridgevla serve`, or a Python policy behind
//! openpi's server) on our tasks and on the ALOHA scenes, through the same chunk execution as a
//! checkpoint. Each query sends the three views, the instruction, the end-effector poses and gripper
//! states; the reply's `eef6d` (k×12, relative to the poses sent) and raw `gripper` (k×2) are the chunk.

use bridgevla_serve::wire;
use bridgevla_serve::{ImageU8, Observation as Request, PolicyClient};
use bridgevla_sim::policy::{ActionChunk, LearnedPolicy, Observation};
use bridgevla_sim::render::Rgb;
use bridgevla_sim::{Result as SimResult, SimError};

use crate::error::{PipelineError, Result};

pub struct RemotePolicy {
    url: String,
    client: PolicyClient,
}

impl RemotePolicy {
    /// Connects to `url` and reads the server's metadata frame.
    pub fn connect(url: &str) -> Result<Self> {
        let client = PolicyClient::connect(url).map_err(|source| PipelineError::Connect {
            url: url.to_string(),
            source,
        })?;
        Ok(RemotePolicy {
            url: url.to_string(),
            client,
        })
    }

    /// The rate of the server's chunk steps, when its metadata frame states one (`action_hz`).
    pub fn action_hz(&self) -> Option<f64> {
        wire::get(self.client.metadata(), "action_hz").and_then(|v| wire::scalar_f64(v, "action_hz").ok())
    }
}

impl LearnedPolicy for RemotePolicy {
    fn name(&self) -> String {
        self.url.clone()
    }

    // The server keeps no episode state this side could reset.
    fn start(&mut self, _seed: u64) {}

    fn chunk(&mut self, obs: &Observation<'_>) -> SimResult<ActionChunk> {
        let view = |i: &Rgb| ImageU8 {
            height: i.height as usize,
            width: i.width as usize,
            data: i.pixels.clone(),
        };
        let wrist = |i: &Rgb| (!i.pixels.is_empty()).then(|| view(i));
        let request = Request {
            head: view(&obs.images[0]),
            left_wrist: wrist(&obs.images[1]),
            right_wrist: wrist(&obs.images[2]),
            prompt: obs.instruction.to_string(),
            eef_pose: Some(obs.eef),
            gripper: Some(obs.gripper),
            return_wrist3d: false,
            prev_actions: None,
            delay: 0,
            inpaint: Default::default(),
        };
        let reply = self.client.infer(&request).map_err(|e| SimError::Policy {
            message: format!("{}: {e}", self.url),
        })?;
        let f64s = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect();
        Ok(ActionChunk {
            eef6d: f64s(&reply.eef6d),
            gripper: f64s(&reply.gripper),
        })
    }
}
