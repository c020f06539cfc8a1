//! `bridgevla sim collect`, `sim vl` and `bridgevla eval`: scripted demonstrations into datasets,
//! vision-language pairs from the same scenes, and closed-loop evaluation in the simulated benchmark.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_model::policy::InpaintMask;
use bridgevla_pipeline::CheckpointPolicy;
use bridgevla_pipeline::collect::collect_with_bar as collect_demos_with_bar;
use bridgevla_pipeline::dagger::collect_with_bar;
use bridgevla_pipeline::evaluate::evaluate_with_bar;
use bridgevla_sim::collect::{CollectConfig, SIM_S_SIZE};
use bridgevla_sim::dagger::DaggerConfig;
use bridgevla_sim::eval::{EvalConfig, Protocol};
use bridgevla_sim::perturb::Perturb;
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

fn collect_cmd(a: CollectArgs) -> anyhow::Result<ExitCode> {
    let r = &a.runs;
    let tasks = TaskKind::parse_list(&r.tasks.join(",")).context("--tasks")?;
    let embodiment = match a.embodiment {
        Embodiment::Robot => SimEmbodiment::Robot,
        Embodiment::HumanLab => SimEmbodiment::HumanLab,
        Embodiment::HumanWild => SimEmbodiment::HumanWild,
    };
    let cfg = CollectConfig {
        embodiment,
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
    let tasks = if a.tasks.is_empty() {
        TaskKind::PAPER.to_vec()
    } else {
        TaskKind::parse_list(&a.tasks.join(",")).context("--tasks")?
    };
    let cfg = EvalConfig {
        tasks,
        trials: a.trials,
        layout_seed: a.layout_seed,
        protocol: match a.protocol {
            EvalProtocol::Random => Protocol::Random,
            EvalProtocol::Paper => Protocol::Paper,
            EvalProtocol::Train => Protocol::Train,
        },
        execute_steps: a.execute_steps,
        strips: a.strips.then(|| a.out.join("strips")),
        videos: a.videos.then(|| a.out.join("videos")),
        traces: a.traces.then(|| a.out.join("traces")),
        seed: a.seed,
        ensemble: a.ensemble,
        ..EvalConfig::default()
    };
    let (mut policy, name): (Box<dyn Policy>, String) = if a.checkpoint.as_os_str() == "expert" {
        (Box::new(ExpertPolicy::new(16)), "expert".into())
    } else {
        let name = a
            .checkpoint
            .file_name()
            .map_or("policy".into(), |n| n.to_string_lossy().into_owned());
        let mut policy = CheckpointPolicy::load(&a.checkpoint, &name)?;
        if let Some(s) = a.noise_scale {
            anyhow::ensure!(
                s.is_finite() && s >= 0.0,
                "--noise-scale must be a finite number ≥ 0, got {s}"
            );
            policy = policy.with_noise_scale(s);
        }
        let policy = match a.inpaint {
            EvalInpaint::None => policy,
            EvalInpaint::Soft => policy.with_inpainting(InpaintMask::Soft),
        };
        (Box::new(policy), name)
    };
    let report = evaluate_with_bar(&cfg, policy.as_mut(), "eval").context("evaluating")?;
    report
        .write(&a.out, &name, &name)
        .with_context(|| format!("writing {}", a.out.display()))?;
    println!("{}", report.to_markdown());
    if a.json {
        println!("{}", serde_json::to_string(&report.to_json())?);
    }
    Ok(ExitCode::SUCCESS)
}
