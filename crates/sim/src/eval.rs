//! Closed-loop evaluation (`bridgevla eval`): per task, `trials` trials, each on its own layout. By
//! default ([`Protocol::Random`]) trial i of a task gets the held-out layout of `(layout_seed, task, i)`:
//! the training distribution (object poses, head offset, 0..=2 distractors) drawn on a stream disjoint
//! from every training seed's ([`LayoutMode::Heldout`]), so trials are independent draws and the success
//! rate estimates held-out performance. [`Protocol::Paper`] is the paper's: two fixed scenes per task with
//! two distractors and the head static, alternated (2 scenes × 4 = 8 trials).
//!
//! The policy is queried for a chunk, the first `execute_steps` of it run (`W[t]·a_i`, grippers
//! thresholded at 0.5), then it replans, until success or the task's frame limit. With
//! [`EvalConfig::ensemble`] it is queried at every frame and the overlapping chunks are averaged per frame
//! ([`TemporalEnsemble`], as ACT executes them). A trial's progress is
//! the highest score reached, its success a score of 1.
//!
//! Results per task and per group (microwave, drawer, mug/cup, other; pick-and-place apart) and overall
//! as [`EvalReport`], each success rate with its 95 % Wilson interval ([`wilson_ci95`]): JSON
//! (`results.json` rows of SPEC §8 via [`EvalReport::evaluations`]) and a Markdown table in the paper's
//! layout that states the trials per task, the protocol and the layout seed.

use std::collections::BTreeMap;
use std::path::PathBuf;

use bridgevla_actions::{Pose, TemporalEnsemble, execute_eef6d};
use serde::Serialize;

use crate::error::{Result, SimError};
use crate::interval::wilson_ci95;
use crate::media::{montage, write_png};
use crate::physics::Sim;
use crate::policy::{ActionChunk, EpisodeContext, Observation, Policy};
use crate::render::{Renderer, Rgb};
use crate::scene::Embodiment;
use crate::tasks::{Group, LayoutMode, Setup, TaskKind};

/// Where a trial's layout comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Every trial its own held-out layout, from `(layout_seed, task, trial index)`.
    #[default]
    Random,
    /// The paper's two fixed scenes per task, alternated (`layout_seed` plays no part).
    Paper,
    /// Trial i replays training layout `layout_seed + i`, the one `sim collect --seed layout_seed` drew for
    /// its episode i (when no expert attempt failed): not held out, the check that a policy executes what
    /// it was trained on (the learning ladder's memorise rung).
    Train,
}

impl Protocol {
    pub fn as_str(self) -> &'static str {
        match self {
            Protocol::Random => "random",
            Protocol::Paper => "paper",
            Protocol::Train => "train",
        }
    }

    /// The layout of trial `trial` (of any task) under this protocol.
    pub fn layout(self, layout_seed: u64, trial: usize) -> LayoutMode {
        match self {
            Protocol::Random => LayoutMode::Heldout {
                seed: layout_seed,
                trial: trial as u64,
            },
            Protocol::Paper => LayoutMode::Eval {
                scene: (trial % 2) as u8,
            },
            Protocol::Train => LayoutMode::Train {
                seed: layout_seed + trial as u64,
            },
        }
    }
}

#[derive(Debug, Clone)]
pub struct EvalConfig {
    pub tasks: Vec<TaskKind>,
    /// Trials per task (under the paper protocol, alternating between its two scenes).
    pub trials: usize,
    /// Picks the held-out layouts ([`Protocol::Random`]): the same seed gives the same layouts.
    pub layout_seed: u64,
    pub protocol: Protocol,
    /// Steps of each chunk executed before replanning (clamped to the chunk's k).
    pub execute_steps: usize,
    /// View size for policies that need images.
    pub image_size: u32,
    /// Where to write one PNG strip of head views per trial (every 10th frame), if anywhere.
    pub strips: Option<PathBuf>,
    /// Where to write one MP4 of the head view per trial (every frame, 15 fps), if anywhere.
    pub videos: Option<PathBuf>,
    /// Where to write one JSON-lines trace per trial (`<task>_trial<i>.jsonl`), if anywhere: a line per
    /// chunk with the observed poses, the chunk, and the world-frame targets executed with the poses the
    /// arms reached, so that a failure can be placed (a jump the IK could not follow, a drift, a grasp).
    pub traces: Option<PathBuf>,
    /// Seeds the policy's own randomness per trial (not the layouts).
    pub seed: u64,
    /// Temporal ensembling (ACT): the policy is queried at every frame and the executed target is the
    /// average of every chunk's prediction for that frame, weighted `exp(−m·i)` (i = 0 the oldest), with
    /// this m. `execute_steps` is then 1.
    pub ensemble: Option<f64>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            tasks: TaskKind::PAPER.to_vec(),
            trials: 8,
            layout_seed: 0,
            protocol: Protocol::Random,
            execute_steps: 8,
            image_size: crate::collect::SIM_S_SIZE,
            strips: None,
            videos: None,
            traces: None,
            seed: 0,
            ensemble: None,
        }
    }
}

#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct TrialResult {
    pub task: String,
    /// The paper scene (0 or 1) under [`Protocol::Paper`]; none for held-out layouts.
    pub scene: Option<u8>,
    /// The layout seed: with `task` and `trial` it rebuilds a held-out layout
    /// (`Protocol::Random.layout(layout_seed, trial)`).
    pub layout_seed: u64,
    pub trial: usize,
    pub success: bool,
    pub progress: f64,
    pub frames: usize,
}

#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct Summary {
    pub name: String,
    pub group: String,
    pub success: f64,
    /// The 95 % Wilson score interval of `success`.
    pub success_ci95: [f64; 2],
    pub progress: f64,
    pub trials: usize,
}

#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct EvalReport {
    pub policy: String,
    pub protocol: Protocol,
    pub layout_seed: u64,
    pub trials_per_task: usize,
    pub tasks: Vec<Summary>,
    pub groups: Vec<Summary>,
    pub overall: Summary,
    pub trials: Vec<TrialResult>,
}

pub(crate) fn summarize(name: &str, group: &str, rows: &[&TrialResult]) -> Result<Summary> {
    let n = rows.len().max(1) as f64;
    let successes = rows.iter().filter(|r| r.success).count();
    Ok(Summary {
        name: name.to_string(),
        group: group.to_string(),
        success: successes as f64 / n,
        success_ci95: wilson_ci95(successes, rows.len())?,
        progress: rows.iter().map(|r| r.progress).sum::<f64>() / n,
        trials: rows.len(),
    })
}

/// The seed of a policy's own randomness in trial `index` of `task`.
pub(crate) fn policy_seed(seed: u64, task: TaskKind, index: usize) -> u64 {
    seed.wrapping_mul(1_000_003)
        .wrapping_add((task as u64) << 20 | index as u64)
}

/// One query of a policy in closed loop: what it observed, and its chunk as executable world-frame targets.
pub(crate) struct Query {
    pub eef: [Pose; 2],
    pub gripper: [f64; 2],
    pub frame: usize,
    pub chunk: ActionChunk,
    /// Step i: the targets `W[t]·a_i` of frame `frame + 1 + i`.
    pub targets: Vec<[Pose; 2]>,
    /// Step i: the raw gripper outputs (thresholded at 0.5 when executed).
    pub grips: Vec<[f64; 2]>,
}

impl Query {
    /// `chunk`, answered to `obs`, as world-frame targets `W[t]·a_i` (the ALOHA rollouts build theirs here
    /// too).
    pub(crate) fn new(obs: &Observation<'_>, chunk: ActionChunk) -> Result<Query> {
        let k = chunk.horizon()?;
        let eef = obs.eef;
        let targets = execute_eef6d([&eef[0], &eef[1]], &chunk.eef6d).map_err(|e| SimError::Policy {
            message: e.to_string(),
        })?;
        let grips = (0..k)
            .map(|i| [chunk.gripper[2 * i], chunk.gripper[2 * i + 1]])
            .collect();
        Ok(Query {
            eef,
            gripper: obs.gripper,
            frame: obs.frame,
            chunk,
            targets,
            grips,
        })
    }
}

/// How queried chunks become executed frames: the first `execute_steps` of each chunk, then the policy is
/// queried again; or, with an ensemble, one frame of ACT's temporal ensemble of every chunk so far. `eval`
/// and `sim dagger` share it, so that a takeover starts from a state the evaluation's execution reaches.
pub(crate) struct Execution {
    execute_steps: usize,
    ensemble: Option<TemporalEnsemble>,
}

impl Execution {
    pub(crate) fn new(execute_steps: usize, ensemble: Option<f64>) -> Self {
        Execution {
            execute_steps,
            ensemble: ensemble.map(TemporalEnsemble::new),
        }
    }

    /// The targets and raw gripper outputs to execute, in order, after the query `q`.
    pub(crate) fn frames(&mut self, q: &Query) -> Vec<([Pose; 2], [f64; 2])> {
        match self.ensemble.as_mut() {
            // The chunk's step i is the target of frame `q.frame + 1 + i`.
            Some(ens) => {
                ens.add_chunk(q.frame + 1, &q.targets, &q.grips);
                ens.take(q.frame + 1).into_iter().collect()
            }
            None => q
                .targets
                .iter()
                .copied()
                .zip(q.grips.iter().copied())
                .take(self.execute_steps.clamp(1, q.targets.len()))
                .collect(),
        }
    }
}

/// Shows `policy` the current state of `sim` (rendered views if it needs them) and turns its chunk into
/// targets.
pub(crate) fn query(
    sim: &mut Sim,
    setup: &Setup,
    policy: &mut dyn Policy,
    renderer: Option<&mut Renderer>,
) -> Result<Query> {
    let images = match renderer {
        Some(r) if policy.needs_images() => r.render_all(sim)?,
        _ => [Rgb::black(0, 0), Rgb::black(0, 0), Rgb::black(0, 0)],
    };
    let obs = Observation::of_state(
        &images,
        &setup.instruction,
        sim.eef_poses(),
        sim.grip(),
        &sim.head(),
        sim.frame_index(),
    );
    let chunk = policy.act(&obs)?;
    Query::new(&obs, chunk)
}

/// Runs one trial; returns its result and, when `strip` is set, head frames for a strip.
fn trial(
    task: TaskKind,
    index: usize,
    cfg: &EvalConfig,
    policy: &mut dyn Policy,
    renderer: &mut Option<Renderer>,
) -> Result<(TrialResult, Vec<Rgb>)> {
    let mode = cfg.protocol.layout(cfg.layout_seed, index);
    let scene = match mode {
        LayoutMode::Eval { scene } => Some(scene),
        _ => None,
    };
    let setup = Setup::new(task, Embodiment::Robot, mode);
    let want_images = policy.needs_images() || cfg.strips.is_some() || cfg.videos.is_some();
    let size = if want_images { cfg.image_size } else { 1 };
    let mut sim = Sim::with_offscreen(&setup.layout, size, size)?;
    if want_images && renderer.is_none() {
        *renderer = Some(Renderer::new(&sim, size, size)?);
    }
    policy.reset(&EpisodeContext {
        instruction: &setup.instruction,
        seed: policy_seed(cfg.seed, task, index),
        setup: &setup,
        sim: &sim,
    })?;
    let mut progress = setup.score(&sim);
    let mut strip = Vec::new();
    let mut video = Vec::new();
    let mut trace = Vec::new();
    let max = task.max_frames();
    let mut execution = Execution::new(cfg.execute_steps, cfg.ensemble);
    while sim.frame_index() < max && !setup.success(&sim) {
        let q = query(&mut sim, &setup, policy, renderer.as_mut())?;
        let plan = execution.frames(&q);
        let Query {
            eef,
            gripper,
            frame,
            chunk,
            ..
        } = q;
        let mut executed = Vec::new();
        for (t, g) in &plan {
            let grip = [g[0] > 0.5, g[1] > 0.5];
            sim.frame([*t[0].isometry(), *t[1].isometry()], grip);
            if cfg.traces.is_some() {
                let reached = sim.eef_poses().map(Pose::from_isometry);
                executed.push(serde_json::json!({
                    "target": [t[0].to_xyz_quat(), t[1].to_xyz_quat()],
                    "reached": [reached[0].to_xyz_quat(), reached[1].to_xyz_quat()],
                    "grip": grip,
                }));
            }
            progress = progress.max(setup.score(&sim));
            let keep_strip = cfg.strips.is_some() && sim.frame_index() % 10 == 0;
            if (keep_strip || cfg.videos.is_some())
                && let Some(r) = renderer.as_mut()
            {
                sim.forward();
                let img = r.render(&mut sim, crate::render::View::Head)?;
                if cfg.videos.is_some() {
                    video.push(img.clone());
                }
                if keep_strip {
                    strip.push(img);
                }
            }
            if sim.frame_index() >= max || setup.success(&sim) {
                break;
            }
        }
        if cfg.traces.is_some() {
            trace.push(serde_json::json!({
                "frame": frame,
                "eef": [eef[0].to_xyz_quat(), eef[1].to_xyz_quat()],
                "gripper_state": gripper,
                "eef6d": chunk.eef6d,
                "gripper": chunk.gripper,
                "executed": executed,
                "progress": progress,
            }));
        }
    }
    let success = setup.success(&sim);
    let result = TrialResult {
        task: task.name().to_string(),
        scene,
        layout_seed: cfg.layout_seed,
        trial: index,
        success,
        progress: if success { 1.0 } else { progress },
        frames: sim.frame_index(),
    };
    if let Some(dir) = &cfg.videos
        && !video.is_empty()
    {
        let path = dir.join(format!("{}_trial{index}.mp4", task.name()));
        let frames = video.into_iter().map(|r| {
            Ok(bridgevla_data::image::RgbImage {
                width: r.width as usize,
                height: r.height as usize,
                data: r.pixels,
            })
        });
        bridgevla_data::video::encode_frames(&path, frames, crate::physics::FRAME_HZ).map_err(|e| {
            SimError::Write {
                path: path.clone(),
                message: e.to_string(),
            }
        })?;
    }
    if let Some(dir) = &cfg.traces {
        let path = dir.join(format!("{}_trial{index}.jsonl", task.name()));
        let text: String = trace.iter().map(|line| format!("{line}\n")).collect();
        std::fs::write(&path, text).map_err(SimError::io(&path))?;
    }
    Ok((result, strip))
}

/// Evaluates `policy` on every task of `cfg`.
pub fn evaluate(cfg: &EvalConfig, policy: &mut dyn Policy) -> Result<EvalReport> {
    evaluate_with_progress(cfg, policy, &mut |_, _| {})
}

/// [`evaluate`], calling `progress(trials so far, total trials)` after every trial (failing trials run to
/// the frame limit, so an evaluation of a weak policy is long).
pub fn evaluate_with_progress(
    cfg: &EvalConfig,
    policy: &mut dyn Policy,
    progress: &mut dyn FnMut(&[TrialResult], usize),
) -> Result<EvalReport> {
    let total = cfg.tasks.len() * cfg.trials;
    let mut renderer = None;
    let mut trials = Vec::new();
    for dir in [&cfg.strips, &cfg.videos, &cfg.traces].into_iter().flatten() {
        std::fs::create_dir_all(dir).map_err(SimError::io(dir))?;
    }
    for &task in &cfg.tasks {
        for i in 0..cfg.trials {
            let (r, strip) = trial(task, i, cfg, policy, &mut renderer)?;
            if let Some(dir) = &cfg.strips
                && !strip.is_empty()
            {
                write_png(
                    &dir.join(format!("{}_trial{i}.png", task.name())),
                    &montage(&strip, 8),
                )?;
            }
            trials.push(r);
            progress(&trials, total);
        }
    }
    report(policy.name(), cfg, trials)
}

fn report(policy: String, cfg: &EvalConfig, trials: Vec<TrialResult>) -> Result<EvalReport> {
    let mut task_rows = Vec::new();
    let mut by_group: BTreeMap<Group, Vec<&TrialResult>> = BTreeMap::new();
    for &t in &cfg.tasks {
        let rows: Vec<&TrialResult> = trials.iter().filter(|r| r.task == t.name()).collect();
        task_rows.push(summarize(t.name(), t.group().as_str(), &rows)?);
        by_group.entry(t.group()).or_default().extend(rows);
    }
    let groups = by_group
        .iter()
        .map(|(g, rows)| summarize(g.as_str(), g.as_str(), rows))
        .collect::<Result<_>>()?;
    let all: Vec<&TrialResult> = trials.iter().collect();
    Ok(EvalReport {
        policy,
        protocol: cfg.protocol,
        layout_seed: cfg.layout_seed,
        trials_per_task: cfg.trials,
        tasks: task_rows,
        groups,
        overall: summarize("overall", "all", &all)?,
        trials,
    })
}

impl EvalReport {
    /// Rows of `results.json` (SPEC §8): one per task, then one per group (task = group name), each
    /// with its layout seed, protocol and 95 % interval.
    pub fn evaluations(&self, name: &str, stage: &str) -> Vec<serde_json::Value> {
        self.tasks
            .iter()
            .chain(&self.groups)
            .map(|s| {
                serde_json::json!({
                    "name": name, "stage": stage, "task": s.name, "group": s.group,
                    "success": s.success, "success_ci95": s.success_ci95, "progress": s.progress,
                    "trials": s.trials, "layout_seed": self.layout_seed, "protocol": self.protocol,
                })
            })
            .collect()
    }

    /// What the trials ran on, for the table's caption.
    fn layouts_caption(&self) -> String {
        match self.protocol {
            Protocol::Random => format!(
                "held-out random layouts (protocol `{}`, layout seed {})",
                self.protocol.as_str(),
                self.layout_seed
            ),
            Protocol::Paper => format!(
                "the paper's two fixed scenes per task, alternated (protocol `{}`)",
                self.protocol.as_str()
            ),
            Protocol::Train => format!(
                "training layouts {}.. (protocol `{}`: not held out)",
                self.layout_seed,
                self.protocol.as_str()
            ),
        }
    }

    /// Writes `results.json` (`{"evaluations": [...]}` as SPEC §8, plus this report under `"report"`) and
    /// `results.md` into `dir`.
    pub fn write(&self, dir: &std::path::Path, name: &str, stage: &str) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(SimError::io(dir))?;
        let json =
            serde_json::json!({ "evaluations": self.evaluations(name, stage), "report": self.to_json() });
        let path = dir.join("results.json");
        let text = serde_json::to_string_pretty(&json).map_err(|e| SimError::Write {
            path: path.clone(),
            message: e.to_string(),
        })?;
        std::fs::write(&path, text).map_err(SimError::io(&path))?;
        let md = dir.join("results.md");
        std::fs::write(&md, self.to_markdown()).map_err(SimError::io(&md))
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// The paper's per-task table: tasks grouped, success rate with its 95 % Wilson interval and average
    /// progress in percent, group averages below each group, the overall average last; a caption states
    /// the trials per task, the protocol and the layout seed.
    pub fn to_markdown(&self) -> String {
        let ci = |s: &Summary| {
            format!(
                "{:.1}–{:.1}%",
                100.0 * s.success_ci95[0],
                100.0 * s.success_ci95[1]
            )
        };
        let mut s = format!(
            "### {}\n\n{} trials per task on {}; success with its 95 % Wilson score interval.\n\n\
             | group | task | success | 95% CI | progress | trials |\n|---|---|---:|---:|---:|---:|\n",
            self.policy,
            self.trials_per_task,
            self.layouts_caption()
        );
        for g in &self.groups {
            for t in self.tasks.iter().filter(|t| t.group == g.group) {
                s += &format!(
                    "| {} | {} | {:.1}% | {} | {:.1}% | {} |\n",
                    t.group,
                    t.name,
                    100.0 * t.success,
                    ci(t),
                    100.0 * t.progress,
                    t.trials
                );
            }
            s += &format!(
                "| **{}** | *average* | **{:.1}%** | {} | **{:.1}%** | {} |\n",
                g.name,
                100.0 * g.success,
                ci(g),
                100.0 * g.progress,
                g.trials
            );
        }
        s += &format!(
            "| **all** | *average* | **{:.1}%** | {} | **{:.1}%** | {} |\n",
            100.0 * self.overall.success,
            ci(&self.overall),
            100.0 * self.overall.progress,
            self.overall.trials
        );
        s
    }
}
