//! `bridgevla`: the command-line front end. Parsing lives in `args`, each subcommand's behaviour in
//! `commands`, and the real work in the library crates; `main` only runs and reports.

mod args;
mod checkpoint_policy;
mod commands;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = args::Cli::parse();
    match commands::run(args) {
        Ok(code) => code,
        Err(err) => {
            // `{:#}` prints the whole context chain on one line: "loading ckpt/config.json: missing field ...".
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
