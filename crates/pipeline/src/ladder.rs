//! The learning ladder: rungs that separate the failure modes, each a `"ladder"` entry of `results.json`
//! and a row of the report's ladder table.
//!
//! - Rung 1, *memorise* ([`memorise`], at scales with `memorise_steps`): one robot episode of the first
//!   evaluation task, trained on alone; its open-loop translation error on that episode as a fraction of
//!   the recorded motion, and closed-loop success on that episode's own layout. A policy that cannot do
//!   this cannot learn.
//! - The closed-loop rungs of the plan ([`closed_loop`]: behaviour cloning, transfer): a run's pooled
//!   success over the evaluation tasks with its 95 % interval.

use bridgevla_data::recipe::DataEntry;
use bridgevla_sim::eval::{EvalConfig, EvalReport, Protocol};
use bridgevla_train::open_loop::OpenLoopConfig;
use serde_json::{Value, json};

use crate::collect::collect_memorise;
use crate::error::{PipelineError, Result};
use crate::evaluate::evaluate_with_bar;
use crate::folder::OutputFolder;
use crate::plan::{Plan, Run, Rung};
use crate::policy::CheckpointPolicy;
use crate::pooled::Pooled;
use crate::train::train_run;

/// The memorise rung's data: one robot episode of the first evaluation task, collected with this offset
/// on the scale's seed (the episode's training layout is `seed + MEMORISE_OFFSET`).
pub const MEMORISE_OFFSET: u64 = 50_000;

/// The memorise rung for `run` (the plan's [`Plan::memorise`]): collect its episode into
/// `data/sim/robot_memorise`, train `run` on it for the scale's `memorise_steps`, then measure it open-
/// and closed-loop. Two entries: `open_loop_fraction` and `success`.
pub fn memorise(out: &OutputFolder, plan: &Plan, run: &Run) -> Result<Vec<Value>> {
    let s = &plan.scale;
    // Never empty: reading the plan checks it.
    let task = s.tasks[0];
    let data = out.dataset("robot_memorise");
    let seed = s.seed + MEMORISE_OFFSET;
    collect_memorise(&data, task, seed, s.image_size)?;
    train_run(out, s, run, s.memorise_steps, false)?;
    let mut policy = CheckpointPolicy::load(&out.run(&run.name), &run.name)?;
    let fit = policy.open_loop(&DataEntry::new(&data), &OpenLoopConfig::default())?;
    let cfg = EvalConfig {
        tasks: vec![task],
        trials: 1,
        image_size: s.image_size,
        protocol: Protocol::Train,
        layout_seed: seed,
        seed: s.seed,
        ensemble: s.ensemble,
        ..EvalConfig::default()
    };
    let closed = evaluate_with_bar(&cfg, &mut policy, "evaluate the memorise rung").map_err(|source| {
        PipelineError::Evaluate {
            run: "the memorise rung".into(),
            source,
        }
    })?;
    let fraction = fit.translation_fraction();
    Ok(vec![
        json!({
            "rung": 1, "name": run.name, "what": "open-loop translation error / recorded motion on its one episode",
            "metric": "open_loop_fraction", "value": fraction, "open_loop": fit, "task": task.name(),
        }),
        json!({
            "rung": 1, "name": run.name, "what": "closed-loop success on that episode's own layout",
            "metric": "success", "value": closed.overall.success, "progress": closed.overall.progress,
            "trials": closed.overall.trials, "layout_seed": seed, "protocol": "train", "task": task.name(),
        }),
    ])
}

/// The closed-loop rungs, in the plan's order: each rung's run's pooled success over `plan`'s evaluation
/// tasks (a rung whose run has no report is left out).
pub fn closed_loop(plan: &Plan, reports: &[(&Run, EvalReport)]) -> Vec<Value> {
    plan.ladder
        .iter()
        .filter_map(|rung| {
            let (_, rep) = reports.iter().find(|(r, _)| r.name == rung.run)?;
            Some(entry(rung, Pooled::over(rep, &plan.scale.tasks)))
        })
        .collect()
}

fn entry(rung: &Rung, p: Pooled) -> Value {
    let (lo, hi) = p.ci95();
    json!({
        "rung": rung.rung, "name": rung.run, "what": rung.what, "metric": "success",
        "value": p.success, "progress": p.progress, "trials": p.trials, "success_ci95": [lo, hi],
    })
}
