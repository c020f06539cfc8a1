//! ALOHA collection and evaluation: a one-episode expert collect (poses only, and at a tiny image size)
//! read back with the data crate's LeRobot reader, the held-out initial states, and the expert through
//! the ALOHA evaluation. Tests that need the wheel's assets skip with a printed line when they are absent
//! (`scripts/setup_aloha.sh` fetches them; CI runs it).

use bridgevla_data::episode::View;
use bridgevla_data::lerobot::reader::LeRobotDataset;
use bridgevla_sim::aloha::collect::{AlohaCollectConfig, COLLECTED_FRAMES, collect};
use bridgevla_sim::aloha::eval::{AlohaEvalConfig, AlohaExpert, evaluate};
use bridgevla_sim::aloha::{AlohaSetup, AlohaTask, AssetDir};
use bridgevla_sim::eval::Protocol;
use nalgebra::Vector3;

mod common;
use common::assets;

fn collect_one(dir: &AssetDir, task: AlohaTask, image_size: u32) -> (tempfile::TempDir, LeRobotDataset) {
    let out = tempfile::tempdir().unwrap();
    let cfg = AlohaCollectConfig {
        tasks: vec![task],
        episodes: 1,
        seed: 0,
        out: out.path().join("ds"),
        image_size,
        assets: dir.clone(),
    };
    let summary = collect(&cfg, &mut |_, _, _| {}).unwrap();
    assert_eq!((summary.episodes, summary.frames), (1, COLLECTED_FRAMES));
    let ds = LeRobotDataset::open(out.path().join("ds")).unwrap();
    (out, ds)
}

#[test]
fn a_collected_cube_transfer_reads_back_at_50_fps_with_the_handover_pose() {
    let Some(dir) = assets("a_collected_cube_transfer_reads_back_at_50_fps_with_the_handover_pose") else {
        return;
    };
    let (_tmp, ds) = collect_one(&dir, AlohaTask::TransferCube, 0);
    assert_eq!(ds.info().fps, 50.0);
    assert_eq!(ds.episodes().len(), 1);
    assert_eq!(ds.episodes()[0].length, COLLECTED_FRAMES);
    let ep = ds.read_episode(0, false).unwrap();
    assert_eq!(ep.len(), COLLECTED_FRAMES);
    assert_eq!(ep.fps, 50.0);
    assert_eq!(ep.instruction, AlohaTask::TransferCube.instruction());
    for rows in [&ep.head_camera, &ep.left_wrist, &ep.right_wrist] {
        assert!(rows.iter().flatten().all(|v| v.is_finite()));
    }
    // The top camera is static: every frame stores the same head pose.
    assert!(ep.head_camera.iter().all(|r| r == &ep.head_camera[0]));
    // ACT's expert ends with the left gripper holding the cube 10 cm left of the meeting point
    // (0, 0.5, 0.25), 2 cm below it, after the handover there.
    let l = ep.left_wrist[COLLECTED_FRAMES - 1];
    let end = Vector3::new(l[0] as f64, l[1] as f64, l[2] as f64);
    assert!(
        (end - Vector3::new(-0.1, 0.5, 0.23)).norm() < 0.02,
        "left end-effector ends at {end:?}"
    );
    let g = ep.gripper.as_ref().unwrap();
    assert_eq!(
        g[COLLECTED_FRAMES - 1],
        [1.0, 0.0],
        "left closed on the cube, right open"
    );
}

#[test]
fn a_rendered_insertion_stores_the_three_views() {
    let Some(dir) = assets("a_rendered_insertion_stores_the_three_views") else {
        return;
    };
    let (_tmp, ds) = collect_one(&dir, AlohaTask::Insertion, 16);
    let ep = ds.read_episode(0, true).unwrap();
    assert_eq!(ep.len(), COLLECTED_FRAMES);
    let k = ep.head_intrinsics.unwrap();
    assert_eq!((k.width, k.height), (16, 16));
    for view in View::ALL {
        let src = ep.cameras.get(view).unwrap_or_else(|| panic!("{view:?} missing"));
        assert_eq!(src.len(), COLLECTED_FRAMES);
        let img = src.frame(COLLECTED_FRAMES - 1).unwrap();
        assert_eq!((img.width, img.height), (16, 16));
    }
}

#[test]
fn held_out_initial_states_are_reproducible_in_range_and_not_training_ones() {
    for task in AlohaTask::ALL {
        for trial in 0..50 {
            let a = AlohaSetup::heldout(task, 3, trial);
            assert_eq!(a, AlohaSetup::heldout(task, 3, trial));
            assert_ne!(a.objects, AlohaSetup::heldout(task, 3, trial + 1).objects);
            let p = a.objects[0].translation.vector;
            assert!((0.0..=0.2).contains(&p.x) && (0.4..=0.6).contains(&p.y));
            for seed in 0..200 {
                assert_ne!(a.objects, AlohaSetup::new(task, seed).objects);
            }
        }
    }
}

#[test]
fn the_expert_succeeds_in_the_aloha_evaluation() {
    let Some(dir) = assets("the_expert_succeeds_in_the_aloha_evaluation") else {
        return;
    };
    let cfg = AlohaEvalConfig {
        tasks: AlohaTask::ALL.to_vec(),
        trials: 2,
        layout_seed: 7,
        protocol: Protocol::Random,
        ensemble: None,
        execute_steps: 8,
        image_size: 0,
        seed: 0,
        assets: dir,
    };
    let report = evaluate(&cfg, &mut AlohaExpert::new(16), &mut |_, _| {}).unwrap();
    assert_eq!(report.trials.len(), 4);
    for t in &report.tasks {
        assert_eq!((t.success, t.progress, t.trials), (1.0, 1.0, 2), "{}", t.name);
    }
    assert_eq!(report.groups[0].name, "aloha");
    assert_eq!(report.overall.success, 1.0);
    // Trials stop at success: the cube is handed over well before the episode's 400 frames.
    let cube = report.trials.iter().filter(|r| r.task == "aloha_transfer_cube");
    assert!(cube.clone().all(|r| r.frames < 400), "{:?}", report.trials);
    let paper = AlohaEvalConfig {
        protocol: Protocol::Paper,
        ..cfg
    };
    assert!(evaluate(&paper, &mut AlohaExpert::new(16), &mut |_, _| {}).is_err());
}
