//! The counter-based draws have the distributions SPEC §5 asks for, and depend only on their counters.

use bridgevla_actions::rng::{CounterRng, DrawKey, Stream};

#[test]
fn flow_time_is_the_shifted_beta() {
    // τ = 0.999·Beta(1.5, 1) + 0.001: mean 0.999·0.6 + 0.001, P(τ ≤ 0.5) = ((0.5 − 0.001)/0.999)^1.5.
    let n = 200_000;
    let taus: Vec<f64> = (0..n)
        .map(|i| {
            DrawKey {
                seed: 1,
                step: 0,
                sample: i,
                repeat: 0,
            }
            .stream(Stream::Time)
            .flow_time() as f64
        })
        .collect();
    let mean = taus.iter().sum::<f64>() / n as f64;
    assert!(
        (mean - 0.6004).abs() < 4.0 * 0.2 / (n as f64).sqrt(),
        "mean {mean}"
    );
    let below = taus.iter().filter(|&&t| t <= 0.5).count() as f64 / n as f64;
    let want = ((0.5f64 - 0.001) / 0.999).powf(1.5);
    assert!(
        (below - want).abs() < 4.0 * (want * (1.0 - want) / n as f64).sqrt(),
        "{below} vs {want}"
    );
    assert!(taus.iter().all(|&t| (0.001..=1.0).contains(&t)));
}

#[test]
fn normals_are_standard() {
    let x = CounterRng::from_seed(3).normals(200_001);
    assert_eq!(x.len(), 200_001);
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    assert!(mean.abs() < 4.0 / n.sqrt(), "{mean}");
    assert!((var - 1.0).abs() < 4.0 * (2.0 / n).sqrt(), "{var}");
}

#[test]
fn categorical_follows_weights() {
    let mut rng = CounterRng::from_seed(9);
    let w = [1.0, 0.0, 3.0];
    let mut counts = [0usize; 3];
    let n = 100_000;
    for _ in 0..n {
        counts[rng.categorical(&w)] += 1;
    }
    assert_eq!(counts[1], 0);
    let p = counts[2] as f64 / n as f64;
    assert!((p - 0.75).abs() < 4.0 * (0.75f64 * 0.25 / n as f64).sqrt(), "{p}");
}

#[test]
fn streams_and_counters_are_independent() {
    let k = DrawKey {
        seed: 5,
        step: 10,
        sample: 3,
        repeat: 0,
    };
    let base = k.stream(Stream::Noise).next_u64();
    for other in [
        DrawKey { seed: 6, ..k },
        DrawKey { step: 11, ..k },
        DrawKey { sample: 4, ..k },
        DrawKey { repeat: 1, ..k },
    ] {
        assert_ne!(other.stream(Stream::Noise).next_u64(), base);
    }
    assert_ne!(k.stream(Stream::Time).next_u64(), base);
    assert_eq!(k.stream(Stream::Noise).next_u64(), base);
}
