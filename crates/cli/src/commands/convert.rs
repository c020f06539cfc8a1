//! `bridgevla convert egodex|lerobot INPUT --out DIR [--mapping FILE] [--images video|png]`:
//! every readable episode is written in the project's v3.0 schema; bad episodes are reported
//! (file, field, frame) and skipped.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_data::convert::convert;
use bridgevla_data::egodex::EgoDexOptions;
use bridgevla_data::lerobot::{ImageStorage, RobotMapping};
use bridgevla_data::source::DatasetSource;
use indicatif::{ProgressBar, ProgressStyle};

use bridgevla_data::capture::{CaptureOptions, import_capture};
use bridgevla_data::lerobot::mapping::CameraConvention;
use bridgevla_data::lerobot::{DatasetMeta, LeRobotWriter};

use crate::args::{CaptureArgs, ConvertArgs, ConvertCommand};

/// Runs one `convert` subcommand.
pub fn run(cmd: ConvertCommand) -> anyhow::Result<ExitCode> {
    let (a, egodex) = match cmd {
        ConvertCommand::Egodex(a) => (a, true),
        ConvertCommand::Lerobot(a) => (a, false),
        ConvertCommand::Capture(a) => return capture(a),
    };
    run_one(a, egodex)
}

fn capture(a: CaptureArgs) -> anyhow::Result<ExitCode> {
    let convention: CameraConvention =
        serde_json::from_value(serde_json::Value::String(a.convention.clone())).map_err(|_| {
            anyhow::anyhow!(
                "--convention {:?}: expected opencv, ros_link or mujoco",
                a.convention
            )
        })?;
    let opts = CaptureOptions {
        instruction: a.instruction,
        convention,
        intrinsics: None,
        source_kind: None,
    };
    let ep = import_capture(&a.poses, a.video.as_deref(), &opts)
        .with_context(|| format!("importing {}", a.poses.display()))?;
    let mut meta = DatasetMeta::new(ep.source_kind, ep.fps);
    meta.image_storage = ImageStorage::Video;
    let mut w = LeRobotWriter::create(&a.out, &meta)?;
    w.write_episode(&ep)?;
    let s = w.finish()?;
    println!(
        "{}",
        serde_json::json!({"out": a.out.display().to_string(), "episodes": s.episodes, "frames": s.frames})
    );
    Ok(ExitCode::SUCCESS)
}

fn run_one(a: ConvertArgs, egodex: bool) -> anyhow::Result<ExitCode> {
    let mapping = a.mapping.as_deref().map(RobotMapping::read).transpose()?;
    let opts = EgoDexOptions {
        hand_closure: a.hand_closure,
        ..EgoDexOptions::default()
    };
    let src = DatasetSource::open(&a.input, mapping, opts)
        .with_context(|| format!("opening {}", a.input.display()))?;
    match (&src, egodex) {
        (DatasetSource::EgoDex { .. }, false) => {
            anyhow::bail!("{} is EgoDex data: use `convert egodex`", a.input.display())
        }
        (DatasetSource::LeRobot(_), true) => anyhow::bail!(
            "{} is a LeRobot dataset: use `convert lerobot`",
            a.input.display()
        ),
        _ => {}
    }
    let storage = if a.images == "png" {
        ImageStorage::Png
    } else {
        ImageStorage::Video
    };
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} episodes ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message("converting");
    let report = convert(&src, &a.input, &a.out, storage, &bar)
        .with_context(|| format!("writing {}", a.out.display()))?;
    for s in &report.skipped {
        eprintln!(
            "skipped episode {} of {}: {}",
            s.episode,
            s.dataset.display(),
            s.error
        );
    }
    println!(
        "{}",
        serde_json::json!({
            "out": a.out.display().to_string(),
            "episodes": report.written.episodes,
            "frames": report.written.frames,
            "skipped": report.skipped.len(),
        })
    );
    Ok(ExitCode::SUCCESS)
}
