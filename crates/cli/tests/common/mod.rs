//! Helpers shared by the CLI's end-to-end tests.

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
