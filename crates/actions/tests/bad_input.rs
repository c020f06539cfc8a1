//! Bad input gives a typed error that names what is wrong, never a panic.

use bridgevla_actions::*;

fn ident(n: usize) -> Vec<Pose> {
    vec![Pose::identity(); n]
}

#[test]
fn non_orthonormal_rotations_are_rejected_and_near_ones_repaired() {
    let mut m = Pose::identity().to_row_major();
    m[0] = 1.1; // stretched x axis: 0.21 from orthonormal
    let err = Pose::from_row_major(&m).unwrap_err();
    assert!(matches!(err, PoseError::NotOrthonormal { deviation, .. } if deviation > 0.2));
    let named = err.at("observation.pose.left_wrist", 7);
    assert!(
        named.to_string().contains("observation.pose.left_wrist") && named.to_string().contains("frame 7")
    );

    // A reflection is orthogonal but not a rotation.
    let mut refl = Pose::identity().to_row_major();
    refl[10] = -1.0;
    assert!(matches!(Pose::from_row_major(&refl), Err(PoseError::NotOrthonormal { det, .. }) if det < 0.0));

    // Within 1e-3: accepted, and projected onto an exact rotation.
    let mut near = Pose::from_xyz_euler([0.1, 0.2, 0.3], [0.3, -0.4, 2.0]).to_row_major();
    near[1] += 4e-4;
    let p = Pose::from_row_major(&near).unwrap();
    let r = p.to_matrix4().fixed_view::<3, 3>(0, 0).into_owned();
    assert!((r.transpose() * r - nalgebra::Matrix3::identity()).abs().max() < 1e-12);
}

#[test]
fn non_finite_poses_are_rejected() {
    let mut m = Pose::identity().to_row_major();
    m[3] = f64::NAN;
    assert_eq!(Pose::from_row_major(&m), Err(PoseError::NonFinite));
    assert_eq!(
        Pose::from_xyz_quat(&[0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0, 1.0]),
        Err(PoseError::NonFinite)
    );
    let e = PoseError::NonFinite.at("observation.pose.head_camera", 3);
    assert_eq!(
        e,
        ActionError::NonFinite {
            field: "observation.pose.head_camera".into(),
            frame: 3
        }
    );
}

#[test]
fn bad_quaternions_and_shapes_are_rejected() {
    assert!(matches!(
        Pose::from_xyz_quat(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5]),
        Err(PoseError::NotUnitQuaternion { norm }) if (norm - 0.5).abs() < 1e-12
    ));
    assert_eq!(
        Pose::from_xyz_quat(&[0.0; 6]),
        Err(PoseError::WrongLength { expected: 7, got: 6 })
    );
    assert_eq!(
        Pose::from_row_major(&[0.0; 12]),
        Err(PoseError::WrongLength {
            expected: 16,
            got: 12
        })
    );
    let mut m = Pose::identity().to_row_major();
    m[12] = 0.5;
    assert!(matches!(
        Pose::from_row_major(&m),
        Err(PoseError::NotRigid { .. })
    ));
}

#[test]
fn horizon_zero_empty_episodes_and_ranges_are_errors() {
    let track = PoseTrack::new(ident(3), ident(3), ident(3)).unwrap();
    assert_eq!(
        extract_chunk(&track, 0, 0, ComponentSet::ALL.without(Component::Gripper)),
        Err(ActionError::ZeroHorizon)
    );
    assert_eq!(
        wrist3d_chunk(&track, 3, 2),
        Err(ActionError::FrameOutOfRange { frame: 3, len: 3 })
    );
    assert_eq!(
        PoseTrack::new(vec![], vec![], vec![]),
        Err(ActionError::EmptyEpisode)
    );
    let err = PoseTrack::new(ident(3), ident(2), ident(3)).unwrap_err();
    assert!(err.to_string().contains("left_wrist"), "{err}");
    let err = extract_chunk(&track, 0, 2, ComponentSet::ALL).unwrap_err();
    assert!(err.to_string().contains("gripper"), "{err}");
    let err = track
        .clone()
        .with_gripper(vec![[0.0, 1.0], [f64::NAN, 0.0], [0.0, 0.0]])
        .unwrap_err();
    assert_eq!(
        err,
        ActionError::NonFinite {
            field: "gripper".into(),
            frame: 1
        }
    );
}

#[test]
fn execution_rejects_malformed_chunks() {
    let p = Pose::identity();
    assert!(matches!(
        execute_eef6d([&p, &p], &[0.0; 13]),
        Err(ActionError::ShapeMismatch { .. })
    ));
    assert!(matches!(
        execute_eef6d([&p, &p], &[]),
        Err(ActionError::ShapeMismatch { .. })
    ));
    let mut c = [0.0; 24];
    c[15] = f64::NAN;
    assert_eq!(
        execute_eef6d([&p, &p], &c),
        Err(ActionError::NonFinite {
            field: "eef6d chunk".into(),
            frame: 1
        })
    );
}

#[test]
fn resampling_rejects_bad_timestamps_and_half_turns() {
    let track = PoseTrack::new(ident(3), ident(3), ident(3)).unwrap();
    assert!(
        matches!(resample(&track, &[0.0, 0.1, 0.1], 15.0), Err(ActionError::Resample(m)) if m.contains("frame 1"))
    );
    assert!(matches!(
        resample(&track, &[0.0, 0.1], 15.0),
        Err(ActionError::ShapeMismatch { .. })
    ));
    assert!(matches!(
        resample(&track, &[0.0, 0.1, 0.2], 0.0),
        Err(ActionError::Resample(_))
    ));
    // A half turn between frames has two shortest paths; either is a rotation by half the angle at α = ½.
    let flip = Pose::from_xyz_euler([0.0; 3], [std::f64::consts::PI, 0.0, 0.0]);
    let turned = PoseTrack::new(ident(2), vec![Pose::identity(), flip], ident(2)).unwrap();
    let r = resample(&turned, &[0.0, 1.0], 2.0).unwrap();
    assert!((r.track.left()[1].rotation().angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
}

#[test]
fn statistics_files_are_validated() {
    let err = NormStatsFile::from_json(
        "{\"norm_stats\": {\"gripper\": {\"mean\": [0], \"std\": [1], \"q01\": [0], \"q99\": [1]}}}",
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("gripper") && err.to_string().contains("expected 2"),
        "{err}"
    );
    assert!(NormStatsFile::from_json("{\"norm_stats\": ").is_err());
    let err = NormStatsFile::load(std::path::Path::new("/nonexistent/norm_stats.json")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/norm_stats.json"), "{err}");
    let mut acc = StatsAccumulator::default();
    assert!(acc.push_step(Component::Wrist3d, &[0.0; 5]).is_err());
    assert!(acc.push_step(Component::Wrist3d, &[f64::NAN; 6]).is_err());
    let n = Normalizer::new(NormStatsFile::default(), NormMode::Quantile);
    assert!(n.normalize(Component::Eef6d, &mut [0.0; 13]).is_err());
}

#[test]
fn stats_file_round_trips_and_switched_off_components_pass_through() {
    let mut acc = StatsAccumulator::default();
    for i in 0..100 {
        acc.push_step(Component::Wrist3d, &[i as f64, 0.0, 1.0, -(i as f64), 2.0, 3.0])
            .unwrap();
    }
    let file = acc.finish();
    let dir = std::env::temp_dir().join(format!("bridgevla-actions-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("norm_stats.json");
    file.save(&path).unwrap();
    let back = NormStatsFile::load(&path).unwrap();
    assert_eq!(back, file);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"norm_stats\"") && text.contains("\"wrist3d\"") && text.contains("\"q99\""));
    std::fs::remove_dir_all(&dir).unwrap();

    // eef6d has no statistics: it passes through unchanged.
    let n = Normalizer::new(back, NormMode::Quantile);
    let mut x: Vec<f64> = (0..12).map(|i| i as f64 * 0.7).collect();
    let orig = x.clone();
    n.normalize(Component::Eef6d, &mut x).unwrap();
    assert_eq!(x, orig);
}
