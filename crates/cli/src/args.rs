//! The command-line contract of SPEC §8: every subcommand and flag, with its help text beside it.
//! Only what the user typed is checked here; files, devices and sockets are opened by `commands`.

use std::path::PathBuf;

use bridgevla_train::recipe::Precision;
use clap::{Args, Parser, Subcommand, ValueEnum};

#[derive(Debug, Parser)]
#[command(
    name = "bridgevla",
    version,
    about = "Train and serve bi-manual VLA policies that learn from human data through the bridging action",
    long_about = "bridgevla trains a pi0-like vision-language-action policy on a Qwen2.5-VL backbone from \
human recordings (EgoDex-style) and robot datasets (LeRobot), bridging the two through the relative wrist \
translation seen from the initial head-camera frame, and serves it over openpi's websocket protocol."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// The main job: simulated data → Stage I → II → III on `sim-s` → closed-loop evaluation → report.
    Quickstart(QuickstartArgs),
    /// The paper's comparisons (main results, Tables 3–6, alignment figure) on the simulation benchmark.
    Study(StudyArgs),
    /// Simulation: collect scripted demonstrations as LeRobot datasets.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Write a fresh policy checkpoint (random weights, or the VLM from a Hugging Face folder).
    Init(InitArgs),
    /// Train one stage from a TOML recipe.
    Train(TrainArgs),
    /// Pool normalization statistics over a recipe's stage chain and write `norm_stats.json`.
    Stats(StatsArgs),
    /// Convert EgoDex or LeRobot data into the project's LeRobot v3.0 episode schema.
    #[command(subcommand)]
    Convert(ConvertCommand),
    /// Inspect datasets.
    #[command(subcommand)]
    Dataset(DatasetCommand),
    /// Run the Qwen2.5-VL backbone on its own.
    #[command(subcommand)]
    Vlm(VlmCommand),
    /// Serve a policy checkpoint over openpi's websocket protocol.
    Serve(ServeArgs),
    /// Replay a recorded episode against a policy server and report latency and action error.
    Client(ClientArgs),
    /// Closed-loop evaluation of a checkpoint in simulation.
    Eval(EvalArgs),
    /// Benchmarks with random weights on this machine; each prints one JSON object as its last line.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Open-loop action error of a checkpoint on recorded robot episodes, beside the recorded motion.
    OpenLoop(OpenLoopArgs),
}

#[derive(Debug, Args)]
pub struct QuickstartArgs {
    /// Output folder; a second run with the same folder resumes instead of starting over.
    #[arg(long, default_value = "out/quickstart")]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "quickstart")]
    pub scale: QuickstartScale,
    /// A seconds-long pass over the whole pipeline on `tiny` (for tests).
    #[arg(long, hide = true)]
    pub smoke: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum QuickstartScale {
    /// `sim-s`, within 30 minutes on 2 CPU cores.
    Quickstart,
    /// `tiny` with more steps and three rounds of on-policy corrections of Stage III (about 95 minutes
    /// on one core).
    Tiny,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Scale {
    /// Finishes within 3 hours on 2 CPU cores.
    Small,
    /// The full comparison, for a GPU machine.
    Full,
}

#[derive(Debug, Args)]
pub struct StudyArgs {
    /// Output folder for `report.md` and `results.json`.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "small")]
    pub scale: Scale,
    /// A short pass over every run of the study on `tiny` (for tests).
    #[arg(long, hide = true)]
    pub smoke: bool,
}

#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Run scripted experts and write their episodes as a LeRobot v3.0 dataset.
    Collect(CollectArgs),
    /// Vision-language question–answer pairs about states along expert runs (LLaVA JSON + PNG views),
    /// for a recipe's `[[vl]]` entries.
    Vl(VlArgs),
    /// On-policy corrections (DAgger): a checkpoint drives training layouts, the scripted expert takes
    /// over every few frames from the state the policy reached, and each takeover is recorded as an
    /// episode of a LeRobot dataset (train on it beside the demonstrations).
    Dagger(DaggerArgs),
}

#[derive(Debug, Args)]
pub struct DaggerArgs {
    /// The policy checkpoint (or a training run folder: its newest checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Runs: `--episodes` training layouts per task from `--seed` on (those of `sim collect --seed`).
    #[command(flatten)]
    pub runs: SimRuns,
    /// The expert takes over at frames N, 2N, … of the policy's run, one recorded episode each.
    #[arg(long, default_value_t = 4)]
    pub every: usize,
    /// Frames recorded from each takeover on (0: to the end of the plan).
    #[arg(long, default_value_t = 20)]
    pub window: usize,
    /// Frames over which the expert's offset from its plan decays to zero.
    #[arg(long, default_value_t = 10)]
    pub recovery_frames: usize,
    /// Steps of each chunk the policy executes before it is queried again (as `eval --execute-steps`).
    #[arg(long, default_value_t = 8)]
    pub execute_steps: usize,
    /// Temporal ensembling of the policy's chunks, M as in `eval --ensemble` (so the takeovers start from
    /// states the evaluation's execution reaches).
    #[arg(long, value_name = "M")]
    pub ensemble: Option<f64>,
    /// Seeds the policy's own randomness (as `eval --seed`).
    #[arg(long, default_value_t = 0)]
    pub policy_seed: u64,
}

/// Which expert runs a `sim` command records: tasks, runs per task, the first layout seed, the output folder.
#[derive(Debug, Args)]
pub struct SimRuns {
    /// Task names (comma-separated), or `all`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub tasks: Vec<String>,
    /// Episodes (expert runs, each on its own layout) per task.
    #[arg(long)]
    pub episodes: usize,
    #[arg(long)]
    pub out: PathBuf,
    /// Layout seed of the first run; each further run takes the next seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Debug, Args)]
pub struct VlArgs {
    // Writes `OUT/vl.json` and `OUT/images/`.
    #[command(flatten)]
    pub runs: SimRuns,
    /// Every N-th frame of each run (default: its start, middle and end).
    #[arg(long)]
    pub stride: Option<usize>,
    /// Each sample holds the policy's three views (head, left wrist, right wrist), not the head view alone.
    #[arg(long)]
    pub all_views: bool,
    /// Spatial questions too: where the grippers and the points they act on are in the head view
    /// (pixels), and each point relative to each gripper (cm along the head camera's axes).
    #[arg(long)]
    pub spatial: bool,
}

/// Spelled as SPEC §8 does: `robot`, `human_lab`, `human_wild`.
#[derive(Debug, Clone, Copy, ValueEnum)]
#[value(rename_all = "snake_case")]
pub enum Embodiment {
    Robot,
    HumanLab,
    HumanWild,
}

#[derive(Debug, Args)]
pub struct CollectArgs {
    #[arg(long, value_enum)]
    pub embodiment: Embodiment,
    #[command(flatten)]
    pub runs: SimRuns,
    /// Robot: recovery demonstrations. Each run is pushed off the expert's plan once, in free space,
    /// and recorded from the push on, the offset decaying back to the plan over 10 frames.
    #[arg(long)]
    pub perturb: bool,
    /// Largest push of an effector, metres (with `--perturb`).
    #[arg(long, default_value_t = 0.03)]
    pub perturb_translation: f64,
    /// Largest rotation of an effector, radians (with `--perturb`).
    #[arg(long, default_value_t = 0.1)]
    pub perturb_rotation: f64,
}

#[derive(Debug, Args)]
pub struct InitArgs {
    /// Model preset: `tiny`, `sim-s` or `bridge-4b`.
    #[arg(long)]
    pub preset: String,
    /// A Hugging Face Qwen2.5-VL folder whose weights initialise the VLM.
    #[arg(long)]
    pub vlm: Option<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// TOML recipe (see `recipes/`).
    #[arg(long)]
    pub config: PathBuf,
    /// Override any recipe field, e.g. `--set optim.lr=1e-4` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Resume from the newest complete checkpoint in the run folder.
    #[arg(long)]
    pub resume: bool,
}

#[derive(Debug, Args)]
pub struct StatsArgs {
    /// A recipe with `action_hz`, `horizon` and `[[data]]` entries (or `[[stages]]` of them).
    #[arg(long)]
    pub config: PathBuf,
    /// Where to write the statistics (default: the recipe's `norm_stats` path, else `norm_stats.json`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Chunk horizon k when the recipe names none (default 16, `sim-s`).
    #[arg(long)]
    pub horizon: Option<usize>,
}

#[derive(Debug, Subcommand)]
pub enum ConvertCommand {
    /// EgoDex `<task>/<i>.hdf5` + `<i>.mp4` → human-episode LeRobot v3.0 dataset.
    Egodex(ConvertArgs),
    /// A robot LeRobot v2.1/v3.0 dataset plus a mapping file → the project's schema.
    Lerobot(ConvertArgs),
    /// A headset / hand-tracking capture (poses as CSV or JSON lines, plus a video) → one episode.
    Capture(CaptureArgs),
}

#[derive(Debug, Args)]
pub struct CaptureArgs {
    /// Per-frame poses: `.csv` (header `timestamp,head_x..head_qw,left_x..,right_x..[,left_grip,right_grip][,left_conf,right_conf]`) or `.jsonl`.
    pub poses: PathBuf,
    /// The head camera's video (one frame per pose row).
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// The task instruction.
    #[arg(long)]
    pub instruction: String,
    /// Axes of the stored head pose: `opencv`, `ros_link` or `mujoco`.
    #[arg(long, default_value = "opencv")]
    pub convention: String,
    /// New dataset folder (the episode is its first; append more with further imports later).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct ConvertArgs {
    /// Source folder (or file).
    pub input: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// Robot mapping file (TOML) naming the pose, gripper, camera and extrinsics columns.
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// How to store camera frames: `video` (mp4, copied when possible) or `png` (in parquet).
    #[arg(long, default_value = "video", value_parser = ["video", "png"])]
    pub images: String,
    /// EgoDex: estimate hand closure from the fingertips and store it as the gripper.
    #[arg(long)]
    pub hand_closure: bool,
}

#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Episodes, frames, fps, source kind, features.
    Info(DatasetInfoArgs),
    /// The action chunk of one frame, unnormalized (SPEC §8).
    Actions(DatasetActionsArgs),
    /// Camera frames of one episode as bridgevla decodes them, written as PNG files (what
    /// `tools/data/check_lerobot_load.py` compares LeRobot's decoding against).
    Frames(DatasetFramesArgs),
}

#[derive(Debug, Args)]
pub struct DatasetFramesArgs {
    /// A dataset folder or one EgoDex `.hdf5` file.
    pub path: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub episode: usize,
    /// Frame indices within the episode (comma-separated).
    #[arg(long, value_delimiter = ',', required = true)]
    pub frames: Vec<usize>,
    /// Folder for `<view>_<frame>.png` (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Robot mapping file for LeRobot datasets not in the project's schema.
    #[arg(long)]
    pub mapping: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct DatasetInfoArgs {
    /// A dataset folder or one EgoDex `.hdf5` file.
    pub path: PathBuf,
    /// Robot mapping file for LeRobot datasets not in the project's schema.
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// Print one JSON object as the last line.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct DatasetActionsArgs {
    /// A dataset folder or one EgoDex `.hdf5` file.
    pub path: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub episode: usize,
    #[arg(long)]
    pub frame: usize,
    #[arg(long)]
    pub horizon: usize,
    /// Resample to this rate first (default: the dataset's own frames); `--frame` and the steps
    /// then count at this rate.
    #[arg(long)]
    pub action_hz: Option<f64>,
    /// Robot mapping file for LeRobot datasets not in the project's schema.
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// EgoDex: estimate hand closure and report it as the gripper.
    #[arg(long)]
    pub hand_closure: bool,
    /// Print one JSON object as the last line.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum VlmCommand {
    /// Greedy generation with a Hugging Face Qwen2.5-VL folder.
    Generate(VlmGenerateArgs),
}

#[derive(Debug, Args)]
pub struct VlmGenerateArgs {
    #[arg(long)]
    pub model: PathBuf,
    #[arg(long)]
    pub image: PathBuf,
    #[arg(long)]
    pub prompt: String,
    #[arg(long, default_value_t = 32)]
    pub max_new_tokens: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// A policy checkpoint folder, or a training run folder (its newest checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    #[arg(long, default_value = "0.0.0.0")]
    pub host: String,
    #[arg(long, default_value_t = 8000)]
    pub port: u16,
    /// Websocket connections served at once (each has at most one request queued); one more gets a text
    /// error frame and close 1013 (try again later).
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_connections: u64,
    /// Requests in one forward pass (requests waiting for the model are batched together).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_batch: u64,
    /// On SIGTERM or SIGINT, seconds to wait for the requests in flight before exiting anyway (exit 1).
    #[arg(long, default_value_t = 30.0)]
    pub drain_timeout_s: f64,
}

#[derive(Debug, Args)]
pub struct ClientArgs {
    /// e.g. ws://127.0.0.1:8000
    #[arg(long)]
    pub server: String,
    /// A dataset whose episode observations are replayed (a LeRobot folder, or EgoDex).
    #[arg(long)]
    pub replay: PathBuf,
    /// Episode to replay.
    #[arg(long, default_value_t = 0)]
    pub episode: usize,
    /// Stop after this many requests (default: every step of the episode).
    #[arg(long)]
    pub max_requests: Option<usize>,
    /// Send every N-th step (at the server's `action_hz`).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub stride: u64,
    /// Robot mapping file for LeRobot datasets not in the project's schema.
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// Print one JSON object as the last line (latency percentiles and action error).
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A policy checkpoint folder (or a training run folder: its newest checkpoint), or `expert` for the
    /// scripted experts (a check of the benchmark itself).
    #[arg(long, required_unless_present = "server", conflicts_with = "server")]
    pub checkpoint: Option<PathBuf>,
    /// Instead of a checkpoint, a policy server speaking openpi's websocket protocol (`ws://HOST:PORT`:
    /// `bridgevla serve`, or another model behind openpi's server); it gets the views, the instruction, the
    /// end-effector poses and the grippers, and its `eef6d` + `gripper` chunks are executed.
    #[arg(long, value_name = "URL")]
    pub server: Option<String>,
    /// Task names (comma-separated), `paper` for the paper's 15 tasks, or `all`; default: the 15.
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// Trials per task, each on its own layout (under `--protocol paper`, alternating its two scenes).
    #[arg(long, default_value_t = 8)]
    pub trials: usize,
    /// Picks the held-out evaluation layouts, disjoint from every training layout: trial i of a task gets
    /// the layout of (seed, task, i), so the same seed gives the same layouts.
    #[arg(long, default_value_t = 0)]
    pub layout_seed: u64,
    /// Where the layouts come from.
    #[arg(long, value_enum, default_value_t = EvalProtocol::Random)]
    pub protocol: EvalProtocol,
    /// Steps of each chunk executed before replanning.
    #[arg(long, default_value_t = 8)]
    pub execute_steps: usize,
    /// Where `results.json` and `results.md` go.
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    /// Also write a PNG strip of head views per trial into OUT/strips.
    #[arg(long)]
    pub strips: bool,
    /// Also write an MP4 of the head view per trial into OUT/videos.
    #[arg(long)]
    pub videos: bool,
    /// Also write a JSON-lines trace per trial into OUT/traces: a line per chunk with the observed poses,
    /// the chunk, and each executed world-frame target beside the pose the arm reached.
    #[arg(long)]
    pub traces: bool,
    /// Seeds the policy's own randomness (flow-matching noise), not the layouts.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Real-time chunking in the loop: `soft` draws each chunk constrained towards the unexecuted
    /// remainder of the previous one (as `serve` does with `prev_actions` and `"inpaint": "soft"`).
    #[arg(long, value_enum, default_value_t = EvalInpaint::None)]
    pub inpaint: EvalInpaint,
    /// Scale of the sampler's starting noise (default: the checkpoint's, normally 1); 0 draws the
    /// deterministic chunk that starts from the flow's mean.
    #[arg(long)]
    pub noise_scale: Option<f64>,
    /// Temporal ensembling (ACT): query the policy at every frame and execute the average of every
    /// chunk's prediction for that frame, weighted exp(−M·i) with i = 0 the oldest (ACT uses 0.01).
    #[arg(long, value_name = "M")]
    pub ensemble: Option<f64>,
    /// Print the report as one JSON object as the last line (after the Markdown table).
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EvalInpaint {
    /// Every chunk drawn afresh.
    None,
    /// The previous chunk's remainder pulls the new one with decaying weights.
    Soft,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EvalProtocol {
    /// Every trial its own held-out layout, drawn with `--layout-seed`.
    Random,
    /// The paper's two fixed scenes per task (head static, two distractors), alternated.
    Paper,
    /// Trial i on training layout `--layout-seed` + i (`sim collect --seed`'s episode i): not held out.
    Train,
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The VLM forward that fills the prefix cache.
    Prefix(BenchPrefixArgs),
    /// One action chunk: prefix + 5 Euler steps.
    Chunk(BenchChunkArgs),
    /// One training step (forward + backward + optimizer).
    TrainStep(BenchTrainStepArgs),
    /// The predicted peak bytes per rank of one training step, broken down (the memory model).
    Memory(BenchMemoryArgs),
    /// Policy-server overhead (round trip minus model time) and requests/s over loopback, optionally
    /// against openpi's Python server design around an equally cheap policy in the same run.
    Serve(BenchServeArgs),
}

#[derive(Debug, Args)]
pub struct BenchServeArgs {
    /// Model preset served with random weights (ignored with `--checkpoint`).
    #[arg(long, default_value = "tiny")]
    pub preset: String,
    /// Serve this policy checkpoint (e.g. from `bridgevla init --preset sim-s`, or a training run folder)
    /// instead of random `--preset` weights.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// The model runs send real-time chunking requests: after each reply a client executes half the
    /// chunk and sends the rest as `prev_actions` with `delay` = k/4.
    #[arg(long)]
    pub rtc: bool,
    /// Measure only the model behind our server (skip the cheap-policy and Python comparisons).
    #[arg(long)]
    pub model_only: bool,
    /// Timed requests per run.
    #[arg(long, default_value_t = 200)]
    pub requests: usize,
    /// Clients of the concurrent run (the first run is always one client, sequential).
    #[arg(long, default_value_t = 8)]
    pub clients: usize,
    /// Side of each (square) view sent.
    #[arg(long, default_value_t = 224)]
    pub image_size: usize,
    /// Views per request (head, left wrist, right wrist).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=3))]
    pub views: u64,
    /// A Python interpreter with `websockets` and `openpi-client`: also measure
    /// `tools/serve/openpi_style_server.py` around a policy as cheap as the model's median time.
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// The Python server script (default: the repository's `tools/serve/openpi_style_server.py`).
    #[arg(long)]
    pub python_server: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchPrefixArgs {
    #[arg(long)]
    pub preset: String,
    #[arg(long, default_value_t = 3)]
    pub views: usize,
    #[arg(long, default_value_t = 224)]
    pub image_size: usize,
    #[arg(long, default_value_t = 20)]
    pub prompt_tokens: usize,
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    /// Keep the linear layers' weights as tensors instead of packing them for inference.
    #[arg(long)]
    pub unpacked: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchChunkArgs {
    #[arg(long)]
    pub preset: String,
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchTrainStepArgs {
    #[arg(long)]
    pub preset: String,
    #[arg(long)]
    pub batch: usize,
    /// Draws per prefix (the paper's 4).
    #[arg(long, default_value_t = 4)]
    pub kv_repeat: usize,
    /// `f32`, or `bf16` autocast with f32 master weights (GPUs).
    #[arg(long, default_value = "f32")]
    pub precision: Precision,
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchMemoryArgs {
    #[arg(long)]
    pub preset: String,
    /// Action samples per rank (one micro-batch).
    #[arg(long)]
    pub batch: usize,
    /// Draws per prefix (the paper's 4).
    #[arg(long, default_value_t = 4)]
    pub kv_repeat: usize,
    /// Vision-language samples per rank beside the action samples.
    #[arg(long, default_value_t = 0)]
    pub vl_batch: usize,
    /// `f32`, or `bf16` autocast with f32 master weights.
    #[arg(long, default_value = "f32")]
    pub precision: Precision,
    /// Ranks; above 1 the optimizer state is sharded over them (ZeRO-1, modelled).
    #[arg(long, default_value_t = 1)]
    pub world_size: usize,
    /// Per-layer activation checkpointing (modelled).
    #[arg(long)]
    pub checkpointing: bool,
    /// LoRA rank on the LLM, which is then frozen (modelled).
    #[arg(long)]
    pub lora: Option<usize>,
    /// Only the JSON line (otherwise a table first).
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct OpenLoopArgs {
    /// A checkpoint folder, or a training run folder (its newest checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// A robot dataset (LeRobot folder) whose episodes are compared.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Episodes to compare (comma-separated; default: all).
    #[arg(long, value_delimiter = ',')]
    pub episodes: Option<Vec<usize>>,
    /// Every S-th step of each episode.
    #[arg(long, default_value_t = 4)]
    pub stride: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::{Cli, Command, EvalProtocol};

    fn eval(args: &[&str]) -> super::EvalArgs {
        let cli = Cli::try_parse_from(["bridgevla", "eval", "--checkpoint", "expert"].iter().chain(args))
            .unwrap_or_else(|e| panic!("{args:?}: {e}"));
        match cli.command {
            Command::Eval(a) => a,
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn eval_layout_flags_parse() {
        let a = eval(&[]);
        assert_eq!(
            (a.layout_seed, a.protocol, a.json),
            (0, EvalProtocol::Random, false)
        );
        let a = eval(&[
            "--layout-seed",
            "17",
            "--protocol",
            "paper",
            "--json",
            "--trials",
            "20",
        ]);
        assert_eq!(
            (a.layout_seed, a.protocol, a.json, a.trials),
            (17, EvalProtocol::Paper, true, 20)
        );
        assert_eq!(eval(&["--protocol", "random"]).protocol, EvalProtocol::Random);
        let bad = Cli::try_parse_from(["bridgevla", "eval", "--checkpoint", "x", "--protocol", "fixed"]);
        assert!(bad.is_err());
        let bad = Cli::try_parse_from(["bridgevla", "eval", "--checkpoint", "x", "--layout-seed", "-1"]);
        assert!(bad.is_err());
    }
}
