//! `bridgevla sim collect`, `sim vl` and `bridgevla eval`: scripted demonstrations into datasets,
//! vision-language pairs from the same scenes, and closed-loop evaluation in the simulated benchmark.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_model::policy::InpaintMask;
use bridgevla_pipeline::collect::{collect_with_bar as collect_demos_with_bar, with_episode_bar};
use bridgevla_pipeline::dagger::collect_with_bar;
use bridgevla_pipeline::evaluate::{evaluate_with_bar, with_trial_bar};
use bridgevla_pipeline::{CheckpointPolicy, RemotePolicy};
use bridgevla_sim::aloha::collect::AlohaCollectConfig;
use bridgevla_sim::aloha::eval::{AlohaEvalConfig, AlohaExpert, AlohaPolicy};
use bridgevla_sim::aloha::sim::FRAME_HZ;
use bridgevla_sim::aloha::{AlohaTask, AssetDir};
use bridgevla_sim::collect::{CollectConfig, SIM_S_SIZE};
use bridgevla_sim::dagger::DaggerConfig;
use bridgevla_sim::eval::{EvalConfig, EvalReport, Protocol};
use bridgevla_sim::perturb::Perturb;
use bridgevla_sim::physics::FRAME_HZ as SIM_HZ;
use bridgevla_sim::policy::{ExpertPolicy, Policy};
use bridgevla_sim::scene::Embodiment as SimEmbodiment;
use bridgevla_sim::tasks::TaskKind;
use bridgevla_sim::vl::{VlOptions, generate_with};

use crate::args::{
    CollectArgs, DaggerArgs, Embodiment, EvalArgs, EvalInpaint, EvalProtocol, SimCommand, VlArgs,
};

pub fn run(cmd: SimCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        SimCommand::Collect(a) => collect_cmd(a),
        SimCommand::Vl(a) => vl_cmd(a),
        SimCommand::Dagger(a) => dagger_cmd(a),
    }
}

fn check_ensemble(m: Option<f64>) -> anyhow::Result<()> {
    if let Some(m) = m {
        anyhow::ensure!(
            m.is_finite() && m >= 0.0,
            "--ensemble must be a finite number ≥ 0, got {m}"
        );
    }
    Ok(())
}

fn dagger_cmd(a: DaggerArgs) -> anyhow::Result<ExitCode> {
    check_ensemble(a.ensemble)?;
    let r = &a.runs;
    let cfg = DaggerConfig {
        tasks: TaskKind::parse_list(&r.tasks.join(",")).context("--tasks")?,
        layouts: r.episodes,
        seed: r.seed,
        every: a.every,
        window: a.window,
        recovery_frames: a.recovery_frames,
        execute_steps: a.execute_steps,
        ensemble: a.ensemble,
        image_size: SIM_S_SIZE,
        policy_seed: a.policy_seed,
        out: r.out.clone(),
    };
    let mut policy = CheckpointPolicy::load(&a.checkpoint, "policy")?;
    let summary = collect_with_bar(&cfg, &mut policy, "sim dagger")
        .with_context(|| format!("collecting takeovers into {}", r.out.display()))?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(ExitCode::SUCCESS)
}

fn vl_cmd(a: VlArgs) -> anyhow::Result<ExitCode> {
    let r = &a.runs;
    let tasks = TaskKind::parse_list(&r.tasks.join(",")).context("--tasks")?;
    let opts = VlOptions {
        stride: a.stride,
        all_views: a.all_views,
        spatial: a.spatial,
    };
    // The same image size as `sim collect`: the loader letterboxes both to the preset's size.
    let samples = generate_with(&tasks, r.episodes, r.seed, &r.out, SIM_S_SIZE, opts)
        .with_context(|| format!("writing vision-language data into {}", r.out.display()))?;
    println!(
        "{}",
        serde_json::json!({"samples": samples.len(), "path": r.out.join("vl.json")})
    );
    Ok(ExitCode::SUCCESS)
}

/// The ALOHA tasks of a `--tasks` list, if it names any: `None` when it names none, an error when it
/// mixes them with the benchmark's (the two run at different rates — 50 vs 15 Hz — and a LeRobot
/// dataset has one fps).
fn aloha_tasks(names: &[String]) -> anyhow::Result<Option<Vec<AlohaTask>>> {
    let names: Vec<&str> = names
        .iter()
        .flat_map(|n| n.split(','))
        .map(str::trim)
        .filter(|n| !n.is_empty())
        .collect();
    let (aloha, ours): (Vec<&str>, Vec<&str>) = names.iter().partition(|n| n.starts_with("aloha_"));
    if aloha.is_empty() {
        return Ok(None);
    }
    anyhow::ensure!(
        ours.is_empty(),
        "--tasks mixes ALOHA tasks ({}) with the benchmark's ({}): they run at different rates (50 vs 15 Hz), \
         so run them separately",
        aloha.join(","),
        ours.join(",")
    );
    let tasks = aloha
        .iter()
        .map(|n| n.parse::<AlohaTask>())
        .collect::<Result<Vec<_>, _>>()
        .context("--tasks")?;
    Ok(Some(tasks))
}

fn sim_embodiment(e: Embodiment) -> SimEmbodiment {
    match e {
        Embodiment::Robot => SimEmbodiment::Robot,
        Embodiment::HumanLab => SimEmbodiment::HumanLab,
        Embodiment::HumanWild => SimEmbodiment::HumanWild,
    }
}

fn collect_aloha(a: &CollectArgs, tasks: Vec<AlohaTask>) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(!a.perturb, "--perturb is not available for the ALOHA tasks");
    let r = &a.runs;
    // `human_wild` is refused by the ALOHA collection itself, naming the embodiments it has.
    let cfg = AlohaCollectConfig {
        embodiment: sim_embodiment(a.embodiment),
        tasks,
        episodes: r.episodes,
        seed: r.seed,
        out: r.out.clone(),
        image_size: SIM_S_SIZE,
        assets: AssetDir::locate(),
    };
    let summary = with_episode_bar("sim collect", |progress| {
        bridgevla_sim::aloha::collect::collect(&cfg, progress)
    })
    .with_context(|| format!("collecting into {}", r.out.display()))?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(ExitCode::SUCCESS)
}

fn collect_cmd(a: CollectArgs) -> anyhow::Result<ExitCode> {
    if let Some(tasks) = aloha_tasks(&a.runs.tasks)? {
        return collect_aloha(&a, tasks);
    }
    let r = &a.runs;
    let tasks = TaskKind::parse_list(&r.tasks.join(",")).context("--tasks")?;
    let cfg = CollectConfig {
        embodiment: sim_embodiment(a.embodiment),
        tasks,
        episodes: r.episodes,
        seed: r.seed,
        out: r.out.clone(),
        image_size: SIM_S_SIZE,
        perturb: a.perturb.then_some(Perturb {
            max_translation: a.perturb_translation,
            max_rotation: a.perturb_rotation,
            ..Perturb::default()
        }),
    };
    let summary = collect_demos_with_bar(&cfg, "sim collect")
        .with_context(|| format!("collecting into {}", r.out.display()))?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(ExitCode::SUCCESS)
}

pub fn eval_cmd(a: EvalArgs) -> anyhow::Result<ExitCode> {
    if let Some(s) = a.noise_scale {
        anyhow::ensure!(
            s.is_finite() && s >= 0.0,
            "--noise-scale must be a finite number ≥ 0, got {s}"
        );
    }
    check_ensemble(a.ensemble)?;
    if a.ensemble.is_some() {
        anyhow::ensure!(
            a.inpaint == EvalInpaint::None,
            "--ensemble and --inpaint are two ways of joining chunks: choose one"
        );
    }
    if let Some(tasks) = aloha_tasks(&a.tasks)? {
        return eval_aloha(&a, tasks);
    }
    let tasks = if a.tasks.is_empty() {
        TaskKind::PAPER.to_vec()
    } else {
        TaskKind::parse_list(&a.tasks.join(",")).context("--tasks")?
    };
    let cfg = EvalConfig {
        tasks,
        trials: a.trials,
        layout_seed: a.layout_seed,
        protocol: protocol(a.protocol),
        execute_steps: a.execute_steps,
        strips: a.strips.then(|| a.out.join("strips")),
        videos: a.videos.then(|| a.out.join("videos")),
        traces: a.traces.then(|| a.out.join("traces")),
        seed: a.seed,
        ensemble: a.ensemble,
        ..EvalConfig::default()
    };
    let (mut policy, name): (Box<dyn Policy>, String) = match subject(&a, SIM_HZ)? {
        (Subject::Expert, name) => (Box::new(ExpertPolicy::new(16)), name),
        (Subject::Checkpoint(policy), name) => {
            let policy = match a.inpaint {
                EvalInpaint::None => *policy,
                EvalInpaint::Soft => policy.with_inpainting(InpaintMask::Soft),
            };
            (Box::new(policy), name)
        }
        (Subject::Server(policy), name) => (policy, name),
    };
    let report = evaluate_with_bar(&cfg, policy.as_mut(), "eval").context("evaluating")?;
    write_report(&a, &name, &report)
}

/// What `eval` runs.
enum Subject {
    /// The scripted experts (`--checkpoint expert`).
    Expert,
    // Boxed: both hold large buffers (weights and caches, a websocket).
    Checkpoint(Box<CheckpointPolicy>),
    Server(Box<RemotePolicy>),
}

/// `--checkpoint` or `--server` as a policy, and its name for the report (the folder's, or the URL). Its
/// chunk steps must be at the simulator's `sim_hz`, since each one is executed as one frame.
fn subject(a: &EvalArgs, sim_hz: f64) -> anyhow::Result<(Subject, String)> {
    let rate = |hz: f64, what: &dyn std::fmt::Display| {
        anyhow::ensure!(
            (hz - sim_hz).abs() < 1e-9,
            "{what} works at action_hz = {hz}, but these tasks run at {sim_hz} Hz (each chunk step is one \
             frame): train it with `action_hz = {sim_hz}`, the rate `sim collect` records them at"
        );
        Ok(())
    };
    if let Some(url) = &a.server {
        anyhow::ensure!(
            a.noise_scale.is_none() && a.inpaint == EvalInpaint::None,
            "--noise-scale and --inpaint apply to a checkpoint, not to --server"
        );
        let policy = RemotePolicy::connect(url)?;
        if let Some(hz) = policy.action_hz() {
            rate(hz, url)?;
        }
        return Ok((Subject::Server(Box::new(policy)), url.clone()));
    }
    let dir = a
        .checkpoint
        .as_deref()
        .context("--checkpoint or --server is required")?;
    if dir.as_os_str() == "expert" {
        return Ok((Subject::Expert, "expert".into()));
    }
    let name = dir
        .file_name()
        .map_or("policy".into(), |n| n.to_string_lossy().into_owned());
    let mut policy = CheckpointPolicy::load(dir, &name)?;
    if let Some(s) = a.noise_scale {
        policy = policy.with_noise_scale(s);
    }
    rate(policy.config().action_hz, &dir.display())?;
    Ok((Subject::Checkpoint(Box::new(policy)), name))
}

fn protocol(p: EvalProtocol) -> Protocol {
    match p {
        EvalProtocol::Random => Protocol::Random,
        EvalProtocol::Paper => Protocol::Paper,
        EvalProtocol::Train => Protocol::Train,
    }
}

/// Writes `report` into `--out` and prints it (and its JSON with `--json`).
fn write_report(a: &EvalArgs, name: &str, report: &EvalReport) -> anyhow::Result<ExitCode> {
    report
        .write(&a.out, name, name)
        .with_context(|| format!("writing {}", a.out.display()))?;
    println!("{}", report.to_markdown());
    if a.json {
        println!("{}", serde_json::to_string(&report.to_json())?);
    }
    Ok(ExitCode::SUCCESS)
}

/// `bridgevla eval` on the ALOHA tasks: the scripted experts, or a checkpoint or server at the scenes' 50 Hz.
fn eval_aloha(a: &EvalArgs, tasks: Vec<AlohaTask>) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        a.inpaint == EvalInpaint::None,
        "--inpaint is not available for the ALOHA tasks"
    );
    anyhow::ensure!(
        !(a.strips || a.videos || a.traces),
        "--strips, --videos and --traces are not available for the ALOHA tasks"
    );
    let cfg = AlohaEvalConfig {
        tasks,
        trials: a.trials,
        layout_seed: a.layout_seed,
        protocol: protocol(a.protocol),
        execute_steps: a.execute_steps,
        ensemble: a.ensemble,
        // As `sim collect` renders them: the policy letterboxes them to its own size, as in training.
        image_size: SIM_S_SIZE,
        seed: a.seed,
        assets: AssetDir::locate(),
    };
    let (mut policy, name): (Box<dyn AlohaPolicy>, String) = match subject(a, FRAME_HZ)? {
        (Subject::Expert, name) => (Box::new(AlohaExpert::new(16)), name),
        (Subject::Checkpoint(policy), name) => (policy, name),
        (Subject::Server(policy), name) => (policy, name),
    };
    let report = with_trial_bar("eval", |progress| {
        bridgevla_sim::aloha::eval::evaluate(&cfg, policy.as_mut(), progress)
    })
    .context("evaluating")?;
    write_report(a, &name, &report)
}
