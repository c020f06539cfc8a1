//! Action chunks for control (SPEC §5): the prefix K/V computed once per observation, 5 Euler steps of the
//! expert with the target set `{eef6d, gripper}`, unnormalized with the checkpoint's statistics. When
//! `wrist3d` is asked for it comes from a separate `{wrist3d}` draw on the same prefix cache, so asking for
//! it never changes the actions. [`BridgePolicy::predict_with`] adds real-time chunking: each request may
//! carry the remainder of its previous chunk, inpainted into the new one inside the sampler.

use bridgevla_actions::rng::CounterRng;
use bridgevla_actions::{Component, ComponentSet, Normalizer, STATE_DIM};
use candle_core::Tensor;

use super::inpaint::{Inpaint, PrevChunk};
use super::model::BridgePolicy;
use crate::error::Result;

/// One observation: the three views (head, left wrist, right wrist), each `image_size² × 3` u8 and already
/// letterboxed (black where a view is missing), the instruction and, for a policy that takes one, the
/// proprioceptive state ([`bridgevla_actions::robot_state`]; `None`: the policy sees none, as for human data).
#[derive(Debug, Clone, Copy)]
pub struct ChunkRequest<'a> {
    pub views: [&'a [u8]; 3],
    pub prompt: &'a str,
    pub state: Option<[f32; STATE_DIM]>,
}

/// One chunk, unnormalized: relative `eef6d` (k×12), gripper (k×2, raw; threshold at 0.5 to execute),
/// and `wrist3d` (k×6, head-camera frame at t) when asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedChunk {
    pub eef6d: Vec<f64>,
    pub gripper: Vec<f64>,
    pub wrist3d: Option<Vec<f64>>,
}

impl BridgePolicy {
    /// Gaussian noise `(b, k, d_c)` for the three components, from `seed` (sample j uses `seed + j`),
    /// times the configuration's `noise_scale`.
    fn noise(&self, b: usize, seed: u64) -> Result<[Tensor; 3]> {
        let k = self.cfg.horizon;
        let scale = self.cfg.noise_scale as f32;
        let device = self.device();
        let make = |c: Component| -> Result<Tensor> {
            let mut v = Vec::with_capacity(b * k * c.dim());
            for j in 0..b {
                let mut rng = CounterRng::from_seed(
                    seed.wrapping_add(j as u64)
                        .wrapping_mul(3)
                        .wrapping_add(c.index() as u64),
                );
                v.extend(rng.normals(k * c.dim()).into_iter().map(|x| x * scale));
            }
            Ok(Tensor::from_vec(v, (b, k, c.dim()), &device)?)
        };
        Ok([
            make(Component::Wrist3d)?,
            make(Component::Eef6d)?,
            make(Component::Gripper)?,
        ])
    }

    /// Chunks for a batch of observations.
    pub fn predict(
        &self,
        requests: &[ChunkRequest<'_>],
        normalizer: &Normalizer,
        seed: u64,
        with_wrist3d: bool,
    ) -> Result<Vec<PredictedChunk>> {
        self.predict_with(requests, &[], normalizer, seed, with_wrist3d)
    }

    /// [`BridgePolicy::predict`] with real-time chunking: `prev[j]` is request j's remainder of the previous
    /// chunk (or `None`), inpainted into the `{eef6d, gripper}` draw (SPEC §9, [`crate::policy::inpaint`]).
    /// `prev` is either empty or one entry per request; when no entry is `Some`, this is exactly
    /// [`BridgePolicy::predict`] (the same ops, bit for bit). The `wrist3d` draw is never inpainted.
    pub fn predict_with(
        &self,
        requests: &[ChunkRequest<'_>],
        prev: &[Option<PrevChunk<'_>>],
        normalizer: &Normalizer,
        seed: u64,
        with_wrist3d: bool,
    ) -> Result<Vec<PredictedChunk>> {
        if !prev.is_empty() && prev.len() != requests.len() {
            return Err(crate::error::ModelError::Shape {
                op: "predict_with",
                expected: format!("{} remainders (one per request) or none", requests.len()),
                got: format!("{}", prev.len()),
            });
        }
        // Before the prefix pass: a malformed remainder should cost nothing.
        for p in prev.iter().flatten() {
            p.validate(self.cfg.horizon)?;
        }
        let batch: Vec<(&[&[u8]], &str)> = requests.iter().map(|r| (r.views.as_slice(), r.prompt)).collect();
        let prefixes = self.prefixes(&batch)?;
        let mut ctx = self.context(&prefixes)?;
        let states: Vec<_> = requests.iter().map(|r| r.state).collect();
        self.attach_state(&mut ctx, &states)?;
        let b = requests.len();
        let exec: ComponentSet = [Component::Eef6d, Component::Gripper].into_iter().collect();
        let noise = self.noise(b, seed)?;
        let inpaint = if prev.iter().any(Option::is_some) {
            Some(Inpaint::from_prev(
                prev,
                self.cfg.horizon,
                normalizer,
                noise[0].dtype(),
                &self.device(),
            )?)
        } else {
            None
        };
        let x = match &inpaint {
            Some(p) => self.sample_inpainted(&ctx, &noise, exec, p)?,
            None => self.sample(&ctx, &noise, exec)?,
        };
        let w = if with_wrist3d {
            let noise = self.noise(b, seed.wrapping_add(0x5bd1_e995))?;
            Some(self.sample(&ctx, &noise, ComponentSet::single(Component::Wrist3d))?)
        } else {
            None
        };
        let rows = |t: &Tensor, j: usize, c: Component| -> Result<Vec<f64>> {
            let mut v: Vec<f64> = t
                .narrow(0, j, 1)?
                .flatten_all()?
                .to_vec1::<f32>()?
                .into_iter()
                .map(f64::from)
                .collect();
            normalizer
                .unnormalize(c, &mut v)
                .map_err(|e| crate::error::ModelError::Shape {
                    op: "unnormalize",
                    expected: c.to_string(),
                    got: e.to_string(),
                })?;
            Ok(v)
        };
        (0..b)
            .map(|j| {
                Ok(PredictedChunk {
                    eef6d: rows(&x[1], j, Component::Eef6d)?,
                    gripper: rows(&x[2], j, Component::Gripper)?,
                    wrist3d: w
                        .as_ref()
                        .map(|w| rows(&w[0], j, Component::Wrist3d))
                        .transpose()?,
                })
            })
            .collect()
    }
}
