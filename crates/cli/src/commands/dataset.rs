//! `bridgevla dataset info PATH` and `bridgevla dataset actions PATH --episode E --frame T
//! --horizon K [--action-hz HZ] --json` (SPEC §8): the second prints the unnormalized chunk of one
//! frame as one JSON object on its last line, with null for components the source kind does not
//! supervise.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_data::chunks::{chunk_at, chunk_json, default_components};
use bridgevla_data::egodex::EgoDexOptions;
use bridgevla_data::lerobot::RobotMapping;
use bridgevla_data::source::DatasetSource;
use serde_json::json;

use crate::args::{DatasetActionsArgs, DatasetCommand, DatasetInfoArgs};

/// Runs one `dataset` subcommand.
pub fn run(cmd: DatasetCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DatasetCommand::Info(a) => info(a),
        DatasetCommand::Actions(a) => actions(a),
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
