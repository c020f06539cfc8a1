//! ALOHA expert episodes as LeRobot v3.0 datasets (`bridgevla sim collect --tasks aloha_*`), of the robot
//! or of a human doing the same ([`super::human`], `--embodiment human_lab`), through the same [`Episode`]
//! and writer as the benchmark's [`crate::collect`].
//!
//! Per frame t (50 Hz, [`FRAME_HZ`]; frame 0 is the initial state, frame j+1 the state after the expert's
//! j-th command, so an episode has [`EPISODE_FRAMES`] + 1 frames):
//! - `head_camera`: the `top` camera's `T_wc` in OpenCV axes (`T_mujoco · diag(1, −1, −1, 1)`, SPEC §1);
//!   for a human the swaying head camera's;
//! - `left_wrist` / `right_wrist`: the reached world poses of the `aloha_eef_l` / `aloha_eef_r` sites;
//!   for a human the hands' poses as an estimator reports them;
//! - `gripper` [left, right] ∈ {0, 1} (1 = closed; a human's hand closure);
//! - images `H × W × 3` u8 when `image_size > 0`: top (as `observation.images.head`), left wrist, right
//!   wrist (a human's head view only); head intrinsics from the `top` camera's field of view.
//!
//!
//! The instruction is [`AlohaTask::instruction`], the prompt the evaluation's rollouts give a policy.
//!
//! ```
//! use bridgevla_sim::aloha::collect::COLLECTED_FRAMES;
//! assert_eq!(COLLECTED_FRAMES, 401); // 8 s at 50 Hz, plus the initial state
//! ```

use std::path::PathBuf;
use std::sync::Arc;

use bridgevla_data::episode::{Episode, FrameSource, Intrinsics, View};
use bridgevla_data::image::RgbImage;
use bridgevla_data::lerobot::writer::DatasetMeta;

use super::AlohaTask;
use super::assets::AssetDir;
use super::human::{closure, hand_pose, head_pose};
use super::render::AlohaRenderer;
use super::rollout::{camera_pose, top_camera};
use super::sim::{AlohaSim, FRAME_HZ};
use super::task::{AlohaSetup, EPISODE_FRAMES, MAX_STAGE};
use crate::collect::{CollectSummary, Runs, pose_row};
use crate::embodiment::{HumanStyle, WristEstimator};
use crate::error::{Result, SimError};
use crate::geom::mujoco_to_opencv;
use crate::render::{Rgb, intrinsics};
use crate::rng::SimRng;
use crate::scene::Embodiment;

/// Settings of an ALOHA `sim collect`.
#[derive(Debug, Clone)]
pub struct AlohaCollectConfig {
    /// Robot, or a human ([`Embodiment::HumanLab`]) performing the same expert motion.
    pub embodiment: Embodiment,
    pub tasks: Vec<AlohaTask>,
    /// Episodes per task.
    pub episodes: usize,
    /// First seed; episode i of a task uses training seed `seed + i` (failed expert runs are skipped and
    /// replaced by the next seed).
    pub seed: u64,
    pub out: PathBuf,
    /// Image size (square); 0 disables rendering (poses only).
    pub image_size: u32,
    pub assets: AssetDir,
}

/// One recorded expert episode.
#[derive(Debug, Clone)]
pub struct AlohaRecorded {
    pub task: AlohaTask,
    pub seed: u64,
    pub episode: Episode,
    /// Stage after every command (frames 1..).
    pub stages: Vec<u8>,
    pub success: bool,
}

fn to_image(r: Rgb) -> RgbImage {
    RgbImage {
        width: r.width as usize,
        height: r.height as usize,
        data: r.pixels,
    }
}

/// Runs ACT's scripted expert of `task` on training seed `seed` (its plan executed frame by frame, as
/// [`super::run_expert`]) and records it as `embodiment` ([`Embodiment::Robot`] or
/// [`Embodiment::HumanLab`]); renders when `renderer` is given (built on a sim of the same embodiment).
///
/// A human episode is the same run seen as a human's ([`super::human`]): the hands' poses through an
/// estimator's noise ([`WristEstimator`]) as the wrists, hand closure as the gripper, the swaying head
/// camera's pose and view, and no wrist views.
pub fn record_episode(
    task: AlohaTask,
    embodiment: Embodiment,
    seed: u64,
    dir: &AssetDir,
    mut renderer: Option<&mut AlohaRenderer>,
) -> Result<AlohaRecorded> {
    if embodiment == Embodiment::HumanWild {
        return Err(SimError::Invalid {
            op: "aloha collect",
            message: "the ALOHA scenes have robot and human_lab embodiments, not human_wild".into(),
        });
    }
    let human = embodiment.is_human();
    let setup = AlohaSetup::new(task, seed);
    let mut sim = AlohaSim::with_embodiment(task, dir, &setup.objects, embodiment)?;
    let plan = setup.plan(&sim);
    let head = sim.head_camera()?;
    // The human head sways about where the `top` camera is.
    let base_head = camera_pose(&sim, top_camera(&sim)?);
    let rng = SimRng::new(seed).fork(0x4A1D + task as u64);
    let style = HumanStyle::sample(&mut rng.fork(1));
    let mut estimator = WristEstimator::new(rng.fork(2));
    let mut ep = Episode::new(
        crate::collect::source_kind(embodiment),
        FRAME_HZ,
        setup.instruction.clone(),
    );
    if let Some(r) = renderer.as_deref() {
        let (w, h) = r.size();
        let fovy = sim.model().cam_fovy()[head];
        let k = intrinsics(fovy, w, h);
        ep.head_intrinsics = Some(Intrinsics {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            width: w,
            height: h,
        });
    }
    let mut gripper = Vec::with_capacity(plan.len() + 1);
    let mut views: [Vec<RgbImage>; 3] = Default::default();
    let mut stages = Vec::with_capacity(plan.len());
    let mut record = |sim: &mut AlohaSim, ep: &mut Episode| -> Result<()> {
        let eef = sim.eef_poses();
        let wrists = if human {
            let t = sim.frame_index();
            let hands = [0, 1].map(|s| hand_pose(&style, s, &eef[s], t));
            let opening = sim.opening();
            sim.set_human(&head_pose(&style, &base_head, t), &hands, opening.map(closure))?;
            [estimator.observe(0, &hands[0]), estimator.observe(1, &hands[1])]
        } else {
            eef
        };
        ep.push_frame(
            pose_row(&mujoco_to_opencv(&camera_pose(sim, head))),
            pose_row(&wrists[0]),
            pose_row(&wrists[1]),
        );
        let g = sim.grip();
        gripper.push([g[0] as u8 as f32, g[1] as u8 as f32]);
        if let Some(r) = renderer.as_deref_mut() {
            // Humans have no wrist cameras.
            let n = if human { 1 } else { 3 };
            for (i, v) in views.iter_mut().enumerate().take(n) {
                v.push(to_image(r.render(sim, i)?));
            }
        }
        Ok(())
    };
    record(&mut sim, &mut ep)?;
    for f in &plan.frames {
        sim.frame(f.pose, f.grip);
        stages.push(sim.stage());
        record(&mut sim, &mut ep)?;
    }
    ep.gripper = Some(gripper);
    for (view, frames) in View::ALL.into_iter().zip(views) {
        if !frames.is_empty() {
            ep.cameras
                .set(view, Some(FrameSource::Decoded(Arc::from(frames))));
        }
    }
    // ACT's success: stage 4 reached at some frame.
    let success = stages.iter().any(|&s| s >= MAX_STAGE);
    Ok(AlohaRecorded {
        task,
        seed,
        episode: ep,
        stages,
        success,
    })
}

/// Collects `episodes` successful expert episodes per task into one 50 fps LeRobot dataset at `out`,
/// calling `progress(written, total, skipped)` after every expert run.
pub fn collect(
    cfg: &AlohaCollectConfig,
    progress: &mut dyn FnMut(usize, usize, usize),
) -> Result<CollectSummary> {
    let meta = DatasetMeta::new(crate::collect::source_kind(cfg.embodiment), FRAME_HZ);
    let mut renderer = None;
    let runs = Runs {
        tasks: &cfg.tasks,
        episodes: cfg.episodes,
        seed: cfg.seed,
        out: &cfg.out,
    };
    runs.collect(&meta, progress, &mut |task, seed| {
        // One renderer for every task: both scenes share the arms and cameras' buffers.
        if renderer.is_none() && cfg.image_size > 0 {
            let setup = AlohaSetup::new(task, seed);
            let probe = AlohaSim::with_embodiment(task, &cfg.assets, &setup.objects, cfg.embodiment)?;
            renderer = Some(AlohaRenderer::new(&probe, cfg.image_size, cfg.image_size)?);
        }
        let rec = record_episode(task, cfg.embodiment, seed, &cfg.assets, renderer.as_mut())?;
        Ok(rec.success.then_some(rec.episode))
    })
}

/// `EPISODE_FRAMES + 1`: frames of every collected episode.
pub const COLLECTED_FRAMES: usize = EPISODE_FRAMES + 1;
