//! `bridgevla vlm generate`: greedy generation with a Hugging Face Qwen2.5-VL folder (SPEC §8).
//! Last line with `--json`: `{"token_ids": [...], "text": "..."}` (new tokens only).

use std::process::ExitCode;

use anyhow::Context;
use bridgevla_model::qwen2_5_vl::generate::generate;
use bridgevla_model::qwen2_5_vl::loader::load_folder;

use crate::args::{VlmCommand, VlmGenerateArgs};

/// Runs a `vlm` subcommand.
pub fn run(cmd: VlmCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        VlmCommand::Generate(a) => run_generate(a),
    }
}

fn run_generate(a: VlmGenerateArgs) -> anyhow::Result<ExitCode> {
    let device = bridgevla_model::default_device().context("opening the compute device")?;
    let mut bundle =
        load_folder(&a.model, &device).with_context(|| format!("loading {}", a.model.display()))?;
    bundle
        .model
        .pack_for_inference()
        .context("packing the weights for inference")?;
    let out = generate(&bundle, &a.image, &a.prompt, a.max_new_tokens)
        .with_context(|| format!("generating from {}", a.image.display()))?;
    if a.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        println!("{}", out.text);
    }
    Ok(ExitCode::SUCCESS)
}
