//! LoRA training on `tiny`: only the adapters, the vision tower and the expert train (the LLM's own weights
//! stay bit for bit the initial ones and have no optimizer moments); an interrupted and resumed LoRA run
//! ends with the uninterrupted run's bytes; the trained checkpoint serves, merged, what it predicts
//! unmerged; a plain checkpoint fine-tunes with fresh adapters; a bad `[lora]` names its key.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use bridgevla_actions::{NormMode, NormStatsFile, Normalizer, SourceKind};
use bridgevla_model::policy::{ChunkRequest, PolicyBundle, inference_policy};
use bridgevla_train::distributed::WorldConfig;
use bridgevla_train::recipe::TrainRecipe;
use bridgevla_train::trainer::Trainer;
use candle_core::{Device, Tensor};
use indicatif::ProgressBar;

#[allow(dead_code)] // each test binary uses part of the shared data helpers
mod common;

const RECIPE: &str = r#"
preset = "tiny"
seed = 3
steps = 3
batch_size = 2
kv_repeat = 2
log_every = 1
[optim]
lr = 1e-2
warmup_steps = 0
[checkpoint]
every = 1
keep_last = 10
[[data]]
path = "robot"
"#;

struct Setup {
    dir: tempfile::TempDir,
}

impl Setup {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        // Two short robot episodes with a head and a left-wrist view.
        common::dataset(&dir.path().join("robot"), SourceKind::Robot, &[14, 10]);
        std::fs::write(dir.path().join("run.toml"), RECIPE).unwrap();
        Setup { dir }
    }

    fn recipe(&self, out: &str, extra: &[&str]) -> Result<TrainRecipe, String> {
        let mut sets = vec![format!(
            "out={:?}",
            self.dir.path().join(out).display().to_string()
        )];
        sets.extend(extra.iter().map(|s| s.to_string()));
        TrainRecipe::load(&self.dir.path().join("run.toml"), &sets).map_err(|e| e.to_string())
    }

    fn ckpt(&self, out: &str, step: u64) -> PathBuf {
        self.dir
            .path()
            .join(out)
            .join(format!("checkpoints/step_{step:09}"))
    }
}

fn train(recipe: TrainRecipe, resume: bool) -> Trainer {
    let mut t = Trainer::new(recipe, &WorldConfig::single(), resume).unwrap();
    t.run(&ProgressBar::hidden()).unwrap();
    t
}

fn weights(dir: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(dir.join("model.safetensors"), &Device::Cpu).unwrap()
}

fn same(a: &Tensor, b: &Tensor) -> bool {
    let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    v(a).iter()
        .map(|x| x.to_bits())
        .eq(v(b).iter().map(|x| x.to_bits()))
}

const LORA: [&str; 3] = [
    "lora.rank=4",
    "lora.alpha=8.0",
    r#"lora.targets=["q_proj", "v_proj", "o_proj", "up_proj"]"#,
];

#[test]
fn a_lora_run_trains_its_adapters_alone_in_the_llm_and_resumes_to_the_same_bytes() {
    let s = Setup::new();
    let t = train(s.recipe("clean", &LORA).unwrap(), false);
    let params: Vec<&String> = t.params().iter().map(|(n, _)| n).collect();
    assert!(params.iter().any(|n| n.ends_with("q_proj.lora_b")), "{params:?}");
    assert!(
        params.iter().any(|n| n.starts_with("visual.")) && params.iter().any(|n| n.starts_with("action."))
    );
    assert!(
        !params
            .iter()
            .any(|n| n.starts_with("model.") && !n.contains(".lora_")),
        "a frozen LLM weight is an optimizer parameter: {params:?}"
    );

    // The LLM's own weights are the fresh policy's, bit for bit; the adapters, tower and expert moved.
    let fresh = PolicyBundle::init_seeded("tiny", None, 3, &Device::Cpu).unwrap();
    let init: HashMap<String, Tensor> = fresh
        .varmap
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
        .collect();
    let last = weights(&s.ckpt("clean", 3));
    let mut moved = Vec::new();
    for (name, t) in &last {
        match init.get(name) {
            Some(i) if name.starts_with("model.") => assert!(same(t, i), "frozen {name} changed"),
            Some(i) => moved.extend((!same(t, i)).then_some(name.as_str())),
            None => assert!(name.contains(".lora_"), "{name} is new"),
        }
    }
    assert!(moved.iter().any(|n| n.starts_with("visual.")) && moved.iter().any(|n| n.starts_with("action.")));
    let b = &last["model.layers.0.self_attn.q_proj.lora_b"];
    assert!(
        b.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0,
        "B never moved"
    );
    assert!(
        !last.contains_key("model.layers.0.self_attn.k_proj.lora_a"),
        "k_proj is not a target"
    );
    let moments =
        candle_core::safetensors::load(s.ckpt("clean", 3).join("optimizer.safetensors"), &Device::Cpu)
            .unwrap();
    assert_eq!(moments.len(), 2 * params.len());
    assert!(moments.contains_key("m.model.layers.1.mlp.up_proj.lora_a"));
    let frozen_moment = |k: &String| k.contains(".model.") && !k.contains(".lora_");
    assert!(
        !moments.keys().any(frozen_moment),
        "a frozen LLM weight has AdamW moments"
    );

    // Interrupted after step 1, resumed: the uninterrupted run's bytes.
    train(s.recipe("resumed", &LORA).unwrap(), false);
    for step in [2, 3] {
        std::fs::remove_dir_all(s.ckpt("resumed", step)).unwrap();
    }
    let t = Trainer::new(s.recipe("resumed", &LORA).unwrap(), &WorldConfig::single(), true).unwrap();
    assert_eq!(t.step(), 1);
    train(s.recipe("resumed", &LORA).unwrap(), true);
    for f in ["model.safetensors", "optimizer.safetensors", "lora.json"] {
        assert!(
            std::fs::read(s.ckpt("clean", 3).join(f)).unwrap()
                == std::fs::read(s.ckpt("resumed", 3).join(f)).unwrap(),
            "{f} differs from the uninterrupted run's"
        );
    }

    // Resuming with other adapters is refused rather than silently mixing them.
    let err = Trainer::new(
        s.recipe("resumed", &["lora.rank=2"]).unwrap(),
        &WorldConfig::single(),
        true,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("lora"), "{err}");

    // The trained checkpoint served (adapters merged, layers packed) predicts what it does unmerged.
    let dir = s.ckpt("clean", 3);
    let trained = PolicyBundle::load(&dir, &Device::Cpu).unwrap();
    let served = inference_policy(&dir, &Device::Cpu).unwrap();
    let view: Vec<u8> = (0..56 * 56 * 3).map(|i| ((i * 5) % 253) as u8).collect();
    let req = [ChunkRequest {
        views: [&view, &view, &view],
        prompt: "put the cup 1 into the bowl",
        state: None,
    }];
    let n = Normalizer::new(NormStatsFile::default(), NormMode::Quantile);
    let x = trained.policy.predict(&req, &n, 1, false).unwrap();
    let y = served.predict(&req, &n, 1, false).unwrap();
    let diff = x[0]
        .eef6d
        .iter()
        .zip(&y[0].eef6d)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(diff < 1e-4, "served vs trained: {diff}");
}

#[test]
fn a_plain_checkpoint_fine_tunes_with_fresh_adapters_on_its_frozen_weights() {
    let s = Setup::new();
    train(s.recipe("plain", &["steps=1"]).unwrap(), false);
    let plain_dir = s.ckpt("plain", 1);
    let from = format!("init.checkpoint={:?}", plain_dir.display().to_string());
    let mut sets = vec![from.as_str(), "steps=2"];
    sets.extend(LORA);
    train(s.recipe("tuned", &sets).unwrap(), false);
    let (plain, tuned) = (weights(&plain_dir), weights(&s.ckpt("tuned", 2)));
    for (name, t) in &plain {
        if name.starts_with("model.") {
            assert!(same(t, &tuned[name]), "frozen {name} changed");
        }
    }
    assert!(tuned.keys().any(|n| n.ends_with(".lora_b")));
    // A LoRA checkpoint cannot start a run without (or with other) adapters.
    let lora_dir = s.ckpt("tuned", 2);
    let from = format!("init.checkpoint={:?}", lora_dir.display().to_string());
    let err = Trainer::new(
        s.recipe("again", &[from.as_str()]).unwrap(),
        &WorldConfig::single(),
        false,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("lora.json"), "{err}");
}

#[test]
fn a_bad_lora_section_names_its_key() {
    let s = Setup::new();
    let defaults = s.recipe("d", &["lora={}"]).unwrap().lora.unwrap();
    assert_eq!(
        (defaults.rank, defaults.alpha, defaults.targets.len()),
        (16, 16.0, 7)
    );
    for (set, key) in [
        ("lora.rank=0", "lora.rank"),
        (r#"lora.targets=["q_proj", "qkv"]"#, "lora.targets"),
        ("lora.targets=[]", "lora.targets"),
        ("lora.alpha=-1.0", "lora.alpha"),
        ("lora.rnak=8", "rnak"),
    ] {
        let err = s
            .recipe("bad", &[set])
            .err()
            .unwrap_or_else(|| panic!("{set} was accepted"));
        assert!(err.contains(key), "{set}: {err}");
    }
    let err = s.recipe("bad", &["lora={}", "optim.ema=0.99"]).err().unwrap();
    assert!(err.contains("optim.ema"), "{err}");
}
