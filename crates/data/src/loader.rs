//! The training loader: a weighted mixture of datasets streamed as batches of [`Sample`]s.
//!
//! Per sample: three views letterboxed to `image_size` (`3 × image_size² × 3` u8; black where a
//! view is missing or the dataset's wrist views are blank), the instruction, and the action chunk
//! (`wrist3d` k×6, `eef6d` k×12, `gripper` k×2 as f64, `is_pad` k) of the components the dataset
//! supervises ∩ the stage's set, optionally normalized.
//!
//! Determinism: sample `g` of the run (global id, `g = step·B·world + rank·B + j`) is drawn with a
//! counter-based hash of `(seed, g)`: first the dataset by weight, then a step uniformly over the
//! dataset's steps at `action_hz` (so episodes weigh by length). The stream is therefore the same
//! for any number of worker threads, and ranks draw disjoint ids. Nothing is loaded whole: a sample
//! reads its episode's poses (cached) and only its own frames.
//!
//! Bad input is reported once per error (see [`Loader::skipped`]) and the draw moves on: an episode
//! that does not load is never drawn again, a bad frame fails only the draws that need it. Either
//! way the stream stays a function of the seed and the data alone.

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use bridgevla_actions::{
    ActionChunk, Component, ComponentSet, HandToGripper, HumanActions, Normalizer, PoseTrack, STATE_DIM,
    WristViews, extract_chunk, resample, robot_state,
};

use crate::augment::Augment;
use crate::chunks::{components_for, pose_track};
use crate::episode::{Episode, SourceKind, View};
use crate::error::{DataError, Result};
use crate::image::{RgbImage, letterbox};
use crate::recipe::DataEntry;
use crate::source::DatasetSource;
use crate::stats::open_entry;

/// Loader settings.
#[derive(Debug, Clone)]
pub struct LoaderConfig {
    pub action_hz: f64,
    pub horizon: usize,
    /// Side of the letterboxed square views (`sim-s` 112, `bridge-4b` 224).
    pub image_size: usize,
    /// Samples per batch on this rank.
    pub batch_size: usize,
    pub seed: u64,
    pub rank: usize,
    pub world_size: usize,
    /// Worker threads (SPEC §10: one on CPU).
    pub workers: usize,
    /// Batches each worker may prepare ahead.
    pub prefetch: usize,
    /// The stage's supervised components (intersected with each dataset's).
    pub stage_components: ComponentSet,
    /// Skip image decoding entirely (statistics, action-only benchmarks).
    pub images: bool,
    /// Episodes whose poses stay cached.
    pub cache_episodes: usize,
    /// Bridging (the paper) or the 6-DoF human baseline (Table 3): a configuration switch.
    pub human_actions: HumanActions,
    /// The fixed hand-to-gripper rotation per side applied to human wrists under `SixDof`.
    pub hand_to_gripper: HandToGripper,
    /// A control for learning tests: each sample's chunk comes from another, independent draw, so views
    /// and actions no longer belong together and nothing about them can be learned but the marginal.
    pub shuffle_targets: bool,
    /// Image augmentation of every real view (default: none).
    pub augment: Augment,
}

impl LoaderConfig {
    /// Defaults for a preset's image size and horizon: 15 Hz, one worker, 4 batches ahead.
    pub fn new(image_size: usize, horizon: usize, batch_size: usize) -> Self {
        LoaderConfig {
            action_hz: 15.0,
            horizon,
            image_size,
            batch_size,
            seed: 0,
            rank: 0,
            world_size: 1,
            workers: 1,
            prefetch: 4,
            stage_components: ComponentSet::ALL,
            images: true,
            cache_episodes: 256,
            human_actions: HumanActions::Bridging,
            hand_to_gripper: HandToGripper::default(),
            shuffle_targets: false,
            augment: Augment::default(),
        }
    }
}

/// One training sample.
#[derive(Debug, Clone)]
pub struct Sample {
    pub global_id: u64,
    pub dataset: usize,
    pub episode: usize,
    /// Step index at `action_hz` inside the episode.
    pub step: usize,
    pub source_kind: SourceKind,
    pub instruction: String,
    /// Head, left wrist, right wrist, letterboxed; black where absent or blank.
    pub images: Vec<RgbImage>,
    /// Whether each view holds a real image.
    pub image_present: [bool; 3],
    pub chunk: ActionChunk,
    /// The robot's proprioceptive state at the step ([`robot_state`]); `None` for human data, whose wrist
    /// poses are not in a robot's base frame.
    pub state: Option<[f32; STATE_DIM]>,
}

/// A batch of samples.
#[derive(Debug, Clone)]
pub struct Batch {
    pub step: u64,
    pub samples: Vec<Sample>,
}

/// An episode the loader left out (`error` names the file, and the frame where one frame was bad).
#[derive(Debug, Clone)]
pub struct SkippedEpisode {
    pub dataset: PathBuf,
    pub episode: usize,
    pub error: String,
}

struct Entry {
    source: DatasetSource,
    entry: DataEntry,
    /// Cumulative step counts per episode (estimated from metadata for LeRobot).
    cum_steps: Vec<u64>,
}

struct CachedEpisode {
    ep: Episode,
    track: PoseTrack,
    source_frame: Vec<usize>,
}

struct Shared {
    entries: Vec<Entry>,
    weights: Vec<f64>,
    cfg: LoaderConfig,
    normalizer: Option<Normalizer>,
    cache: Mutex<HashMap<(usize, usize), Arc<CachedEpisode>>>,
    bad: Mutex<HashSet<(usize, usize)>>,
    skipped: Mutex<Vec<SkippedEpisode>>,
}

/// SplitMix64: a counter-based generator; `mix(seed, a, b)` is a uniform 64-bit value.
fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut z = seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xD1B5_4A32_D192_ED03);
    for _ in 0..2 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

fn unit(x: u64) -> f64 {
    (x >> 11) as f64 / (1u64 << 53) as f64
}

impl Shared {
    /// Opens every entry's dataset and estimates its steps at `action_hz` from metadata.
    fn open(entries: &[DataEntry], cfg: &LoaderConfig, normalizer: Option<Normalizer>) -> Result<Self> {
        let mut opened = Vec::new();
        for entry in entries {
            let source = open_entry(entry)?;
            let mut cum = Vec::with_capacity(source.len());
            let mut acc = 0u64;
            for i in 0..source.len() {
                // An unreadable size counts as empty: the episode is never drawn (and reading
                // it would fail anyway).
                let frames = source.episode_len_hint(i).unwrap_or(0);
                let steps = if frames == 0 {
                    0
                } else {
                    ((frames - 1) as f64 / source.fps() * cfg.action_hz).floor() as u64 + 1
                };
                acc += steps;
                cum.push(acc);
            }
            opened.push(Entry {
                source,
                entry: entry.clone(),
                cum_steps: cum,
            });
        }
        let weights = entries.iter().map(|e| e.weight.max(0.0)).collect();
        Ok(Shared {
            entries: opened,
            weights,
            cfg: cfg.clone(),
            normalizer,
            cache: Mutex::default(),
            bad: Mutex::default(),
            skipped: Mutex::default(),
        })
    }

    fn episode(&self, d: usize, e: usize) -> Result<Arc<CachedEpisode>> {
        if let Some(c) = self.cache.lock().ok().and_then(|c| c.get(&(d, e)).cloned()) {
            return Ok(c);
        }
        let entry = &self.entries[d];
        let path = entry.source.episode_path(e);
        // EgoDex frames come from the episode's own video source; LeRobot frames are read by row.
        let with_images = self.cfg.images && matches!(entry.source, DatasetSource::EgoDex { .. });
        let mut ep = entry.source.read_episode(e, with_images)?;
        if let Some(k) = entry.entry.source_kind {
            ep.source_kind = k;
        }
        let mut track = pose_track(&ep, &path)?;
        if ep.source_kind.is_human() && self.cfg.human_actions == HumanActions::SixDof {
            track = self.cfg.hand_to_gripper.apply(track);
        }
        let r = resample(&track, &ep.all_timestamps(), self.cfg.action_hz).map_err(|source| {
            DataError::Action {
                path: path.clone(),
                source,
            }
        })?;
        let c = Arc::new(CachedEpisode {
            ep,
            track: r.track,
            source_frame: r.source_frame,
        });
        if let Ok(mut cache) = self.cache.lock() {
            if cache.len() >= self.cfg.cache_episodes {
                // Drop an arbitrary entry: access is uniform at random, so LRU would buy little.
                if let Some(k) = cache.keys().next().copied() {
                    cache.remove(&k);
                }
            }
            cache.insert((d, e), c.clone());
        }
        Ok(c)
    }

    /// Leaves episode `e` of dataset `d` out of every later draw, and reports it.
    fn mark_bad(&self, d: usize, e: usize, err: &DataError) {
        let fresh = self.bad.lock().map(|mut b| b.insert((d, e))).unwrap_or(false);
        if fresh {
            self.note_skip(d, e, err);
        }
    }

    /// Reports a draw left out of episode `e` of dataset `d`, once per distinct error (a bad frame is
    /// named once however often it is drawn).
    fn note_skip(&self, d: usize, e: usize, err: &DataError) {
        let dataset = &self.entries[d].entry.path;
        let error = err.to_string();
        if let Ok(mut s) = self.skipped.lock()
            && !s
                .iter()
                .any(|k| k.episode == e && &k.dataset == dataset && k.error == error)
        {
            s.push(SkippedEpisode {
                dataset: dataset.clone(),
                episode: e,
                error,
            });
        }
    }

    fn is_bad(&self, d: usize, e: usize) -> bool {
        self.bad.lock().map(|b| b.contains(&(d, e))).unwrap_or(false)
    }

    /// Global sample `g` (with another draw's chunk under `shuffle_targets`).
    fn sample(&self, g: u64) -> Result<Sample> {
        let mut s = self.draw(g)?;
        if self.cfg.shuffle_targets {
            // Ids past 2^63 are never drawn for real samples.
            s.chunk = self.draw(g | 1 << 63)?.chunk;
        }
        Ok(s)
    }

    /// Draws and assembles global sample `g`; retries with fresh draws past bad or padded picks.
    fn draw(&self, g: u64) -> Result<Sample> {
        // Why the latest failed draw failed, for the error when every draw does.
        let mut last = String::new();
        for attempt in 0..64u64 {
            let r = mix(self.cfg.seed, g, attempt);
            let total: f64 = self.weights.iter().sum();
            let mut u = unit(r) * total;
            let mut d = self.weights.len() - 1;
            for (i, w) in self.weights.iter().enumerate() {
                if u < *w {
                    d = i;
                    break;
                }
                u -= w;
            }
            let cum = &self.entries[d].cum_steps;
            let Some(&n) = cum.last() else { continue };
            if n == 0 {
                continue;
            }
            let s = mix(self.cfg.seed ^ 0x5A5A, g, attempt) % n;
            let e = cum.partition_point(|&c| c <= s);
            if self.is_bad(d, e) {
                continue;
            }
            let step = (s - if e == 0 { 0 } else { cum[e - 1] }) as usize;
            // An episode that does not load fails every draw of it, so leaving it out of later draws
            // changes nothing. A bad frame fails only the draws that need it: those draw again and
            // the rest of the episode stays, so which samples a run gets never depends on which
            // worker hit the bad frame first.
            if let Err(err) = self.episode(d, e) {
                self.mark_bad(d, e, &err);
                last = err.to_string();
                continue;
            }
            match self.assemble(g, d, e, step) {
                Ok(Some(sample)) => return Ok(sample),
                Ok(None) => continue,
                Err(err) => {
                    self.note_skip(d, e, &err);
                    last = err.to_string();
                }
            }
        }
        let why = if last.is_empty() {
            String::new()
        } else {
            format!("; the last one failed with: {last}")
        };
        Err(DataError::Invalid {
            what: format!("sample {g}"),
            message: format!("64 draws found no valid sample{why}"),
        })
    }

    fn assemble(&self, g: u64, d: usize, e: usize, step: usize) -> Result<Option<Sample>> {
        let c = self.episode(d, e)?;
        let cfg = &self.cfg;
        // Metadata step counts are estimates: clamp to the episode's real resampled length.
        let t = step.min(c.track.len() - 1);
        let entry = &self.entries[d];
        let path = entry.source.episode_path(e);
        let act = |source| DataError::Action {
            path: path.clone(),
            source,
        };
        let set = entry
            .entry
            .supervise
            .unwrap_or_else(|| components_for(&c.ep, cfg.human_actions))
            .intersect(cfg.stage_components);
        let set = if c.ep.gripper.is_none() {
            set.without(Component::Gripper)
        } else {
            set
        };
        let mut chunk = extract_chunk(&c.track, t, cfg.horizon, set).map_err(act)?;
        if chunk.is_pad.iter().all(|p| *p) {
            return Ok(None);
        }
        if let Some(norm) = &self.normalizer {
            for comp in Component::ALL {
                if let Some(v) = chunk.get_mut(comp) {
                    norm.normalize(comp, v).map_err(act)?;
                }
            }
        }
        let kind = c.ep.source_kind;
        let wrist_views = entry
            .entry
            .wrist_views
            .unwrap_or(kind.supervision(Default::default()).wrist_views);
        let mut images = Vec::with_capacity(3);
        let mut present = [false; 3];
        for (vi, view) in View::ALL.into_iter().enumerate() {
            let blank = view != View::Head && wrist_views == WristViews::Blank;
            let img = if cfg.images && !blank {
                let frame = c.source_frame[t];
                entry
                    .source
                    .read_frames(e, &c.ep, view, &[frame])?
                    .and_then(|mut v| v.pop())
            } else {
                None
            };
            match img {
                Some(img) => {
                    present[vi] = true;
                    let mut img = letterbox(&img, cfg.image_size);
                    cfg.augment.apply(&mut img, mix(cfg.seed ^ 0xA06E, g, vi as u64));
                    images.push(img);
                }
                None => images.push(RgbImage::black(cfg.image_size, cfg.image_size)),
            }
        }
        let state = match (kind, c.track.gripper()) {
            (SourceKind::Robot, Some(grip)) => {
                Some(robot_state(&c.track.left()[t], &c.track.right()[t], grip[t]))
            }
            _ => None,
        };
        Ok(Some(Sample {
            state,
            global_id: g,
            dataset: d,
            episode: e,
            step: t,
            source_kind: kind,
            instruction: c.ep.instruction.clone(),
            images,
            image_present: present,
            chunk,
        }))
    }

    fn batch(&self, step: u64) -> Result<Batch> {
        let b = self.cfg.batch_size as u64;
        let base = step * b * self.cfg.world_size as u64 + self.cfg.rank as u64 * b;
        let samples = (0..b).map(|j| self.sample(base + j)).collect::<Result<_>>()?;
        Ok(Batch { step, samples })
    }
}

/// Samples at chosen places, in the calling thread: the loader's assembly (views, chunk, supervision) for
/// dataset `d`, episode `e`, step `t`, for open-loop evaluation on recorded episodes.
pub struct SampleReader {
    shared: Shared,
}

impl SampleReader {
    pub fn new(entries: &[DataEntry], cfg: LoaderConfig, normalizer: Option<Normalizer>) -> Result<Self> {
        Ok(SampleReader {
            shared: Shared::open(entries, &cfg, normalizer)?,
        })
    }

    /// Episodes of dataset `d`.
    pub fn episodes(&self, d: usize) -> usize {
        self.shared.entries.get(d).map_or(0, |e| e.source.len())
    }

    /// Steps at `action_hz` of episode `e` of dataset `d` (read from the episode, not estimated).
    pub fn steps(&self, d: usize, e: usize) -> Result<usize> {
        self.check(d, e)?;
        Ok(self.shared.episode(d, e)?.track.len())
    }

    /// The sample of step `t`, or `None` when every step of its chunk is padded.
    pub fn sample_at(&self, d: usize, e: usize, t: usize) -> Result<Option<Sample>> {
        self.check(d, e)?;
        self.shared.assemble(0, d, e, t)
    }

    fn check(&self, d: usize, e: usize) -> Result<()> {
        if e < self.episodes(d) {
            return Ok(());
        }
        Err(DataError::Invalid {
            what: format!("dataset {d}"),
            message: format!("no episode {e} (it has {})", self.episodes(d)),
        })
    }
}

/// A running loader: worker threads fill bounded queues; [`Loader::next_batch`] takes them in order.
pub struct Loader {
    shared: Arc<Shared>,
    queues: Vec<Receiver<Result<Batch>>>,
    workers: Vec<JoinHandle<()>>,
    next: u64,
    start: u64,
    stop: Arc<std::sync::atomic::AtomicBool>,
}

impl Loader {
    /// Opens every entry's dataset and starts the workers at batch `start_step` (resume).
    pub fn new(
        entries: &[DataEntry],
        cfg: LoaderConfig,
        normalizer: Option<Normalizer>,
        start_step: u64,
    ) -> Result<Self> {
        if entries.is_empty() || cfg.batch_size == 0 || cfg.world_size == 0 || cfg.rank >= cfg.world_size {
            return Err(DataError::Invalid {
                what: "loader".into(),
                message: format!(
                    "needs entries, batch_size > 0 and rank < world_size (got {} entries, batch {}, rank {}/{})",
                    entries.len(),
                    cfg.batch_size,
                    cfg.rank,
                    cfg.world_size
                ),
            });
        }
        let shared = Arc::new(Shared::open(entries, &cfg, normalizer)?);
        let workers_n = cfg.workers.max(1);
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let mut queues = Vec::new();
        let mut workers = Vec::new();
        for w in 0..workers_n {
            let (tx, rx): (SyncSender<Result<Batch>>, _) = sync_channel(cfg.prefetch.max(1));
            let sh = shared.clone();
            let stop = stop.clone();
            let handle = std::thread::Builder::new()
                .name(format!("bridgevla-loader-{w}"))
                .spawn(move || {
                    let mut step = start_step + w as u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        if tx.send(sh.batch(step)).is_err() {
                            break;
                        }
                        step += workers_n as u64;
                    }
                })
                .map_err(|e| DataError::Invalid {
                    what: "loader".into(),
                    message: format!("spawning a worker: {e}"),
                })?;
            queues.push(rx);
            workers.push(handle);
        }
        Ok(Loader {
            shared,
            queues,
            workers,
            next: start_step,
            start: start_step,
            stop,
        })
    }

    /// The next batch, in step order.
    pub fn next_batch(&mut self) -> Result<Batch> {
        let w = ((self.next - self.start) % self.queues.len() as u64) as usize;
        self.next += 1;
        self.queues[w].recv().map_err(|_| DataError::Invalid {
            what: "loader".into(),
            message: "a worker stopped".into(),
        })?
    }

    /// Episodes left out so far, with the error that caused it.
    pub fn skipped(&self) -> Vec<SkippedEpisode> {
        self.shared.skipped.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Total steps at `action_hz` per dataset (for reporting).
    pub fn steps_per_dataset(&self) -> Vec<u64> {
        self.shared
            .entries
            .iter()
            .map(|e| e.cum_steps.last().copied().unwrap_or(0))
            .collect()
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        // Unblock workers waiting on full queues, then join them.
        self.queues.clear();
        for h in self.workers.drain(..) {
            let _ = h.join();
        }
    }
}
