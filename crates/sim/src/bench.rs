//! Benchmark commands (run by hand or by the CLI's `bench`, never timed in tests):
//! - [`expert_sweep`]: the ≥ 95 % expert-success sweep over tasks × embodiments × seeds, no rendering;
//! - [`collection_speed`]: episodes/s of collection with rendering at a given view size.

use serde::Serialize;

use crate::collect::record_episode;
use crate::error::Result;
use crate::physics::Sim;
use crate::render::Renderer;
use crate::scene::Embodiment;
use crate::tasks::{LayoutMode, Setup, TaskKind};

#[derive(Debug, Clone, Serialize)]
pub struct SweepRow {
    pub task: String,
    pub embodiment: String,
    pub seeds: usize,
    pub successes: usize,
    pub rate: f64,
    /// Seeds whose expert failed.
    pub failed: Vec<u64>,
    /// Seeds whose progress score decreased somewhere along the expert's run.
    pub non_monotone: Vec<u64>,
    /// Robot: the largest IK tracking error over all runs (metres, radians) between commanded and
    /// reached end-effector poses.
    pub max_tracking_m: f64,
    pub max_tracking_rad: f64,
}

/// Runs every expert on seeds `first..first + seeds` without rendering.
pub fn expert_sweep(
    tasks: &[TaskKind],
    embodiments: &[Embodiment],
    first: u64,
    seeds: usize,
) -> Result<Vec<SweepRow>> {
    let mut rows = Vec::new();
    for &task in tasks {
        for &emb in embodiments {
            let mut row = SweepRow {
                task: task.name().into(),
                embodiment: emb.as_str().into(),
                seeds,
                successes: 0,
                rate: 0.0,
                failed: Vec::new(),
                non_monotone: Vec::new(),
                max_tracking_m: 0.0,
                max_tracking_rad: 0.0,
            };
            for seed in first..first + seeds as u64 {
                let rec = record_episode(task, emb, seed, None)?;
                if rec.success {
                    row.successes += 1;
                } else {
                    row.failed.push(seed);
                }
                row.max_tracking_m = row.max_tracking_m.max(rec.tracking_error.0);
                row.max_tracking_rad = row.max_tracking_rad.max(rec.tracking_error.1);
                if rec.scores.windows(2).any(|w| w[1] < w[0]) {
                    row.non_monotone.push(seed);
                }
            }
            row.rate = row.successes as f64 / seeds.max(1) as f64;
            rows.push(row);
        }
    }
    Ok(rows)
}

#[derive(Debug, Clone, Serialize)]
pub struct SpeedReport {
    pub embodiment: String,
    pub image_size: u32,
    pub episodes: usize,
    pub frames: usize,
    pub seconds: f64,
    pub episodes_per_s: f64,
    pub frames_per_s: f64,
}

/// Collection throughput (expert + physics + rendering, no disk writes) over `episodes` episodes cycling
/// through `tasks`.
pub fn collection_speed(
    tasks: &[TaskKind],
    embodiment: Embodiment,
    episodes: usize,
    image_size: u32,
) -> Result<SpeedReport> {
    let first = tasks.first().copied().unwrap_or(TaskKind::PickPlace);
    let probe = Sim::with_offscreen(
        &Setup::new(first, embodiment, LayoutMode::Train { seed: 0 }).layout,
        image_size,
        image_size,
    )?;
    let mut r = Renderer::new(&probe, image_size, image_size)?;
    let start = std::time::Instant::now();
    let mut frames = 0;
    for i in 0..episodes {
        let task = tasks[i % tasks.len().max(1)];
        frames += record_episode(task, embodiment, 1000 + i as u64, Some(&mut r))?
            .episode
            .len();
    }
    let seconds = start.elapsed().as_secs_f64();
    Ok(SpeedReport {
        embodiment: embodiment.as_str().into(),
        image_size,
        episodes,
        frames,
        seconds,
        episodes_per_s: episodes as f64 / seconds,
        frames_per_s: frames as f64 / seconds,
    })
}
