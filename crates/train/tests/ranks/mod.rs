//! Launching the test binary itself as the ranks of a local job: each rank runs the test `worker` with
//! `RANK`/`WORLD_SIZE`/`MASTER_PORT` set and `env_key` naming the file it writes its result to.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `world` ranks of `worker` to completion (asserting each succeeded); the files they wrote, by rank.
pub fn run_ranks(worker: &str, env_key: &str, world: usize, dir: &Path) -> Vec<PathBuf> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let exe = std::env::current_exe().unwrap();
    let children: Vec<_> = (0..world)
        .map(|rank| {
            let out = dir.join(format!("rank{rank}.json"));
            let child = Command::new(&exe)
                .args(["--exact", worker, "--nocapture"])
                .env(env_key, &out)
                .env("RANK", rank.to_string())
                .env("WORLD_SIZE", world.to_string())
                .env("MASTER_ADDR", "127.0.0.1")
                .env("MASTER_PORT", port.to_string())
                .spawn()
                .unwrap();
            (child, out)
        })
        .collect();
    children
        .into_iter()
        .map(|(mut child, out)| {
            assert!(child.wait().unwrap().success(), "a rank failed");
            out
        })
        .collect()
}
