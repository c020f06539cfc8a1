//! `bridgevla train --config FILE [--set key=value ...] [--resume]`: one run of a recipe (SPEC §6).
//! Data-parallel ranks come from `RANK`/`WORLD_SIZE`/`MASTER_ADDR`/`MASTER_PORT` (one process per device).

use std::process::ExitCode;

use bridgevla_pipeline::train_recipe;
use bridgevla_train::recipe::TrainRecipe;

use crate::args::TrainArgs;

pub fn run(a: TrainArgs) -> anyhow::Result<ExitCode> {
    let recipe = TrainRecipe::load(&a.config, &a.overrides)?;
    let summary = train_recipe(recipe, a.resume)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(ExitCode::SUCCESS)
}
