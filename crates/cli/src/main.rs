//! `bridgevla`: the command-line front end. Parsing lives in `args`, each subcommand's behaviour in
//! `commands`, and the real work in the library crates (the simulated pipeline in `bridgevla-pipeline`);
//! `main` only runs and reports.

mod args;
mod commands;

use std::process::ExitCode;

use clap::Parser;

#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay`: -1 keeps freed pages instead of returning them to the kernel, which
/// would fault them back in, zeroed, on the next tensor of the same size.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

fn main() -> ExitCode {
    // SAFETY: sets a process-wide allocator option before any other thread exists.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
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
