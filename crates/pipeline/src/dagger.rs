//! On-policy corrections of a plan's runs (its `[[dagger]]` entries; README "On-policy corrections").
//! Round r of a run takes over the closed-loop runs of round r − 1's checkpoint (round 0: the run itself)
//! on the training layouts of the robot demos the run trained on (`bridgevla sim dagger`), then trains
//! on from that checkpoint, for the scale's `dagger_steps`, on the run's own recipe with every round's
//! takeovers so far added. The takeovers share the demos' sampling weight equally (1/r each after r
//! rounds), so the mixture's other datasets keep their share, and the demos keep theirs. The round's
//! run is then evaluated like every other run.
//!
//! The takeovers are collected with the evaluation's execution (its `execute_steps`), so they are of
//! the states the evaluation visits.

use std::path::PathBuf;

use bridgevla_data::recipe::DataEntry;
use bridgevla_sim::dagger::{DaggerConfig, DaggerSummary, collect_dagger};
use bridgevla_sim::error::SimError;
use bridgevla_sim::eval::EvalConfig;
use bridgevla_sim::policy::Policy;
use bridgevla_train::recipe::TrainRecipe;

use crate::error::{PipelineError, Result};
use crate::folder::{self, OutputFolder, done_marker};
use crate::plan::{DaggerRound, Stage};
use crate::policy::CheckpointPolicy;
use crate::progress::{Phase, train_bar};
use crate::scale::Scale;
use crate::train::{run_recipe, train_loaded};

/// The expert takes over at every `EVERY`-th frame of the policy's run (one takeover each) and records
/// `WINDOW` frames from there; the offset from its plan decays over `RECOVERY_FRAMES` (as measured on the
/// `tiny` BC rung, README).
pub const EVERY: usize = 8;
pub const WINDOW: usize = 20;
pub const RECOVERY_FRAMES: usize = 10;

/// Runs `round`: its takeovers (unless collected), then its training (resuming).
pub fn run_round(out: &OutputFolder, scale: &Scale, round: &DaggerRound) -> Result<()> {
    collect_takeovers(out, scale, round)?;
    let mut recipe = run_recipe(
        out,
        scale,
        &round.run,
        scale.dagger_steps,
        round.run.stage != Stage::I,
    )?;
    let mut sets = Vec::new();
    for name in &round.takeovers {
        let marker = done_marker(&out.dataset(name));
        let summary: DaggerSummary =
            serde_json::from_str(&folder::read(&marker)?).map_err(PipelineError::json("reading", &marker))?;
        if summary.episodes == 0 {
            eprintln!("warning: {name} holds no takeover (the expert failed from every one): not trained on");
        } else {
            sets.push(out.dataset(name));
        }
    }
    add_takeovers(&mut recipe, round, &sets)?;
    train_loaded(&round.run, recipe)
}

/// This round's takeovers of `round.from` into `data/sim/<its takeovers>`, unless complete; the `.done`
/// marker, written last, holds the collection's summary.
fn collect_takeovers(out: &OutputFolder, scale: &Scale, round: &DaggerRound) -> Result<()> {
    let name = round.takeovers.last().map_or("", String::as_str);
    let path = out.dataset(name);
    let marker = done_marker(&path);
    if marker.exists() {
        return Ok(());
    }
    folder::clear(&path)?;
    let cfg = DaggerConfig {
        tasks: scale.tasks.clone(),
        layouts: round.layout_count,
        seed: round.layout_seed,
        every: EVERY,
        window: WINDOW,
        recovery_frames: RECOVERY_FRAMES,
        execute_steps: EvalConfig::default().execute_steps,
        ensemble: scale.ensemble,
        image_size: scale.image_size,
        policy_seed: scale.seed + round.round as u64,
        out: path.clone(),
    };
    let mut policy = CheckpointPolicy::load(&out.run(&round.from), &round.from)?;
    let summary = collect_with_bar(&cfg, &mut policy, &format!("dagger {name}")).map_err(|source| {
        PipelineError::Collect {
            path: path.clone(),
            source,
        }
    })?;
    eprintln!(
        "took over {} on {} layouts: {} takeovers kept, {} failed, {} layouts solved by the policy",
        round.from,
        scale.tasks.len() * round.layout_count,
        summary.episodes,
        summary.skipped,
        summary.solved_by_policy
    );
    let text = serde_json::to_string(&summary).map_err(PipelineError::json("encoding", &marker))?;
    folder::write(&marker, text)
}

/// [`collect_dagger`] with a bar of the layouts done (and its status line off a terminal), as phase
/// `phase` (`bridgevla sim dagger` shows the same).
pub fn collect_with_bar(
    cfg: &DaggerConfig,
    policy: &mut dyn Policy,
    phase: &str,
) -> Result<DaggerSummary, SimError> {
    let phase = Phase::bar(phase, train_bar(phase));
    let summary = collect_dagger(cfg, policy, &mut |done, total, s| {
        let message = format!("layouts · {} takeovers kept, {} failed", s.episodes, s.skipped);
        phase.show(done, total, message);
    })?;
    phase.finish_and_clear();
    Ok(summary)
}

/// Adds the takeover datasets `sets` to `recipe`'s data, sharing equally the weight of its entry for
/// `round.layouts` (the demos whose layouts were taken over).
pub fn add_takeovers(recipe: &mut TrainRecipe, round: &DaggerRound, sets: &[PathBuf]) -> Result<()> {
    let demos = recipe
        .data
        .iter()
        .find(|e| e.path.file_name().is_some_and(|n| n == round.layouts))
        .ok_or_else(|| PipelineError::DaggerData {
            run: round.run.name.clone(),
            layouts: round.layouts,
        })?;
    let weight = demos.weight / sets.len().max(1) as f64;
    for path in sets {
        recipe.data.push(DataEntry {
            weight,
            ..DataEntry::new(path)
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::Plan;
    use crate::recipes::write_recipes;

    #[test]
    fn the_takeovers_share_the_weight_of_the_demos_whose_layouts_they_replay() {
        let plan = Plan::embedded("quickstart", "tiny").unwrap();
        let round = &plan.dagger[1];
        assert_eq!(round.run.name, "stage3_fewshot_dagger2");
        let dir = tempfile::tempdir().unwrap();
        let out = OutputFolder::new(dir.path());
        write_recipes(&out.recipes()).unwrap();
        let mut recipe = run_recipe(&out, &plan.scale, &round.run, 7, true).unwrap();
        let before = recipe.data.clone();
        let sets: Vec<PathBuf> = round.takeovers.iter().map(|n| out.dataset(n)).collect();
        add_takeovers(&mut recipe, round, &sets).unwrap();
        // Stage III's mixture is kept as it is, and the two rounds' takeovers share robot_fewshot's weight.
        assert_eq!(recipe.data[..before.len()], before[..]);
        let fewshot = before.iter().find(|e| e.path.ends_with("robot_fewshot")).unwrap();
        let added = &recipe.data[before.len()..];
        assert_eq!(added.len(), 2);
        for (entry, name) in added
            .iter()
            .zip(["stage3_fewshot_takeovers1", "stage3_fewshot_takeovers2"])
        {
            assert_eq!(entry.path, out.dataset(name));
            assert_eq!(entry.weight, fewshot.weight / 2.0);
        }
        assert_eq!(recipe.steps, 7);
        assert_eq!(
            recipe.init.checkpoint.as_deref(),
            Some(out.run("stage3_fewshot_dagger1").as_path())
        );

        // A round whose recipe never trained on the layouts' demos is refused, naming both.
        let mut other = round.clone();
        other.layouts = "robot_tasks";
        let e = add_takeovers(&mut recipe, &other, &sets).unwrap_err();
        assert_eq!(
            e.to_string(),
            "stage3_fewshot_dagger2 takes over the layouts of `robot_tasks`, but its recipe does not train on `robot_tasks`"
        );
    }
}
