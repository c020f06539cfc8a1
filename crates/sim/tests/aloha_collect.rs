//! ALOHA collection and evaluation: a one-episode expert collect (poses only, and at a tiny image size)
//! read back with the data crate's LeRobot reader, the held-out initial states, and the expert through
//! the ALOHA evaluation. Tests that need the wheel's assets skip with a printed line when they are absent
//! (`scripts/setup_aloha.sh` fetches them; CI runs it).

use bridgevla_actions::SourceKind;
use bridgevla_data::episode::View;
use bridgevla_data::lerobot::reader::LeRobotDataset;
use bridgevla_sim::aloha::collect::{AlohaCollectConfig, COLLECTED_FRAMES, collect, record_episode};
use bridgevla_sim::aloha::eval::{AlohaEvalConfig, AlohaExpert, evaluate};
use bridgevla_sim::aloha::human::{benchmark_frame, hand_pose};
use bridgevla_sim::aloha::{AlohaRenderer, AlohaSim};
use bridgevla_sim::aloha::{AlohaSetup, AlohaTask, AssetDir};
use bridgevla_sim::embodiment::HumanStyle;
use bridgevla_sim::eval::Protocol;
use bridgevla_sim::render::Rgb;
use bridgevla_sim::rng::SimRng;
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::scene::GRASP_OFFSET;
use mujoco_rs::prelude::MjtObjBase;
use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion, Vector3};

mod common;
use common::assets;

fn collect_one(dir: &AssetDir, task: AlohaTask, image_size: u32) -> (tempfile::TempDir, LeRobotDataset) {
    collect_as(dir, Embodiment::Robot, task, image_size)
}

fn collect_as(
    dir: &AssetDir,
    embodiment: Embodiment,
    task: AlohaTask,
    image_size: u32,
) -> (tempfile::TempDir, LeRobotDataset) {
    let out = tempfile::tempdir().unwrap();
    let cfg = AlohaCollectConfig {
        embodiment,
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

fn translation(row: &[f32; 7]) -> Vector3<f64> {
    Vector3::new(row[0] as f64, row[1] as f64, row[2] as f64)
}

fn rotation(row: &[f32; 7]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(
        row[6] as f64,
        row[3] as f64,
        row[4] as f64,
        row[5] as f64,
    ))
}

#[test]
fn a_human_cube_transfer_is_the_experts_motion_seen_as_a_human() {
    let Some(dir) = assets("a_human_cube_transfer_is_the_experts_motion_seen_as_a_human") else {
        return;
    };
    let task = AlohaTask::TransferCube;
    let robot = record_episode(task, Embodiment::Robot, 3, &dir, None).unwrap();
    let human = record_episode(task, Embodiment::HumanLab, 3, &dir, None).unwrap();
    // The hidden arms still do the work: the same stages, the handover succeeds.
    assert!(human.success && robot.success);
    assert_eq!(human.stages, robot.stages);
    let (r, h) = (&robot.episode, &human.episode);
    assert_eq!(h.source_kind, SourceKind::HumanLab);
    assert_eq!(h.len(), r.len());
    assert_eq!(h.gripper, r.gripper, "hand closure follows the gripper commands");
    let (mut grasp_gap, mut max_gap, mut angle) = (0.0, 0.0f64, 0.0);
    let n = 2 * r.len();
    for t in 0..r.len() {
        for (hw, rw) in [
            (&h.left_wrist[t], &r.left_wrist[t]),
            (&h.right_wrist[t], &r.right_wrist[t]),
        ] {
            // The hand's grasp point (GRASP_OFFSET along its approach axis) is the gripper's tool point,
            // up to the estimator's noise; its rotation is a hand's, tens of degrees away.
            let (rh, rr) = (rotation(hw), rotation(rw));
            let grasp = translation(hw) + rh * Vector3::new(0.0, 0.0, GRASP_OFFSET);
            let gap = (grasp - translation(rw)).norm();
            grasp_gap += gap / n as f64;
            max_gap = max_gap.max(gap);
            let tcp = Isometry3::from_parts(Translation3::from(translation(rw)), rr);
            angle += rh.angle_to(&benchmark_frame(&tcp).rotation) / n as f64;
        }
    }
    assert!(
        grasp_gap < 0.01 && max_gap < 0.03,
        "grasp points {grasp_gap} m apart on average, {max_gap} at most"
    );
    assert!(
        angle > 0.3,
        "the hand's rotation is only {angle} rad from the gripper's"
    );
    // The head sways about the top camera (a few centimetres), which stays put for the robot.
    assert!(r.head_camera.iter().all(|p| p == &r.head_camera[0]));
    let sway: Vec<f64> = h
        .head_camera
        .iter()
        .map(|p| (translation(p) - translation(&r.head_camera[0])).norm())
        .collect();
    let most = sway.iter().cloned().fold(0.0, f64::max);
    assert!(most > 0.005 && most < 0.1, "head sways up to {most} m");
    assert!(record_episode(task, Embodiment::HumanWild, 3, &dir, None).is_err());
}

/// Pixels that differ between two views.
fn differing(a: &Rgb, b: &Rgb) -> usize {
    a.pixels
        .chunks(3)
        .zip(b.pixels.chunks(3))
        .filter(|(p, q)| p != q)
        .count()
}

#[test]
fn a_human_scene_draws_hands_and_no_arms() {
    let Some(dir) = assets("a_human_scene_draws_hands_and_no_arms") else {
        return;
    };
    let setup = AlohaSetup::new(AlohaTask::TransferCube, 0);
    let far = Isometry3::translation(0.0, 0.0, 50.0);
    for embodiment in [Embodiment::Robot, Embodiment::HumanLab] {
        let mut sim = AlohaSim::with_embodiment(setup.task, &dir, &setup.objects, embodiment).unwrap();
        let mut renderer = AlohaRenderer::new(&sim, 64, 64).unwrap();
        let cam = sim.head_camera().unwrap();
        let p = sim.data().cam_xpos()[cam];
        let m = sim.data().cam_xmat()[cam];
        let head = Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_matrix(&Matrix3::from_row_slice(&m)),
        );
        let human = embodiment.is_human();
        // A fresh human scene looks from the top camera.
        let top = sim.model().name_to_id(MjtObjBase::mjOBJ_CAMERA, "top").unwrap();
        assert!((Vector3::from(sim.data().cam_xpos()[top]) - head.translation.vector).norm() < 1e-9);
        assert!(head.translation.vector.norm() > 0.5);
        if human {
            sim.set_human(&head, &[far, far], [0.0; 2]).unwrap();
        } else {
            assert!(sim.set_human(&head, &[far, far], [0.0; 2]).is_err());
        }
        // Let the cube settle on the table first, so that only the arms move below.
        for _ in 0..25 {
            sim.frame(sim.eef_poses(), sim.grip());
        }
        let before = renderer.render(&mut sim, 0).unwrap();

        // Raise both arms 10 cm over a few frames, nothing else in view moving.
        for _ in 0..5 {
            let up = sim
                .eef_poses()
                .map(|e| AlohaSim::translate(&e, Vector3::new(0.0, 0.0, 0.02)));
            sim.frame(up, sim.grip());
        }
        if human {
            sim.set_human(&head, &[far, far], [0.0; 2]).unwrap();
        }
        let after = renderer.render(&mut sim, 0).unwrap();

        if human {
            assert_eq!(
                differing(&before, &after),
                0,
                "the human scene shows the arms move"
            );
            // The hands, once where the grippers are, are in view.
            let tcp = sim.eef_poses();
            let style = HumanStyle::sample(&mut SimRng::new(1));
            let hands = [0, 1].map(|s| hand_pose(&style, s, &tcp[s], 0));
            sim.set_human(&head, &hands, [0.0; 2]).unwrap();
            let open = renderer.render(&mut sim, 0).unwrap();
            assert!(differing(&after, &open) > 20, "the hands are not in view");
            sim.set_human(&head, &hands, [1.0; 2]).unwrap();
            let closed = renderer.render(&mut sim, 0).unwrap();
            assert!(
                differing(&open, &closed) > 0,
                "closing the hands changes nothing in view"
            );
        } else {
            assert!(
                differing(&before, &after) > 20,
                "the robot's arms moved out of view"
            );
        }
    }
}

#[test]
fn a_rendered_human_episode_has_the_head_view_only() {
    let Some(dir) = assets("a_rendered_human_episode_has_the_head_view_only") else {
        return;
    };
    let (_tmp, ds) = collect_as(&dir, Embodiment::HumanLab, AlohaTask::TransferCube, 16);
    assert_eq!(ds.source_kind(), SourceKind::HumanLab);
    let ep = ds.read_episode(0, true).unwrap();
    assert_eq!(
        ep.cameras.get(View::Head).map(|s| s.len()),
        Some(COLLECTED_FRAMES)
    );
    assert!(ep.cameras.get(View::LeftWrist).is_none() && ep.cameras.get(View::RightWrist).is_none());
    assert!(ep.gripper.is_some());
}
