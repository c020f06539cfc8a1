//! The learning test (not timed): a `tiny` policy trained from its initialisation for 300 steps on two
//! robot demonstrations (two tasks, one per arm) must bring its open-loop error on them (`bridgevla
//! open-loop`: mean translation error over every step and both arms, gripper agreement) down to at most
//! 1/FACTOR of the initialisation's translation error with the grippers right at least `GRIP_FIT` of the
//! time; the same run with shuffled targets (views paired with other samples' actions, so only the
//! marginal can be learned) must not: its grippers stay below `GRIP_SHUFFLED` and its translation error
//! above the fitted policy's.

use std::path::{Path, PathBuf};

use serde_json::Value;

mod common;
use common::{bin, collect_robot, ok};

/// Measured on an AMD EPYC (Zen 3, AVX2; the same bits in the release and test builds): initialisation
/// 12.3 cm; fitted 3.4 cm (3.6×), grippers 97.6 %; shuffled 4.5 cm (2.75×), grippers 74.3 %. The thresholds leave room on either side for other CPUs'
/// rounding, which changes the training trajectory.
const FACTOR: f64 = 2.5;
const GRIP_FIT: f64 = 0.9;
const GRIP_SHUFFLED: f64 = 0.85;

fn recipe(dir: &Path, name: &str, data: &Path, init: &Path, shuffle: bool) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    let text = format!(
        r#"name = "{name}"
preset = "tiny"
out = {out:?}
seed = 0
steps = 300
batch_size = 8
kv_repeat = 2
supervise = ["eef6d", "gripper"]
normalization = "per_step"
shuffle_targets = {shuffle}
log_every = 50
binding = {{ predict = 1.0, include = 0.0, substitute = 0.0 }}
[init]
checkpoint = {init:?}
[optim]
lr = 1e-3
warmup_steps = 20
end_lr = 1e-4
[checkpoint]
every = 300
[[data]]
path = {data:?}
"#,
        out = dir.join(name).display().to_string(),
        init = init.display().to_string(),
        data = data.display().to_string(),
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// (translation error, gripper agreement)
fn open_loop(checkpoint: &Path, data: &Path) -> (f64, f64) {
    let out = ok(bin()
        .args(["open-loop", "--stride", "2", "--json", "--checkpoint"])
        .arg(checkpoint)
        .arg("--dataset")
        .arg(data));
    let v: Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    (
        v["translation_m"].as_f64().unwrap(),
        v["gripper_accuracy"].as_f64().unwrap(),
    )
}

#[test]
fn a_tiny_policy_fits_its_demonstrations_and_a_shuffled_control_does_not() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let data = dir.join("robot");
    collect_robot(&data, "close_microwave,bowl_into_microwave", 1);
    let init = dir.join("init");
    ok(bin().args(["init", "--preset", "tiny", "--out"]).arg(&init));

    let fit = recipe(dir, "fit", &data, &init, false);
    let shuffled = recipe(dir, "shuffled", &data, &init, true);
    ok(bin().arg("train").arg("--config").arg(&fit));
    ok(bin().arg("train").arg("--config").arg(&shuffled));

    // The initialisation unnormalizes with the run's statistics, as the trained policy does.
    std::fs::copy(dir.join("fit/norm_stats.json"), init.join("norm_stats.json")).unwrap();
    let (e0, _) = open_loop(&init, &data);
    let (e_fit, g_fit) = open_loop(&dir.join("fit"), &data);
    let (e_shuffled, g_shuffled) = open_loop(&dir.join("shuffled"), &data);
    eprintln!(
        "open-loop translation error: init {:.2} cm, fitted {:.2} cm ({:.1}×, grippers {:.1} %), \
         shuffled {:.2} cm ({:.1}×, grippers {:.1} %)",
        100.0 * e0,
        100.0 * e_fit,
        e0 / e_fit,
        100.0 * g_fit,
        100.0 * e_shuffled,
        e0 / e_shuffled,
        100.0 * g_shuffled
    );
    assert!(e_fit * FACTOR <= e0, "fitted {e_fit} vs init {e0}");
    assert!(g_fit >= GRIP_FIT, "fitted grippers {g_fit}");
    assert!(g_shuffled < GRIP_SHUFFLED, "shuffled grippers {g_shuffled}");
    assert!(e_fit < e_shuffled, "fitted {e_fit} vs shuffled {e_shuffled}");

    // Real-time chunking in the loop, on a per-step checkpoint: each remainder (fewer steps than the
    // statistics cover) is normalized as the first steps of the next chunk.
    let text = ok(bin()
        .args([
            "eval",
            "--tasks",
            "close_microwave",
            "--trials",
            "1",
            "--protocol",
            "train",
        ])
        .args(["--inpaint", "soft", "--json", "--checkpoint"])
        .arg(dir.join("fit"))
        .arg("--out")
        .arg(dir.join("eval")));
    let report: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or_default()).unwrap();
    assert_eq!(report["trials"].as_array().map(Vec::len), Some(1), "{report}");

    // DAgger takeovers of the fitted policy on its training layout: a dataset of the expert's
    // corrections, one episode per successful takeover (every 30 frames of a plan of about 120).
    let text = ok(bin()
        .args(["sim", "dagger", "--tasks", "close_microwave", "--episodes", "1"])
        .args(["--every", "30", "--window", "8", "--checkpoint"])
        .arg(dir.join("fit"))
        .arg("--out")
        .arg(dir.join("dagger")));
    let summary: Value = serde_json::from_str(text.lines().last().unwrap_or_default()).unwrap();
    let episodes = summary["episodes"].as_u64().unwrap();
    let tried =
        episodes + summary["skipped"].as_u64().unwrap() + summary["solved_by_policy"].as_u64().unwrap();
    assert!((1..=4).contains(&tried), "{summary}");
    let info: Value =
        serde_json::from_str(&ok(bin().args(["dataset", "info"]).arg(dir.join("dagger")))).unwrap();
    assert_eq!(info["episodes"].as_u64(), Some(episodes), "{info}");
    assert_eq!(info["source_kind"], "robot", "{info}");
    assert!(info["frames"].as_u64().unwrap() <= 8 * episodes, "{info}");
}
