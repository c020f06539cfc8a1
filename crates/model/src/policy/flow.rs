//! Flow matching over the action suffix (SPEC §5), openpi's convention: `x_τ = τ·ε + (1 − τ)·a`, target
//! `u = ε − a`, τ = 1 is pure noise; inference integrates from τ = 1 with Δτ = −1/steps (the paper's
//! "Δτ = 0.2" for 5 steps, whose τ runs the other way).
//!
//! [`SuffixModel`] holds the action tokens and the expert and works on a prefix already run through the
//! LLM (its per-layer K/V), so that training computes the prefix once for `kv_repeat` draws and inference
//! reuses it for every Euler step.

use bridgevla_actions::{Component, ComponentSet};
use candle_core::{DType, Result, Tensor};
use candle_nn::VarBuilder;

use super::expert::{ActionExpert, ExpertDims};
use super::inpaint::Inpaint;
use super::suffix::{ActionTokens, SuffixAttention, entry_mask, suffix_mask, suffix_rope};
use crate::qwen2_5_vl::mrope::MRope;
use crate::qwen2_5_vl::text::LayerKv;

/// A prefix ready for the suffix: per-layer K/V `(b, kv_heads, p, d)`, which tokens are real, and where
/// the suffix's positions start.
#[derive(Debug, Clone)]
pub struct PrefixContext {
    pub kv: Vec<LayerKv>,
    pub valid: Vec<Vec<bool>>,
    pub next_position: Vec<u32>,
    /// `(b, STATE_DIM + 1)`: each sample's proprioceptive state and a 1, or zeros where it has none;
    /// `None` when the policy takes no state.
    pub state: Option<Tensor>,
}

impl PrefixContext {
    pub fn batch(&self) -> usize {
        self.valid.len()
    }

    /// Each sample repeated `r` times (sample-major: draw `j·r + i` is sample j's i-th repeat). The copy is
    /// an `index_select`, so gradients of every repeat flow back into the one prefix.
    pub fn repeat(&self, r: usize) -> Result<PrefixContext> {
        if r == 1 {
            return Ok(self.clone());
        }
        let b = self.batch();
        let idx: Vec<u32> = (0..b as u32).flat_map(|j| std::iter::repeat_n(j, r)).collect();
        let device = self
            .kv
            .first()
            .map(|kv| kv.k.device().clone())
            .unwrap_or(candle_core::Device::Cpu);
        let idx = Tensor::new(idx.as_slice(), &device)?;
        let kv = self
            .kv
            .iter()
            .map(|l| {
                Ok(LayerKv {
                    k: l.k.index_select(&idx, 0)?,
                    v: l.v.index_select(&idx, 0)?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(PrefixContext {
            kv,
            valid: repeat_each(&self.valid, r),
            next_position: repeat_each(&self.next_position, r),
            state: self.state.as_ref().map(|s| s.index_select(&idx, 0)).transpose()?,
        })
    }
}

fn repeat_each<T: Clone>(v: &[T], r: usize) -> Vec<T> {
    v.iter().flat_map(|x| std::iter::repeat_n(x.clone(), r)).collect()
}

/// Per-draw losses and per-component sums for logging.
#[derive(Debug, Clone)]
pub struct FlowLoss {
    /// `(draws)`: mean squared error over each draw's valid entries (0 where a draw has none).
    pub per_draw: Tensor,
    /// Σ squared error and number of entries, per component in suffix order.
    pub per_component: [(f64, f64); 3],
}

/// The action expert with its suffix layers.
#[derive(Debug, Clone)]
pub struct SuffixModel {
    pub tokens: ActionTokens,
    pub expert: ActionExpert,
    pub attention: SuffixAttention,
    mrope: MRope,
}

impl SuffixModel {
    /// `mrope` is the LLM's (the suffix continues its positions); `state`: the tokens take a
    /// proprioceptive state.
    pub fn new(
        vb: VarBuilder,
        dims: ExpertDims,
        horizon: usize,
        attention: SuffixAttention,
        mrope: MRope,
        state: bool,
    ) -> Result<Self> {
        Ok(SuffixModel {
            tokens: ActionTokens::new(vb.clone(), dims.width, horizon, state)?,
            expert: ActionExpert::new(vb.pp("expert"), dims)?,
            attention,
            mrope,
        })
    }

    pub fn horizon(&self) -> usize {
        self.tokens.horizon()
    }

    /// Predicted velocities `(b, k, d_c)` for noisy actions `x` at times `tau: (b)`; `present` are the
    /// blocks of each draw (absent ones must be zeros in `x`).
    pub fn velocity(
        &self,
        ctx: &PrefixContext,
        x: &[Tensor; 3],
        tau: &Tensor,
        present: &[ComponentSet],
    ) -> Result<[Tensor; 3]> {
        let device = tau.device();
        let k = self.horizon();
        let tokens = self.tokens.embed(x, tau, ctx.state.as_ref())?;
        let mask = suffix_mask(&ctx.valid, present, k, self.attention, device)?;
        let rope = suffix_rope(&self.mrope, &ctx.next_position, k, device)?;
        let h = self.expert.forward(&tokens, &ctx.kv, &rope, &mask)?;
        self.tokens.project_out(&h)
    }

    /// Flow-matching loss of a batch of draws. `actions`, `noise`: `(b, k, d_c)` (normalized; components a
    /// draw lacks may hold anything), `is_pad[j]`: k flags, `targets[j]`: the draw's target set, `tau: (b)`.
    pub fn flow_loss(
        &self,
        ctx: &PrefixContext,
        actions: &[Tensor; 3],
        noise: &[Tensor; 3],
        tau: &Tensor,
        is_pad: &[Vec<bool>],
        targets: &[ComponentSet],
    ) -> Result<FlowLoss> {
        let device = tau.device();
        let t = tau.reshape((tau.dim(0)?, 1, 1))?;
        let masks: Vec<Tensor> = Component::ALL
            .iter()
            .map(|&c| entry_mask(c, targets, is_pad, tau.dtype(), device))
            .collect::<Result<_>>()?;
        let mut x_t = Vec::with_capacity(3);
        let mut u = Vec::with_capacity(3);
        for i in 0..3 {
            // Absent blocks are fed zeros.
            let present = block_mask(Component::ALL[i], targets, tau.dtype(), device)?;
            let x = (t.broadcast_mul(&noise[i])? + (1.0 - &t)?.broadcast_mul(&actions[i])?)?;
            x_t.push(x.broadcast_mul(&present)?);
            u.push((&noise[i] - &actions[i])?);
        }
        let v = self.velocity(
            ctx,
            &[x_t[0].clone(), x_t[1].clone(), x_t[2].clone()],
            tau,
            targets,
        )?;
        let mut sq_sum: Option<Tensor> = None;
        let mut count: Option<Tensor> = None;
        let mut per_component = [(0.0, 0.0); 3];
        for i in 0..3 {
            let err = ((&v[i] - &u[i])?.sqr()? * &masks[i])?.sum((1, 2))?; // (b)
            let n = masks[i].sum((1, 2))?;
            per_component[i] = (
                err.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?,
                n.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?,
            );
            sq_sum = Some(match sq_sum {
                Some(s) => (s + err)?,
                None => err,
            });
            count = Some(match count {
                Some(c) => (c + n)?,
                None => n,
            });
        }
        let (sq_sum, count) = (
            sq_sum.expect("three components"),
            count.expect("three components"),
        );
        let per_draw = (sq_sum / count.maximum(1.0)?)?;
        Ok(FlowLoss {
            per_draw,
            per_component,
        })
    }

    /// Euler integration from `noise` at τ = 1 to τ = 0 in `steps` steps, with only `targets` present.
    pub fn sample(
        &self,
        ctx: &PrefixContext,
        noise: &[Tensor; 3],
        targets: ComponentSet,
        steps: usize,
    ) -> Result<[Tensor; 3]> {
        self.integrate(ctx, noise, targets, steps, None)
    }

    /// [`SuffixModel::sample`] with real-time chunking's inpainting (see [`crate::policy::inpaint`]): at
    /// every τ of the grid, and once more at τ = 0, `x ← (1 − w)·x + w·(τ·ε + (1 − τ)·target)` on the present
    /// blocks, so steps with w = 1 come back exactly as the target.
    pub fn sample_inpainted(
        &self,
        ctx: &PrefixContext,
        noise: &[Tensor; 3],
        targets: ComponentSet,
        steps: usize,
        inpaint: &Inpaint,
    ) -> Result<[Tensor; 3]> {
        self.integrate(ctx, noise, targets, steps, Some(inpaint))
    }

    fn integrate(
        &self,
        ctx: &PrefixContext,
        noise: &[Tensor; 3],
        targets: ComponentSet,
        steps: usize,
        inpaint: Option<&Inpaint>,
    ) -> Result<[Tensor; 3]> {
        let device = noise[0].device();
        let b = ctx.batch();
        let present = vec![targets; b];
        let keep: Vec<Tensor> = Component::ALL
            .iter()
            .map(|&c| block_mask(c, &present, noise[0].dtype(), device))
            .collect::<Result<_>>()?;
        // Per block `(w, 1 − w)`, both `(b, k, 1)`, zero on absent blocks so that they stay zeros.
        let weights: Option<Vec<(Tensor, Tensor)>> = inpaint
            .map(|p| {
                keep.iter()
                    .map(|m| {
                        let w = p.weight.broadcast_mul(m)?;
                        let rest = (1.0 - &w)?;
                        Ok((w, rest))
                    })
                    .collect::<Result<_>>()
            })
            .transpose()?;
        // `(1 − w)·x + w·pinned` rather than `x + w·(pinned − x)`: with w ∈ {0, 1} it returns either side
        // exactly, so pinned steps equal the target bit for bit at τ = 0 and free ones are untouched.
        let pin = |x: &mut Vec<Tensor>, tau: f64| -> Result<()> {
            let (Some(p), Some(w)) = (inpaint, weights.as_ref()) else {
                return Ok(());
            };
            for i in 0..3 {
                let pinned = ((&noise[i] * tau)? + (&p.target[i] * (1.0 - tau))?)?;
                x[i] = (x[i].broadcast_mul(&w[i].1)? + pinned.broadcast_mul(&w[i].0)?)?;
            }
            Ok(())
        };
        let mut x: Vec<Tensor> = (0..3)
            .map(|i| noise[i].broadcast_mul(&keep[i]))
            .collect::<Result<_>>()?;
        let dt = -1.0 / steps as f64;
        for s in 0..steps {
            let t = 1.0 + dt * s as f64;
            pin(&mut x, t)?;
            let tau = Tensor::full(t, b, device)?.to_dtype(noise[0].dtype())?;
            let v = self.velocity(ctx, &[x[0].clone(), x[1].clone(), x[2].clone()], &tau, &present)?;
            for i in 0..3 {
                x[i] = (&x[i] + (v[i].broadcast_mul(&keep[i])? * dt)?)?;
            }
        }
        pin(&mut x, 0.0)?;
        Ok([x[0].clone(), x[1].clone(), x[2].clone()])
    }
}

/// `(b, 1, 1)` of 1 where the component's block is present in draw j.
fn block_mask(
    c: Component,
    present: &[ComponentSet],
    dtype: DType,
    device: &candle_core::Device,
) -> Result<Tensor> {
    let v: Vec<f32> = present
        .iter()
        .map(|s| if s.contains(c) { 1.0 } else { 0.0 })
        .collect();
    Tensor::from_vec(v, (present.len(), 1, 1), device)?.to_dtype(dtype)
}
