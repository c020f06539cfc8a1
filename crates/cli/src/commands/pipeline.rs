//! The simulated pipeline behind `quickstart` and `study`: collect human and robot data, pool statistics,
//! train the committed `recipes/sim` recipes (at a scale), evaluate checkpoints closed-loop, and write
//! `report.md` + `results.json`.
//!
//! The output folder mirrors the repository: `recipes/sim/*.toml` (the committed recipes, so every run can
//! be repeated with `bridgevla train --config DIR/recipes/sim/<name>.toml`), `data/sim/<dataset>`,
//! `runs/sim/<run>` and `eval/<run>`. Every phase is skipped when its output is complete, so a second
//! invocation with the same folder resumes instead of starting over.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use bridgevla_data::recipe::DataEntry;
use bridgevla_data::stats::pooled_stats;
use bridgevla_model::policy::PolicyConfig;
use bridgevla_sim::collect::{CollectConfig, SIM_S_SIZE, collect};
use bridgevla_sim::eval::{EvalConfig, EvalReport, Protocol, evaluate};
use bridgevla_sim::interval::wilson_ci95;
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::TaskKind;
use bridgevla_train::open_loop::OpenLoopConfig;
use bridgevla_train::recipe::TrainRecipe;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use super::alignment::AlignmentProbe;
use super::train::train_recipe;
use crate::checkpoint_policy::CheckpointPolicy;
use crate::status::StatusLine;

/// The committed simulation recipes, written into the output folder.
const RECIPES: [(&str, &str); 12] = [
    (
        "stage1_human.toml",
        include_str!("../../../../recipes/sim/stage1_human.toml"),
    ),
    (
        "stage2_cotrain.toml",
        include_str!("../../../../recipes/sim/stage2_cotrain.toml"),
    ),
    (
        "stage3_fewshot.toml",
        include_str!("../../../../recipes/sim/stage3_fewshot.toml"),
    ),
    (
        "pick_place_only.toml",
        include_str!("../../../../recipes/sim/pick_place_only.toml"),
    ),
    (
        "cotrain_from_vlm.toml",
        include_str!("../../../../recipes/sim/cotrain_from_vlm.toml"),
    ),
    (
        "six_dof_human.toml",
        include_str!("../../../../recipes/sim/six_dof_human.toml"),
    ),
    (
        "no_binding.toml",
        include_str!("../../../../recipes/sim/no_binding.toml"),
    ),
    (
        "stage3_from_vlm.toml",
        include_str!("../../../../recipes/sim/stage3_from_vlm.toml"),
    ),
    (
        "upper_bound.toml",
        include_str!("../../../../recipes/sim/upper_bound.toml"),
    ),
    (
        "bc_upper_bound.toml",
        include_str!("../../../../recipes/sim/bc_upper_bound.toml"),
    ),
    (
        "memorise.toml",
        include_str!("../../../../recipes/sim/memorise.toml"),
    ),
    ("chain.toml", include_str!("../../../../recipes/sim/chain.toml")),
];

/// How much of everything.
#[derive(Debug, Clone)]
pub struct Scale {
    pub name: &'static str,
    pub preset: &'static str,
    /// Evaluation tasks: robots see them only through human data (and Stage III's few demos).
    pub tasks: Vec<TaskKind>,
    pub human_wild_episodes: usize,
    pub human_lab_episodes: usize,
    pub pick_place_episodes: usize,
    pub fewshot_episodes: usize,
    /// Robot demos of the evaluation tasks for the Table 6 upper bound (0: not collected).
    pub robot_task_episodes: usize,
    /// Steps of the learning ladder's memorise rung (one robot episode of the first task; 0: no rung).
    pub memorise_steps: u64,
    pub vl_episodes: usize,
    /// Optimizer steps of Stage I, II and III recipes.
    pub steps: [u64; 3],
    pub batch_size: usize,
    pub vl_batch_size: usize,
    pub kv_repeat: usize,
    pub trials: usize,
    pub seed: u64,
}

/// One training run: a committed recipe, optionally renamed and re-initialised.
#[derive(Debug, Clone)]
pub struct Run {
    pub name: &'static str,
    pub recipe: &'static str,
    /// 0, 1, 2: which of `Scale::steps`.
    pub stage: usize,
    /// Overrides the recipe's init (a run name of this plan).
    pub init_from: Option<&'static str>,
    /// Closed-loop evaluation (Stage I trains no executable action).
    pub evaluate: bool,
    /// The label of the method in the report's tables.
    pub label: &'static str,
    /// The chain, for the report.
    pub chain: &'static str,
}

/// A table of the report: rows are runs.
#[derive(Debug, Clone)]
pub struct Comparison {
    pub title: &'static str,
    pub rows: Vec<&'static str>,
}

pub struct Plan {
    pub title: &'static str,
    pub scale: Scale,
    pub runs: Vec<Run>,
    pub comparisons: Vec<Comparison>,
    /// Runs whose predicted wrist3d and eef6d are projected onto the head view (the alignment figure).
    pub alignment: Vec<&'static str>,
    /// The learning ladder's closed-loop rungs above memorise (`Scale::memorise_steps`): runs of this plan.
    pub ladder: Vec<Rung>,
}

/// A rung of the learning ladder: what a run shows about learning, read from its pooled success over the
/// evaluation tasks.
#[derive(Debug, Clone)]
pub struct Rung {
    pub rung: u8,
    pub run: &'static str,
    pub what: &'static str,
}

/// The memorise rung's data: one robot episode of the first evaluation task, collected with this offset
/// on the scale's seed (the episode's training layout is `seed + MEMORISE_OFFSET`).
const MEMORISE_OFFSET: u64 = 50_000;

const STAGE: [&str; 3] = ["I", "II", "III"];

pub const STAGE1: Run = Run {
    name: "stage1_human",
    recipe: "stage1_human.toml",
    stage: 0,
    init_from: None,
    evaluate: false,
    label: "Stage I",
    chain: "VLM → I",
};
pub const STAGE2: Run = Run {
    name: "stage2_cotrain",
    recipe: "stage2_cotrain.toml",
    stage: 1,
    init_from: None,
    evaluate: true,
    label: "Stage I + II (ours)",
    chain: "VLM → I → II",
};
pub const STAGE3: Run = Run {
    name: "stage3_fewshot",
    recipe: "stage3_fewshot.toml",
    stage: 2,
    init_from: None,
    evaluate: true,
    label: "Stage I + II + III (ours)",
    chain: "VLM → I → II → III",
};
pub const PICK_PLACE_ONLY: Run = Run {
    name: "pick_place_only",
    recipe: "pick_place_only.toml",
    stage: 1,
    init_from: None,
    evaluate: true,
    label: "Pick-and-place only",
    chain: "VLM → II (robot pick-and-place data only)",
};

/// A phase's spinner, and its plain status line off a terminal.
struct Phase {
    bar: ProgressBar,
    _status: StatusLine,
}

impl Phase {
    fn finish_and_clear(&self) {
        self.bar.finish_and_clear();
    }
}

fn bar(phase: &str, template: &str) -> Phase {
    let b = ProgressBar::new_spinner().with_style(
        ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    b.enable_steady_tick(std::time::Duration::from_millis(200));
    Phase {
        _status: StatusLine::start(&b, phase),
        bar: b,
    }
}

/// Marks a phase's output complete; a phase without its marker is redone from scratch.
fn done_marker(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".done");
    path.with_file_name(name)
}

struct Timer {
    phases: Vec<(String, f64)>,
}

impl Timer {
    fn time<T>(&mut self, name: String, f: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
        let t = Instant::now();
        let out = f()?;
        self.phases.push((name, t.elapsed().as_secs_f64()));
        Ok(out)
    }
}

impl Plan {
    fn image_size(&self) -> u32 {
        PolicyConfig::preset(self.scale.preset).map_or(SIM_S_SIZE, |p| p.image_size as u32)
    }

    fn horizon(&self) -> usize {
        PolicyConfig::preset(self.scale.preset).map_or(16, |p| p.horizon)
    }

    /// Runs everything into `out` (resuming what is there).
    pub fn execute(&self, out: &Path) -> anyhow::Result<()> {
        let started = Instant::now();
        let mut timer = Timer { phases: Vec::new() };
        let recipes = out.join("recipes/sim");
        std::fs::create_dir_all(&recipes).with_context(|| format!("creating {}", recipes.display()))?;
        for (name, text) in RECIPES {
            std::fs::write(recipes.join(name), text).with_context(|| format!("writing recipe {name}"))?;
        }
        let datasets = self.collect_all(out, &mut timer)?;
        let stats = out.join("runs/sim/norm_stats.json");
        timer.time("statistics".into(), || self.stats(&datasets, &stats))?;
        for run in &self.runs {
            timer.time(format!("train {}", run.name), || self.train(out, run))?;
        }
        let mut evaluations = Vec::new();
        let mut reports = Vec::new();
        for run in self.runs.iter().filter(|r| r.evaluate) {
            let report = timer.time(format!("evaluate {}", run.name), || self.evaluate(out, run))?;
            evaluations.extend(report.evaluations(run.name, STAGE[run.stage]));
            reports.push((run, report));
        }
        let mut alignment = Vec::new();
        for name in &self.alignment {
            let a = timer.time(format!("alignment {name}"), || self.alignment(out, name))?;
            alignment.push((*name, a));
        }
        let mut ladder = Vec::new();
        if self.scale.memorise_steps > 0 {
            ladder.extend(timer.time("memorise rung".into(), || self.memorise(out))?);
        }
        for rung in &self.ladder {
            if let Some((_, rep)) = reports.iter().find(|(r, _)| r.name == rung.run) {
                let (succ, n, prog) = pooled(rep, &self.scale.tasks);
                let (lo, hi) = wilson(succ, n);
                ladder.push(json!({
                    "rung": rung.rung, "name": rung.run, "what": rung.what, "metric": "success",
                    "value": succ, "progress": prog, "trials": n, "success_ci95": [lo, hi],
                }));
            }
        }
        let results = json!({ "evaluations": evaluations, "ladder": ladder });
        let path = out.join("results.json");
        std::fs::write(&path, serde_json::to_string_pretty(&results)?)
            .with_context(|| format!("writing {}", path.display()))?;
        let mut report = self.report(out, &reports, &timer, started.elapsed().as_secs_f64())?;
        report += &ladder_section(&ladder);
        report += &alignment_section(&alignment);
        let path = out.join("report.md");
        std::fs::write(&path, report).with_context(|| format!("writing {}", path.display()))?;
        eprintln!(
            "wrote {} and {}",
            path.display(),
            out.join("results.json").display()
        );
        Ok(())
    }

    fn collect_all(&self, out: &Path, timer: &mut Timer) -> anyhow::Result<Vec<PathBuf>> {
        let s = &self.scale;
        let mut with_pick_place = s.tasks.clone();
        with_pick_place.push(TaskKind::PickPlace);
        let sets: Vec<(&str, Embodiment, Vec<TaskKind>, usize, u64)> = vec![
            (
                "human_wild",
                Embodiment::HumanWild,
                with_pick_place.clone(),
                s.human_wild_episodes,
                0,
            ),
            (
                "human_lab",
                Embodiment::HumanLab,
                s.tasks.clone(),
                s.human_lab_episodes,
                10_000,
            ),
            (
                "robot_pick_place",
                Embodiment::Robot,
                vec![TaskKind::PickPlace],
                s.pick_place_episodes,
                20_000,
            ),
            (
                "robot_fewshot",
                Embodiment::Robot,
                s.tasks.clone(),
                s.fewshot_episodes,
                30_000,
            ),
            (
                "robot_tasks",
                Embodiment::Robot,
                s.tasks.clone(),
                s.robot_task_episodes,
                40_000,
            ),
        ];
        let mut paths = Vec::new();
        for (name, embodiment, tasks, episodes, offset) in sets {
            if episodes == 0 {
                continue;
            }
            let path = out.join("data/sim").join(name);
            paths.push(path.clone());
            let marker = done_marker(&path);
            if marker.exists() {
                continue;
            }
            timer.time(format!("collect {name}"), || {
                if path.exists() {
                    std::fs::remove_dir_all(&path).with_context(|| format!("clearing {}", path.display()))?;
                }
                let b = bar(
                    &format!("collect {name}"),
                    &format!(
                        "{{spinner}} collecting {name}: {episodes} episodes × {} tasks ({{elapsed}})",
                        tasks.len()
                    ),
                );
                let summary = collect(&CollectConfig {
                    embodiment,
                    tasks,
                    episodes,
                    seed: s.seed + offset,
                    out: path.clone(),
                    image_size: self.image_size(),
                })
                .with_context(|| format!("collecting {}", path.display()))?;
                b.finish_and_clear();
                eprintln!(
                    "collected {name}: {} episodes, {} frames, {:.1} episodes/s",
                    summary.episodes, summary.frames, summary.episodes_per_s
                );
                std::fs::write(&marker, serde_json::to_string(&summary)?)?;
                Ok(())
            })?;
        }
        let vl = out.join("data/sim/vl");
        let marker = done_marker(&vl);
        if s.vl_episodes > 0 && !marker.exists() {
            timer.time("collect vl".into(), || {
                let b = bar(
                    "collect vl",
                    "{spinner} vision-language data from the scenes ({elapsed})",
                );
                let samples = bridgevla_sim::vl::generate(
                    &with_pick_place,
                    s.vl_episodes,
                    s.seed + 50_000,
                    &vl,
                    self.image_size(),
                )
                .with_context(|| format!("writing VL data into {}", vl.display()))?;
                b.finish_and_clear();
                std::fs::write(&marker, samples.len().to_string())?;
                Ok(())
            })?;
        }
        Ok(paths)
    }

    fn stats(&self, datasets: &[PathBuf], path: &Path) -> anyhow::Result<()> {
        if path.exists() {
            return Ok(());
        }
        let entries: Vec<DataEntry> = datasets.iter().map(DataEntry::new).collect();
        let refs: Vec<&DataEntry> = entries.iter().collect();
        let b = ProgressBar::new(0).with_style(
            ProgressStyle::with_template("statistics [{bar:30}] {pos}/{len} episodes")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        let _status = StatusLine::start(&b, "statistics");
        let report = pooled_stats(&refs, 15.0, self.horizon(), &b)?;
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)?;
        }
        report
            .stats
            .save(path)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }

    fn run_dir(out: &Path, name: &str) -> PathBuf {
        out.join("runs/sim").join(name)
    }

    fn train(&self, out: &Path, run: &Run) -> anyhow::Result<()> {
        self.train_steps(out, run, self.scale.steps[run.stage], run.stage > 0)
    }

    /// Trains `run` for `steps`; `with_vl` keeps the recipe's VL co-training at the scale's VL batch.
    fn train_steps(&self, out: &Path, run: &Run, steps: u64, with_vl: bool) -> anyhow::Result<()> {
        let s = &self.scale;
        let file = out.join("recipes/sim").join(run.recipe);
        let mut o = vec![
            format!("preset={:?}", s.preset),
            format!("name={:?}", run.name),
            format!("out={:?}", Self::run_dir(out, run.name).display().to_string()),
            format!("steps={steps}"),
            format!("batch_size={}", s.batch_size),
            format!("kv_repeat={}", s.kv_repeat),
            format!("optim.warmup_steps={}", (steps / 10).clamp(1, 100)),
            format!("checkpoint.every={}", steps.div_ceil(2).max(1)),
            format!("log_every={}", (steps / 50).max(1)),
        ];
        // Stage I's recipe has no VL data; every later one inherits Stage II's.
        if with_vl {
            o.push(format!(
                "vl_batch_size={}",
                if s.vl_episodes > 0 { s.vl_batch_size } else { 0 }
            ));
        }
        if let Some(from) = run.init_from {
            o.push(format!(
                "init.checkpoint={:?}",
                Self::run_dir(out, from).display().to_string()
            ));
        }
        let recipe = TrainRecipe::load(&file, &o).with_context(|| format!("loading {}", file.display()))?;
        if let Some(init) = &recipe.init.checkpoint
            && !init.exists()
        {
            bail!(
                "run {} starts from {}, which has not been trained",
                run.name,
                init.display()
            );
        }
        train_recipe(recipe, true)?;
        Ok(())
    }

    fn evaluate(&self, out: &Path, run: &Run) -> anyhow::Result<EvalReport> {
        let dir = out.join("eval").join(run.name);
        let cached = dir.join("report.json");
        if cached.exists() {
            let text = std::fs::read_to_string(&cached)?;
            return serde_json::from_str(&text).with_context(|| format!("reading {}", cached.display()));
        }
        let mut tasks = self.scale.tasks.clone();
        tasks.push(TaskKind::PickPlace);
        let cfg = EvalConfig {
            tasks,
            trials: self.scale.trials,
            image_size: self.image_size(),
            strips: (run.name == STAGE3.name).then(|| dir.join("strips")),
            seed: self.scale.seed,
            layout_seed: self.scale.seed,
            ..EvalConfig::default()
        };
        let b = bar(
            &format!("evaluate {}", run.name),
            &format!(
                "{{spinner}} evaluating {} closed-loop: {} tasks × {} trials ({{elapsed}})",
                run.name,
                cfg.tasks.len(),
                cfg.trials
            ),
        );
        let mut policy = CheckpointPolicy::load(&Self::run_dir(out, run.name), run.name)?;
        let report = evaluate(&cfg, &mut policy).with_context(|| format!("evaluating {}", run.name))?;
        b.finish_and_clear();
        report.write(&dir, run.name, STAGE[run.stage])?;
        std::fs::write(&cached, serde_json::to_string(&report)?)?;
        Ok(report)
    }

    /// Mean pixel distance between projected wrist3d and eef6d (None: nothing in view) and the images.
    fn alignment(&self, out: &Path, name: &str) -> anyhow::Result<Alignment> {
        let dir = out.join("alignment").join(name);
        let cached = dir.join("alignment.json");
        if !cached.exists() {
            let cfg = EvalConfig {
                tasks: self.scale.tasks.clone(),
                trials: 2,
                image_size: self.image_size(),
                seed: self.scale.seed + 7,
                ..EvalConfig::default()
            };
            let policy = CheckpointPolicy::load(&Self::run_dir(out, name), name)?;
            let mut probe = AlignmentProbe::new(policy, &dir);
            let b = bar(
                &format!("alignment {name}"),
                &format!("{{spinner}} projecting {name}'s wrist3d and eef6d ({{elapsed}})"),
            );
            evaluate(&cfg, &mut probe).with_context(|| format!("alignment of {name}"))?;
            b.finish_and_clear();
            std::fs::write(&cached, json!({ "mean_px": probe.mean_distance() }).to_string())?;
        }
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cached)?)?;
        let mut images: Vec<String> = std::fs::read_dir(&dir)?
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|n| n.ends_with(".png"))
            .map(|n| format!("alignment/{name}/{n}"))
            .collect();
        images.sort();
        Ok((v["mean_px"].as_f64(), images))
    }

    fn report(
        &self,
        out: &Path,
        reports: &[(&Run, EvalReport)],
        timer: &Timer,
        seconds: f64,
    ) -> anyhow::Result<String> {
        let s = &self.scale;
        let mut md = format!("# {}\n\n", self.title);
        md += &format!(
            "Scale `{}`: preset `{}`, evaluation tasks {}, {} trials per task (each its own held-out \
             layout: objects, head pose and distractors drawn from the evaluation stream, layout seed = seed), seed {}. Data: {} human_wild and {} human_lab episodes per task, {} robot \
             pick-and-place episodes, {} few-shot robot demos per task{}. Training: batch {} (+{} VL), kv_repeat {}, \
             steps I/II/III = {}/{}/{}.\n\n",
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
            s.steps[0],
            s.steps[1],
            s.steps[2],
        );
        md += "Success rate and average progress in percent; `±` is the 95 % Wilson interval of the pooled \
               success over the evaluation tasks. Small scales only resolve large differences.\n\n";
        let by_name = |n: &str| reports.iter().find(|(r, _)| r.name == n);
        for c in &self.comparisons {
            md += &format!("## {}\n\n", c.title);
            md += "| method | chain |";
            for t in &s.tasks {
                md += &format!(" {} |", t.name());
            }
            md += " evaluation tasks | pick_place |\n|---|---|";
            md += &"---:|".repeat(s.tasks.len() + 2);
            md += "\n";
            for row in &c.rows {
                let Some((run, rep)) = by_name(row) else { continue };
                md += &format!("| {} | {} |", run.label, run.chain);
                for t in &s.tasks {
                    md += &cell(rep, t.name());
                }
                let (succ, n, prog) = pooled(rep, &s.tasks);
                let (lo, hi) = wilson(succ, n);
                md += &format!(
                    " **{:.0}%** [{:.0}, {:.0}] ({:.0}%) |",
                    100.0 * succ,
                    100.0 * lo,
                    100.0 * hi,
                    100.0 * prog
                );
                md += &cell(rep, TaskKind::PickPlace.name());
                md += "\n";
            }
            md += "\n";
        }
        md += &self.claims(reports);
        md += "## Training losses\n\n";
        for run in &self.runs {
            let png = Self::run_dir(out, run.name).join("loss.png");
            if png.exists() {
                md += &format!(
                    "### {} ({})\n\n![{} loss](runs/sim/{}/loss.png)\n\n",
                    run.label, run.name, run.name, run.name
                );
            }
        }
        let strips = out.join("eval").join(STAGE3.name).join("strips");
        if let Ok(entries) = std::fs::read_dir(&strips) {
            let mut files: Vec<String> = entries
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|n| n.ends_with(".png"))
                .collect();
            files.sort();
            md += "## Rollouts (Stage I + II + III, head view every 10th frame)\n\n";
            for f in files.iter().take(8) {
                md += &format!("![{f}](eval/{}/strips/{f})\n\n", STAGE3.name);
            }
        }
        md += "## Per-run results\n\n";
        for (_, rep) in reports {
            md += &rep.to_markdown();
            md += "\n";
        }
        md += "## Wall time\n\n| phase | seconds |\n|---|---:|\n";
        for (p, t) in &timer.phases {
            md += &format!("| {p} | {t:.0} |\n");
        }
        md += &format!("| **total (this invocation)** | **{seconds:.0}** |\n\n");
        md += "Phases already complete in the output folder were skipped (not timed).\n\n";
        Ok(md)
    }

    /// The memorise rung: collect one robot episode, train `memorise.toml` on it, then its open-loop error
    /// on that episode (as a fraction of the recorded motion) and closed-loop success on its own layout.
    fn memorise(&self, out: &Path) -> anyhow::Result<Vec<serde_json::Value>> {
        let s = &self.scale;
        let task = *s
            .tasks
            .first()
            .context("the memorise rung needs an evaluation task")?;
        let data = out.join("data/sim/robot_memorise");
        let seed = s.seed + MEMORISE_OFFSET;
        let marker = done_marker(&data);
        if !marker.exists() {
            if data.exists() {
                std::fs::remove_dir_all(&data).with_context(|| format!("clearing {}", data.display()))?;
            }
            let summary = collect(&CollectConfig {
                embodiment: Embodiment::Robot,
                tasks: vec![task],
                episodes: 1,
                seed,
                out: data.clone(),
                image_size: self.image_size(),
            })
            .with_context(|| format!("collecting {}", data.display()))?;
            // Trial 0 of `--protocol train` replays the layout of the first attempt: it must have been kept.
            if summary.skipped > 0 {
                bail!("the memorise episode's first expert attempt failed; its layout is not seed {seed}");
            }
            std::fs::write(&marker, serde_json::to_string(&summary)?)?;
        }
        let run = Run {
            name: "memorise",
            recipe: "memorise.toml",
            stage: 2,
            init_from: None,
            evaluate: false,
            label: "Memorise one demonstration",
            chain: "VLM → BC on one robot episode",
        };
        self.train_steps(out, &run, s.memorise_steps, false)?;
        let mut policy = CheckpointPolicy::load(&Self::run_dir(out, run.name), run.name)?;
        let fit = policy.open_loop(&DataEntry::new(&data), &OpenLoopConfig::default())?;
        let cfg = EvalConfig {
            tasks: vec![task],
            trials: 1,
            image_size: self.image_size(),
            protocol: Protocol::Train,
            layout_seed: seed,
            seed: s.seed,
            ..EvalConfig::default()
        };
        let closed = evaluate(&cfg, &mut policy).context("evaluating the memorise rung")?;
        let fraction = fit.translation_fraction();
        Ok(vec![
            json!({
                "rung": 1, "name": "memorise", "what": "open-loop translation error / recorded motion on its one episode",
                "metric": "open_loop_fraction", "value": fraction, "open_loop": fit, "task": task.name(),
            }),
            json!({
                "rung": 1, "name": "memorise", "what": "closed-loop success on that episode's own layout",
                "metric": "success", "value": closed.overall.success, "progress": closed.overall.progress,
                "trials": closed.overall.trials, "layout_seed": seed, "protocol": "train", "task": task.name(),
            }),
        ])
    }

    /// The paper's headline claim at this scale, stated with the numbers either way.
    fn claims(&self, reports: &[(&Run, EvalReport)]) -> String {
        let find = |n: &str| {
            reports
                .iter()
                .find(|(r, _)| r.name == n)
                .map(|(_, r)| pooled(r, &self.scale.tasks))
        };
        let (Some(ours), Some(base)) = (find(STAGE2.name), find(PICK_PLACE_ONLY.name)) else {
            return String::new();
        };
        let verdict = verdict(ours, base);
        format!(
            "## Claim: human data through the bridging action helps on tasks the robot never demonstrated\n\n\
             On the evaluation tasks, Stage I + II reaches {:.0}% success ({:.0}% progress) against {:.0}% \
             ({:.0}%) for pick-and-place only, over {} trials each: **{verdict}**.\n\n",
            100.0 * ours.0,
            100.0 * ours.2,
            100.0 * base.0,
            100.0 * base.2,
            ours.1
        )
    }
}

/// The claim's verdict from pooled (success, trials, progress) of ours and the baseline: reproduced only
/// when the success intervals separate, since small scales cannot resolve small differences.
fn verdict(ours: (f64, usize, f64), base: (f64, usize, f64)) -> &'static str {
    let (ours_low, _) = wilson(ours.0, ours.1);
    let (_, base_high) = wilson(base.0, base.1);
    if ours.0 > base.0 && ours_low > base_high {
        "reproduced: Stage I + II is above pick-and-place only, outside both 95 % intervals"
    } else if ours.0 > base.0 {
        "in the paper's direction, but within the 95 % intervals: not resolved at this scale"
    } else if ours.0 == base.0 && ours.2 > base.2 {
        "not reproduced in success (equal); progress is higher, which this scale cannot tell from noise"
    } else {
        "not reproduced at this scale"
    }
}

/// The learning ladder's table: each rung's figure, bottom rung first.
fn ladder_section(rungs: &[serde_json::Value]) -> String {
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

/// One run's alignment: mean pixel distance (None: nothing in view) and its images.
type Alignment = (Option<f64>, Vec<String>);

fn alignment_section(rows: &[(&str, Alignment)]) -> String {
    if rows.is_empty() {
        return String::new();
    }
    let mut md = "## Alignment of the predicted wrist3d and eef6d (paper's alignment figure)\n\n\
                  At the first frame of two episodes per evaluation task, the predicted `wrist3d` chunk (red) and the \
                  `eef6d` chunk executed from the current end-effector poses (blue) are projected onto the head view. \
                  Distance: mean over steps and arms, in pixels of the policy's view.\n\n\
                  | run | mean distance (px) |\n|---|---:|\n"
        .to_string();
    for (name, (d, _)) in rows {
        md += &format!("| {name} | {} |\n", d.map_or("–".into(), |d| format!("{d:.1}")));
    }
    md += "\n";
    for (name, (_, images)) in rows {
        for img in images.iter().take(4) {
            md += &format!("![{name}]({img}) ");
        }
        md += "\n\n";
    }
    md
}

fn cell(rep: &EvalReport, task: &str) -> String {
    match rep.tasks.iter().find(|t| t.name == task) {
        Some(t) => format!(" {:.0}% ({:.0}%) |", 100.0 * t.success, 100.0 * t.progress),
        None => " – |".into(),
    }
}

/// Pooled success, trials and mean progress over `tasks`.
fn pooled(rep: &EvalReport, tasks: &[TaskKind]) -> (f64, usize, f64) {
    let rows: Vec<_> = rep
        .trials
        .iter()
        .filter(|t| tasks.iter().any(|k| k.name() == t.task))
        .collect();
    let n = rows.len();
    let succ = rows.iter().filter(|t| t.success).count() as f64 / n.max(1) as f64;
    let prog = rows.iter().map(|t| t.progress).sum::<f64>() / n.max(1) as f64;
    (succ, n, prog)
}

/// The 95 % Wilson interval of a pooled success rate `p` over `n` trials (the simulator's
/// [`wilson_ci95`] of the success count).
fn wilson(p: f64, n: usize) -> (f64, f64) {
    let k = (p * n as f64).round() as usize;
    wilson_ci95(k.min(n), n).map_or((0.0, 1.0), |[lo, hi]| (lo, hi))
}

#[cfg(test)]
mod tests {
    use super::verdict;

    #[test]
    fn the_claim_is_reproduced_only_when_the_intervals_separate() {
        assert!(verdict((0.8, 40, 0.9), (0.1, 40, 0.3)).starts_with("reproduced"));
        assert!(verdict((0.3, 10, 0.5), (0.2, 10, 0.4)).starts_with("in the paper's direction"));
        assert!(verdict((0.0, 18, 0.04), (0.0, 18, 0.01)).starts_with("not reproduced in success"));
        assert!(verdict((0.1, 18, 0.2), (0.3, 18, 0.4)).starts_with("not reproduced at this scale"));
    }
}
