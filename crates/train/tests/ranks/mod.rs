//! Launching the test binary itself as the ranks of a local job: each rank runs the test `worker` with
//! `RANK`/`WORLD_SIZE`/`MASTER_PORT` set and `env_key` naming the file it writes its result to.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};

/// Runs `world` ranks of `worker` to completion (asserting each succeeded), set up as in [`spawn_ranks`];
/// the files they wrote, by rank.
pub fn run_ranks(
    worker: &str,
    env_key: &str,
    world: usize,
    dir: &Path,
    configure: impl Fn(usize, &mut Command),
) -> Vec<PathBuf> {
    spawn_ranks(worker, env_key, world, dir, configure)
        .into_iter()
        .map(|(mut child, out)| {
            assert!(child.wait().unwrap().success(), "a rank failed");
            out
        })
        .collect()
}

/// Starts `world` ranks of `worker`, rank r's command set up further by `configure(r, command)`; the
/// children and the files they will write, by rank.
pub fn spawn_ranks(
    worker: &str,
    env_key: &str,
    world: usize,
    dir: &Path,
    configure: impl Fn(usize, &mut Command),
) -> Vec<(Child, PathBuf)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let exe = std::env::current_exe().unwrap();
    std::fs::create_dir_all(dir).unwrap();
    (0..world)
        .map(|rank| {
            let out = dir.join(format!("rank{rank}.json"));
            let mut c = Command::new(&exe);
            c.args(["--exact", worker, "--nocapture"])
                .env(env_key, &out)
                .env("RANK", rank.to_string())
                .env("WORLD_SIZE", world.to_string())
                .env("MASTER_ADDR", "127.0.0.1")
                .env("MASTER_PORT", port.to_string());
            configure(rank, &mut c);
            (c.spawn().unwrap(), out)
        })
        .collect()
}
