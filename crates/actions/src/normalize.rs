//! Normalization of action components with pooled statistics, and its inverse (SPEC §3).
//!
//! - quantile (default): `y = 2·(x − q01)/(q99 − q01 + 1e-6) − 1`, inverse `x = (y + 1)/2·(q99 − q01 + 1e-6) + q01`;
//! - z-score: `y = (x − μ)/(σ + 1e-6)`;
//! - no clipping; a dimension with `q99 − q01 < 1e-6` (z-score: `σ < 1e-6`) passes through unchanged;
//! - `gripper` always maps {0, 1} to {−1, 1} (`y = 2x − 1`), whatever its statistics;
//! - a component without statistics passes through unchanged (the switched-off step).
//!
//! `norm_stats.json` = `{"norm_stats": {"wrist3d": {"mean", "std", "q01", "q99"}, ...}}`, openpi's layout.
//! Each component may also hold `"per_step"`: the same four statistics per horizon step (`k` arrays of
//! `dim` values). The file's `"normalization"` says which set a checkpoint uses: `"pooled"` (the default,
//! one set over every step) or `"per_step"` (step i of a chunk by step i's set; there a dimension that
//! never varies at a step, such as the idle arm of a one-armed task, normalizes to 0 and comes back as its
//! constant, instead of passing through in metres, where the model's error would become drift). "Never
//! varies" there means a q01..q99 span under [`HOLD_SPAN`] (0.1 mm or 0.1 mrad): the simulated idle arm's
//! roll and pitch jitter by 2–13 µrad, and scaled up to [−1, 1] that jitter made a 5 mrad correction a target
//! of ±1,000. Chunk steps are cumulative,
//! so pooled quantiles are set by the last steps and the first, executed ones get a small share of the
//! range; per-step statistics give every step the whole range.
//!
//! ```
//! use bridgevla_actions::{Component, NormMode, NormStats, NormStatsFile, Normalizer};
//! let mut file = NormStatsFile::default();
//! file.insert(Component::Wrist3d, NormStats {
//!     mean: vec![0.0; 6], std: vec![1.0; 6], q01: vec![-1.0, 0.0, 0.0, 0.0, 0.0, 0.0], q99: vec![3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
//!     per_step: None,
//! });
//! let n = Normalizer::new(file, NormMode::Quantile);
//! let mut x = vec![1.0, 5.0, 0.0, 0.0, 0.0, 0.0];
//! n.normalize(Component::Wrist3d, &mut x)?;
//! assert!((x[0] - 0.0).abs() < 1e-6); // the middle of [q01, q99]
//! assert_eq!(x[1], 5.0); // q99 − q01 = 0: passes through
//! let mut g = vec![0.0, 1.0];
//! n.normalize(Component::Gripper, &mut g)?;
//! assert_eq!(g, vec![-1.0, 1.0]);
//! # Ok::<(), bridgevla_actions::ActionError>(())
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::component::Component;
use crate::error::{ActionError, Result};

const EPS: f64 = 1e-6;

/// Per-step statistics hold a dimension at its constant when its q01..q99 span at that step is below this
/// (metres or radians). It sits far from both sides of the simulated data: the idle arm's jitter spans at most
/// 1.3e-5, the smallest moving dimension 0.02.
pub const HOLD_SPAN: f64 = 1e-4;

/// Statistics of one component, one entry per dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub q01: Vec<f64>,
    pub q99: Vec<f64>,
    /// The same statistics for each horizon step, for `"normalization": "per_step"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub per_step: Option<StepStats>,
}

/// Per-step statistics: `k` rows of `dim` values each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    pub mean: Vec<Vec<f64>>,
    pub std: Vec<Vec<f64>>,
    pub q01: Vec<Vec<f64>>,
    pub q99: Vec<Vec<f64>>,
}

impl StepStats {
    pub fn horizon(&self) -> usize {
        self.mean.len()
    }

    /// Step i's statistics as one pooled set.
    fn step(&self, i: usize) -> NormStats {
        NormStats {
            mean: self.mean[i].clone(),
            std: self.std[i].clone(),
            q01: self.q01[i].clone(),
            q99: self.q99[i].clone(),
            per_step: None,
        }
    }
}

impl NormStats {
    fn dim(&self) -> usize {
        self.mean.len()
    }

    fn check(&self, name: &str) -> Result<()> {
        let d = self.dim();
        let lens = [self.std.len(), self.q01.len(), self.q99.len()];
        if lens.iter().any(|&l| l != d) {
            return Err(ActionError::Stats(format!(
                "{name}: mean, std, q01, q99 have lengths {d}, {}, {}, {}",
                lens[0], lens[1], lens[2]
            )));
        }
        let all = self
            .mean
            .iter()
            .chain(&self.std)
            .chain(&self.q01)
            .chain(&self.q99);
        if all.clone().any(|v| !v.is_finite()) {
            return Err(ActionError::Stats(format!("{name}: non-finite statistic")));
        }
        if let Some(steps) = &self.per_step {
            let k = steps.horizon();
            let rows = [steps.std.len(), steps.q01.len(), steps.q99.len()];
            if rows.iter().any(|&r| r != k) {
                return Err(ActionError::Stats(format!(
                    "{name}.per_step: mean, std, q01, q99 have {k}, {}, {}, {} steps",
                    rows[0], rows[1], rows[2]
                )));
            }
            for i in 0..k {
                let step = steps.step(i);
                if step.dim() != d {
                    return Err(ActionError::Stats(format!(
                        "{name}.per_step[{i}]: {} dimensions, expected {d}",
                        step.dim()
                    )));
                }
                step.check(&format!("{name}.per_step[{i}]"))?;
            }
        }
        Ok(())
    }
}

/// Which statistics normalize a chunk: one set for every step, or one set per horizon step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalization {
    #[default]
    Pooled,
    PerStep,
}

impl Normalization {
    fn is_pooled(&self) -> bool {
        *self == Normalization::Pooled
    }
}

impl std::str::FromStr for Normalization {
    type Err = ActionError;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "pooled" => Ok(Normalization::Pooled),
            "per_step" => Ok(Normalization::PerStep),
            _ => Err(ActionError::Stats(format!(
                "unknown normalization `{s}` (expected `pooled` or `per_step`)"
            ))),
        }
    }
}

/// The content of `norm_stats.json`. Keys other than the three components (openpi's `state`, `actions`)
/// are kept as they are.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NormStatsFile {
    pub norm_stats: BTreeMap<String, NormStats>,
    /// Which of the statistics the chunks are normalized with (written into every checkpoint).
    #[serde(default, skip_serializing_if = "Normalization::is_pooled")]
    pub normalization: Normalization,
}

impl NormStatsFile {
    pub fn get(&self, c: Component) -> Option<&NormStats> {
        self.norm_stats.get(c.name())
    }

    pub fn insert(&mut self, c: Component, stats: NormStats) {
        self.norm_stats.insert(c.name().to_string(), stats);
    }

    /// Checks every component entry's dimension against the component, and that per-step statistics
    /// exist for every component when the file asks for them.
    pub fn validate(&self) -> Result<()> {
        for (name, stats) in &self.norm_stats {
            stats.check(name)?;
            if let Ok(c) = name.parse::<Component>() {
                if stats.dim() != c.dim() {
                    return Err(ActionError::Stats(format!(
                        "{name}: {} dimensions, expected {}",
                        stats.dim(),
                        c.dim()
                    )));
                }
                if self.normalization == Normalization::PerStep && stats.per_step.is_none() {
                    return Err(ActionError::Stats(format!(
                        "{name}: \"normalization\" is \"per_step\" but there are no per-step statistics"
                    )));
                }
            }
        }
        Ok(())
    }

    /// The fewest steps any component's per-step statistics cover, when the file normalizes per step:
    /// chunks longer than that cannot be normalized.
    pub fn per_step_horizon(&self) -> Option<usize> {
        if self.normalization != Normalization::PerStep {
            return None;
        }
        self.norm_stats
            .values()
            .filter_map(|s| s.per_step.as_ref().map(StepStats::horizon))
            .min()
    }

    /// The same statistics, to be used as `normalization` says (checked: per-step needs per-step sets).
    pub fn with_normalization(mut self, normalization: Normalization) -> Result<Self> {
        self.normalization = normalization;
        self.validate()?;
        Ok(self)
    }

    pub fn from_json(text: &str) -> Result<Self> {
        let file: NormStatsFile =
            serde_json::from_str(text).map_err(|e| ActionError::Stats(format!("invalid JSON: {e}")))?;
        file.validate()?;
        Ok(file)
    }

    pub fn to_json(&self) -> String {
        // Serializing plain maps of finite floats cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    pub fn load(path: &Path) -> Result<Self> {
        let err = |message: String| ActionError::StatsFile {
            path: path.display().to_string(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        Self::from_json(&text).map_err(|e| err(e.to_string()))
    }

    /// `dir/norm_stats.json` when a checkpoint has one, else no statistics (actions pass through).
    pub fn load_from_dir(dir: &Path) -> Result<Self> {
        let path = dir.join("norm_stats.json");
        if path.exists() {
            Self::load(&path)
        } else {
            Ok(Self::default())
        }
    }

    /// Writes atomically (temporary file, then rename) so a crash never leaves half a file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let err = |message: String| ActionError::StatsFile {
            path: path.display().to_string(),
            message,
        };
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, self.to_json()).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }
}

/// Which transform maps actions into the model's range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormMode {
    #[default]
    Quantile,
    Zscore,
}

/// Normalizes and unnormalizes chunks (k×dim, row-major, in place).
#[derive(Debug, Clone, PartialEq)]
pub struct Normalizer {
    stats: NormStatsFile,
    mode: NormMode,
}

/// Per-dimension map that the rules reduce to: affine `y = (x − offset)·scale − shift`, or a constant of
/// the data (per-step statistics of a dimension that never varies at that step): `y = 0`, and back to the
/// constant whatever the model says, so what never moves in the data cannot drift.
#[derive(Clone, Copy)]
enum Map {
    Affine { offset: f64, scale: f64, shift: f64 },
    Constant(f64),
}

impl Map {
    const IDENTITY: Map = Map::Affine {
        offset: 0.0,
        scale: 1.0,
        shift: 0.0,
    };

    fn forward(self, x: f64) -> f64 {
        match self {
            Map::Affine { offset, scale, shift } => (x - offset) * scale - shift,
            Map::Constant(_) => 0.0,
        }
    }

    fn inverse(self, y: f64) -> f64 {
        match self {
            Map::Affine { offset, scale, shift } => (y + shift) / scale + offset,
            Map::Constant(c) => c,
        }
    }
}

impl Normalizer {
    pub fn new(stats: NormStatsFile, mode: NormMode) -> Self {
        Normalizer { stats, mode }
    }

    pub fn stats(&self) -> &NormStatsFile {
        &self.stats
    }

    pub fn mode(&self) -> NormMode {
        self.mode
    }

    /// The maps of a chunk of `horizon` steps, step-major (`horizon × dim`); `None` where the values
    /// pass through. Per-step statistics of k steps also map a shorter chunk, as the first steps of a
    /// chunk (a real-time-chunking remainder becomes the new chunk's first steps).
    fn chunk_maps(&self, c: Component, horizon: usize) -> Result<Option<Vec<Map>>> {
        if c == Component::Gripper {
            let gripper = Map::Affine {
                offset: 0.0,
                scale: 2.0,
                shift: 1.0,
            };
            return Ok(Some(vec![gripper; horizon * c.dim()]));
        }
        let Some(s) = self.stats.get(c) else {
            return Ok(None);
        };
        if s.dim() != c.dim() {
            return Err(ActionError::Stats(format!(
                "{c}: {} dimensions, expected {}",
                s.dim(),
                c.dim()
            )));
        }
        match (self.stats.normalization, &s.per_step) {
            (Normalization::Pooled, _) => Ok(Some(self.maps(s, false).repeat(horizon))),
            (Normalization::PerStep, Some(steps)) if horizon <= steps.horizon() => Ok(Some(
                (0..horizon)
                    .flat_map(|i| self.maps(&steps.step(i), true))
                    .collect(),
            )),
            (Normalization::PerStep, steps) => Err(ActionError::ShapeMismatch {
                op: format!("normalize {c} per step"),
                expected: format!("per-step statistics of at least {horizon} steps"),
                got: steps
                    .as_ref()
                    .map_or("none".into(), |s| format!("{} steps", s.horizon())),
            }),
        }
    }

    /// One set's per-dimension maps under this normalizer's mode. A degenerate dimension passes through
    /// (SPEC §3) for pooled statistics; per-step ones hold a dimension that spans less than [`HOLD_SPAN`] (and
    /// under z-score one whose σ is below 1e-6) at its constant.
    fn maps(&self, s: &NormStats, hold_constants: bool) -> Vec<Map> {
        (0..s.dim())
            .map(|d| {
                let span = s.q99[d] - s.q01[d];
                let (degenerate, constant) = match self.mode {
                    NormMode::Quantile => (span < EPS, 0.5 * (s.q01[d] + s.q99[d])),
                    NormMode::Zscore => (s.std[d] < EPS, s.mean[d]),
                };
                match self.mode {
                    _ if hold_constants && (degenerate || span < HOLD_SPAN) => Map::Constant(constant),
                    _ if degenerate => Map::IDENTITY,
                    NormMode::Quantile => Map::Affine {
                        offset: s.q01[d],
                        scale: 2.0 / (span + EPS),
                        shift: 1.0,
                    },
                    NormMode::Zscore => Map::Affine {
                        offset: s.mean[d],
                        scale: 1.0 / (s.std[d] + EPS),
                        shift: 0.0,
                    },
                }
            })
            .collect()
    }

    fn check_len(c: Component, values: &[f64]) -> Result<()> {
        if !values.len().is_multiple_of(c.dim()) {
            return Err(ActionError::ShapeMismatch {
                op: format!("normalize {c}"),
                expected: format!("k×{} values", c.dim()),
                got: format!("{} values", values.len()),
            });
        }
        Ok(())
    }

    /// Normalizes a chunk of `values.len() / dim` steps in place.
    pub fn normalize(&self, c: Component, values: &mut [f64]) -> Result<()> {
        Self::check_len(c, values)?;
        if let Some(maps) = self.chunk_maps(c, values.len() / c.dim())? {
            for (x, m) in values.iter_mut().zip(&maps) {
                *x = m.forward(*x);
            }
        }
        Ok(())
    }

    pub fn unnormalize(&self, c: Component, values: &mut [f64]) -> Result<()> {
        Self::check_len(c, values)?;
        if let Some(maps) = self.chunk_maps(c, values.len() / c.dim())? {
            for (y, m) in values.iter_mut().zip(&maps) {
                *y = m.inverse(*y);
            }
        }
        Ok(())
    }
}
