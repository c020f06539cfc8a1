//! `bridgevla quickstart [--out DIR]` (the main job) and `bridgevla study --out DIR [--scale small|full]`:
//! the committed plans `recipes/sim/plans/quickstart.toml` and `study.toml` at a scale, run by the
//! pipeline library.

use std::process::ExitCode;

use bridgevla_pipeline::Plan;

use crate::args::{QuickstartArgs, Scale, StudyArgs};

pub fn quickstart(a: QuickstartArgs) -> anyhow::Result<ExitCode> {
    let scale = if a.smoke { "smoke" } else { "quickstart" };
    Plan::embedded("quickstart", scale)?.execute(&a.out)?;
    Ok(ExitCode::SUCCESS)
}

pub fn study(a: StudyArgs) -> anyhow::Result<ExitCode> {
    let scale = match a.scale {
        _ if a.smoke => "smoke",
        Scale::Small => "small",
        Scale::Full => "full",
    };
    Plan::embedded("study", scale)?.execute(&a.out)?;
    Ok(ExitCode::SUCCESS)
}
