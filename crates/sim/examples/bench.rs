//! Collection throughput benchmark: `cargo run -p bridgevla-sim --example bench -- [EPISODES] [SIZE]`.
//! Runs the experts of all 16 tasks in turn with rendering (robot: head + two wrist views; human: head
//! only) and prints one JSON object per embodiment, the last line being a summary.
use bridgevla_sim::bench::collection_speed;
use bridgevla_sim::collect::{CollectConfig, collect};
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::TaskKind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let episodes: usize = args.get(1).map_or(Ok(32), |s| s.parse())?;
    let size: u32 = args.get(2).map_or(Ok(112), |s| s.parse())?;
    let mut out = Vec::new();
    for emb in [Embodiment::Robot, Embodiment::HumanLab] {
        let r = collection_speed(&TaskKind::ALL, emb, episodes, size)?;
        println!("{}", serde_json::to_string(&r)?);
        out.push(r);
    }
    // The whole `sim collect` path, PNG encoding and parquet writing included.
    let dir = std::env::temp_dir().join(format!("bridgevla_sim_bench_{}", std::process::id()));
    let cfg = CollectConfig {
        embodiment: Embodiment::Robot,
        tasks: TaskKind::ALL.to_vec(),
        episodes: episodes.div_ceil(16),
        seed: 2000,
        out: dir.clone(),
        image_size: size,
        perturb: None,
    };
    let written = collect(&cfg)?;
    let _ = std::fs::remove_dir_all(&dir);
    println!("{}", serde_json::to_string(&written)?);
    println!(
        "{}",
        serde_json::json!({
            "robot_episodes_per_s": out[0].episodes_per_s,
            "human_episodes_per_s": out[1].episodes_per_s,
            "robot_collect_written_episodes_per_s": written.episodes_per_s,
            "image_size": size,
        })
    );
    Ok(())
}
