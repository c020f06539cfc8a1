//! Support for tests, here and in other crates: one record of every optional check a test could not
//! run here (a CPU kernel path, openpi's Python client, a GPU), instead of a silent early return, and
//! a switch that turns such a skip into a failure where the check must run.
//!
//! A skip is one line, `SKIP <category>: <reason> (<binary>: <test>)` (for example `SKIP avx512: CPU
//! lacks avx512f (gemm: packed_weights)`), written straight to the process's stderr (the test harness
//! captures only `eprintln!`, so `cargo test` shows the line for passing tests too) and appended to
//! the skip log: `$BRIDGEVLA_SKIP_LOG` if set, else `$CARGO_TARGET_DIR/bridgevla-skips.txt`, else that
//! file in the target folder above the test binary. Each line is one `write` to a file opened with
//! `O_APPEND`, so tests running in parallel threads and processes do not interleave.
//!
//! Categories are short lower-case names: a kernel path's name (`avx2`, `avx512`), `python` (an
//! interpreter with `openpi-client`), `cuda` (a GPU, or a build with `--features cuda`), `multi-gpu`.
//! `BRIDGEVLA_REQUIRE` is a comma list of them (any case, `all` for every one): a skip of a listed
//! category is logged as `FAIL` instead of `SKIP` and fails the test with a message that says what was
//! required and why it could not run. `scripts/test.sh` sets it for what `scripts/setup.sh` installs
//! and the CPU features `/proc/cpuinfo` lists, and prints a summary of the log grouped by reason.
//!
//! ```
//! use bridgevla_model::layers::cpu_kernels::CpuKernels;
//! use bridgevla_model::testing::{is_required, kernels_to_test};
//! let paths = kernels_to_test("doc", &[CpuKernels::Portable]);
//! assert_eq!(paths, vec![CpuKernels::Portable]);
//! assert!(is_required("python, AVX2", "avx2"));
//! assert!(!is_required("python", "cuda"));
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::layers::cpu_kernels::CpuKernels;

/// The environment variable naming the skip log.
pub const SKIP_LOG_ENV: &str = "BRIDGEVLA_SKIP_LOG";

/// The environment variable listing the categories that must not be skipped.
pub const REQUIRE_ENV: &str = "BRIDGEVLA_REQUIRE";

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

/// Whether the comma list `require` (a `BRIDGEVLA_REQUIRE` value) names `category`, or is `all`.
pub fn is_required(require: &str, category: &str) -> bool {
    require
        .split(',')
        .map(str::trim)
        .any(|c| c.eq_ignore_ascii_case(category) || c.eq_ignore_ascii_case("all"))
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

/// Appends one line to the skip log; a log that cannot be written is reported on stderr, not a
/// failure.
fn append_to_log(path: &Path, line: &str) {
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| f.write_all(line.as_bytes()));
    if let Err(e) = written {
        let _ = writeln!(std::io::stderr(), "skip log {}: {e}", path.display());
    }
}

/// The log line of a skip (`FAIL` instead of `SKIP` when it is required).
fn skip_line(category: &str, test: &str, reason: &str, required: bool) -> String {
    let tag = if required { "FAIL" } else { "SKIP" };
    format!("{tag} {category}: {reason} ({}: {test})\n", binary_name())
}

/// Why a required check that could not run fails its test.
fn required_message(category: &str, test: &str, reason: &str, require: &str) -> String {
    format!(
        "{test}: the `{category}` check could not run ({reason}), and {REQUIRE_ENV}={require:?} \
         requires it; install what it needs (scripts/setup.sh) or remove `{category}` from {REQUIRE_ENV}"
    )
}

/// Reports that `test` did not run its optional check of `category` (see the module doc) for
/// `reason`: one line on stderr and in the skip log.
///
/// # Panics
/// When `BRIDGEVLA_REQUIRE` names `category`: the skip fails the calling test, with the reason.
pub fn report_skip(category: &str, test: &str, reason: &str) {
    let require = std::env::var(REQUIRE_ENV).unwrap_or_default();
    let required = is_required(&require, category);
    let line = skip_line(category, test, reason, required);
    // One write of the whole line, past the harness's capture.
    let _ = std::io::stderr().write_all(line.as_bytes());
    if let Some(log) = skip_log_path() {
        append_to_log(&log, &line);
    }
    if required {
        panic!("{}", required_message(category, test, reason, &require));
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
                report_skip(k.name(), test, &format!("CPU lacks {missing}"));
                false
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::{append_to_log, is_required, required_message, skip_line};

    #[test]
    fn the_require_list_is_a_comma_list_of_categories_in_any_case() {
        assert!(is_required("python,avx2", "python"));
        assert!(is_required(" python , AVX512 ", "avx512"));
        assert!(is_required("all", "cuda"));
        assert!(!is_required("", "python"));
        assert!(!is_required("avx512", "avx2"));
        // A prefix is not a match.
        assert!(!is_required("avx", "avx2"));
    }

    #[test]
    fn a_required_skip_is_logged_as_a_failure_with_its_reason() {
        // This process's own file, not the run's skip log (these skips are made up).
        let log = std::env::temp_dir().join(format!("bridgevla-skip-test-{}.txt", std::process::id()));
        let _ = std::fs::remove_file(&log);
        append_to_log(&log, &skip_line("cuda", "t1", "no GPU", false));
        append_to_log(&log, &skip_line("python", "t2", "no openpi-client", true));
        let text = std::fs::read_to_string(&log).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(lines[0].starts_with("SKIP cuda: no GPU (") && lines[0].ends_with(": t1)"));
        assert!(lines[1].starts_with("FAIL python: no openpi-client ("));
        std::fs::remove_file(&log).unwrap();
        let msg = required_message("python", "t2", "no openpi-client", "python,avx2");
        assert!(
            msg.contains("t2") && msg.contains("`python`") && msg.contains("no openpi-client"),
            "{msg}"
        );
    }
}
