//! The GPU checks (`cuda.rs`) are compiled only with `--features cuda`; a build without it reports
//! them as one `cuda` skip (`bridgevla_model::testing`), so a run that never built them says so, and
//! `BRIDGEVLA_REQUIRE=cuda` fails it (checked here end to end, in a child process).

#[cfg(not(feature = "cuda"))]
#[test]
fn gpu_checks_are_built() {
    bridgevla_model::testing::report_skip(
        "cuda",
        "gpu_checks_are_built",
        "built without --features cuda: the GPU checks in crates/train/tests/cuda.rs did not run",
    );
}

#[cfg(not(feature = "cuda"))]
#[test]
fn a_required_category_turns_the_skip_into_a_failure() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("skips.txt");
    let run = |require: &str| {
        std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "gpu_checks_are_built", "--test-threads", "1"])
            .env("BRIDGEVLA_REQUIRE", require)
            .env("BRIDGEVLA_SKIP_LOG", &log)
            .output()
            .unwrap()
    };
    assert!(run("python,avx2").status.success(), "cuda is not required");
    let out = run("python,CUDA");
    let text = String::from_utf8_lossy(&out.stdout) + String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{text}");
    assert!(
        text.contains("`cuda` check could not run") && text.contains("--features cuda"),
        "{text}"
    );
    let logged = std::fs::read_to_string(&log).unwrap();
    let tags: Vec<&str> = logged.lines().map(|l| &l[..4]).collect();
    assert_eq!(tags, ["SKIP", "FAIL"], "{logged}");
}
