//! Real-time chunking as inpainting inside the sampler (SPEC §9) on the tiny policy: pinned steps come back
//! as the previous actions, the sampler does what the module's formula says step by step, no remainder
//! means the plain sampler bit for bit (alone and next to an inpainted request in the same batch), the free
//! steps depend on the remainder, and malformed remainders are refused naming the key.

use bridgevla_actions::{Component, ComponentSet, NormMode, NormStats, NormStatsFile, Normalizer};
use bridgevla_model::policy::{
    BridgePolicy, ChunkRequest, Inpaint, InpaintMask, PolicyBundle, PredictedChunk, PrevChunk,
    inpaint_weights,
};
use candle_core::{Device, Tensor};

fn tiny() -> BridgePolicy {
    PolicyBundle::init("tiny", None, &Device::Cpu).unwrap().policy
}

fn view(seed: u8) -> Vec<u8> {
    (0..56 * 56 * 3)
        .map(|i| ((i * 7 + seed as usize * 31) % 251) as u8)
        .collect()
}

/// Statistics that make normalization a real affine map (so a missed normalize or unnormalize shows).
fn normalizer() -> Normalizer {
    let mut stats = NormStatsFile::default();
    stats.insert(
        Component::Eef6d,
        NormStats {
            mean: vec![0.0; 12],
            std: vec![1.0; 12],
            q01: (0..12).map(|d| -0.05 - 0.01 * d as f64).collect(),
            q99: (0..12).map(|d| 0.07 + 0.02 * d as f64).collect(),
            per_step: None,
        },
    );
    Normalizer::new(stats, NormMode::Quantile)
}

/// A remainder of `m` rows: eef6d in the statistics' range, gripper 0/1 as in a reply's `actions`.
fn remainder(m: usize, phase: f64) -> (Vec<f64>, Vec<f64>) {
    let eef = (0..m * 12)
        .map(|i| 0.04 * (i as f64 * 0.7 + phase).sin())
        .collect();
    let grip = (0..m * 2).map(|i| ((i + phase as usize) % 2) as f64).collect();
    (eef, grip)
}

fn hard<'a>(eef6d: &'a [f64], gripper: &'a [f64], delay: usize) -> PrevChunk<'a> {
    PrevChunk {
        eef6d,
        gripper,
        delay,
        mask: InpaintMask::Hard,
    }
}

fn predict(
    policy: &BridgePolicy,
    views: &[Vec<u8>],
    prev: &[Option<PrevChunk<'_>>],
    seed: u64,
) -> Vec<PredictedChunk> {
    let blank = vec![0u8; 56 * 56 * 3];
    let reqs: Vec<ChunkRequest<'_>> = views
        .iter()
        .map(|v| ChunkRequest {
            views: [v, &blank, &blank],
            prompt: "put the cup into the bowl",
            state: None,
        })
        .collect();
    policy
        .predict_with(&reqs, prev, &normalizer(), seed, false)
        .unwrap()
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn pinned_steps_return_the_previous_actions() {
    let policy = tiny();
    let k = policy.cfg.horizon;
    assert_eq!(k, 4);
    let (eef, grip) = remainder(3, 0.3);
    let prev = PrevChunk {
        eef6d: &eef,
        gripper: &grip,
        delay: 2,
        mask: InpaintMask::Hard,
    };
    let free = predict(&policy, &[view(1)], &[None], 5);
    let got = predict(&policy, &[view(1)], &[Some(prev)], 5);
    let (g, f) = (&got[0], &free[0]);
    // Rows 0 and 1 are the remainder after normalize → f32 → unnormalize.
    assert!(
        max_diff(&g.eef6d[..24], &eef[..24]) < 1e-5,
        "{:?}",
        &g.eef6d[..24]
    );
    assert!(
        max_diff(&g.gripper[..4], &grip[..4]) < 1e-5,
        "{:?}",
        &g.gripper[..4]
    );
    // Row 2 is in the remainder but past the delay: the hard mask leaves it to the model.
    assert!(max_diff(&g.eef6d[24..36], &eef[24..36]) > 1e-3);
    // And nothing free is what the unconstrained draw gave: it attends to the pinned rows.
    assert!(max_diff(&g.eef6d[24..], &f.eef6d[24..]) > 1e-6);
    assert!(max_diff(&f.eef6d[..24], &eef[..24]) > 1e-3);

    // The soft mask pins the same rows and pulls row 2 elsewhere than the hard mask leaves it.
    let soft = PrevChunk {
        mask: InpaintMask::Soft,
        ..prev
    };
    let s = predict(&policy, &[view(1)], &[Some(soft)], 5);
    assert!(max_diff(&s[0].eef6d[..24], &eef[..24]) < 1e-5);
    assert!(max_diff(&s[0].eef6d[24..36], &g.eef6d[24..36]) > 1e-6);
}

#[test]
fn without_a_remainder_predict_with_is_the_plain_sampler_bit_for_bit() {
    let policy = tiny();
    let views = [view(2), view(3)];
    let blank = vec![0u8; 56 * 56 * 3];
    let reqs: Vec<ChunkRequest<'_>> = views
        .iter()
        .map(|v| ChunkRequest {
            views: [v, &blank, &blank],
            prompt: "put the cup into the bowl",
            state: None,
        })
        .collect();
    let n = normalizer();
    let plain = policy.predict(&reqs, &n, 11, true).unwrap();
    let none = policy.predict_with(&reqs, &[None, None], &n, 11, true).unwrap();
    let empty = policy.predict_with(&reqs, &[], &n, 11, true).unwrap();
    let bits = |c: &[PredictedChunk]| -> Vec<u64> {
        c.iter()
            .flat_map(|p| p.eef6d.iter().chain(&p.gripper).chain(p.wrist3d.iter().flatten()))
            .map(|v| v.to_bits())
            .collect()
    };
    assert_eq!(bits(&plain), bits(&none));
    assert_eq!(bits(&plain), bits(&empty));
    // A neighbour with a remainder in the same batch changes nothing for a request without one, and the
    // wrist3d draw is never inpainted.
    let (eef, grip) = remainder(4, 1.0);
    let prev = PrevChunk {
        eef6d: &eef,
        gripper: &grip,
        delay: 3,
        mask: InpaintMask::Soft,
    };
    let mixed = policy
        .predict_with(&reqs, &[Some(prev), None], &n, 11, true)
        .unwrap();
    assert_eq!(bits(&plain[1..]), bits(&mixed[1..]));
    assert_eq!(plain[0].wrist3d, mixed[0].wrist3d);
    assert_ne!(plain[0].eef6d, mixed[0].eef6d);
}

#[test]
fn the_free_steps_depend_on_the_remainder() {
    let policy = tiny();
    let (a_eef, a_grip) = remainder(2, 0.0);
    let (b_eef, b_grip) = remainder(2, 2.0);
    let a = predict(&policy, &[view(4)], &[Some(hard(&a_eef, &a_grip, 2))], 9);
    let b = predict(&policy, &[view(4)], &[Some(hard(&b_eef, &b_grip, 2))], 9);
    assert!(max_diff(&a[0].eef6d[..24], &a_eef) < 1e-5);
    assert!(max_diff(&b[0].eef6d[..24], &b_eef) < 1e-5);
    // Same observation, same noise: rows 2–3 differ only because the pinned rows differ.
    assert!(
        max_diff(&a[0].eef6d[24..], &b[0].eef6d[24..]) > 1e-6,
        "the free steps ignore the remainder"
    );
}

/// The sampler against a step-by-step reference of the module's formula, written with the expert's
/// velocity directly: at each τ of the grid and at τ = 0, `x ← (1 − w)·x + w·(τ·ε + (1 − τ)·a)`.
#[test]
fn inpainted_sampling_matches_a_step_by_step_reference() {
    let policy = tiny();
    let dev = Device::Cpu;
    let k = policy.cfg.horizon;
    let blank = vec![0u8; 56 * 56 * 3];
    let v1 = view(6);
    let prefix = policy.prefix(&[&v1, &blank, &blank], "open the drawer").unwrap();
    let ctx = policy.context(&[prefix]).unwrap();
    let noise: [Tensor; 3] = [6, 12, 2].map(|d| {
        Tensor::arange(0f32, (k * d) as f32, &dev)
            .unwrap()
            .affine(0.61, 0.2)
            .unwrap()
            .cos()
            .unwrap()
            .reshape((1, k, d))
            .unwrap()
    });
    let target: [Tensor; 3] = [6, 12, 2].map(|d| {
        Tensor::arange(0f32, (k * d) as f32, &dev)
            .unwrap()
            .affine(0.37, 1.0)
            .unwrap()
            .sin()
            .unwrap()
            .reshape((1, k, d))
            .unwrap()
    });
    let w: Vec<f32> = inpaint_weights(k, 3, 1, InpaintMask::Soft)
        .into_iter()
        .map(|w| w as f32)
        .collect();
    let weight = Tensor::from_vec(w.clone(), (1, k, 1), &dev).unwrap();
    let exec: ComponentSet = [Component::Eef6d, Component::Gripper].into_iter().collect();
    let inpaint = Inpaint {
        target: target.clone(),
        weight,
    };
    let got = policy.sample_inpainted(&ctx, &noise, exec, &inpaint).unwrap();

    // Reference on plain vectors: absent wrist3d is zeros throughout.
    let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let eps = [flat(&noise[1]), flat(&noise[2])];
    let tgt = [flat(&target[1]), flat(&target[2])];
    let dims = [12, 2];
    let mut x = [eps[0].clone(), eps[1].clone()];
    let pin = |x: &mut [Vec<f32>; 2], tau: f32| {
        for c in 0..2 {
            for (i, v) in x[c].iter_mut().enumerate() {
                let wj = w[i / dims[c]];
                *v = (1.0 - wj) * *v + wj * (tau * eps[c][i] + (1.0 - tau) * tgt[c][i]);
            }
        }
    };
    let steps = policy.cfg.num_steps;
    let dt = -1.0 / steps as f64;
    let zeros = Tensor::zeros((1, k, 6), candle_core::DType::F32, &dev).unwrap();
    for s in 0..steps {
        let tau = 1.0 + dt * s as f64;
        pin(&mut x, tau as f32);
        let xt = [
            zeros.clone(),
            Tensor::from_vec(x[0].clone(), (1, k, 12), &dev).unwrap(),
            Tensor::from_vec(x[1].clone(), (1, k, 2), &dev).unwrap(),
        ];
        let tau_t = Tensor::full(tau as f32, 1, &dev).unwrap();
        let v = policy.suffix.velocity(&ctx, &xt, &tau_t, &[exec]).unwrap();
        for c in 0..2 {
            for (xi, vi) in x[c].iter_mut().zip(flat(&v[c + 1])) {
                *xi += (dt as f32) * vi;
            }
        }
    }
    pin(&mut x, 0.0);
    for c in 0..2 {
        let g = flat(&got[c + 1]);
        let d = g
            .iter()
            .zip(&x[c])
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(d < 1e-5, "component {c}: {d}");
    }
    // Step 0 has w = 1: exactly the target.
    assert_eq!(flat(&got[1])[..12], tgt[0][..12]);
    assert_eq!(flat(&got[0]), vec![0.0; k * 6], "absent wrist3d stays zeros");
}

#[test]
fn malformed_remainders_are_refused_naming_the_key() {
    let policy = tiny();
    let blank = vec![0u8; 56 * 56 * 3];
    let reqs = [ChunkRequest {
        views: [&blank, &blank, &blank],
        prompt: "x",
        state: None,
    }];
    let n = normalizer();
    let (eef, grip) = remainder(5, 0.0);
    let mut nan = eef[..12].to_vec();
    nan[3] = f64::NAN;
    let cases: Vec<(PrevChunk<'_>, &str)> = vec![
        (
            PrevChunk {
                eef6d: &eef,
                gripper: &grip,
                delay: 1,
                mask: InpaintMask::Hard,
            },
            "1 to 4 rows",
        ),
        (
            PrevChunk {
                eef6d: &eef[..12],
                gripper: &grip[..2],
                delay: 2,
                mask: InpaintMask::Hard,
            },
            "delay",
        ),
        (
            PrevChunk {
                eef6d: &nan,
                gripper: &grip[..2],
                delay: 1,
                mask: InpaintMask::Hard,
            },
            "non-finite",
        ),
        (
            PrevChunk {
                eef6d: &eef[..24],
                gripper: &grip[..2],
                delay: 1,
                mask: InpaintMask::Hard,
            },
            "gripper",
        ),
        (
            PrevChunk {
                eef6d: &eef[..13],
                gripper: &grip[..2],
                delay: 1,
                mask: InpaintMask::Hard,
            },
            "m×12",
        ),
    ];
    for (p, needle) in cases {
        let err = policy
            .predict_with(&reqs, &[Some(p)], &n, 0, false)
            .expect_err("refused")
            .to_string();
        assert!(err.contains(needle), "{err:?} lacks {needle:?}");
        let key = if needle == "delay" {
            "delay"
        } else {
            "prev_actions"
        };
        assert!(err.starts_with(key), "{err:?} does not name {key}");
    }
    let err = policy
        .predict_with(&reqs, &[None, None], &n, 0, false)
        .expect_err("two remainders for one request")
        .to_string();
    assert!(err.contains("one per request"), "{err}");
}
