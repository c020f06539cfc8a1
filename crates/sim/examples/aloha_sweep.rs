//! The ALOHA expert success sweep (issue 22's ≥ 95 % check): `cargo run --release -p bridgevla-sim
//! --example aloha_sweep -- [SEEDS] [TASKS]` (default 100 seeds, both tasks); ACT's scripted experts run
//! through the policy path (relative eef6d chunks of 10). Prints one JSON line per task and a summary
//! line. Needs the gym-aloha assets (`scripts/setup_aloha.sh`).
use bridgevla_sim::aloha::{AlohaTask, AssetDir, expert_sweep};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = args.get(1).map_or(Ok(100), |s| s.parse())?;
    let tasks: Vec<AlohaTask> = match args.get(2) {
        Some(list) => list.split(',').map(str::parse).collect::<Result<_, _>>()?,
        None => AlohaTask::ALL.to_vec(),
    };
    let dir = AssetDir::locate();
    let mut worst = 1.0f64;
    for task in &tasks {
        let r = expert_sweep(*task, 0..seeds, &dir, 10)?;
        worst = worst.min(r.rate);
        println!("{}", serde_json::to_string(&r)?);
    }
    println!(
        "{}",
        serde_json::json!({"rows": tasks.len(), "min_rate": worst, "all_at_least_95": worst >= 0.95})
    );
    Ok(())
}
