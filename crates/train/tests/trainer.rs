//! The trainer on `tiny`: the committed recipes chain I → II → III, gradient accumulation equals one large
//! batch, a NaN in a batch is skipped and counted, binding draws follow their probabilities, resuming passes
//! over checkpoints whose files fail their manifest.

use std::path::Path;

use bridgevla_actions::{Component, ComponentSet, NormStatsFile, Normalization, SourceKind};
use bridgevla_train::distributed::WorldConfig;
use bridgevla_train::metrics::MetricsLog;
use bridgevla_train::objective::{DrawSettings, draw_targets};
use bridgevla_train::recipe::TrainRecipe;
use bridgevla_train::targets::Binding;
use bridgevla_train::trainer::{Trainer, resolve_checkpoint};
use indicatif::ProgressBar;

mod common;
use common::{FROM_VLM, data, recipes, tiny};

fn single() -> WorldConfig {
    WorldConfig::single()
}

fn weights(dir: &Path) -> std::collections::HashMap<String, candle_core::Tensor> {
    candle_core::safetensors::load(dir.join("model.safetensors"), &candle_core::Device::Cpu).unwrap()
}

fn metric_keys(run: &Path) -> Vec<String> {
    let lines = MetricsLog::read(&run.join("metrics.jsonl")).unwrap();
    let mut keys: Vec<String> = lines
        .iter()
        .flat_map(|l| l.as_object().unwrap().keys().cloned().collect::<Vec<_>>())
        .collect();
    keys.sort();
    keys.dedup();
    keys
}

#[test]
fn the_committed_recipes_chain_stage_one_two_three() {
    let d = data();
    let dir = d.dir.path();
    let mut chain = Vec::new();
    let stage1 = TrainRecipe::load(
        &recipes().join("stage1_human.toml"),
        &tiny(&d, "s1", &[&d.human_wild, &d.human_lab], &[]),
    )
    .unwrap();
    assert_eq!(stage1.supervise, ComponentSet::single(Component::Wrist3d));
    assert!(stage1.binding.is_none());
    let mut t = Trainer::new(stage1, &single(), false).unwrap();
    t.run(&ProgressBar::hidden()).unwrap();
    chain.push(dir.join("s1"));

    let init = format!("init.checkpoint={:?}", dir.join("s1").display().to_string());
    let stage2 = TrainRecipe::load(
        &recipes().join("stage2_cotrain.toml"),
        &tiny(
            &d,
            "s2",
            &[&d.robot, &d.human_lab],
            &[init, "vl_batch_size=2".into()],
        ),
    )
    .unwrap();
    assert!(stage2.binding.is_some());
    let t = Trainer::new(stage2, &single(), false).unwrap();
    // Stage II starts from Stage I's last checkpoint, weight for weight.
    let s1 = weights(&resolve_checkpoint(&dir.join("s1")).unwrap());
    for (name, var) in t.params() {
        let a = s1[name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(a, b, "{name} differs from Stage I's checkpoint");
    }
    let mut t = t;
    t.run(&ProgressBar::hidden()).unwrap();
    chain.push(dir.join("s2"));

    let init = format!("init.checkpoint={:?}", dir.join("s2").display().to_string());
    let stage3 = TrainRecipe::load(
        &recipes().join("stage3_fewshot.toml"),
        &tiny(
            &d,
            "s3",
            &[&d.robot, &d.human_lab, &d.fewshot],
            &[init, "vl_batch_size=2".into()],
        ),
    )
    .unwrap();
    assert_eq!(stage3.stage.as_deref(), Some("III"));
    let mut t = Trainer::new(stage3, &single(), false).unwrap();
    t.run(&ProgressBar::hidden()).unwrap();
    chain.push(dir.join("s3"));

    // Stage I logs only the bridging action; II and III all three plus the VL loss.
    let k1 = metric_keys(&chain[0]);
    assert!(k1.contains(&"loss/wrist3d".into()), "{k1:?}");
    assert!(
        !k1.iter()
            .any(|k| k == "loss/eef6d" || k == "loss/gripper" || k == "loss/vl"),
        "{k1:?}"
    );
    for run in &chain[1..] {
        let k = metric_keys(run);
        for key in [
            "loss/wrist3d",
            "loss/eef6d",
            "loss/gripper",
            "loss/vl",
            "time/data_ms",
        ] {
            assert!(
                k.contains(&key.to_string()),
                "{} lacks {key}: {k:?}",
                run.display()
            );
        }
    }
    // One set of statistics for the whole chain, in every checkpoint, recording the per-step
    // normalization the committed recipes choose.
    let stats = NormStatsFile::from_json(&std::fs::read_to_string(&d.stats).unwrap())
        .unwrap()
        .with_normalization(Normalization::PerStep)
        .unwrap();
    for run in &chain {
        let ckpt = resolve_checkpoint(run).unwrap();
        let saved = NormStatsFile::load(&ckpt.join("norm_stats.json")).unwrap();
        assert_eq!(saved, stats);
        assert_eq!(saved.normalization, Normalization::PerStep);
        assert!(run.join("loss.png").exists());
        assert_eq!(ckpt.file_name().unwrap(), "step_000000002");
    }
}

#[test]
fn every_committed_recipe_loads() {
    for dir in ["sim", "paper"] {
        let dir = recipes().join("..").join(dir);
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") && p.file_name().is_some_and(|n| n != "chain.toml")
            {
                TrainRecipe::load(&p, &[]).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            }
        }
        // The chain files are statistics recipes.
        bridgevla_data::recipe::DataRecipe::read(&dir.join("chain.toml")).unwrap();
    }
}

#[test]
fn a_run_folders_recipe_loads_back_to_the_recipe_it_trained_from_anywhere() {
    // Paths of a recipe file resolve against its folder, those of `--set` against the working directory:
    // the copy a run folder keeps names them absolutely, so reading it from the run folder finds the same
    // files.
    let sets = ["out=runs/x".to_string(), "norm_stats=runs/ns.json".to_string()];
    let recipe = TrainRecipe::load(&recipes().join("stage3_fewshot.toml"), &sets).unwrap();
    assert!(recipe.out.is_relative());
    let kept = recipe.with_absolute_paths();
    let cwd = std::env::current_dir().unwrap();
    assert_eq!(kept.out, cwd.join("runs/x"));
    assert_eq!(
        kept.norm_stats.as_deref(),
        Some(cwd.join("runs/ns.json").as_path())
    );
    assert!(
        kept.data.iter().all(|e| e.path.is_absolute())
            && kept.init.checkpoint.as_ref().unwrap().is_absolute()
    );
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("recipe.toml");
    std::fs::write(&file, kept.to_toml()).unwrap();
    assert_eq!(TrainRecipe::load(&file, &[]).unwrap(), kept);
}

#[test]
fn a_run_folder_with_checkpoints_needs_resume() {
    let d = data();
    let o = tiny(&d, "r", &[&d.robot], &["steps=1".into(), FROM_VLM.into()]);
    let r = TrainRecipe::load(&recipes().join("stage2_cotrain.toml"), &o).unwrap();
    Trainer::new(r.clone(), &single(), false)
        .unwrap()
        .run(&ProgressBar::hidden())
        .unwrap();
    let err = Trainer::new(r.clone(), &single(), false)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("--resume"), "{err}");
    // Resuming a finished run does nothing more and keeps its step.
    let mut t = Trainer::new(r.clone(), &single(), true).unwrap();
    assert_eq!(t.step(), 1);
    assert!(t.resume_notes().is_empty(), "{:?}", t.resume_notes());
    assert_eq!(t.run(&ProgressBar::hidden()).unwrap().steps, 0);

    // A checkpoint from before manifests is still resumed from, with a note that it is unverified.
    let ckpt = resolve_checkpoint(&r.out).unwrap();
    std::fs::remove_file(ckpt.join("manifest.json")).unwrap();
    let t = Trainer::new(r, &single(), true).unwrap();
    assert_eq!(t.step(), 1);
    let notes = t.resume_notes().join("\n");
    assert!(
        notes.contains("step_000000001: no manifest.json") && notes.contains("not verified"),
        "{notes}"
    );
}

#[test]
fn a_fresh_policy_takes_the_recipes_image_size_and_horizon_and_its_chain_must_keep_them() {
    let d = data();
    let stage2 = recipes().join("stage2_cotrain.toml");
    let fresh = |out: &str, size: &str| {
        let o = tiny(
            &d,
            out,
            &[&d.robot],
            &[
                "steps=1".into(),
                FROM_VLM.into(),
                format!("image_size={size}"),
                "horizon=6".into(),
            ],
        );
        TrainRecipe::load(&stage2, &o).unwrap()
    };
    // The chain's per-step statistics cover 4 steps: a horizon of 6 needs its own.
    let r = fresh("img84_stats", "84");
    let err = Trainer::new(r, &single(), false).err().unwrap().to_string();
    assert!(
        err.contains("per-step statistics of 4 steps but the policy's horizon is 6"),
        "{err}"
    );
    let mut r = fresh("img84", "84");
    r.norm_stats = None;
    Trainer::new(r.clone(), &single(), false)
        .unwrap()
        .run(&ProgressBar::hidden())
        .unwrap();
    let ckpt = resolve_checkpoint(&r.out).unwrap();
    let trained = bridgevla_model::policy::PolicyBundle::load(&ckpt, &candle_core::Device::Cpu).unwrap();
    assert_eq!(trained.policy.cfg.image_size, 84, "the preset's is 56");
    assert_eq!(trained.policy.cfg.horizon, 6, "the preset's is 4");

    // Not a multiple of the vision tower's 14 px patches merged 2 × 2.
    let err = Trainer::new(fresh("img50", "50"), &single(), false)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("image_size 50") && err.contains("(28)"), "{err}");

    // A stage started from the 84 px policy cannot change its views' size.
    let o = tiny(
        &d,
        "img_chain",
        &[&d.robot],
        &[
            "steps=1".into(),
            format!("init.checkpoint={:?}", ckpt.display().to_string()),
            "image_size=56".into(),
        ],
    );
    let err = Trainer::new(TrainRecipe::load(&stage2, &o).unwrap(), &single(), false)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("the recipe's image_size is 56 but the policy's is 84"),
        "{err}"
    );
}

#[test]
fn ranks_that_would_resume_from_different_steps_refuse_to_train() {
    let d = data();
    let recipe = |out: &str| {
        let o = tiny(&d, out, &[&d.robot], &["steps=1".into(), FROM_VLM.into()]);
        TrainRecipe::load(&recipes().join("stage2_cotrain.toml"), &o).unwrap()
    };
    // Rank 0's folder has a step-1 checkpoint; rank 1 sees an empty one (not the same folder).
    Trainer::new(recipe("r0"), &single(), false)
        .unwrap()
        .run(&ProgressBar::hidden())
        .unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let world = move |rank: usize| WorldConfig {
        rank,
        world_size: 2,
        local_rank: 0,
        master_addr: "127.0.0.1".into(),
        master_port: port,
        timeout: std::time::Duration::from_secs(60),
    };
    let (r0, r1) = (recipe("r0"), recipe("r1"));
    let rank0 = std::thread::spawn(move || Trainer::new(r0, &world(0), true).map(|t| t.step()));
    let err = Trainer::new(r1, &world(1), true).err().unwrap().to_string();
    assert_eq!(rank0.join().unwrap().unwrap(), 1);
    assert!(
        err.contains("rank 1 starts at step 0 but rank 0 at step 1"),
        "{err}"
    );
}

#[test]
fn accumulating_four_micro_batches_equals_one_batch_of_four_times_the_size() {
    let d = data();
    let run = |out: &str, micro: usize| {
        let o = tiny(
            &d,
            out,
            &[&d.robot, &d.human_lab],
            &[
                "batch_size=8".into(),
                format!("micro_batch={micro}"),
                "vl_batch_size=4".into(),
                FROM_VLM.into(),
            ],
        );
        let r = TrainRecipe::load(&recipes().join("stage2_cotrain.toml"), &o).unwrap();
        let mut t = Trainer::new(r, &single(), false).unwrap();
        assert_eq!(t.split().accum, 8 / micro);
        let inputs = t.next_inputs().unwrap();
        let (g, parts, loss, _) = t.gradients(&inputs).unwrap();
        (g, parts, loss)
    };
    let (g1, p1, l1) = run("one", 8);
    let (g4, p4, l4) = run("four", 2);
    assert!((l1 - l4).abs() <= 1e-5 * l1.abs().max(1e-3), "{l1} vs {l4}");
    assert_eq!(p1.action.1, p4.action.1);
    assert_eq!(p1.vl.1, p4.vl.1);
    let mut checked = 0;
    for (a, b) in g1.0.iter().zip(&g4.0) {
        let (Some(a), Some(b)) = (a, b) else {
            assert_eq!(a.is_some(), b.is_some());
            continue;
        };
        let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let scale = a.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-6);
        let diff = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(diff <= 1e-5 * scale, "max |Δ| {diff} vs scale {scale}");
        checked += 1;
    }
    assert!(checked > 10);
}

#[test]
fn a_nan_in_a_batch_is_skipped_counted_and_stops_the_run_past_the_limit() {
    let d = data();
    let o = tiny(
        &d,
        "nan",
        &[&d.robot],
        &["max_nonfinite=1".into(), FROM_VLM.into()],
    );
    let r = TrainRecipe::load(&recipes().join("stage2_cotrain.toml"), &o).unwrap();
    let mut t = Trainer::new(r, &single(), false).unwrap();
    let before: Vec<Vec<f32>> = t
        .params()
        .iter()
        .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
        .collect();
    let mut inputs = t.next_inputs().unwrap();
    inputs.micro[0].0[0].chunk.eef6d.as_mut().unwrap()[0] = f64::NAN;
    let out = t.train_step(&inputs).unwrap();
    assert!(!out.applied);
    assert_eq!(t.nonfinite(), 1);
    assert_eq!(t.step(), 1);
    for ((name, v), b) in t.params().iter().zip(&before) {
        assert_eq!(
            &v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            b,
            "{name} moved"
        );
    }
    // A clean batch trains again.
    let clean = t.next_inputs().unwrap();
    assert!(t.train_step(&clean).unwrap().applied);
    // One more bad step goes past max_nonfinite = 1: the run stops with an error naming the count.
    let mut bad = t.next_inputs().unwrap();
    bad.micro[0].0[1].chunk.gripper.as_mut().unwrap()[0] = f64::INFINITY;
    let err = t.train_step(&bad).err().unwrap().to_string();
    assert!(err.contains("2 steps had a non-finite"), "{err}");
}

#[test]
fn binding_draws_follow_their_probabilities_and_only_for_robot_samples() {
    let mut samples = bridgevla_train::bench::synthetic_samples(3000, 4, 8, 1);
    let settings = DrawSettings {
        seed: 5,
        kv_repeat: 1,
        supervise: ComponentSet::ALL,
        binding: Some(Binding {
            predict: 0.5,
            include: 0.3,
            substitute: 0.2,
        }),
    };
    let sets = Binding::sets();
    let mut counts = [0usize; 3];
    for s in &samples {
        let t = draw_targets(&settings, 3, s, 0);
        counts[sets.iter().position(|x| *x == t).unwrap()] += 1;
    }
    for (c, p) in counts.iter().zip([0.5, 0.3, 0.2]) {
        let f = *c as f64 / samples.len() as f64;
        // Binomial standard error at n = 3000 is below 0.01; allow four of them.
        assert!((f - p).abs() < 0.04, "{counts:?}");
    }
    // Human samples keep what they supervise (no binding draw).
    for s in samples.iter_mut().take(50) {
        s.source_kind = SourceKind::HumanLab;
        s.chunk.eef6d = None;
        let t = draw_targets(&settings, 3, s, 0);
        assert_eq!(t, [Component::Wrist3d, Component::Gripper].into_iter().collect());
    }
}

#[test]
fn bf16_autocast_keeps_f32_master_weights_and_gradients_close_to_f32() {
    let d = data();
    let run = |out: &str, precision: &str| {
        let o = tiny(
            &d,
            out,
            &[&d.robot, &d.human_lab],
            &[format!("precision={precision:?}"), FROM_VLM.into()],
        );
        let r = TrainRecipe::load(&recipes().join("stage2_cotrain.toml"), &o).unwrap();
        let mut t = Trainer::new(r, &single(), false).unwrap();
        let inputs = t.next_inputs().unwrap();
        let (g, _, loss, _) = t.gradients(&inputs).unwrap();
        let outcome = t.train_step(&inputs).unwrap();
        assert!(outcome.applied);
        let ckpt = t.save_checkpoint().unwrap().unwrap();
        (g, loss, weights(&ckpt))
    };
    let (g32, l32, _) = run("f32", "f32");
    let (g16, l16, w16) = run("bf16", "bf16");
    // The products really ran in bf16 (a no-op autocast would match f32 bit for bit) ...
    assert!(l16 != l32, "bf16 loss {l16} is identical to f32's");
    assert!((l16 - l32).abs() <= 3e-2 * l32.abs(), "{l16} vs {l32}");
    // ... while every trainable tensor still got an f32 gradient, close in direction to f32's.
    let (mut dot, mut n32, mut n16) = (0f64, 0f64, 0f64);
    for (a, b) in g32.0.iter().zip(&g16.0) {
        assert_eq!(a.is_some(), b.is_some());
        let (Some(a), Some(b)) = (a, b) else { continue };
        assert_eq!(b.dtype(), candle_core::DType::F32);
        let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (x, y) in a.iter().zip(&b) {
            dot += (*x as f64) * (*y as f64);
            n32 += (*x as f64).powi(2);
            n16 += (*y as f64).powi(2);
        }
    }
    let cosine = dot / (n32.sqrt() * n16.sqrt());
    assert!(cosine > 0.99, "gradient cosine bf16 vs f32: {cosine}");
    // The optimizer updated f32 master weights, and the checkpoint holds them.
    assert!(w16.values().all(|t| t.dtype() == candle_core::DType::F32));
}

/// Cuts a file to half its length (a copy cut short, a disk that filled up).
fn truncate_half(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    std::fs::write(path, &bytes[..bytes.len() / 2]).unwrap();
}

#[test]
fn resume_skips_checkpoints_that_fail_their_manifest_and_says_which() {
    let d = data();
    let o = |out: &str| {
        let extra = [
            "steps=4".into(),
            "checkpoint.keep_last=10".into(),
            FROM_VLM.into(),
        ];
        TrainRecipe::load(
            &recipes().join("stage2_cotrain.toml"),
            &tiny(&d, out, &[&d.robot], &extra),
        )
        .unwrap()
    };
    let ckpt = |run: &str, step: u64| d.dir.path().join(run).join(format!("checkpoints/step_{step:09}"));
    for run in ["clean", "damaged"] {
        Trainer::new(o(run), &single(), false)
            .unwrap()
            .run(&ProgressBar::hidden())
            .unwrap();
    }
    // Steps 4, 3, 2 each lose a different file; step 1 is intact.
    truncate_half(&ckpt("damaged", 4).join("optimizer.safetensors"));
    truncate_half(&ckpt("damaged", 3).join("trainer_state.json"));
    let model = ckpt("damaged", 2).join("model.safetensors");
    let mut bytes = std::fs::read(&model).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x10; // a flipped bit in the last weight: same size, wrong checksum
    std::fs::write(&model, &bytes).unwrap();

    // Loading a damaged checkpoint by name fails, naming the file and what is wrong with it.
    let err = resolve_checkpoint(&ckpt("damaged", 2)).unwrap_err().to_string();
    assert!(err.contains("step_000000002/model.safetensors: CRC-32"), "{err}");
    assert!(err.contains("(corrupt)"), "{err}");

    let mut t = Trainer::new(o("damaged"), &single(), true).unwrap();
    assert_eq!(t.step(), 1, "resumed from the newest checkpoint that verifies");
    let notes = t.resume_notes().join("\n");
    for (step, file, what) in [
        (4, "optimizer.safetensors", "truncated"),
        (3, "trainer_state.json", "truncated"),
        (2, "model.safetensors", "corrupt"),
    ] {
        let line = notes
            .lines()
            .find(|l| l.contains(&format!("step_{step:09}/{file}")))
            .unwrap_or_else(|| panic!("no note on step {step}'s {file}:\n{notes}"));
        assert!(line.starts_with("skipping checkpoint"), "{line}");
        assert!(line.contains(what), "{line}");
    }
    assert!(
        notes.contains("using checkpoint") && notes.contains("step 1"),
        "{notes}"
    );
    // Training on from step 1 rewrites steps 2-4 and ends with the clean run's bytes.
    t.run(&ProgressBar::hidden()).unwrap();
    for step in 2..=4 {
        for f in ["model.safetensors", "optimizer.safetensors", "trainer_state.json"] {
            assert!(
                std::fs::read(ckpt("clean", step).join(f)).unwrap()
                    == std::fs::read(ckpt("damaged", step).join(f)).unwrap(),
                "step {step}'s {f} differs from the uninterrupted run's"
            );
        }
    }

    // When nothing verifies, resuming stops rather than starting the run afresh.
    truncate_half(&ckpt("damaged", 1).join("model.safetensors"));
    for step in 2..=4 {
        truncate_half(&ckpt("damaged", step).join("model.safetensors"));
    }
    let err = Trainer::new(o("damaged"), &single(), true)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("none of its 4 checkpoints verifies"), "{err}");
}
