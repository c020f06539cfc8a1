//! `bridgevla quickstart [--out DIR] [--scale quickstart|tiny]` (the main job) and
//! `bridgevla study --out DIR [--scale small|full]`: the committed plans
//! `recipes/sim/plans/quickstart.toml` and `study.toml` at a scale, run by the pipeline library.

use std::process::ExitCode;

use bridgevla_pipeline::Plan;

use crate::args::{QuickstartArgs, QuickstartScale, Scale, StudyArgs};

pub fn quickstart(a: QuickstartArgs) -> anyhow::Result<ExitCode> {
    let scale = match a.scale {
        _ if a.smoke => "smoke",
        QuickstartScale::Quickstart => "quickstart",
        QuickstartScale::Tiny => "tiny",
    };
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
