//! The robot's 7-DoF arms: the IK against MuJoCo's own forward kinematics, its behaviour on unreachable
//! and non-finite targets, the recorded wrist pose being MuJoCo's end-effector site pose, and grasps
//! that need both fingers to touch.

use std::rc::Rc;

use bridgevla_sim::arm::{JOINTS, NOMINAL, site_name};
use bridgevla_sim::collect::{pose_row, record_episode};
use bridgevla_sim::ik::{Ik, pose_error, site_pose};
use bridgevla_sim::physics::{Held, Sim};
use bridgevla_sim::rng::SimRng;
use bridgevla_sim::scene::{Embodiment, GRASP_OFFSET, Layout, Object, Shape, TABLE_Z, top_down};
use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};
use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// MuJoCo's pose of arm `side`'s end-effector site at joint values `q`, from a fresh `MjData` (so the
/// check shares nothing with the solver's scratch data).
fn mujoco_fk(model: &Rc<MjModel>, ik: &Ik, side: usize, q: &[f64; JOINTS]) -> Isometry3<f64> {
    let mut data = MjData::new(model.clone());
    for (j, &v) in q.iter().enumerate() {
        data.qpos_mut()[ik.arm(side).qpos[j]] = v;
    }
    data.kinematics();
    site_pose(&data, ik.arm(side).site)
}

#[test]
fn ik_reaches_reachable_targets_within_a_millimetre_and_a_degree() {
    let sim = Sim::new(&Layout::empty(Embodiment::Robot)).unwrap();
    let model = sim.model_rc();
    let mut ik = Ik::new(model.clone()).unwrap();
    ik.config.max_iterations = 300;
    let mut rng = SimRng::new(11);
    let mut worst = (0.0f64, 0.0f64);
    for (side, nominal) in NOMINAL.iter().enumerate() {
        for _ in 0..30 {
            // A target the arm can reach: MuJoCo's pose of a random posture around the nominal one.
            let mut truth = *nominal;
            for (j, v) in truth.iter_mut().enumerate() {
                let (lo, hi) = ik.arm(side).limits[j];
                *v = (*v + rng.uniform(-0.6, 0.6)).clamp(lo + 0.05, hi - 0.05);
            }
            let target = mujoco_fk(&model, &ik, side, &truth);
            let sol = ik.solve(side, nominal, &target);
            for (j, v) in sol.q.iter().enumerate() {
                let (lo, hi) = ik.arm(side).limits[j];
                assert!(*v >= lo && *v <= hi, "joint {j} = {v} outside [{lo}, {hi}]");
            }
            let (d, a) = pose_error(&mujoco_fk(&model, &ik, side, &sol.q), &target);
            worst = (worst.0.max(d), worst.1.max(a));
            assert!(
                sol.converged,
                "side {side}: not converged ({} m, {} rad)",
                sol.pos_err, sol.rot_err
            );
        }
    }
    assert!(worst.0 < 1e-3, "reached {} m from the target", worst.0);
    assert!(
        worst.1 < 1f64.to_radians(),
        "reached {} rad from the target",
        worst.1
    );
}

#[test]
fn unreachable_targets_stretch_the_arm_within_its_limits() {
    let sim = Sim::new(&Layout::empty(Embodiment::Robot)).unwrap();
    let model = sim.model_rc();
    let mut ik = Ik::new(model.clone()).unwrap();
    let start = ik.fk(0, &NOMINAL[0]);
    let far = Isometry3::from_parts(Translation3::new(2.5, 0.8, TABLE_Z + 0.2), top_down(0.0));
    let sol = ik.solve(0, &NOMINAL[0], &far);
    assert!(!sol.converged);
    assert!(sol.q.iter().all(|v| v.is_finite()));
    for (j, v) in sol.q.iter().enumerate() {
        let (lo, hi) = ik.arm(0).limits[j];
        assert!(*v >= lo && *v <= hi, "joint {j} = {v} outside [{lo}, {hi}]");
    }
    let reached = mujoco_fk(&model, &ik, 0, &sol.q);
    let before = (start.translation.vector - far.translation.vector).norm();
    let after = (reached.translation.vector - far.translation.vector).norm();
    assert!(
        after < before - 0.3,
        "the arm did not stretch towards it ({before} -> {after} m)"
    );
    assert!(
        (sol.pos_err - after).abs() < 1e-9,
        "the reported residual is the real one"
    );

    // The simulation keeps going: an unreachable command, a non-finite one, then a reachable one.
    let mut sim = Sim::new(&Layout::empty(Embodiment::Robot)).unwrap();
    let rest = sim.eef_poses();
    sim.frame([far, rest[1]], [false, false]);
    let p = sim.eef_poses();
    assert!(
        p.iter()
            .all(|p| p.translation.vector.iter().all(|v| v.is_finite()))
    );
    assert!((p[0].translation.vector - far.translation.vector).norm() > 0.5);
    let nan = Isometry3::from_parts(Translation3::new(f64::NAN, 0.0, 0.0), UnitQuaternion::identity());
    sim.frame([nan, rest[1]], [false, false]);
    assert_eq!(sim.eef_poses()[0], p[0], "a NaN command holds the arm still");
    for _ in 0..30 {
        sim.frame(rest, [false, false]);
    }
    let (d, a) = pose_error(&sim.eef_poses()[0], &rest[0]);
    assert!(d < 1e-3 && a < 1e-2, "back at rest within {d} m, {a} rad");
}

#[test]
fn recorded_wrists_are_mujocos_end_effector_site_poses() {
    let task = TaskKind::PickPlace;
    let rec = record_episode(task, Embodiment::Robot, 1, None).unwrap();
    // Replay the same expert and read MuJoCo's site poses from a fresh forward pass of each state.
    let setup = Setup::new(task, Embodiment::Robot, LayoutMode::Train { seed: 1 });
    let mut sim = Sim::new(&setup.layout).unwrap();
    let plan = setup.plan(&sim);
    let model = sim.model_rc();
    let sites = ["l", "r"].map(|t| model.name_to_id(MjtObjBase::mjOBJ_SITE, &site_name(t)).unwrap());
    let mut check = MjData::new(model.clone());
    for t in 0..=plan.len() {
        if t > 0 {
            let f = &plan.frames[t - 1];
            sim.frame(f.pose, f.grip);
        }
        check.qpos_mut().copy_from_slice(sim.data().qpos());
        check.kinematics();
        for (s, row) in [&rec.episode.left_wrist, &rec.episode.right_wrist]
            .iter()
            .enumerate()
        {
            let site = site_pose(&check, sites[s]);
            assert_eq!(row[t], pose_row(&site), "frame {t} side {s}");
        }
    }

    // Where the command is out of reach, the recorded (reached) pose is the site's, not the command.
    let mut sim = Sim::new(&Layout::empty(Embodiment::Robot)).unwrap();
    let far = Isometry3::from_parts(Translation3::new(2.0, 0.3, TABLE_Z + 0.3), top_down(0.0));
    let rest = sim.eef_poses();
    sim.frame([far, rest[1]], [false, false]);
    check.qpos_mut().fill(0.0);
    let mut fresh = MjData::new(sim.model_rc());
    fresh.qpos_mut().copy_from_slice(sim.data().qpos());
    fresh.kinematics();
    let reached = sim.eef_poses()[0];
    assert_eq!(pose_row(&reached), pose_row(&site_pose(&fresh, sites[0])));
    assert!((reached.translation.vector - far.translation.vector).norm() > 0.5);
    assert_eq!(sim.commanded()[0], far);
}

/// Moves the left effector to `target` over `n` frames (pose interpolation), with the given grip.
fn go(sim: &mut Sim, target: Isometry3<f64>, grip: bool, n: usize) {
    let from = sim.commanded()[0];
    let right = sim.commanded()[1];
    for k in 1..=n {
        let p = bridgevla_sim::geom::lerp_pose(&from, &target, k as f64 / n as f64);
        sim.frame([p, right], [grip, false]);
    }
}

#[test]
fn a_grasp_needs_both_fingers_on_the_object() {
    let mut layout = Layout::empty(Embodiment::Robot);
    let half = 0.022;
    layout.objects.push(Object {
        name: "cube".into(),
        noun: "the cube".into(),
        shape: Shape::Box { half: [half; 3] },
        rgba: [0.8, 0.2, 0.2, 1.0],
        pose: Isometry3::translation(0.55, 0.2, TABLE_Z + half + 0.001),
        fixed_until_grasped: false,
    });
    let mut sim = Sim::new(&layout).unwrap();
    let centre = sim.object_grasp_point(0);
    let rot = top_down(0.0);
    let at = |p: Vector3<f64>| {
        Isometry3::from_parts(
            Translation3::from(p - rot * Vector3::new(0.0, 0.0, GRASP_OFFSET)),
            rot,
        )
    };
    // 4 cm beside the cube (within a proximity grasp's reach), fingers clear of it: closing holds nothing.
    let beside = centre + Vector3::new(0.04, 0.0, 0.0);
    go(&mut sim, at(beside + Vector3::new(0.0, 0.0, 0.1)), false, 15);
    go(&mut sim, at(beside), false, 10);
    go(&mut sim, at(beside), true, 5);
    assert_eq!(sim.held()[0], None, "a close that touches nothing holds nothing");
    go(&mut sim, at(beside), false, 3);
    // Centred on the cube, the fingers close on it and hold it.
    go(&mut sim, at(centre), false, 6);
    go(&mut sim, at(centre), true, 5);
    assert!(
        matches!(sim.held()[0], Some(Held::Object { index: 0, .. })),
        "{:?}",
        sim.held()
    );
    let z0 = sim.object_pose(0).translation.z;
    go(&mut sim, at(centre + Vector3::new(0.0, 0.0, 0.1)), true, 10);
    let lifted = sim.object_pose(0).translation.z - z0;
    assert!(
        (lifted - 0.1).abs() < 2e-3,
        "the held cube rose {lifted} m with the gripper"
    );
    // Opening lets it fall back onto the table.
    go(&mut sim, at(centre + Vector3::new(0.0, 0.0, 0.1)), false, 15);
    assert_eq!(sim.held()[0], None);
    assert!((sim.object_pose(0).translation.z - z0).abs() < 5e-3);
}
