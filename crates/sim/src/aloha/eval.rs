//! Closed-loop evaluation of the ALOHA tasks (`bridgevla eval --tasks aloha_*`): per task, `trials`
//! trials through [`super::rollout`], each on its own initial state — under [`Protocol::Random`] the
//! held-out state of `(layout_seed, task, trial)` ([`AlohaSetup::heldout`], disjoint from every
//! training seed's), under [`Protocol::Train`] training seed `layout_seed + trial`. A trial succeeds when
//! it reaches stage 4; its progress is the highest stage / 4. Results come as the benchmark's
//! [`EvalReport`] (group `aloha`).
//!
//! The policy is an [`AlohaPolicy`], not a [`crate::policy::Policy`], because `Policy::reset` hands over
//! the benchmark's `Setup` and `Sim`; [`AlohaPolicy::reset`] hands over ALOHA's instead. A learned policy
//! reads neither: every [`LearnedPolicy`] is both.
//!
//! ```
//! use bridgevla_sim::aloha::eval::{AlohaExpert, AlohaPolicy};
//! let e = AlohaExpert::new(16);
//! assert_eq!((e.name().as_str(), e.needs_images()), ("scripted_expert", false));
//! ```

use super::AlohaTask;
use super::assets::AssetDir;
use super::rollout::{ExpertChunks, RolloutConfig, rollout};
use super::sim::AlohaSim;
use super::task::{AlohaSetup, MAX_STAGE};
use crate::error::{Result, SimError};
use crate::eval::{EvalReport, Protocol, TrialResult, summarize};
use crate::policy::{ActionChunk, LearnedPolicy, Observation};
use crate::tasks::Plan;

/// A closed-loop policy on the ALOHA scenes.
pub trait AlohaPolicy {
    /// A name for reports.
    fn name(&self) -> String;

    /// Whether observations need rendered images (the scripted expert does not).
    fn needs_images(&self) -> bool {
        true
    }

    /// Starts an episode. `setup` and `sim` (the initial state) are privileged — the scripted expert
    /// plans from them; a learned policy must only use `setup.instruction` and `seed`.
    fn reset(&mut self, setup: &AlohaSetup, sim: &AlohaSim, seed: u64) -> Result<()>;

    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionChunk>;
}

impl<P: LearnedPolicy> AlohaPolicy for P {
    fn name(&self) -> String {
        LearnedPolicy::name(self)
    }

    fn reset(&mut self, _setup: &AlohaSetup, _sim: &AlohaSim, seed: u64) -> Result<()> {
        self.start(seed);
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionChunk> {
        self.chunk(obs)
    }
}

/// ACT's scripted expert as an [`AlohaPolicy`]: it plans at reset and answers chunks of `horizon` steps
/// of its plan relative to the observed poses ([`ExpertChunks`]).
#[derive(Debug, Clone)]
pub struct AlohaExpert {
    chunks: ExpertChunks,
}

impl AlohaExpert {
    pub fn new(horizon: usize) -> Self {
        Self {
            chunks: ExpertChunks::new(Plan::default(), horizon),
        }
    }
}

impl AlohaPolicy for AlohaExpert {
    fn name(&self) -> String {
        "scripted_expert".into()
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn reset(&mut self, setup: &AlohaSetup, sim: &AlohaSim, _seed: u64) -> Result<()> {
        self.chunks = ExpertChunks::new(setup.plan(sim), self.chunks.horizon);
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionChunk> {
        self.chunks.act(obs)
    }
}

/// Settings of an ALOHA evaluation.
#[derive(Debug, Clone)]
pub struct AlohaEvalConfig {
    pub tasks: Vec<AlohaTask>,
    pub trials: usize,
    /// Picks the held-out initial states: the same seed gives the same states.
    pub layout_seed: u64,
    /// [`Protocol::Random`] or [`Protocol::Train`]; ALOHA has no paper scenes.
    pub protocol: Protocol,
    /// Steps of each chunk executed before asking again (clamped to the chunk's k).
    pub execute_steps: usize,
    /// Temporal ensembling instead of `execute_steps` ([`RolloutConfig::ensemble`]).
    pub ensemble: Option<f64>,
    /// View size for policies that need images.
    pub image_size: u32,
    /// Seeds the policy's own randomness per trial (not the initial states).
    pub seed: u64,
    pub assets: AssetDir,
}

/// The initial state of trial `trial` of `task` under `protocol`.
pub fn trial_setup(
    task: AlohaTask,
    protocol: Protocol,
    layout_seed: u64,
    trial: usize,
) -> Result<AlohaSetup> {
    match protocol {
        Protocol::Random => Ok(AlohaSetup::heldout(task, layout_seed, trial as u64)),
        Protocol::Train => Ok(AlohaSetup::new(task, layout_seed + trial as u64)),
        Protocol::Paper => Err(SimError::Invalid {
            op: "eval --protocol",
            message: format!("{task} has no paper scenes: use the random or train protocol"),
        }),
    }
}

/// Evaluates `policy` on every task of `cfg`, calling `progress(trials so far, total trials)` after
/// every trial.
pub fn evaluate(
    cfg: &AlohaEvalConfig,
    policy: &mut dyn AlohaPolicy,
    progress: &mut dyn FnMut(&[TrialResult], usize),
) -> Result<EvalReport> {
    let total = cfg.tasks.len() * cfg.trials;
    let rollout_cfg = RolloutConfig {
        execute_steps: cfg.execute_steps,
        ensemble: cfg.ensemble,
        image_size: policy.needs_images().then_some((cfg.image_size, cfg.image_size)),
        stop_on_success: true,
        ..RolloutConfig::default()
    };
    let mut trials = Vec::with_capacity(total);
    for &task in &cfg.tasks {
        for i in 0..cfg.trials {
            let setup = trial_setup(task, cfg.protocol, cfg.layout_seed, i)?;
            // The policy sees the initial state the rollout starts from (it builds its own copy).
            let seed = cfg
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add((0x100 + task as u64) << 20 | i as u64);
            policy.reset(&setup, &setup.sim(&cfg.assets)?, seed)?;
            let out = rollout(&setup, &cfg.assets, &rollout_cfg, &mut |obs| policy.act(obs))?;
            trials.push(TrialResult {
                task: task.name().to_string(),
                scene: None,
                layout_seed: cfg.layout_seed,
                trial: i,
                success: out.success,
                progress: out.highest as f64 / MAX_STAGE as f64,
                frames: out.stages.len(),
            });
            progress(&trials, total);
        }
    }
    let mut tasks = Vec::new();
    for &t in &cfg.tasks {
        let rows: Vec<&TrialResult> = trials.iter().filter(|r| r.task == t.name()).collect();
        tasks.push(summarize(t.name(), GROUP, &rows)?);
    }
    let all: Vec<&TrialResult> = trials.iter().collect();
    Ok(EvalReport {
        policy: policy.name(),
        protocol: cfg.protocol,
        layout_seed: cfg.layout_seed,
        trials_per_task: cfg.trials,
        tasks,
        groups: vec![summarize(GROUP, GROUP, &all)?],
        overall: summarize("overall", "all", &all)?,
        trials,
    })
}

/// The report group of the ALOHA tasks.
pub const GROUP: &str = "aloha";
