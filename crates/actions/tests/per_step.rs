//! Per-step normalization (SPEC §3): statistics per horizon step, the normalizer mapping step i by step i's
//! set, and the file recording which set a checkpoint uses.

use bridgevla_actions::{
    ActionChunk, Component, NormMode, NormStatsFile, Normalization, Normalizer, StatsAccumulator,
};

/// Chunks whose step i of wrist3d dimension 0 grows like i (cumulative motion), the other dims constant,
/// the last step padded in every other chunk.
fn chunks(k: usize, n: usize) -> Vec<ActionChunk> {
    (0..n)
        .map(|j| {
            let mut w = Vec::new();
            for i in 0..k {
                let x = (i + 1) as f64 * (0.01 + 0.001 * (j % 7) as f64);
                w.extend_from_slice(&[x, -x, 0.5, 0.0, 0.0, 1.0]);
            }
            ActionChunk {
                horizon: k,
                wrist3d: Some(w),
                eef6d: None,
                gripper: None,
                is_pad: (0..k).map(|i| i + 1 == k && j % 2 == 1).collect(),
            }
        })
        .collect()
}

fn stats(k: usize, n: usize) -> NormStatsFile {
    let mut acc = StatsAccumulator::default();
    for c in chunks(k, n) {
        acc.push_chunk(&c).unwrap();
    }
    acc.finish()
}

#[test]
fn per_step_statistics_are_those_of_each_step_alone() {
    let (k, n) = (4, 40);
    let file = stats(k, n);
    let w = file.get(Component::Wrist3d).unwrap();
    let steps = w.per_step.as_ref().expect("per-step statistics");
    assert_eq!(steps.horizon(), k);
    for i in 0..k {
        // The valid values of step i, dimension 0, computed directly.
        let vals: Vec<f64> = chunks(k, n)
            .iter()
            .filter(|c| !c.is_pad[i])
            .map(|c| c.wrist3d.as_ref().unwrap()[i * 6])
            .collect();
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        assert!((steps.mean[i][0] - mean).abs() < 1e-12, "step {i}");
        let (lo, hi) = vals
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        // Quantiles lie inside the step's own range (tests tolerate one histogram bin elsewhere).
        assert!(
            steps.q01[i][0] >= lo - 1e-3 && steps.q99[i][0] <= hi + 1e-3,
            "step {i}"
        );
        assert_eq!(steps.mean[i][2], 0.5);
    }
    // Later steps move further: their ranges are wider than the first step's.
    assert!(steps.q99[k - 1][0] - steps.q01[k - 1][0] > 2.0 * (steps.q99[0][0] - steps.q01[0][0]));
    // The pooled set spans every step.
    assert!(w.q99[0] >= steps.q99[k - 2][0] - 1e-3 && w.q01[0] <= steps.q01[0][0] + 1e-3);
}

#[test]
fn merged_accumulators_give_the_same_per_step_statistics() {
    let (k, n) = (3, 30);
    let all = chunks(k, n);
    let mut a = StatsAccumulator::default();
    let mut b = StatsAccumulator::default();
    for (j, c) in all.iter().enumerate() {
        if j < 11 { &mut a } else { &mut b }.push_chunk(c).unwrap();
    }
    a.merge(&b);
    let merged = a.finish();
    let direct = stats(k, n);
    let (m, d) = (
        merged.get(Component::Wrist3d).unwrap().per_step.clone().unwrap(),
        direct.get(Component::Wrist3d).unwrap().per_step.clone().unwrap(),
    );
    for i in 0..k {
        for dim in 0..6 {
            assert!((m.mean[i][dim] - d.mean[i][dim]).abs() < 1e-12);
            assert!((m.std[i][dim] - d.std[i][dim]).abs() < 1e-9);
        }
    }
}

#[test]
fn per_step_normalizer_maps_each_step_by_its_own_quantiles() {
    let k = 4;
    let file = stats(k, 40).with_normalization(Normalization::PerStep).unwrap();
    let steps = file.get(Component::Wrist3d).unwrap().per_step.clone().unwrap();
    let n = Normalizer::new(file.clone(), NormMode::Quantile);
    // Step i at its own q01 maps to −1 and at its own q99 to +1 (up to the 1e-6 in the denominator).
    let mut lo: Vec<f64> = (0..k).flat_map(|i| steps.q01[i].clone()).collect();
    let mut hi: Vec<f64> = (0..k).flat_map(|i| steps.q99[i].clone()).collect();
    n.normalize(Component::Wrist3d, &mut lo).unwrap();
    n.normalize(Component::Wrist3d, &mut hi).unwrap();
    for i in 0..k {
        assert!((lo[i * 6] + 1.0).abs() < 1e-3, "step {i}: {}", lo[i * 6]);
        assert!((hi[i * 6] - 1.0).abs() < 1e-3, "step {i}: {}", hi[i * 6]);
        // A constant dimension normalizes to 0 ...
        assert_eq!(lo[i * 6 + 2], 0.0);
    }
    // The pooled normalizer gives the first step a much smaller share of the range.
    let pooled = Normalizer::new(
        file.clone().with_normalization(Normalization::Pooled).unwrap(),
        NormMode::Quantile,
    );
    let mut p_lo: Vec<f64> = (0..k).flat_map(|i| steps.q01[i].clone()).collect();
    let mut p_hi: Vec<f64> = (0..k).flat_map(|i| steps.q99[i].clone()).collect();
    pooled.normalize(Component::Wrist3d, &mut p_lo).unwrap();
    pooled.normalize(Component::Wrist3d, &mut p_hi).unwrap();
    assert!(p_hi[0] - p_lo[0] < 0.5 * (hi[0] - lo[0]));
    // ... and comes back as its constant, whatever the model predicts there.
    let mut y = vec![0.3; k * 6];
    n.unnormalize(Component::Wrist3d, &mut y).unwrap();
    for i in 0..k {
        assert!(
            (y[i * 6 + 2] - 0.5).abs() < 1e-3 && (y[i * 6 + 5] - 1.0).abs() < 2e-3,
            "step {i}: {:?}",
            &y[i * 6..i * 6 + 6]
        );
    }
    // Round trip (the constant dimensions hold their constants).
    let x: Vec<f64> = (0..k * 6)
        .map(|i| match i % 6 {
            0 | 1 => 0.01 * i as f64 - 0.1,
            _ => y[i],
        })
        .collect();
    let mut y = x.clone();
    n.normalize(Component::Wrist3d, &mut y).unwrap();
    n.unnormalize(Component::Wrist3d, &mut y).unwrap();
    assert!(x.iter().zip(&y).all(|(a, b)| (a - b).abs() < 1e-9));
    // The gripper still maps {0, 1} to {−1, 1}.
    let mut g = vec![0.0, 1.0, 1.0, 0.0];
    n.normalize(Component::Gripper, &mut g).unwrap();
    assert_eq!(g, vec![-1.0, 1.0, 1.0, -1.0]);
}

#[test]
fn the_file_records_its_normalization_and_rejects_what_does_not_fit() {
    let file = stats(4, 20).with_normalization(Normalization::PerStep).unwrap();
    let text = file.to_json();
    assert!(text.contains("\"normalization\": \"per_step\"") && text.contains("\"per_step\""));
    assert_eq!(NormStatsFile::from_json(&text).unwrap(), file);
    // Pooled files stay in openpi's layout: no normalization key.
    let pooled = file.clone().with_normalization(Normalization::Pooled).unwrap();
    assert!(!pooled.to_json().contains("\"normalization\""));

    // A longer chunk than the statistics cover cannot be normalized per step ...
    let n = Normalizer::new(file.clone(), NormMode::Quantile);
    let err = n.normalize(Component::Wrist3d, &mut [0.0; 6 * 5]).unwrap_err();
    assert!(err.to_string().contains("4 steps"), "{err}");
    // ... a shorter one (a real-time-chunking remainder) maps as the first steps of a chunk.
    let full: Vec<f64> = (0..4 * 6).map(|i| 0.013 * i as f64 - 0.1).collect();
    let (mut whole, mut head) = (full.clone(), full[..2 * 6].to_vec());
    n.normalize(Component::Wrist3d, &mut whole).unwrap();
    n.normalize(Component::Wrist3d, &mut head).unwrap();
    assert_eq!(head, whole[..2 * 6]);

    // Per-step normalization without per-step statistics names the component.
    let mut bare = file.clone();
    for s in bare.norm_stats.values_mut() {
        s.per_step = None;
    }
    let err = bare.with_normalization(Normalization::PerStep).unwrap_err();
    assert!(err.to_string().contains("wrist3d"), "{err}");
    // A ragged per-step row is named.
    let mut ragged = file;
    ragged
        .norm_stats
        .get_mut("wrist3d")
        .unwrap()
        .per_step
        .as_mut()
        .unwrap()
        .q99[2]
        .pop();
    let err = NormStatsFile::from_json(&ragged.to_json()).unwrap_err();
    assert!(err.to_string().contains("wrist3d.per_step[2]"), "{err}");
    assert!("per_step".parse::<Normalization>().is_ok() && "per-step".parse::<Normalization>().is_err());
}

#[test]
fn per_step_statistics_hold_a_dimension_that_only_jitters_at_its_constant() {
    // Dimension 1 jitters by a few µ (an idle arm's roll in simulation), dimension 2 moves by a few mm:
    // the first is held, the second still spans [−1, 1].
    let k = 3;
    let chunks: Vec<ActionChunk> = (0..60)
        .map(|j| {
            let jitter = 1e-5 * ((j % 5) as f64 - 2.0) / 2.0;
            let small = 2e-3 * (j % 9) as f64 / 8.0;
            ActionChunk {
                horizon: k,
                wrist3d: Some(
                    (0..k)
                        .flat_map(|i| [0.01 * (i + j % 4) as f64, jitter, small, 0.0, 0.0, 0.0])
                        .collect(),
                ),
                eef6d: None,
                gripper: None,
                is_pad: vec![false; k],
            }
        })
        .collect();
    let mut acc = StatsAccumulator::default();
    for c in &chunks {
        acc.push_chunk(c).unwrap();
    }
    let file = acc.finish().with_normalization(Normalization::PerStep).unwrap();
    let steps = file.get(Component::Wrist3d).unwrap().per_step.clone().unwrap();
    for i in 0..k {
        let span = steps.q99[i][1] - steps.q01[i][1];
        assert!(
            span > 1e-6 && span < bridgevla_actions::HOLD_SPAN,
            "step {i}: span {span}"
        );
    }
    let n = Normalizer::new(file, NormMode::Quantile);
    // A 5 mrad correction of the jittering dimension (a takeover's label) normalizes to 0, not to ±1,000.
    let mut x: Vec<f64> = (0..k)
        .flat_map(|i| [0.01 * i as f64, 5e-3, 2e-3, 0.0, 0.0, 0.0])
        .collect();
    n.normalize(Component::Wrist3d, &mut x).unwrap();
    for i in 0..k {
        assert_eq!(x[i * 6 + 1], 0.0, "step {i}");
        assert!((x[i * 6 + 2] - 1.0).abs() < 0.05, "step {i}: {}", x[i * 6 + 2]);
    }
    // Whatever the model says there, the jittering dimension comes back as its constant.
    let mut y = vec![0.7; k * 6];
    n.unnormalize(Component::Wrist3d, &mut y).unwrap();
    for i in 0..k {
        assert!(y[i * 6 + 1].abs() < 1e-5, "step {i}: {}", y[i * 6 + 1]);
        assert!(
            y[i * 6 + 2] > 1e-3 && y[i * 6 + 2] < 2.1e-3,
            "step {i}: {}",
            y[i * 6 + 2]
        );
    }
}
