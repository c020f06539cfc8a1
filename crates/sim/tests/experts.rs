//! Every scripted expert, without rendering, on a few seeds per task and embodiment: it must succeed,
//! and its progress score must never decrease along its run (the full ≥ 95 % sweep over many seeds is
//! the `sweep` benchmark example). Also: a seed determines an episode exactly.

use bridgevla_sim::collect::record_episode;
use bridgevla_sim::scene::Embodiment;
use bridgevla_sim::tasks::TaskKind;

#[test]
fn experts_succeed_with_monotone_progress() {
    let mut failures = Vec::new();
    for task in TaskKind::ALL {
        for (emb, seeds) in [
            (Embodiment::Robot, 0..3),
            (Embodiment::HumanLab, 0..3),
            (Embodiment::HumanWild, 5..6),
        ] {
            for seed in seeds {
                let rec = record_episode(task, emb, seed, None).expect("episode runs");
                if !rec.success {
                    failures.push(format!(
                        "{task}/{}/{seed}: failed (progress {})",
                        emb.as_str(),
                        rec.progress
                    ));
                }
                if let Some(i) = rec.scores.windows(2).position(|w| w[1] < w[0]) {
                    failures.push(format!(
                        "{task}/{}/{seed}: progress fell at frame {}",
                        emb.as_str(),
                        i + 1
                    ));
                }
                // Progress starts at zero: the task is not already done in its initial state.
                if rec.scores[0] != 0.0 {
                    failures.push(format!(
                        "{task}/{}/{seed}: initial progress {}",
                        emb.as_str(),
                        rec.scores[0]
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_seed_determines_the_episode() {
    for emb in [Embodiment::Robot, Embodiment::HumanLab] {
        let a = record_episode(TaskKind::OpenDrawer, emb, 7, None).unwrap();
        let b = record_episode(TaskKind::OpenDrawer, emb, 7, None).unwrap();
        let c = record_episode(TaskKind::OpenDrawer, emb, 8, None).unwrap();
        assert_eq!(a.episode.head_camera, b.episode.head_camera);
        assert_eq!(a.episode.left_wrist, b.episode.left_wrist);
        assert_eq!(a.episode.right_wrist, b.episode.right_wrist);
        assert_eq!(a.episode.gripper, b.episode.gripper);
        assert_eq!(a.scores, b.scores);
        assert_ne!(
            a.episode.right_wrist, c.episode.right_wrist,
            "another seed gives another layout"
        );
    }
}

#[test]
fn human_wrists_differ_from_the_robot_in_rotation_more_than_in_translation() {
    // Same task and seed, so the same layout and expert: the human hand's translation stays within a few
    // centimetres of the gripper's while its rotation differs by tens of degrees (paper §3.1).
    let r = record_episode(TaskKind::PickPlace, Embodiment::Robot, 3, None).unwrap();
    let h = record_episode(TaskKind::PickPlace, Embodiment::HumanLab, 3, None).unwrap();
    let n = r.true_eef.len().min(h.true_eef.len());
    let (mut dt, mut dr) = (0.0f64, 0.0f64);
    for t in 0..n {
        for s in 0..2 {
            let (a, b) = (&r.true_eef[t][s], &h.true_eef[t][s]);
            dt = dt.max((a.translation.vector - b.translation.vector).norm());
            dr = dr.min(f64::INFINITY).max(a.rotation.angle_to(&b.rotation));
        }
    }
    assert!(dt < 0.08, "translation differs by {dt} m");
    assert!(dr > 0.5, "rotation differs by only {dr} rad");
    // The robot records no estimator noise; the human recording does (but only millimetres).
    let rec = |t: usize| h.episode.left_wrist[t];
    let truth = bridgevla_sim::collect::pose_row(&h.true_eef[5][0]);
    let d: f32 = (0..3).map(|i| (rec(5)[i] - truth[i]).powi(2)).sum::<f32>().sqrt();
    assert!(d > 1e-5 && d < 0.02, "human wrist noise {d} m");
    assert_eq!(
        r.episode.left_wrist[5],
        bridgevla_sim::collect::pose_row(&r.true_eef[5][0])
    );
    assert!(h.episode.gripper.is_some());
    let wild = record_episode(TaskKind::PickPlace, Embodiment::HumanWild, 3, None).unwrap();
    assert!(
        wild.episode.gripper.is_none(),
        "in-the-wild human data has no gripper signal"
    );
}

#[test]
fn recovery_demonstrations_start_off_the_plan_and_rejoin_it() {
    use bridgevla_sim::collect::{RecordOptions, record_episode_with};
    use bridgevla_sim::perturb::Perturb;
    let opts = RecordOptions {
        perturb: Some(Perturb::default()),
        ..RecordOptions::default()
    };
    for task in [
        TaskKind::OpenDrawer,
        TaskKind::StackLeftCup,
        TaskKind::CloseMicrowave,
    ] {
        for seed in 0..2 {
            let clean = record_episode(task, Embodiment::Robot, seed, None).unwrap();
            let pushed = record_episode_with(task, Embodiment::Robot, seed, None, opts).unwrap();
            assert!(pushed.success, "{task}/{seed}: the expert recovers and finishes");
            // The recording starts at the push: shorter than the plain run, and ending where it ends.
            let skipped = clean.true_eef.len() - pushed.true_eef.len();
            assert!(skipped >= 1, "{task}/{seed}: recorded from the push on");
            let gap = |a: &[nalgebra::Isometry3<f64>; 2], b: &[nalgebra::Isometry3<f64>; 2]| {
                (0..2)
                    .map(|s| (a[s].translation.vector - b[s].translation.vector).norm())
                    .fold(0.0, f64::max)
            };
            let first = gap(&pushed.true_eef[0], &clean.true_eef[skipped]);
            assert!(
                first > 0.25 * Perturb::default().max_translation - 1e-3,
                "{task}/{seed}: the first recorded frame is off the plan by only {first} m"
            );
            // Ten frames after the push the arms are back on the plain run's path.
            let back = gap(&pushed.true_eef[12], &clean.true_eef[skipped + 12]);
            assert!(
                back < 2e-3,
                "{task}/{seed}: still {back} m off the plan after the recovery"
            );
            assert_eq!(pushed.episode.len(), pushed.true_eef.len());
        }
    }
}
