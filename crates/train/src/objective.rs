//! The loss of one forward pass (SPEC §5): flow matching on action samples, next-token cross-entropy on
//! vision-language samples, reduced as `Σ w·loss / B_global`.
//!
//! Every random quantity of a draw — noise ε, time τ and the binding target set — comes from the counter
//! RNG keyed by `(seed, step, global sample id, repeat)`. A draw's loss is the mean over its valid entries,
//! a sample's loss the mean over its `kv_repeat` draws. So the split of a global batch into ranks and
//! micro-batches, and resuming, change nothing but the order of floating-point sums.

use bridgevla_actions::rng::{DrawKey, Stream};
use bridgevla_actions::{Component, ComponentSet};
use bridgevla_data::loader::Sample;
use bridgevla_model::policy::BridgePolicy;
use candle_core::{Device, Tensor};

use crate::error::Result;
use crate::targets::{Binding, targets};

/// What the draws of a run depend on besides the sample.
#[derive(Debug, Clone, Copy)]
pub struct DrawSettings {
    pub seed: u64,
    pub kv_repeat: usize,
    /// The stage's supervised set.
    pub supervise: ComponentSet,
    pub binding: Option<Binding>,
}

/// A vision-language sample ready for the model: letterboxed images, the question and the answer.
#[derive(Debug, Clone)]
pub struct VlItem {
    pub global_id: u64,
    /// `image_size² × 3` each.
    pub images: Vec<Vec<u8>>,
    pub question: String,
    pub answer: String,
}

/// Loss sums of one pass, for logging (already summed over samples, not yet over ranks).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossParts {
    /// Σ squared error and Σ entries per component, suffix order.
    pub flow: [(f64, f64); 3],
    /// Σ per-sample mean loss of the action samples and their number.
    pub action: (f64, f64),
    /// Σ per-sample cross-entropy of the VL samples and their number.
    pub vl: (f64, f64),
}

impl LossParts {
    pub fn add(&mut self, o: &LossParts) {
        for (a, b) in self.flow.iter_mut().zip(&o.flow) {
            a.0 += b.0;
            a.1 += b.1;
        }
        self.action.0 += o.action.0;
        self.action.1 += o.action.1;
        self.vl.0 += o.vl.0;
        self.vl.1 += o.vl.1;
    }

    /// Flattened for an all-reduce, and back.
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.flow.iter().flat_map(|(a, b)| [*a, *b]).collect();
        v.extend([self.action.0, self.action.1, self.vl.0, self.vl.1]);
        v
    }

    pub fn from_slice(v: &[f64]) -> LossParts {
        let g = |i: usize| v.get(i).copied().unwrap_or(0.0);
        LossParts {
            flow: [(g(0), g(1)), (g(2), g(3)), (g(4), g(5))],
            action: (g(6), g(7)),
            vl: (g(8), g(9)),
        }
    }

    /// Mean squared error of a component over its valid entries (None: no entries).
    pub fn component(&self, c: Component) -> Option<f64> {
        let (s, n) = self.flow[c.index()];
        (n > 0.0).then(|| s / n)
    }
}

/// The components a sample's chunk holds (what its dataset supervises within the stage).
pub fn chunk_components(sample: &Sample) -> ComponentSet {
    Component::ALL
        .into_iter()
        .filter(|c| sample.chunk.get(*c).is_some())
        .collect()
}

/// The target set of draw `repeat` of `sample` at `step`.
pub fn draw_targets(s: &DrawSettings, step: u64, sample: &Sample, repeat: usize) -> ComponentSet {
    let key = DrawKey {
        seed: s.seed,
        step,
        sample: sample.global_id,
        repeat: repeat as u64,
    };
    targets(
        s.binding.as_ref(),
        sample.source_kind,
        chunk_components(sample),
        s.supervise,
        &mut key.stream(Stream::Targets),
    )
}

/// Flow-matching loss of action samples, scaled by `scale` (1 / B_global): returns the scaled sum of the
/// per-sample losses (a scalar to back-propagate) and the unscaled parts for logging.
pub fn action_loss(
    policy: &BridgePolicy,
    samples: &[Sample],
    step: u64,
    s: &DrawSettings,
    scale: f64,
) -> Result<(Tensor, LossParts)> {
    let device = policy.device();
    if samples.is_empty() {
        return Ok((
            Tensor::zeros((), candle_core::DType::F32, &device)?,
            LossParts::default(),
        ));
    }
    let k = policy.cfg.horizon;
    let r = s.kv_repeat;
    let views: Vec<Vec<&[u8]>> = samples
        .iter()
        .map(|smp| smp.images.iter().map(|i| i.data.as_slice()).collect())
        .collect();
    let batch: Vec<(&[&[u8]], &str)> = samples
        .iter()
        .zip(&views)
        .map(|(smp, v)| (v.as_slice(), smp.instruction.as_str()))
        .collect();
    let prefixes = policy.prefixes(&batch)?;
    let mut ctx = policy.context(&prefixes)?;
    let states: Vec<_> = samples.iter().map(|smp| smp.state).collect();
    policy.attach_state(&mut ctx, &states)?;
    let ctx = ctx.repeat(r)?;

    let n = samples.len() * r;
    let mut actions: [Vec<f32>; 3] = Default::default();
    let mut noise: [Vec<f32>; 3] = Default::default();
    let mut tau = Vec::with_capacity(n);
    let mut is_pad = Vec::with_capacity(n);
    let mut sets = Vec::with_capacity(n);
    for smp in samples {
        for i in 0..r {
            let key = DrawKey {
                seed: s.seed,
                step,
                sample: smp.global_id,
                repeat: i as u64,
            };
            let eps = key.stream(Stream::Noise).normals(k * 20);
            let mut offset = 0;
            for c in Component::ALL {
                let len = k * c.dim();
                noise[c.index()].extend_from_slice(&eps[offset..offset + len]);
                offset += len;
                match smp.chunk.get(c) {
                    Some(v) => actions[c.index()].extend(v.iter().map(|x| *x as f32)),
                    None => actions[c.index()].extend(std::iter::repeat_n(0.0, len)),
                }
            }
            tau.push(key.stream(Stream::Time).flow_time());
            is_pad.push(smp.chunk.is_pad.clone());
            sets.push(draw_targets(s, step, smp, i));
        }
    }
    let to_tensors = |v: [Vec<f32>; 3], device: &Device| -> candle_core::Result<[Tensor; 3]> {
        let [a, b, c] = v;
        Ok([
            Tensor::from_vec(a, (n, k, 6), device)?,
            Tensor::from_vec(b, (n, k, 12), device)?,
            Tensor::from_vec(c, (n, k, 2), device)?,
        ])
    };
    let actions = to_tensors(actions, &device)?;
    let noise = to_tensors(noise, &device)?;
    let tau = Tensor::from_vec(tau, n, &device)?;
    let fl = policy
        .suffix
        .flow_loss(&ctx, &actions, &noise, &tau, &is_pad, &sets)?;
    // Sample loss = mean over its draws; the batch term = Σ sample losses · scale.
    let per_sample = fl.per_draw.reshape((samples.len(), r))?.mean(1)?;
    let sum = per_sample.sum_all()?;
    let parts = LossParts {
        flow: fl.per_component,
        action: (
            sum.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?,
            samples.len() as f64,
        ),
        vl: (0.0, 0.0),
    };
    Ok(((sum * scale)?, parts))
}

/// Next-token loss of VL samples weighted by `weight` and scaled by `scale` (1 / B_global).
pub fn vl_loss(
    policy: &BridgePolicy,
    items: &[VlItem],
    weight: f64,
    scale: f64,
) -> Result<(Tensor, LossParts)> {
    let device = policy.device();
    if items.is_empty() {
        return Ok((
            Tensor::zeros((), candle_core::DType::F32, &device)?,
            LossParts::default(),
        ));
    }
    let mut prefixes = Vec::with_capacity(items.len());
    let mut labels = Vec::with_capacity(items.len());
    for it in items {
        let views: Vec<&[u8]> = it.images.iter().map(Vec::as_slice).collect();
        let (p, l) = policy.vl_prefix(&views, &it.question, &it.answer)?;
        prefixes.push(p);
        labels.push(l);
    }
    let (_, hidden) = policy.context_with_hidden(&prefixes)?;
    let mut total: Option<Tensor> = None;
    let mut sum = 0.0;
    for (j, l) in labels.iter().enumerate() {
        // Per-sample mean over its answer tokens, so that long answers do not outweigh short ones.
        let loss = policy.next_token_loss(&hidden.narrow(0, j, 1)?, std::slice::from_ref(l))?;
        sum += loss.to_scalar::<f32>()? as f64;
        total = Some(match total {
            Some(t) => (t + loss)?,
            None => loss,
        });
    }
    let total = total.unwrap_or(Tensor::zeros((), candle_core::DType::F32, &device)?);
    Ok((
        (total * (weight * scale))?,
        LossParts {
            vl: (sum, items.len() as f64),
            ..LossParts::default()
        },
    ))
}
