//! Helpers shared by the CLI's end-to-end tests.

use std::path::Path;
use std::process::Command;

/// The `bridgevla` binary this test run built.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bridgevla"))
}

/// Runs `cmd`, fails the test with its stderr unless it succeeds, and returns its stdout.
pub fn ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `bridgevla sim collect --embodiment robot` of `episodes` per task of `tasks` (a comma list) into `out`.
pub fn collect_robot(out: &Path, tasks: &str, episodes: usize) {
    ok(bin()
        .args(["sim", "collect", "--embodiment", "robot", "--tasks", tasks])
        .args(["--episodes", &episodes.to_string(), "--out"])
        .arg(out));
}
