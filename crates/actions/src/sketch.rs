//! A mergeable quantile sketch with bounded relative error: values go into logarithmic buckets
//! `(γ^(k−1), γ^k]` (separately for negative values, and one bucket for |x| < 1e-9), so two sketches built
//! on different workers merge by adding counts, exactly, in any order.
//!
//! A quantile is read like NumPy's default (linear interpolation between the order statistics at
//! `floor(q·(n−1))` and `ceil(q·(n−1))`), each order statistic taken as its bucket's representative value,
//! which is within a relative [`RELATIVE_ACCURACY`] of the true one.
//!
//! ```
//! use bridgevla_actions::QuantileSketch;
//! let mut s = QuantileSketch::default();
//! for x in 1..=100 { s.push(x as f64); }
//! let q = s.quantile(0.5).unwrap();
//! assert!((q - 50.5).abs() <= 50.5 * 2e-3);
//! ```

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Relative half-width of a bucket: (γ − 1)/(γ + 1).
pub const RELATIVE_ACCURACY: f64 = 1e-3;
const ZERO_BAND: f64 = 1e-9;

fn gamma() -> f64 {
    (1.0 + RELATIVE_ACCURACY) / (1.0 - RELATIVE_ACCURACY)
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct QuantileSketch {
    positive: BTreeMap<i32, u64>,
    negative: BTreeMap<i32, u64>,
    zero: u64,
    count: u64,
}

impl QuantileSketch {
    fn key(x: f64) -> i32 {
        (x.ln() / gamma().ln()).ceil() as i32
    }

    fn value(key: i32) -> f64 {
        let g = gamma();
        2.0 * g.powi(key) / (g + 1.0)
    }

    /// Adds one finite value (non-finite values are the caller's error and are ignored here).
    pub fn push(&mut self, x: f64) {
        if !x.is_finite() {
            return;
        }
        self.count += 1;
        if x.abs() < ZERO_BAND {
            self.zero += 1;
        } else if x > 0.0 {
            *self.positive.entry(Self::key(x)).or_default() += 1;
        } else {
            *self.negative.entry(Self::key(-x)).or_default() += 1;
        }
    }

    pub fn merge(&mut self, other: &QuantileSketch) {
        for (k, c) in &other.positive {
            *self.positive.entry(*k).or_default() += c;
        }
        for (k, c) in &other.negative {
            *self.negative.entry(*k).or_default() += c;
        }
        self.zero += other.zero;
        self.count += other.count;
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Buckets in ascending value order: (representative value, count).
    fn buckets(&self) -> impl Iterator<Item = (f64, u64)> + '_ {
        let neg = self.negative.iter().rev().map(|(&k, &c)| (-Self::value(k), c));
        let zero = (self.zero > 0).then_some((0.0, self.zero));
        let pos = self.positive.iter().map(|(&k, &c)| (Self::value(k), c));
        neg.chain(zero).chain(pos)
    }

    /// The value of the `rank`-th smallest element (0-based).
    fn order_statistic(&self, rank: u64) -> f64 {
        let mut seen = 0;
        let mut last = 0.0;
        for (v, c) in self.buckets() {
            seen += c;
            last = v;
            if rank < seen {
                return v;
            }
        }
        last
    }

    /// The q-quantile, q in [0, 1]; `None` when the sketch is empty.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        if self.count == 0 {
            return None;
        }
        let pos = q.clamp(0.0, 1.0) * (self.count - 1) as f64;
        let (lo, hi) = (pos.floor(), pos.ceil());
        let (a, b) = (self.order_statistic(lo as u64), self.order_statistic(hi as u64));
        Some(a + (b - a) * (pos - lo))
    }
}
