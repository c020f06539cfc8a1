//! # bridgevla-data
//!
//! Episodes and datasets: EgoDex, LeRobot and vision-language readers and writers, converters,
//! pooled statistics and the training loader. Everything here produces plain buffers (no tensors);
//! actions are computed from poses at load time with `bridgevla-actions` (SPEC §7).
//!
//! Brief overview:
//! - [`episode::Episode`] — one episode in memory: head-camera and wrist poses (`xyz + quat xyzw`),
//!   gripper, validity, lazily decoded camera streams, intrinsics, instruction, fps, source kind.
//! - [`lerobot`] — LeRobot v2.1 / v3.0 reader ([`lerobot::LeRobotDataset`]), robot mapping files
//!   ([`lerobot::RobotMapping`]), and the v3.0 writer ([`lerobot::LeRobotWriter`]) for the
//!   project's episode schema (PNG-in-parquet or mp4 images).
//! - [`egodex`] — EgoDex `.hdf5` + `.mp4`; [`capture`] — headset captures (CSV / JSON lines);
//!   [`vl`] — LLaVA-style conversation JSON for co-training.
//! - [`source::DatasetSource`] — one interface over all of them; [`chunks`] — episodes to action
//!   chunks through `bridgevla-actions`; [`convert`] and [`stats`] — the `convert` and `stats`
//!   commands; [`recipe`] — the `[[data]]` entries of a recipe.
//! - [`loader::Loader`] — the weighted, deterministic, sharded, prefetching training loader.
//! - [`image`] — RGB buffers, PNG, and the letterbox shared with the server; [`video`] — FFmpeg.
//!
//! Writing episodes (the simulator does this):
//!
//! ```no_run
//! use bridgevla_data::episode::{Episode, SourceKind};
//! use bridgevla_data::lerobot::{DatasetMeta, LeRobotWriter};
//! let mut w = LeRobotWriter::create("out/robot", &DatasetMeta::new(SourceKind::Robot, 15.0))?;
//! let mut ep = Episode::new(SourceKind::Robot, 15.0, "put the cube into the bowl");
//! let id = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
//! ep.push_frame(id, id, id);
//! w.write_episode(&ep)?;
//! w.finish()?;
//! # Ok::<(), bridgevla_data::DataError>(())
//! ```

pub mod augment;
pub mod capture;
pub mod chunks;
pub mod convert;
pub mod egodex;
pub mod episode;
pub mod error;
pub mod image;
pub mod lerobot;
pub mod loader;
pub mod recipe;
pub mod source;
pub mod stats;
pub mod video;
pub mod vl;

pub use episode::{Episode, FrameSource, Intrinsics, PoseRow, SourceKind, View};
pub use error::{DataError, Result};
