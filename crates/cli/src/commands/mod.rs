//! One entry point per subcommand. Each is small: it turns arguments into library calls.

use std::process::ExitCode;

use crate::args::{Cli, Command};

mod bench;
mod client;
mod convert;
mod dataset;
mod init;
mod open_loop;
mod quickstart;
mod serve;
mod sim;
mod stats;
mod train;
mod vlm;

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Quickstart(a) => quickstart::quickstart(a),
        Command::Study(a) => quickstart::study(a),
        Command::Sim(c) => sim::run(c),
        Command::Init(a) => init::run(a),
        Command::Train(a) => train::run(a),
        Command::Stats(a) => stats::run(a),
        Command::Convert(c) => convert::run(c),
        Command::Dataset(c) => dataset::run(c),
        Command::Vlm(c) => vlm::run(c),
        Command::Serve(a) => serve::run(a),
        Command::Client(a) => client::run(a),
        Command::Eval(a) => sim::eval_cmd(a),
        Command::Bench(c) => bench::run(c),
        Command::OpenLoop(a) => open_loop::run(a),
    }
}
