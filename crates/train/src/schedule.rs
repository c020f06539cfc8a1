//! The learning-rate schedule: linear warm-up to the peak, then cosine decay to a floor (openpi's
//! `CosineDecaySchedule`: warm-up starts at peak / (warmup + 1)).
//!
//! ```
//! use bridgevla_train::schedule::WarmupCosine;
//! let s = WarmupCosine { peak_lr: 1e-3, warmup_steps: 10, decay_steps: 110, end_lr: 1e-5 };
//! assert!((s.lr(10) - 1e-3).abs() < 1e-12);
//! assert!((s.lr(110) - 1e-5).abs() < 1e-12);
//! assert!(s.lr(0) < s.lr(5) && s.lr(5) < s.lr(10) && s.lr(60) < s.lr(10));
//! ```

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WarmupCosine {
    pub peak_lr: f64,
    pub warmup_steps: u64,
    /// The step at which the decay reaches `end_lr` (counted from 0, warm-up included).
    pub decay_steps: u64,
    pub end_lr: f64,
}

impl WarmupCosine {
    pub fn lr(&self, step: u64) -> f64 {
        if step < self.warmup_steps {
            let start = self.peak_lr / (self.warmup_steps + 1) as f64;
            return start + (self.peak_lr - start) * step as f64 / self.warmup_steps as f64;
        }
        let span = self.decay_steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let progress = ((step - self.warmup_steps) as f64 / span).min(1.0);
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
        self.end_lr + (self.peak_lr - self.end_lr) * cosine
    }
}
