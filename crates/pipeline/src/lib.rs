//! The simulated pipeline behind `bridgevla quickstart` and `bridgevla study`: collect human and robot
//! data in the simulator, pool statistics, train the committed `recipes/sim` recipes at a scale, evaluate
//! the checkpoints closed-loop, climb the learning ladder, and write `report.md` + `results.json`.
//!
//! Brief overview:
//! - [`plan`] — what runs, as data: a plan file (`recipes/sim/plans/quickstart.toml`, `study.toml`)
//!   names runs of the catalogue `runs.toml`, the report's comparisons, the alignment figure's runs and
//!   the ladder's rungs; [`Plan`] is one plan at one of its scales ([`scale`]), checked whole.
//! - [`recipes`] — the committed recipes and plans, embedded.
//! - [`execute`] — [`Plan::execute`]: the phases in order, each skipped when its output in the
//!   [`folder`] is complete, so a second invocation resumes.
//! - The phases: [`collect`] (datasets, VL data, statistics), [`train`] (also [`train_recipe`], which
//!   `bridgevla train` calls), [`evaluate`] (closed loop through [`CheckpointPolicy`], [`policy`]),
//!   [`alignment`] (the paper's alignment figure), [`ladder`] (memorise, and the closed-loop rungs),
//!   [`dagger`] (rounds of on-policy corrections of a run, each then evaluated).
//! - [`report`] — `report.md` from the results: pure functions, over [`pooled`] success rates.
//! - [`progress`] — bars on a terminal, a plain status line every 30 s off one.
//!
//! ```no_run
//! # fn main() -> Result<(), bridgevla_pipeline::PipelineError> {
//! let plan = bridgevla_pipeline::Plan::embedded("study", "small")?;
//! plan.execute("out/study".as_ref())?; // hours on 2 CPU cores
//! # Ok(()) }
//! ```

pub mod alignment;
pub mod collect;
pub mod dagger;
pub mod error;
pub mod evaluate;
pub mod execute;
pub mod folder;
pub mod ladder;
pub mod plan;
pub mod policy;
pub mod pooled;
pub mod progress;
pub mod recipes;
pub mod remote;
pub mod report;
pub mod scale;
pub mod train;

pub use error::{PipelineError, PlanError, Result};
pub use plan::Plan;
pub use policy::CheckpointPolicy;
pub use progress::{StatusLine, train_bar};
pub use remote::RemotePolicy;
pub use train::train_recipe;
