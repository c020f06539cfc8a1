//! `bridgevla quickstart [--out DIR]` (the main job) and `bridgevla study --out DIR [--scale small|full]`:
//! the simulated pipeline of [`super::pipeline`] at three scales.

use std::process::ExitCode;

use bridgevla_sim::tasks::TaskKind;

use super::pipeline::{Comparison, PICK_PLACE_ONLY, Plan, Run, Rung, STAGE1, STAGE2, STAGE3, Scale};
use crate::args::{QuickstartArgs, Scale as StudyScale, StudyArgs};

/// Three evaluation tasks, one per group the paper reports (drawer, microwave, mug/cup).
fn quickstart_tasks() -> Vec<TaskKind> {
    vec![
        TaskKind::OpenDrawer,
        TaskKind::CloseMicrowave,
        TaskKind::StackLeftCup,
    ]
}

/// Sized to finish within 30 minutes on 2 CPU cores (release build).
fn quickstart_scale() -> Scale {
    Scale {
        name: "quickstart",
        preset: "sim-s",
        tasks: quickstart_tasks(),
        human_wild_episodes: 10,
        human_lab_episodes: 10,
        pick_place_episodes: 40,
        fewshot_episodes: 10,
        robot_task_episodes: 0,
        memorise_steps: 0,
        vl_episodes: 2,
        steps: [300, 300, 150],
        batch_size: 8,
        vl_batch_size: 2,
        kv_repeat: 4,
        trials: 6,
        seed: 0,
    }
}

/// A seconds-long run of the whole pipeline on `tiny` (tests; `--smoke`).
fn smoke_scale() -> Scale {
    Scale {
        name: "smoke",
        preset: "tiny",
        tasks: vec![TaskKind::OpenDrawer],
        human_wild_episodes: 1,
        human_lab_episodes: 1,
        pick_place_episodes: 1,
        fewshot_episodes: 1,
        robot_task_episodes: 0,
        memorise_steps: 0,
        vl_episodes: 1,
        steps: [2, 2, 2],
        batch_size: 2,
        vl_batch_size: 2,
        kv_repeat: 2,
        trials: 1,
        seed: 0,
    }
}

fn main_results() -> Comparison {
    Comparison {
        title: "Main results (paper Fig. main results): human data through the bridging action",
        rows: vec![PICK_PLACE_ONLY.name, "cotrain_from_vlm", STAGE2.name, STAGE3.name],
    }
}

/// The ladder's top rung: transfer from human data with a few robot demonstrations.
fn transfer_rung() -> Rung {
    Rung {
        rung: 3,
        run: STAGE3.name,
        what: "transfer: human data through the bridging action + few-shot robot demos (Stage I + II + III)",
    }
}

pub fn quickstart(a: QuickstartArgs) -> anyhow::Result<ExitCode> {
    let plan = Plan {
        title: "bridgevla quickstart: simulated human and robot data → Stage I → II → III → closed-loop evaluation",
        scale: if a.smoke {
            smoke_scale()
        } else {
            quickstart_scale()
        },
        runs: vec![STAGE1, STAGE2, STAGE3, PICK_PLACE_ONLY],
        comparisons: vec![main_results()],
        alignment: Vec::new(),
        ladder: vec![transfer_rung()],
    };
    plan.execute(&a.out)?;
    Ok(ExitCode::SUCCESS)
}

const fn run(
    name: &'static str,
    recipe: &'static str,
    stage: usize,
    label: &'static str,
    chain: &'static str,
) -> Run {
    Run {
        name,
        recipe,
        stage,
        init_from: None,
        evaluate: true,
        label,
        chain,
    }
}

pub fn study(a: StudyArgs) -> anyhow::Result<ExitCode> {
    let scale = match a.scale {
        _ if a.smoke => Scale {
            robot_task_episodes: 1,
            memorise_steps: 2,
            ..smoke_scale()
        },
        // Sized for 3 hours on 2 CPU cores.
        StudyScale::Small => Scale {
            name: "small",
            tasks: vec![
                TaskKind::OpenDrawer,
                TaskKind::CloseDrawer,
                TaskKind::CloseMicrowave,
                TaskKind::StackLeftCup,
            ],
            human_wild_episodes: 20,
            human_lab_episodes: 15,
            pick_place_episodes: 60,
            robot_task_episodes: 15,
            memorise_steps: 600,
            steps: [400, 400, 200],
            trials: 8,
            ..quickstart_scale()
        },
        // The paper's 15 tasks with enough data and steps to resolve smaller differences (a GPU machine).
        StudyScale::Full => Scale {
            name: "full",
            tasks: TaskKind::PAPER.to_vec(),
            human_wild_episodes: 100,
            human_lab_episodes: 50,
            pick_place_episodes: 500,
            fewshot_episodes: 10,
            robot_task_episodes: 50,
            memorise_steps: 2_000,
            vl_episodes: 10,
            steps: [20_000, 10_000, 3_000],
            batch_size: 64,
            vl_batch_size: 8,
            trials: 20,
            ..quickstart_scale()
        },
    };
    let mut stage1_to_3 = run(
        "stage1_to_stage3",
        "stage3_fewshot.toml",
        2,
        "Stage I + III",
        "VLM → I → III",
    );
    stage1_to_3.init_from = Some(STAGE1.name);
    let plan = Plan {
        title: "bridgevla study: the paper's comparisons on the simulated benchmark",
        scale,
        runs: vec![
            STAGE1,
            STAGE2,
            STAGE3,
            PICK_PLACE_ONLY,
            run(
                "cotrain_from_vlm",
                "cotrain_from_vlm.toml",
                1,
                "Co-training (no Stage I)",
                "VLM → II",
            ),
            run(
                "six_dof_human",
                "six_dof_human.toml",
                1,
                "6-DoF human actions",
                "VLM → II, human eef6d",
            ),
            run(
                "no_binding",
                "no_binding.toml",
                1,
                "w/o wrist3d binding",
                "VLM → I → II, predict set only",
            ),
            run(
                "stage3_from_vlm",
                "stage3_from_vlm.toml",
                2,
                "Stage III only",
                "VLM → III",
            ),
            stage1_to_3,
            run(
                "upper_bound",
                "upper_bound.toml",
                1,
                "Upper bound (robot data as human)",
                "VLM → I → II, robot demos with the human objective",
            ),
            run(
                "bc_upper_bound",
                "bc_upper_bound.toml",
                1,
                "Behaviour cloning upper bound",
                "VLM → BC on robot demos of the tasks (eef6d + gripper)",
            ),
        ],
        comparisons: vec![
            main_results(),
            Comparison {
                title: "Table 3: 6-DoF vs translation-only (bridging) human actions, both VLM → II",
                rows: vec!["six_dof_human", "cotrain_from_vlm"],
            },
            Comparison {
                title: "Table 4: Stage III with and without Stage I",
                rows: vec!["stage3_from_vlm", "stage1_to_stage3"],
            },
            Comparison {
                title: "Table 5: with and without wrist3d binding",
                rows: vec!["no_binding", STAGE2.name],
            },
            Comparison {
                title: "Table 6: the upper bound (robot demos trained as human data)",
                rows: vec![STAGE2.name, "upper_bound"],
            },
            Comparison {
                title: "Learning ladder: behaviour cloning on robot demos of the tasks (what any policy here could reach)",
                rows: vec!["bc_upper_bound", STAGE2.name],
            },
        ],
        alignment: vec![STAGE2.name, STAGE3.name, "no_binding"],
        ladder: vec![
            Rung {
                rung: 2,
                run: "bc_upper_bound",
                what: "behaviour cloning of robot demos of the evaluation tasks (eef6d + gripper)",
            },
            transfer_rung(),
        ],
    };
    plan.execute(&a.out)?;
    Ok(ExitCode::SUCCESS)
}
