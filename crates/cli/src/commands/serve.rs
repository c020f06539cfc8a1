//! `bridgevla serve --checkpoint DIR [--host H] [--port P]`: the openpi-compatible policy server. On SIGTERM
//! or SIGINT it drains (requests in flight are answered, connections close with 1001) and exits 0.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use bridgevla_serve::{ModelPolicy, ServerConfig, TerminationSignals, spawn};

use crate::args::ServeArgs;

pub fn run(a: ServeArgs) -> anyhow::Result<ExitCode> {
    if !(a.drain_timeout_s.is_finite() && a.drain_timeout_s >= 0.0) {
        bail!(
            "--drain-timeout-s: {} is not a non-negative number of seconds",
            a.drain_timeout_s
        );
    }
    let device = bridgevla_model::default_device().context("opening the compute device")?;
    // A training run folder stands for its newest checkpoint.
    let checkpoint = bridgevla_train::trainer::resolve_checkpoint(&a.checkpoint)?;
    let policy = ModelPolicy::load(&checkpoint, &device)
        .map_err(|e| anyhow!(e))
        .context("loading the policy")?;
    // Before the port opens, so that a SIGTERM that follows a served request always drains.
    let signals = TerminationSignals::install().context("installing the SIGTERM / SIGINT handlers")?;
    let config = ServerConfig {
        max_connections: a.max_connections as usize,
        max_batch: a.max_batch as usize,
        drain_timeout: Duration::from_secs_f64(a.drain_timeout_s),
        ..ServerConfig::default()
    };
    let addr = format!("{}:{}", a.host, a.port);
    let server = spawn(&addr, policy, config).with_context(|| format!("listening on {addr}"))?;
    eprintln!(
        "serving {} on ws://{} (GET /healthz for health; SIGTERM drains and exits)",
        checkpoint.display(),
        server.local_addr
    );
    let signal = signals.wait();
    eprintln!("{signal}: draining (no new connections; requests in flight are answered)");
    let report = server.drain();
    eprintln!("drained: {report}");
    Ok(if report.finished {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
