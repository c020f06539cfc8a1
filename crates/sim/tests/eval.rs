//! Closed-loop evaluation, end to end without rendering: the scripted expert wrapped as a policy
//! (answering relative `eef6d` chunks of its own plan, executed as `W[t]·a_i` with replanning) solves the
//! paper's scenes and held-out layouts, a policy that never moves solves none, and the report has the
//! paper's layout with 95 % intervals, its protocol and its layout seed.

use bridgevla_sim::error::Result;
use bridgevla_sim::eval::{EvalConfig, Protocol, evaluate, evaluate_with_progress};
use bridgevla_sim::policy::{ActionChunk, EpisodeContext, ExpertPolicy, Observation, Policy};
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};

struct Still;

impl Policy for Still {
    fn name(&self) -> String {
        "still".into()
    }
    fn needs_images(&self) -> bool {
        false
    }
    fn reset(&mut self, _: &EpisodeContext<'_>) -> Result<()> {
        Ok(())
    }
    fn act(&mut self, _: &Observation<'_>) -> Result<ActionChunk> {
        Ok(ActionChunk {
            eef6d: vec![0.0; 4 * 12],
            gripper: vec![0.0; 4 * 2],
        })
    }
}

fn config() -> EvalConfig {
    EvalConfig {
        tasks: vec![
            TaskKind::OpenDrawer,
            TaskKind::CloseMicrowave,
            TaskKind::PickPlace,
        ],
        trials: 2,
        execute_steps: 8,
        ..EvalConfig::default()
    }
}

#[test]
fn the_expert_policy_solves_the_paper_scenes_closed_loop() {
    let cfg = EvalConfig {
        protocol: Protocol::Paper,
        ..config()
    };
    let report = evaluate(&cfg, &mut ExpertPolicy::new(16)).unwrap();
    for t in &report.trials {
        assert!(
            t.success,
            "{} scene {:?} failed (progress {})",
            t.task, t.scene, t.progress
        );
    }
    assert_eq!(
        report.trials.iter().map(|t| t.scene).collect::<Vec<_>>(),
        [0, 1, 0, 1, 0, 1].map(Some)
    );
    assert_eq!(report.overall.success, 1.0);
    let md = report.to_markdown();
    // 2 of 2: the Wilson interval is [0.342, 1] (k = n = 2, z = 1.96).
    assert!(
        md.contains("| drawer | open_drawer | 100.0% | 34.2–100.0% | 100.0% | 2 |"),
        "{md}"
    );
    assert!(md.contains("| **microwave** | *average* |"), "{md}");
    assert!(
        md.contains("2 trials per task on the paper's two fixed scenes"),
        "{md}"
    );
    let rows = report.evaluations("expert", "none");
    assert_eq!(rows.len(), 3 + 3, "one row per task and per group");
    assert_eq!(rows[0]["task"], "open_drawer");
    assert_eq!(rows[0]["trials"], 2);
    assert_eq!(rows[0]["protocol"], "paper");
}

#[test]
fn every_trial_gets_its_own_held_out_layout_by_default() {
    let cfg = EvalConfig {
        layout_seed: 5,
        ..config()
    };
    assert_eq!(cfg.protocol, Protocol::Random);
    let report = evaluate(&cfg, &mut ExpertPolicy::new(16)).unwrap();
    for t in &report.trials {
        assert!(
            t.success,
            "{} trial {} failed (progress {})",
            t.task, t.trial, t.progress
        );
        assert_eq!((t.scene, t.layout_seed), (None, 5));
    }
    // Trial i of a task is the held-out layout (5, task, i): rebuilt from what the trial records.
    let t = &report.trials[1];
    assert_eq!(
        Protocol::Random.layout(t.layout_seed, t.trial),
        LayoutMode::Heldout { seed: 5, trial: 1 }
    );
    let [a, b] = [0, 1].map(|i| {
        Setup::new(
            TaskKind::OpenDrawer,
            Embodiment::Robot,
            Protocol::Random.layout(5, i),
        )
        .layout
    });
    assert_ne!(a, b, "two trials, two layouts");
    assert_eq!(report.trials_per_task, 2);
    assert_eq!((report.protocol, report.layout_seed), (Protocol::Random, 5));
    // 6 of 6: statsmodels' Wilson interval is [0.6096657121, 1].
    let [lo, hi] = report.overall.success_ci95;
    assert!((lo - 0.6096657121).abs() < 1e-9 && hi == 1.0, "[{lo}, {hi}]");
    let md = report.to_markdown();
    assert!(
        md.contains("2 trials per task on held-out random layouts (protocol `random`, layout seed 5)"),
        "{md}"
    );
    let rows = report.evaluations("expert", "none");
    for row in &rows {
        assert_eq!(row["layout_seed"], 5);
        assert_eq!(row["protocol"], "random");
        let ci = row["success_ci95"].as_array().unwrap();
        assert_eq!(ci.len(), 2);
        assert!(ci[0].as_f64().unwrap() <= row["success"].as_f64().unwrap());
    }
    let json = report.to_json();
    assert_eq!(json["trials"][0]["layout_seed"], 5);
    assert!(json["trials"][0]["scene"].is_null());
}

#[test]
fn the_paper_protocol_alternates_its_two_scenes_whatever_the_layout_seed() {
    for seed in [0, 9] {
        assert_eq!(
            (0..4)
                .map(|i| Protocol::Paper.layout(seed, i))
                .collect::<Vec<_>>(),
            [0, 1, 0, 1].map(|scene| LayoutMode::Eval { scene })
        );
    }
}

#[test]
fn the_train_protocol_replays_the_layouts_collection_draws() {
    // `sim collect --seed S` draws episode i from training seed S + i (when no attempt failed).
    assert_eq!(
        (0..3).map(|i| Protocol::Train.layout(7, i)).collect::<Vec<_>>(),
        [7, 8, 9].map(|seed| LayoutMode::Train { seed })
    );
    let mut cfg = config();
    cfg.protocol = Protocol::Train;
    cfg.layout_seed = 3;
    cfg.tasks = vec![TaskKind::OpenDrawer];
    cfg.trials = 2;
    // Progress is told after every trial, with the trials so far.
    let mut told = Vec::new();
    let report = evaluate_with_progress(&cfg, &mut ExpertPolicy::new(16), &mut |done, total| {
        told.push((done.len(), total, done.last().map(|t| t.trial)));
    })
    .unwrap();
    assert_eq!(told, [(1, 2, Some(0)), (2, 2, Some(1))]);
    assert_eq!(report.overall.success, 1.0);
    assert_eq!(report.protocol, Protocol::Train);
}

#[test]
fn a_policy_that_never_moves_scores_nothing() {
    let report = evaluate(&config(), &mut Still).unwrap();
    assert_eq!(report.overall.success, 0.0);
    assert_eq!(report.overall.progress, 0.0);
    assert!(
        report.trials.iter().all(|t| t.frames >= 200),
        "a still policy runs to the frame limit"
    );
}

#[test]
fn a_chunk_of_the_wrong_shape_is_a_typed_error() {
    struct Bad;
    impl Policy for Bad {
        fn name(&self) -> String {
            "bad".into()
        }
        fn needs_images(&self) -> bool {
            false
        }
        fn reset(&mut self, _: &EpisodeContext<'_>) -> Result<()> {
            Ok(())
        }
        fn act(&mut self, _: &Observation<'_>) -> Result<ActionChunk> {
            Ok(ActionChunk {
                eef6d: vec![0.0; 13],
                gripper: vec![0.0; 2],
            })
        }
    }
    let err = evaluate(&config(), &mut Bad).unwrap_err().to_string();
    assert!(err.contains("eef6d 13 values"), "{err}");
}

#[test]
fn vision_language_pairs_follow_scene_state() {
    use bridgevla_sim::physics::Sim;
    use bridgevla_sim::rng::SimRng;
    use bridgevla_sim::vl::questions;
    let setup = Setup::new(
        TaskKind::OpenMicrowave,
        Embodiment::Robot,
        LayoutMode::Train { seed: 2 },
    );
    let mut sim = Sim::new(&setup.layout).unwrap();
    let answer = |sim: &Sim, q: &str| {
        questions(&setup, sim, &mut SimRng::new(0))
            .into_iter()
            .find(|(k, _)| k.contains(q))
            .map(|(_, a)| a)
    };
    assert_eq!(
        answer(&sim, "microwave door").as_deref(),
        Some("The microwave door is closed.")
    );
    let all = answer(&sim, "What objects").unwrap();
    assert!(all.contains("the microwave"), "{all}");
    for f in setup.plan(&sim).frames {
        sim.frame(f.pose, f.grip);
    }
    assert_eq!(
        answer(&sim, "microwave door").as_deref(),
        Some("The microwave door is open.")
    );
}

#[test]
fn rollouts_can_be_saved_as_strips_videos_and_traces() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EvalConfig {
        tasks: vec![TaskKind::OpenDrawer],
        trials: 1,
        image_size: 64,
        strips: Some(dir.path().join("strips")),
        videos: Some(dir.path().join("videos")),
        traces: Some(dir.path().join("traces")),
        ..EvalConfig::default()
    };
    let report = evaluate(&cfg, &mut ExpertPolicy::new(8)).unwrap();
    assert!(report.trials[0].success);
    let png = std::fs::read(dir.path().join("strips/open_drawer_trial0.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let info = bridgevla_data::video::probe(&dir.path().join("videos/open_drawer_trial0.mp4")).unwrap();
    assert_eq!(info.frames, report.trials[0].frames);
    // The trace: a line per chunk, every executed frame once; the expert's targets are within reach, so
    // each arm reaches its target to the IK's tolerance, and a chunk starts where the last one ended.
    let trace = std::fs::read_to_string(dir.path().join("traces/open_drawer_trial0.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = trace.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let executed: Vec<&serde_json::Value> = lines
        .iter()
        .flat_map(|l| l["executed"].as_array().unwrap())
        .collect();
    assert_eq!(executed.len(), report.trials[0].frames);
    let xyz = |v: &serde_json::Value| -> Vec<f64> { (0..3).map(|i| v[i].as_f64().unwrap()).collect() };
    let dist = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    for e in &executed {
        for arm in 0..2 {
            let gap = dist(&xyz(&e["target"][arm]), &xyz(&e["reached"][arm]));
            assert!(
                gap < 5e-3,
                "target {} reached {}",
                e["target"][arm],
                e["reached"][arm]
            );
        }
    }
    for pair in lines.windows(2) {
        let last = pair[0]["executed"].as_array().unwrap().last().unwrap();
        assert_eq!(pair[1]["eef"], last["reached"]);
        assert_eq!(
            pair[1]["frame"].as_u64().unwrap(),
            pair[0]["frame"].as_u64().unwrap() + 8
        );
    }
    report.write(dir.path(), "expert", "none").unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).unwrap()).unwrap();
    assert_eq!(json["evaluations"][0]["success"], 1.0);
}

#[test]
fn vl_generation_writes_llava_style_json_with_images() {
    let dir = tempfile::tempdir().unwrap();
    let samples = bridgevla_sim::vl::generate(&[TaskKind::OpenDrawer], 1, 0, dir.path(), 64).unwrap();
    assert!(samples.len() >= 9, "three states × at least three questions");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("vl.json")).unwrap()).unwrap();
    let first = &json[0];
    assert!(
        first["conversations"][0]["value"]
            .as_str()
            .unwrap()
            .starts_with("<image>\n")
    );
    assert_eq!(first["conversations"][1]["from"], "gpt");
    // It reads back through the data layer's VL reader, images decoded.
    let ds = bridgevla_data::vl::VlDataset::open(&dir.path().join("vl.json"), None).unwrap();
    assert_eq!(ds.len(), samples.len());
    let s0 = ds.get(0).unwrap();
    assert_eq!((s0.images[0].width, s0.images[0].height), (64, 64));
    assert_eq!(s0.turns[1].role, bridgevla_data::vl::Role::Assistant);
    // The drawer is closed at the start and open at the end of the expert run.
    let drawer: Vec<&str> = samples
        .iter()
        .filter(|s| s.conversations[0].value.contains("drawer open or closed"))
        .map(|s| s.conversations[1].value.as_str())
        .collect();
    assert_eq!(drawer.first(), Some(&"The drawer is closed."));
    assert_eq!(drawer.last(), Some(&"The drawer is open."));
}

#[test]
fn policies_that_need_images_see_all_three_views() {
    struct Looks(usize);
    impl Policy for Looks {
        fn name(&self) -> String {
            "looks".into()
        }
        fn reset(&mut self, _: &EpisodeContext<'_>) -> Result<()> {
            Ok(())
        }
        fn act(&mut self, obs: &Observation<'_>) -> Result<ActionChunk> {
            for img in obs.images {
                assert_eq!((img.width, img.height), (48, 48));
                assert!(img.pixels.iter().any(|&p| p > 0), "a rendered view is not black");
            }
            assert_eq!(obs.instruction, "open the drawer");
            self.0 += 1;
            Ok(ActionChunk {
                eef6d: vec![0.0; 12],
                gripper: vec![0.0; 2],
            })
        }
    }
    let cfg = EvalConfig {
        tasks: vec![TaskKind::OpenDrawer],
        trials: 1,
        image_size: 48,
        ..EvalConfig::default()
    };
    let mut p = Looks(0);
    evaluate(&cfg, &mut p).unwrap();
    assert_eq!(
        p.0,
        TaskKind::OpenDrawer.max_frames(),
        "one query per frame with k = 1"
    );
}

/// Moves the left effector along its own x by `(i + 1)·s` at chunk step i, with s = +1 cm on even
/// queries and −1 cm on odd ones: chunks that disagree, so that joining them shows.
struct Alternating {
    queries: usize,
}

impl Policy for Alternating {
    fn name(&self) -> String {
        "alternating".into()
    }
    fn needs_images(&self) -> bool {
        false
    }
    fn reset(&mut self, _: &EpisodeContext<'_>) -> Result<()> {
        self.queries = 0;
        Ok(())
    }
    fn act(&mut self, _: &Observation<'_>) -> Result<ActionChunk> {
        let s = if self.queries.is_multiple_of(2) {
            0.01
        } else {
            -0.01
        };
        self.queries += 1;
        let mut eef6d = vec![0.0; 4 * 12];
        for i in 0..4 {
            eef6d[12 * i] = (i + 1) as f64 * s;
        }
        Ok(ActionChunk {
            eef6d,
            gripper: vec![0.0; 4 * 2],
        })
    }
}

#[test]
fn temporal_ensembling_queries_every_frame_and_averages_the_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let frames = |ensemble: Option<f64>, execute_steps: usize| {
        let cfg = EvalConfig {
            tasks: vec![TaskKind::OpenDrawer],
            trials: 1,
            execute_steps,
            ensemble,
            traces: Some(dir.path().to_path_buf()),
            ..EvalConfig::default()
        };
        evaluate(&cfg, &mut Alternating { queries: 0 }).unwrap();
        let text = std::fs::read_to_string(dir.path().join("open_drawer_trial0.jsonl")).unwrap();
        let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        let start = &lines[0]["eef"][0];
        let x0: Vec<f64> = (0..3).map(|j| start[j].as_f64().unwrap()).collect();
        // Displacement of the left effector from its start, along the first move (its own x axis, which
        // keeps its orientation: the policy never turns it).
        let first = &lines[0]["executed"][0]["reached"][0];
        let axis: Vec<f64> = (0..3).map(|j| first[j].as_f64().unwrap() - x0[j]).collect();
        let norm = axis.iter().map(|a| a * a).sum::<f64>().sqrt();
        let along = |p: &serde_json::Value| {
            (0..3)
                .map(|j| (p[j].as_f64().unwrap() - x0[j]) * axis[j] / norm)
                .sum::<f64>()
        };
        let per_frame: Vec<f64> = lines
            .iter()
            .flat_map(|l| l["executed"].as_array().unwrap().clone())
            .map(|e| along(&e["reached"][0]))
            .take(12)
            .collect();
        (lines.len(), per_frame)
    };
    // The same arithmetic on translations alone: query f at frame f, equal weights (m = 0).
    let mut expected = Vec::new();
    let mut pending: std::collections::BTreeMap<usize, Vec<f64>> = Default::default();
    let mut x = 0.0;
    for f in 0..12 {
        let s = if f % 2 == 0 { 0.01 } else { -0.01 };
        for i in 0..4 {
            pending.entry(f + 1 + i).or_default().push(x + (i + 1) as f64 * s);
        }
        let preds = pending.remove(&(f + 1)).unwrap();
        x = preds.iter().sum::<f64>() / preds.len() as f64;
        expected.push(x);
    }
    let (chunks, got) = frames(Some(0.0), 8);
    assert!(chunks >= 12, "one query per frame: {chunks} chunks");
    for (f, (g, e)) in got.iter().zip(&expected).enumerate() {
        assert!(
            (g - e).abs() < 1e-3,
            "frame {}: {g:.4} m, expected {e:.4} m",
            f + 1
        );
    }
    // Executed one step at a time without ensembling, the chunks alternate: +1 cm, −1 cm, ...
    let (_, plain) = frames(None, 1);
    assert!((plain[1] - 0.0).abs() < 1e-3 && (got[1] - expected[1]).abs() < 1e-3);
    assert!(
        (expected[1] - plain[1]).abs() > 5e-3,
        "the two executions differ at frame 2"
    );
}
