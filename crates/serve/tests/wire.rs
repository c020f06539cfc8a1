//! The wire format: round trips of arrays of every dtype and shape, and the execution helpers.

use bridgevla_actions::Pose;
use bridgevla_serve::wire::{DType, NdArray, decode, encode};
use bridgevla_serve::{TemporalEnsemble, reexpress_remainder};
use proptest::prelude::*;
use rmpv::Value;

proptest! {
    #[test]
    fn arrays_round_trip(shape in prop::collection::vec(0usize..5, 0..4), dtype in 0usize..6, seed in any::<u64>()) {
        let dtype = [DType::U8, DType::Bool, DType::I32, DType::I64, DType::F32, DType::F64][dtype];
        let n: usize = shape.iter().product::<usize>() * dtype.size();
        let data: Vec<u8> = (0..n).map(|i| (seed.wrapping_mul(i as u64 + 1) >> 7) as u8).collect();
        let a = NdArray { dtype, shape: shape.clone(), data };
        let bytes = encode(&Value::Map(vec![("x".into(), a.to_value())])).unwrap();
        let back = decode(&bytes).unwrap();
        let got = NdArray::from_value(bridgevla_serve::wire::get(&back, "x").unwrap(), "x").unwrap();
        prop_assert_eq!(got, a);
    }

    /// Garbage never panics the decoder or the request parser.
    #[test]
    fn garbage_is_an_error_not_a_panic(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
        if let Ok(v) = decode(&bytes) {
            let _ = bridgevla_serve::Observation::from_request(&v);
        }
    }
}

#[test]
fn remainder_reexpressed_in_the_new_frame_reaches_the_same_absolute_targets() {
    let old = [
        Pose::from_xyz_euler([0.3, 0.1, 0.8], [0.1, 0.2, 0.3]),
        Pose::from_xyz_euler([-0.3, 0.1, 0.8], [0.0, -0.5, 1.0]),
    ];
    let new = [
        Pose::from_xyz_euler([0.32, 0.12, 0.79], [0.15, 0.2, 0.25]),
        Pose::from_xyz_euler([-0.28, 0.1, 0.82], [0.0, -0.4, 1.1]),
    ];
    let rows: Vec<f32> = (0..3)
        .flat_map(|j| {
            let mut r = vec![
                0.01 * j as f32,
                0.02,
                -0.01,
                0.05,
                -0.02 * j as f32,
                0.1,
                0.0,
                0.03,
                0.01,
                -0.1,
                0.2,
                0.0,
            ];
            r.extend([1.0, 0.0]);
            r
        })
        .collect();
    let re = reexpress_remainder(&rows, [&old[0], &old[1]], [&new[0], &new[1]]).unwrap();
    let to_f64 = |v: &[f32]| {
        v.chunks_exact(14)
            .flat_map(|r| r[..12].iter().map(|&x| x as f64))
            .collect::<Vec<_>>()
    };
    let a = bridgevla_actions::execute_eef6d([&old[0], &old[1]], &to_f64(&rows)).unwrap();
    let b = bridgevla_actions::execute_eef6d([&new[0], &new[1]], &to_f64(&re)).unwrap();
    for (x, y) in a.iter().zip(&b) {
        for s in 0..2 {
            let (p, q) = (x[s].to_row_major(), y[s].to_row_major());
            assert!(
                p.iter().zip(&q).all(|(u, v)| (u - v).abs() < 1e-5),
                "{p:?} vs {q:?}"
            );
        }
    }
    assert_eq!(re[12..14], [1.0, 0.0]);
    assert!(reexpress_remainder(&rows[..13], [&old[0], &old[1]], [&new[0], &new[1]]).is_err());
}

#[test]
fn ensemble_averages_rotations_as_rotations() {
    // Two predictions of a yaw of ±170°: averaging Euler angles would give 0°, the poses' mean is 180°.
    let yaw = |y: f64| {
        [
            Pose::from_xyz_euler([0.0; 3], [0.0, 0.0, y.to_radians()]),
            Pose::identity(),
        ]
    };
    let mut ens = TemporalEnsemble::new(0.0);
    ens.add_chunk(0, &[yaw(170.0)], &[[0.0, 0.0]]);
    ens.add_chunk(0, &[yaw(-170.0)], &[[0.0, 0.0]]);
    let (poses, _) = ens.take(0).unwrap();
    let got = poses[0].euler_xyz()[2].to_degrees().abs();
    assert!((got - 180.0).abs() < 1e-9, "{got}");
    assert!(ens.take(0).is_none(), "a taken step is forgotten");
}
