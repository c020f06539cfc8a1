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
use crate::normalize::{NormStats, NormStatsFile, StepStats};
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
            per_step: None,
        }
    }
}

/// Statistics of every component seen so far.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StatsAccumulator {
    components: BTreeMap<Component, ComponentStats>,
    /// The same per horizon step (from [`StatsAccumulator::push_chunk`]), for per-step normalization.
    #[serde(default)]
    steps: BTreeMap<Component, Vec<ComponentStats>>,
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
            for (i, (step, pad)) in values.chunks_exact(dim).zip(&chunk.is_pad).enumerate() {
                if !pad {
                    self.push_step(c, step)?;
                    let steps = self.steps.entry(c).or_default();
                    if steps.len() <= i {
                        steps.resize_with(i + 1, || ComponentStats::new(dim));
                    }
                    steps[i].push(step);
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
        for (c, other_steps) in &other.steps {
            let steps = self.steps.entry(*c).or_default();
            if steps.len() < other_steps.len() {
                steps.resize_with(other_steps.len(), || ComponentStats::new(c.dim()));
            }
            for (mine, theirs) in steps.iter_mut().zip(other_steps) {
                mine.merge(theirs);
            }
        }
    }

    pub fn count(&self, c: Component) -> u64 {
        self.components.get(&c).map_or(0, ComponentStats::count)
    }

    /// The statistics file content: pooled statistics, and per-step ones for components pushed as chunks
    /// (a step no chunk had valid takes the pooled set).
    pub fn finish(&self) -> NormStatsFile {
        let mut file = NormStatsFile::default();
        for (c, s) in &self.components {
            let mut stats = s.finish();
            if let Some(steps) = self.steps.get(c) {
                let rows: Vec<NormStats> = steps
                    .iter()
                    .map(|st| if st.count == 0 { s.finish() } else { st.finish() })
                    .collect();
                stats.per_step = Some(StepStats {
                    mean: rows.iter().map(|r| r.mean.clone()).collect(),
                    std: rows.iter().map(|r| r.std.clone()).collect(),
                    q01: rows.iter().map(|r| r.q01.clone()).collect(),
                    q99: rows.iter().map(|r| r.q99.clone()).collect(),
                });
            }
            file.insert(*c, stats);
        }
        file
    }
}
