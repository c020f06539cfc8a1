//! `bridgevla client --server URL --replay DATASET [--episode E] [--max-requests N] [--stride S] --json`:
//! replays a recorded episode against a policy server and reports latency percentiles and action error
//! (the work is `bridgevla_serve::replay`). The last line is one JSON object.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_data::egodex::EgoDexOptions;
use bridgevla_data::lerobot::RobotMapping;
use bridgevla_data::source::DatasetSource;
use bridgevla_serve::{PolicyClient, ReplayConfig, replay};

use crate::args::ClientArgs;

pub fn run(a: ClientArgs) -> anyhow::Result<ExitCode> {
    let mapping = a.mapping.as_deref().map(RobotMapping::read).transpose()?;
    let egodex = EgoDexOptions {
        video: true,
        ..EgoDexOptions::default()
    };
    let source = DatasetSource::open(&a.replay, mapping, egodex)
        .with_context(|| format!("opening {}", a.replay.display()))?;
    let mut client =
        PolicyClient::connect(&a.server).with_context(|| format!("connecting to {}", a.server))?;
    let cfg = ReplayConfig {
        episode: a.episode,
        stride: a.stride as usize,
        max_requests: a.max_requests,
    };
    let report = replay(&mut client, &source, &cfg)
        .with_context(|| format!("replaying {} against {}", a.replay.display(), a.server))?;
    client.close();
    let json = serde_json::to_value(&report)?;
    if a.json {
        println!("{json}");
    } else {
        println!("{}", serde_json::to_string_pretty(&json)?);
    }
    Ok(ExitCode::SUCCESS)
}
