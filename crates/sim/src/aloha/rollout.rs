//! Closed-loop rollouts of the ALOHA tasks through the policy interface ([`crate::policy`]): at frame t
//! the actor sees an [`Observation`] (views top / left wrist / right wrist when rendering, the reached
//! end-effector poses, gripper states, the top camera's pose) and answers an [`ActionChunk`] (`eef6d`
//! k×12 relative to the observed poses, `gripper` k×2); its first `execute_steps` run as world targets
//! `W[t]·a_i` (the actions crate's `execute_eef6d`), grippers thresholded at 0.5, then it is asked again
//! (or, with `ensemble`, one frame of ACT's temporal ensemble: the benchmark's [`crate::eval`] execution).
//! This is the path `bridgevla eval` drives a learned policy through; [`ExpertChunks`] answers ACT's
//! scripted plan this way, so the expert's success rates are measured through it.
//!
//! The actor is a closure rather than a [`crate::policy::Policy`] because `Policy::reset` takes the
//! benchmark's procedural `Setup` and `Sim`; wrap a learned policy (reset by the caller) as
//! `|obs| policy.act(obs)`.
//!
//! ```
//! use bridgevla_sim::aloha::RolloutConfig;
//! let cfg = RolloutConfig::default();
//! assert_eq!((cfg.execute_steps, cfg.max_frames, cfg.image_size), (10, 400, None));
//! ```

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

use super::assets::AssetDir;
use super::render::AlohaRenderer;
use super::task::{AlohaSetup, EPISODE_FRAMES, EpisodeOutcome, MAX_STAGE};
use crate::error::{Result, SimError};
use crate::eval::{Execution, Query};
use crate::policy::{ActionChunk, Observation, plan_chunk};
use crate::render::Rgb;
use crate::tasks::Plan;

/// How a rollout runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutConfig {
    /// Steps of each chunk executed before asking again (clamped to the chunk's k).
    pub execute_steps: usize,
    /// ACT's temporal ensembling with weights `exp(-m·i)` (queried every frame) instead of
    /// `execute_steps`, as `eval --ensemble` runs it on our tasks.
    pub ensemble: Option<f64>,
    /// Frames before the episode ends (the original episode length by default).
    pub max_frames: usize,
    /// Render the three views at this (width, height) for the actor; `None` gives it empty images.
    pub image_size: Option<(u32, u32)>,
    /// Stop as soon as stage 4 is reached (evaluation) or run the whole episode (expert recording).
    pub stop_on_success: bool,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        Self {
            execute_steps: 10,
            ensemble: None,
            max_frames: EPISODE_FRAMES,
            image_size: None,
            stop_on_success: false,
        }
    }
}

/// ACT's scripted expert as a chunking actor: at frame t it answers its plan's next `horizon` steps
/// relative to the *observed* poses, exactly as [`crate::policy::ExpertPolicy`] does for the other tasks.
#[derive(Debug, Clone)]
pub struct ExpertChunks {
    pub horizon: usize,
    plan: Plan,
}

impl ExpertChunks {
    pub fn new(plan: Plan, horizon: usize) -> Self {
        Self {
            horizon: horizon.max(1),
            plan,
        }
    }

    pub fn act(&self, obs: &Observation<'_>) -> Result<ActionChunk> {
        Ok(plan_chunk(&self.plan, self.horizon, obs))
    }
}

/// MuJoCo's world pose of camera `cam` (MuJoCo axes: looking along −z).
pub(crate) fn camera_pose(sim: &super::AlohaSim, cam: usize) -> Isometry3<f64> {
    let p = sim.data().cam_xpos()[cam];
    let m = sim.data().cam_xmat()[cam];
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&m));
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The id of the `top` camera (the head view).
pub(crate) fn top_camera(sim: &super::AlohaSim) -> Result<usize> {
    sim.model()
        .name_to_id(
            mujoco_rs::prelude::MjtObjBase::mjOBJ_CAMERA,
            super::render::CAMERAS[0],
        )
        .ok_or_else(|| SimError::MissingName {
            kind: "camera",
            name: super::render::CAMERAS[0].to_string(),
        })
}

/// Runs one episode of `setup` with `act` choosing the chunks.
pub fn rollout(
    setup: &AlohaSetup,
    dir: &AssetDir,
    cfg: &RolloutConfig,
    act: &mut dyn FnMut(&Observation<'_>) -> Result<ActionChunk>,
) -> Result<EpisodeOutcome> {
    let mut sim = setup.sim(dir)?;
    let mut renderer = match cfg.image_size {
        Some((w, h)) => Some(AlohaRenderer::new(&sim, w, h)?),
        None => None,
    };
    let top = top_camera(&sim)?;
    let mut stages = Vec::with_capacity(cfg.max_frames);
    let mut execution = Execution::new(cfg.execute_steps, cfg.ensemble);
    'episode: while sim.frame_index() < cfg.max_frames {
        let images = match renderer.as_mut() {
            Some(r) => r.render_all(&mut sim)?,
            None => [Rgb::black(0, 0), Rgb::black(0, 0), Rgb::black(0, 0)],
        };
        let obs = Observation::of_state(
            &images,
            &setup.instruction,
            sim.eef_poses(),
            sim.grip(),
            &camera_pose(&sim, top),
            sim.frame_index(),
        );
        let q = Query::new(&obs, act(&obs)?)?;
        for (t, g) in execution.frames(&q) {
            sim.frame([*t[0].isometry(), *t[1].isometry()], [g[0] > 0.5, g[1] > 0.5]);
            let s = sim.stage();
            stages.push(s);
            if sim.frame_index() >= cfg.max_frames || (cfg.stop_on_success && s >= MAX_STAGE) {
                break 'episode;
            }
        }
    }
    let highest = stages.iter().copied().max().unwrap_or(0);
    Ok(EpisodeOutcome {
        task: setup.task.name().to_string(),
        seed: setup.seed,
        stages,
        highest,
        success: highest >= MAX_STAGE,
    })
}

/// The scripted expert of `setup` through [`rollout`] (chunks of `horizon`, all executed).
pub fn expert_rollout(setup: &AlohaSetup, dir: &AssetDir, horizon: usize) -> Result<EpisodeOutcome> {
    // The plan is made from the initial state, as the expert sees it at reset.
    let plan = setup.plan(&setup.sim(dir)?);
    let expert = ExpertChunks::new(plan, horizon);
    let cfg = RolloutConfig {
        execute_steps: horizon,
        ..RolloutConfig::default()
    };
    rollout(setup, dir, &cfg, &mut |obs| expert.act(obs))
}

/// The scripted expert's success over a range of seeds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SweepReport {
    pub task: String,
    pub episodes: usize,
    pub successes: usize,
    pub rate: f64,
    /// (seed, highest stage) of every failed episode.
    pub failed: Vec<(u64, u8)>,
}

/// Runs [`expert_rollout`] (chunks of `horizon`) on every seed in `seeds` of `task`: the issue's ≥ 95 %
/// check, for a benchmark command or the `#[ignore]`d sweep test.
pub fn expert_sweep(
    task: super::AlohaTask,
    seeds: std::ops::Range<u64>,
    dir: &AssetDir,
    horizon: usize,
) -> Result<SweepReport> {
    let mut failed = Vec::new();
    let mut episodes = 0;
    for seed in seeds {
        let out = expert_rollout(&AlohaSetup::new(task, seed), dir, horizon)?;
        episodes += 1;
        if !out.success {
            failed.push((seed, out.highest));
        }
    }
    let successes = episodes - failed.len();
    Ok(SweepReport {
        task: task.name().to_string(),
        episodes,
        successes,
        rate: successes as f64 / episodes.max(1) as f64,
        failed,
    })
}
