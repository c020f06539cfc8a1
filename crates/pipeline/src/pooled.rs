//! A run's success pooled over the evaluation tasks (every trial of them counts once), the figure the
//! report's tables, its claim and the learning ladder read, with its 95 % Wilson interval.
//!
//! ```
//! use bridgevla_pipeline::pooled::Pooled;
//! let p = Pooled { success: 0.5, trials: 20, progress: 0.6 };
//! let (lo, hi) = p.ci95();
//! assert_eq!((format!("{lo:.3}"), format!("{hi:.3}")), ("0.299".into(), "0.701".into()));
//! ```

use bridgevla_sim::eval::EvalReport;
use bridgevla_sim::interval::wilson_ci95;
use bridgevla_sim::tasks::TaskKind;

/// Pooled success rate, trials and mean progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pooled {
    pub success: f64,
    pub trials: usize,
    pub progress: f64,
}

impl Pooled {
    /// Over the trials of `report` on `tasks` (pick-and-place and any other task left out).
    pub fn over(report: &EvalReport, tasks: &[TaskKind]) -> Self {
        let rows: Vec<_> = report
            .trials
            .iter()
            .filter(|t| tasks.iter().any(|k| k.name() == t.task))
            .collect();
        let n = rows.len();
        Pooled {
            success: rows.iter().filter(|t| t.success).count() as f64 / n.max(1) as f64,
            trials: n,
            progress: rows.iter().map(|t| t.progress).sum::<f64>() / n.max(1) as f64,
        }
    }

    /// The 95 % Wilson interval of the success rate (the simulator's [`wilson_ci95`] of the success count).
    pub fn ci95(&self) -> (f64, f64) {
        let k = (self.success * self.trials as f64).round() as usize;
        wilson_ci95(k.min(self.trials), self.trials).map_or((0.0, 1.0), |[lo, hi]| (lo, hi))
    }
}
