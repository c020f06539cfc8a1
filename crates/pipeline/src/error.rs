//! The pipeline's errors: [`PlanError`] for a plan file that does not describe a pipeline this crate can
//! run (checked before anything is collected or trained), [`PipelineError`] for a phase that failed.
//!
//! Each variant's message names the operation and the file, run or value it is about; the underlying
//! error is its [`source`](std::error::Error::source), so `{:#}` (the CLI's) prints the whole chain on one
//! line, as `collecting out/data/sim/human_wild: MuJoCo could not compile the generated scene: ...`.
//!
//! ```
//! use bridgevla_pipeline::PlanError;
//! let e = PlanError::UnknownScale {
//!     plan: "study.toml".into(),
//!     scale: "tiny".into(),
//!     known: "full, small, smoke".into(),
//! };
//! assert_eq!(e.to_string(), "study.toml has no scale `tiny` (known: full, small, smoke)");
//! ```

use std::path::PathBuf;

use bridgevla_actions::ActionError;
use bridgevla_data::DataError;
use bridgevla_model::ModelError;
use bridgevla_sim::SimError;
use bridgevla_train::distributed::DistError;
use bridgevla_train::error::TrainError;
use thiserror::Error;

/// A plan (`recipes/sim/plans/*.toml`) or the run catalogue (`runs.toml`) that cannot be run as written.
#[derive(Debug, Error)]
pub enum PlanError {
    /// The TOML does not parse, or a field is unknown, missing or of the wrong type.
    #[error("parsing {file}")]
    Toml {
        file: String,
        #[source]
        source: toml::de::Error,
    },
    /// No committed plan of that name.
    #[error("no committed plan `{name}` (known: {known})")]
    UnknownPlan { name: String, known: String },
    /// The plan has no scale of that name.
    #[error("{plan} has no scale `{scale}` (known: {known})")]
    UnknownScale {
        plan: String,
        scale: String,
        known: String,
    },
    /// A run named by a plan (`field`: `runs`, `comparisons`, `alignment`, `ladder`) is not in `runs.toml`.
    #[error("{plan}: `{field}` names run `{run}`, which runs.toml does not define")]
    UnknownRun {
        plan: String,
        field: &'static str,
        run: String,
    },
    /// A plan lists the same run twice in `runs`.
    #[error("{plan}: run `{run}` is listed twice in `runs`")]
    DuplicateRun { plan: String, run: String },
    /// A run's recipe is not one of the committed recipes the pipeline writes into its output folder.
    #[error(
        "runs.toml: run `{run}` trains `{recipe}`, which is not a committed recipe of recipes/sim (known: {known})"
    )]
    UnknownRecipe {
        run: String,
        recipe: String,
        known: String,
    },
    /// A run starts from another run that the plan does not train before it.
    #[error("{plan}: run `{run}` starts from `{init_from}`, which the plan does not train before it")]
    InitNotEarlier {
        plan: String,
        run: String,
        init_from: String,
    },
    /// `alignment` or `ladder` names a run that the plan does not train (`need` = "train") or evaluate.
    #[error("{plan}: `{field}` names run `{run}`, which the plan does not {need}")]
    NotInPlan {
        plan: String,
        field: &'static str,
        run: String,
        need: &'static str,
    },
    /// A `[[dagger]]` entry whose layouts are not a dataset of robot demos of the evaluation tasks, or
    /// not collected at this scale.
    #[error("{plan}: `dagger` of run `{run}`: {message}")]
    BadDagger {
        plan: String,
        run: String,
        message: String,
    },
    /// A scale's `preset` is not a policy preset.
    #[error("{plan}: scale `{scale}`: unknown preset `{preset}` (known: tiny, sim-s, bridge-4b)")]
    UnknownPreset {
        plan: String,
        scale: String,
        preset: String,
    },
    /// A scale's `tasks` entry is not a task name (nor `paper`).
    #[error("{plan}: scale `{scale}`: tasks")]
    Tasks {
        plan: String,
        scale: String,
        #[source]
        source: SimError,
    },
    /// A scale with no evaluation task, with `pick_place` among them (it is always collected and
    /// evaluated besides the evaluation tasks), or with a learning-rate scale that is not positive.
    #[error("{plan}: scale `{scale}`: {message}")]
    BadScale {
        plan: String,
        scale: String,
        message: &'static str,
    },
}

/// A phase of the pipeline that failed. Data and training errors are boxed: they are large, and this
/// error is returned on every path.
#[derive(Debug, Error)]
pub enum PipelineError {
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// Reading, writing, creating or clearing a file or folder (`op`).
    #[error("{op} {}", path.display())]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A cached phase output (`report.json`, `alignment.json`, a `.done` marker) that does not parse, or
    /// one that cannot be encoded.
    #[error("{op} {}", path.display())]
    Json {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("collecting {}", path.display())]
    Collect {
        path: PathBuf,
        #[source]
        source: SimError,
    },
    #[error("writing VL data into {}", path.display())]
    VlData {
        path: PathBuf,
        #[source]
        source: SimError,
    },
    /// A DAgger round's run does not train on the demos whose layouts it takes over.
    #[error("{run} takes over the layouts of `{layouts}`, but its recipe does not train on `{layouts}`")]
    DaggerData { run: String, layouts: &'static str },
    /// The memorise rung replays the layout of its episode's first expert attempt, which must have been kept.
    #[error("the memorise episode's first expert attempt failed; its layout is not seed {seed}")]
    MemoriseLayout { seed: u64 },
    #[error("pooled statistics into {}", path.display())]
    Statistics {
        path: PathBuf,
        #[source]
        source: Box<DataError>,
    },
    #[error("writing {}", path.display())]
    SaveStatistics {
        path: PathBuf,
        #[source]
        source: ActionError,
    },
    #[error("reading RANK/WORLD_SIZE/MASTER_ADDR/MASTER_PORT")]
    World(#[source] DistError),
    #[error("loading {}", path.display())]
    Recipe {
        path: PathBuf,
        #[source]
        source: Box<TrainError>,
    },
    /// A run whose `init_from` (or recipe's init) checkpoint does not exist.
    #[error("run {run} starts from {}, which has not been trained", init.display())]
    Untrained { run: String, init: PathBuf },
    #[error("setting up run {run} in {}", out.display())]
    TrainSetup {
        run: String,
        out: PathBuf,
        #[source]
        source: Box<TrainError>,
    },
    #[error("training {run}")]
    Train {
        run: String,
        #[source]
        source: Box<TrainError>,
    },
    /// No checkpoint in a run folder, nor a checkpoint folder (the message names the path).
    #[error(transparent)]
    Checkpoint(Box<TrainError>),
    #[error("opening the compute device")]
    Device(#[source] ModelError),
    #[error("loading {}", path.display())]
    LoadPolicy {
        path: PathBuf,
        #[source]
        source: ModelError,
    },
    #[error("loading norm_stats.json of {}", path.display())]
    NormStats {
        path: PathBuf,
        #[source]
        source: ActionError,
    },
    #[error("open-loop error of {policy} on {}", dataset.display())]
    OpenLoop {
        policy: String,
        dataset: PathBuf,
        #[source]
        source: Box<TrainError>,
    },
    /// Closed-loop evaluation of a run (or of the memorise rung), or writing its results.
    #[error("evaluating {run}")]
    Evaluate {
        run: String,
        #[source]
        source: SimError,
    },
    #[error("alignment of {run}")]
    Alignment {
        run: String,
        #[source]
        source: SimError,
    },
    /// Connecting to a policy server (`eval --server`).
    #[error("connecting to the policy server at {url}")]
    Connect {
        url: String,
        #[source]
        source: bridgevla_serve::ClientError,
    },
}

impl PipelineError {
    pub(crate) fn io(op: &'static str, path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| PipelineError::Io { op, path, source }
    }

    pub(crate) fn json(op: &'static str, path: impl Into<PathBuf>) -> impl FnOnce(serde_json::Error) -> Self {
        let path = path.into();
        move |source| PipelineError::Json { op, path, source }
    }
}

pub type Result<T, E = PipelineError> = std::result::Result<T, E>;
