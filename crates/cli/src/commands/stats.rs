//! `bridgevla stats --config FILE [--out PATH]`: pooled statistics over every dataset of a recipe (or its
//! chain of stages), SPEC §3, written where the recipe's `norm_stats` points unless `--out` says
//! otherwise. Unreadable episodes are reported and skipped.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_data::recipe::DataRecipe;
use bridgevla_data::stats::pooled_stats;
use indicatif::{ProgressBar, ProgressStyle};

use crate::args::StatsArgs;

/// Runs `stats`.
pub fn run(a: StatsArgs) -> anyhow::Result<ExitCode> {
    let recipe = DataRecipe::read(&a.config).with_context(|| format!("loading {}", a.config.display()))?;
    let entries = recipe.all_entries();
    anyhow::ensure!(!entries.is_empty(), "{}: no [[data]] entries", a.config.display());
    let k = a.horizon.or(recipe.horizon).unwrap_or(16);
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("statistics [{bar:30}] {pos}/{len} episodes ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let out = a
        .out
        .or_else(|| recipe.norm_stats.clone())
        .unwrap_or_else(|| "norm_stats.json".into());
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let report = pooled_stats(&entries, recipe.action_hz, k, &bar)?;
    for s in &report.skipped {
        eprintln!(
            "skipped episode {} of {}: {}",
            s.episode,
            s.dataset.display(),
            s.error
        );
    }
    report
        .stats
        .save(&out)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}",
        serde_json::json!({"out": out.display().to_string(), "samples": report.samples, "skipped": report.skipped.len()})
    );
    Ok(ExitCode::SUCCESS)
}
