//! The command-line tree of SPEC §8: every stable subcommand and flag is there and documented.

use std::process::Command;

fn bridgevla(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bridgevla"))
        .args(args)
        .output()
        .expect("run bridgevla")
}

fn help(args: &[&str]) -> String {
    let out = bridgevla(args);
    assert!(
        out.status.success(),
        "{args:?} --help failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn top_level_help_lists_every_subcommand() {
    let text = help(&["--help"]);
    for cmd in [
        "quickstart",
        "study",
        "sim",
        "init",
        "train",
        "stats",
        "convert",
        "dataset",
        "vlm",
        "serve",
        "client",
        "eval",
        "bench",
    ] {
        assert!(
            text.lines().any(|l| l.trim_start().starts_with(cmd)),
            "`{cmd}` missing from --help:\n{text}"
        );
    }
}

#[test]
fn stable_flags_are_documented() {
    let cases: &[(&[&str], &[&str])] = &[
        (&["quickstart", "--help"], &["--out"]),
        (&["study", "--help"], &["--out", "--scale", "small", "full"]),
        (
            &["sim", "collect", "--help"],
            &[
                "--embodiment",
                "--tasks",
                "--episodes",
                "--out",
                "human_lab",
                "human_wild",
            ],
        ),
        (&["init", "--help"], &["--preset", "--vlm", "--out"]),
        (&["train", "--help"], &["--config", "--set", "--resume"]),
        (&["stats", "--help"], &["--config"]),
        (&["convert", "--help"], &["egodex", "lerobot"]),
        (
            &["dataset", "actions", "--help"],
            &["--episode", "--frame", "--horizon", "--json", "--action-hz"],
        ),
        (
            &["vlm", "generate", "--help"],
            &["--model", "--image", "--prompt", "--max-new-tokens", "--json"],
        ),
        (&["serve", "--help"], &["--checkpoint", "--host", "--port"]),
        (
            &["client", "--help"],
            &["--server", "--replay", "--episode", "--max-requests", "--json"],
        ),
        (
            &["bench", "serve", "--help"],
            &["--preset", "--requests", "--clients", "--python", "--json"],
        ),
        (
            &["eval", "--help"],
            &[
                "--checkpoint",
                "--tasks",
                "--trials",
                "--layout-seed",
                "--protocol",
                "paper",
                "--json",
            ],
        ),
        (
            &["bench", "prefix", "--help"],
            &[
                "--preset",
                "--views",
                "--image-size",
                "--prompt-tokens",
                "--iters",
                "--json",
            ],
        ),
        (&["bench", "chunk", "--help"], &["--preset", "--iters", "--json"]),
        (
            &["bench", "train-step", "--help"],
            &["--preset", "--batch", "--iters", "--json"],
        ),
        (
            &["bench", "memory", "--help"],
            &[
                "--preset",
                "--batch",
                "--precision",
                "--world-size",
                "--checkpointing",
                "--lora",
                "--json",
            ],
        ),
    ];
    for (args, flags) in cases {
        let text = help(args);
        for flag in *flags {
            assert!(
                text.contains(flag),
                "`bridgevla {}` does not document {flag}:\n{text}",
                args.join(" ")
            );
        }
    }
}

#[test]
fn bad_arguments_fail_with_a_message() {
    let out = bridgevla(&[
        "sim",
        "collect",
        "--embodiment",
        "octopus",
        "--tasks",
        "x",
        "--episodes",
        "1",
        "--out",
        "x",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("octopus"));
    // Recovery demonstrations are for the robot, and a negative temperature means nothing.
    let out = bridgevla(&[
        "sim",
        "collect",
        "--embodiment",
        "human_lab",
        "--tasks",
        "open_drawer",
        "--episodes",
        "1",
        "--perturb",
        "--out",
        "x",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("robot embodiment"));
    let out = bridgevla(&["eval", "--checkpoint", "x", "--noise-scale=-1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--noise-scale"));
}

/// `eval --json`'s last line is the report; `--layout-seed` and `--protocol` reach it.
#[test]
fn eval_with_the_experts_reports_its_layouts_as_json() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().to_str().unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--checkpoint",
            "expert",
            "--tasks",
            "open_drawer",
            "--trials",
            "2",
            "--out",
            out_dir,
            "--json",
        ];
        args.extend(extra);
        let out = bridgevla(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        let last = text.lines().last().unwrap_or_default().to_string();
        serde_json::from_str::<serde_json::Value>(&last).unwrap_or_else(|e| panic!("{e}: {text}"))
    };
    let random = run(&["--layout-seed", "3"]);
    assert_eq!(random["protocol"], "random");
    assert_eq!(random["layout_seed"], 3);
    assert_eq!(random["trials_per_task"], 2);
    assert!(random["trials"][0]["scene"].is_null());
    assert_eq!(
        random["tasks"][0]["success_ci95"].as_array().map(Vec::len),
        Some(2)
    );
    let paper = run(&["--protocol", "paper"]);
    assert_eq!(paper["protocol"], "paper");
    assert_eq!(paper["trials"][0]["scene"], 0);
    assert_eq!(paper["trials"][1]["scene"], 1);
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).unwrap()).unwrap();
    assert_eq!(results["evaluations"][0]["layout_seed"], 0);
    assert_eq!(results["evaluations"][0]["protocol"], "paper");
}

#[test]
fn bench_memory_prints_its_prediction_as_the_last_line() {
    let out = bridgevla(&[
        "bench", "memory", "--preset", "tiny", "--batch", "2", "--lora", "4",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(text.contains("peak per rank"), "no table:\n{text}");
    let last = text.lines().last().unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {text}"));
    let b = &v["breakdown"];
    let parts = [
        "weights",
        "master_weights",
        "moments",
        "gradients",
        "activations",
        "workspace",
    ];
    let sum: u64 = parts.iter().map(|k| b[k].as_u64().unwrap()).sum();
    assert_eq!(v["peak_bytes"].as_u64(), Some(sum));
    assert!(v["cpu"].is_string() && v["kernels"].is_string(), "{v}");
    // Every option asked for (LoRA, f32 at world size 1) is what the trainer runs.
    assert_eq!(v["modelled_only"], serde_json::json!([]));
    let bad = bridgevla(&[
        "bench",
        "memory",
        "--preset",
        "tiny",
        "--batch",
        "2",
        "--world-size",
        "0",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--world-size"));
}

/// ALOHA tasks (50 Hz) and the benchmark's (15 Hz) cannot share one dataset or evaluation run.
#[test]
fn mixing_aloha_and_benchmark_tasks_is_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().to_str().unwrap();
    for args in [
        &[
            "sim",
            "collect",
            "--embodiment",
            "robot",
            "--tasks",
            "aloha_transfer_cube,open_drawer",
            "--episodes",
            "1",
            "--out",
            out_dir,
        ][..],
        &[
            "eval",
            "--checkpoint",
            "expert",
            "--tasks",
            "open_drawer,aloha_insertion",
            "--out",
            out_dir,
        ][..],
    ] {
        let out = bridgevla(args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("different rates"), "{args:?}: {err}");
    }
}
