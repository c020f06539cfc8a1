//! The expert success sweep: `cargo run --release -p bridgevla-sim --example sweep -- SEEDS [TASKS]
//! [EMBODIMENTS]` (default `all` and `robot,human_lab`);
//! prints one JSON line per task × embodiment and a summary line.
use bridgevla_sim::bench::expert_sweep;
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::TaskKind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seeds: usize = args.get(1).map_or(Ok(20), |s| s.parse())?;
    let tasks = TaskKind::parse_list(args.get(2).map_or("all", |s| s.as_str()))?;
    let embs: Vec<Embodiment> = match args.get(3) {
        Some(list) => list.split(',').map(str::parse).collect::<Result<_, _>>()?,
        None => vec![Embodiment::Robot, Embodiment::HumanLab],
    };
    let rows = expert_sweep(&tasks, &embs, 0, seeds)?;
    for r in &rows {
        println!("{}", serde_json::to_string(r)?);
    }
    let worst = rows.iter().map(|r| r.rate).fold(1.0, f64::min);
    println!(
        "{}",
        serde_json::json!({"rows": rows.len(), "min_rate": worst, "all_at_least_95": worst >= 0.95})
    );
    Ok(())
}
