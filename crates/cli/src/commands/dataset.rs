//! `bridgevla dataset info PATH` and `bridgevla dataset actions PATH --episode E --frame T
//! --horizon K [--action-hz HZ] --json` (SPEC §8): the second prints the unnormalized chunk of one
//! frame as one JSON object on its last line, with null for components the source kind does not
//! supervise. `bridgevla dataset frames PATH --episode E --frames 0,5 --out DIR` writes those frames of
//! every camera as bridgevla decodes them (`DIR/<view>_<frame>.png`, lossless) and prints one JSON line
//! naming each file with its size, so that other readers (LeRobot) can be compared pixel by pixel.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_data::chunks::{chunk_at, chunk_json, default_components};
use bridgevla_data::egodex::EgoDexOptions;
use bridgevla_data::lerobot::RobotMapping;
use bridgevla_data::source::DatasetSource;
use serde_json::json;

use bridgevla_data::episode::View;
use bridgevla_data::image::encode_png;

use crate::args::{DatasetActionsArgs, DatasetCommand, DatasetFramesArgs, DatasetInfoArgs};

/// Runs one `dataset` subcommand.
pub fn run(cmd: DatasetCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DatasetCommand::Info(a) => info(a),
        DatasetCommand::Actions(a) => actions(a),
        DatasetCommand::Frames(a) => frames(a),
    }
}

fn open(
    path: &std::path::Path,
    mapping: Option<&std::path::Path>,
    hand_closure: bool,
) -> anyhow::Result<DatasetSource> {
    let mapping = mapping.map(RobotMapping::read).transpose()?;
    let egodex = EgoDexOptions {
        hand_closure,
        video: false,
        ..EgoDexOptions::default()
    };
    DatasetSource::open(path, mapping, egodex).with_context(|| format!("opening {}", path.display()))
}

fn info(a: DatasetInfoArgs) -> anyhow::Result<ExitCode> {
    let src = open(&a.path, a.mapping.as_deref(), false)?;
    let mut out = json!({
        "path": a.path.display().to_string(),
        "episodes": src.len(),
        "fps": src.fps(),
        "source_kind": src.source_kind().name(),
    });
    match &src {
        DatasetSource::LeRobot(d) => {
            out["format"] = json!(format!("lerobot {}", d.info().codebase_version));
            out["frames"] = json!(d.total_frames());
            out["tasks"] = json!(d.info().total_tasks);
            out["views"] = json!(
                d.views()
                    .iter()
                    .map(|(v, k)| json!({"view": v, "key": k}))
                    .collect::<Vec<_>>()
            );
            out["features"] = json!(
                d.info()
                    .features
                    .iter()
                    .map(|(k, f)| json!({"name": k, "dtype": f.dtype, "shape": f.dims()}))
                    .collect::<Vec<_>>()
            );
        }
        DatasetSource::EgoDex { files, .. } => {
            out["format"] = json!("egodex");
            out["files"] = json!(files.len());
        }
    }
    if !a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!("{out}");
    }
    Ok(ExitCode::SUCCESS)
}

fn actions(a: DatasetActionsArgs) -> anyhow::Result<ExitCode> {
    let src = open(&a.path, a.mapping.as_deref(), a.hand_closure)?;
    let path = src.episode_path(a.episode);
    let ep = src
        .read_episode(a.episode, false)
        .with_context(|| format!("reading episode {}", a.episode))?;
    let chunk = chunk_at(
        &ep,
        &path,
        a.frame,
        a.horizon,
        a.action_hz,
        default_components(&ep),
    )
    .with_context(|| format!("frame {} of episode {}", a.frame, a.episode))?;
    let out = chunk_json(&chunk);
    if a.json {
        println!("{out}");
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(ExitCode::SUCCESS)
}

fn frames(a: DatasetFramesArgs) -> anyhow::Result<ExitCode> {
    let src = open(&a.path, a.mapping.as_deref(), false)?;
    let ep = src
        .read_episode(a.episode, true)
        .with_context(|| format!("reading episode {} of {}", a.episode, a.path.display()))?;
    if let Some(&bad) = a.frames.iter().find(|&&f| f >= ep.len()) {
        anyhow::bail!(
            "--frames: frame {bad} is past the end of episode {} ({} frames)",
            a.episode,
            ep.len()
        );
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut views = Vec::new();
    for view in View::ALL {
        let Some(source) = ep.cameras.get(view) else {
            continue;
        };
        let name = serde_json::to_value(view)?;
        let name = name.as_str().unwrap_or("view");
        let images = source
            .frames(&a.frames)
            .with_context(|| format!("decoding {name} frames of episode {}", a.episode))?;
        let mut files = Vec::new();
        for (&f, img) in a.frames.iter().zip(&images) {
            let file = a.out.join(format!("{name}_{f:06}.png"));
            let png = encode_png(img).map_err(|e| anyhow::anyhow!("encoding {}: {e}", file.display()))?;
            std::fs::write(&file, png).with_context(|| format!("writing {}", file.display()))?;
            files.push(json!({"frame": f, "file": file.display().to_string(), "width": img.width, "height": img.height}));
        }
        // The column this view was read from (a mapped dataset names its own).
        let key = match &src {
            DatasetSource::LeRobot(d) => d
                .views()
                .into_iter()
                .find(|(v, _)| *v == view)
                .map_or(view.feature_key().to_string(), |(_, k)| k.to_string()),
            DatasetSource::EgoDex { .. } => view.feature_key().to_string(),
        };
        views.push(json!({"view": name, "key": key, "files": files}));
    }
    println!(
        "{}",
        json!({"episode": a.episode, "frames": ep.len(), "instruction": ep.instruction, "views": views})
    );
    Ok(ExitCode::SUCCESS)
}
