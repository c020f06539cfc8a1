//! One interface over every dataset kind on disk: a LeRobot folder (v2.1 / v3.0, with an optional
//! robot mapping), a folder of EgoDex `.hdf5` files, or one EgoDex file. The CLI, the converters,
//! the statistics and the loader open data only through [`DatasetSource::open`].

use std::path::{Path, PathBuf};

use crate::egodex::{EGODEX_FPS, EgoDexOptions, find_egodex_files, read_egodex};
use crate::episode::{Episode, SourceKind, View};
use crate::error::{DataError, Result};
use crate::image::RgbImage;
use crate::lerobot::{LeRobotDataset, RobotMapping};

/// An opened dataset of any supported kind.
pub enum DatasetSource {
    LeRobot(Box<LeRobotDataset>),
    EgoDex {
        root: PathBuf,
        files: Vec<PathBuf>,
        options: EgoDexOptions,
    },
}

impl DatasetSource {
    /// Opens `path`: a `.hdf5` file or a folder without `meta/info.json` is EgoDex; otherwise LeRobot.
    pub fn open(path: &Path, mapping: Option<RobotMapping>, egodex: EgoDexOptions) -> Result<Self> {
        if !path.exists() {
            return Err(DataError::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            ));
        }
        if path.join("meta").join("info.json").exists() {
            return Ok(DatasetSource::LeRobot(Box::new(LeRobotDataset::open_with(
                path, mapping,
            )?)));
        }
        let files = find_egodex_files(path)?;
        if files.is_empty() {
            return Err(DataError::format(
                path,
                "neither a LeRobot dataset (meta/info.json) nor EgoDex (*.hdf5)",
            ));
        }
        Ok(DatasetSource::EgoDex {
            root: path.to_path_buf(),
            files,
            options: egodex,
        })
    }

    /// Number of episodes.
    pub fn len(&self) -> usize {
        match self {
            DatasetSource::LeRobot(d) => d.len(),
            DatasetSource::EgoDex { files, .. } => files.len(),
        }
    }

    /// Whether there is no episode.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The source kind of every episode.
    pub fn source_kind(&self) -> SourceKind {
        match self {
            DatasetSource::LeRobot(d) => d.source_kind(),
            DatasetSource::EgoDex { .. } => SourceKind::HumanWild,
        }
    }

    /// Frames per second.
    pub fn fps(&self) -> f64 {
        match self {
            DatasetSource::LeRobot(d) => d.info().fps,
            DatasetSource::EgoDex { .. } => EGODEX_FPS,
        }
    }

    /// The file that holds episode `i` (for error reports).
    pub fn episode_path(&self, i: usize) -> PathBuf {
        match self {
            DatasetSource::LeRobot(d) => d
                .episodes()
                .get(i)
                .map_or_else(|| d.root().to_path_buf(), |e| e.data_path.clone()),
            DatasetSource::EgoDex { files, root, .. } => {
                files.get(i).cloned().unwrap_or_else(|| root.clone())
            }
        }
    }

    /// Frame count of episode `i` without reading its poses (LeRobot metadata, EgoDex shapes);
    /// `None` when the file cannot tell (the episode is then reported when read).
    pub fn episode_len_hint(&self, i: usize) -> Option<usize> {
        match self {
            DatasetSource::LeRobot(d) => d.episodes().get(i).map(|e| e.length),
            DatasetSource::EgoDex { files, .. } => {
                files.get(i).and_then(|f| crate::egodex::frame_count(f).ok())
            }
        }
    }

    /// Reads episode `i`; `with_images` attaches the camera streams (decoded lazily).
    pub fn read_episode(&self, i: usize, with_images: bool) -> Result<Episode> {
        match self {
            DatasetSource::LeRobot(d) => d.read_episode(i, with_images),
            DatasetSource::EgoDex { files, root, options } => {
                let path = files.get(i).ok_or_else(|| DataError::NoSuchEpisode {
                    path: root.clone(),
                    episode: i,
                    count: files.len(),
                })?;
                read_egodex(
                    path,
                    &EgoDexOptions {
                        video: with_images && options.video,
                        ..options.clone()
                    },
                )
            }
        }
    }

    /// Decodes frames of one view of episode `ep` (an already-read episode for EgoDex, whose only
    /// view is the head video). `None` when the view does not exist.
    pub fn read_frames(
        &self,
        i: usize,
        ep: &Episode,
        view: View,
        frames: &[usize],
    ) -> Result<Option<Vec<RgbImage>>> {
        match self {
            DatasetSource::LeRobot(d) => d.read_frames(i, view, frames, ep.timestamps.as_deref()),
            DatasetSource::EgoDex { .. } => match ep.cameras.get(view) {
                Some(src) => src.frames(frames).map(Some),
                None => Ok(None),
            },
        }
    }
}
