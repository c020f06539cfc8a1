//! `bridgevla quickstart` end to end at its smoke scale (`tiny`, seconds): simulated data, Stage I → II → III
//! and the pick-and-place baseline, closed-loop evaluation, a round of on-policy corrections of Stage III,
//! `report.md` and `results.json` in SPEC §8's format; a second run with the same folder resumes instead of
//! starting over.

use std::process::Command;

use serde_json::Value;

fn quickstart(out: &std::path::Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_bridgevla"))
        .args(["quickstart", "--smoke", "--out"])
        .arg(out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "quickstart failed:\n{err}");
    err
}

#[test]
fn quickstart_runs_end_to_end_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("qs");
    quickstart(&out);
    let results: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let evals = results["evaluations"].as_array().unwrap();
    let names: std::collections::BTreeSet<&str> = evals.iter().map(|e| e["name"].as_str().unwrap()).collect();
    assert_eq!(
        names.into_iter().collect::<Vec<_>>(),
        [
            "pick_place_only",
            "stage2_cotrain",
            "stage3_fewshot",
            "stage3_fewshot_dagger1"
        ]
    );
    for e in evals {
        for key in [
            "name",
            "stage",
            "task",
            "group",
            "success",
            "progress",
            "trials",
            "layout_seed",
            "success_ci95",
        ] {
            assert!(e.get(key).is_some(), "{e} lacks {key}");
        }
        for key in ["success", "progress"] {
            let v = e[key].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{key} = {v}");
        }
        assert!(["II", "III"].contains(&e["stage"].as_str().unwrap()));
    }
    assert!(
        evals
            .iter()
            .any(|e| e["task"] == "open_drawer" && e["stage"] == "III")
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "Main results",
        "open_drawer",
        "pick_place",
        "Training losses",
        "Wall time",
    ] {
        assert!(report.contains(needle), "report lacks {needle}:\n{report}");
    }
    for run in [
        "stage1_human",
        "stage2_cotrain",
        "stage3_fewshot",
        "pick_place_only",
    ] {
        assert!(
            out.join("runs/sim").join(run).join("loss.png").exists(),
            "{run} has no loss plot"
        );
    }
    // The recipes in the folder are the committed ones: a user can rerun any stage from them.
    assert!(out.join("recipes/sim/stage2_cotrain.toml").exists());

    // The DAgger round took over Stage III on the few-shot layouts, trained on from it with its takeovers,
    // and is a rung of the ladder and a row of its own table.
    let takeovers = out.join("data/sim/stage3_fewshot_takeovers1");
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("data/sim/stage3_fewshot_takeovers1.done")).unwrap(),
    )
    .unwrap();
    let kept = summary["episodes"].as_u64().unwrap();
    assert!(kept + summary["skipped"].as_u64().unwrap() > 0, "{summary}");
    assert!(takeovers.join("meta/info.json").exists());
    let recipe = std::fs::read_to_string(out.join("runs/sim/stage3_fewshot_dagger1/recipe.toml")).unwrap();
    assert!(
        recipe.contains("runs/sim/stage3_fewshot\""),
        "not trained on from Stage III:\n{recipe}"
    );
    assert_eq!(recipe.contains("stage3_fewshot_takeovers1"), kept > 0, "{recipe}");
    let ladder = results["ladder"].as_array().unwrap();
    assert!(
        ladder
            .iter()
            .any(|r| r["rung"] == 3 && r["name"] == "stage3_fewshot_dagger1" && r["value"].is_number()),
        "{ladder:?}"
    );
    assert!(
        report.contains("On-policy corrections (DAgger) of Stage I + II + III"),
        "{report}"
    );

    // A second run resumes: nothing is collected, trained or evaluated again.
    let metrics = out.join("runs/sim/stage2_cotrain/metrics.jsonl");
    let before = std::fs::read(&metrics).unwrap();
    let log = quickstart(&out);
    assert!(!log.contains("collected "), "collected again:\n{log}");
    assert!(!log.contains("took over "), "took over again:\n{log}");
    assert_eq!(std::fs::read(&metrics).unwrap(), before);
    let again: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(again["evaluations"], results["evaluations"]);
}

#[test]
fn study_trains_every_comparison_and_projects_the_alignment() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("study");
    let o = Command::new(env!("CARGO_BIN_EXE_bridgevla"))
        .args(["study", "--smoke", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "study failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let results: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let names: std::collections::BTreeSet<&str> = results["evaluations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .collect();
    for run in [
        "pick_place_only",
        "cotrain_from_vlm",
        "stage2_cotrain",
        "stage3_fewshot",
        "six_dof_human",
        "no_binding",
        "stage3_from_vlm",
        "stage1_to_stage3",
        "upper_bound",
        "bc_upper_bound",
        "bc_state",
    ] {
        assert!(names.contains(run), "{run} was not evaluated: {names:?}");
    }
    // The learning ladder: memorise (open-loop fraction and success on its own layout), BC, transfer.
    let ladder = results["ladder"].as_array().unwrap();
    let has = |rung: u64, metric: &str| {
        ladder
            .iter()
            .any(|r| r["rung"] == rung && r["metric"] == metric && r["value"].is_number())
    };
    assert!(has(1, "open_loop_fraction") && has(1, "success"), "{ladder:?}");
    assert!(has(2, "success") && has(3, "success"), "{ladder:?}");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for t in [
        "Table 3",
        "Table 4",
        "Table 5",
        "Table 6",
        "Learning ladder",
        "Alignment",
    ] {
        assert!(report.contains(t), "report lacks {t}");
    }
    // The 6-DoF ablation really trained human data on eef6d, not wrist3d.
    let recipe = std::fs::read_to_string(out.join("runs/sim/six_dof_human/recipe.toml")).unwrap();
    assert!(recipe.contains("human_actions = \"6dof\""), "{recipe}");
    // The behaviour-cloning upper bound supervises what executes, with no binding draw of wrist3d.
    let recipe = std::fs::read_to_string(out.join("runs/sim/bc_upper_bound/recipe.toml")).unwrap();
    let flat = recipe.replace(char::is_whitespace, "");
    assert!(flat.contains("supervise=[\"eef6d\",\"gripper\""), "{recipe}");
    assert!(recipe.contains("normalization = \"per_step\""), "{recipe}");
    // The state ablation is that run with the state input, and its checkpoint says so.
    let recipe = std::fs::read_to_string(out.join("runs/sim/bc_state/recipe.toml")).unwrap();
    assert!(recipe.contains("state_input = true"), "{recipe}");
    assert!(out.join("alignment/stage2_cotrain/alignment_00.png").exists());
}
