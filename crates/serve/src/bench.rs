//! Load against any openpi-protocol server (ours or openpi's Python one): `clients` threads, each with its
//! own [`PolicyClient`], send `requests` observations in total and time every round trip. Server overhead
//! is the round trip minus the `server_timing.infer_ms` the server reports for its model call, so the same
//! client measures both servers the same way (`bridgevla bench serve`).
//!
//! [`CheapPolicy`] is the "equally cheap policy" of the comparison: it costs a fixed time per request and
//! returns zeros, so that our server and openpi's Python design can be compared around the same model cost.
//!
//! The observation is deterministic: `views` views of `size × size` RGB, a short prompt and both
//! end-effector poses, so that the reply carries absolute targets as a robot's would.
//!
//! ```
//! use bridgevla_serve::bench::bench_observation;
//! let obs = bench_observation(8, 2);
//! assert_eq!((obs.head.height, obs.head.width, obs.head.data.len()), (8, 8, 8 * 8 * 3));
//! assert!(obs.left_wrist.is_some() && obs.right_wrist.is_none() && obs.eef_pose.is_some());
//! ```

use std::time::{Duration, Instant};

use bridgevla_actions::Pose;
use bridgevla_model::policy::InpaintMask;
use serde::Serialize;

use crate::client::{ClientError, PolicyClient};
use crate::protocol::PolicyOutput;
use crate::protocol::{ImageU8, Observation};
use crate::replay::Percentiles;
use crate::server::Policy;

/// How much load to send.
#[derive(Debug, Clone, Copy)]
pub struct LoadConfig {
    /// Requests in total (split evenly over the clients), after warm-up.
    pub requests: usize,
    pub clients: usize,
    /// Untimed requests per client first (connection, allocator and model warm-up).
    pub warmup: usize,
}

/// Latencies of one load run, milliseconds, and the throughput over its wall time.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoadReport {
    pub requests: usize,
    pub clients: usize,
    pub round_trip_ms: Option<Percentiles>,
    pub infer_ms: Option<Percentiles>,
    pub overhead_ms: Option<Percentiles>,
    pub requests_per_s: f64,
}

/// The benchmark's observation: `views` (1–3) views of `size²` pixels.
pub fn bench_observation(size: usize, views: usize) -> Observation {
    let img = |seed: usize| ImageU8 {
        height: size,
        width: size,
        data: (0..size * size * 3)
            .map(|i| ((i * 7 + seed * 31) % 251) as u8)
            .collect(),
    };
    Observation {
        head: img(0),
        left_wrist: (views >= 2).then(|| img(1)),
        right_wrist: (views >= 3).then(|| img(2)),
        prompt: "put the red cup into the bowl".into(),
        eef_pose: Some([
            Pose::from_xyz_euler([0.3, 0.2, 0.9], [0.1, -0.2, 0.3]),
            Pose::from_xyz_euler([-0.3, 0.2, 0.9], [0.0, 0.4, -1.0]),
        ]),
        gripper: Some([0.0, 1.0]),
        return_wrist3d: false,
        prev_actions: None,
        delay: 0,
        inpaint: InpaintMask::Hard,
    }
}

/// Drives the server at `url` with `obs` and reports latencies and requests/s.
pub fn drive(url: &str, obs: &Observation, cfg: LoadConfig) -> Result<LoadReport, ClientError> {
    let clients = cfg.clients.max(1);
    let per_client = cfg.requests.div_ceil(clients);
    // Connect everyone and warm up before the clock starts, so that connection set-up is not counted.
    let mut connected = (0..clients)
        .map(|_| {
            let mut c = PolicyClient::connect(url)?;
            for _ in 0..cfg.warmup {
                c.infer(obs)?;
            }
            Ok(c)
        })
        .collect::<Result<Vec<_>, ClientError>>()?;
    let start = Instant::now();
    let samples: Vec<Vec<(f64, f64)>> = std::thread::scope(|s| {
        let handles: Vec<_> = connected
            .iter_mut()
            .map(|client| {
                s.spawn(move || -> Result<Vec<(f64, f64)>, ClientError> {
                    let mut out = Vec::with_capacity(per_client);
                    for _ in 0..per_client {
                        let t = Instant::now();
                        let reply = client.infer(obs)?;
                        out.push((t.elapsed().as_secs_f64() * 1e3, reply.infer_ms));
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or(Err(ClientError::Closed)))
            .collect::<Result<Vec<_>, _>>()
    })?;
    let wall = start.elapsed().as_secs_f64();
    for c in connected {
        c.close();
    }
    let all: Vec<(f64, f64)> = samples.into_iter().flatten().collect();
    let rt: Vec<f64> = all.iter().map(|s| s.0).collect();
    let infer: Vec<f64> = all.iter().map(|s| s.1).collect();
    let overhead: Vec<f64> = all.iter().map(|s| s.0 - s.1).collect();
    Ok(LoadReport {
        requests: all.len(),
        clients,
        round_trip_ms: Percentiles::of(&rt),
        infer_ms: Percentiles::of(&infer),
        overhead_ms: Percentiles::of(&overhead),
        requests_per_s: all.len() as f64 / wall.max(1e-9),
    })
}

/// A policy that costs `per_request` of wall time for every observation of a batch (so batching buys it
/// nothing, as for openpi's server, which runs one request at a time) and returns zero chunks of horizon k.
#[derive(Debug, Clone)]
pub struct CheapPolicy {
    pub per_request: Duration,
    pub horizon: usize,
}

impl Policy for CheapPolicy {
    fn metadata(&self) -> rmpv::Value {
        rmpv::Value::Map(vec![
            ("model".into(), "cheap".into()),
            ("horizon".into(), rmpv::Value::from(self.horizon as u64)),
        ])
    }

    fn infer_batch(&mut self, batch: &[Observation]) -> Vec<Result<PolicyOutput, String>> {
        std::thread::sleep(self.per_request * batch.len() as u32);
        batch
            .iter()
            .map(|_| {
                Ok(PolicyOutput {
                    eef6d: vec![0.0; self.horizon * 12],
                    gripper: vec![0.0; self.horizon * 2],
                    wrist3d: None,
                })
            })
            .collect()
    }
}
