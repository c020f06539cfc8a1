//! Closed-loop evaluation, end to end without rendering: the scripted expert wrapped as a policy
//! (answering relative `eef6d` chunks of its own plan, executed as `W[t]·a_i` with replanning) solves the
//! evaluation scenes, a policy that never moves solves none, and the report has the paper's layout.

use bridgevla_sim::error::Result;
use bridgevla_sim::eval::{EvalConfig, evaluate};
use bridgevla_sim::policy::{ActionChunk, EpisodeContext, ExpertPolicy, Observation, Policy};
use bridgevla_sim::tasks::TaskKind;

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
fn the_expert_policy_solves_the_evaluation_scenes_closed_loop() {
    let report = evaluate(&config(), &mut ExpertPolicy::new(16)).unwrap();
    for t in &report.trials {
        assert!(
            t.success,
            "{} scene {} failed (progress {})",
            t.task, t.scene, t.progress
        );
    }
    assert_eq!(
        report.trials.iter().map(|t| t.scene).collect::<Vec<_>>(),
        vec![0, 1, 0, 1, 0, 1]
    );
    assert_eq!(report.overall.success, 1.0);
    let md = report.to_markdown();
    assert!(
        md.contains("| drawer | open_drawer | 100.0% | 100.0% | 2 |"),
        "{md}"
    );
    assert!(md.contains("| **microwave** | *average* |"), "{md}");
    let rows = report.evaluations("expert", "none");
    assert_eq!(rows.len(), 3 + 3, "one row per task and per group");
    assert_eq!(rows[0]["task"], "open_drawer");
    assert_eq!(rows[0]["trials"], 2);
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
    use bridgevla_sim::scene::Embodiment;
    use bridgevla_sim::tasks::{LayoutMode, Setup};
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
fn rollouts_can_be_saved_as_strips_and_videos() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EvalConfig {
        tasks: vec![TaskKind::OpenDrawer],
        trials: 1,
        image_size: 64,
        strips: Some(dir.path().join("strips")),
        videos: Some(dir.path().join("videos")),
        ..EvalConfig::default()
    };
    let report = evaluate(&cfg, &mut ExpertPolicy::new(8)).unwrap();
    assert!(report.trials[0].success);
    let png = std::fs::read(dir.path().join("strips/open_drawer_trial0.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let info = bridgevla_data::video::probe(&dir.path().join("videos/open_drawer_trial0.mp4")).unwrap();
    assert_eq!(info.frames, report.trials[0].frames);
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
