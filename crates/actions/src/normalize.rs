//! Normalization of action components with pooled statistics, and its inverse (SPEC §3).
//!
//! - quantile (default): `y = 2·(x − q01)/(q99 − q01 + 1e-6) − 1`, inverse `x = (y + 1)/2·(q99 − q01 + 1e-6) + q01`;
//! - z-score: `y = (x − μ)/(σ + 1e-6)`;
//! - no clipping; a dimension with `q99 − q01 < 1e-6` (z-score: `σ < 1e-6`) passes through unchanged;
//! - `gripper` always maps {0, 1} to {−1, 1} (`y = 2x − 1`), whatever its statistics;
//! - a component without statistics passes through unchanged (the switched-off step).
//!
//! `norm_stats.json` = `{"norm_stats": {"wrist3d": {"mean", "std", "q01", "q99"}, ...}}`, openpi's layout.
//!
//! ```
//! use bridgevla_actions::{Component, NormMode, NormStats, NormStatsFile, Normalizer};
//! let mut file = NormStatsFile::default();
//! file.insert(Component::Wrist3d, NormStats {
//!     mean: vec![0.0; 6], std: vec![1.0; 6], q01: vec![-1.0, 0.0, 0.0, 0.0, 0.0, 0.0], q99: vec![3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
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

/// Statistics of one component, one entry per dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub q01: Vec<f64>,
    pub q99: Vec<f64>,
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
        Ok(())
    }
}

/// The content of `norm_stats.json`. Keys other than the three components (openpi's `state`, `actions`)
/// are kept as they are.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NormStatsFile {
    pub norm_stats: BTreeMap<String, NormStats>,
}

impl NormStatsFile {
    pub fn get(&self, c: Component) -> Option<&NormStats> {
        self.norm_stats.get(c.name())
    }

    pub fn insert(&mut self, c: Component, stats: NormStats) {
        self.norm_stats.insert(c.name().to_string(), stats);
    }

    /// Checks every component entry's dimension against the component.
    pub fn validate(&self) -> Result<()> {
        for (name, stats) in &self.norm_stats {
            stats.check(name)?;
            if let Ok(c) = name.parse::<Component>()
                && stats.dim() != c.dim()
            {
                return Err(ActionError::Stats(format!(
                    "{name}: {} dimensions, expected {}",
                    stats.dim(),
                    c.dim()
                )));
            }
        }
        Ok(())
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

/// Per-dimension affine map `y = (x − offset)·scale − shift` that the three rules reduce to.
#[derive(Clone, Copy)]
struct Affine {
    offset: f64,
    scale: f64,
    shift: f64,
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

    /// The affine maps of a component's dimensions; `None` where the values pass through.
    fn affine(&self, c: Component) -> Result<Option<Vec<Affine>>> {
        if c == Component::Gripper {
            return Ok(Some(vec![
                Affine {
                    offset: 0.0,
                    scale: 2.0,
                    shift: 1.0
                };
                c.dim()
            ]));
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
        let maps = (0..c.dim())
            .map(|d| match self.mode {
                NormMode::Quantile if s.q99[d] - s.q01[d] >= EPS => Affine {
                    offset: s.q01[d],
                    scale: 2.0 / (s.q99[d] - s.q01[d] + EPS),
                    shift: 1.0,
                },
                NormMode::Zscore if s.std[d] >= EPS => Affine {
                    offset: s.mean[d],
                    scale: 1.0 / (s.std[d] + EPS),
                    shift: 0.0,
                },
                _ => Affine {
                    offset: 0.0,
                    scale: 1.0,
                    shift: 0.0,
                },
            })
            .collect();
        Ok(Some(maps))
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

    pub fn normalize(&self, c: Component, values: &mut [f64]) -> Result<()> {
        Self::check_len(c, values)?;
        if let Some(maps) = self.affine(c)? {
            for step in values.chunks_exact_mut(c.dim()) {
                for (x, m) in step.iter_mut().zip(&maps) {
                    *x = (*x - m.offset) * m.scale - m.shift;
                }
            }
        }
        Ok(())
    }

    pub fn unnormalize(&self, c: Component, values: &mut [f64]) -> Result<()> {
        Self::check_len(c, values)?;
        if let Some(maps) = self.affine(c)? {
            for step in values.chunks_exact_mut(c.dim()) {
                for (y, m) in step.iter_mut().zip(&maps) {
                    *y = (*y + m.shift) / m.scale + m.offset;
                }
            }
        }
        Ok(())
    }
}
