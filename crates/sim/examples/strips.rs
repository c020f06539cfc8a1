//! Renders PNG strips of expert episodes for eyeballing scenes: `cargo run -p bridgevla-sim --example
//! strips -- OUT_DIR SIZE EMBODIMENT TASK[,TASK...] [SEED]`. Each strip holds every 8th frame of the head
//! view, then (robot) the left and right wrist views of the same frames.

use std::path::PathBuf;

use bridgevla_sim::collect::record_episode;
use bridgevla_sim::media::{montage, write_png};
use bridgevla_sim::physics::Sim;
use bridgevla_sim::render::{Renderer, Rgb};
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(args.get(1).map_or("strips", |s| s.as_str()));
    let size: u32 = args.get(2).map_or(Ok(112), |s| s.parse())?;
    let emb: Embodiment = args.get(3).map_or("robot", |s| s.as_str()).parse()?;
    let tasks = TaskKind::parse_list(args.get(4).map_or("all", |s| s.as_str()))?;
    let seed: u64 = args.get(5).map_or(Ok(0), |s| s.parse())?;
    std::fs::create_dir_all(&out)?;
    let probe = Sim::with_offscreen(
        &Setup::new(tasks[0], emb, LayoutMode::Train { seed }).layout,
        size,
        size,
    )?;
    let mut r = Renderer::new(&probe, size, size)?;
    for task in tasks {
        let rec = record_episode(task, emb, seed, Some(&mut r))?;
        let mut frames: Vec<Rgb> = Vec::new();
        for view in bridgevla_data::episode::View::ALL {
            if let Some(src) = rec.episode.cameras.get(view) {
                for i in (0..src.len()).step_by(8) {
                    let img = src.frame(i)?;
                    frames.push(Rgb {
                        width: img.width as u32,
                        height: img.height as u32,
                        pixels: img.data,
                    });
                }
            }
        }
        let cols = rec.episode.len().div_ceil(8);
        write_png(
            &out.join(format!("{}_{}.png", task.name(), emb.as_str())),
            &montage(&frames, cols),
        )?;
        println!(
            "{task}: {} frames, success {}, progress {}",
            rec.episode.len(),
            rec.success,
            rec.progress
        );
    }
    Ok(())
}
