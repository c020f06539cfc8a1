//! Training: one recipe to its last step ([`train_recipe`], which `bridgevla train` calls too), and a
//! plan's run at the plan's scale ([`train_run`]: the committed recipe in the output folder with the
//! scale's preset, steps and batch sizes set over it).
//!
//! ```
//! use bridgevla_pipeline::train::overrides;
//! use bridgevla_pipeline::plan::Plan;
//! use bridgevla_pipeline::folder::OutputFolder;
//! let plan = Plan::embedded("quickstart", "quickstart").unwrap();
//! let o = overrides(&OutputFolder::new("qs".as_ref()), &plan.scale, &plan.runs[1], 300, true);
//! assert_eq!(
//!     o,
//!     [
//!         "preset=\"sim-s\"", "name=\"stage2_cotrain\"", "out=\"qs/runs/sim/stage2_cotrain\"",
//!         "steps=300", "batch_size=8", "kv_repeat=4", "optim.warmup_steps=30",
//!         "checkpoint.every=150", "log_every=6", "vl_batch_size=2",
//!     ]
//! );
//! ```

use bridgevla_train::distributed::WorldConfig;
use bridgevla_train::recipe::TrainRecipe;
use bridgevla_train::trainer::{RunSummary, Trainer};
use indicatif::ProgressBar;

use crate::error::{PipelineError, Result};
use crate::folder::OutputFolder;
use crate::plan::Run;
use crate::progress::{StatusLine, train_bar};
use crate::scale::Scale;

/// Trains `recipe` to its last step (resuming from the run folder's checkpoints when `resume`). Ranks come
/// from `RANK`/`WORLD_SIZE`/`MASTER_ADDR`/`MASTER_PORT`; rank 0 shows the bar and the status line.
pub fn train_recipe(recipe: TrainRecipe, resume: bool) -> Result<RunSummary> {
    let world = WorldConfig::from_env().map_err(PipelineError::World)?;
    let name = recipe.name.clone();
    let out = recipe.out.clone();
    let mut trainer = Trainer::new(recipe, &world, resume).map_err(|source| PipelineError::TrainSetup {
        run: name.clone(),
        out,
        source: Box::new(source),
    })?;
    if world.rank == 0 {
        for note in trainer.resume_notes() {
            eprintln!("warning: {note}");
        }
    }
    let bar = if world.rank == 0 {
        train_bar(&name)
    } else {
        ProgressBar::hidden()
    };
    let _status = (world.rank == 0).then(|| StatusLine::start(&bar, &name));
    let summary = trainer.run(&bar).map_err(|source| PipelineError::Train {
        run: name.clone(),
        source: Box::new(source),
    })?;
    for s in trainer.skipped_episodes() {
        eprintln!(
            "skipped episode {} of {}: {}",
            s.episode,
            s.dataset.display(),
            s.error
        );
    }
    for s in trainer.skipped_vl_records() {
        eprintln!(
            "skipped VL record {} of {}: {}",
            s.record,
            s.dataset.display(),
            s.error
        );
    }
    Ok(summary)
}

/// What a plan sets over a run's recipe to train it for `steps` at `scale`; `with_vl` keeps the recipe's
/// VL co-training at the scale's VL batch (Stage I's recipe has no VL data; every later one inherits
/// Stage II's).
pub fn overrides(out: &OutputFolder, scale: &Scale, run: &Run, steps: u64, with_vl: bool) -> Vec<String> {
    let mut o = vec![
        format!("preset={:?}", scale.preset),
        format!("name={:?}", run.name),
        format!("out={:?}", out.run(&run.name).display().to_string()),
        format!("steps={steps}"),
        format!("batch_size={}", scale.batch_size),
        format!("kv_repeat={}", scale.kv_repeat),
        format!("optim.warmup_steps={}", (steps / 10).clamp(1, 100)),
        format!("checkpoint.every={}", steps.div_ceil(2).max(1)),
        format!("log_every={}", (steps / 50).max(1)),
    ];
    if with_vl {
        o.push(format!(
            "vl_batch_size={}",
            if scale.vl_episodes > 0 {
                scale.vl_batch_size
            } else {
                0
            }
        ));
    }
    if let Some(from) = &run.init_from {
        o.push(format!(
            "init.checkpoint={:?}",
            out.run(from).display().to_string()
        ));
    }
    o
}

/// Trains `run` of a plan for `steps` (resuming what its folder holds); see [`overrides`].
pub fn train_run(out: &OutputFolder, scale: &Scale, run: &Run, steps: u64, with_vl: bool) -> Result<()> {
    train_loaded(run, run_recipe(out, scale, run, steps, with_vl)?)
}

/// The recipe `run` of a plan trains for `steps`: its committed recipe in the output folder with
/// [`overrides`] set over it, and its learning rates multiplied by the scale's `lr_scale`.
pub fn run_recipe(
    out: &OutputFolder,
    scale: &Scale,
    run: &Run,
    steps: u64,
    with_vl: bool,
) -> Result<TrainRecipe> {
    let file = out.recipes().join(&run.recipe);
    let o = overrides(out, scale, run, steps, with_vl);
    let mut recipe = TrainRecipe::load(&file, &o).map_err(|source| PipelineError::Recipe {
        path: file.clone(),
        source: Box::new(source),
    })?;
    recipe.optim.lr *= scale.lr_scale;
    recipe.optim.end_lr *= scale.lr_scale;
    Ok(recipe)
}

/// Trains `recipe` as `run` (resuming), once the run it starts from is trained.
pub fn train_loaded(run: &Run, recipe: TrainRecipe) -> Result<()> {
    if let Some(init) = &recipe.init.checkpoint
        && !init.exists()
    {
        return Err(PipelineError::Untrained {
            run: run.name.clone(),
            init: init.clone(),
        });
    }
    train_recipe(recipe, true)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::Plan;
    use crate::recipes::write_recipes;

    #[test]
    fn the_scales_lr_scale_multiplies_both_rates_of_every_run() {
        let dir = tempfile::tempdir().unwrap();
        let out = OutputFolder::new(dir.path());
        write_recipes(&out.recipes()).unwrap();
        let rates = |scale: &str, run: &str| {
            let plan = Plan::embedded("quickstart", scale).unwrap();
            let run = plan.run(run).unwrap();
            let with_vl = run.stage != crate::plan::Stage::I;
            let recipe = run_recipe(&out, &plan.scale, run, 10, with_vl).unwrap();
            (recipe.optim.lr, recipe.optim.end_lr)
        };
        // The committed recipes' rates at `lr_scale = 1`, five times them on `tiny`.
        assert_eq!(rates("quickstart", "stage2_cotrain"), (2e-4, 2e-5));
        for run in [
            "stage1_human",
            "stage2_cotrain",
            "stage3_fewshot",
            "pick_place_only",
        ] {
            let (lr, end) = rates("quickstart", run);
            let (tiny_lr, tiny_end) = rates("tiny", run);
            assert!(
                (tiny_lr - 5.0 * lr).abs() < 1e-12 && (tiny_end - 5.0 * end).abs() < 1e-12,
                "{run}"
            );
        }
    }
}
