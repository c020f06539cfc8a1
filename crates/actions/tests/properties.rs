//! Property tests (proptest) of the action algebra: execution inverts `eef6d`, `wrist3d` ignores the choice
//! of world frame, normalization round-trips.

use bridgevla_actions::*;
use proptest::prelude::*;

fn pose_strategy() -> impl Strategy<Value = Pose> {
    (
        prop::array::uniform3(-2.0f64..2.0),
        prop::array::uniform3(-3.1f64..3.1),
    )
        .prop_map(|(t, rv)| {
            let rot = nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::from(rv));
            Pose::from_parts(nalgebra::Vector3::from(t), rot)
        })
}

fn track_strategy() -> impl Strategy<Value = PoseTrack> {
    (2usize..12).prop_flat_map(|n| {
        (
            prop::collection::vec(pose_strategy(), n),
            prop::collection::vec(pose_strategy(), n),
            prop::collection::vec(pose_strategy(), n),
        )
            .prop_map(|(h, l, r)| PoseTrack::new(h, l, r).expect("equal lengths"))
    })
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// `W[t] · a_i` reproduces `W[t+i]` (the held last pose past the end) for every step.
    #[test]
    fn executing_eef6d_reproduces_future_poses(track in track_strategy(), t_frac in 0.0f64..1.0, k in 1usize..8) {
        let t = ((track.len() - 1) as f64 * t_frac) as usize;
        let chunk = eef6d_chunk(&track, t, k).unwrap();
        let targets = execute_eef6d([&track.left()[t], &track.right()[t]], &chunk).unwrap();
        for (i, [l, r]) in targets.iter().enumerate() {
            let f = (t + i + 1).min(track.len() - 1);
            prop_assert!(max_abs_diff(&l.to_row_major(), &track.left()[f].to_row_major()) < 1e-9);
            prop_assert!(max_abs_diff(&r.to_row_major(), &track.right()[f].to_row_major()) < 1e-9);
        }
    }

    /// Changing the world frame (G applied to the camera and both wrists) changes neither `wrist3d` nor `eef6d`.
    #[test]
    fn actions_are_invariant_to_the_world_frame(track in track_strategy(), g in pose_strategy(), k in 1usize..6) {
        let moved = track.clone().map_head(|p| &g * p).map_wrists(|_, p| &g * p);
        for t in 0..track.len() {
            let a = extract_chunk(&track, t, k, ComponentSet::ALL.without(Component::Gripper)).unwrap();
            let b = extract_chunk(&moved, t, k, ComponentSet::ALL.without(Component::Gripper)).unwrap();
            prop_assert!(max_abs_diff(a.wrist3d.as_ref().unwrap(), b.wrist3d.as_ref().unwrap()) < 1e-9);
            // Translations agree directly; angles modulo 2π.
            for (x, y) in a.eef6d.unwrap().iter().zip(b.eef6d.unwrap().iter()) {
                let d = (x - y).rem_euclid(2.0 * std::f64::consts::PI);
                prop_assert!(d.min(2.0 * std::f64::consts::PI - d) < 1e-7);
            }
        }
    }

    /// `wrist3d` steps added to the wrist's camera-frame position give the future wrist in that camera frame.
    #[test]
    fn wrist3d_positions_are_future_wrists_in_the_camera_frame(track in track_strategy(), k in 1usize..6) {
        let chunk = wrist3d_chunk(&track, 0, k).unwrap();
        let pos = wrist3d_positions(&track.head()[0], [&track.left()[0], &track.right()[0]], &chunk).unwrap();
        let cam_inv = track.head()[0].inverse();
        for (i, [l, _]) in pos.iter().enumerate() {
            let f = (i + 1).min(track.len() - 1);
            let want = (cam_inv * track.left()[f]).translation();
            prop_assert!((l - want).norm() < 1e-9);
        }
    }

    /// unnormalize ∘ normalize is the identity in both modes, for any statistics, degenerate dimensions included.
    #[test]
    fn normalization_round_trips(
        x in prop::collection::vec(-50.0f64..50.0, 12 * 3),
        q01 in prop::collection::vec(-5.0f64..0.0, 12),
        spread in prop::collection::vec(prop_oneof![Just(0.0), 1e-3f64..10.0], 12),
        std in prop::collection::vec(prop_oneof![Just(0.0), 1e-3f64..10.0], 12),
        zscore in any::<bool>(),
    ) {
        let q99: Vec<f64> = q01.iter().zip(&spread).map(|(a, s)| a + s).collect();
        let mut file = NormStatsFile::default();
        file.insert(Component::Eef6d, NormStats { mean: q01.clone(), std, q01, q99, per_step: None });
        let n = Normalizer::new(file, if zscore { NormMode::Zscore } else { NormMode::Quantile });
        let mut y = x.clone();
        n.normalize(Component::Eef6d, &mut y).unwrap();
        n.unnormalize(Component::Eef6d, &mut y).unwrap();
        prop_assert!(max_abs_diff(&x, &y) < 1e-9 * 50.0 / 1e-3);
    }

    /// Pose conversions round-trip: matrix ↔ xyz+quaternion ↔ xyz+Euler.
    #[test]
    fn pose_conversions_round_trip(p in pose_strategy()) {
        let m = p.to_row_major();
        let q = Pose::from_xyz_quat(&p.to_xyz_quat()).unwrap().to_row_major();
        let e = p.to_xyz_euler();
        let e = Pose::from_xyz_euler([e[0], e[1], e[2]], [e[3], e[4], e[5]]).to_row_major();
        prop_assert!(max_abs_diff(&m, &q) < 1e-12);
        prop_assert!(max_abs_diff(&m, &e) < 1e-9);
    }
}
