//! The fuzz target's corpus as ordinary tests: every seed in `fuzz/seeds/decode_request` (crashes the
//! fuzzer found are kept there as `regression-*` files) and any crash in a local
//! `fuzz/artifacts/decode_request` goes through the same path as `fuzz/fuzz_targets/decode_request.rs`
//! (msgpack decode, request validation, re-encode, validate again), so CI replays them without the
//! nightly toolchain the fuzzer needs. Each must end in `Ok` or an error with a message, never a panic.

use std::path::{Path, PathBuf};

use bridgevla_serve::{Observation, wire};

/// What the fuzz target checks for one input: `Ok(true)` when it validates and round-trips, `Ok(false)`
/// when it is rejected with a message, `Err` naming what broke.
fn check(data: &[u8]) -> Result<bool, String> {
    let value = match wire::decode(data) {
        Ok(v) => v,
        Err(e) => return non_empty(e.to_string()),
    };
    let obs = match Observation::from_request(&value) {
        Ok(o) => o,
        Err(e) => return non_empty(e.to_string()),
    };
    let bytes =
        wire::encode(&obs.to_request()).map_err(|e| format!("a validated request does not encode: {e}"))?;
    let back = wire::decode(&bytes).map_err(|e| format!("our own frame does not decode: {e}"))?;
    let again = Observation::from_request(&back)
        .map_err(|e| format!("a re-encoded valid request is refused: {e}"))?;
    // Pose quaternions are normalized and re-sent as f32, so only their presence is compared.
    let same = again.head == obs.head
        && again.left_wrist == obs.left_wrist
        && again.right_wrist == obs.right_wrist
        && again.prompt == obs.prompt
        && again.eef_pose.is_some() == obs.eef_pose.is_some()
        && again.return_wrist3d == obs.return_wrist3d
        && again.prev_actions == obs.prev_actions
        && again.delay == obs.delay
        && (obs.prev_actions.is_none() || again.inpaint == obs.inpaint);
    if same {
        Ok(true)
    } else {
        Err("the re-encoded request validates to a different observation".into())
    }
}

fn non_empty(message: String) -> Result<bool, String> {
    if message.trim().is_empty() {
        Err("rejected with an empty error message".into())
    } else {
        Ok(false)
    }
}

fn files_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

fn fuzz_dir(sub: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz")
        .join(sub)
        .join("decode_request")
}

/// Feeds one file, turning a panic into a failure that names the file.
fn replay(path: &Path) -> bool {
    let data = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    match std::panic::catch_unwind(|| check(&data)) {
        Ok(Ok(valid)) => valid,
        Ok(Err(e)) => panic!("{}: {e}", path.display()),
        Err(_) => panic!("{}: the request path panicked", path.display()),
    }
}

#[test]
fn every_fuzz_seed_decodes_or_is_refused_without_a_panic() {
    let seeds = files_in(&fuzz_dir("seeds"));
    assert!(seeds.len() >= 3, "fuzz seeds missing: {seeds:?}");
    for path in &seeds {
        let valid = replay(path);
        // The plain seeds are valid requests the fuzzer mutates from: one that no longer validates
        // means the corpus has gone stale against the protocol. `regression-*` seeds are inputs that
        // once crashed the target; refusing them is fine.
        let regression = path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with("regression-"));
        assert!(
            valid || regression,
            "{}: a plain seed no longer validates",
            path.display()
        );
    }
}

#[test]
fn every_local_fuzz_crash_is_replayed() {
    // Crashes are written under fuzz/artifacts (ignored by git); a fixed one is copied into seeds/ as
    // `regression-*`. Whatever is here on this machine must not panic any more.
    for path in files_in(&fuzz_dir("artifacts")) {
        replay(&path);
    }
}

#[test]
fn truncations_of_each_seed_are_refused_without_a_panic() {
    // Cut mid-stream, every prefix of a valid request: the decoder must say so, not panic or accept.
    for path in files_in(&fuzz_dir("seeds")) {
        let data = std::fs::read(&path).unwrap();
        for n in 0..data.len() {
            let got = std::panic::catch_unwind(|| check(&data[..n]));
            match got {
                Ok(Ok(false)) => {}
                Ok(Ok(true)) => panic!("{}: the first {n} bytes validate", path.display()),
                Ok(Err(e)) => panic!("{}, first {n} bytes: {e}", path.display()),
                Err(_) => panic!("{}, first {n} bytes: panicked", path.display()),
            }
        }
    }
}
