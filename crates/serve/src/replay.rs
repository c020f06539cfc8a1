//! Replaying a recorded episode against a policy server (`bridgevla client --replay`): every `stride`-th
//! step's observation (head and wrist views, instruction, end-effector poses) goes to the server in order,
//! and the report gives latency percentiles (round trip, the server's `infer_ms`, and their difference) and
//! the error of the predicted chunks against the episode's own `eef6d` / gripper chunks.
//!
//! Steps are at the server's `action_hz` (from its metadata): when the dataset's fps differs, the episode's
//! poses are resampled by timestamp and each step's images are the nearest frames, as training does. Views
//! are letterboxed client-side to the server's `image_size` by the data layer's [`square_view`], the same
//! function the server would apply (letterboxing an already square view of that size is the identity), so
//! only the pixels the model sees cross the wire. Ground truth comes from `extract_chunk` on the same track;
//! padded steps are excluded.
//!
//! Errors per valid step and arm: translation `‖p̂ − p‖` (metres), rotation the geodesic angle between the
//! predicted and recorded relative rotations (radians; never Euler differences), and gripper agreement of the
//! thresholded prediction with the recorded 0/1.
//!
//! ```
//! use bridgevla_serve::replay::Percentiles;
//! let p = Percentiles::of(&[4.0, 1.0, 3.0, 2.0]).unwrap();
//! assert_eq!((p.p50, p.p90, p.p99, p.max), (2.0, 4.0, 4.0, 4.0)); // nearest rank
//! assert_eq!(p.mean, 2.5);
//! ```

use std::path::PathBuf;
use std::time::Instant;

use bridgevla_actions::{ChunkErrorReport, ChunkErrorSums, Component, ComponentSet, extract_chunk};
use bridgevla_data::DataError;
use bridgevla_data::chunks::{default_components, track_at_rate};
use bridgevla_data::episode::View;
use bridgevla_data::image::{RgbImage, square_view};
use bridgevla_data::source::DatasetSource;
use bridgevla_model::policy::InpaintMask;
use serde::Serialize;
use thiserror::Error;

use crate::client::{ClientError, PolicyClient};
use crate::protocol::{ImageU8, Observation};
use crate::wire;

/// What to replay.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    pub episode: usize,
    /// Send every `stride`-th step (1: all of them).
    pub stride: usize,
    /// Stop after this many requests.
    pub max_requests: Option<usize>,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            episode: 0,
            stride: 1,
            max_requests: None,
        }
    }
}

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error("episode {episode} of {path}: {source}")]
    Data {
        path: PathBuf,
        episode: usize,
        // Boxed: data and socket errors are large, and this is returned on every path.
        #[source]
        source: Box<DataError>,
    },
    #[error("episode {episode} of {path}: {reason}")]
    Episode {
        path: PathBuf,
        episode: usize,
        reason: String,
    },
    #[error("server metadata: {0}")]
    Metadata(String),
    #[error("request {request} (step {step}): {source}")]
    Client {
        request: usize,
        step: usize,
        #[source]
        source: Box<ClientError>,
    },
    #[error("request {request} (step {step}): reply has {got} values in {key}, expected {expected}")]
    Reply {
        request: usize,
        step: usize,
        key: &'static str,
        expected: usize,
        got: usize,
    },
}

/// Nearest-rank percentiles of a sample, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub mean: f64,
    pub max: f64,
}

impl Percentiles {
    /// `None` for an empty sample.
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let rank = |p: f64| v[((p / 100.0 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Percentiles {
            p50: rank(50.0),
            p90: rank(90.0),
            p99: rank(99.0),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            max: v[v.len() - 1],
        })
    }
}

/// The outcome of one replay; serialized as the command's JSON line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    pub episode: usize,
    pub instruction: String,
    pub requests: usize,
    pub horizon: usize,
    pub action_hz: f64,
    /// Side the views were letterboxed to before sending (`null`: sent as recorded).
    pub image_size: Option<usize>,
    pub round_trip_ms: Option<Percentiles>,
    pub infer_ms: Option<Percentiles>,
    /// Round trip minus the server's `infer_ms`: transport, (de)serialization and queueing.
    pub overhead_ms: Option<Percentiles>,
    /// `null` when the dataset records no `eef6d` (human data).
    pub action_error: Option<ChunkErrorReport>,
}

/// Replays episode `cfg.episode` of `source` against the server behind `client`.
pub fn replay(
    client: &mut PolicyClient,
    source: &DatasetSource,
    cfg: &ReplayConfig,
) -> Result<ReplayReport, ReplayError> {
    let e = cfg.episode;
    let path = source.episode_path(e);
    let data = |source| ReplayError::Data {
        path: path.clone(),
        episode: e,
        source: Box::new(source),
    };
    let episode_err = |reason: String| ReplayError::Episode {
        path: path.clone(),
        episode: e,
        reason,
    };
    let meta = client.metadata().clone();
    let horizon = wire::get(&meta, "horizon")
        .and_then(rmpv::Value::as_u64)
        .ok_or_else(|| ReplayError::Metadata("no integer `horizon`".into()))? as usize;
    let ep = source.read_episode(e, true).map_err(data)?;
    let action_hz = wire::get(&meta, "action_hz")
        .and_then(|v| wire::scalar_f64(v, "action_hz").ok())
        .unwrap_or(ep.fps);
    let image_size = wire::get(&meta, "image_size")
        .and_then(rmpv::Value::as_u64)
        .map(|s| s as usize);

    // The track at the server's rate, and the source frame of each of its steps.
    let (track, frame_of) = track_at_rate(&ep, &path, action_hz).map_err(data)?;
    let steps: Vec<usize> = (0..track.len())
        .step_by(cfg.stride.max(1))
        .take(cfg.max_requests.unwrap_or(usize::MAX))
        .collect();
    let frames: Vec<usize> = steps.iter().map(|&t| frame_of[t]).collect();
    let read = |view: View| -> Result<Option<Vec<RgbImage>>, ReplayError> {
        source.read_frames(e, &ep, view, &frames).map_err(data)
    };
    let head = read(View::Head)?.ok_or_else(|| episode_err("no head view to replay".into()))?;
    let (left, right) = (read(View::LeftWrist)?, read(View::RightWrist)?);
    let components: ComponentSet =
        default_components(&ep).intersect([Component::Eef6d, Component::Gripper].into_iter().collect());

    let to_wire = |img: &RgbImage| -> ImageU8 {
        match image_size {
            Some(s) => ImageU8 {
                height: s,
                width: s,
                data: square_view(img.width, img.height, &img.data, s),
            },
            None => ImageU8 {
                height: img.height,
                width: img.width,
                data: img.data.clone(),
            },
        }
    };
    let (mut rt, mut infer, mut overhead) = (Vec::new(), Vec::new(), Vec::new());
    let mut sums = ChunkErrorSums::default();
    for (i, &t) in steps.iter().enumerate() {
        let obs = Observation {
            head: to_wire(&head[i]),
            left_wrist: left.as_ref().map(|v| to_wire(&v[i])),
            right_wrist: right.as_ref().map(|v| to_wire(&v[i])),
            prompt: ep.instruction.clone(),
            eef_pose: Some([track.left()[t], track.right()[t]]),
            gripper: track.gripper().map(|g| g[t]),
            return_wrist3d: false,
            prev_actions: None,
            delay: 0,
            inpaint: InpaintMask::Hard,
        };
        let start = Instant::now();
        let reply = client.infer(&obs).map_err(|source| ReplayError::Client {
            request: i,
            step: t,
            source: Box::new(source),
        })?;
        let ms = start.elapsed().as_secs_f64() * 1e3;
        rt.push(ms);
        infer.push(reply.infer_ms);
        overhead.push(ms - reply.infer_ms);
        let check = |key: &'static str, got: usize, expected: usize| {
            (got == expected).then_some(()).ok_or(ReplayError::Reply {
                request: i,
                step: t,
                key,
                expected,
                got,
            })
        };
        check("eef6d", reply.eef6d.len(), horizon * 12)?;
        check("actions", reply.actions.len(), horizon * 14)?;
        if components.is_empty() {
            continue;
        }
        let truth = extract_chunk(&track, t, horizon, components).map_err(|source| {
            data(DataError::Action {
                path: path.clone(),
                source,
            })
        })?;
        let gripper: Vec<f64> = (0..horizon)
            .flat_map(|j| [reply.actions[j * 14 + 12], reply.actions[j * 14 + 13]])
            .map(f64::from)
            .collect();
        let eef6d: Vec<f64> = reply.eef6d.iter().map(|&x| f64::from(x)).collect();
        sums.add(&truth, &eef6d, &gripper).map_err(|source| {
            data(DataError::Action {
                path: path.clone(),
                source,
            })
        })?;
    }
    let action_error = sums.report();
    Ok(ReplayReport {
        episode: e,
        instruction: ep.instruction.clone(),
        requests: steps.len(),
        horizon,
        action_hz,
        image_size,
        round_trip_ms: Percentiles::of(&rt),
        infer_ms: Percentiles::of(&infer),
        overhead_ms: Percentiles::of(&overhead),
        action_error,
    })
}
