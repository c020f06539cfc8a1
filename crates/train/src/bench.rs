//! `bridgevla bench train-step`: one optimizer step of the whole policy (flow matching with `kv_repeat`
//! draws over robot samples that supervise every component, backward, AdamW) at random weights on
//! synthetic inputs, with its time split. The data part of a real step is measured by the trainer itself
//! (`time/data_ms` in `metrics.jsonl`).

use std::time::Instant;

use bridgevla_actions::rng::CounterRng;
use bridgevla_actions::{ActionChunk, SourceKind};
use bridgevla_data::image::RgbImage;
use bridgevla_data::loader::Sample;
use bridgevla_model::layers::autocast;
use bridgevla_model::policy::PolicyBundle;
use candle_core::Device;
use serde::Serialize;

use crate::error::Result;
use crate::objective::DrawSettings;
use crate::optim::{AdamW, AdamWConfig};
use crate::recipe::Precision;
use crate::targets::Binding;
use crate::trainer::{micro_step, params_of};

/// The `bench train-step` result (medians over the timed iterations).
#[derive(Debug, Clone, Serialize)]
pub struct TrainStepBench {
    pub step_ms: f64,
    pub samples_per_s: f64,
    pub forward_ms: f64,
    pub backward_ms: f64,
    pub optimizer_ms: f64,
    pub batch: usize,
    pub kv_repeat: usize,
    pub precision: Precision,
    pub iters: usize,
}

/// Synthetic robot samples of a policy's shapes: random views and chunks, an instruction of 20 bytes.
pub fn synthetic_samples(n: usize, horizon: usize, image_size: usize, seed: u64) -> Vec<Sample> {
    let mut rng = CounterRng::from_seed(seed);
    (0..n)
        .map(|j| {
            let images = (0..3).map(|_| random_image(&mut rng, image_size)).collect();
            let mut vals = |d: usize| rng.normals(horizon * d).iter().map(|x| *x as f64 * 0.5).collect();
            let chunk = ActionChunk {
                horizon,
                wrist3d: Some(vals(6)),
                eef6d: Some(vals(12)),
                gripper: Some(vals(2)),
                is_pad: vec![false; horizon],
            };
            Sample {
                global_id: j as u64,
                dataset: 0,
                episode: 0,
                step: 0,
                source_kind: SourceKind::Robot,
                instruction: "put the cup into the bowl".into(),
                images,
                image_present: [true; 3],
                chunk,
                state: None,
            }
        })
        .collect()
}

fn random_image(rng: &mut CounterRng, size: usize) -> RgbImage {
    let data = (0..size * size * 3)
        .map(|_| (rng.next_u64() >> 56) as u8)
        .collect();
    RgbImage {
        width: size,
        height: size,
        data,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Times `iters` steps (after one warm-up step) of `preset` at batch `batch`.
pub fn bench_train_step(
    preset: &str,
    batch: usize,
    kv_repeat: usize,
    precision: Precision,
    iters: usize,
    device: &Device,
) -> Result<TrainStepBench> {
    let _autocast = autocast(precision.compute_dtype());
    let bundle = PolicyBundle::init(preset, None, device)?;
    let cfg = bundle.policy.cfg.clone();
    let mut opt = AdamW::new(params_of(&bundle)?, AdamWConfig::default())?;
    let samples = synthetic_samples(batch, cfg.horizon, cfg.image_size, 0);
    let settings = DrawSettings {
        seed: 0,
        kv_repeat,
        supervise: bridgevla_actions::ComponentSet::ALL,
        binding: Some(Binding::default()),
    };
    let (mut fwd, mut bwd, mut opt_t, mut total) = (vec![], vec![], vec![], vec![]);
    for it in 0..=iters {
        let t0 = Instant::now();
        let (grads, _, _, times) = micro_step(
            &bundle.policy,
            opt.params(),
            &samples,
            &[],
            it as u64,
            &settings,
            1.0,
            1.0 / batch as f64,
        )?;
        let t1 = Instant::now();
        opt.step_clipped(&grads, 1e-4, Some(1.0))?;
        if it > 0 {
            fwd.push(times.forward * 1e3);
            bwd.push(times.backward * 1e3);
            opt_t.push(t1.elapsed().as_secs_f64() * 1e3);
            total.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    let step_ms = median(total);
    Ok(TrainStepBench {
        step_ms,
        samples_per_s: batch as f64 / (step_ms / 1e3),
        forward_ms: median(fwd),
        backward_ms: median(bwd),
        optimizer_ms: median(opt_t),
        batch,
        kv_repeat,
        precision,
        iters,
    })
}
