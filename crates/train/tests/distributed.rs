//! Two local processes all-reducing their gradients over TCP step exactly like one process with the combined
//! batch (SPEC §11). The test binary re-runs itself as the two ranks (`BRIDGEVLA_DIST_WORKER` selects the
//! worker path), each computing the gradient of its half of the batch with the global divisor.

use std::time::Duration;

use bridgevla_train::distributed::{Collective, WorldConfig};
use bridgevla_train::optim::{AdamW, AdamWConfig, Grads};
use candle_core::{Device, Tensor, Var};

mod ranks;

const BATCH: usize = 8;
const STEPS: usize = 3;

/// A small regression model; `rows` selects this rank's samples of the global batch.
fn train(rows: std::ops::Range<usize>, collective: Option<&mut Collective>) -> Vec<f32> {
    let dev = Device::Cpu;
    let w = Var::from_tensor(&Tensor::new(&[[0.5f32, -0.3], [0.2, 0.1], [0.0, 0.4]], &dev).unwrap()).unwrap();
    let mut opt = AdamW::new(vec![("w".into(), w.clone())], AdamWConfig::default()).unwrap();
    let mut collective = collective;
    for step in 0..STEPS {
        let x = Tensor::arange(0f32, (BATCH * 3) as f32, &dev)
            .unwrap()
            .reshape((BATCH, 3))
            .unwrap();
        let x = x
            .affine(0.05 * (step + 1) as f64, -0.5)
            .unwrap()
            .narrow(0, rows.start, rows.len())
            .unwrap();
        // Σ over this rank's samples, divided by the global batch size.
        let loss = x
            .matmul(w.as_tensor())
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .affine(1.0 / BATCH as f64, 0.0)
            .unwrap();
        let mut grads = Grads::from_store(&loss.backward().unwrap(), opt.params());
        if let Some(c) = collective.as_deref_mut() {
            let g = grads.0[0].take().unwrap();
            let sum = c.all_reduce_tensor(&g.flatten_all().unwrap()).unwrap();
            grads.0[0] = Some(sum.reshape(g.dims()).unwrap());
        }
        opt.step(&grads, 0.05).unwrap();
    }
    w.as_tensor().flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn dist_worker() {
    // Only does something when launched as a rank by the test below.
    let Ok(out) = std::env::var("BRIDGEVLA_DIST_WORKER") else {
        return;
    };
    let world = WorldConfig::from_env().unwrap();
    let half = BATCH / world.world_size;
    let mut c = Collective::connect(&world, Duration::from_secs(20)).unwrap();
    // What carries NCCL's unique id on GPUs: rank 0's bytes replace everyone's.
    let mut id = if world.rank == 0 {
        (0..128u8).collect()
    } else {
        vec![7u8; 3]
    };
    c.broadcast_bytes(&mut id).unwrap();
    assert_eq!(id, (0..128u8).collect::<Vec<_>>());
    let w = train(world.rank * half..(world.rank + 1) * half, Some(&mut c));
    std::fs::write(out, serde_json::to_string(&w).unwrap()).unwrap();
}

#[test]
fn two_processes_match_one_with_the_combined_batch() {
    let single = train(0..BATCH, None);
    let dir = tempfile::tempdir().unwrap();
    let results: Vec<Vec<f32>> = ranks::run_ranks("dist_worker", "BRIDGEVLA_DIST_WORKER", 2, dir.path())
        .iter()
        .map(|out| serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap())
        .collect();
    assert_eq!(results[0], results[1], "ranks hold bit-identical weights");
    for (a, b) in results[0].iter().zip(&single) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}

#[test]
fn environment_is_parsed_and_errors_name_the_variable() {
    let vars = |pairs: &'static [(&'static str, &'static str)]| {
        move |k: &str| pairs.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string())
    };
    assert_eq!(WorldConfig::from_vars(vars(&[])).unwrap(), WorldConfig::single());
    let w = WorldConfig::from_vars(vars(&[
        ("WORLD_SIZE", "4"),
        ("RANK", "3"),
        ("MASTER_ADDR", "10.1.2.3"),
        ("MASTER_PORT", "1234"),
    ]))
    .unwrap();
    assert_eq!(
        (w.rank, w.world_size, w.master_addr.as_str(), w.master_port),
        (3, 4, "10.1.2.3", 1234)
    );
    assert_eq!(w.local_rank, 3, "one node: the GPU is the rank");
    let w = WorldConfig::from_vars(vars(&[("WORLD_SIZE", "4"), ("RANK", "3"), ("LOCAL_RANK", "1")])).unwrap();
    assert_eq!((w.rank, w.local_rank), (3, 1));
    let err = WorldConfig::from_vars(vars(&[("WORLD_SIZE", "2")])).unwrap_err();
    assert!(err.to_string().starts_with("RANK"), "{err}");
    let err = WorldConfig::from_vars(vars(&[("WORLD_SIZE", "2"), ("RANK", "2")])).unwrap_err();
    assert!(err.to_string().contains("rank 2 with world size 2"), "{err}");
    let err = WorldConfig::from_vars(vars(&[
        ("WORLD_SIZE", "2"),
        ("RANK", "0"),
        ("MASTER_PORT", "99999"),
    ]))
    .unwrap_err();
    assert!(err.to_string().starts_with("MASTER_PORT"), "{err}");
}
