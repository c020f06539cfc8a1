//! A checkpoint on the ALOHA scenes, end to end: one rendered expert episode of transfer-cube
//! (`sim collect`), a few steps of the committed `aloha_bc_tiny.toml` on it (`train`), then `eval
//! --checkpoint RUN --tasks aloha_transfer_cube`; a checkpoint is refused on tasks at another rate than its
//! `action_hz`, both ways.

use std::path::Path;

use serde_json::Value;

mod common;
use common::{bin, collect_robot, ok};

/// The gym-aloha assets are there, else the skip is reported (as the simulator's ALOHA tests do).
fn have_assets(test: &str) -> bool {
    let dir = bridgevla_sim::aloha::AssetDir::locate();
    if !dir.present() {
        let reason = format!("the gym-aloha assets are not at {}", dir.path().display());
        bridgevla_model::testing::report_skip("aloha", test, &reason);
    }
    dir.present()
}

#[test]
fn a_checkpoint_trained_at_50_hz_runs_the_aloha_evaluation_and_another_rate_is_refused() {
    if !have_assets("a_checkpoint_trained_at_50_hz_runs_the_aloha_evaluation_and_another_rate_is_refused") {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let data = dir.join("aloha");
    collect_robot(&data, "aloha_transfer_cube", 1);
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes/sim/aloha_bc_tiny.toml");
    let recipe = dir.join("recipe.toml");
    let run = dir.join("run");
    std::fs::write(
        &recipe,
        format!(
            "base = {base:?}\nout = {run:?}\nsteps = 2\nbatch_size = 2\nkv_repeat = 1\nnorm_stats = \"\"\n\
             [checkpoint]\nevery = 2\n[[data]]\npath = {data:?}\n",
            base = base.display().to_string(),
            run = run.display().to_string(),
            data = data.display().to_string(),
        ),
    )
    .unwrap();
    ok(bin().arg("train").arg("--config").arg(&recipe));

    let eval = |checkpoint: &Path| {
        bin()
            .args(["eval", "--tasks", "aloha_transfer_cube", "--trials", "1"])
            .args(["--execute-steps", "10", "--json", "--checkpoint"])
            .arg(checkpoint)
            .arg("--out")
            .arg(dir.join("eval"))
            .output()
            .unwrap()
    };
    let out = eval(&run);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let report: Value = serde_json::from_str(text.lines().last().unwrap_or_default()).unwrap();
    assert_eq!(report["policy"], "run", "{report}");
    let trials = report["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 1, "{report}");
    assert_eq!(trials[0]["task"], "aloha_transfer_cube");
    // Two steps of training do not move the cube: the trial runs to the episode's 400 frames.
    assert_eq!(trials[0]["success"], false, "{report}");
    assert_eq!(trials[0]["frames"], 400, "{report}");

    // Our tasks run at 15 Hz: the 50 Hz checkpoint is refused there.
    let out = bin()
        .args(["eval", "--tasks", "open_drawer", "--trials", "1", "--checkpoint"])
        .arg(&run)
        .arg("--out")
        .arg(dir.join("eval15"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("action_hz = 50") && err.contains("15 Hz"),
        "{err}"
    );

    // The same recipe at the benchmark's 15 Hz: its checkpoint is refused, naming both rates.
    let run15 = dir.join("run15");
    ok(bin()
        .arg("train")
        .arg("--config")
        .arg(&recipe)
        .args(["--set", "action_hz=15"])
        .arg("--set")
        .arg(format!("out={:?}", run15.display().to_string())));
    let out = eval(&run15);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("action_hz = 15") && err.contains("50 Hz"), "{err}");
}
