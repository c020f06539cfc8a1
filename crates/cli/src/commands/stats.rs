//! `bridgevla stats --config FILE [--out PATH]`: pooled statistics over every dataset of a recipe (or its
//! chain of stages), SPEC §3, written where the recipe's `norm_stats` points unless `--out` says
//! otherwise. Unreadable episodes are reported and skipped.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use bridgevla_data::recipe::{DataEntry, DataRecipe};
use bridgevla_data::stats::pooled_stats;
use bridgevla_model::policy::PolicyConfig;
use bridgevla_train::recipe::TrainRecipe;
use indicatif::{ProgressBar, ProgressStyle};

use crate::args::StatsArgs;

/// What `stats` pools: the entries, the rate, the chunk horizon and where the file goes by default.
struct Plan {
    entries: Vec<DataEntry>,
    action_hz: f64,
    horizon: Option<usize>,
    norm_stats: Option<PathBuf>,
}

/// A training recipe (one naming a `base`, a `preset` or its `steps`) is read as training reads it: its
/// `base` chain merged, k from its preset unless `horizon` says otherwise. Anything else is a
/// [`DataRecipe`] (`[[data]]`, or a chain of `[[stages]]`).
fn plan(config: &Path) -> anyhow::Result<Plan> {
    let text = std::fs::read_to_string(config).with_context(|| format!("reading {}", config.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", config.display()))?;
    if ["base", "preset", "steps"].iter().any(|k| table.contains_key(*k)) {
        let r = TrainRecipe::load(config, &[])?;
        let preset = PolicyConfig::preset(&r.preset)
            .with_context(|| format!("{}: unknown preset {:?}", config.display(), r.preset))?;
        return Ok(Plan {
            entries: r.data,
            action_hz: r.action_hz,
            horizon: Some(r.horizon.unwrap_or(preset.horizon)),
            norm_stats: r.norm_stats,
        });
    }
    let r = DataRecipe::read(config).with_context(|| format!("loading {}", config.display()))?;
    Ok(Plan {
        entries: r.all_entries().into_iter().cloned().collect(),
        action_hz: r.action_hz,
        horizon: r.horizon,
        norm_stats: r.norm_stats,
    })
}

/// Runs `stats`.
pub fn run(a: StatsArgs) -> anyhow::Result<ExitCode> {
    let recipe = plan(&a.config)?;
    let entries: Vec<&DataEntry> = recipe.entries.iter().collect();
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
