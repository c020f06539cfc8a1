//! One entry point per subcommand. Each is small: it turns arguments into library calls.

use std::process::ExitCode;

use anyhow::bail;

use crate::args::{Cli, Command};

mod bench;
mod client;
mod convert;
mod dataset;
mod init;
mod serve;
mod sim;
mod stats;
mod vlm;

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Quickstart(_) => not_yet(
            "quickstart",
            "the quickstart issue (it needs sim, training and eval)",
        ),
        Command::Study(_) => not_yet("study", "the quickstart issue"),
        Command::Sim(c) => sim::run(c),
        Command::Init(a) => init::run(a),
        Command::Train(_) => not_yet("train", "the training issue"),
        Command::Stats(a) => stats::run(a),
        Command::Convert(c) => convert::run(c),
        Command::Dataset(c) => dataset::run(c),
        Command::Vlm(c) => vlm::run(c),
        Command::Serve(a) => serve::run(a),
        Command::Client(a) => client::run(a),
        Command::Eval(a) => sim::eval_cmd(a),
        Command::Bench(c) => bench::run(c),
    }
}

/// A subcommand whose implementation lands with a later issue: say so plainly and fail.
fn not_yet(name: &str, owner: &str) -> anyhow::Result<ExitCode> {
    bail!("`bridgevla {name}` is not implemented yet; it lands with {owner}")
}
