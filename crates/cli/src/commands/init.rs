//! `bridgevla init --preset NAME [--vlm DIR] --out DIR`: a fresh policy checkpoint.

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_model::policy::PolicyBundle;

use crate::args::InitArgs;

pub fn run(a: InitArgs) -> anyhow::Result<ExitCode> {
    let device = bridgevla_model::default_device().context("opening the compute device")?;
    let bundle = PolicyBundle::init(&a.preset, a.vlm.as_deref(), &device).with_context(|| match &a.vlm {
        Some(v) => format!("initialising {} from {}", a.preset, v.display()),
        None => format!("initialising {}", a.preset),
    })?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    bundle
        .save(&a.out, None)
        .with_context(|| format!("writing {}", a.out.display()))?;
    // The manifest that `train`, `eval` and `serve` verify the folder against before loading it.
    bridgevla_train::checkpoint::seal(&a.out).with_context(|| format!("sealing {}", a.out.display()))?;
    let params: usize = bundle
        .varmap
        .all_vars()
        .iter()
        .map(|v| v.as_tensor().elem_count())
        .sum();
    println!(
        "{}",
        serde_json::json!({"out": a.out, "preset": a.preset, "parameters": params})
    );
    Ok(ExitCode::SUCCESS)
}
