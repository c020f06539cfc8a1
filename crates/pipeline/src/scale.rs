//! How much of everything a plan runs: a `[scales.<name>]` table of a plan file ([`ScaleFile`], the file's
//! field names, every field required but `ensemble`) and what the pipeline runs from ([`Scale`]: tasks parsed, the
//! preset's image size and horizon filled in).
//!
//! ```
//! use bridgevla_pipeline::scale::ScaleFile;
//! use bridgevla_pipeline::plan::Stage;
//! let file: ScaleFile = toml::from_str(
//!     r#"preset = "tiny"
//!        tasks = ["open_drawer"]
//!        human_wild_episodes = 1
//!        human_lab_episodes = 1
//!        pick_place_episodes = 1
//!        fewshot_episodes = 1
//!        robot_task_episodes = 0
//!        memorise_steps = 0
//!        dagger_rounds = 0
//!        dagger_steps = 0
//!        vl_episodes = 1
//!        steps = [2, 3, 4]
//!        lr_scale = 1.0
//!        batch_size = 2
//!        vl_batch_size = 2
//!        kv_repeat = 2
//!        trials = 1
//!        seed = 0"#,
//! )
//! .unwrap();
//! let scale = file.into_runtime("quickstart.toml", "smoke").unwrap();
//! assert_eq!((scale.image_size, scale.horizon), (56, 4));
//! assert_eq!(scale.steps(Stage::III), 4);
//! ```

use bridgevla_model::policy::PolicyConfig;
use bridgevla_sim::tasks::TaskKind;
use serde::Deserialize;

use crate::error::PlanError;
use crate::plan::Stage;

/// A scale as written in a plan file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScaleFile {
    /// A policy preset (`tiny`, `sim-s`, `bridge-4b`).
    pub preset: String,
    /// Task names; `paper` stands for the paper's 15 tasks.
    pub tasks: Vec<String>,
    pub human_wild_episodes: usize,
    pub human_lab_episodes: usize,
    pub pick_place_episodes: usize,
    pub fewshot_episodes: usize,
    pub robot_task_episodes: usize,
    pub memorise_steps: u64,
    /// Rounds of on-policy corrections of each of the plan's `[[dagger]]` runs (0: none).
    pub dagger_rounds: usize,
    /// Optimizer steps of each such round.
    pub dagger_steps: u64,
    pub vl_episodes: usize,
    /// Optimizer steps of Stage I, II and III runs.
    pub steps: [u64; 3],
    /// Multiplies every run's learning rates (`optim.lr`, `optim.end_lr`): the recipes' rates are for
    /// `sim-s`, and `tiny`, trained from scratch, learns faster at higher ones (README, "the learning rate").
    pub lr_scale: f64,
    /// Optional: temporal ensembling (ACT's m, as `eval --ensemble`) of the chunks of every policy the
    /// plan evaluates or takes over in DAgger rounds. Absent: the first `execute_steps` of each chunk.
    #[serde(default)]
    pub ensemble: Option<f64>,
    pub batch_size: usize,
    pub vl_batch_size: usize,
    pub kv_repeat: usize,
    pub trials: usize,
    pub seed: u64,
}

/// How much of everything.
#[derive(Debug, Clone, PartialEq)]
pub struct Scale {
    /// The table's key (`quickstart`, `smoke`, `small`, `full`), named in the report.
    pub name: String,
    pub preset: String,
    /// The preset's image size: collected views are rendered at it.
    pub image_size: u32,
    /// The preset's chunk horizon: the statistics are computed over it.
    pub horizon: usize,
    /// Evaluation tasks, never empty and without pick-and-place: robots see them only through human data
    /// (and Stage III's few demos).
    pub tasks: Vec<TaskKind>,
    pub human_wild_episodes: usize,
    pub human_lab_episodes: usize,
    pub pick_place_episodes: usize,
    pub fewshot_episodes: usize,
    /// Robot demos of the evaluation tasks for the upper bounds (0: not collected).
    pub robot_task_episodes: usize,
    /// Steps of the learning ladder's memorise rung (one robot episode of the first task; 0: no rung).
    pub memorise_steps: u64,
    /// Rounds of on-policy corrections of each `[[dagger]]` run of the plan (0: none), and the optimizer
    /// steps of each round.
    pub dagger_rounds: usize,
    pub dagger_steps: u64,
    pub vl_episodes: usize,
    /// Optimizer steps of Stage I, II and III runs ([`Scale::steps`]).
    pub stage_steps: [u64; 3],
    /// Multiplies every run's learning rates.
    pub lr_scale: f64,
    /// Temporal ensembling of evaluated and taken-over policies' chunks (None: chunks executed in part).
    pub ensemble: Option<f64>,
    pub batch_size: usize,
    pub vl_batch_size: usize,
    pub kv_repeat: usize,
    pub trials: usize,
    pub seed: u64,
}

impl Scale {
    /// The optimizer steps of a run of `stage`.
    pub fn steps(&self, stage: Stage) -> u64 {
        self.stage_steps[stage.index()]
    }
}

impl ScaleFile {
    /// The scale `name` of plan file `plan` (both for errors).
    pub fn into_runtime(self, plan: &str, name: &str) -> Result<Scale, PlanError> {
        let preset = PolicyConfig::preset(&self.preset).ok_or_else(|| PlanError::UnknownPreset {
            plan: plan.into(),
            scale: name.into(),
            preset: self.preset.clone(),
        })?;
        let mut tasks = Vec::new();
        for entry in &self.tasks {
            tasks.extend(TaskKind::parse_list(entry).map_err(|source| PlanError::Tasks {
                plan: plan.into(),
                scale: name.into(),
                source,
            })?);
        }
        let bad = |message| PlanError::BadScale {
            plan: plan.into(),
            scale: name.into(),
            message,
        };
        if tasks.is_empty() {
            return Err(bad("no evaluation task"));
        }
        if tasks.contains(&TaskKind::PickPlace) {
            return Err(bad(
                "pick_place is not an evaluation task (it is always collected and evaluated besides them)",
            ));
        }
        if !(self.lr_scale.is_finite() && self.lr_scale > 0.0) {
            return Err(bad("lr_scale must be a positive number"));
        }
        if self.ensemble.is_some_and(|m| !(m.is_finite() && m >= 0.0)) {
            return Err(bad("ensemble must be a finite number ≥ 0"));
        }
        Ok(Scale {
            name: name.into(),
            preset: self.preset,
            image_size: preset.image_size as u32,
            horizon: preset.horizon,
            tasks,
            human_wild_episodes: self.human_wild_episodes,
            human_lab_episodes: self.human_lab_episodes,
            pick_place_episodes: self.pick_place_episodes,
            fewshot_episodes: self.fewshot_episodes,
            robot_task_episodes: self.robot_task_episodes,
            memorise_steps: self.memorise_steps,
            dagger_rounds: self.dagger_rounds,
            dagger_steps: self.dagger_steps,
            vl_episodes: self.vl_episodes,
            stage_steps: self.steps,
            lr_scale: self.lr_scale,
            ensemble: self.ensemble,
            batch_size: self.batch_size,
            vl_batch_size: self.vl_batch_size,
            kv_repeat: self.kv_repeat,
            trials: self.trials,
            seed: self.seed,
        })
    }
}
