//! `bridgevla bench prefix|chunk|train-step`: random weights, this machine's threads; the last line of each
//! is one JSON object (SPEC §8).

use std::process::ExitCode;

use anyhow::{Context, anyhow};
use bridgevla_model::policy::bench::bench_chunk;
use bridgevla_model::qwen2_5_vl::bench::bench_prefix;
use bridgevla_model::qwen2_5_vl::config::Qwen25VlConfig;
use bridgevla_train::bench::bench_train_step;

use crate::args::BenchCommand;

fn vlm_preset(name: &str) -> anyhow::Result<Qwen25VlConfig> {
    Qwen25VlConfig::preset(name)
        .ok_or_else(|| anyhow!("unknown preset {name:?} (expected tiny, sim-s or bridge-4b)"))
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<ExitCode> {
    let device = bridgevla_model::default_device().context("opening the compute device")?;
    let json = match cmd {
        BenchCommand::Prefix(a) => {
            let r = bench_prefix(
                &vlm_preset(&a.preset)?,
                a.views,
                a.image_size,
                a.prompt_tokens,
                a.iters,
                &device,
            )?;
            serde_json::to_value(r)?
        }
        BenchCommand::Chunk(a) => serde_json::to_value(bench_chunk(&a.preset, a.iters, &device)?)?,
        BenchCommand::TrainStep(a) => serde_json::to_value(bench_train_step(
            &a.preset,
            a.batch,
            a.kv_repeat,
            a.iters,
            &device,
        )?)?,
    };
    println!("{json}");
    Ok(ExitCode::SUCCESS)
}
