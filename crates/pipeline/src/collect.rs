//! The data phase: scripted expert episodes into the datasets the committed recipes name
//! (`data/sim/<name>`, [`DATASETS`]), vision-language questions from the scenes (`data/sim/vl`), and the
//! normalization statistics pooled over every dataset (`runs/sim/norm_stats.json`, SPEC §3).
//!
//! Each dataset's episodes are seeded from `scale.seed + offset` (episode seeds count up from it), so the
//! datasets do not repeat each other's layouts; the evaluation's held-out layouts come from a stream of the
//! simulator's that is disjoint from every training seed.
//!
//! ```
//! use bridgevla_pipeline::collect::DATASETS;
//! let names = DATASETS.map(|d| d.name);
//! assert_eq!(names, ["human_wild", "human_lab", "robot_pick_place", "robot_fewshot", "robot_tasks"]);
//! assert_eq!(DATASETS.map(|d| d.offset), [0, 10_000, 20_000, 30_000, 40_000]);
//! ```

use std::path::{Path, PathBuf};

use bridgevla_data::recipe::DataEntry;
use bridgevla_data::stats::pooled_stats;
use bridgevla_sim::SimError;
use bridgevla_sim::collect::{CollectConfig, CollectSummary, collect_with_progress};
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::TaskKind;
use indicatif::{ProgressBar, ProgressStyle};

use crate::error::{PipelineError, Result};
use crate::execute::Timer;
use crate::folder::{self, OutputFolder, done_marker};
use crate::progress::{Phase, train_bar};
use crate::scale::Scale;

/// Which tasks a dataset records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tasks {
    /// The scale's evaluation tasks and pick-and-place.
    EvaluationAndPickPlace,
    Evaluation,
    PickPlace,
}

/// One dataset the pipeline collects.
#[derive(Debug, Clone, Copy)]
pub struct Dataset {
    /// Its folder under `data/sim` (the recipes name it).
    pub name: &'static str,
    pub embodiment: Embodiment,
    pub tasks: Tasks,
    /// Episodes per task at a scale (0: not collected).
    pub episodes: fn(&Scale) -> usize,
    /// Its episodes are seeded from `scale.seed + offset`.
    pub offset: u64,
}

/// Every dataset, in the order collected.
pub const DATASETS: [Dataset; 5] = [
    Dataset {
        name: "human_wild",
        embodiment: Embodiment::HumanWild,
        tasks: Tasks::EvaluationAndPickPlace,
        episodes: |s| s.human_wild_episodes,
        offset: 0,
    },
    Dataset {
        name: "human_lab",
        embodiment: Embodiment::HumanLab,
        tasks: Tasks::Evaluation,
        episodes: |s| s.human_lab_episodes,
        offset: 10_000,
    },
    Dataset {
        name: "robot_pick_place",
        embodiment: Embodiment::Robot,
        tasks: Tasks::PickPlace,
        episodes: |s| s.pick_place_episodes,
        offset: 20_000,
    },
    Dataset {
        name: "robot_fewshot",
        embodiment: Embodiment::Robot,
        tasks: Tasks::Evaluation,
        episodes: |s| s.fewshot_episodes,
        offset: 30_000,
    },
    Dataset {
        name: "robot_tasks",
        embodiment: Embodiment::Robot,
        tasks: Tasks::Evaluation,
        episodes: |s| s.robot_task_episodes,
        offset: 40_000,
    },
];

/// The VL questions' scenes are seeded from `scale.seed + VL_OFFSET`.
pub const VL_OFFSET: u64 = 50_000;

/// The scale's evaluation tasks followed by pick-and-place.
pub fn with_pick_place(scale: &Scale) -> Vec<TaskKind> {
    let mut tasks = scale.tasks.clone();
    tasks.push(TaskKind::PickPlace);
    tasks
}

impl Tasks {
    pub fn at(self, scale: &Scale) -> Vec<TaskKind> {
        match self {
            Tasks::EvaluationAndPickPlace => with_pick_place(scale),
            Tasks::Evaluation => scale.tasks.clone(),
            Tasks::PickPlace => vec![TaskKind::PickPlace],
        }
    }
}

/// Collects `episodes` episodes per task of `tasks` into `path`, from scratch (whatever an interrupted
/// collection left there is removed first), under a progress bar named `phase`.
fn collect_into(
    phase: &str,
    path: &Path,
    embodiment: Embodiment,
    tasks: Vec<TaskKind>,
    episodes: usize,
    seed: u64,
    image_size: u32,
) -> Result<CollectSummary> {
    folder::clear(path)?;
    let summary = collect_with_bar(
        &CollectConfig {
            embodiment,
            tasks,
            episodes,
            seed,
            out: path.to_path_buf(),
            image_size,
            perturb: None,
        },
        phase,
    )
    .map_err(|source| PipelineError::Collect {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(summary)
}

/// Collects `cfg`'s expert episodes with a progress bar named `phase` (a plain status line off a terminal).
pub fn collect_with_bar(cfg: &CollectConfig, phase: &str) -> std::result::Result<CollectSummary, SimError> {
    with_episode_bar(phase, |progress| collect_with_progress(cfg, progress))
}

/// Runs `work`, a collection that reports `(written, total, skipped)` to the callback it is given, under a
/// progress bar named `phase` (the ALOHA scenes' collection shares it with ours).
pub fn with_episode_bar<T>(
    phase: &str,
    work: impl FnOnce(&mut dyn FnMut(usize, usize, usize)) -> std::result::Result<T, SimError>,
) -> std::result::Result<T, SimError> {
    let phase = Phase::bar(phase, train_bar(phase));
    let out = work(&mut |done, total, skipped| {
        phase.show(
            done,
            total,
            format!("episodes · {skipped} failed expert runs skipped"),
        );
    })?;
    phase.finish_and_clear();
    Ok(out)
}

/// Marks `path` complete: its `.done` marker holds the collection's summary.
fn mark_done(path: &Path, summary: &CollectSummary) -> Result<()> {
    let marker = done_marker(path);
    let text = serde_json::to_string(summary).map_err(PipelineError::json("encoding", &marker))?;
    folder::write(&marker, text)
}

/// Collects every dataset of `scale` that is not complete yet (and the VL data); returns the datasets'
/// folders, for the statistics.
pub fn collect_all(out: &OutputFolder, scale: &Scale, timer: &mut Timer) -> Result<Vec<PathBuf>> {
    let mut paths = Vec::new();
    for d in DATASETS {
        let episodes = (d.episodes)(scale);
        if episodes == 0 {
            continue;
        }
        let path = out.dataset(d.name);
        paths.push(path.clone());
        if done_marker(&path).exists() {
            continue;
        }
        let name = d.name;
        let tasks = d.tasks.at(scale);
        timer.time(format!("collect {name}"), || {
            let summary = collect_into(
                &format!("collect {name}"),
                &path,
                d.embodiment,
                tasks,
                episodes,
                scale.seed + d.offset,
                scale.image_size,
            )?;

            eprintln!(
                "collected {name}: {} episodes, {} frames, {:.1} episodes/s",
                summary.episodes, summary.frames, summary.episodes_per_s
            );
            mark_done(&path, &summary)
        })?;
    }
    let vl = out.dataset("vl");
    let marker = done_marker(&vl);
    if scale.vl_episodes > 0 && !marker.exists() {
        timer.time("collect vl".into(), || {
            let phase = Phase::spinner(
                "collect vl",
                "{spinner} vision-language data from the scenes ({elapsed})",
            );
            let samples = bridgevla_sim::vl::generate(
                &with_pick_place(scale),
                scale.vl_episodes,
                scale.seed + VL_OFFSET,
                &vl,
                scale.image_size,
            )
            .map_err(|source| PipelineError::VlData {
                path: vl.clone(),
                source,
            })?;
            phase.finish_and_clear();
            folder::write(&marker, samples.len().to_string())
        })?;
    }
    Ok(paths)
}

/// Statistics pooled over `datasets` at 15 Hz and the scale's horizon into `out.stats()`, unless there.
pub fn statistics(out: &OutputFolder, scale: &Scale, datasets: &[PathBuf]) -> Result<()> {
    let path = out.stats();
    if path.exists() {
        return Ok(());
    }
    let entries: Vec<DataEntry> = datasets.iter().map(DataEntry::new).collect();
    let refs: Vec<&DataEntry> = entries.iter().collect();
    let phase = Phase::bar(
        "statistics",
        ProgressBar::new(0).with_style(
            ProgressStyle::with_template("statistics [{bar:30}] {pos}/{len} episodes")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        ),
    );
    let report = pooled_stats(&refs, 15.0, scale.horizon, phase.progress()).map_err(|source| {
        PipelineError::Statistics {
            path: path.clone(),
            source: Box::new(source),
        }
    })?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(PipelineError::io("creating", parent))?;
    }
    report
        .stats
        .save(&path)
        .map_err(|source| PipelineError::SaveStatistics {
            path: path.clone(),
            source,
        })
}

/// Collects the memorise rung's one robot episode of `task` into `path` (`seed`: its layout) unless
/// complete; the episode's first expert attempt must have been kept, since the rung replays its layout.
pub fn collect_memorise(path: &Path, task: TaskKind, seed: u64, image_size: u32) -> Result<()> {
    if done_marker(path).exists() {
        return Ok(());
    }
    let summary = collect_into(
        "collect the memorise episode",
        path,
        Embodiment::Robot,
        vec![task],
        1,
        seed,
        image_size,
    )?;
    // Trial 0 of `--protocol train` replays the layout of the first attempt: it must have been kept.
    if summary.skipped > 0 {
        return Err(PipelineError::MemoriseLayout { seed });
    }
    mark_done(path, &summary)
}
