//! Reads LeRobot datasets, v2.1 (one parquet and one mp4 per episode, `meta/episodes.jsonl`) and
//! v3.0 (episodes packed into `data/chunk-CCC/file-FFF.parquet`, located through
//! `meta/episodes/*.parquet`), into [`Episode`]s. Which columns hold poses, grippers and views comes
//! from a [`RobotMapping`]; datasets in the project's schema (SPEC §7) need none.
//!
//! Episodes open without decoding pixels: images stay PNG bytes or a video segment until asked for.
//! [`LeRobotDataset::read_frames`] fetches single frames for the loader without reading the episode.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use arrow_array::cast::AsArray;
use arrow_array::{Array, RecordBatch};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder, RowSelection, RowSelector,
};
use parquet::file::metadata::PageIndexPolicy;

use crate::episode::{Cameras, Episode, FrameSource, PoseRow, SourceKind, VideoSegment, View};
use crate::error::{DataError, Result};
use crate::image::RgbImage;
use crate::lerobot::columns::{f64_column, float_matrix, image_bytes, int_column, string_column};
use crate::lerobot::info::{InfoJson, Version, format_template};
use crate::lerobot::keys;
use crate::lerobot::mapping::{RobotMapping, iso_to_row, pose_from_values};

/// Where one episode lives.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEntry {
    pub index: usize,
    pub length: usize,
    pub task: String,
    pub data_path: PathBuf,
    /// First row of the episode inside `data_path`.
    pub row_offset: usize,
    /// Per video feature key: the file and the timestamp of the episode's frame 0 in it.
    pub videos: BTreeMap<String, (PathBuf, f64)>,
}

/// An opened LeRobot dataset.
pub struct LeRobotDataset {
    root: PathBuf,
    version: Version,
    info: InfoJson,
    episodes: Vec<EpisodeEntry>,
    mapping: RobotMapping,
    static_head: Option<PoseRow>,
    /// Per view: the feature key and whether it is a video.
    views: [Option<(String, bool)>; 3],
    /// Parsed parquet footers (with page indexes), shared by every read of the same file.
    footers: Mutex<HashMap<PathBuf, ArrowReaderMetadata>>,
    /// Probed videos (frame count and rate), to check episodes against them once per file.
    videos: Mutex<HashMap<PathBuf, crate::video::VideoInfo>>,
}

fn read_parquet_all(path: &Path) -> Result<Vec<RecordBatch>> {
    let file = File::open(path).map_err(|e| DataError::io(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| DataError::parquet(path, e))?;
    reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| DataError::parquet(path, e))
}

fn parquet_files_under(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let rd = std::fs::read_dir(&d).map_err(|e| DataError::io(&d, e))?;
        for entry in rd {
            let p = entry.map_err(|e| DataError::io(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == "parquet") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

impl LeRobotDataset {
    /// Opens a dataset in the project's schema (no mapping file).
    pub fn open(root: impl AsRef<Path>) -> Result<Self> {
        Self::open_with(root, None)
    }

    /// Opens a dataset with an optional robot mapping; without one the features must follow SPEC §7.
    pub fn open_with(root: impl AsRef<Path>, mapping: Option<RobotMapping>) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let info = InfoJson::read(&root)?;
        let version = info.version(&root)?;
        let info_path = root.join("meta/info.json");
        let explicit = mapping.is_some();
        let mapping = match mapping {
            Some(m) => m,
            None => {
                for k in [keys::HEAD_POSE, keys::LEFT_POSE, keys::RIGHT_POSE] {
                    if !info.features.contains_key(k) {
                        return Err(DataError::format(
                            &info_path,
                            format!(
                                "feature `{k}` is missing: this is not a dataset in the project's schema; \
                                 pass a robot mapping file (--mapping) naming its pose columns"
                            ),
                        ));
                    }
                }
                let kind = info
                    .bridgevla
                    .as_ref()
                    .map_or(SourceKind::Robot, |b| b.source_kind);
                RobotMapping::project_schema(kind, info.features.contains_key(keys::GRIPPER))
            }
        };
        let static_head = mapping.static_head(&info_path)?;
        if static_head.is_none() && mapping.head_camera.column.is_none() {
            return Err(DataError::MissingField {
                path: info_path,
                field: "head_camera (mapping: column or static_pose)".into(),
            });
        }
        let key_of = |k: &Option<String>| -> Option<(String, bool)> {
            let k = k.as_ref()?;
            let f = info.features.get(k)?;
            f.is_visual().then(|| (k.clone(), f.dtype == "video"))
        };
        let views = [
            key_of(&mapping.cameras.head),
            key_of(&mapping.cameras.left_wrist),
            key_of(&mapping.cameras.right_wrist),
        ];
        for (name, v) in [
            ("head", &mapping.cameras.head),
            ("left_wrist", &mapping.cameras.left_wrist),
            ("right_wrist", &mapping.cameras.right_wrist),
        ] {
            // The project schema names all three views optimistically; an explicit mapping must be right.
            if let Some(k) = v
                && !info.features.contains_key(k)
                && explicit
            {
                return Err(DataError::MissingField {
                    path: info_path.clone(),
                    field: format!("{k} (cameras.{name})"),
                });
            }
        }
        let episodes = match version {
            Version::V30 => Self::episodes_v30(&root, &info)?,
            Version::V21 => Self::episodes_v21(&root, &info)?,
        };
        Ok(LeRobotDataset {
            root,
            version,
            info,
            episodes,
            mapping,
            static_head,
            views,
            footers: Mutex::default(),
            videos: Mutex::default(),
        })
    }

    fn episodes_v30(root: &Path, info: &InfoJson) -> Result<Vec<EpisodeEntry>> {
        let dir = root.join("meta/episodes");
        let files = parquet_files_under(&dir)?;
        if files.is_empty() {
            return Err(DataError::MissingField {
                path: dir,
                field: "meta/episodes/*.parquet".into(),
            });
        }
        let tasks_path = root.join("meta/tasks.parquet");
        let tasks: Vec<String> = if tasks_path.exists() {
            let mut t = BTreeMap::new();
            for b in read_parquet_all(&tasks_path)? {
                let idx = int_column(&b, "task_index", &tasks_path)?;
                let name = if b.column_by_name("task").is_some() {
                    "task"
                } else {
                    "__index_level_0__"
                };
                for (i, s) in idx.into_iter().zip(string_column(&b, name, &tasks_path)?) {
                    t.insert(i, s);
                }
            }
            t.into_values().collect()
        } else {
            Vec::new()
        };
        let video_keys: Vec<&String> = info
            .features
            .iter()
            .filter(|(_, f)| f.dtype == "video")
            .map(|(k, _)| k)
            .collect();
        let mut rows = Vec::new();
        for path in &files {
            for b in read_parquet_all(path)? {
                let index = int_column(&b, "episode_index", path)?;
                let length = int_column(&b, "length", path)?;
                let chunk = int_column(&b, "data/chunk_index", path)?;
                let file = int_column(&b, "data/file_index", path)?;
                let from = int_column(&b, "dataset_from_index", path)?;
                // Used as row counts and offsets: a negative one would wrap to a huge `usize`.
                for (name, col) in [
                    ("episode_index", &index),
                    ("length", &length),
                    ("data/chunk_index", &chunk),
                    ("data/file_index", &file),
                    ("dataset_from_index", &from),
                ] {
                    if let Some(r) = col.iter().position(|&v| v < 0) {
                        return Err(DataError::BadShape {
                            path: path.clone(),
                            field: format!("{name} (row {r})"),
                            expected: "a non-negative integer".into(),
                            got: col[r].to_string(),
                        });
                    }
                }
                let task_names: Vec<String> = match b.column_by_name("tasks") {
                    Some(col) => match col.as_list_opt::<i32>() {
                        Some(l) => (0..l.len())
                            .map(|r| {
                                let v = l.value(r);
                                v.as_string_opt::<i32>()
                                    .and_then(|s| s.iter().flatten().next().map(str::to_string))
                                    .unwrap_or_default()
                            })
                            .collect(),
                        None => vec![String::new(); b.num_rows()],
                    },
                    None => vec![String::new(); b.num_rows()],
                };
                let mut vids: Vec<Vec<(String, PathBuf, f64)>> = vec![Vec::new(); b.num_rows()];
                for k in &video_keys {
                    let c = int_column(&b, &format!("videos/{k}/chunk_index"), path)?;
                    let f = int_column(&b, &format!("videos/{k}/file_index"), path)?;
                    let ts = f64_column(&b, &format!("videos/{k}/from_timestamp"), path)?;
                    let template = info
                        .video_path
                        .as_deref()
                        .ok_or_else(|| DataError::MissingField {
                            path: root.join("meta/info.json"),
                            field: "video_path".into(),
                        })?;
                    for r in 0..b.num_rows() {
                        let rel = format_template(
                            template,
                            &[
                                ("video_key", k.to_string()),
                                ("chunk_index", c[r].to_string()),
                                ("file_index", f[r].to_string()),
                            ],
                        )
                        .map_err(|m| DataError::format(root.join("meta/info.json"), m))?;
                        vids[r].push((k.to_string(), root.join(rel), ts[r]));
                    }
                }
                for r in 0..b.num_rows() {
                    rows.push((
                        index[r],
                        length[r],
                        chunk[r],
                        file[r],
                        from[r],
                        task_names[r].clone(),
                        std::mem::take(&mut vids[r]),
                    ));
                }
            }
        }
        rows.sort_by_key(|r| r.0);
        let mut file_start: HashMap<(i64, i64), i64> = HashMap::new();
        for r in &rows {
            let e = file_start.entry((r.2, r.3)).or_insert(r.4);
            *e = (*e).min(r.4);
        }
        let mut out = Vec::with_capacity(rows.len());
        for (index, length, chunk, file, from, task, vids) in rows {
            let rel = format_template(
                &info.data_path,
                &[
                    ("chunk_index", chunk.to_string()),
                    ("file_index", file.to_string()),
                ],
            )
            .map_err(|m| DataError::format(root.join("meta/info.json"), m))?;
            // A task name in the episode row, or else the task table through the data's task_index.
            let task = if task.is_empty() {
                tasks.first().cloned().unwrap_or_default()
            } else {
                task
            };
            out.push(EpisodeEntry {
                index: index as usize,
                length: length as usize,
                task,
                data_path: root.join(rel),
                row_offset: (from - file_start[&(chunk, file)]) as usize,
                videos: vids.into_iter().map(|(k, p, t)| (k, (p, t))).collect(),
            });
        }
        Ok(out)
    }

    fn episodes_v21(root: &Path, info: &InfoJson) -> Result<Vec<EpisodeEntry>> {
        let read_jsonl = |name: &str| -> Result<Vec<serde_json::Value>> {
            let path = root.join("meta").join(name);
            let text = std::fs::read_to_string(&path).map_err(|e| DataError::io(&path, e))?;
            text.lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty())
                .map(|(i, l)| {
                    serde_json::from_str(l).map_err(|e| DataError::Json {
                        path: path.clone(),
                        message: format!("line {}: {e}", i + 1),
                    })
                })
                .collect()
        };
        let eps_path = root.join("meta/episodes.jsonl");
        let video_keys: Vec<&String> = info
            .features
            .iter()
            .filter(|(_, f)| f.dtype == "video")
            .map(|(k, _)| k)
            .collect();
        let mut out = Vec::new();
        for (line, v) in read_jsonl("episodes.jsonl")?.into_iter().enumerate() {
            let field = |k: &str| {
                v.get(k)
                    .and_then(serde_json::Value::as_u64)
                    .map(|x| x as usize)
                    .ok_or_else(|| DataError::MissingField {
                        path: eps_path.clone(),
                        field: format!("{k} (line {})", line + 1),
                    })
            };
            let index = field("episode_index")?;
            let length = field("length")?;
            let task = v
                .get("tasks")
                .and_then(|t| t.as_array())
                .and_then(|a| a.first())
                .and_then(|t| t.as_str())
                .unwrap_or_default()
                .to_string();
            let chunk = (index / info.chunks_size.max(1)).to_string();
            let values = [
                ("episode_chunk", chunk.clone()),
                ("episode_index", index.to_string()),
            ];
            let rel = format_template(&info.data_path, &values)
                .map_err(|m| DataError::format(root.join("meta/info.json"), m))?;
            let mut videos = BTreeMap::new();
            if let Some(template) = &info.video_path {
                for k in &video_keys {
                    let vals = [
                        ("episode_chunk", chunk.clone()),
                        ("episode_index", index.to_string()),
                        ("video_key", k.to_string()),
                    ];
                    let rel = format_template(template, &vals)
                        .map_err(|m| DataError::format(root.join("meta/info.json"), m))?;
                    videos.insert(k.to_string(), (root.join(rel), 0.0));
                }
            }
            out.push(EpisodeEntry {
                index,
                length,
                task,
                data_path: root.join(rel),
                row_offset: 0,
                videos,
            });
        }
        out.sort_by_key(|e| e.index);
        Ok(out)
    }

    /// The dataset folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `meta/info.json`.
    pub fn info(&self) -> &InfoJson {
        &self.info
    }

    /// The codebase version.
    pub fn version(&self) -> Version {
        self.version
    }

    /// The source kind (from `info.json`'s `bridgevla` object, or the mapping file).
    pub fn source_kind(&self) -> SourceKind {
        self.mapping.source_kind
    }

    /// All episodes, in index order.
    pub fn episodes(&self) -> &[EpisodeEntry] {
        &self.episodes
    }

    /// Number of episodes.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// Whether the dataset holds no episode.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Frames over all episodes.
    pub fn total_frames(&self) -> usize {
        self.episodes.iter().map(|e| e.length).sum()
    }

    /// The views present, with their feature key.
    pub fn views(&self) -> Vec<(View, &str)> {
        View::ALL
            .iter()
            .zip(&self.views)
            .filter_map(|(v, k)| k.as_ref().map(|(k, _)| (*v, k.as_str())))
            .collect()
    }

    fn entry(&self, episode: usize) -> Result<&EpisodeEntry> {
        self.episodes
            .get(episode)
            .ok_or_else(|| DataError::NoSuchEpisode {
                path: self.root.clone(),
                episode,
                count: self.episodes.len(),
            })
    }

    fn footer(&self, path: &Path) -> Result<(File, ArrowReaderMetadata)> {
        let file = File::open(path).map_err(|e| DataError::io(path, e))?;
        let cached = self.footers.lock().ok().and_then(|m| m.get(path).cloned());
        let meta = match cached {
            Some(m) => m,
            None => {
                let m = ArrowReaderMetadata::load(
                    &file,
                    ArrowReaderOptions::new().with_page_index_policy(PageIndexPolicy::Optional),
                )
                .map_err(|e| DataError::parquet(path, e))?;
                if let Ok(mut c) = self.footers.lock() {
                    c.insert(path.to_path_buf(), m.clone());
                }
                m
            }
        };
        Ok((file, meta))
    }

    /// Reads `columns` for the rows `offset + rows[..]` of `path` (rows sorted ascending).
    fn read_rows(
        &self,
        path: &Path,
        columns: &[&str],
        offset: usize,
        rows: RowsWanted,
    ) -> Result<Vec<RecordBatch>> {
        let (file, meta) = self.footer(path)?;
        let schema = meta.schema().clone();
        let mut roots = Vec::new();
        for c in columns {
            let i = schema.index_of(c).map_err(|_| DataError::MissingField {
                path: path.into(),
                field: c.to_string(),
            })?;
            if !roots.contains(&i) {
                roots.push(i);
            }
        }
        let total = meta.metadata().file_metadata().num_rows() as usize;
        let selectors = match &rows {
            RowsWanted::Range(len) => {
                if offset + len > total {
                    return Err(DataError::FrameCountMismatch {
                        path: path.into(),
                        field: "rows of the data file".into(),
                        reference: "episode length in the episode metadata".into(),
                        expected: offset + len,
                        got: total,
                    });
                }
                vec![
                    RowSelector::skip(offset),
                    RowSelector::select(*len),
                    RowSelector::skip(total - offset - len),
                ]
            }
            RowsWanted::Some(list) => {
                let mut sel = Vec::new();
                let mut at = 0;
                for &r in list {
                    let r = offset + r;
                    if r >= total || r < at {
                        return Err(DataError::format(
                            path,
                            format!("row {r} out of range ({total} rows)"),
                        ));
                    }
                    if r > at {
                        sel.push(RowSelector::skip(r - at));
                    }
                    sel.push(RowSelector::select(1));
                    at = r + 1;
                }
                if total > at {
                    sel.push(RowSelector::skip(total - at));
                }
                sel
            }
        };
        let mask = ProjectionMask::roots(meta.parquet_schema(), roots);
        let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(file, meta)
            .with_projection(mask)
            .with_row_selection(RowSelection::from(selectors))
            .build()
            .map_err(|e| DataError::parquet(path, e))?;
        reader
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| DataError::parquet(path, e))
    }

    /// Reads one episode: poses, gripper, validity and timestamps, and the views as lazy frame
    /// sources when `with_images` (PNG bytes are read then; videos are only located).
    pub fn read_episode(&self, episode: usize, with_images: bool) -> Result<Episode> {
        let e = self.entry(episode)?.clone();
        let path = &e.data_path;
        let m = &self.mapping;
        let mut columns: Vec<&str> = vec![m.left.column.as_str(), m.right.column.as_str(), "timestamp"];
        if let Some(c) = &m.head_camera.column {
            columns.push(c);
        }
        let grippers = [m.left.gripper.as_ref(), m.right.gripper.as_ref()];
        for g in grippers.iter().flatten() {
            columns.push(&g.column);
        }
        let has_valid = self.info.bridgevla.is_some() && self.info.features.contains_key(keys::WRIST_VALID);
        if has_valid {
            columns.push(keys::WRIST_VALID);
        }
        let png_views: Vec<(View, String)> = View::ALL
            .iter()
            .zip(&self.views)
            .filter_map(|(v, k)| {
                k.as_ref()
                    .filter(|(_, video)| !video)
                    .map(|(k, _)| (*v, k.clone()))
            })
            .collect();
        if with_images {
            columns.extend(png_views.iter().map(|(_, k)| k.as_str()));
        }
        let batches = self.read_rows(path, &columns, e.row_offset, RowsWanted::Range(e.length))?;
        let mut ep = Episode::new(m.source_kind, self.info.fps, e.task.clone());
        ep.head_intrinsics = self.info.bridgevla.as_ref().and_then(|b| b.head_intrinsics);
        let mut timestamps = Vec::with_capacity(e.length);
        let mut gripper: Vec<[f32; 2]> = Vec::new();
        let mut valid: Vec<[bool; 2]> = Vec::new();
        let mut png: Vec<Vec<Vec<u8>>> = vec![Vec::new(); png_views.len()];
        for b in &batches {
            let base = timestamps.len();
            timestamps.extend(f64_column(b, "timestamp", path)?);
            let arm = |arm: &crate::lerobot::mapping::ArmMapping, out: &mut Vec<PoseRow>| -> Result<()> {
                let (dim, vals) = float_matrix(b, &arm.column, path)?;
                for r in 0..b.num_rows() {
                    let row = &vals[r * dim..(r + 1) * dim];
                    let slice = row.get(arm.offset..).unwrap_or(&[]);
                    out.push(iso_to_row(&pose_from_values(
                        slice,
                        arm.format,
                        path,
                        &arm.column,
                        base + r,
                    )?));
                }
                Ok(())
            };
            arm(&m.left, &mut ep.left_wrist)?;
            arm(&m.right, &mut ep.right_wrist)?;
            match (&m.head_camera.column, self.static_head) {
                (Some(c), _) => {
                    let (dim, vals) = float_matrix(b, c, path)?;
                    for r in 0..b.num_rows() {
                        let row = vals[r * dim..(r + 1) * dim]
                            .get(m.head_camera.offset..)
                            .unwrap_or(&[]);
                        ep.head_camera.push(m.head_from_values(row, path, c, base + r)?);
                    }
                }
                (None, Some(s)) => ep.head_camera.extend(std::iter::repeat_n(s, b.num_rows())),
                (None, None) => unreachable!("checked at open"),
            }
            if grippers.iter().any(Option::is_some) {
                let mut sides = [vec![0.0f32; b.num_rows()], vec![0.0f32; b.num_rows()]];
                for (side, g) in grippers.iter().enumerate() {
                    let Some(g) = g else { continue };
                    let (dim, vals) = float_matrix(b, &g.column, path)?;
                    if g.index >= dim {
                        return Err(DataError::BadShape {
                            path: path.clone(),
                            field: g.column.clone(),
                            expected: format!("more than {} values (gripper index)", g.index),
                            got: format!("{dim} values"),
                        });
                    }
                    for r in 0..b.num_rows() {
                        sides[side][r] = g.apply(vals[r * dim + g.index]);
                    }
                }
                gripper.extend((0..b.num_rows()).map(|r| [sides[0][r], sides[1][r]]));
            }
            if has_valid {
                let (dim, vals) = float_matrix(b, keys::WRIST_VALID, path)?;
                if dim != 2 {
                    return Err(DataError::BadShape {
                        path: path.clone(),
                        field: keys::WRIST_VALID.into(),
                        expected: "2 values".into(),
                        got: format!("{dim}"),
                    });
                }
                valid.extend(vals.chunks_exact(2).map(|v| [v[0] > 0.5, v[1] > 0.5]));
            }
            if with_images {
                for (i, (_, k)) in png_views.iter().enumerate() {
                    png[i].extend(image_bytes(b, k, path)?);
                }
            }
        }
        if timestamps.len() != e.length {
            return Err(DataError::FrameCountMismatch {
                path: path.clone(),
                field: "rows".into(),
                reference: "length in the episode metadata".into(),
                expected: e.length,
                got: timestamps.len(),
            });
        }
        // Timestamps relative to the episode's first frame (v3.0 stores them per episode already;
        // some converters store dataset-global time).
        let t0 = timestamps.first().copied().unwrap_or(0.0);
        // LeRobot stores float32 seconds: snap values within 0.1 ms of the frame grid back onto it,
        // or resampling at the recording rate would lose the last frame to rounding.
        let fps = self.info.fps;
        ep.timestamps = Some(
            timestamps
                .iter()
                .map(|t| {
                    let rel = t - t0;
                    let grid = (rel * fps).round() / fps;
                    if (rel - grid).abs() < 1e-4 { grid } else { rel }
                })
                .collect(),
        );
        if !gripper.is_empty() {
            ep.gripper = Some(gripper);
        }
        if has_valid {
            ep.valid = Some(valid);
        }
        if with_images {
            let mut cameras = Cameras::default();
            for (i, (v, k)) in png_views.iter().enumerate() {
                cameras.set(
                    *v,
                    Some(FrameSource::Png {
                        path: path.clone(),
                        field: k.clone(),
                        frames: std::mem::take(&mut png[i]).into(),
                    }),
                );
            }
            for (v, k) in View::ALL.iter().zip(&self.views) {
                if let Some((k, true)) = k {
                    let (vpath, from) = e.videos.get(k).cloned().ok_or_else(|| DataError::MissingField {
                        path: self.root.join("meta/episodes"),
                        field: format!("videos/{k}"),
                    })?;
                    let ts: Arc<[f64]> = ep.all_timestamps().into();
                    self.check_video(&vpath, from, &ts)?;
                    cameras.set(
                        *v,
                        Some(FrameSource::Video(VideoSegment {
                            path: vpath,
                            from_timestamp: from,
                            timestamps: ts,
                        })),
                    );
                }
            }
            ep.cameras = cameras;
        }
        ep.validate(path)?;
        Ok(ep)
    }

    /// Checks that the video holds a frame for every timestamp of the episode (a truncated or
    /// short video is a frame-count error naming the mp4, not a decode failure deep in training).
    fn check_video(&self, path: &Path, from: f64, ts: &[f64]) -> Result<()> {
        let cached = self.videos.lock().ok().and_then(|m| m.get(path).copied());
        let info = match cached {
            Some(i) => i,
            None => {
                let i = crate::video::probe(path)?;
                if let Ok(mut m) = self.videos.lock() {
                    m.insert(path.to_path_buf(), i);
                }
                i
            }
        };
        let fps = if info.fps > 0.0 { info.fps } else { self.info.fps };
        let last = from + ts.last().copied().unwrap_or(0.0);
        // Frame j of the file sits at j / fps; the episode's last frame must exist.
        let needed = (last * fps).round() as usize + 1;
        if needed > info.frames {
            return Err(DataError::FrameCountMismatch {
                path: path.into(),
                field: "video frames".into(),
                reference: format!("episode timestamps up to {last:.3} s (from {from:.3} s)"),
                expected: needed,
                got: info.frames,
            });
        }
        Ok(())
    }

    /// Decodes `frames` (sorted ascending) of one view of one episode, without reading the rest of
    /// the episode. `None` when the dataset has no such view.
    pub fn read_frames(
        &self,
        episode: usize,
        view: View,
        frames: &[usize],
        timestamps: Option<&[f64]>,
    ) -> Result<Option<Vec<RgbImage>>> {
        let e = self.entry(episode)?;
        let slot = View::ALL
            .iter()
            .position(|v| *v == view)
            .expect("all views listed");
        let Some((key, is_video)) = &self.views[slot] else {
            return Ok(None);
        };
        if let Some(&bad) = frames.iter().find(|&&f| f >= e.length) {
            return Err(DataError::format(
                &e.data_path,
                format!(
                    "frame {bad} out of range (episode {episode} has {} frames)",
                    e.length
                ),
            ));
        }
        if *is_video {
            let (vpath, from) = e
                .videos
                .get(key)
                .cloned()
                .ok_or_else(|| DataError::MissingField {
                    path: self.root.join("meta/episodes"),
                    field: format!("videos/{key}"),
                })?;
            let ts: Arc<[f64]> = match timestamps {
                Some(t) => t.into(),
                None => (0..e.length).map(|i| i as f64 / self.info.fps).collect(),
            };
            let seg = VideoSegment {
                path: vpath,
                from_timestamp: from,
                timestamps: ts,
            };
            return crate::video::decode_segment_frames(&seg, frames).map(Some);
        }
        let batches = self.read_rows(
            &e.data_path,
            &[key],
            e.row_offset,
            RowsWanted::Some(frames.to_vec()),
        )?;
        let mut bytes = Vec::new();
        for b in &batches {
            bytes.extend(image_bytes(b, key, &e.data_path)?);
        }
        let src = FrameSource::Png {
            path: e.data_path.clone(),
            field: key.clone(),
            frames: bytes.into(),
        };
        let idx: Vec<usize> = (0..src.len()).collect();
        src.frames(&idx)
            .map_err(|err| match err {
                DataError::Image {
                    path,
                    field,
                    frame,
                    message,
                } => DataError::Image {
                    path,
                    field,
                    frame: frames[frame],
                    message,
                },
                other => other,
            })
            .map(Some)
    }
}

enum RowsWanted {
    Range(usize),
    Some(Vec<usize>),
}
