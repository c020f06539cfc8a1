//! Converters into the project's LeRobot v3.0 episode schema (SPEC §7): EgoDex folders and robot
//! LeRobot datasets (v2.1 / v3.0 with a mapping file) alike go through [`convert`], which reads
//! every episode, writes the good ones and reports the bad ones without losing the rest.

use std::path::{Path, PathBuf};

use indicatif::ProgressBar;

use crate::error::{DataError, Result};
use crate::lerobot::{DatasetMeta, ImageStorage, LeRobotWriter, WriteSummary};
use crate::source::DatasetSource;
use crate::stats::Skipped;

/// What a conversion did.
#[derive(Debug)]
pub struct ConvertReport {
    pub written: WriteSummary,
    pub skipped: Vec<Skipped>,
}

/// Converts every episode of `src` into a new dataset at `out`. Videos are copied when the source
/// holds one mp4 per episode (EgoDex, v2.1) and `storage` is video; otherwise frames are re-encoded.
pub fn convert(
    src: &DatasetSource,
    root: &Path,
    out: &Path,
    storage: ImageStorage,
    progress: &ProgressBar,
) -> Result<ConvertReport> {
    let mut meta = DatasetMeta::new(src.source_kind(), src.fps());
    meta.image_storage = storage;
    if let DatasetSource::LeRobot(d) = src {
        meta.robot_type = d.info().robot_type.clone();
    }
    let mut writer = LeRobotWriter::create(out, &meta)?;
    let mut skipped = Vec::new();
    progress.set_length(src.len() as u64);
    for i in 0..src.len() {
        progress.inc(1);
        let path: PathBuf = src.episode_path(i);
        let res = src.read_episode(i, true).and_then(|ep| writer.write_episode(&ep));
        if let Err(error) = res {
            progress.println(format!("skipping episode {i}: {error}"));
            skipped.push(Skipped {
                dataset: path,
                episode: i,
                error,
            });
        }
    }
    progress.finish_and_clear();
    if skipped.len() == src.len() {
        return Err(DataError::format(
            root,
            format!("no episode could be converted ({} skipped)", skipped.len()),
        ));
    }
    Ok(ConvertReport {
        written: writer.finish()?,
        skipped,
    })
}
