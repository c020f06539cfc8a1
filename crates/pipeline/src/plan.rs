//! What a pipeline trains, evaluates and reports, read from data: a plan file (`recipes/sim/plans/
//! quickstart.toml`, `study.toml`: [`PlanFile`]) names runs of the run catalogue (`runs.toml`:
//! [`Catalogue`]), the report's comparisons, the runs of the alignment figure, the learning ladder's rungs,
//! and its scales. [`Plan`] is one plan at one scale, checked whole before anything runs: every run named
//! exists and trains a committed recipe, a run's `init_from` is trained before it, the alignment's runs
//! are trained and the ladder's evaluated.
//!
//! ```
//! use bridgevla_pipeline::plan::{Plan, Stage};
//! let plan = Plan::embedded("quickstart", "smoke").unwrap();
//! assert_eq!(plan.scale.preset, "tiny");
//! let names: Vec<&str> = plan.runs.iter().map(|r| r.name.as_str()).collect();
//! assert_eq!(names, ["stage1_human", "stage2_cotrain", "stage3_fewshot", "pick_place_only"]);
//! assert_eq!(plan.runs[2].stage, Stage::III);
//! assert!(plan.memorise.is_none()); // the smoke quickstart has no memorise steps
//! ```

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::error::PlanError;
use crate::recipes::{PLANS, RECIPES, RUNS};
use crate::scale::{Scale, ScaleFile};

/// The training stage a run belongs to: which of the scale's steps it trains for, and its stage in
/// `results.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Stage {
    I,
    II,
    III,
}

impl Stage {
    /// 0, 1, 2.
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Stage::I => "I",
            Stage::II => "II",
            Stage::III => "III",
        }
    }
}

/// One run of `runs.toml` as written (its name is the table's key).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunFile {
    pub recipe: String,
    pub stage: Stage,
    #[serde(default)]
    pub init_from: Option<String>,
    pub evaluate: bool,
    pub label: String,
    pub chain: String,
}

/// One training run: a committed recipe, optionally re-initialised from another run of the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    pub name: String,
    /// A file name of `recipes/sim` (one of [`RECIPES`]).
    pub recipe: String,
    pub stage: Stage,
    /// Overrides the recipe's init: a run of the same plan, trained before this one.
    pub init_from: Option<String>,
    /// Closed-loop evaluation (Stage I trains no executable action).
    pub evaluate: bool,
    /// The method's name in the report's tables.
    pub label: String,
    /// The chain, for the report.
    pub chain: String,
}

/// The run catalogue: every run a plan can name, by name.
#[derive(Debug, Clone)]
pub struct Catalogue {
    runs: BTreeMap<String, Run>,
}

/// The learning ladder's memorise rung trains this run of the catalogue.
pub const MEMORISE_RUN: &str = "memorise";

impl Catalogue {
    /// Parses `runs.toml`; every run must train a committed recipe.
    pub fn parse(text: &str) -> Result<Self, PlanError> {
        let files: BTreeMap<String, RunFile> = toml::from_str(text).map_err(|source| PlanError::Toml {
            file: "runs.toml".into(),
            source,
        })?;
        let mut runs = BTreeMap::new();
        for (name, f) in files {
            if !RECIPES.iter().any(|(r, _)| *r == f.recipe) {
                return Err(PlanError::UnknownRecipe {
                    run: name,
                    recipe: f.recipe,
                    known: RECIPES.map(|(r, _)| r).join(", "),
                });
            }
            let run = Run {
                name: name.clone(),
                recipe: f.recipe,
                stage: f.stage,
                init_from: f.init_from,
                evaluate: f.evaluate,
                label: f.label,
                chain: f.chain,
            };
            runs.insert(name, run);
        }
        Ok(Catalogue { runs })
    }

    pub fn get(&self, name: &str) -> Option<&Run> {
        self.runs.get(name)
    }

    pub fn runs(&self) -> impl Iterator<Item = &Run> {
        self.runs.values()
    }
}

/// A table of the report: one row per run, in this order.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Comparison {
    pub title: String,
    /// Runs of the catalogue; a run the plan does not evaluate is left out of the table.
    pub rows: Vec<String>,
}

/// A closed-loop rung of the learning ladder: what a run shows about learning, read from its pooled
/// success over the evaluation tasks.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rung {
    pub rung: u8,
    /// An evaluated run of the plan.
    pub run: String,
    pub what: String,
}

/// On-policy corrections of a run, as written: after its evaluation, the scale's `dagger_rounds` rounds
/// each take over the latest policy's closed-loop runs on the training layouts of the dataset `layouts`
/// (robot demos of the evaluation tasks: `robot_fewshot` or `robot_tasks`) and train on.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaggerFile {
    /// An evaluated run of the plan.
    pub run: String,
    /// A dataset of [`crate::collect::DATASETS`] holding robot demos of the evaluation tasks; the run's
    /// recipe must train on it.
    pub layouts: String,
    /// The ladder rung the rounds' results are entered under.
    pub rung: u8,
}

/// One round of on-policy corrections ([`crate::dagger`]): `run` is trained from `from` (the taken-over
/// run, or the previous round) on the recipe's data plus the takeovers of rounds 1..=`round`.
#[derive(Debug, Clone, PartialEq)]
pub struct DaggerRound {
    /// `<run>_dagger<round>`: the taken-over run's recipe, stage and evaluation, re-initialised from
    /// `from`.
    pub run: Run,
    /// The run whose checkpoint this round takes over.
    pub from: String,
    pub round: usize,
    /// The dataset whose training layouts are taken over (`data/sim/<name>`; the run trains on it).
    pub layouts: &'static str,
    /// Its first layout seed and its episodes per task: the takeovers replay those layouts.
    pub layout_seed: u64,
    pub layout_count: usize,
    /// The takeover datasets (`data/sim/<name>`) of rounds 1..=round, this round's last.
    pub takeovers: Vec<String>,
}

/// A plan file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanFile {
    pub title: String,
    /// Trained in this order; the evaluated ones are evaluated in this order.
    pub runs: Vec<String>,
    pub comparisons: Vec<Comparison>,
    /// Runs whose predicted wrist3d and eef6d are projected onto the head view (the alignment figure).
    pub alignment: Vec<String>,
    pub ladder: Vec<Rung>,
    /// Runs that get on-policy corrections at scales with `dagger_rounds`.
    #[serde(default)]
    pub dagger: Vec<DaggerFile>,
    pub scales: BTreeMap<String, ScaleFile>,
}

/// One plan at one scale, checked against the catalogue.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub title: String,
    pub scale: Scale,
    pub runs: Vec<Run>,
    pub comparisons: Vec<Comparison>,
    pub alignment: Vec<String>,
    /// The learning ladder's closed-loop rungs (above memorise), each DAgger round's after its run's.
    pub ladder: Vec<Rung>,
    /// The rounds of on-policy corrections, in order (each `[[dagger]]` entry's rounds in turn); each
    /// round's run is evaluated and has a ladder rung, and each entry a comparison table.
    pub dagger: Vec<DaggerRound>,
    /// The memorise rung's run ([`MEMORISE_RUN`]): `Some` when the scale has `memorise_steps`.
    pub memorise: Option<Run>,
}

impl PlanFile {
    /// Parses the plan file `file` (its name, for errors).
    pub fn parse(file: &str, text: &str) -> Result<Self, PlanError> {
        toml::from_str(text).map_err(|source| PlanError::Toml {
            file: file.into(),
            source,
        })
    }

    pub fn scale_names(&self) -> impl Iterator<Item = &str> {
        self.scales.keys().map(String::as_str)
    }

    /// The plan at scale `scale`, with its runs from `catalogue`.
    pub fn into_plan(self, file: &str, catalogue: &Catalogue, scale: &str) -> Result<Plan, PlanError> {
        let known = self.scale_names().collect::<Vec<_>>().join(", ");
        let scale_file = self.scales.get(scale).cloned().ok_or(PlanError::UnknownScale {
            plan: file.into(),
            scale: scale.into(),
            known,
        })?;
        let scale = scale_file.into_runtime(file, scale)?;
        let lookup = |field: &'static str, name: &str| {
            catalogue.get(name).ok_or_else(|| PlanError::UnknownRun {
                plan: file.into(),
                field,
                run: name.into(),
            })
        };
        let mut runs: Vec<Run> = Vec::new();
        for name in &self.runs {
            let run = lookup("runs", name)?;
            if runs.iter().any(|r| r.name == *name) {
                return Err(PlanError::DuplicateRun {
                    plan: file.into(),
                    run: name.clone(),
                });
            }
            if let Some(from) = &run.init_from
                && !runs.iter().any(|r| r.name == *from)
            {
                return Err(PlanError::InitNotEarlier {
                    plan: file.into(),
                    run: name.clone(),
                    init_from: from.clone(),
                });
            }
            runs.push(run.clone());
        }
        for c in &self.comparisons {
            for row in &c.rows {
                lookup("comparisons", row)?;
            }
        }
        let not_in_plan = |field, run: &str, need| PlanError::NotInPlan {
            plan: file.into(),
            field,
            run: run.into(),
            need,
        };
        for name in &self.alignment {
            lookup("alignment", name)?;
            if !runs.iter().any(|r| r.name == *name) {
                return Err(not_in_plan("alignment", name, "train"));
            }
        }
        for rung in &self.ladder {
            lookup("ladder", &rung.run)?;
            if !runs.iter().any(|r| r.name == rung.run && r.evaluate) {
                return Err(not_in_plan("ladder", &rung.run, "evaluate"));
            }
        }
        let memorise = match scale.memorise_steps {
            0 => None,
            _ => Some(lookup("memorise", MEMORISE_RUN)?.clone()),
        };
        let (mut comparisons, mut ladder) = (self.comparisons, self.ladder);
        let mut dagger = Vec::new();
        for entry in &self.dagger {
            let Some(base) = runs.iter().find(|r| r.name == entry.run && r.evaluate) else {
                lookup("dagger", &entry.run)?;
                return Err(not_in_plan("dagger", &entry.run, "evaluate"));
            };
            let rounds = dagger_rounds(file, &scale, base, entry)?;
            if rounds.is_empty() {
                continue;
            }
            comparisons.push(Comparison {
                title: format!(
                    "On-policy corrections (DAgger) of {}: the expert's takeovers of its own closed-loop runs on its \
                     training layouts",
                    base.label
                ),
                rows: std::iter::once(base.name.clone())
                    .chain(rounds.iter().map(|r| r.run.name.clone()))
                    .collect(),
            });
            for r in &rounds {
                ladder.push(Rung {
                    rung: entry.rung,
                    run: r.run.name.clone(),
                    what: format!(
                        "{} after {} round{} of on-policy corrections (DAgger)",
                        base.label,
                        r.round,
                        if r.round == 1 { "" } else { "s" }
                    ),
                });
            }
            dagger.extend(rounds);
        }
        Ok(Plan {
            title: self.title,
            scale,
            runs,
            comparisons,
            alignment: self.alignment,
            ladder,
            dagger,
            memorise,
        })
    }
}

/// The scale's rounds of `entry` over `base` (none when the scale has no `dagger_rounds`).
fn dagger_rounds(
    file: &str,
    scale: &Scale,
    base: &Run,
    entry: &DaggerFile,
) -> Result<Vec<DaggerRound>, PlanError> {
    let bad = |message: String| PlanError::BadDagger {
        plan: file.into(),
        run: entry.run.clone(),
        message,
    };
    let layouts = crate::collect::DATASETS
        .into_iter()
        .find(|d| d.name == entry.layouts)
        .ok_or_else(|| {
            bad(format!(
                "`layouts` names `{}`, which is not a dataset",
                entry.layouts
            ))
        })?;
    if layouts.embodiment != bridgevla_sim::scene::Embodiment::Robot
        || layouts.tasks != crate::collect::Tasks::Evaluation
    {
        return Err(bad(format!(
            "`layouts` names `{}`, which holds no robot demos of the evaluation tasks",
            layouts.name
        )));
    }
    if scale.dagger_rounds == 0 {
        return Ok(Vec::new());
    }
    if (layouts.episodes)(scale) == 0 {
        return Err(bad(format!(
            "scale `{}` collects no `{}` episodes to take over",
            scale.name, layouts.name
        )));
    }
    let mut rounds: Vec<DaggerRound> = Vec::new();
    for round in 1..=scale.dagger_rounds {
        let from = rounds.last().map_or(&base.name, |r| &r.run.name).clone();
        let mut takeovers = rounds.last().map(|r| r.takeovers.clone()).unwrap_or_default();
        takeovers.push(format!("{}_takeovers{round}", base.name));
        rounds.push(DaggerRound {
            run: Run {
                name: format!("{}_dagger{round}", base.name),
                init_from: Some(from.clone()),
                label: format!("{} + DAgger ×{round}", base.label),
                chain: format!("{} → DAgger ×{round}", base.chain),
                ..base.clone()
            },
            from,
            round,
            layouts: layouts.name,
            layout_seed: scale.seed + layouts.offset,
            layout_count: (layouts.episodes)(scale),
            takeovers,
        });
    }
    Ok(rounds)
}

impl Plan {
    /// The committed plan `name` (`quickstart` or `study`, see [`PLANS`]) at its scale `scale`.
    pub fn embedded(name: &str, scale: &str) -> Result<Self, PlanError> {
        let (_, text) = PLANS
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| PlanError::UnknownPlan {
                name: name.into(),
                known: PLANS.map(|(n, _)| n).join(", "),
            })?;
        let file = format!("{name}.toml");
        PlanFile::parse(&file, text)?.into_plan(&file, &Catalogue::parse(RUNS)?, scale)
    }

    /// The run of this plan called `name`.
    pub fn run(&self, name: &str) -> Option<&Run> {
        self.runs.iter().find(|r| r.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recipes::recipe;

    const SCALE: &str = r#"
        [scales.s]
        preset = "tiny"
        tasks = ["open_drawer"]
        human_wild_episodes = 1
        human_lab_episodes = 1
        pick_place_episodes = 1
        fewshot_episodes = 1
        robot_task_episodes = 0
        memorise_steps = 0
        dagger_rounds = 0
        dagger_steps = 0
        vl_episodes = 1
        steps = [2, 2, 2]
        lr_scale = 1.0
        batch_size = 2
        vl_batch_size = 2
        kv_repeat = 2
        trials = 1
        seed = 0
    "#;

    fn plan(head: &str) -> Result<Plan, PlanError> {
        let text = format!("title = \"t\"\n{head}\n{SCALE}");
        PlanFile::parse("p.toml", &text)?.into_plan("p.toml", &Catalogue::parse(RUNS).unwrap(), "s")
    }

    #[test]
    fn every_committed_plan_parses_at_every_scale_and_names_committed_recipes() {
        let catalogue = Catalogue::parse(RUNS).unwrap();
        assert!(catalogue.get(MEMORISE_RUN).is_some());
        for run in catalogue.runs() {
            assert!(recipe(&run.recipe).is_some(), "{}: {}", run.name, run.recipe);
        }
        for (name, text) in PLANS {
            let file = PlanFile::parse(name, text).unwrap();
            let scales: Vec<String> = file.scale_names().map(String::from).collect();
            assert!(!scales.is_empty(), "{name} has no scale");
            for scale in scales {
                let plan = Plan::embedded(name, &scale).unwrap_or_else(|e| panic!("{name} at {scale}: {e}"));
                assert_eq!(plan.scale.name, scale);
                let named = plan
                    .runs
                    .iter()
                    .map(|r| r.name.as_str())
                    .chain(
                        plan.comparisons
                            .iter()
                            .flat_map(|c| c.rows.iter().map(String::as_str)),
                    )
                    .chain(plan.alignment.iter().map(String::as_str))
                    .chain(plan.ladder.iter().map(|r| r.run.as_str()))
                    .chain(plan.memorise.iter().map(|r| r.name.as_str()));
                for run in named {
                    // A DAgger round's run is its taken-over run's recipe under a name of its own.
                    let round = plan.dagger.iter().find(|r| r.run.name == run).map(|r| &r.run);
                    let run = round
                        .or_else(|| catalogue.get(run))
                        .unwrap_or_else(|| panic!("{name}: `{run}` is no run of the catalogue"));
                    assert!(
                        recipe(&run.recipe).is_some(),
                        "{name}: {} trains {}",
                        run.name,
                        run.recipe
                    );
                }
            }
        }
    }

    #[test]
    fn the_commands_scales_exist() {
        for (plan, scale) in [
            ("quickstart", "quickstart"),
            ("quickstart", "tiny"),
            ("quickstart", "smoke"),
            ("study", "small"),
            ("study", "full"),
            ("study", "smoke"),
        ] {
            Plan::embedded(plan, scale).unwrap();
        }
        let full = Plan::embedded("study", "full").unwrap();
        assert_eq!(full.scale.tasks, bridgevla_sim::tasks::TaskKind::PAPER);
        assert!(full.memorise.is_some());
    }

    #[test]
    fn unknown_fields_and_names_are_errors_that_say_where() {
        let e = plan("runs = []\ncomparisons = []\nalignment = []\nladder = []\nsteps = 3").unwrap_err();
        assert!(matches!(e, PlanError::Toml { .. }), "{e}");
        let source = std::error::Error::source(&e).unwrap().to_string();
        assert!(source.contains("unknown field `steps`"), "{source}");

        let e = plan("runs = [\"stage2\"]\ncomparisons = []\nalignment = []\nladder = []").unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.toml: `runs` names run `stage2`, which runs.toml does not define"
        );
        let e =
            plan("runs = [\"stage1_to_stage3\"]\ncomparisons = []\nalignment = []\nladder = []").unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.toml: run `stage1_to_stage3` starts from `stage1_human`, which the plan does not train before it"
        );
        let e = plan(
            "runs = [\"stage1_human\"]\ncomparisons = []\nalignment = []\n\
             ladder = [{ rung = 2, run = \"stage1_human\", what = \"w\" }]",
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.toml: `ladder` names run `stage1_human`, which the plan does not evaluate"
        );
        let e = plan("runs = []\ncomparisons = []\nalignment = [\"no_binding\"]\nladder = []").unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.toml: `alignment` names run `no_binding`, which the plan does not train"
        );
        let e = Plan::embedded("quickstart", "small").unwrap_err();
        assert_eq!(
            e.to_string(),
            "quickstart.toml has no scale `small` (known: quickstart, smoke, tiny)"
        );
    }

    #[test]
    fn a_scales_ensemble_is_optional_and_a_finite_number_at_least_zero() {
        let at = |extra: &str| {
            let text = format!(
                "title = \"t\"\nruns = []\ncomparisons = []\nalignment = []\nladder = []\n{SCALE}{extra}"
            );
            PlanFile::parse("p.toml", &text)?.into_plan("p.toml", &Catalogue::parse(RUNS).unwrap(), "s")
        };
        assert_eq!(at("").unwrap().scale.ensemble, None);
        assert_eq!(at("ensemble = 0.01").unwrap().scale.ensemble, Some(0.01));
        for bad in ["-0.5", "nan"] {
            let e = at(&format!("ensemble = {bad}")).unwrap_err().to_string();
            assert!(e.contains("ensemble must be a finite number ≥ 0"), "{bad}: {e}");
        }
    }

    #[test]
    fn dagger_rounds_train_on_from_the_previous_round_and_join_the_ladder_and_the_tables() {
        let plan = Plan::embedded("quickstart", "tiny").unwrap();
        assert_eq!(plan.scale.dagger_rounds, 3);
        let names: Vec<&str> = plan.dagger.iter().map(|r| r.run.name.as_str()).collect();
        assert_eq!(
            names,
            (1..=3)
                .map(|r| format!("stage3_fewshot_dagger{r}"))
                .collect::<Vec<_>>()
        );
        let base = plan.run("stage3_fewshot").unwrap();
        for (i, r) in plan.dagger.iter().enumerate() {
            let from = if i == 0 {
                "stage3_fewshot".to_string()
            } else {
                names[i - 1].to_string()
            };
            assert_eq!(r.from, from);
            assert_eq!(r.run.init_from.as_deref(), Some(from.as_str()));
            assert_eq!(
                (&r.run.recipe, r.run.stage, r.run.evaluate),
                (&base.recipe, base.stage, true)
            );
            assert_eq!(r.round, i + 1);
            let takeovers: Vec<String> = (1..=i + 1)
                .map(|q| format!("stage3_fewshot_takeovers{q}"))
                .collect();
            assert_eq!(r.takeovers, takeovers);
            // The few-shot demos' layouts: the collection's seeds and episodes per task.
            assert_eq!(
                (r.layouts, r.layout_seed, r.layout_count),
                ("robot_fewshot", 30_000, 10)
            );
            assert!(plan.ladder.iter().any(|g| g.rung == 3 && g.run == r.run.name));
        }
        let table = plan.comparisons.last().unwrap();
        assert!(
            table.title.starts_with("On-policy corrections (DAgger)"),
            "{}",
            table.title
        );
        assert_eq!(table.rows[0], "stage3_fewshot");
        assert_eq!(table.rows[1..], names[..]);

        // Without rounds at the scale, nothing is added.
        let plain = Plan::embedded("quickstart", "quickstart").unwrap();
        assert!(plain.dagger.is_empty());
        assert!(plain.ladder.iter().all(|g| !g.run.contains("dagger")));
        assert!(plain.comparisons.iter().all(|c| !c.title.contains("DAgger")));
    }

    #[test]
    fn a_dagger_entry_must_take_over_an_evaluated_run_on_collected_robot_demos() {
        let with_rounds = |head: &str| {
            let scale = SCALE.replace("dagger_rounds = 0", "dagger_rounds = 1");
            let text = format!("title = \"t\"\n{head}\n{scale}");
            PlanFile::parse("p.toml", &text)?.into_plan("p.toml", &Catalogue::parse(RUNS).unwrap(), "s")
        };
        let head = |run: &str, layouts: &str| {
            format!(
                "runs = [\"stage1_human\", \"stage2_cotrain\", \"stage3_fewshot\"]\ncomparisons = []\nalignment = []\n\
                 ladder = []\ndagger = [{{ run = \"{run}\", layouts = \"{layouts}\", rung = 3 }}]"
            )
        };
        assert_eq!(
            with_rounds(&head("stage3_fewshot", "robot_fewshot"))
                .unwrap()
                .dagger
                .len(),
            1
        );
        let e = with_rounds(&head("stage3_fewshot", "human_lab")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.toml: `dagger` of run `stage3_fewshot`: `layouts` names `human_lab`, which holds no robot demos of the \
             evaluation tasks"
        );
        let e = with_rounds(&head("stage3_fewshot", "robot_demos")).unwrap_err();
        assert!(
            e.to_string()
                .ends_with("`layouts` names `robot_demos`, which is not a dataset"),
            "{e}"
        );
        // The test scale collects no `robot_tasks` episodes (robot_task_episodes = 0).
        let e = with_rounds(&head("stage3_fewshot", "robot_tasks")).unwrap_err();
        assert!(
            e.to_string()
                .ends_with("scale `s` collects no `robot_tasks` episodes to take over"),
            "{e}"
        );
        let e = with_rounds(&head("stage1_human", "robot_fewshot")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.toml: `dagger` names run `stage1_human`, which the plan does not evaluate"
        );
    }

    #[test]
    fn a_run_must_train_a_committed_recipe() {
        let e = Catalogue::parse(
            "[x]\nrecipe = \"nope.toml\"\nstage = \"II\"\nevaluate = true\nlabel = \"l\"\nchain = \"c\"",
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("runs.toml: run `x` trains `nope.toml`, which is not a committed recipe"),
            "{e}"
        );
        let e = Catalogue::parse("[x]\nrecipe = \"memorise.toml\"\nstage = \"IV\"").unwrap_err();
        let source = std::error::Error::source(&e).unwrap().to_string();
        assert!(source.contains("unknown variant `IV`"), "{source}");
    }
}
