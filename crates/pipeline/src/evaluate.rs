//! The evaluation phase: a run's checkpoint closed-loop on the scale's evaluation tasks and
//! pick-and-place, `trials` per task, each trial on its own held-out layout (layout seed = the scale's
//! seed). The report lands in `eval/<run>` (`results.json`, `results.md`, and `report.json`, which a
//! second invocation reads back instead of evaluating again); the run of [`STRIPS_RUN`] also writes
//! rollout strips, which the report shows.

use bridgevla_sim::error::SimError;
use bridgevla_sim::eval::{EvalConfig, EvalReport, TrialResult, evaluate_with_progress};
use bridgevla_sim::policy::Policy;

use crate::collect::with_pick_place;
use crate::error::{PipelineError, Result};
use crate::folder::{self, OutputFolder};
use crate::plan::Run;
use crate::policy::CheckpointPolicy;
use crate::progress::{Phase, train_bar};
use crate::scale::Scale;

/// The run whose evaluation writes head-view strips (`eval/<run>/strips`) for the report's rollouts.
pub const STRIPS_RUN: &str = "stage3_fewshot";

/// Evaluates `run` (or reads its cached report).
pub fn evaluate_run(out: &OutputFolder, scale: &Scale, run: &Run) -> Result<EvalReport> {
    let dir = out.eval(&run.name);
    let cached = dir.join("report.json");
    if cached.exists() {
        let text = folder::read(&cached)?;
        return serde_json::from_str(&text).map_err(PipelineError::json("reading", &cached));
    }
    let cfg = EvalConfig {
        tasks: with_pick_place(scale),
        trials: scale.trials,
        image_size: scale.image_size,
        strips: (run.name == STRIPS_RUN).then(|| dir.join("strips")),
        seed: scale.seed,
        layout_seed: scale.seed,
        ensemble: scale.ensemble,
        ..EvalConfig::default()
    };
    let failed = |source| PipelineError::Evaluate {
        run: run.name.clone(),
        source,
    };
    let mut policy = CheckpointPolicy::load(&out.run(&run.name), &run.name)?;
    let report = evaluate_with_bar(&cfg, &mut policy, &format!("evaluate {}", run.name)).map_err(failed)?;
    report
        .write(&dir, &run.name, run.stage.as_str())
        .map_err(failed)?;
    let text = serde_json::to_string(&report).map_err(PipelineError::json("encoding", &cached))?;
    folder::write(&cached, text)?;
    Ok(report)
}

/// Evaluates `policy` as `cfg` says, with a progress bar of trials (and its status line off a terminal)
/// named `phase`: the trials done, how many succeeded, and the time left.
pub fn evaluate_with_bar(
    cfg: &EvalConfig,
    policy: &mut dyn Policy,
    phase: &str,
) -> std::result::Result<EvalReport, SimError> {
    with_trial_bar(phase, |progress| evaluate_with_progress(cfg, policy, progress))
}

/// Runs `work`, an evaluation that reports its trials to the callback it is given, under a progress bar
/// named `phase` (the ALOHA scenes' evaluation shares it with ours).
pub fn with_trial_bar<T>(
    phase: &str,
    work: impl FnOnce(&mut dyn FnMut(&[TrialResult], usize)) -> std::result::Result<T, SimError>,
) -> std::result::Result<T, SimError> {
    let phase = Phase::bar(phase, train_bar(phase));
    let out = work(&mut |done, total| {
        let succeeded = done.iter().filter(|t| t.success).count();
        phase.show(done.len(), total, format!("trials · {succeeded} succeeded"));
    })?;
    phase.finish_and_clear();
    Ok(out)
}
