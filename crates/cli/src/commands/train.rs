//! `bridgevla train --config FILE [--set key=value ...] [--resume]`: one run of a recipe (SPEC §6).
//! Data-parallel ranks come from `RANK`/`WORLD_SIZE`/`MASTER_ADDR`/`MASTER_PORT` (one process per device).

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_train::distributed::WorldConfig;
use bridgevla_train::recipe::TrainRecipe;
use bridgevla_train::trainer::{RunSummary, Trainer};
use indicatif::{ProgressBar, ProgressStyle};

use crate::args::TrainArgs;
use crate::status::StatusLine;

/// The bar every training run shows: step, per-component losses, samples/s and ETA.
pub fn train_bar(name: &str) -> ProgressBar {
    let style = ProgressStyle::with_template(&format!(
        "{name} [{{bar:25}}] {{pos}}/{{len}} {{msg}} (ETA {{eta}})"
    ))
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    ProgressBar::new(0).with_style(style)
}

/// Trains `recipe` to its last step (resuming from the run folder's checkpoints when `resume`).
pub fn train_recipe(recipe: TrainRecipe, resume: bool) -> anyhow::Result<RunSummary> {
    let world = WorldConfig::from_env().context("reading RANK/WORLD_SIZE/MASTER_ADDR/MASTER_PORT")?;
    let name = recipe.name.clone();
    let out = recipe.out.clone();
    let mut trainer = Trainer::new(recipe, &world, resume)
        .with_context(|| format!("setting up run {name} in {}", out.display()))?;
    let bar = if world.rank == 0 {
        train_bar(&name)
    } else {
        ProgressBar::hidden()
    };
    let _status = (world.rank == 0).then(|| StatusLine::start(&bar, &name));
    let summary = trainer.run(&bar).with_context(|| format!("training {name}"))?;
    for s in trainer.skipped_episodes() {
        eprintln!(
            "skipped episode {} of {}: {}",
            s.episode,
            s.dataset.display(),
            s.error
        );
    }
    Ok(summary)
}

pub fn run(a: TrainArgs) -> anyhow::Result<ExitCode> {
    let recipe = TrainRecipe::load(&a.config, &a.overrides)?;
    let summary = train_recipe(recipe, a.resume)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(ExitCode::SUCCESS)
}
