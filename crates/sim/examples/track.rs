//! IK tracking along one expert run: `cargo run --release -p bridgevla-sim --example track -- TASK SEED
//! [MIN_ERR_M]` prints progress changes and every robot frame whose commanded and reached end-effector poses differ by more
//! than MIN_ERR_M (default 1 mm), with the arm's joints — for finding where the arms cannot follow.
use bridgevla_sim::physics::Sim;
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let task: TaskKind = args.get(1).map_or("pick_place", |s| s.as_str()).parse()?;
    let seed: u64 = args.get(2).map_or(Ok(0), |s| s.parse())?;
    let min: f64 = args.get(3).map_or(Ok(1e-3), |s| s.parse())?;
    let setup = Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed });
    let mut sim = Sim::new(&setup.layout)?;
    let plan = setup.plan(&sim);
    let mut score = setup.score(&sim);
    let initial: Vec<String> = ["mw_hinge", "drawer_slide"]
        .iter()
        .filter_map(|j| sim.joint_value(j).map(|v| format!("{j}={v:.3}")))
        .collect();
    println!(
        "start {} (layout {:?})",
        initial.join(" "),
        setup.layout.fixtures.first()
    );
    for (t, f) in plan.frames.iter().enumerate() {
        sim.frame(f.pose, f.grip);
        if t > 0 && f.grip != plan.frames[t - 1].grip {
            let joints: Vec<String> = ["mw_hinge", "drawer_slide"]
                .iter()
                .filter_map(|j| sim.joint_value(j).map(|v| format!("{j}={v:.3}")))
                .collect();
            println!("t={t} grip -> {:?} {}", f.grip, joints.join(" "));
        }
        let now = setup.score(&sim);
        if now != score {
            println!(
                "t={t} progress {score} -> {now} held {:?}",
                sim.held().map(|h| h.is_some())
            );
            score = now;
        }
        for s in 0..2 {
            let Some(sol) = sim.ik_solution(s) else { continue };
            if sol.pos_err > min || sol.rot_err > 10.0 * min {
                let p = f.pose[s].translation.vector;
                let (r, pch, y) = f.pose[s].rotation.euler_angles();
                println!(
                    "t={t} side={s} err={:.4} m {:.4} rad target=({:.3},{:.3},{:.3}) rpy=({:.2},{:.2},{:.2}) q={:?}",
                    sol.pos_err,
                    sol.rot_err,
                    p.x,
                    p.y,
                    p.z,
                    r,
                    pch,
                    y,
                    sol.q.map(|v| (v * 100.0).round() / 100.0)
                );
            }
        }
    }
    println!("success {} score {}", setup.success(&sim), setup.score(&sim));
    Ok(())
}
