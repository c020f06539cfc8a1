//! One entry point per subcommand. Each is small: it turns arguments into library calls.

use std::process::ExitCode;

use anyhow::bail;

use crate::args::{Cli, Command};

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Quickstart(_) => not_yet(
            "quickstart",
            "the quickstart issue (it needs sim, training and eval)",
        ),
        Command::Study(_) => not_yet("study", "the quickstart issue"),
        Command::Sim(_) => not_yet("sim collect", "the simulation issue"),
        Command::Init(_) => not_yet("init", "the policy issue"),
        Command::Train(_) => not_yet("train", "the training issue"),
        Command::Stats(_) => not_yet("stats", "the data-layer issue"),
        Command::Convert(_) => not_yet("convert", "the data-layer issue"),
        Command::Dataset(_) => not_yet("dataset", "the data-layer issue"),
        Command::Vlm(_) => not_yet("vlm generate", "the Qwen2.5-VL issue"),
        Command::Serve(_) => not_yet("serve", "the policy-server issue"),
        Command::Client(_) => not_yet("client", "the policy-server issue"),
        Command::Eval(_) => not_yet("eval", "the simulation issue"),
        Command::Bench(_) => not_yet("bench", "the model issues"),
    }
}

/// A subcommand whose implementation lands with a later issue: say so plainly and fail.
fn not_yet(name: &str, owner: &str) -> anyhow::Result<ExitCode> {
    bail!("`bridgevla {name}` is not implemented yet; it lands with {owner}")
}
