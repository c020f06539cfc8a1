//! AdamW follows torch.optim.AdamW (fixtures/adamw.json from tools/train/make_fixtures.py), with and without
//! global-norm clipping; its state survives a save/load; accumulation of micro-batch gradients equals the
//! full batch's; non-finite gradients skip the step.

use std::collections::HashMap;

use bridgevla_train::optim::{AdamW, AdamWConfig, Grads};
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

fn setup(fx: &Value) -> (AdamW, Vec<String>, HashMap<String, Vec<usize>>) {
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
    let opt = AdamW::new(
        params,
        AdamWConfig {
            weight_decay: wd,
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
    for (variant, clip) in [("plain", None), ("clipped", fx["clip"].as_f64())] {
        let (mut opt, names, shapes) = setup(&fx);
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
                        "{variant} step {i} {n}[{j}]: {g} vs {w}"
                    );
                }
            }
        }
    }
}

#[test]
fn state_round_trip_continues_identically() {
    let fx = fixture();
    let (mut a, names, shapes) = setup(&fx);
    for i in 0..2 {
        a.step(&grads_at(&fx, i, &names, &shapes), 1e-2).unwrap();
    }
    let (mut b, _, _) = setup(&fx);
    for ((_, vb), (_, va)) in b.params().iter().zip(a.params()) {
        vb.set(va.as_tensor()).unwrap();
    }
    b.load_state(&a.state_tensors(), a.steps()).unwrap();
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
    let mut missing = a.state_tensors();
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
