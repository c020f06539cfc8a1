//! `bridgevla open-loop --checkpoint DIR --dataset PATH [--episodes E,...] [--stride S] [--json]`: how far
//! a checkpoint's chunks are from the recorded ones on the views it was (or was not) trained on.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_actions::{NormMode, NormStatsFile, Normalizer};
use bridgevla_data::recipe::DataEntry;
use bridgevla_model::policy::inference_policy;
use bridgevla_train::open_loop::{OpenLoopConfig, open_loop_error};
use bridgevla_train::trainer::resolve_checkpoint;

use crate::args::OpenLoopArgs;

pub fn run(a: OpenLoopArgs) -> anyhow::Result<ExitCode> {
    let dir = resolve_checkpoint(&a.checkpoint)?;
    let device = bridgevla_model::default_device().context("opening the compute device")?;
    let policy = inference_policy(&dir, &device).with_context(|| format!("loading {}", dir.display()))?;
    let stats = NormStatsFile::load_from_dir(&dir).context("loading norm_stats.json")?;
    let normalizer = Normalizer::new(stats, NormMode::Quantile);
    let cfg = OpenLoopConfig {
        episodes: a.episodes,
        stride: a.stride,
        seed: a.seed,
        ..OpenLoopConfig::default()
    };
    let report = open_loop_error(&policy, &normalizer, &DataEntry::new(&a.dataset), &cfg)
        .with_context(|| format!("open-loop error of {} on {}", dir.display(), a.dataset.display()))?;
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
