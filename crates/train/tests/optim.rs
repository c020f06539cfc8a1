//! AdamW follows torch.optim.AdamW (fixtures/adamw.json from tools/train/make_fixtures.py), with and without
//! global-norm clipping, on both kernels; the fused in-place CPU pass gives the tensor-op path's bits over
//! several steps (weight decay, clipping, a parameter without a gradient in some steps, gradients that are
//! views); the gradient norm equals an f64 reference; its state survives a save/load; accumulation of
//! micro-batch gradients equals the full batch's; non-finite gradients skip the step. ZeRO-1 shards: the
//! split covers every parameter once, balanced and deterministic, and shards update exactly their part of
//! what one whole optimizer does, their states making up its state.

use std::collections::HashMap;

use bridgevla_actions::rng::CounterRng;
use bridgevla_train::optim::{AdamW, AdamWConfig, AdamWOptions, Grads, Kernel, Shard, shard_ranges};
use candle_core::{DType, Device, Tensor, Var};
use serde_json::Value;

fn fixture() -> Value {
    serde_json::from_str(include_str!("fixtures/adamw.json")).expect("fixture")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn setup(fx: &Value, kernel: Kernel) -> (AdamW, Vec<String>, HashMap<String, Vec<usize>>) {
    let shapes: HashMap<String, Vec<usize>> = fx["shapes"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                v.as_array()
                    .unwrap()
                    .iter()
                    .map(|d| d.as_u64().unwrap() as usize)
                    .collect(),
            )
        })
        .collect();
    let params: Vec<(String, Var)> = shapes
        .iter()
        .map(|(k, s)| {
            let t = Tensor::from_vec(floats(&fx["init"][k]), s.as_slice(), &Device::Cpu).unwrap();
            (
                k.clone(),
                Var::from_tensor(&t.to_dtype(DType::F32).unwrap()).unwrap(),
            )
        })
        .collect();
    let wd = fx["weight_decay"].as_f64().unwrap();
    let opt = AdamW::with_options(
        params,
        AdamWConfig {
            weight_decay: wd,
            ..Default::default()
        },
        AdamWOptions {
            kernel,
            ..Default::default()
        },
    )
    .unwrap();
    let names = opt.params().iter().map(|(n, _)| n.clone()).collect();
    (opt, names, shapes)
}

fn grads_at(fx: &Value, i: usize, names: &[String], shapes: &HashMap<String, Vec<usize>>) -> Grads {
    Grads(
        names
            .iter()
            .map(|n| {
                let t =
                    Tensor::from_vec(floats(&fx["grads"][i][n]), shapes[n].as_slice(), &Device::Cpu).unwrap();
                Some(t.to_dtype(DType::F32).unwrap())
            })
            .collect(),
    )
}

#[test]
fn follows_pytorch_adamw() {
    let fx = fixture();
    let variants = [("plain", None), ("clipped", fx["clip"].as_f64())];
    for ((variant, clip), kernel) in variants
        .into_iter()
        .flat_map(|v| [(v, Kernel::Auto), (v, Kernel::TensorOps)])
    {
        let (mut opt, names, shapes) = setup(&fx, kernel);
        for i in 0..fx["lrs"].as_array().unwrap().len() {
            let lr = fx["lrs"][i].as_f64().unwrap();
            let report = opt
                .step_clipped(&grads_at(&fx, i, &names, &shapes), lr, clip)
                .unwrap();
            assert!(report.applied);
            for (n, var) in opt.params() {
                let got: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
                let want = floats(&fx[variant][i][n]);
                for (j, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (*g as f64 - w).abs() < 2e-6,
                        "{variant} {kernel:?} step {i} {n}[{j}]: {g} vs {w}"
                    );
                }
            }
        }
    }
}

#[test]
fn state_round_trip_continues_identically() {
    let fx = fixture();
    let (mut a, names, shapes) = setup(&fx, Kernel::Auto);
    for i in 0..2 {
        a.step(&grads_at(&fx, i, &names, &shapes), 1e-2).unwrap();
    }
    let (mut b, _, _) = setup(&fx, Kernel::Auto);
    for ((_, vb), (_, va)) in b.params().iter().zip(a.params()) {
        vb.set(va.as_tensor()).unwrap();
    }
    b.load_state(&a.state_tensors().unwrap(), a.steps()).unwrap();
    for i in 2..5 {
        a.step(&grads_at(&fx, i, &names, &shapes), 1e-2).unwrap();
        b.step(&grads_at(&fx, i, &names, &shapes), 1e-2).unwrap();
    }
    for ((_, va), (_, vb)) in a.params().iter().zip(b.params()) {
        let (x, y): (Vec<f32>, Vec<f32>) = (
            va.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
            vb.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
        );
        assert_eq!(x, y, "bit-identical after resume");
    }
    let mut missing = a.state_tensors().unwrap();
    missing.remove("m.a.weight");
    assert!(
        b.load_state(&missing, 1)
            .unwrap_err()
            .to_string()
            .contains("m.a.weight")
    );
}

/// Four micro-batches of B whose losses are each divided by the global batch 4B give the gradient of one
/// batch of 4B.
#[test]
fn accumulation_equals_one_large_batch() {
    let dev = Device::Cpu;
    let w = Var::from_tensor(&Tensor::new(&[[0.3f32, -0.2], [0.1, 0.5]], &dev).unwrap()).unwrap();
    let params = vec![("w".to_string(), w.clone())];
    let x = Tensor::arange(0f32, 32.0, &dev)
        .unwrap()
        .reshape((16, 2))
        .unwrap()
        .affine(0.1, -1.0)
        .unwrap();
    let loss_of = |x: &Tensor| {
        x.matmul(w.as_tensor())
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .affine(1.0 / 16.0, 0.0)
            .unwrap()
    };
    let full = Grads::from_store(&loss_of(&x).backward().unwrap(), &params);
    let mut acc = Grads(vec![None]);
    for i in 0..4 {
        let micro = x.narrow(0, i * 4, 4).unwrap();
        acc.accumulate(&Grads::from_store(&loss_of(&micro).backward().unwrap(), &params))
            .unwrap();
    }
    let (a, b): (Vec<f32>, Vec<f32>) = (
        full.0[0]
            .as_ref()
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap(),
        acc.0[0]
            .as_ref()
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap(),
    );
    for (p, q) in a.iter().zip(&b) {
        assert!((p - q).abs() <= 1e-5 * p.abs().max(1.0), "{p} vs {q}");
    }
}

#[test]
fn non_finite_gradients_skip_the_step() {
    let w = Var::from_tensor(&Tensor::new(&[1.0f32, 2.0], &Device::Cpu).unwrap()).unwrap();
    let mut opt = AdamW::new(vec![("w".into(), w.clone())], AdamWConfig::default()).unwrap();
    let nan = Tensor::new(&[f32::NAN, 0.0], &Device::Cpu).unwrap();
    let report = opt.step(&Grads(vec![Some(nan)]), 0.1).unwrap();
    assert!(!report.applied && report.grad_norm.is_nan());
    assert_eq!(opt.steps(), 0);
    assert_eq!(w.as_tensor().to_vec1::<f32>().unwrap(), vec![1.0, 2.0]);
}

fn random(rng: &mut CounterRng, dims: &[usize], scale: f32) -> Tensor {
    let n = dims.iter().product();
    let v: Vec<f32> = rng.normals(n).iter().map(|x| x * scale).collect();
    Tensor::from_vec(v, dims, &Device::Cpu).unwrap()
}

fn bits(t: &Tensor) -> Vec<u32> {
    t.flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
        .iter()
        .map(|x| x.to_bits())
        .collect()
}

/// Random parameters (same values for every call with the same seed) of assorted shapes.
fn random_params(seed: u64) -> Vec<(String, Var)> {
    let mut rng = CounterRng::from_seed(seed);
    let shapes: [(&str, &[usize]); 5] = [
        ("a.weight", &[7, 5]),
        ("a.bias", &[7]),
        ("b.weight", &[5, 7]),
        ("c.scale", &[1]),
        ("d.table", &[3, 4, 6]),
    ];
    shapes
        .iter()
        .map(|(n, d)| {
            (
                n.to_string(),
                Var::from_tensor(&random(&mut rng, d, 0.5)).unwrap(),
            )
        })
        .collect()
}

/// The gradients of step `step`: random, `b.weight` has none on even steps, `a.weight`'s is a transposed
/// (non-contiguous) view and `d.table`'s a slice of a larger buffer (as the all-reduce hands them out).
fn random_grads(opt: &AdamW, step: u64) -> Grads {
    let mut rng = CounterRng::from_seed(1000 + step);
    Grads(
        opt.params()
            .iter()
            .map(|(name, var)| {
                let dims = var.dims();
                Some(match name.as_str() {
                    "b.weight" if step.is_multiple_of(2) => return None,
                    "a.weight" => random(&mut rng, &[dims[1], dims[0]], 2.0).t().unwrap(),
                    "d.table" => random(&mut rng, &[var.elem_count() + 9], 2.0)
                        .narrow(0, 4, var.elem_count())
                        .unwrap()
                        .reshape(dims)
                        .unwrap(),
                    _ => random(&mut rng, dims, 2.0),
                })
            })
            .collect(),
    )
}

const DECAY: AdamWConfig = AdamWConfig {
    beta1: 0.9,
    beta2: 0.95,
    eps: 1e-8,
    weight_decay: 0.1,
};

fn optimizer(seed: u64, kernel: Kernel, shard: Shard) -> AdamW {
    AdamW::with_options(random_params(seed), DECAY, AdamWOptions { shard, kernel }).unwrap()
}

#[test]
fn the_fused_pass_gives_the_tensor_ops_bits_over_several_steps() {
    let mut fused = optimizer(3, Kernel::Auto, Shard::WHOLE);
    let mut ops = optimizer(3, Kernel::TensorOps, Shard::WHOLE);
    let start: Vec<Vec<u32>> = fused.params().iter().map(|(_, v)| bits(v.as_tensor())).collect();
    for step in 0..6u64 {
        let grads = random_grads(&fused, step);
        let before: Vec<Vec<u32>> = fused.params().iter().map(|(_, v)| bits(v.as_tensor())).collect();
        // Clipping bites on odd steps (the gradient norm is about 2·√150 ≈ 24).
        let clip = (!step.is_multiple_of(2)).then_some(3.0);
        let lr = 1e-2 * (step + 1) as f64;
        let (a, b) = (
            fused.step_clipped(&grads, lr, clip).unwrap(),
            ops.step_clipped(&grads, lr, clip).unwrap(),
        );
        assert_eq!(a, b);
        for (i, ((name, x), (_, y))) in fused.params().iter().zip(ops.params()).enumerate() {
            assert_eq!(
                bits(x.as_tensor()),
                bits(y.as_tensor()),
                "{name} after step {step}"
            );
            let moved = bits(x.as_tensor()) != before[i];
            assert_eq!(
                moved,
                grads.0[i].is_some(),
                "{name} at step {step}: moved = {moved}"
            );
        }
    }
    let (sa, sb) = (fused.state_tensors().unwrap(), ops.state_tensors().unwrap());
    assert_eq!(sa.len(), 10);
    for (key, t) in &sa {
        assert_eq!(bits(t), bits(&sb[key]), "{key}");
    }
    for ((name, v), s) in fused.params().iter().zip(&start) {
        assert_ne!(&bits(v.as_tensor()), s, "{name} never moved");
    }
}

#[test]
fn the_gradient_norm_equals_an_f64_reference() {
    let opt = optimizer(4, Kernel::Auto, Shard::WHOLE);
    let mut grads = random_grads(&opt, 0);
    // An f64 gradient takes the tensor path; f32 ones are read in place (contiguous or not).
    grads
        .0
        .push(Some(Tensor::new(&[3.0f64, -4.0], &Device::Cpu).unwrap()));
    let mut want = 0.0f64;
    for g in grads.0.iter().flatten() {
        for x in g
            .to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap()
        {
            want += x * x;
        }
    }
    let got = grads.global_norm().unwrap();
    assert!(
        (got - want.sqrt()).abs() <= 1e-12 * want.sqrt(),
        "{got} vs {}",
        want.sqrt()
    );
}

#[test]
fn shards_cover_every_parameter_once_balanced_and_deterministic() {
    assert_eq!(shard_ranges(&[4, 4, 4, 4], 2), vec![0..2, 2..4]);
    assert_eq!(shard_ranges(&[10, 1, 1, 1, 1], 2), vec![0..1, 1..5]);
    // One parameter larger than a share: a rank may own nothing, every parameter still has one owner.
    assert_eq!(shard_ranges(&[1, 100, 1], 3), vec![0..1, 1..2, 2..3]);
    assert_eq!(shard_ranges(&[100, 1], 4), vec![0..0, 0..1, 1..1, 1..2]);
    assert_eq!(shard_ranges(&[], 2), vec![0..0, 0..0]);
    let mut rng = CounterRng::from_seed(9);
    for _ in 0..200 {
        let n = 1 + rng.below(60);
        let sizes: Vec<usize> = (0..n)
            .map(|_| {
                let bits = rng.below(16);
                1 + rng.below(1 << bits)
            })
            .collect();
        let world = 1 + rng.below(8);
        let ranges = shard_ranges(&sizes, world);
        assert_eq!(ranges, shard_ranges(&sizes, world), "deterministic");
        assert_eq!(ranges.len(), world);
        // Contiguous, in order, from the first parameter to the last: each exactly once.
        let mut next = 0;
        for r in &ranges {
            assert_eq!(r.start, next, "{sizes:?} over {world}: {ranges:?}");
            assert!(r.end >= r.start);
            next = r.end;
        }
        assert_eq!(next, sizes.len());
        let total: usize = sizes.iter().sum();
        let largest = *sizes.iter().max().unwrap();
        for r in &ranges {
            let count: usize = sizes[r.clone()].iter().sum();
            let share = total as f64 / world as f64;
            assert!(
                (count as f64 - share).abs() <= largest as f64,
                "{count} elements against a share of {share} (largest parameter {largest})"
            );
        }
    }
}

#[test]
fn shards_update_their_part_of_the_whole_and_their_states_make_up_its_state() {
    let world = 3;
    let mut whole = optimizer(5, Kernel::Auto, Shard::WHOLE);
    let mut shards: Vec<AdamW> = (0..world)
        .map(|rank| {
            optimizer(
                5,
                Kernel::Auto,
                Shard {
                    rank,
                    world_size: world,
                },
            )
        })
        .collect();
    let start: Vec<Vec<u32>> = whole.params().iter().map(|(_, v)| bits(v.as_tensor())).collect();
    for step in 0..3 {
        let grads = random_grads(&whole, step);
        whole.step_clipped(&grads, 1e-2, Some(3.0)).unwrap();
        for s in &mut shards {
            s.step_clipped(&grads, 1e-2, Some(3.0)).unwrap();
        }
    }
    let mut owners = vec![0; whole.params().len()];
    for s in &shards {
        for i in 0..whole.params().len() {
            let got = bits(s.params()[i].1.as_tensor());
            if s.owned().contains(&i) {
                owners[i] += 1;
                assert_eq!(
                    got,
                    bits(whole.params()[i].1.as_tensor()),
                    "owned {}",
                    whole.params()[i].0
                );
            } else {
                assert_eq!(
                    got,
                    start[i],
                    "rank {} moved {}, not its own",
                    s.shard().rank,
                    whole.params()[i].0
                );
            }
        }
        assert_eq!(s.steps(), whole.steps());
    }
    assert_eq!(owners, vec![1; owners.len()], "every parameter has one owner");
    assert!(
        shards.iter().all(|s| !s.owned().is_empty()),
        "{:?}",
        shards[0].shard_ranges()
    );

    // The ranks' flat states, end to end, are the whole optimizer's state.
    let flat: Vec<f32> = shards.iter().flat_map(|s| s.flat_state().unwrap()).collect();
    let lens: Vec<usize> = shards.iter().map(|s| s.flat_state().unwrap().len()).collect();
    assert_eq!(lens, shards[0].flat_state_lens());
    let rebuilt = shards[1].state_from_flat(&flat).unwrap();
    let want = whole.state_tensors().unwrap();
    assert_eq!(rebuilt.len(), want.len());
    for (key, t) in &want {
        assert_eq!(bits(t), bits(&rebuilt[key]), "{key}");
    }
    assert!(shards[0].state_from_flat(&flat[1..]).is_err());

    // A shard restores its part from the whole state, and steps on as the whole does.
    let mut resumed = optimizer(
        5,
        Kernel::Auto,
        Shard {
            rank: 2,
            world_size: world,
        },
    );
    for ((_, v), (_, w)) in resumed.params().iter().zip(whole.params()) {
        v.set(w.as_tensor()).unwrap();
    }
    resumed.load_state(&want, whole.steps()).unwrap();
    let grads = random_grads(&whole, 3);
    whole.step(&grads, 1e-2).unwrap();
    resumed.step(&grads, 1e-2).unwrap();
    for i in resumed.owned() {
        assert_eq!(
            bits(resumed.params()[i].1.as_tensor()),
            bits(whole.params()[i].1.as_tensor())
        );
    }
}
