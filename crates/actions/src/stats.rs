//! Streaming normalization statistics (SPEC §3): per component and dimension, the mean and standard deviation
//! (Chan et al.'s mergeable moments, population std as NumPy's default) and the 1st / 99th percentiles from a
//! [`QuantileSketch`]. Pooled over the valid steps i of every frame t of every dataset; padded steps are
//! skipped. Accumulators from different workers or datasets merge exactly.
//!
//! ```
//! use bridgevla_actions::{ActionChunk, Component, StatsAccumulator};
//! let chunk = ActionChunk {
//!     horizon: 2,
//!     wrist3d: None,
//!     eef6d: None,
//!     gripper: Some(vec![0.0, 1.0, 1.0, 1.0]),
//!     is_pad: vec![false, true],
//! };
//! let mut acc = StatsAccumulator::default();
//! acc.push_chunk(&chunk)?;
//! let stats = acc.finish();
//! let g = stats.get(Component::Gripper).unwrap();
//! assert_eq!(g.mean, vec![0.0, 1.0]); // the padded step is not counted
//! # Ok::<(), bridgevla_actions::ActionError>(())
//! ```

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::chunk::ActionChunk;
use crate::component::Component;
use crate::error::{ActionError, Result};
use crate::normalize::{NormStats, NormStatsFile};
use crate::sketch::QuantileSketch;

/// Running statistics of one component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentStats {
    count: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
    sketches: Vec<QuantileSketch>,
}

impl ComponentStats {
    fn new(dim: usize) -> Self {
        ComponentStats {
            count: 0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
            sketches: vec![QuantileSketch::default(); dim],
        }
    }

    fn push(&mut self, step: &[f64]) {
        self.count += 1;
        let n = self.count as f64;
        for (d, &x) in step.iter().enumerate() {
            let delta = x - self.mean[d];
            self.mean[d] += delta / n;
            self.m2[d] += delta * (x - self.mean[d]);
            self.sketches[d].push(x);
        }
    }

    fn merge(&mut self, other: &ComponentStats) {
        if other.count == 0 {
            return;
        }
        let (na, nb) = (self.count as f64, other.count as f64);
        let n = na + nb;
        for d in 0..self.mean.len() {
            let delta = other.mean[d] - self.mean[d];
            self.mean[d] += delta * nb / n;
            self.m2[d] += other.m2[d] + delta * delta * na * nb / n;
            self.sketches[d].merge(&other.sketches[d]);
        }
        self.count += other.count;
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    fn finish(&self) -> NormStats {
        let n = self.count.max(1) as f64;
        let q = |p: f64| {
            self.sketches
                .iter()
                .map(|s| s.quantile(p).unwrap_or(0.0))
                .collect()
        };
        NormStats {
            mean: self.mean.clone(),
            std: self.m2.iter().map(|m| (m / n).max(0.0).sqrt()).collect(),
            q01: q(0.01),
            q99: q(0.99),
        }
    }
}

/// Statistics of every component seen so far.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StatsAccumulator {
    components: BTreeMap<Component, ComponentStats>,
}

impl StatsAccumulator {
    /// Adds one step of one component (`component.dim()` values).
    pub fn push_step(&mut self, component: Component, step: &[f64]) -> Result<()> {
        if step.len() != component.dim() {
            return Err(ActionError::ShapeMismatch {
                op: format!("statistics of {component}"),
                expected: format!("{} values per step", component.dim()),
                got: format!("{}", step.len()),
            });
        }
        if step.iter().any(|v| !v.is_finite()) {
            return Err(ActionError::Stats(format!(
                "non-finite {component} value {step:?}"
            )));
        }
        self.components
            .entry(component)
            .or_insert_with(|| ComponentStats::new(component.dim()))
            .push(step);
        Ok(())
    }

    /// Adds every valid step of every component present in the chunk.
    pub fn push_chunk(&mut self, chunk: &ActionChunk) -> Result<()> {
        for c in chunk.components().iter() {
            let values = chunk.get(c).unwrap_or_default();
            let dim = c.dim();
            if values.len() != chunk.horizon * dim || chunk.is_pad.len() != chunk.horizon {
                return Err(ActionError::ShapeMismatch {
                    op: format!("statistics of {c}"),
                    expected: format!("{}×{dim} values and {} pad flags", chunk.horizon, chunk.horizon),
                    got: format!("{} values and {} pad flags", values.len(), chunk.is_pad.len()),
                });
            }
            for (step, pad) in values.chunks_exact(dim).zip(&chunk.is_pad) {
                if !pad {
                    self.push_step(c, step)?;
                }
            }
        }
        Ok(())
    }

    /// Folds another accumulator (another worker, another dataset) into this one.
    pub fn merge(&mut self, other: &StatsAccumulator) {
        for (c, s) in &other.components {
            self.components
                .entry(*c)
                .or_insert_with(|| ComponentStats::new(c.dim()))
                .merge(s);
        }
    }

    pub fn count(&self, c: Component) -> u64 {
        self.components.get(&c).map_or(0, ComponentStats::count)
    }

    /// The statistics file content.
    pub fn finish(&self) -> NormStatsFile {
        let mut file = NormStatsFile::default();
        for (c, s) in &self.components {
            file.insert(*c, s.finish());
        }
        file
    }
}
