//! Compares the action library against NumPy/SciPy values written by `tools/actions/make_fixtures.py`
//! (fixtures/reference.json): chunks of all three components on a static and a moving head camera, rotations
//! near gimbal lock and half turns, episode ends, confidence masks; Euler angles; pooled and merged
//! statistics; normalization; resampling. Tolerance 1e-6 in f64; angles compared modulo 2π; quantiles
//! within one sketch bucket.

use std::f64::consts::PI;

use bridgevla_actions::*;
use serde_json::Value;

const TOL: f64 = 1e-6;

fn fixture() -> Value {
    let text = include_str!("fixtures/reference.json");
    serde_json::from_str(text).expect("fixture parses")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn rows(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().flat_map(floats).collect()
}

fn poses(v: &Value) -> Vec<Pose> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|m| Pose::from_row_major(&floats(m)).expect("valid pose"))
        .collect()
}

fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(2.0 * PI);
    d.min(2.0 * PI - d)
}

fn assert_close(what: &str, got: &[f64], want: &[f64], angle_cols: &[usize], dim: usize) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let err = if angle_cols.contains(&(i % dim)) {
            angle_diff(*g, *w)
        } else {
            (g - w).abs()
        };
        assert!(
            err <= TOL,
            "{what}[{i}] (row {}, col {}): got {g}, want {w}",
            i / dim,
            i % dim
        );
    }
}

fn track(ep: &Value) -> PoseTrack {
    let mut t = PoseTrack::new(poses(&ep["head"]), poses(&ep["left"]), poses(&ep["right"])).expect("track");
    let g: Vec<[f64; 2]> = ep["gripper"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| [g[0].as_f64().unwrap(), g[1].as_f64().unwrap()])
        .collect();
    t = t.with_gripper(g).expect("gripper");
    if let Some(valid) = ep["valid"].as_array() {
        t = t
            .with_valid(valid.iter().map(|v| v.as_bool().unwrap()).collect())
            .expect("valid");
    }
    t
}

#[test]
fn chunks_match_numpy() {
    let fx = fixture();
    let mut checked = 0;
    for ep in fx["episodes"].as_array().unwrap() {
        let name = ep["name"].as_str().unwrap();
        let track = track(ep);
        for c in ep["chunks"].as_array().unwrap() {
            let (t, k) = (
                c["t"].as_u64().unwrap() as usize,
                c["k"].as_u64().unwrap() as usize,
            );
            let chunk = extract_chunk(&track, t, k, ComponentSet::ALL).expect("chunk");
            let what = |comp: &str| format!("{name} t={t} {comp}");
            assert_close(
                &what("wrist3d"),
                chunk.wrist3d.as_ref().unwrap(),
                &rows(&c["wrist3d"]),
                &[],
                6,
            );
            assert_close(
                &what("eef6d"),
                chunk.eef6d.as_ref().unwrap(),
                &rows(&c["eef6d"]),
                &[3, 4, 5, 9, 10, 11],
                12,
            );
            assert_close(
                &what("gripper"),
                chunk.gripper.as_ref().unwrap(),
                &rows(&c["gripper"]),
                &[],
                2,
            );
            let want_pad: Vec<bool> = c["is_pad"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| b.as_bool().unwrap())
                .collect();
            assert_eq!(chunk.is_pad, want_pad, "{name} t={t} is_pad");
            assert_eq!(is_sample(&track, t, k).unwrap(), want_pad.iter().any(|p| !p));
            checked += 1;
        }
    }
    assert_eq!(checked, 12, "every fixture chunk was compared");
}

#[test]
fn euler_angles_match_scipy_and_round_trip() {
    let fx = fixture();
    for (i, e) in fx["euler"].as_array().unwrap().iter().enumerate() {
        let m = floats(&e["matrix"]);
        let mut m4 = [0.0; 16];
        for r in 0..3 {
            m4[r * 4..r * 4 + 3].copy_from_slice(&m[r * 3..r * 3 + 3]);
        }
        m4[15] = 1.0;
        let p = Pose::from_row_major(&m4).unwrap();
        let rpy = p.euler_xyz();
        assert_close(&format!("euler {i}"), &rpy, &floats(&e["rpy"]), &[0, 1, 2], 3);
        // Ranges of SPEC §2.
        assert!(rpy[0] > -PI && rpy[0] <= PI && rpy[2] > -PI && rpy[2] <= PI);
        assert!(rpy[1].abs() <= PI / 2.0);
        let back = Pose::from_xyz_euler([0.0; 3], rpy).to_row_major();
        assert_close(&format!("euler {i} round trip"), &back, &m4, &[], 16);
    }
}

#[test]
fn pooled_chunk_statistics_match_numpy() {
    let fx = fixture();
    let ep = &fx["episodes"][0];
    let track = track(ep);
    let mut acc = StatsAccumulator::default();
    for c in ep["chunks"].as_array().unwrap() {
        let (t, k) = (
            c["t"].as_u64().unwrap() as usize,
            c["k"].as_u64().unwrap() as usize,
        );
        acc.push_chunk(&extract_chunk(&track, t, k, ComponentSet::single(Component::Wrist3d)).unwrap())
            .unwrap();
    }
    let got = acc.finish();
    let want = &fx["stats"]["chunk_wrist3d"];
    let s = got.get(Component::Wrist3d).unwrap();
    assert_close("mean", &s.mean, &floats(&want["mean"]), &[], 6);
    assert_close("std", &s.std, &floats(&want["std"]), &[], 6);
    assert_quantiles(&s.q01, &floats(&want["q01"]));
    assert_quantiles(&s.q99, &floats(&want["q99"]));
}

/// Within one bucket of the sketch, relative to the value, or 1e-9 absolute near zero.
fn assert_quantiles(got: &[f64], want: &[f64]) {
    for (g, w) in got.iter().zip(want) {
        let tol = 2.0 * RELATIVE_ACCURACY * w.abs() * 1.0001 + 1e-9;
        assert!((g - w).abs() <= tol, "quantile: got {g}, want {w} (±{tol})");
    }
}

/// Three workers' accumulators merged equal NumPy on the concatenated values.
#[test]
fn merged_worker_statistics_match_numpy() {
    let fx = fixture();
    let want = &fx["stats"]["workers_stats"];
    // Only the first three dimensions carry data; gripper-shaped padding keeps the component API honest.
    let mut merged = StatsAccumulator::default();
    for w in fx["stats"]["workers"].as_array().unwrap() {
        let mut acc = StatsAccumulator::default();
        for row in w.as_array().unwrap() {
            let mut step = floats(row);
            step.extend([0.0; 3]);
            acc.push_step(Component::Wrist3d, &step).unwrap();
        }
        merged.merge(&acc);
    }
    let s = merged.finish();
    let s = s.get(Component::Wrist3d).unwrap();
    assert_close("mean", &s.mean[..3], &floats(&want["mean"]), &[], 3);
    assert_close("std", &s.std[..3], &floats(&want["std"]), &[], 3);
    assert_quantiles(&s.q01[..3], &floats(&want["q01"]));
    assert_quantiles(&s.q99[..3], &floats(&want["q99"]));
}

#[test]
fn normalization_matches_numpy() {
    let fx = fixture();
    let st = &fx["stats"]["workers_stats"];
    let pad3 = |v: Vec<f64>| v.into_iter().chain([0.0; 3]).collect::<Vec<_>>();
    let mut file = NormStatsFile::default();
    file.insert(
        Component::Wrist3d,
        NormStats {
            mean: pad3(floats(&st["mean"])),
            std: pad3(floats(&st["std"])),
            q01: pad3(floats(&st["q01"])),
            q99: pad3(floats(&st["q99"])),
            per_step: None,
        },
    );
    let x: Vec<f64> = fx["normalize"]["x"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| pad3(floats(r)))
        .collect();
    for (mode, key) in [(NormMode::Quantile, "quantile"), (NormMode::Zscore, "zscore")] {
        let n = Normalizer::new(file.clone(), mode);
        let mut y = x.clone();
        n.normalize(Component::Wrist3d, &mut y).unwrap();
        let want: Vec<f64> = fx["normalize"][key]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| pad3(floats(r)))
            .collect();
        // The zero dimensions have no spread and pass through (they are zero in `want` too).
        assert_close(key, &y, &want, &[], 6);
        n.unnormalize(Component::Wrist3d, &mut y).unwrap();
        assert_close(&format!("{key} inverse"), &y, &x, &[], 6);
    }
}

#[test]
fn resampling_matches_scipy_slerp() {
    let fx = fixture();
    let r = &fx["resample"];
    let src = poses(&r["poses"]);
    let n = src.len();
    let track = PoseTrack::new(src.clone(), src.clone(), src).unwrap();
    let out = resample(&track, &floats(&r["timestamps"]), r["hz"].as_f64().unwrap()).unwrap();
    let want = poses(&r["out"]);
    assert_eq!(out.track.len(), want.len());
    for (j, (g, w)) in out.track.left().iter().zip(&want).enumerate() {
        assert_close(
            &format!("resampled pose {j}"),
            &g.to_row_major(),
            &w.to_row_major(),
            &[],
            16,
        );
    }
    let sf: Vec<usize> = r["source_frame"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(out.source_frame, sf);
    assert!(out.source_frame.iter().all(|&f| f < n));
}
