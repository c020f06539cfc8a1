//! Collection: scripted-expert episodes recorded as the data layer's [`Episode`] and written as LeRobot
//! v3.0 datasets (`bridgevla sim collect`).
//!
//! Per frame t (15 Hz; frame 0 is the initial state, frame j+1 the state after the expert's j-th command):
//! - `head_camera`: `T_wc` in OpenCV axes (`T_mujoco · diag(1, −1, −1, 1)`, SPEC §1), world = robot base;
//! - `left_wrist` / `right_wrist`: robot end-effector poses as the arms reached them (MuJoCo's pose of the
//!   end-effector sites, noise-free; not the expert's command), or human wrist poses as an estimator
//!   would report them (noisy, see `embodiment.rs`);
//! - `gripper` [left, right] ∈ {0, 1} (robot gripper, or hand closure for `human_lab`; absent for
//!   `human_wild`);
//! - images `H × W × 3` u8: head, and for the robot the two wrist cameras (humans have none);
//! - head intrinsics `fx fy cx cy` in OpenCV pixel coordinates.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use bridgevla_data::episode::{Episode, FrameSource, Intrinsics};
use bridgevla_data::image::RgbImage;
use bridgevla_data::lerobot::writer::{DatasetMeta, LeRobotWriter};
use nalgebra::Isometry3;

use crate::embodiment::{HumanStyle, WristEstimator};
use crate::error::{Result, SimError};
use crate::geom::mujoco_to_opencv;
use crate::perturb::Perturb;
use crate::physics::{FRAME_HZ, Sim};
use crate::render::{Renderer, Rgb, intrinsics};
use crate::rng::SimRng;
use crate::scene::{Embodiment, HEAD_FOVY_DEG};
use crate::tasks::{LayoutMode, Setup, TaskKind};

/// `sim-s` view size (SPEC §4).
pub const SIM_S_SIZE: u32 = 112;

/// An `xyz + quaternion (x, y, z, w)` row as the data layer stores poses.
pub fn pose_row(p: &Isometry3<f64>) -> [f32; 7] {
    let t = p.translation.vector;
    let q = p.rotation.coords; // nalgebra stores (i, j, k, w)
    [
        t.x as f32,
        t.y as f32,
        t.z as f32,
        q[0] as f32,
        q[1] as f32,
        q[2] as f32,
        q[3] as f32,
    ]
}

pub fn source_kind(e: Embodiment) -> bridgevla_actions::SourceKind {
    match e {
        Embodiment::Robot => bridgevla_actions::SourceKind::Robot,
        Embodiment::HumanLab => bridgevla_actions::SourceKind::HumanLab,
        Embodiment::HumanWild => bridgevla_actions::SourceKind::HumanWild,
    }
}

fn to_image(r: Rgb) -> RgbImage {
    RgbImage {
        width: r.width as usize,
        height: r.height as usize,
        data: r.pixels,
    }
}

/// One recorded expert episode and how it went.
#[derive(Debug, Clone)]
pub struct Recorded {
    pub task: TaskKind,
    pub seed: u64,
    pub episode: Episode,
    pub success: bool,
    /// Largest progress score reached.
    pub progress: f64,
    /// Progress score after each frame (frame 0 first).
    pub scores: Vec<f64>,
    /// True (noise-free) effector poses per frame [left, right]: the hand for humans.
    pub true_eef: Vec<[Isometry3<f64>; 2]>,
    /// Robot: the largest distance (metres) and angle (radians) between a commanded and a reached
    /// end-effector pose over the episode (the arms' IK residual); zero for humans.
    pub tracking_error: (f64, f64),
}

/// Runs the expert of `task` on the training layout of `seed` and records it; renders when `renderer` is
/// given (its size is the image size).
pub fn record_episode(
    task: TaskKind,
    embodiment: Embodiment,
    seed: u64,
    renderer: Option<&mut Renderer>,
) -> Result<Recorded> {
    record_episode_with(task, embodiment, seed, renderer, RecordOptions::default())
}

/// Recording switches that tests use.
#[derive(Debug, Clone, Copy, Default)]
pub struct RecordOptions {
    /// Render every view with the effectors (gripper or hand, with its arm) moved out of the scene: the
    /// same episode rendered with and without them shows which pixels they cover.
    pub hide_effectors: bool,
    /// Robot only: push the arms off the plan once in free space and record from the push on (a recovery
    /// demonstration, [`crate::perturb`]).
    pub perturb: Option<Perturb>,
}

pub fn record_episode_with(
    task: TaskKind,
    embodiment: Embodiment,
    seed: u64,
    mut renderer: Option<&mut Renderer>,
    opts: RecordOptions,
) -> Result<Recorded> {
    let setup = Setup::new(task, embodiment, LayoutMode::Train { seed });
    let (w, h) = renderer.as_ref().map_or((1, 1), |r| r.size());
    let mut sim = Sim::with_offscreen(&setup.layout, w, h)?;
    let plan = setup.plan(&sim);
    let rng = SimRng::new(seed).fork(0xE4B0 + task as u64);
    let style = HumanStyle::sample(&mut rng.fork(1));
    let mut estimator = WristEstimator::new(rng.fork(2));
    let human = embodiment.is_human();
    let base_head = setup.layout.head;
    let push = match opts.perturb {
        Some(p) if !human => Some(p.draw(&plan, &mut rng.fork(3)).ok_or_else(|| SimError::Invalid {
            op: "collect --perturb",
            message: format!("the {task} plan of seed {seed} has no free-space stretch to push in"),
        })?),
        _ => None,
    };
    // Frames before the push are run but not recorded.
    let first = push.map_or(0, |p| p.onset);

    let mut rec = Recorder::new(&setup, renderer.as_deref());
    let mut tracking = (0.0, 0.0);
    if human {
        // The hands start where a human would hold them for the gripper's rest pose.
        let p = sim.eef_poses();
        sim.frame(
            [style.hand_pose(0, &p[0], 0), style.hand_pose(1, &p[1], 0)],
            [false, false],
        );
    }
    for t in 0..=plan.len() {
        if t > 0 {
            let f = &plan.frames[t - 1];
            let targets = if human {
                [
                    style.hand_pose(0, &f.pose[0], t),
                    style.hand_pose(1, &f.pose[1], t),
                ]
            } else if let Some(p) = &push {
                [p.apply(0, t, &f.pose[0]), p.apply(1, t, &f.pose[1])]
            } else {
                f.pose
            };
            sim.frame(targets, f.grip);
            for s in 0..2 {
                if let Some(sol) = sim.ik_solution(s) {
                    tracking.0 = f64::max(tracking.0, sol.pos_err);
                    tracking.1 = f64::max(tracking.1, sol.rot_err);
                }
            }
        }
        if human {
            sim.set_head(style.head_pose(&base_head, t));
        }
        if t < first {
            continue;
        }
        let eef = sim.eef_poses();
        let observed = if human {
            [estimator.observe(0, &eef[0]), estimator.observe(1, &eef[1])]
        } else {
            eef
        };
        rec.record(
            &mut sim,
            &setup,
            observed,
            renderer.as_deref_mut(),
            opts.hide_effectors,
        )?;
    }
    let success = setup.success(&sim);
    let (episode, scores, true_eef) = rec.finish();
    let progress = scores.iter().cloned().fold(0.0, f64::max);
    Ok(Recorded {
        task,
        seed,
        episode,
        success,
        progress,
        scores,
        true_eef,
        tracking_error: tracking,
    })
}

/// Appends the frames of a run to an episode as SPEC §7 stores them: head pose, wrist (effector) poses,
/// gripper, and the views when rendering; also the progress score and the true effector poses per frame.
pub(crate) struct Recorder {
    ep: Episode,
    embodiment: Embodiment,
    gripper: Vec<[f32; 2]>,
    views: [Vec<RgbImage>; 3],
    scores: Vec<f64>,
    true_eef: Vec<[Isometry3<f64>; 2]>,
}

impl Recorder {
    /// An empty episode of `setup`'s task; views are recorded at `renderer`'s size if one is given.
    pub(crate) fn new(setup: &Setup, renderer: Option<&Renderer>) -> Self {
        let embodiment = setup.layout.embodiment;
        let mut ep = Episode::new(source_kind(embodiment), FRAME_HZ, setup.instruction.clone());
        // Intrinsics describe images; a pose-only episode has none.
        if let Some(r) = renderer {
            let (w, h) = r.size();
            let k = intrinsics(HEAD_FOVY_DEG, w, h);
            ep.head_intrinsics = Some(Intrinsics {
                fx: k[0],
                fy: k[1],
                cx: k[2],
                cy: k[3],
                width: w,
                height: h,
            });
        }
        Self {
            ep,
            embodiment,
            gripper: Vec::new(),
            views: Default::default(),
            scores: Vec::new(),
            true_eef: Vec::new(),
        }
    }

    /// Records the current state of `sim`, with `observed` as the stored wrist poses (the reached poses
    /// for the robot, an estimator's for humans); `hide_effectors` renders the views without them.
    pub(crate) fn record(
        &mut self,
        sim: &mut Sim,
        setup: &Setup,
        observed: [Isometry3<f64>; 2],
        renderer: Option<&mut Renderer>,
        hide_effectors: bool,
    ) -> Result<()> {
        self.ep.push_frame(
            pose_row(&mujoco_to_opencv(&sim.head())),
            pose_row(&observed[0]),
            pose_row(&observed[1]),
        );
        let g = sim.grip();
        self.gripper.push([g[0] as u8 as f32, g[1] as u8 as f32]);
        self.scores.push(setup.score(sim));
        self.true_eef.push(sim.eef_poses());
        if let Some(r) = renderer {
            sim.set_effectors_hidden(hide_effectors);
            if self.embodiment.is_human() {
                sim.forward();
                self.views[0].push(to_image(r.render(sim, crate::render::View::Head)?));
            } else {
                let [a, b, c] = r.render_all(sim)?;
                self.views[0].push(to_image(a));
                self.views[1].push(to_image(b));
                self.views[2].push(to_image(c));
            }
            sim.set_effectors_hidden(false);
        }
        Ok(())
    }

    pub(crate) fn len(&self) -> usize {
        self.ep.len()
    }

    /// The episode, the score after each recorded frame, and the true effector poses.
    pub(crate) fn finish(mut self) -> (Episode, Vec<f64>, Vec<[Isometry3<f64>; 2]>) {
        if self.embodiment != Embodiment::HumanWild {
            self.ep.gripper = Some(self.gripper);
        }
        for (view, frames) in bridgevla_data::episode::View::ALL.into_iter().zip(self.views) {
            if !frames.is_empty() {
                self.ep
                    .cameras
                    .set(view, Some(FrameSource::Decoded(Arc::from(frames))));
            }
        }
        (self.ep, self.scores, self.true_eef)
    }
}

/// Settings of `bridgevla sim collect`.
#[derive(Debug, Clone)]
pub struct CollectConfig {
    pub embodiment: Embodiment,
    pub tasks: Vec<TaskKind>,
    /// Episodes per task.
    pub episodes: usize,
    /// First seed; episode i of a task uses seed `seed + i` (failed expert runs are skipped and replaced
    /// by the next seed).
    pub seed: u64,
    pub out: PathBuf,
    /// Image size (square); 0 disables rendering (poses only).
    pub image_size: u32,
    /// Record recovery demonstrations instead of plain ones (robot only).
    pub perturb: Option<Perturb>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct CollectSummary {
    pub episodes: usize,
    pub frames: usize,
    /// Expert runs that failed and were skipped.
    pub skipped: usize,
    pub seconds: f64,
    pub episodes_per_s: f64,
    pub out: PathBuf,
}

/// Collects `episodes` successful expert episodes per task into one LeRobot dataset at `out`.
pub fn collect(cfg: &CollectConfig) -> Result<CollectSummary> {
    collect_with_progress(cfg, &mut |_, _, _| {})
}

/// [`collect`], calling `progress(written, total, skipped)` after every expert run: episodes written so
/// far, episodes asked for over all tasks, and failed runs skipped so far.
pub fn collect_with_progress(
    cfg: &CollectConfig,
    progress: &mut dyn FnMut(usize, usize, usize),
) -> Result<CollectSummary> {
    if let Some(p) = &cfg.perturb {
        p.validate().map_err(|message| SimError::Invalid {
            op: "collect --perturb",
            message,
        })?;
        if cfg.embodiment.is_human() {
            return Err(SimError::Invalid {
                op: "collect --perturb",
                message: "recovery demonstrations are for the robot embodiment".into(),
            });
        }
    }
    let meta = DatasetMeta::new(source_kind(cfg.embodiment), FRAME_HZ);
    let mut renderer = None;
    let runs = Runs {
        tasks: &cfg.tasks,
        episodes: cfg.episodes,
        seed: cfg.seed,
        out: &cfg.out,
    };
    runs.collect(&meta, progress, &mut |task, seed| {
        if renderer.is_none() && cfg.image_size > 0 {
            let probe = Sim::with_offscreen(
                &Setup::new(task, cfg.embodiment, LayoutMode::Train { seed }).layout,
                cfg.image_size,
                cfg.image_size,
            )?;
            renderer = Some(Renderer::new(&probe, cfg.image_size, cfg.image_size)?);
        }
        let opts = RecordOptions {
            perturb: cfg.perturb,
            ..RecordOptions::default()
        };
        let rec = record_episode_with(task, cfg.embodiment, seed, renderer.as_mut(), opts)?;
        Ok(rec.success.then_some(rec.episode))
    })
}

/// Which expert runs a collection makes: `episodes` successful runs of each of `tasks`, on layout seeds
/// `seed`, `seed + 1`, … (a failed run is skipped and the next seed tried), into one dataset at `out`.
pub(crate) struct Runs<'a, T> {
    pub tasks: &'a [T],
    pub episodes: usize,
    pub seed: u64,
    pub out: &'a Path,
}

impl<T: Copy + std::fmt::Display> Runs<'_, T> {
    /// The loop every collection shares (ours and the ALOHA scenes'): `run(task, seed)` records one expert
    /// run, `None` when the expert failed; successful ones are written to a LeRobot dataset with `meta`, and
    /// `progress(written, total, skipped)` is called after every run.
    pub(crate) fn collect(
        &self,
        meta: &DatasetMeta,
        progress: &mut dyn FnMut(usize, usize, usize),
        run: &mut dyn FnMut(T, u64) -> Result<Option<Episode>>,
    ) -> Result<CollectSummary> {
        let start = std::time::Instant::now();
        let mut writer = LeRobotWriter::create(self.out, meta).map_err(write_err(self.out))?;
        let (mut episodes, mut frames, mut skipped) = (0, 0, 0);
        for &task in self.tasks {
            let mut seed = self.seed;
            let mut done = 0;
            while done < self.episodes {
                if skipped > 10 * self.episodes.max(1) * self.tasks.len() {
                    return Err(SimError::Invalid {
                        op: "collect",
                        message: format!("the {task} expert keeps failing"),
                    });
                }
                let episode = run(task, seed)?;
                seed += 1;
                match episode {
                    Some(episode) => {
                        writer.write_episode(&episode).map_err(write_err(self.out))?;
                        frames += episode.len();
                        episodes += 1;
                        done += 1;
                    }
                    None => skipped += 1,
                }
                progress(episodes, self.episodes * self.tasks.len(), skipped);
            }
        }
        writer.finish().map_err(write_err(self.out))?;
        let seconds = start.elapsed().as_secs_f64();
        Ok(CollectSummary {
            episodes,
            frames,
            skipped,
            seconds,
            episodes_per_s: episodes as f64 / seconds.max(1e-9),
            out: self.out.to_path_buf(),
        })
    }
}

pub(crate) fn write_err(path: &Path) -> impl Fn(bridgevla_data::DataError) -> SimError + '_ {
    move |e| SimError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}
