//! GPU checks, built only with `--features cuda` (the NCCL one with `--features nccl`) and run on a GPU
//! machine: `cargo test --release -p bridgevla-train --features nccl --test cuda -- --nocapture`.
//! On a machine without the GPUs it needs, each test reports a `cuda` / `multi-gpu` skip
//! (`bridgevla_model::testing`) and does nothing; `BRIDGEVLA_REQUIRE=cuda` makes that a failure.
//! Without the feature, `cuda_build.rs` reports the whole file as a `cuda` skip.
#![cfg(feature = "cuda")]

use bridgevla_actions::ComponentSet;
use bridgevla_model::layers::autocast;
use bridgevla_model::policy::PolicyBundle;
use bridgevla_model::testing::report_skip;
use bridgevla_train::bench::synthetic_samples;
use bridgevla_train::objective::DrawSettings;
use bridgevla_train::optim::Grads;
use bridgevla_train::targets::Binding;
use bridgevla_train::trainer::{micro_step, params_of};
use candle_core::{DType, Device};

#[cfg(feature = "nccl")]
mod ranks;

fn gpus() -> usize {
    candle_core::cuda_backend::cudarc::driver::CudaContext::device_count().unwrap_or(0) as usize
}

/// The gradients of one `tiny` step (seeded weights and draws) on `device`, flattened.
fn step_gradients(device: &Device, low: Option<DType>) -> (f64, Vec<Option<Vec<f32>>>) {
    let bundle = PolicyBundle::init_seeded("tiny", None, 3, device).unwrap();
    let params = params_of(&bundle).unwrap();
    let cfg = &bundle.policy.cfg;
    let samples = synthetic_samples(4, cfg.horizon, cfg.image_size, 1);
    let settings = DrawSettings {
        seed: 5,
        kv_repeat: 2,
        supervise: ComponentSet::ALL,
        binding: Some(Binding::default()),
    };
    let _autocast = autocast(low);
    let (grads, _, loss, _) =
        micro_step(&bundle.policy, &params, &samples, &[], 0, &settings, 1.0, 0.25).unwrap();
    let Grads(grads) = grads;
    let flat = grads
        .iter()
        .map(|g| {
            g.as_ref().map(|g| {
                assert_eq!(g.dtype(), DType::F32);
                g.to_device(&Device::Cpu)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap()
            })
        })
        .collect();
    (loss, flat)
}

fn cosine(a: &[Option<Vec<f32>>], b: &[Option<Vec<f32>>]) -> f64 {
    let (mut dot, mut na, mut nb) = (0f64, 0f64, 0f64);
    for (x, y) in a.iter().zip(b) {
        assert_eq!(
            x.is_some(),
            y.is_some(),
            "a tensor got a gradient on one device only"
        );
        for (p, q) in x.iter().flatten().zip(y.iter().flatten()) {
            dot += *p as f64 * *q as f64;
            na += (*p as f64).powi(2);
            nb += (*q as f64).powi(2);
        }
    }
    dot / (na.sqrt() * nb.sqrt())
}

#[test]
fn a_training_step_on_the_gpu_matches_the_cpu_in_f32_and_in_bf16_autocast() {
    if gpus() == 0 {
        report_skip(
            "cuda",
            "a_training_step_on_the_gpu_matches_the_cpu",
            "CUDA sees no GPU",
        );
        return;
    }
    let gpu = Device::new_cuda(0).unwrap();
    let (l_cpu, g_cpu) = step_gradients(&Device::Cpu, None);
    let (l_gpu, g_gpu) = step_gradients(&gpu, None);
    assert!((l_cpu - l_gpu).abs() <= 1e-4 * l_cpu.abs(), "{l_cpu} vs {l_gpu}");
    let c = cosine(&g_cpu, &g_gpu);
    assert!(c > 0.99999, "f32 GPU vs CPU gradient cosine {c}");
    let (l_bf16, g_bf16) = step_gradients(&gpu, Some(DType::BF16));
    assert!(
        (l_cpu - l_bf16).abs() <= 3e-2 * l_cpu.abs(),
        "{l_cpu} vs {l_bf16}"
    );
    let c = cosine(&g_cpu, &g_bf16);
    assert!(c > 0.99, "bf16 GPU vs f32 CPU gradient cosine {c}");
}

#[cfg(feature = "nccl")]
mod nccl {
    use std::time::Duration;

    use bridgevla_train::distributed::{Collective, WorldConfig};
    use candle_core::{Device, Tensor};

    #[test]
    fn nccl_worker() {
        // Only does something when launched as a rank by the test below.
        let Ok(out) = std::env::var("BRIDGEVLA_NCCL_WORKER") else {
            return;
        };
        let world = WorldConfig::from_env().unwrap();
        let device = Device::new_cuda(world.local_rank).unwrap();
        let mut c = Collective::connect(&world, Duration::from_secs(60)).unwrap();
        c.use_nccl(&device).unwrap();
        let mine = Tensor::arange(0f32, 1000.0, &device).unwrap() * (world.rank + 1) as f64;
        let sum = c.all_reduce_tensor(&mine.unwrap()).unwrap();
        assert!(sum.device().is_cuda());
        let sum: Vec<f32> = sum.to_device(&Device::Cpu).unwrap().to_vec1().unwrap();
        std::fs::write(out, serde_json::to_string(&sum).unwrap()).unwrap();
    }

    #[test]
    fn two_gpus_all_reduce_over_nccl() {
        if super::gpus() < 2 {
            bridgevla_model::testing::report_skip(
                "multi-gpu",
                "two_gpus_all_reduce_over_nccl",
                &format!("CUDA sees {} GPU(s), the test needs two", super::gpus()),
            );
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        for out in super::ranks::run_ranks("nccl::nccl_worker", "BRIDGEVLA_NCCL_WORKER", 2, dir.path()) {
            let sum: Vec<f32> = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
            let want: Vec<f32> = (0..1000).map(|i| i as f32 * 3.0).collect();
            assert_eq!(sum, want);
        }
    }
}
