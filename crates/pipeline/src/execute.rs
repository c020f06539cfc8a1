//! Runs a [`Plan`] into an output folder ([`OutputFolder`]): writes the committed recipes, collects the
//! data and pools its statistics, trains every run, evaluates the executable ones, runs the rounds of
//! on-policy corrections (each round's takeovers, training and evaluation), projects the
//! alignment figure's runs, climbs the learning ladder, then writes `results.json` and `report.md`.
//! Every phase that is already complete in the folder is skipped, so a second invocation resumes; the
//! phases this invocation ran are timed ([`Timer`]) for the report's wall-time table.

use std::path::Path;
use std::time::Instant;

use serde_json::json;

use crate::alignment::align;
use crate::collect::{collect_all, statistics};
use crate::dagger;
use crate::error::{PipelineError, Result};
use crate::evaluate::{STRIPS_RUN, evaluate_run};
use crate::folder::{self, OutputFolder};
use crate::ladder;
use crate::plan::{Plan, Stage};
use crate::recipes::write_recipes;
use crate::report::{self, ReportInput};
use crate::train::train_run;

/// The wall time of each phase run, in order.
#[derive(Debug, Default)]
pub struct Timer {
    pub phases: Vec<(String, f64)>,
}

impl Timer {
    /// Runs `f` as phase `name`; an error is not timed.
    pub fn time<T>(&mut self, name: String, f: impl FnOnce() -> Result<T>) -> Result<T> {
        let t = Instant::now();
        let out = f()?;
        self.phases.push((name, t.elapsed().as_secs_f64()));
        Ok(out)
    }
}

impl Plan {
    /// Runs everything into `out` (resuming what is there).
    pub fn execute(&self, out: &Path) -> Result<()> {
        let started = Instant::now();
        let out = OutputFolder::new(out);
        let s = &self.scale;
        let mut timer = Timer::default();
        write_recipes(&out.recipes())?;
        let datasets = collect_all(&out, s, &mut timer)?;
        timer.time("statistics".into(), || statistics(&out, s, &datasets))?;
        for run in &self.runs {
            timer.time(format!("train {}", run.name), || {
                train_run(&out, s, run, s.steps(run.stage), run.stage != Stage::I)
            })?;
        }
        let mut evaluations = Vec::new();
        let mut evaluated = Vec::new();
        for run in self.runs.iter().filter(|r| r.evaluate) {
            let report = timer.time(format!("evaluate {}", run.name), || evaluate_run(&out, s, run))?;
            evaluations.extend(report.evaluations(&run.name, run.stage.as_str()));
            evaluated.push((run, report));
        }
        for round in &self.dagger {
            let run = &round.run;
            timer.time(format!("dagger {}", run.name), || {
                dagger::run_round(&out, s, round)
            })?;
            let report = timer.time(format!("evaluate {}", run.name), || evaluate_run(&out, s, run))?;
            evaluations.extend(report.evaluations(&run.name, run.stage.as_str()));
            evaluated.push((run, report));
        }
        let mut alignment = Vec::new();
        for name in &self.alignment {
            let a = timer.time(format!("alignment {name}"), || align(&out, s, name))?;
            alignment.push((name.clone(), a));
        }
        let mut rungs = Vec::new();
        if let Some(run) = &self.memorise {
            rungs.extend(timer.time("memorise rung".into(), || ladder::memorise(&out, self, run))?);
        }
        rungs.extend(ladder::closed_loop(self, &evaluated));
        let results = json!({ "evaluations": evaluations, "ladder": rungs });
        let path = out.results();
        let text = serde_json::to_string_pretty(&results).map_err(PipelineError::json("encoding", &path))?;
        folder::write(&path, text)?;
        let input = ReportInput {
            plan: self,
            evaluated: &evaluated,
            loss_plots: self
                .runs
                .iter()
                .filter(|r| out.run(&r.name).join("loss.png").exists())
                .collect(),
            strips: folder::pngs(&out.eval(STRIPS_RUN).join("strips")),
            ladder: &rungs,
            alignment: &alignment,
            phases: &timer.phases,
            seconds: started.elapsed().as_secs_f64(),
        };
        folder::write(&out.report(), report::render(&input))?;
        eprintln!("wrote {} and {}", out.report().display(), out.results().display());
        Ok(())
    }
}
