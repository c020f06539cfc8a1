//! `bridgevla open-loop --checkpoint DIR --dataset PATH [--episodes E,...] [--stride S] [--json]`: how far
//! a checkpoint's chunks are from the recorded ones on the views it was (or was not) trained on.

use std::process::ExitCode;

use bridgevla_data::recipe::DataEntry;
use bridgevla_pipeline::CheckpointPolicy;
use bridgevla_train::open_loop::OpenLoopConfig;

use crate::args::OpenLoopArgs;

pub fn run(a: OpenLoopArgs) -> anyhow::Result<ExitCode> {
    let policy = CheckpointPolicy::load(&a.checkpoint, "checkpoint")?;
    let cfg = OpenLoopConfig {
        episodes: a.episodes,
        stride: a.stride,
        seed: a.seed,
        ..OpenLoopConfig::default()
    };
    let report = policy.open_loop(&DataEntry::new(&a.dataset), &cfg)?;
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        let cm = |m: Option<f64>| m.map_or("-".into(), |m| format!("{:.2} cm", 100.0 * m));
        println!(
            "{} steps: translation {} (motion {}), first step {} (motion {}), gripper agreement {}",
            report.steps,
            cm(report.translation_m),
            cm(report.motion_m),
            cm(report.first_step_translation_m),
            cm(report.first_step_motion_m),
            report
                .gripper_accuracy
                .map_or("-".into(), |g| format!("{:.1}%", 100.0 * g)),
        );
    }
    Ok(ExitCode::SUCCESS)
}
