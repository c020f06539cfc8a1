//! On-policy corrections (DAgger, Ross et al. 2011, gathered by expert takeover as in HG-DAgger): a
//! policy drives a training layout for a few frames, then the scripted expert takes over from the state
//! the policy reached and finishes the task. The takeover is recorded from that state on, so each
//! recorded chunk label is the expert's way back to its plan and onwards from a state the *policy*
//! visits, which scripted demonstrations never contain (they only show states of the plan itself).
//!
//! Where the expert takes over ([`takeover_phase`]): the frame of its plan nearest to the effectors'
//! poses, among frames a window around the current one whose gripper commands match the grippers'
//! states; of equally near frames the latest. A policy that lags behind in time is thus continued from
//! where it is, not made to catch up, and a policy waiting where the plan waits is told to go on: labels
//! follow from what the policy's views show, not from a clock it cannot see. A gripper closed on nothing
//! counts as open, so the expert opens it and goes back for the grasp. The remaining offset
//! between the effectors and that plan frame decays linearly to zero over `recovery_frames`
//! ([`crate::perturb::Push`], the same correction as the recovery demonstrations), or over more frames
//! where the offset is larger than the plan's own top speed covers in that time ([`top_speed`]).
//!
//! A takeover counts only if the expert then succeeds; the others are skipped (the policy left the
//! task in a state the plan cannot finish from, such as a pushed object).

use std::path::PathBuf;

use bridgevla_data::lerobot::writer::{DatasetMeta, LeRobotWriter};
use nalgebra::{Isometry3, Vector3};

use crate::collect::{Recorder, source_kind, write_err};
use crate::error::{Result, SimError};
use crate::eval::{Execution, policy_seed, query};
use crate::perturb::Push;
use crate::physics::{FRAME_HZ, Sim};
use crate::policy::{EpisodeContext, Policy};
use crate::render::Renderer;
use crate::scene::Embodiment;
use crate::tasks::{LayoutMode, Plan, Setup, TaskKind};

/// Settings of `bridgevla sim dagger`.
#[derive(Debug, Clone)]
pub struct DaggerConfig {
    pub tasks: Vec<TaskKind>,
    /// Training layouts per task: seeds `seed`, `seed + 1`, … (`sim collect --seed`'s layouts).
    pub layouts: usize,
    pub seed: u64,
    /// The expert takes over at frames `every`, `2·every`, … of the policy's run (one episode each).
    pub every: usize,
    /// Frames recorded from each takeover on (0: to the end of the plan).
    pub window: usize,
    /// Frames over which the offset from the plan decays (at least: a larger offset takes as many frames
    /// as the plan's top speed needs to cover it).
    pub recovery_frames: usize,
    /// Steps of each chunk the policy executes before it is queried again.
    pub execute_steps: usize,
    /// Temporal ensembling of the policy's chunks, as `eval --ensemble` executes them.
    pub ensemble: Option<f64>,
    /// View size (square), as `sim collect` records them.
    pub image_size: u32,
    /// Seeds the policy's own randomness (as `eval --seed`).
    pub policy_seed: u64,
    pub out: PathBuf,
}

#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct DaggerSummary {
    /// Takeover episodes written.
    pub episodes: usize,
    pub frames: usize,
    /// Takeovers after which the expert failed (not written).
    pub skipped: usize,
    /// Layouts the policy solved on its own before a takeover was due (no further takeovers there).
    pub solved_by_policy: usize,
    /// Mean distance (metres, both arms summed) between the effectors and the plan frame taken over.
    pub mean_offset: f64,
    pub seconds: f64,
    pub out: PathBuf,
}

/// The plan frame the expert continues from, for effectors at `eef` with grippers `grip` at loop frame
/// `frame`: phase p means "the state after executing plan frame p − 1" (p = 0: the start, `start`).
/// The nearest phase whose gripper commands match `grip`, by pose distance plus 1 mm per frame away from
/// `frame` (so that a pose the plan passes twice resolves to the nearer pass). A wait (frames that
/// repeat one command) counts as its last frame: the policy is told to go on. `None` when no phase has
/// the grippers' states.
pub fn takeover_phase(
    plan: &Plan,
    start: &[Isometry3<f64>; 2],
    eef: &[Isometry3<f64>; 2],
    grip: [bool; 2],
    frame: usize,
) -> Option<usize> {
    let at = |p: usize| match p {
        0 => (start, [false, false]),
        _ => (&plan.frames[p - 1].pose, plan.frames[p - 1].grip),
    };
    let n = plan.len();
    let mut best: Option<(f64, usize)> = None;
    for p in 0..=n {
        let (pose, g) = at(p);
        if g != grip || (p < n && at(p + 1) == (pose, g)) {
            continue;
        }
        let cost =
            (0..2).map(|s| pose_distance(&pose[s], &eef[s])).sum::<f64>() + 1e-3 * p.abs_diff(frame) as f64;
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, p));
        }
    }
    best.map(|(_, p)| p)
}

/// Translation distance plus 5 cm per radian of rotation.
fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm() + 0.05 * a.rotation.angle_to(&b.rotation)
}

/// The plan's largest motion of either effector in one frame: (metres, radians).
pub fn top_speed(plan: &Plan, start: &[Isometry3<f64>; 2]) -> (f64, f64) {
    let mut prev = start;
    let (mut dt, mut dr) = (0.0f64, 0.0f64);
    for f in &plan.frames {
        for (now, was) in f.pose.iter().zip(prev) {
            dt = dt.max((now.translation.vector - was.translation.vector).norm());
            dr = dr.max(now.rotation.angle_to(&was.rotation));
        }
        prev = &f.pose;
    }
    (dt, dr)
}

/// The push that moves plan frame `phase`'s poses onto `eef` and decays over `recovery_frames`, or
/// longer where the offset is larger: the way back is never faster than `speed`, the plan's own top
/// speed ([`top_speed`]). A policy far off its plan is thus brought back at the expert's pace, and the
/// recorded chunks stay within the range of motion the demonstrations show.
fn offset_push(
    plan_pose: &[Isometry3<f64>; 2],
    eef: &[Isometry3<f64>; 2],
    phase: usize,
    recovery_frames: usize,
    speed: (f64, f64),
) -> Push {
    let arm = |s: usize| -> (Vector3<f64>, Vector3<f64>) {
        let dt = eef[s].translation.vector - plan_pose[s].translation.vector;
        let dr = (eef[s].rotation * plan_pose[s].rotation.inverse()).scaled_axis();
        (dt, dr)
    };
    let offsets = [arm(0), arm(1)];
    let frames = |offset: f64, top: f64| {
        if top > 1e-9 {
            (offset / top).ceil() as usize
        } else {
            0
        }
    };
    let needed = offsets
        .iter()
        .map(|(dt, dr)| frames(dt.norm(), speed.0).max(frames(dr.norm(), speed.1)))
        .max()
        .unwrap_or(0);
    Push {
        onset: phase,
        offsets,
        recovery_frames: recovery_frames.max(needed),
    }
}

/// What one takeover produced.
enum Takeover {
    /// The policy had already solved the task before the takeover frame.
    Solved,
    /// The expert failed from there.
    Failed,
    Recorded {
        episode: Box<bridgevla_data::episode::Episode>,
        offset: f64,
    },
}

/// Runs `policy` on the training layout of `seed` until loop frame `at`, then the expert; records
/// from the takeover on.
fn takeover(
    task: TaskKind,
    seed: u64,
    at: usize,
    index: usize,
    cfg: &DaggerConfig,
    policy: &mut dyn Policy,
    renderer: &mut Renderer,
) -> Result<Takeover> {
    let setup = Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed });
    let mut sim = Sim::with_offscreen(&setup.layout, cfg.image_size, cfg.image_size)?;
    let plan = setup.plan(&sim);
    let start = sim.eef_poses();
    policy.reset(&EpisodeContext {
        instruction: &setup.instruction,
        seed: policy_seed(cfg.policy_seed, task, index),
        setup: &setup,
        sim: &sim,
    })?;
    // The policy's run up to the takeover, exactly as `eval` executes it.
    let mut execution = Execution::new(cfg.execute_steps, cfg.ensemble);
    while sim.frame_index() < at {
        if setup.success(&sim) {
            return Ok(Takeover::Solved);
        }
        let q = query(&mut sim, &setup, policy, Some(renderer))?;
        for (t, g) in execution.frames(&q) {
            sim.frame([*t[0].isometry(), *t[1].isometry()], [g[0] > 0.5, g[1] > 0.5]);
            if sim.frame_index() >= at {
                break;
            }
        }
    }
    if setup.success(&sim) {
        return Ok(Takeover::Solved);
    }
    let eef = sim.eef_poses();
    // A gripper closed on nothing counts as open: the expert opens it and goes back for the grasp.
    let (grip, held) = (sim.grip(), sim.held());
    let holding = [grip[0] && held[0].is_some(), grip[1] && held[1].is_some()];
    let Some(phase) = takeover_phase(&plan, &start, &eef, holding, at) else {
        return Ok(Takeover::Failed);
    };
    let plan_pose = if phase == 0 {
        start
    } else {
        plan.frames[phase - 1].pose
    };
    let offset = (0..2).map(|s| pose_distance(&plan_pose[s], &eef[s])).sum();
    let speed = top_speed(&plan, &start);
    let push = offset_push(&plan_pose, &eef, phase, cfg.recovery_frames, speed);
    let mut rec = Recorder::new(&setup, Some(renderer));
    let recording = |rec: &Recorder| cfg.window == 0 || rec.len() < cfg.window;
    rec.record(&mut sim, &setup, eef, Some(renderer), false)?;
    for t in phase + 1..=plan.len() {
        let f = &plan.frames[t - 1];
        sim.frame(
            [push.apply(0, t, &f.pose[0]), push.apply(1, t, &f.pose[1])],
            f.grip,
        );
        if recording(&rec) {
            let reached = sim.eef_poses();
            rec.record(&mut sim, &setup, reached, Some(renderer), false)?;
        }
    }
    if !setup.success(&sim) {
        return Ok(Takeover::Failed);
    }
    let (episode, _, _) = rec.finish();
    Ok(Takeover::Recorded {
        episode: Box::new(episode),
        offset,
    })
}

/// Gathers takeover episodes of `policy` on `cfg.layouts` training layouts of each task into one LeRobot
/// dataset at `cfg.out` (robot source kind: train on it beside the demonstrations). `progress` is called
/// after each layout with the layouts done, their total and the summary so far.
pub fn collect_dagger(
    cfg: &DaggerConfig,
    policy: &mut dyn Policy,
    progress: &mut dyn FnMut(usize, usize, &DaggerSummary),
) -> Result<DaggerSummary> {
    if cfg.every == 0 {
        return Err(SimError::Invalid {
            op: "sim dagger",
            message: "--every must be at least 1 frame".into(),
        });
    }
    if cfg.recovery_frames == 0 {
        return Err(SimError::Invalid {
            op: "sim dagger",
            message: "the recovery needs at least one frame".into(),
        });
    }
    let started = std::time::Instant::now();
    let meta = DatasetMeta::new(source_kind(Embodiment::Robot), FRAME_HZ);
    let mut writer = LeRobotWriter::create(&cfg.out, &meta).map_err(write_err(&cfg.out))?;
    let mut renderer: Option<Renderer> = None;
    let mut summary = DaggerSummary {
        out: cfg.out.clone(),
        ..DaggerSummary::default()
    };
    let mut offsets = 0.0;
    let (mut done, total) = (0, cfg.tasks.len() * cfg.layouts);
    for &task in &cfg.tasks {
        for i in 0..cfg.layouts {
            let seed = cfg.seed + i as u64;
            let setup = Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed });
            let probe = Sim::with_offscreen(&setup.layout, cfg.image_size, cfg.image_size)?;
            let n = setup.plan(&probe).len();
            let r = match renderer.as_mut() {
                Some(r) => r,
                None => renderer.insert(Renderer::new(&probe, cfg.image_size, cfg.image_size)?),
            };
            for at in (cfg.every..n).step_by(cfg.every) {
                match takeover(task, seed, at, i, cfg, policy, r)? {
                    Takeover::Solved => {
                        summary.solved_by_policy += 1;
                        break;
                    }
                    Takeover::Failed => summary.skipped += 1,
                    Takeover::Recorded { episode, offset } => {
                        writer.write_episode(&episode).map_err(write_err(&cfg.out))?;
                        summary.episodes += 1;
                        summary.frames += episode.len();
                        offsets += offset;
                    }
                }
            }
            done += 1;
            progress(done, total, &summary);
        }
    }
    writer.finish().map_err(write_err(&cfg.out))?;
    summary.mean_offset = offsets / summary.episodes.max(1) as f64;
    summary.seconds = started.elapsed().as_secs_f64();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::PlanFrame;

    fn at_x(x: f64) -> [Isometry3<f64>; 2] {
        [
            Isometry3::translation(x, 0.2, 0.0),
            Isometry3::translation(0.0, -0.2, 0.0),
        ]
    }

    /// x moves 1 cm a frame for 10 frames, waits 5 frames closing the left gripper, moves on.
    fn plan() -> Plan {
        let mut frames = Vec::new();
        for i in 1..=10 {
            frames.push(PlanFrame {
                pose: at_x(0.01 * i as f64),
                grip: [false, false],
            });
        }
        for _ in 0..5 {
            frames.push(PlanFrame {
                pose: at_x(0.1),
                grip: [true, false],
            });
        }
        for i in 1..=10 {
            frames.push(PlanFrame {
                pose: at_x(0.1 + 0.01 * i as f64),
                grip: [true, false],
            });
        }
        Plan { frames }
    }

    #[test]
    fn a_lagging_policy_is_continued_from_where_it_is_and_a_wait_from_its_end() {
        let p = plan();
        let start = at_x(0.0);
        // At loop frame 8 but only 4.2 cm along: continued from phase 4.
        assert_eq!(
            takeover_phase(&p, &start, &at_x(0.042), [false, false], 8),
            Some(4)
        );
        // Closed at the wait (phases 11..=15 share the pose): its last frame.
        assert_eq!(
            takeover_phase(&p, &start, &at_x(0.1), [true, false], 11),
            Some(15)
        );
        // Open at the wait's pose: the last open phase with that pose, before the grasp.
        assert_eq!(
            takeover_phase(&p, &start, &at_x(0.1), [false, false], 13),
            Some(10)
        );
        // A gripper state the plan never has.
        assert_eq!(takeover_phase(&p, &start, &at_x(0.1), [false, true], 13), None);
        // At rest: the start.
        assert_eq!(takeover_phase(&p, &start, &start, [false, false], 0), Some(0));
    }

    #[test]
    fn the_offset_push_starts_on_the_reached_pose_and_ends_on_the_plan() {
        let plan_pose = at_x(0.05);
        let eef = [
            Isometry3::from_parts(
                nalgebra::Translation3::new(0.06, 0.23, -0.01),
                nalgebra::UnitQuaternion::from_euler_angles(0.1, -0.05, 0.2),
            ),
            plan_pose[1],
        ];
        let push = offset_push(&plan_pose, &eef, 5, 10, (1.0, 1.0));
        // Weight 1 at the phase itself: the reached pose exactly.
        let p = push.apply(0, 5, &plan_pose[0]);
        assert!((p.translation.vector - eef[0].translation.vector).norm() < 1e-12);
        assert!(p.rotation.angle_to(&eef[0].rotation) < 1e-12);
        assert_eq!(push.apply(0, 15, &plan_pose[0]), plan_pose[0]);
        assert_eq!(push.apply(1, 6, &plan_pose[1]), plan_pose[1]);

        // A plan that moves at most 5 mm and 0.01 rad a frame brings the offset back no faster.
        let speed = (0.005, 0.01);
        let slow = offset_push(&plan_pose, &eef, 5, 10, speed);
        let dt = (eef[0].translation.vector - plan_pose[0].translation.vector).norm();
        let dr = eef[0].rotation.angle_to(&plan_pose[0].rotation);
        let frames = ((dt / speed.0).ceil() as usize).max((dr / speed.1).ceil() as usize);
        assert!(frames > 10, "{frames}");
        assert_eq!(slow.recovery_frames, frames);
        for t in 5..5 + frames {
            let (a, b) = (
                slow.apply(0, t, &plan_pose[0]),
                slow.apply(0, t + 1, &plan_pose[0]),
            );
            assert!((a.translation.vector - b.translation.vector).norm() <= speed.0 + 1e-12);
            assert!(a.rotation.angle_to(&b.rotation) <= speed.1 + 1e-12);
        }
        assert_eq!(slow.apply(0, 5 + frames, &plan_pose[0]), plan_pose[0]);
    }

    #[test]
    fn the_top_speed_is_the_plans_largest_step_of_either_arm() {
        let start = at_x(0.0);
        let step = |x: f64, yaw: f64, grip| PlanFrame {
            pose: [
                Isometry3::from_parts(
                    nalgebra::Translation3::new(x, 0.2, 0.0),
                    nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
                ),
                start[1],
            ],
            grip,
        };
        let p = Plan {
            frames: vec![
                step(0.01, 0.0, [false; 2]),
                step(0.04, 0.05, [false; 2]),
                step(0.05, 0.05, [true, false]),
            ],
        };
        let (dt, dr) = top_speed(&p, &start);
        assert!((dt - 0.03).abs() < 1e-12, "{dt}");
        assert!((dr - 0.05).abs() < 1e-12, "{dr}");
    }
}
