//! Pooled normalization statistics (SPEC §3): every valid step i of every sample frame t of every
//! dataset of the given entries (a stage chain), weighted by frame count, through the action
//! library's mergeable [`StatsAccumulator`]. An episode that fails to read is skipped and reported;
//! when every one fails, that is an error.

use std::path::PathBuf;

use bridgevla_actions::{NormStatsFile, StatsAccumulator, extract_chunk, is_sample};
use indicatif::ProgressBar;

use crate::chunks::{chunk_track, default_components};
use crate::egodex::EgoDexOptions;
use crate::error::{DataError, Result};
use crate::lerobot::RobotMapping;
use crate::recipe::DataEntry;
use crate::source::DatasetSource;

/// An episode left out, with the reason.
#[derive(Debug)]
pub struct Skipped {
    pub dataset: PathBuf,
    pub episode: usize,
    pub error: DataError,
}

/// What [`pooled_stats`] computed.
#[derive(Debug)]
pub struct StatsReport {
    pub stats: NormStatsFile,
    pub accumulator: StatsAccumulator,
    pub samples: usize,
    pub skipped: Vec<Skipped>,
}

/// Opens the dataset of a recipe entry.
pub fn open_entry(entry: &DataEntry) -> Result<DatasetSource> {
    let mapping = entry.mapping.as_deref().map(RobotMapping::read).transpose()?;
    let egodex = EgoDexOptions {
        hand_closure: entry.hand_closure,
        video: false,
        ..EgoDexOptions::default()
    };
    DatasetSource::open(&entry.path, mapping, egodex)
}

/// Statistics over `entries` at `action_hz` with horizon `k`.
pub fn pooled_stats(
    entries: &[&DataEntry],
    action_hz: f64,
    k: usize,
    progress: &ProgressBar,
) -> Result<StatsReport> {
    let mut acc = StatsAccumulator::default();
    let mut samples = 0;
    let mut skipped = Vec::new();
    let sources: Vec<(&DataEntry, DatasetSource)> = entries
        .iter()
        .map(|e| open_entry(e).map(|s| (*e, s)))
        .collect::<Result<_>>()?;
    progress.set_length(sources.iter().map(|(_, s)| s.len() as u64).sum());
    for (entry, src) in &sources {
        for i in 0..src.len() {
            progress.inc(1);
            let path = src.episode_path(i);
            let one = || -> Result<(StatsAccumulator, usize)> {
                let mut ep = src.read_episode(i, false)?;
                if let Some(kind) = entry.source_kind {
                    ep.source_kind = kind;
                }
                let set = entry.supervise.unwrap_or_else(|| default_components(&ep));
                let set = if ep.gripper.is_none() {
                    set.without(bridgevla_actions::Component::Gripper)
                } else {
                    set
                };
                let track = chunk_track(&ep, &path, Some(action_hz))?;
                let mut local = StatsAccumulator::default();
                let mut n = 0;
                let act = |source| DataError::Action {
                    path: path.clone(),
                    source,
                };
                for t in 0..track.len() {
                    if !is_sample(&track, t, k).map_err(act)? {
                        continue;
                    }
                    local
                        .push_chunk(&extract_chunk(&track, t, k, set).map_err(act)?)
                        .map_err(act)?;
                    n += 1;
                }
                Ok((local, n))
            };
            match one() {
                Ok((local, n)) => {
                    acc.merge(&local);
                    samples += n;
                }
                Err(error) => skipped.push(Skipped {
                    dataset: entry.path.clone(),
                    episode: i,
                    error,
                }),
            }
        }
    }
    progress.finish_and_clear();
    // Statistics of nothing would normalize every later run wrongly; say why instead.
    let total: usize = sources.iter().map(|(_, s)| s.len()).sum();
    if let Some(first) = skipped.first()
        && skipped.len() == total
    {
        return Err(DataError::format(
            &first.dataset,
            format!(
                "no episode could be read ({} skipped), the first: episode {}: {}",
                skipped.len(),
                first.episode,
                first.error
            ),
        ));
    }
    Ok(StatsReport {
        stats: acc.finish(),
        accumulator: acc,
        samples,
        skipped,
    })
}
