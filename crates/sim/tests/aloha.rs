//! The ALOHA tasks on the `gym-aloha` wheel's scenes: the missing-assets error, 6-DoF IK on the real
//! ViperX 300s chain, the reward stages on the initial state, the scripted experts through the same
//! `frame` call a policy uses, and the three camera views. Tests that need the wheel's assets skip with
//! a printed line when they are absent (`scripts/setup_aloha.sh` fetches them; CI runs it).

use bridgevla_sim::SimError;
use bridgevla_sim::aloha::sim::{ARM_JOINTS, START_ARM_POSE, TCP_OFFSET, eef_site};
use bridgevla_sim::aloha::task::{EPISODE_FRAMES, MAX_STAGE};
use bridgevla_sim::aloha::{
    AlohaRenderer, AlohaSetup, AlohaTask, AssetDir, ExpertChunks, RolloutConfig, expert_rollout,
    expert_sweep, rollout, run_expert,
};
use bridgevla_sim::ik::pose_error;
use bridgevla_sim::rng::SimRng;
use mujoco_rs::prelude::*;
use nalgebra::{Point3, Vector3};

mod common;
use common::assets;

#[test]
fn missing_assets_give_a_typed_error_naming_the_path_and_the_script() {
    let dir = AssetDir::at("/nonexistent/gym_aloha/assets");
    assert!(!dir.present());
    let setup = AlohaSetup::new(AlohaTask::Insertion, 0);
    let err = setup.sim(&dir).unwrap_err();
    match &err {
        SimError::MissingAssets { path, script, .. } => {
            assert_eq!(
                path.to_str().unwrap(),
                "/nonexistent/gym_aloha/assets/bimanual_viperx_insertion.xml"
            );
            assert_eq!(*script, "scripts/setup_aloha.sh");
        }
        other => panic!("expected MissingAssets, got {other:?}"),
    }
    let text = err.to_string();
    assert!(
        text.contains("BRIDGEVLA_ALOHA_DIR") && text.contains("setup_aloha.sh"),
        "{text}"
    );
}

#[test]
fn initial_states_follow_the_wheels_ranges() {
    for seed in 0..200 {
        let c = AlohaSetup::new(AlohaTask::TransferCube, seed).objects[0]
            .translation
            .vector;
        assert!((0.0..=0.2).contains(&c.x) && (0.4..=0.6).contains(&c.y) && c.z == 0.05);
        let s = AlohaSetup::new(AlohaTask::Insertion, seed);
        let (peg, socket) = (s.objects[0].translation.vector, s.objects[1].translation.vector);
        assert!((0.1..=0.2).contains(&peg.x) && (0.4..=0.6).contains(&peg.y) && peg.z == 0.05);
        assert!((-0.2..=-0.1).contains(&socket.x) && (0.4..=0.6).contains(&socket.y));
    }
    // Seeds differ.
    assert_ne!(
        AlohaSetup::new(AlohaTask::TransferCube, 1).objects,
        AlohaSetup::new(AlohaTask::TransferCube, 2).objects
    );
}

#[test]
fn ik_reaches_targets_within_a_millimetre_on_the_viperx_chain() {
    let Some(dir) = assets("ik_reaches_targets_within_a_millimetre_on_the_viperx_chain") else {
        return;
    };
    let mut sim = AlohaSetup::new(AlohaTask::TransferCube, 0).sim(&dir).unwrap();
    // The end-effector site sits at TCP_OFFSET in the gripper link, as the module documents.
    for side in 0..2 {
        let m = sim.model();
        let site = m.name_to_id(MjtObjBase::mjOBJ_SITE, eef_site(side)).unwrap();
        let link = m
            .name_to_id(
                MjtObjBase::mjOBJ_BODY,
                &format!("{}/gripper_link", bridgevla_sim::aloha::sim::arm_prefix(side)),
            )
            .unwrap();
        assert_eq!(m.site_bodyid()[site] as usize, link);
        assert_eq!(m.site_pos()[site], TCP_OFFSET);
    }
    let mut rng = SimRng::new(5);
    let ik = sim.ik_mut();
    ik.config.max_iterations = 200;
    assert_eq!(ik.chain(0).len(), ARM_JOINTS.len());
    let mut worst = (0.0f64, 0.0f64);
    for side in 0..2 {
        for _ in 0..25 {
            // A reachable target: MuJoCo's pose of a random posture around the start posture, within the
            // joint limits (the elbow's upper limit is only 0.45 rad above its start value).
            let truth: Vec<f64> = START_ARM_POSE
                .iter()
                .zip(&ik.chain(side).limits)
                .map(|(v, (lo, hi))| (v + rng.uniform(-0.5, 0.5)).clamp(lo + 0.02, hi - 0.02))
                .collect();
            let target = ik.fk(side, &truth);
            let sol = ik.solve(side, &START_ARM_POSE, &target);
            let reached = ik.fk(side, &sol.q);
            let (d, a) = pose_error(&reached, &target);
            worst = (worst.0.max(d), worst.1.max(a));
            for (j, v) in sol.q.iter().enumerate() {
                let (lo, hi) = ik.chain(side).limits[j];
                assert!(*v >= lo && *v <= hi, "joint {j} = {v} outside [{lo}, {hi}]");
            }
        }
    }
    assert!(worst.0 < 1e-3, "reached {} m from a target", worst.0);
    assert!(
        worst.1 < 1f64.to_radians(),
        "reached {} rad from a target",
        worst.1
    );
}

#[test]
fn end_effector_commands_are_tracked_by_the_frame_drive() {
    let Some(dir) = assets("end_effector_commands_are_tracked_by_the_frame_drive") else {
        return;
    };
    let mut sim = AlohaSetup::new(AlohaTask::TransferCube, 0).sim(&dir).unwrap();
    let start = sim.eef_poses();
    let d = Vector3::new(0.04, -0.03, -0.05);
    let targets = start.map(|p| bridgevla_sim::aloha::AlohaSim::translate(&p, d));
    for _ in 0..10 {
        sim.frame(targets, [false, false]);
    }
    for (side, target) in targets.iter().enumerate() {
        let (dp, da) = pose_error(&sim.eef_poses()[side], target);
        assert!(
            dp < 1e-3 && da < 1f64.to_radians(),
            "side {side}: {dp} m, {da} rad off"
        );
    }
    // Open grippers reach the joint range's open end.
    assert!(sim.opening().iter().all(|o| (o - 0.057).abs() < 1e-9));
    // A tracked target is also where the gripper link's TCP point is.
    let site_world = sim.eef_poses()[0] * Point3::origin();
    assert!((site_world.coords - targets[0].translation.vector).norm() < 1e-3);
}

#[test]
fn the_initial_state_is_not_a_success() {
    let Some(dir) = assets("the_initial_state_is_not_a_success") else {
        return;
    };
    for task in AlohaTask::ALL {
        for seed in 0..3 {
            let mut sim = AlohaSetup::new(task, seed).sim(&dir).unwrap();
            assert_eq!(sim.stage(), 0, "{task} seed {seed} at reset");
            // Holding still while the objects drop onto the table scores nothing either.
            let hold = sim.eef_poses();
            for _ in 0..25 {
                sim.frame(hold, [true, true]);
                assert_eq!(sim.stage(), 0, "{task} seed {seed} frame {}", sim.frame_index());
            }
            assert_eq!(sim.held(), [None, None]);
        }
    }
}

#[test]
fn experts_succeed_on_a_few_seeds_through_the_policy_path() {
    let Some(dir) = assets("experts_succeed_on_a_few_seeds_through_the_policy_path") else {
        return;
    };
    for task in AlohaTask::ALL {
        for seed in 0..3 {
            // Relative eef6d chunks of 10, executed as world targets: the path a policy's output takes.
            let out = expert_rollout(&AlohaSetup::new(task, seed), &dir, 10).unwrap();
            assert_eq!(out.stages.len(), EPISODE_FRAMES);
            assert!(out.success, "{task} seed {seed}: highest stage {}", out.highest);
            // The stages are reached in order: stage 1 comes before stage MAX_STAGE.
            let first = |s: u8| out.stages.iter().position(|&x| x >= s).unwrap();
            assert!(first(1) < first(MAX_STAGE), "{task} seed {seed}");
            assert_eq!(out.stages[0], 0);
        }
    }
}

#[test]
fn the_expert_hands_the_cube_over_and_inserts_the_peg_with_contact_holds() {
    let Some(dir) = assets("the_expert_hands_the_cube_over_and_inserts_the_peg_with_contact_holds") else {
        return;
    };
    // Transfer: at the end the left gripper holds the cube off the table and the right one nothing.
    let setup = AlohaSetup::new(AlohaTask::TransferCube, 11);
    let mut sim = setup.sim(&dir).unwrap();
    let plan = setup.plan(&sim);
    let mut right_held_before_left = false;
    for f in &plan.frames {
        sim.frame(f.pose, f.grip);
        if sim.held()[1] == Some(0) && sim.held()[0].is_none() {
            right_held_before_left = true;
        }
    }
    assert!(
        right_held_before_left,
        "the right gripper never held the cube alone"
    );
    assert_eq!(sim.held(), [Some(0), None]);
    assert!(sim.object_pose(0).translation.z > 0.15);
    assert_eq!(sim.stage(), MAX_STAGE);
    let (cube, table) = (sim.geom("red_box").unwrap(), sim.geom("table").unwrap());
    assert!(sim.touching(cube, sim.finger_geoms(0)[0]) && sim.touching(cube, sim.finger_geoms(0)[1]));
    assert!(!sim.touching(cube, table));
    // Insertion: each gripper holds its object and the peg touches the pin at the end.
    let setup = AlohaSetup::new(AlohaTask::Insertion, 11);
    let mut sim = setup.sim(&dir).unwrap();
    let plan = setup.plan(&sim);
    for f in &plan.frames {
        sim.frame(f.pose, f.grip);
    }
    assert_eq!(sim.held(), [Some(1), Some(0)]);
    let (peg, pin) = (sim.geom("red_peg").unwrap(), sim.geom("pin").unwrap());
    assert!(sim.touching(peg, pin));
    assert_eq!(sim.stage(), MAX_STAGE);
}

/// The ≥ 95 % sweep (issue 22): `cargo test -p bridgevla-sim --test aloha -- --ignored --nocapture`
/// (or the example: `cargo run -p bridgevla-sim --example aloha_sweep -- 100`).
#[test]
#[ignore = "sweep of 100 expert episodes per task (minutes); run on demand"]
fn expert_sweep_reaches_95_percent() {
    let Some(dir) = assets("expert_sweep_reaches_95_percent") else {
        return;
    };
    for task in AlohaTask::ALL {
        let r = expert_sweep(task, 0..100, &dir, 10).unwrap();
        println!(
            "{task}: {:.1} % of {} seeds (failed (seed, highest stage): {:?})",
            r.rate * 100.0,
            r.episodes,
            r.failed
        );
        assert!(r.rate >= 0.95, "{task}: {}", r.rate);
    }
}

#[test]
fn chunked_execution_matches_the_plan_executed_directly() {
    let Some(dir) = assets("chunked_execution_matches_the_plan_executed_directly") else {
        return;
    };
    // The eef6d round trip (relative to the observed pose and back) reproduces the expert's own targets,
    // so both paths reach the same stages frame by frame.
    let task = AlohaTask::TransferCube;
    let direct = run_expert(task, 7, &dir).unwrap();
    let setup = AlohaSetup::new(task, 7);
    let chunked = expert_rollout(&setup, &dir, 25).unwrap();
    assert_eq!(direct.stages, chunked.stages);
    // Temporal ensembling (queried every frame): the overlapping chunks agree on every frame's target,
    // so their average is the plan too.
    let expert = ExpertChunks::new(setup.plan(&setup.sim(&dir).unwrap()), 25);
    let cfg = RolloutConfig {
        ensemble: Some(0.01),
        ..RolloutConfig::default()
    };
    let ensembled = rollout(&setup, &dir, &cfg, &mut |obs| expert.act(obs)).unwrap();
    assert_eq!(direct.stages, ensembled.stages);
}

#[test]
fn the_three_views_render_the_scene() {
    let Some(dir) = assets("the_three_views_render_the_scene") else {
        return;
    };
    let mut sim = AlohaSetup::new(AlohaTask::TransferCube, 0).sim(&dir).unwrap();
    let mut r = AlohaRenderer::new(&sim, 64, 48).unwrap();
    let views = r.render_all(&mut sim).unwrap();
    for v in &views {
        assert_eq!(v.pixels.len(), 64 * 48 * 3);
        let first = &v.pixels[..3];
        assert!(v.pixels.chunks(3).any(|p| p != first), "a blank view");
    }
    assert_ne!(views[0].pixels, views[1].pixels);
    assert_ne!(views[1].pixels, views[2].pixels);
    // The top camera sees the red cube: some clearly red pixels.
    let red = views[0]
        .pixels
        .chunks(3)
        .filter(|p| p[0] > 120 && p[1] < 60 && p[2] < 60)
        .count();
    assert!(red > 0, "no red cube in the top view");
    // The offscreen buffer is made for the view's size, past the wheel's 640 × 480.
    let big = AlohaRenderer::new(&sim, 800, 600)
        .unwrap()
        .render(&mut sim, 0)
        .unwrap();
    assert_eq!(big.pixels.len(), 800 * 600 * 3);
    assert!(AlohaRenderer::new(&sim, 0, 48).is_err());
}
