//! The committed files the pipeline is built from, embedded at compile time: the simulated chain's
//! training recipes (`recipes/sim/*.toml`), written into every output folder so that each run can be
//! repeated with `bridgevla train --config DIR/recipes/sim/<name>.toml`, and the plans
//! (`recipes/sim/plans/*.toml`) with their run catalogue `runs.toml`.
//!
//! ```
//! use bridgevla_pipeline::recipes::{PLANS, RECIPES, recipe};
//! assert_eq!(RECIPES.len(), 13);
//! assert!(recipe("stage2_cotrain.toml").unwrap().contains("name = \"stage2_cotrain\""));
//! assert_eq!(PLANS.map(|(name, _)| name), ["quickstart", "study"]);
//! ```

use std::path::Path;

use crate::error::{PipelineError, Result};

/// The committed simulation recipes: (file name in `recipes/sim`, text).
pub const RECIPES: [(&str, &str); 13] = [
    (
        "stage1_human.toml",
        include_str!("../../../recipes/sim/stage1_human.toml"),
    ),
    (
        "stage2_cotrain.toml",
        include_str!("../../../recipes/sim/stage2_cotrain.toml"),
    ),
    (
        "stage3_fewshot.toml",
        include_str!("../../../recipes/sim/stage3_fewshot.toml"),
    ),
    (
        "pick_place_only.toml",
        include_str!("../../../recipes/sim/pick_place_only.toml"),
    ),
    (
        "cotrain_from_vlm.toml",
        include_str!("../../../recipes/sim/cotrain_from_vlm.toml"),
    ),
    (
        "six_dof_human.toml",
        include_str!("../../../recipes/sim/six_dof_human.toml"),
    ),
    (
        "no_binding.toml",
        include_str!("../../../recipes/sim/no_binding.toml"),
    ),
    (
        "stage3_from_vlm.toml",
        include_str!("../../../recipes/sim/stage3_from_vlm.toml"),
    ),
    (
        "upper_bound.toml",
        include_str!("../../../recipes/sim/upper_bound.toml"),
    ),
    (
        "bc_upper_bound.toml",
        include_str!("../../../recipes/sim/bc_upper_bound.toml"),
    ),
    (
        "bc_state.toml",
        include_str!("../../../recipes/sim/bc_state.toml"),
    ),
    (
        "memorise.toml",
        include_str!("../../../recipes/sim/memorise.toml"),
    ),
    ("chain.toml", include_str!("../../../recipes/sim/chain.toml")),
];

/// The committed plans: (name, as `bridgevla quickstart` and `study` pick them, text).
pub const PLANS: [(&str, &str); 2] = [
    (
        "quickstart",
        include_str!("../../../recipes/sim/plans/quickstart.toml"),
    ),
    ("study", include_str!("../../../recipes/sim/plans/study.toml")),
];

/// Every run a plan can name (`recipes/sim/plans/runs.toml`).
pub const RUNS: &str = include_str!("../../../recipes/sim/plans/runs.toml");

/// The text of the committed recipe `file` (a file name in `recipes/sim`).
pub fn recipe(file: &str) -> Option<&'static str> {
    RECIPES
        .iter()
        .find(|(name, _)| *name == file)
        .map(|(_, text)| *text)
}

/// Writes every committed recipe into `dir` (the output folder's `recipes/sim`).
pub fn write_recipes(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(PipelineError::io("creating", dir))?;
    for (name, text) in RECIPES {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(PipelineError::io("writing", path))?;
    }
    Ok(())
}
