//! `report.md`: pure functions from a plan's results to Markdown. Nothing here reads or writes files;
//! [`crate::execute`] gathers what the report shows ([`ReportInput`]) and writes the text.
//!
//! Sections, in order: the scale, one table per comparison (success and progress per evaluation task,
//! pooled success with its 95 % Wilson interval, pick-and-place), the paper's headline claim with its
//! verdict, the loss curves, the rollout strips, each run's per-task table, the wall time, the learning
//! ladder and the alignment figure.
//!
//! ```
//! use bridgevla_pipeline::pooled::Pooled;
//! use bridgevla_pipeline::report::verdict;
//! let ours = Pooled { success: 0.8, trials: 40, progress: 0.9 };
//! let base = Pooled { success: 0.1, trials: 40, progress: 0.3 };
//! assert_eq!(
//!     verdict(ours, base),
//!     "reproduced: Stage I + II is above pick-and-place only, outside both 95 % intervals"
//! );
//! ```

use bridgevla_sim::eval::EvalReport;
use bridgevla_sim::tasks::TaskKind;
use serde_json::Value;

use crate::alignment::Alignment;
use crate::evaluate::STRIPS_RUN;
use crate::plan::{Plan, Run};
use crate::pooled::Pooled;

/// The paper's headline claim compares these two runs (Stage I + II against pick-and-place only).
pub const CLAIM_OURS: &str = "stage2_cotrain";
pub const CLAIM_BASELINE: &str = "pick_place_only";

/// Everything the report shows.
pub struct ReportInput<'a> {
    pub plan: &'a Plan,
    /// The evaluated runs with their reports, in the plan's order.
    pub evaluated: &'a [(&'a Run, EvalReport)],
    /// The runs with a loss curve (`runs/sim/<run>/loss.png`), in the plan's order.
    pub loss_plots: Vec<&'a Run>,
    /// The rollout strips of [`STRIPS_RUN`] (`eval/<run>/strips/*.png`), sorted; `None`: no such folder.
    pub strips: Option<Vec<String>>,
    /// `results.json`'s `"ladder"` entries.
    pub ladder: &'a [Value],
    /// The alignment figure's runs, in the plan's order.
    pub alignment: &'a [(String, Alignment)],
    /// (phase, seconds) of what this invocation ran.
    pub phases: &'a [(String, f64)],
    /// This invocation's wall time.
    pub seconds: f64,
}

/// The whole `report.md`.
pub fn render(r: &ReportInput<'_>) -> String {
    let mut md = header(r.plan);
    for c in &r.plan.comparisons {
        md += &comparison(&c.title, &c.rows, r.evaluated, &r.plan.scale.tasks);
    }
    md += &claim(r.evaluated, &r.plan.scale.tasks);
    md += "## Training losses\n\n";
    for run in &r.loss_plots {
        md += &format!(
            "### {} ({})\n\n![{} loss](runs/sim/{}/loss.png)\n\n",
            run.label, run.name, run.name, run.name
        );
    }
    if let Some(files) = &r.strips {
        md += "## Rollouts (Stage I + II + III, head view every 10th frame)\n\n";
        for f in files.iter().take(8) {
            md += &format!("![{f}](eval/{STRIPS_RUN}/strips/{f})\n\n");
        }
    }
    md += "## Per-run results\n\n";
    for (_, rep) in r.evaluated {
        md += &rep.to_markdown();
        md += "\n";
    }
    md += &wall_time(r.phases, r.seconds);
    md += &ladder(r.ladder);
    md += &alignment(r.alignment);
    md
}

/// The title and what the scale ran.
fn header(plan: &Plan) -> String {
    let s = &plan.scale;
    let mut md = format!("# {}\n\n", plan.title);
    md += &format!(
        "Scale `{}`: preset `{}`, evaluation tasks {}, {} trials per task (each its own held-out \
         layout: objects, head pose and distractors drawn from the evaluation stream, layout seed = seed), seed {}. Data: {} human_wild and {} human_lab episodes per task, {} robot \
         pick-and-place episodes, {} few-shot robot demos per task{}. Training: batch {} (+{} VL), kv_repeat {}, \
         steps I/II/III = {}/{}/{}{}.\n\n",
        s.name,
        s.preset,
        s.tasks
            .iter()
            .map(|t| format!("`{}`", t.name()))
            .collect::<Vec<_>>()
            .join(", "),
        s.trials,
        s.seed,
        s.human_wild_episodes,
        s.human_lab_episodes,
        s.pick_place_episodes,
        s.fewshot_episodes,
        if s.robot_task_episodes > 0 {
            format!(
                ", {} robot demos per task for the upper bound",
                s.robot_task_episodes
            )
        } else {
            String::new()
        },
        s.batch_size,
        s.vl_batch_size,
        s.kv_repeat,
        s.stage_steps[0],
        s.stage_steps[1],
        s.stage_steps[2],
        if s.lr_scale == 1.0 {
            String::new()
        } else {
            format!(", the recipes' learning rates × {}", s.lr_scale)
        },
    );
    if let Some(m) = s.ensemble {
        md += &format!(
            "Execution: every frame's chunk, temporally ensembled (ACT, weights exp(−{m}·i)), in the evaluations \
             and the DAgger rounds' runs.\n\n"
        );
    }
    if !plan.dagger.is_empty() {
        md += &format!(
            "On-policy corrections (DAgger): {} round{} of {} steps each, taking over the policy's closed-loop runs on \
             its training layouts every {} frames.\n\n",
            s.dagger_rounds,
            if s.dagger_rounds == 1 { "" } else { "s" },
            s.dagger_steps,
            crate::dagger::EVERY
        );
    }
    md += "Success rate and average progress in percent; `±` is the 95 % Wilson interval of the pooled \
           success over the evaluation tasks. Small scales only resolve large differences.\n\n";
    md
}

/// One comparison's table: a row per run of `rows` that was evaluated.
pub fn comparison(
    title: &str,
    rows: &[String],
    evaluated: &[(&Run, EvalReport)],
    tasks: &[TaskKind],
) -> String {
    let mut md = format!("## {title}\n\n");
    md += "| method | chain |";
    for t in tasks {
        md += &format!(" {} |", t.name());
    }
    md += " evaluation tasks | pick_place |\n|---|---|";
    md += &"---:|".repeat(tasks.len() + 2);
    md += "\n";
    for row in rows {
        let Some((run, rep)) = evaluated.iter().find(|(r, _)| r.name == *row) else {
            continue;
        };
        md += &format!("| {} | {} |", run.label, run.chain);
        for t in tasks {
            md += &cell(rep, t.name());
        }
        let p = Pooled::over(rep, tasks);
        let (lo, hi) = p.ci95();
        md += &format!(
            " **{:.0}%** [{:.0}, {:.0}] ({:.0}%) |",
            100.0 * p.success,
            100.0 * lo,
            100.0 * hi,
            100.0 * p.progress
        );
        md += &cell(rep, TaskKind::PickPlace.name());
        md += "\n";
    }
    md + "\n"
}

/// The paper's headline claim at this scale, stated with the numbers either way (empty unless both
/// [`CLAIM_OURS`] and [`CLAIM_BASELINE`] were evaluated).
pub fn claim(evaluated: &[(&Run, EvalReport)], tasks: &[TaskKind]) -> String {
    let find = |n: &str| {
        evaluated
            .iter()
            .find(|(r, _)| r.name == n)
            .map(|(_, rep)| Pooled::over(rep, tasks))
    };
    let (Some(ours), Some(base)) = (find(CLAIM_OURS), find(CLAIM_BASELINE)) else {
        return String::new();
    };
    let verdict = verdict(ours, base);
    format!(
        "## Claim: human data through the bridging action helps on tasks the robot never demonstrated\n\n\
         On the evaluation tasks, Stage I + II reaches {:.0}% success ({:.0}% progress) against {:.0}% \
         ({:.0}%) for pick-and-place only, over {} trials each: **{verdict}**.\n\n",
        100.0 * ours.success,
        100.0 * ours.progress,
        100.0 * base.success,
        100.0 * base.progress,
        ours.trials
    )
}

/// The claim's verdict from the pooled results of ours and the baseline: reproduced only when the
/// success intervals separate, since small scales cannot resolve small differences.
pub fn verdict(ours: Pooled, base: Pooled) -> &'static str {
    let (ours_low, _) = ours.ci95();
    let (_, base_high) = base.ci95();
    if ours.success > base.success && ours_low > base_high {
        "reproduced: Stage I + II is above pick-and-place only, outside both 95 % intervals"
    } else if ours.success > base.success {
        "in the paper's direction, but within the 95 % intervals: not resolved at this scale"
    } else if ours.success == base.success && ours.progress > base.progress {
        "not reproduced in success (equal); progress is higher, which this scale cannot tell from noise"
    } else {
        "not reproduced at this scale"
    }
}

/// The wall time of each phase this invocation ran, and the total.
pub fn wall_time(phases: &[(String, f64)], seconds: f64) -> String {
    let mut md = "## Wall time\n\n| phase | seconds |\n|---|---:|\n".to_string();
    for (p, t) in phases {
        md += &format!("| {p} | {t:.0} |\n");
    }
    md += &format!("| **total (this invocation)** | **{seconds:.0}** |\n\n");
    md + "Phases already complete in the output folder were skipped (not timed).\n\n"
}

/// The learning ladder's table: each rung's figure, bottom rung first (empty without rungs).
pub fn ladder(rungs: &[Value]) -> String {
    if rungs.is_empty() {
        return String::new();
    }
    let mut md = "## Learning ladder\n\n\
                  Each rung separates a failure mode: a policy that cannot memorise one demonstration cannot learn; \
                  one that cannot clone the demonstrations of the evaluation tasks bounds what transfer can reach.\n\n\
                  | rung | run | what | value |\n|---:|---|---|---:|\n"
        .to_string();
    for r in rungs {
        let value = match (r["metric"].as_str(), r["value"].as_f64()) {
            (Some("success"), Some(v)) => match r["success_ci95"].as_array() {
                Some(ci) => format!(
                    "{:.0}% [{:.0}, {:.0}] of {}",
                    100.0 * v,
                    100.0 * ci[0].as_f64().unwrap_or(0.0),
                    100.0 * ci[1].as_f64().unwrap_or(1.0),
                    r["trials"]
                ),
                None => format!("{:.0}% of {}", 100.0 * v, r["trials"]),
            },
            (_, Some(v)) => format!("{v:.2}"),
            _ => "–".into(),
        };
        md += &format!(
            "| {} | {} | {} | {value} |\n",
            r["rung"],
            r["name"].as_str().unwrap_or(""),
            r["what"].as_str().unwrap_or("")
        );
    }
    md + "\n"
}

/// The alignment figure: each run's mean distance, then up to four of its images (empty without runs).
pub fn alignment(rows: &[(String, Alignment)]) -> String {
    if rows.is_empty() {
        return String::new();
    }
    let mut md = "## Alignment of the predicted wrist3d and eef6d (paper's alignment figure)\n\n\
                  At the first frame of two episodes per evaluation task, the predicted `wrist3d` chunk (red) and the \
                  `eef6d` chunk executed from the current end-effector poses (blue) are projected onto the head view. \
                  Distance: mean over steps and arms, in pixels of the policy's view.\n\n\
                  | run | mean distance (px) |\n|---|---:|\n"
        .to_string();
    for (name, a) in rows {
        md += &format!(
            "| {name} | {} |\n",
            a.mean_px.map_or("–".into(), |d| format!("{d:.1}"))
        );
    }
    md += "\n";
    for (name, a) in rows {
        for img in a.images.iter().take(4) {
            md += &format!("![{name}]({img}) ");
        }
        md += "\n\n";
    }
    md
}

/// ` success% (progress%) |` of `task`, or ` – |` when it was not evaluated.
fn cell(rep: &EvalReport, task: &str) -> String {
    match rep.tasks.iter().find(|t| t.name == task) {
        Some(t) => format!(" {:.0}% ({:.0}%) |", 100.0 * t.success, 100.0 * t.progress),
        None => " – |".into(),
    }
}

#[cfg(test)]
mod tests {
    use bridgevla_sim::eval::{Protocol, Summary, TrialResult};
    use serde_json::json;

    use super::*;
    use crate::plan::Stage;

    fn pooled(success: f64, trials: usize, progress: f64) -> Pooled {
        Pooled {
            success,
            trials,
            progress,
        }
    }

    #[test]
    fn the_header_names_a_learning_rate_scale_other_than_one() {
        let tiny = header(&Plan::embedded("quickstart", "tiny").unwrap());
        assert!(
            tiny.contains("steps I/II/III = 2000/3000/6000, the recipes' learning rates × 5."),
            "{tiny}"
        );
        let plain = header(&Plan::embedded("quickstart", "quickstart").unwrap());
        assert!(!plain.contains("learning rates"), "{plain}");
    }

    #[test]
    fn the_claim_is_reproduced_only_when_the_intervals_separate() {
        assert!(verdict(pooled(0.8, 40, 0.9), pooled(0.1, 40, 0.3)).starts_with("reproduced"));
        assert!(verdict(pooled(0.3, 10, 0.5), pooled(0.2, 10, 0.4)).starts_with("in the paper's direction"));
        assert!(
            verdict(pooled(0.0, 18, 0.04), pooled(0.0, 18, 0.01)).starts_with("not reproduced in success")
        );
        assert!(
            verdict(pooled(0.1, 18, 0.2), pooled(0.3, 18, 0.4)).starts_with("not reproduced at this scale")
        );
    }

    fn run(name: &str, label: &str) -> Run {
        Run {
            name: name.into(),
            recipe: format!("{name}.toml"),
            stage: Stage::II,
            init_from: None,
            evaluate: true,
            label: label.into(),
            chain: "VLM → II".into(),
        }
    }

    fn summary(name: &str, success: f64, progress: f64, trials: usize) -> Summary {
        Summary {
            name: name.into(),
            group: "drawer".into(),
            success,
            success_ci95: [0.0, 1.0],
            progress,
            trials,
        }
    }

    /// `successes` of 4 open_drawer trials, at progress 0.5 each; no pick-and-place.
    fn report(successes: usize) -> EvalReport {
        let trials = (0..4)
            .map(|i| TrialResult {
                task: "open_drawer".into(),
                scene: None,
                layout_seed: 0,
                trial: i,
                success: i < successes,
                progress: 0.5,
                frames: 10,
            })
            .collect();
        let s = summary("open_drawer", successes as f64 / 4.0, 0.5, 4);
        EvalReport {
            policy: "p".into(),
            protocol: Protocol::Random,
            layout_seed: 0,
            trials_per_task: 4,
            tasks: vec![s.clone()],
            groups: vec![],
            overall: s,
            trials,
        }
    }

    #[test]
    fn a_comparison_has_a_row_per_evaluated_run_in_its_order() {
        let (ours, base) = (run("stage2_cotrain", "Ours"), run("pick_place_only", "Baseline"));
        let evaluated = [(&base, report(1)), (&ours, report(4))];
        let rows = ["stage2_cotrain", "cotrain_from_vlm", "pick_place_only"].map(String::from);
        let md = comparison("Main", &rows, &evaluated, &[TaskKind::OpenDrawer]);
        assert_eq!(
            md,
            "## Main\n\n\
             | method | chain | open_drawer | evaluation tasks | pick_place |\n\
             |---|---|---:|---:|---:|\n\
             | Ours | VLM → II | 100% (50%) | **100%** [51, 100] (50%) | – |\n\
             | Baseline | VLM → II | 25% (50%) | **25%** [5, 70] (50%) | – |\n\n"
        );
        let claim = claim(&evaluated, &[TaskKind::OpenDrawer]);
        assert!(
            claim.contains("Stage I + II reaches 100% success (50% progress) against 25% (50%) for pick-and-place only, over 4 trials each: **in the paper's direction"),
            "{claim}"
        );
        assert_eq!(super::claim(&evaluated[1..], &[TaskKind::OpenDrawer]), "");
    }

    #[test]
    fn the_ladder_shows_success_with_its_interval_and_other_metrics_as_numbers() {
        let rungs = [
            json!({"rung": 1, "name": "memorise", "what": "open-loop", "metric": "open_loop_fraction", "value": 0.123}),
            json!({"rung": 1, "name": "memorise", "what": "closed", "metric": "success", "value": 1.0, "trials": 1}),
            json!({"rung": 3, "name": "stage3_fewshot", "what": "transfer", "metric": "success", "value": 0.5,
                   "trials": 20, "success_ci95": [0.299, 0.701]}),
        ];
        let md = ladder(&rungs);
        assert!(
            md.ends_with(
                "| 1 | memorise | open-loop | 0.12 |\n\
                 | 1 | memorise | closed | 100% of 1 |\n\
                 | 3 | stage3_fewshot | transfer | 50% [30, 70] of 20 |\n\n"
            ),
            "{md}"
        );
        assert_eq!(ladder(&[]), "");
    }

    #[test]
    fn the_alignment_figure_lists_distances_then_images() {
        let rows = [
            (
                "stage2_cotrain".to_string(),
                Alignment {
                    mean_px: Some(3.26),
                    images: vec!["alignment/stage2_cotrain/alignment_00.png".into()],
                },
            ),
            (
                "no_binding".to_string(),
                Alignment {
                    mean_px: None,
                    images: vec![],
                },
            ),
        ];
        let md = alignment(&rows);
        assert!(
            md.contains("| stage2_cotrain | 3.3 |\n| no_binding | – |\n\n"),
            "{md}"
        );
        assert!(md.ends_with("![stage2_cotrain](alignment/stage2_cotrain/alignment_00.png) \n\n\n\n"));
        assert_eq!(alignment(&[]), "");
    }

    #[test]
    fn wall_time_totals_this_invocation() {
        let md = wall_time(
            &[("statistics".into(), 1.4), ("train stage1_human".into(), 12.6)],
            20.2,
        );
        assert_eq!(
            md,
            "## Wall time\n\n| phase | seconds |\n|---|---:|\n| statistics | 1 |\n| train stage1_human | 13 |\n\
             | **total (this invocation)** | **20** |\n\n\
             Phases already complete in the output folder were skipped (not timed).\n\n"
        );
    }
}
