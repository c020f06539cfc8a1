//! The GPU checks (`cuda.rs`) are compiled only with `--features cuda`; a build without it reports
//! them as one `cuda` skip (`bridgevla_model::testing`), so a run that never built them says so and
//! `BRIDGEVLA_REQUIRE=cuda` fails it.

#[cfg(not(feature = "cuda"))]
#[test]
fn gpu_checks_are_built() {
    bridgevla_model::testing::report_skip(
        "cuda",
        "gpu_checks_are_built",
        "built without --features cuda: the GPU checks in crates/train/tests/cuda.rs did not run",
    );
}
