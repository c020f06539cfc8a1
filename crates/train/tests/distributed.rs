//! Two local processes all-reducing their gradients over TCP step exactly like one process with the combined
//! batch (SPEC §11). The test binary re-runs itself as the two ranks (`BRIDGEVLA_DIST_WORKER` selects the
//! worker path), each computing the gradient of its half of the batch with the global divisor. AdamW barely
//! notices a gradient off by a constant factor, so the ranks also train with plain SGD and compare gradient
//! norms: an all-reduce that averaged instead of summed would halve both. The CPU all-reduce's values are
//! checked directly on three ranks in threads, the gathers' on four, as is what happens when a rank dies or
//! hangs mid-reduction.

use std::time::Duration;

use bridgevla_train::distributed::{Collective, DistError, TIMEOUT_ENV, WorldConfig};
use bridgevla_train::optim::{AdamW, AdamWConfig, Grads};
use candle_core::{Device, Tensor, Var};
use serde::{Deserialize, Serialize};

mod ranks;

const BATCH: usize = 8;
const STEPS: usize = 3;

#[derive(Debug, Clone, Copy)]
enum Update {
    AdamW,
    /// θ ← θ − lr·g, no clipping: the step is proportional to the gradient's scale.
    Sgd,
}

/// What a run ends with: the weights and the global gradient norm of every step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Trained {
    weights: Vec<f32>,
    grad_norms: Vec<f64>,
}

/// A small regression model; `rows` selects this rank's samples of the global batch.
fn train(rows: std::ops::Range<usize>, collective: Option<&mut Collective>, update: Update) -> Trained {
    let dev = Device::Cpu;
    let w = Var::from_tensor(&Tensor::new(&[[0.5f32, -0.3], [0.2, 0.1], [0.0, 0.4]], &dev).unwrap()).unwrap();
    let mut opt = AdamW::new(vec![("w".into(), w.clone())], AdamWConfig::default()).unwrap();
    let mut collective = collective;
    let mut grad_norms = Vec::new();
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
        grad_norms.push(grads.global_norm().unwrap());
        match update {
            Update::AdamW => {
                opt.step(&grads, 0.05).unwrap();
            }
            Update::Sgd => {
                let g = grads.0[0].as_ref().unwrap();
                w.set(&(w.as_tensor() - (g * 0.05).unwrap()).unwrap()).unwrap();
            }
        }
    }
    Trained {
        weights: w.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
        grad_norms,
    }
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
    let rows = world.rank * half..(world.rank + 1) * half;
    let runs = [
        train(rows.clone(), Some(&mut c), Update::AdamW),
        train(rows, Some(&mut c), Update::Sgd),
    ];
    std::fs::write(out, serde_json::to_string(&runs).unwrap()).unwrap();
}

fn assert_close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < tol, "{what}: {x} vs {y}");
    }
}

#[test]
fn two_processes_match_one_with_the_combined_batch() {
    let single = [
        train(0..BATCH, None, Update::AdamW),
        train(0..BATCH, None, Update::Sgd),
    ];
    let dir = tempfile::tempdir().unwrap();
    let results: Vec<[Trained; 2]> =
        ranks::run_ranks("dist_worker", "BRIDGEVLA_DIST_WORKER", 2, dir.path(), |_, _| {})
            .iter()
            .map(|out| serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap())
            .collect();
    assert_eq!(results[0], results[1], "ranks hold bit-identical weights");
    let [adamw, sgd] = &results[0];
    assert_close("AdamW weights", &adamw.weights, &single[0].weights, 1e-6);
    // SGD moves each weight by lr·g (about 0.05 here): an averaged gradient would be off by half of that.
    assert_close("SGD weights", &sgd.weights, &single[1].weights, 1e-6);
    for (two, one) in [(adamw, &single[0]), (sgd, &single[1])] {
        for (a, b) in two.grad_norms.iter().zip(&one.grad_norms) {
            assert!((a - b).abs() < 1e-6 * b, "gradient norm {a} vs {b}");
        }
    }
}

/// A free loopback port for a job in threads.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn world(rank: usize, world_size: usize, port: u16, timeout: Duration) -> WorldConfig {
    WorldConfig {
        rank,
        world_size,
        local_rank: rank,
        master_addr: "127.0.0.1".into(),
        master_port: port,
        timeout,
    }
}

/// Runs `f(rank)` for every rank of a job of `n` ranks in threads, each with its connected collective.
fn in_threads<T: Send + 'static>(
    n: usize,
    timeout: Duration,
    f: impl Fn(Collective) -> T + Send + Sync + Clone + 'static,
) -> Vec<T> {
    let port = free_port();
    let handles: Vec<_> = (0..n)
        .map(|r| {
            let f = f.clone();
            std::thread::spawn(move || {
                f(Collective::connect(&world(r, n, port, timeout), Duration::from_secs(20)).unwrap())
            })
        })
        .collect();
    handles.into_iter().map(|h| h.join().unwrap()).collect()
}

#[test]
fn the_cpu_all_reduce_sums_known_vectors_on_three_ranks() {
    // Rank r holds (r+1)·[1, -2, 0.5, 1000] plus a tiny rank-dependent term.
    let results = in_threads(3, Duration::from_secs(20), |mut c| {
        let r = c.rank() as f32;
        let mut v: Vec<f32> = [1.0, -2.0, 0.5, 1000.0].iter().map(|x| x * (r + 1.0)).collect();
        v.push(0.25 * r);
        c.all_reduce_sum(&mut v).unwrap();
        // A second reduction on the same connections: frames stay in step.
        let mut w = vec![r; 2];
        c.all_reduce_sum(&mut w).unwrap();
        (v, w)
    });
    for (v, w) in &results {
        // The sum, not the mean (which would be a third of this).
        assert_eq!(v, &vec![6.0, -12.0, 3.0, 6000.0, 0.75]);
        assert_eq!(w, &vec![3.0, 3.0]);
    }
}

#[test]
fn gathers_put_every_ranks_values_end_to_end_in_rank_order() {
    // Rank r holds r+1 values r·10, r·10+1, ...; rank 1 of four holds none in the second round.
    let results = in_threads(4, Duration::from_secs(20), |mut c| {
        let r = c.rank();
        let mine: Vec<f32> = (0..=r).map(|i| (10 * r + i) as f32).collect();
        let lens: Vec<usize> = (1..=4).collect();
        let all = c.all_gather(&mine, &lens).unwrap();
        let at_root = c.gather(&mine, &lens).unwrap();
        let lens = [1, 0, 3, 4];
        let mine = if r == 1 { Vec::new() } else { mine };
        let again = c.all_gather(&mine, &lens).unwrap();
        // A share that disagrees with its length fails before anything is sent.
        let wrong = c.all_gather(&[1.0], &[2, 2, 2, 2]).unwrap_err();
        (all, at_root, again, wrong)
    });
    let want = vec![0., 10., 11., 20., 21., 22., 30., 31., 32., 33.];
    for (r, (all, at_root, again, wrong)) in results.iter().enumerate() {
        assert_eq!(all, &want);
        assert_eq!(at_root.as_ref(), (r == 0).then_some(&want));
        assert_eq!(again, &[0., 20., 21., 22., 30., 31., 32., 33.]);
        assert!(matches!(wrong, DistError::Share { got: 1, .. }), "{wrong}");
    }
}

#[test]
fn a_rank_that_exits_mid_all_reduce_is_named_by_every_other_rank() {
    let results = in_threads(3, Duration::from_secs(20), |mut c| {
        if c.rank() == 2 {
            drop(c); // exits before its share arrives
            return None;
        }
        let mut v = vec![1.0f32; 4];
        Some(c.all_reduce_sum(&mut v).unwrap_err())
    });
    let e0 = results[0].as_ref().unwrap();
    assert!(matches!(e0, DistError::PeerGone { rank: 2, .. }), "{e0}");
    assert!(e0.to_string().contains("rank 2 closed the connection"), "{e0}");
    // Rank 1 waits on rank 0, which tells it whom the reduction failed on.
    let e1 = results[1].as_ref().unwrap();
    assert!(matches!(e1, DistError::PeerFailed { rank: 2, .. }), "{e1}");
}

#[test]
fn a_rank_that_hangs_is_named_once_the_timeout_passes() {
    let timeout = Duration::from_millis(300);
    // Rank 1 stops responding: rank 0 gives up on it.
    let results = in_threads(2, timeout, |mut c| {
        if c.rank() == 1 {
            std::thread::sleep(Duration::from_secs(2));
            return None;
        }
        Some(c.all_reduce_sum(&mut [1.0]).unwrap_err())
    });
    let e = results[0].as_ref().unwrap();
    assert!(matches!(e, DistError::PeerTimeout { rank: 1, .. }), "{e}");
    assert!(
        e.to_string()
            .contains(&format!("rank 1 did not answer within 0.3 s ({TIMEOUT_ENV})")),
        "{e}"
    );

    // Rank 0 stops responding: rank 1 gives up on it.
    let results = in_threads(2, timeout, |mut c| {
        if c.rank() == 0 {
            std::thread::sleep(Duration::from_secs(2));
            return None;
        }
        Some(c.all_reduce_sum(&mut [1.0]).unwrap_err())
    });
    let e = results[1].as_ref().unwrap();
    assert!(matches!(e, DistError::PeerTimeout { rank: 0, .. }), "{e}");
}

#[test]
fn a_rank_that_never_joins_is_named_at_the_rendezvous() {
    let port = free_port();
    let w = world(0, 3, port, Duration::from_secs(20));
    let joiner = std::thread::spawn(move || {
        // Only rank 1 shows up; it holds its connection until rank 0 has given up.
        let c = Collective::connect(
            &world(1, 3, port, Duration::from_secs(20)),
            Duration::from_secs(20),
        );
        std::thread::sleep(Duration::from_millis(2500));
        c.is_ok()
    });
    let err = match Collective::connect(&w, Duration::from_secs(2)) {
        Ok(_) => panic!("rank 0 joined a job that lacks rank 2"),
        Err(e) => e,
    };
    assert!(
        matches!(err, DistError::Missing { ref missing, .. } if missing == &[2]),
        "{err}"
    );
    assert!(joiner.join().unwrap());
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
    assert_eq!(w.timeout, bridgevla_train::distributed::DEFAULT_TIMEOUT);
    let w =
        WorldConfig::from_vars(vars(&[("WORLD_SIZE", "2"), ("RANK", "1"), (TIMEOUT_ENV, "2.5")])).unwrap();
    assert_eq!(w.timeout, Duration::from_millis(2500));
    let err =
        WorldConfig::from_vars(vars(&[("WORLD_SIZE", "2"), ("RANK", "1"), (TIMEOUT_ENV, "0")])).unwrap_err();
    assert!(err.to_string().starts_with(TIMEOUT_ENV), "{err}");
}
