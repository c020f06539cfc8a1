//! `bridgevla serve --checkpoint DIR [--host H] [--port P]`: the openpi-compatible policy server.

use std::process::ExitCode;

use anyhow::{Context, anyhow};
use bridgevla_serve::{ModelPolicy, ServerConfig, spawn};

use crate::args::ServeArgs;

pub fn run(a: ServeArgs) -> anyhow::Result<ExitCode> {
    let device = bridgevla_model::default_device().context("opening the compute device")?;
    // A training run folder stands for its newest checkpoint.
    let checkpoint = bridgevla_train::trainer::resolve_checkpoint(&a.checkpoint)?;
    let policy = ModelPolicy::load(&checkpoint, &device)
        .map_err(|e| anyhow!(e))
        .context("loading the policy")?;
    let addr = format!("{}:{}", a.host, a.port);
    let server =
        spawn(&addr, policy, ServerConfig::default()).with_context(|| format!("listening on {addr}"))?;
    eprintln!(
        "serving {} on ws://{} (GET /healthz for health)",
        checkpoint.display(),
        server.local_addr
    );
    server.wait();
    Ok(ExitCode::SUCCESS)
}
