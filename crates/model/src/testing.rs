//! Support for tests, here and in other crates: which CPU kernel paths a test runs, and a record of
//! the ones it cannot run on this CPU instead of a silent early return.
//!
//! A skipped path is one line, `SKIP avx512: CPU lacks avx512f (gemm: packed_weights)`, written straight to
//! the process's stderr (the test harness captures only `eprintln!`, so `cargo test` shows the line
//! for passing tests too) and appended to the skip log: `$BRIDGEVLA_SKIP_LOG` if set, else
//! `$CARGO_TARGET_DIR/bridgevla-skips.txt`, else that file in the target folder above the test
//! binary. Each line is one `write` to a file opened with `O_APPEND`, so tests running in parallel
//! threads and processes do not interleave. `scripts/test.sh` empties the log before `cargo test`
//! and prints a summary of it afterwards.
//!
//! ```
//! use bridgevla_model::layers::cpu_kernels::CpuKernels;
//! use bridgevla_model::testing::kernels_to_test;
//! let paths = kernels_to_test("doc", &[CpuKernels::Portable]);
//! assert_eq!(paths, vec![CpuKernels::Portable]);
//! ```

use std::io::Write;
use std::path::PathBuf;

use crate::layers::cpu_kernels::CpuKernels;

/// The environment variable naming the skip log.
pub const SKIP_LOG_ENV: &str = "BRIDGEVLA_SKIP_LOG";

/// The skip log's path (see the module doc), or `None` when neither variable is set and the target
/// folder cannot be found from the running binary.
pub fn skip_log_path() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os(SKIP_LOG_ENV).filter(|p| !p.is_empty()) {
        return Some(PathBuf::from(p));
    }
    if let Some(dir) = std::env::var_os("CARGO_TARGET_DIR").filter(|p| !p.is_empty()) {
        return Some(PathBuf::from(dir).join("bridgevla-skips.txt"));
    }
    // A test binary sits at `<target>/<profile>/deps/<name>`.
    let exe = std::env::current_exe().ok()?;
    Some(exe.ancestors().nth(3)?.join("bridgevla-skips.txt"))
}

/// The running test binary's name without cargo's hash (`gemm` for `deps/gemm-3373d69597dfe2f5`).
fn binary_name() -> String {
    let exe = std::env::current_exe().ok();
    let stem = exe
        .as_deref()
        .and_then(|p| p.file_stem())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match stem.rsplit_once('-') {
        Some((name, hash)) if hash.chars().all(|c| c.is_ascii_hexdigit()) => name.to_string(),
        _ => stem,
    }
}

/// Reports that `test` did not run `what` for `reason`: one `SKIP {what}: {reason} ({binary}:
/// {test})` line on stderr and in the skip log. A log that cannot be written is reported on stderr,
/// not a failure.
pub fn report_skip(test: &str, what: &str, reason: &str) {
    let line = format!("SKIP {what}: {reason} ({}: {test})\n", binary_name());
    // One write of the whole line, past the harness's capture.
    let _ = std::io::stderr().write_all(line.as_bytes());
    let Some(path) = skip_log_path() else {
        return;
    };
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| f.write_all(line.as_bytes()));
    if let Err(e) = written {
        let _ = writeln!(std::io::stderr(), "skip log {}: {e}", path.display());
    }
}

/// The paths of `wanted` that this CPU runs, in the order given; each one it lacks is reported with
/// [`report_skip`] as `SKIP <path>: CPU lacks <feature> (<test>)`.
pub fn kernels_to_test(test: &str, wanted: &[CpuKernels]) -> Vec<CpuKernels> {
    wanted
        .iter()
        .copied()
        .filter(|k| match k.missing_feature() {
            None => true,
            Some(missing) => {
                report_skip(test, k.name(), &format!("CPU lacks {missing}"));
                false
            }
        })
        .collect()
}
