//! LeRobot v3.0 writer for the project's episode schema (SPEC §7): human episodes (EgoDex,
//! captures) and simulated robot episodes. Layout written:
//!
//! ```text
//! meta/info.json                                   features + "bridgevla" {source_kind, head_intrinsics}
//! meta/tasks.parquet                               task_index, task
//! meta/episodes/chunk-000/file-000.parquet         one row per episode: length, tasks, data and video offsets
//! data/chunk-CCC/file-FFF.parquet                  one row per frame, one row group per episode
//! videos/<view key>/chunk-CCC/file-FFF.mp4         (video storage only) one file per episode
//! ```
//!
//! Frame columns: `observation.pose.{head_camera,left_wrist,right_wrist}` float32[7] (xyz + quat xyzw),
//! optional `observation.gripper` float32[2], optional `observation.wrist_valid` float32[2] (1 = valid),
//! `observation.images.{head,left_wrist,right_wrist}` (PNG in an `{bytes, path}` struct, or video),
//! extra float features, and LeRobot's `timestamp`, `frame_index`, `episode_index`, `index`, `task_index`.
//!
//! Usage: `let mut w = LeRobotWriter::create(dir, &DatasetMeta::new(SourceKind::Robot, 15.0))?;`
//! then `w.write_episode(&episode)?` per episode, then `w.finish()?`. The first episode fixes the
//! features (which optional columns and views exist, image sizes); later episodes must match.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{BinaryBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray, RecordBatch,
    StringArray, StructArray,
};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::{Value, json};

use crate::episode::{Episode, FrameSource, Intrinsics, SourceKind, View};
use crate::error::{DataError, Result};
use crate::image::encode_png;
use crate::lerobot::info::{BridgevlaMeta, Feature, InfoJson};
use crate::lerobot::keys;

/// How camera frames are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageStorage {
    /// PNG bytes inside the data parquet (LeRobot `image` dtype); needs no video encoder.
    Png,
    /// H.264 mp4 per episode and view through FFmpeg (LeRobot `video` dtype).
    Video,
}

/// Dataset-wide settings of a [`LeRobotWriter`].
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetMeta {
    pub source_kind: SourceKind,
    /// Frame rate of every episode (LeRobot datasets have one fps).
    pub fps: f64,
    pub robot_type: Option<String>,
    /// Head-camera intrinsics, when all episodes share them (also taken from the first episode).
    pub head_intrinsics: Option<Intrinsics>,
    pub image_storage: ImageStorage,
    /// A data file is closed and the next one started once it exceeds this size.
    pub data_file_size_mb: f64,
}

impl DatasetMeta {
    /// Defaults: PNG images, no robot type, 100 MB data files (LeRobot's default).
    pub fn new(source_kind: SourceKind, fps: f64) -> Self {
        DatasetMeta {
            source_kind,
            fps,
            robot_type: None,
            head_intrinsics: None,
            image_storage: ImageStorage::Png,
            data_file_size_mb: 100.0,
        }
    }
}

/// What the first episode fixed: optional columns, views with their `(height, width)`, extras.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    gripper: bool,
    valid: bool,
    views: Vec<(View, usize, usize)>,
    extra: Vec<(String, usize)>,
}

/// Where one written episode lives, for `meta/episodes`.
#[derive(Debug, Clone)]
struct EpisodeRecord {
    length: usize,
    task: String,
    chunk: usize,
    file: usize,
    from: usize,
    videos: Vec<(usize, usize, f64, f64)>,
}

struct OpenDataFile {
    writer: ArrowWriter<File>,
    path: PathBuf,
}

/// What [`LeRobotWriter::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteSummary {
    pub episodes: usize,
    pub frames: usize,
    pub data_files: usize,
}

/// Streams episodes into a LeRobot v3.0 dataset folder; see the module docs.
pub struct LeRobotWriter {
    root: PathBuf,
    meta: DatasetMeta,
    layout: Option<(Layout, Arc<Schema>)>,
    current: Option<OpenDataFile>,
    chunk: usize,
    file: usize,
    data_files: usize,
    tasks: Vec<String>,
    episodes: Vec<EpisodeRecord>,
    total_frames: usize,
}

const CHUNKS_SIZE: usize = 1000;

fn pose_field(name: &str, dim: i32) -> Field {
    Field::new(
        name,
        DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, true)), dim),
        false,
    )
}

fn image_struct_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

fn float_list(rows: impl ExactSizeIterator<Item = impl AsRef<[f32]>>, dim: usize) -> ArrayRef {
    let n = rows.len();
    let mut flat = Vec::with_capacity(n * dim);
    for r in rows {
        flat.extend_from_slice(r.as_ref());
    }
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    Arc::new(FixedSizeListArray::new(
        item,
        dim as i32,
        Arc::new(Float32Array::from(flat)),
        None,
    ))
}

fn mkdir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|e| DataError::io(path, e))
}

impl LeRobotWriter {
    /// Starts a dataset in `dir` (created if needed; refused if it already holds `meta/info.json`).
    pub fn create(dir: impl AsRef<Path>, meta: &DatasetMeta) -> Result<Self> {
        let root = dir.as_ref().to_path_buf();
        if root.join("meta").join("info.json").exists() {
            return Err(DataError::format(
                &root,
                "already holds a dataset (meta/info.json exists)",
            ));
        }
        if !(meta.fps.is_finite() && meta.fps > 0.0) {
            return Err(DataError::Invalid {
                what: "DatasetMeta.fps".into(),
                message: format!("{}", meta.fps),
            });
        }
        mkdir(&root.join("meta"))?;
        Ok(LeRobotWriter {
            root,
            meta: meta.clone(),
            layout: None,
            current: None,
            chunk: 0,
            file: 0,
            data_files: 0,
            tasks: Vec::new(),
            episodes: Vec::new(),
            total_frames: 0,
        })
    }

    /// The dataset folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    fn layout_of(ep: &Episode) -> Result<Layout> {
        let mut views = Vec::new();
        for v in View::ALL {
            if let Some(src) = ep.cameras.get(v) {
                if src.is_empty() {
                    continue;
                }
                let first = src.frame(0)?;
                views.push((v, first.height, first.width));
            }
        }
        let mut extra = Vec::new();
        for (k, rows) in &ep.extra {
            if keys::RESERVED.contains(&k.as_str()) || k.starts_with("observation.images.") {
                return Err(DataError::Invalid {
                    what: format!("extra feature {k:?}"),
                    message: "name is reserved by the schema".into(),
                });
            }
            extra.push((k.clone(), rows.first().map_or(0, Vec::len)));
        }
        Ok(Layout {
            gripper: ep.gripper.is_some(),
            valid: ep.valid.is_some(),
            views,
            extra,
        })
    }

    fn schema_of(&self, layout: &Layout) -> Schema {
        let mut fields = vec![
            pose_field(keys::HEAD_POSE, 7),
            pose_field(keys::LEFT_POSE, 7),
            pose_field(keys::RIGHT_POSE, 7),
        ];
        if layout.gripper {
            fields.push(pose_field(keys::GRIPPER, 2));
        }
        if layout.valid {
            fields.push(pose_field(keys::WRIST_VALID, 2));
        }
        if self.meta.image_storage == ImageStorage::Png {
            for (v, _, _) in &layout.views {
                fields.push(Field::new(
                    v.feature_key(),
                    DataType::Struct(image_struct_fields()),
                    true,
                ));
            }
        }
        for (k, d) in &layout.extra {
            fields.push(pose_field(k, *d as i32));
        }
        fields.push(Field::new("timestamp", DataType::Float32, false));
        for k in ["frame_index", "episode_index", "index", "task_index"] {
            fields.push(Field::new(k, DataType::Int64, false));
        }
        Schema::new(fields)
    }

    fn data_path(&self) -> PathBuf {
        self.root.join(format!(
            "data/chunk-{:03}/file-{:03}.parquet",
            self.chunk, self.file
        ))
    }

    fn open_data_file(&mut self, schema: Arc<Schema>) -> Result<()> {
        let path = self.data_path();
        if let Some(dir) = path.parent() {
            mkdir(dir)?;
        }
        let file = File::create(&path).map_err(|e| DataError::io(&path, e))?;
        // Small pages and page indexes let the loader read one frame's image without decoding its
        // neighbours; dictionaries only waste time on PNG bytes.
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_dictionary_enabled(false)
            .set_write_batch_size(8)
            .set_data_page_row_count_limit(8)
            .build();
        let writer =
            ArrowWriter::try_new(file, schema, Some(props)).map_err(|e| DataError::parquet(&path, e))?;
        self.current = Some(OpenDataFile { writer, path });
        self.data_files += 1;
        Ok(())
    }

    fn close_data_file(&mut self) -> Result<()> {
        if let Some(f) = self.current.take() {
            f.writer.close().map_err(|e| DataError::parquet(&f.path, e))?;
            self.file += 1;
            if self.file >= CHUNKS_SIZE {
                self.file = 0;
                self.chunk += 1;
            }
        }
        Ok(())
    }

    /// Validates and appends one episode. On error nothing of this episode is recorded in the
    /// metadata, so a caller may skip it and go on with the next.
    pub fn write_episode(&mut self, ep: &Episode) -> Result<()> {
        let what = format!("episode {} ({:?})", self.episodes.len(), ep.instruction);
        ep.validate(&what)?;
        if ep.is_empty() {
            return Err(DataError::Invalid {
                what,
                message: "no frames".into(),
            });
        }
        if (ep.fps - self.meta.fps).abs() > 1e-6 * self.meta.fps {
            return Err(DataError::Invalid {
                what,
                message: format!("fps {} differs from the dataset's {}", ep.fps, self.meta.fps),
            });
        }
        let layout = Self::layout_of(ep)?;
        let schema = match &self.layout {
            None => {
                let schema = Arc::new(self.schema_of(&layout));
                if self.meta.head_intrinsics.is_none() {
                    self.meta.head_intrinsics = ep.head_intrinsics;
                }
                self.layout = Some((layout.clone(), schema.clone()));
                schema
            }
            Some((first, schema)) => {
                if *first != layout {
                    return Err(DataError::Invalid {
                        what,
                        message: format!("features {layout:?} differ from the first episode's {first:?}"),
                    });
                }
                schema.clone()
            }
        };
        let episode_index = self.episodes.len();
        let task_index = match self.tasks.iter().position(|t| *t == ep.instruction) {
            Some(i) => i,
            None => {
                self.tasks.push(ep.instruction.clone());
                self.tasks.len() - 1
            }
        };
        let n = ep.len();
        let videos = if self.meta.image_storage == ImageStorage::Video {
            self.write_videos(ep, &layout, episode_index)?
        } else {
            Vec::new()
        };
        if self.current.is_none() {
            self.open_data_file(schema.clone())?;
        }
        let from = self.total_frames;
        // Build the batch in slices so a long episode of large PNGs never overflows the 2 GiB
        // offsets of one binary array.
        const SLICE: usize = 256;
        for start in (0..n).step_by(SLICE) {
            let end = (start + SLICE).min(n);
            let batch = self.batch(
                ep,
                &layout,
                schema.clone(),
                start..end,
                episode_index,
                task_index,
                from,
            )?;
            let f = self.current.as_mut().expect("opened above");
            f.writer
                .write(&batch)
                .map_err(|e| DataError::parquet(&f.path, e))?;
        }
        let f = self.current.as_mut().expect("opened above");
        f.writer.flush().map_err(|e| DataError::parquet(&f.path, e))?;
        let written = f.writer.bytes_written();
        self.episodes.push(EpisodeRecord {
            length: n,
            task: ep.instruction.clone(),
            chunk: self.chunk,
            file: self.file,
            from,
            videos,
        });
        self.total_frames += n;
        if written as f64 > self.meta.data_file_size_mb * 1e6 {
            self.close_data_file()?;
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn batch(
        &self,
        ep: &Episode,
        layout: &Layout,
        schema: Arc<Schema>,
        range: std::ops::Range<usize>,
        episode_index: usize,
        task_index: usize,
        from: usize,
    ) -> Result<RecordBatch> {
        let rows = range.len();
        let mut cols: Vec<ArrayRef> = vec![
            float_list(ep.head_camera[range.clone()].iter(), 7),
            float_list(ep.left_wrist[range.clone()].iter(), 7),
            float_list(ep.right_wrist[range.clone()].iter(), 7),
        ];
        if let Some(g) = &ep.gripper {
            cols.push(float_list(g[range.clone()].iter(), 2));
        }
        if let Some(v) = &ep.valid {
            let rows: Vec<[f32; 2]> = v[range.clone()]
                .iter()
                .map(|m| m.map(|b| if b { 1.0 } else { 0.0 }))
                .collect();
            cols.push(float_list(rows.iter(), 2));
        }
        if self.meta.image_storage == ImageStorage::Png {
            for (view, h, w) in &layout.views {
                let src = ep.cameras.get(*view).expect("layout lists only present views");
                let mut bytes = BinaryBuilder::new();
                let mut paths = StringBuilder::new();
                for i in range.clone() {
                    // Decoded even when it is stored as-is: a damaged PNG is reported here, naming
                    // its source file and frame, instead of being copied into the new dataset.
                    let img = src.frame(i)?;
                    let encoded = match src {
                        // Already PNG: store as-is, no re-encode.
                        FrameSource::Png { frames, .. } if (img.height, img.width) == (*h, *w) => {
                            frames[i].clone()
                        }
                        _ => {
                            if (img.height, img.width) != (*h, *w) {
                                return Err(DataError::Image {
                                    path: PathBuf::from(format!("episode {episode_index}")),
                                    field: view.feature_key().into(),
                                    frame: i,
                                    message: format!(
                                        "{}×{} differs from the dataset's {w}×{h}",
                                        img.width, img.height
                                    ),
                                });
                            }
                            encode_png(&img).map_err(|message| DataError::Image {
                                path: PathBuf::from(format!("episode {episode_index}")),
                                field: view.feature_key().into(),
                                frame: i,
                                message,
                            })?
                        }
                    };
                    bytes.append_value(encoded);
                    paths.append_null();
                }
                let arr = StructArray::new(
                    image_struct_fields(),
                    vec![Arc::new(bytes.finish()) as ArrayRef, Arc::new(paths.finish())],
                    None,
                );
                cols.push(Arc::new(arr));
            }
        }
        for (k, d) in &layout.extra {
            let vals = &ep.extra[k];
            if let Some((r, row)) = vals.iter().enumerate().find(|(_, r)| r.len() != *d) {
                return Err(DataError::BadShape {
                    path: PathBuf::from(format!("episode {episode_index}")),
                    field: format!("{k} (frame {r})"),
                    expected: format!("{d} values"),
                    got: format!("{} values", row.len()),
                });
            }
            cols.push(float_list(vals[range.clone()].iter(), *d));
        }
        cols.push(Arc::new(Float32Array::from_iter_values(
            range.clone().map(|i| ep.timestamp(i) as f32),
        )));
        cols.push(Arc::new(Int64Array::from_iter_values(
            range.clone().map(|i| i as i64),
        )));
        cols.push(Arc::new(Int64Array::from(vec![episode_index as i64; rows])));
        cols.push(Arc::new(Int64Array::from_iter_values(
            range.clone().map(|i| (from + i) as i64),
        )));
        cols.push(Arc::new(Int64Array::from(vec![task_index as i64; rows])));
        RecordBatch::try_new(schema, cols).map_err(|e| DataError::parquet(self.data_path(), e))
    }

    fn write_videos(
        &self,
        ep: &Episode,
        layout: &Layout,
        episode_index: usize,
    ) -> Result<Vec<(usize, usize, f64, f64)>> {
        let (chunk, file) = (episode_index / CHUNKS_SIZE, episode_index % CHUNKS_SIZE);
        let mut out = Vec::new();
        for (view, _, _) in &layout.views {
            let src = ep.cameras.get(*view).expect("layout lists only present views");
            let path = self.root.join(format!(
                "videos/{}/chunk-{chunk:03}/file-{file:03}.mp4",
                view.feature_key()
            ));
            if let Some(dir) = path.parent() {
                mkdir(dir)?;
            }
            match src {
                // One whole file per episode at the dataset's rate (EgoDex, v2.1): copy, don't re-encode.
                FrameSource::Video(seg)
                    if seg.from_timestamp == 0.0 && crate::video::probe(&seg.path)?.frames == ep.len() =>
                {
                    std::fs::copy(&seg.path, &path).map_err(|e| DataError::io(&seg.path, e))?;
                }
                _ => crate::video::encode_mp4(&path, src, self.meta.fps)?,
            }
            let to = ep.timestamp(ep.len() - 1) + 1.0 / self.meta.fps;
            out.push((chunk, file, 0.0, to));
        }
        Ok(out)
    }

    /// Closes the data file and writes `meta/tasks.parquet`, `meta/episodes/...` and `meta/info.json`.
    pub fn finish(mut self) -> Result<WriteSummary> {
        self.close_data_file()?;
        let Some((layout, _)) = self.layout.clone() else {
            return Err(DataError::Invalid {
                what: self.root.display().to_string(),
                message: "no episode was written".into(),
            });
        };
        self.write_tasks()?;
        self.write_episodes_meta(&layout)?;
        self.write_info(&layout)?;
        Ok(WriteSummary {
            episodes: self.episodes.len(),
            frames: self.total_frames,
            data_files: self.data_files,
        })
    }

    fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<()> {
        if let Some(dir) = path.parent() {
            mkdir(dir)?;
        }
        let file = File::create(path).map_err(|e| DataError::io(path, e))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        let mut w = ArrowWriter::try_new(file, batch.schema(), Some(props))
            .map_err(|e| DataError::parquet(path, e))?;
        w.write(batch).map_err(|e| DataError::parquet(path, e))?;
        w.close().map_err(|e| DataError::parquet(path, e))?;
        Ok(())
    }

    fn write_tasks(&self) -> Result<()> {
        let path = self.root.join("meta/tasks.parquet");
        // pandas metadata makes `task` the DataFrame index, as LeRobot's own tasks.parquet has it.
        let pandas = json!({
            "index_columns": ["task"],
            "column_indexes": [],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
            ],
            "creator": {"library": "bridgevla", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.0"
        });
        let schema = Schema::new(vec![
            Field::new("task_index", DataType::Int64, false),
            Field::new("task", DataType::Utf8, false),
        ])
        .with_metadata(BTreeMap::from([("pandas".to_string(), pandas.to_string())]));
        let batch = RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(Int64Array::from_iter_values(0..self.tasks.len() as i64)),
                Arc::new(StringArray::from_iter_values(self.tasks.iter())),
            ],
        )
        .map_err(|e| DataError::parquet(&path, e))?;
        Self::write_parquet(&path, &batch)
    }

    fn write_episodes_meta(&self, layout: &Layout) -> Result<()> {
        let path = self.root.join("meta/episodes/chunk-000/file-000.parquet");
        let eps = &self.episodes;
        let i64s = |f: &dyn Fn(&EpisodeRecord) -> usize| -> ArrayRef {
            Arc::new(Int64Array::from_iter_values(eps.iter().map(|e| f(e) as i64)))
        };
        let mut fields = vec![Field::new("episode_index", DataType::Int64, false)];
        let mut cols: Vec<ArrayRef> = vec![Arc::new(Int64Array::from_iter_values(0..eps.len() as i64))];
        let item = Arc::new(Field::new("item", DataType::Utf8, true));
        fields.push(Field::new("tasks", DataType::List(item.clone()), false));
        cols.push(Arc::new(ListArray::new(
            item,
            OffsetBuffer::from_lengths(std::iter::repeat_n(1, eps.len())),
            Arc::new(StringArray::from_iter_values(eps.iter().map(|e| e.task.as_str()))),
            None,
        )));
        type Getter<'a> = &'a dyn Fn(&EpisodeRecord) -> usize;
        let int_cols: [(&str, Getter); 7] = [
            ("length", &|e| e.length),
            ("data/chunk_index", &|e| e.chunk),
            ("data/file_index", &|e| e.file),
            ("dataset_from_index", &|e| e.from),
            ("dataset_to_index", &|e| e.from + e.length),
            ("meta/episodes/chunk_index", &|_| 0),
            ("meta/episodes/file_index", &|_| 0),
        ];
        for (name, f) in int_cols {
            fields.push(Field::new(name, DataType::Int64, false));
            cols.push(i64s(f));
        }
        if self.meta.image_storage == ImageStorage::Video {
            for (vi, (view, _, _)) in layout.views.iter().enumerate() {
                let k = view.feature_key();
                for (suffix, idx) in [("chunk_index", 0), ("file_index", 1)] {
                    fields.push(Field::new(format!("videos/{k}/{suffix}"), DataType::Int64, false));
                    cols.push(Arc::new(Int64Array::from_iter_values(eps.iter().map(
                        |e| if idx == 0 { e.videos[vi].0 } else { e.videos[vi].1 } as i64,
                    ))));
                }
                for (suffix, idx) in [("from_timestamp", 0), ("to_timestamp", 1)] {
                    fields.push(Field::new(
                        format!("videos/{k}/{suffix}"),
                        DataType::Float64,
                        false,
                    ));
                    cols.push(Arc::new(Float64Array::from_iter_values(
                        eps.iter()
                            .map(|e| if idx == 0 { e.videos[vi].2 } else { e.videos[vi].3 }),
                    )));
                }
            }
        }
        let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols)
            .map_err(|e| DataError::parquet(&path, e))?;
        Self::write_parquet(&path, &batch)
    }

    fn write_info(&self, layout: &Layout) -> Result<()> {
        let mut features = BTreeMap::new();
        let vec_feature = |dim: usize, names: Value| Feature {
            dtype: "float32".into(),
            shape: json!([dim]),
            names,
            info: None,
        };
        let pose_names = json!(["x", "y", "z", "qx", "qy", "qz", "qw"]);
        for k in [keys::HEAD_POSE, keys::LEFT_POSE, keys::RIGHT_POSE] {
            features.insert(k.to_string(), vec_feature(7, pose_names.clone()));
        }
        if layout.gripper {
            features.insert(keys::GRIPPER.into(), vec_feature(2, json!(["left", "right"])));
        }
        if layout.valid {
            features.insert(keys::WRIST_VALID.into(), vec_feature(2, json!(["left", "right"])));
        }
        let video = self.meta.image_storage == ImageStorage::Video;
        for (v, h, w) in &layout.views {
            let info = video.then(|| {
                json!({
                    "video.height": h, "video.width": w, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": false, "video.fps": self.meta.fps, "video.channels": 3, "has_audio": false
                })
            });
            features.insert(
                v.feature_key().to_string(),
                Feature {
                    dtype: if video { "video" } else { "image" }.into(),
                    shape: json!([h, w, 3]),
                    names: json!(["height", "width", "channel"]),
                    info,
                },
            );
        }
        for (k, d) in &layout.extra {
            features.insert(k.clone(), vec_feature(*d, Value::Null));
        }
        features.insert(
            "timestamp".into(),
            Feature {
                dtype: "float32".into(),
                shape: json!([1]),
                names: Value::Null,
                info: None,
            },
        );
        for k in ["frame_index", "episode_index", "index", "task_index"] {
            features.insert(
                k.into(),
                Feature {
                    dtype: "int64".into(),
                    shape: json!([1]),
                    names: Value::Null,
                    info: None,
                },
            );
        }
        let mut other = serde_json::Map::new();
        other.insert("data_files_size_in_mb".into(), json!(self.meta.data_file_size_mb));
        other.insert("video_files_size_in_mb".into(), json!(500));
        let info = InfoJson {
            codebase_version: "v3.0".into(),
            robot_type: self.meta.robot_type.clone(),
            total_episodes: self.episodes.len(),
            total_frames: self.total_frames,
            total_tasks: self.tasks.len(),
            chunks_size: CHUNKS_SIZE,
            fps: self.meta.fps,
            splits: [("train".to_string(), format!("0:{}", self.episodes.len()))].into(),
            data_path: "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet".into(),
            video_path: video
                .then(|| "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4".into()),
            features,
            bridgevla: Some(BridgevlaMeta {
                source_kind: self.meta.source_kind,
                head_intrinsics: self.meta.head_intrinsics,
            }),
            other,
        };
        info.write(&self.root)
    }
}
