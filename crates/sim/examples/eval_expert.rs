//! The evaluation protocol with the scripted expert as the policy:
//! `cargo run -p bridgevla-sim --example eval_expert -- OUT_DIR [TASKS] [TRIALS]` writes
//! `results.json`, `results.md` and PNG strips of every trial under OUT_DIR, and prints the table.
use std::path::PathBuf;

use bridgevla_sim::eval::{EvalConfig, evaluate};
use bridgevla_sim::policy::ExpertPolicy;
use bridgevla_sim::tasks::TaskKind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(args.get(1).map_or("eval_expert", |s| s.as_str()));
    let tasks = TaskKind::parse_list(args.get(2).map_or("paper", |s| s.as_str()))?;
    let trials: usize = args.get(3).map_or(Ok(8), |s| s.parse())?;
    let cfg = EvalConfig {
        tasks,
        trials,
        strips: Some(out.join("strips")),
        ..EvalConfig::default()
    };
    let report = evaluate(&cfg, &mut ExpertPolicy::new(16))?;
    report.write(&out, "scripted_expert", "none")?;
    println!("{}", report.to_markdown());
    Ok(())
}
