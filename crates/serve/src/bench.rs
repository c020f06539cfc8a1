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
//! With [`RtcLoad`], each client runs real-time chunking as a robot would: after each reply it "executes"
//! `execute` steps (its poses become those targets), and its next request carries the rest of the chunk
//! re-expressed in the new end-effector frame as `prev_actions`, with `delay`; the first `delay` rows of
//! each reply must come back exactly (counted in [`LoadReport::rtc_pinned_mismatches`]). A failed request
//! is counted, not fatal: that client stops and the run goes on.
//!
//! ```
//! use bridgevla_serve::bench::bench_observation;
//! let obs = bench_observation(8, 2);
//! assert_eq!((obs.head.height, obs.head.width, obs.head.data.len()), (8, 8, 8 * 8 * 3));
//! assert!(obs.left_wrist.is_some() && obs.right_wrist.is_none() && obs.eef_pose.is_some());
//! ```

use std::time::{Duration, Instant};

use bridgevla_actions::{Pose, execute_eef6d};
use bridgevla_model::policy::InpaintMask;
use serde::Serialize;

use crate::client::{ClientError, PolicyClient, Reply};
use crate::execution::reexpress_remainder;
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
    /// Real-time chunking requests (`prev_actions` + `delay`) after each client's first reply.
    pub rtc: Option<RtcLoad>,
}

/// A client's real-time chunking loop: steps executed between requests, and the delay it announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RtcLoad {
    /// Steps of each chunk executed before the next request (clamped to 1..k−1).
    pub execute: usize,
    /// `delay` of each request (clamped to the remainder's rows).
    pub delay: usize,
}

impl RtcLoad {
    /// The default for horizon k: half the chunk executed, a quarter of it as delay (at least 1).
    pub fn for_horizon(k: usize) -> RtcLoad {
        RtcLoad {
            execute: (k / 2).max(1),
            delay: (k / 4).max(1),
        }
    }
}

/// Latencies of one load run, milliseconds, and the throughput over its wall time.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoadReport {
    /// Requests answered.
    pub requests: usize,
    pub clients: usize,
    /// Requests that got an error (or no reply); each stops its client.
    pub failed: usize,
    /// The first failure's message.
    pub first_error: Option<String>,
    /// Answered requests that carried `prev_actions`.
    pub rtc_requests: usize,
    /// Of those, replies whose first `delay` rows differ from the `prev_actions` sent (should be 0).
    pub rtc_pinned_mismatches: usize,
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

/// The request after `reply` in a real-time-chunking loop that sent `sent`: `rtc.execute` steps executed
/// (the poses move to their targets when `sent` had poses), the rest as `prev_actions` in the new frame.
/// `None` when the chunk has a single step (nothing remains).
pub fn next_rtc_request(
    sent: &Observation,
    reply: &Reply,
    rtc: RtcLoad,
) -> Result<Option<Observation>, ClientError> {
    let k = reply.horizon;
    let cols = crate::protocol::ACTION_COLUMNS.len();
    if k < 2 || reply.actions.len() != k * cols {
        return Ok(None);
    }
    let executed = rtc.execute.clamp(1, k - 1);
    let rest = &reply.actions[executed * cols..];
    let delay = rtc.delay.min(k - executed);
    let bad = |e: bridgevla_actions::ActionError| ClientError::Server(format!("reply's eef6d: {e}"));
    let (prev, poses) = match &sent.eef_pose {
        Some([l, r]) => {
            let chunk: Vec<f64> = reply.eef6d.iter().map(|&v| v as f64).collect();
            let targets = execute_eef6d([l, r], &chunk).map_err(bad)?;
            let [nl, nr] = targets[executed - 1];
            let prev = reexpress_remainder(rest, [l, r], [&nl, &nr]).map_err(bad)?;
            (prev, Some([nl, nr]))
        }
        None => (rest.to_vec(), None),
    };
    Ok(Some(Observation {
        eef_pose: poses,
        prev_actions: Some(prev),
        delay,
        ..sent.clone()
    }))
}

/// Whether the first `delay` rows of `reply.actions` are the `prev_actions` that `sent` carried.
fn pinned_rows_match(sent: &Observation, reply: &Reply) -> bool {
    let Some(prev) = &sent.prev_actions else {
        return true;
    };
    let n = sent.delay * crate::protocol::ACTION_COLUMNS.len();
    reply.actions.len() >= n
        && prev.len() >= n
        && reply.actions[..n]
            .iter()
            .zip(&prev[..n])
            .all(|(&got, &want)| (got - want).abs() <= 1e-4 * want.abs().max(1.0))
}

/// One client's timed requests: (round trip, infer) per answered request, RTC counts, and its failure.
#[derive(Default)]
struct ClientRun {
    samples: Vec<(f64, f64)>,
    rtc_requests: usize,
    rtc_mismatches: usize,
    error: Option<String>,
}

fn run_client(
    client: &mut PolicyClient,
    obs: &Observation,
    requests: usize,
    rtc: Option<RtcLoad>,
) -> ClientRun {
    let mut run = ClientRun::default();
    let mut request = obs.clone();
    for _ in 0..requests {
        let t = Instant::now();
        let reply = match client.infer(&request) {
            Ok(r) => r,
            Err(e) => {
                run.error = Some(e.to_string());
                break;
            }
        };
        run.samples
            .push((t.elapsed().as_secs_f64() * 1e3, reply.infer_ms));
        if request.prev_actions.is_some() {
            run.rtc_requests += 1;
            run.rtc_mismatches += usize::from(!pinned_rows_match(&request, &reply));
        }
        if let Some(rtc) = rtc {
            match next_rtc_request(&request, &reply, rtc) {
                Ok(Some(next)) => request = next,
                Ok(None) => {}
                Err(e) => {
                    run.error = Some(e.to_string());
                    break;
                }
            }
        }
    }
    run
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
    let runs: Vec<ClientRun> = std::thread::scope(|s| {
        let handles: Vec<_> = connected
            .iter_mut()
            .map(|client| s.spawn(move || run_client(client, obs, per_client, cfg.rtc)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| ClientRun {
                    error: Some("the client thread panicked".into()),
                    ..ClientRun::default()
                })
            })
            .collect()
    });
    let wall = start.elapsed().as_secs_f64();
    for c in connected {
        c.close();
    }
    let failed = runs.iter().filter(|r| r.error.is_some()).count();
    let first_error = runs.iter().find_map(|r| r.error.clone());
    let rtc_requests = runs.iter().map(|r| r.rtc_requests).sum();
    let rtc_pinned_mismatches = runs.iter().map(|r| r.rtc_mismatches).sum();
    let all: Vec<(f64, f64)> = runs.into_iter().flat_map(|r| r.samples).collect();
    let rt: Vec<f64> = all.iter().map(|s| s.0).collect();
    let infer: Vec<f64> = all.iter().map(|s| s.1).collect();
    let overhead: Vec<f64> = all.iter().map(|s| s.0 - s.1).collect();
    Ok(LoadReport {
        requests: all.len(),
        clients,
        failed,
        first_error,
        rtc_requests,
        rtc_pinned_mismatches,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A k-step reply whose step j moves both arms by (j+1)·(1, 2, 3) cm and turns them by 0.1·(j+1) rad
    /// about z; grippers closed from step 2.
    fn reply(k: usize) -> Reply {
        let mut eef6d = Vec::new();
        let mut actions = Vec::new();
        for j in 0..k {
            let s = (j + 1) as f32;
            let arm = [0.01 * s, 0.02 * s, 0.03 * s, 0.0, 0.0, 0.1 * s];
            let row: Vec<f32> = arm.iter().chain(&arm).copied().collect();
            eef6d.extend(&row);
            actions.extend(&row);
            actions.extend([(j >= 2) as u8 as f32, 0.0]);
        }
        Reply {
            horizon: k,
            actions,
            eef6d,
            gripper: vec![0.0; k * 2],
            wrist3d: None,
            eef_target: None,
            infer_ms: 1.0,
        }
    }

    #[test]
    fn the_next_rtc_request_carries_the_unexecuted_rest_in_the_new_frame() {
        let sent = bench_observation(4, 1);
        let [l, r] = sent.eef_pose.unwrap();
        let rtc = RtcLoad { execute: 2, delay: 1 };
        let next = next_rtc_request(&sent, &reply(4), rtc)
            .unwrap()
            .expect("a remainder");
        assert_eq!(next.delay, 1);
        let prev = next.prev_actions.as_ref().unwrap();
        assert_eq!(prev.len(), 2 * 14);
        // The arms moved to the second step's targets.
        let chunk: Vec<f64> = reply(4).eef6d.iter().map(|&v| v as f64).collect();
        let targets = execute_eef6d([&l, &r], &chunk).unwrap();
        let [nl, nr] = next.eef_pose.unwrap();
        assert!((nl.translation() - targets[1][0].translation()).norm() < 1e-12);
        // The remainder, executed from the new poses, reaches the same absolute targets (steps 3 and 4).
        let rest: Vec<f64> = prev
            .chunks(14)
            .flat_map(|row| row[..12].iter().map(|&v| v as f64))
            .collect();
        let again = execute_eef6d([&nl, &nr], &rest).unwrap();
        for (j, poses) in again.iter().enumerate() {
            for side in 0..2 {
                let (got, want) = (&poses[side], &targets[j + 2][side]);
                assert!((got.translation() - want.translation()).norm() < 1e-6, "step {j}");
                assert!(got.rotation().angle_to(want.rotation()) < 1e-6, "step {j}");
            }
        }
        // Grippers are copied: step 3 is closed on the left.
        assert_eq!((prev[12], prev[13]), (1.0, 0.0));
        // The same images and prompt go out again.
        assert_eq!((&next.head, &next.prompt), (&sent.head, &sent.prompt));
    }

    #[test]
    fn the_delay_is_clamped_to_the_remainder_and_a_one_step_chunk_leaves_none() {
        let sent = bench_observation(4, 1);
        let rtc = RtcLoad { execute: 3, delay: 5 };
        let next = next_rtc_request(&sent, &reply(4), rtc).unwrap().unwrap();
        assert_eq!((next.delay, next.prev_actions.unwrap().len()), (1, 14));
        assert!(next_rtc_request(&sent, &reply(1), rtc).unwrap().is_none());
        assert_eq!(RtcLoad::for_horizon(16), RtcLoad { execute: 8, delay: 4 });
        assert_eq!(RtcLoad::for_horizon(1), RtcLoad { execute: 1, delay: 1 });
    }

    #[test]
    fn pinned_rows_are_compared_only_up_to_the_delay() {
        let mut sent = bench_observation(4, 1);
        let r = reply(4);
        sent.prev_actions = Some(r.actions[..2 * 14].to_vec());
        sent.delay = 2;
        assert!(pinned_rows_match(&sent, &r));
        let mut moved = r.clone();
        moved.actions[14] += 0.01;
        assert!(!pinned_rows_match(&sent, &moved));
        sent.delay = 1;
        assert!(pinned_rows_match(&sent, &moved), "row 1 is past the delay");
    }
}
