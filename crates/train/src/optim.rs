//! AdamW with checkpointable state, global-norm gradient clipping, gradient accumulation (SPEC §6:
//! openpi's defaults, β = (0.9, 0.95), ε = 1e-8, clip 1.0), and ZeRO-1 sharding of its state.
//!
//! Parameters are candle `Var`s held in f32 (the master weights); moments are f32 of the same shapes. The
//! update matches `torch.optim.AdamW` (decoupled weight decay `θ ← θ − lr·λ·θ` before the Adam step,
//! bias-corrected moments) — `tools/train/make_fixtures.py` records PyTorch's trajectory and
//! `tests/optim.rs` follows it. A parameter without a gradient this step is left alone, as in PyTorch.
//!
//! On the CPU each parameter is updated by one fused pass over its f32 storage ([`Kernel::Auto`]): weight
//! decay, both moments, bias correction and the step, writing the weight (in place, through candle's
//! `InplaceOp2`) and the moments (host vectors the optimizer owns) with no full-size temporary. It runs
//! the same f32 operations in the same order as the tensor-op path ([`Kernel::TensorOps`], what other
//! devices use), so the two give the same bits. The gradient norm reads the f32 gradients and
//! accumulates in f64 on the host, with no f64 copy of any gradient.
//!
//! **Sharding (ZeRO-1).** With a [`Shard`] of a world of N ranks, the optimizer keeps moments only for its
//! own share of the parameters ([`shard_ranges`]: contiguous in the sorted parameter order, balanced by
//! element count) and updates only those; the caller then exchanges the updated weights (the trainer
//! all-gathers them). Every rank holds the full reduced gradient, so the clipping norm is the global one.
//!
//! ```
//! use bridgevla_train::optim::{AdamW, AdamWConfig, Grads};
//! use candle_core::{Device, Tensor, Var};
//! let w = Var::from_tensor(&Tensor::new(&[1.0f32, -2.0], &Device::Cpu)?)?;
//! let mut opt = AdamW::new(vec![("w".into(), w.clone())], AdamWConfig { weight_decay: 0.0, ..Default::default() })?;
//! let loss = w.as_tensor().sqr()?.sum_all()?;
//! let grads = Grads::from_store(&loss.backward()?, opt.params());
//! opt.step(&grads, 0.1)?;
//! // The first Adam step moves each weight by lr against the sign of its gradient.
//! let got = w.as_tensor().to_vec1::<f32>()?;
//! assert!((got[0] - 0.9).abs() < 1e-6 && (got[1] + 1.9).abs() < 1e-6);
//! # Ok::<(), candle_core::Error>(())
//! ```

use std::cell::RefCell;
use std::collections::HashMap;
use std::ops::Range;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, Device, InplaceOp2, Layout, Result, Storage, Tensor, Var};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    #[serde(default = "default_beta1")]
    pub beta1: f64,
    #[serde(default = "default_beta2")]
    pub beta2: f64,
    #[serde(default = "default_eps")]
    pub eps: f64,
    #[serde(default = "default_weight_decay")]
    pub weight_decay: f64,
}

fn default_beta1() -> f64 {
    0.9
}
fn default_beta2() -> f64 {
    0.95
}
fn default_eps() -> f64 {
    1e-8
}
fn default_weight_decay() -> f64 {
    1e-10
}

impl Default for AdamWConfig {
    fn default() -> Self {
        AdamWConfig {
            beta1: default_beta1(),
            beta2: default_beta2(),
            eps: default_eps(),
            weight_decay: default_weight_decay(),
        }
    }
}

/// Gradients aligned with the optimizer's parameters (`None`: no gradient reached it).
#[derive(Debug, Clone)]
pub struct Grads(pub Vec<Option<Tensor>>);

impl Grads {
    pub fn from_store(store: &GradStore, params: &[(String, Var)]) -> Grads {
        Grads(
            params
                .iter()
                .map(|(_, v)| store.get(v.as_tensor()).cloned())
                .collect(),
        )
    }

    /// The global L2 norm over every gradient, accumulated in f64. CPU f32 gradients are read where they
    /// lie; others are summed on their device, with one transfer to the host at the end.
    pub fn global_norm(&self) -> Result<f64> {
        let mut sq = 0.0f64;
        let mut on_device: Option<Tensor> = None;
        for g in self.0.iter().flatten() {
            if let Some(s) = cpu_f32_sum_of_squares(g)? {
                sq += s;
                continue;
            }
            let s = g.to_dtype(DType::F64)?.sqr()?.sum_all()?;
            on_device = Some(match on_device {
                Some(acc) => (acc + s)?,
                None => s,
            });
        }
        if let Some(s) = on_device {
            sq += s.to_scalar::<f64>()?;
        }
        Ok(sq.sqrt())
    }

    pub fn scale(&self, factor: f64) -> Result<Grads> {
        Ok(Grads(
            self.0
                .iter()
                .map(|g| g.as_ref().map(|g| g.affine(factor, 0.0)).transpose())
                .collect::<Result<_>>()?,
        ))
    }

    /// Adds another micro-batch's gradients (gradient accumulation: the loss of each micro-batch is already
    /// divided by the global batch size, so the sum is the global batch's gradient).
    pub fn accumulate(&mut self, other: &Grads) -> Result<()> {
        for (a, b) in self.0.iter_mut().zip(&other.0) {
            *a = match (a.take(), b) {
                (Some(x), Some(y)) => Some((x + y)?),
                (x, None) => x,
                (None, Some(y)) => Some(y.clone()),
            };
        }
        Ok(())
    }
}

/// `Σ x²` in f64 of a contiguous f32 CPU tensor, read in place (None for any other tensor).
fn cpu_f32_sum_of_squares(t: &Tensor) -> Result<Option<f64>> {
    let (storage, layout) = t.storage_and_layout();
    let (Storage::Cpu(CpuStorage::F32(data)), Some((start, end))) = (&*storage, layout.contiguous_offsets())
    else {
        return Ok(None);
    };
    Ok(Some(sum_of_squares(&data[start..end])))
}

/// `Σ x²` in f64 over eight independent lanes (so that the loop vectorises; the order is fixed, so the
/// result is too).
pub fn sum_of_squares(x: &[f32]) -> f64 {
    const LANES: usize = 8;
    let mut acc = [0.0f64; LANES];
    let chunks = x.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v as f64 * v as f64;
        }
    }
    for (a, &v) in acc.iter_mut().zip(rest) {
        *a += v as f64 * v as f64;
    }
    acc.iter().sum()
}

/// What one call to [`AdamW::step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// False when the gradients were not finite and the update was skipped.
    pub applied: bool,
}

/// Which code updates the weights.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Kernel {
    /// The fused in-place pass for f32 parameters on the CPU, the tensor ops elsewhere.
    #[default]
    Auto,
    /// candle tensor ops everywhere (what non-CPU devices run; the fused pass is tested against it).
    TensorOps,
}

/// This process's place among the ranks that share the optimizer state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub rank: usize,
    pub world_size: usize,
}

impl Shard {
    /// One process holds the whole state.
    pub const WHOLE: Shard = Shard {
        rank: 0,
        world_size: 1,
    };
}

/// How an [`AdamW`] is set up besides its hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AdamWOptions {
    pub shard: Shard,
    pub kernel: Kernel,
}

impl Default for AdamWOptions {
    fn default() -> Self {
        AdamWOptions {
            shard: Shard::WHOLE,
            kernel: Kernel::Auto,
        }
    }
}

/// The parameter indices each of `world_size` ranks owns, given the parameters' element counts in their
/// sorted order: contiguous ranges, in rank order, covering every parameter exactly once. Parameter `i`
/// goes to the rank whose equal share `[r·T/N, (r+1)·T/N)` of the `T` elements holds its midpoint, so
/// every rank's count is within one parameter of `T/N` (a rank may own none when one parameter is large).
pub fn shard_ranges(sizes: &[usize], world_size: usize) -> Vec<Range<usize>> {
    let world = world_size.max(1);
    let total: u128 = sizes.iter().map(|&n| n as u128).sum::<u128>().max(1);
    let mut before = 0u128;
    let owners: Vec<usize> = sizes
        .iter()
        .map(|&n| {
            let mid2 = 2 * before + n as u128; // twice the midpoint, to stay in integers
            before += n as u128;
            ((mid2 * world as u128 / (2 * total)) as usize).min(world - 1)
        })
        .collect();
    let mut ranges = Vec::with_capacity(world);
    let mut start = 0;
    for r in 0..world {
        let end = start + owners[start..].iter().take_while(|&&o| o == r).count();
        ranges.push(start..end);
        start = end;
    }
    ranges
}

/// One parameter's first and second moments: host vectors that the fused CPU pass writes in place, or
/// tensors on the parameter's device for the tensor-op path.
enum Moments {
    Host { m: Vec<f32>, v: Vec<f32> },
    Tensors { m: Tensor, v: Tensor },
}

impl Moments {
    fn zeros(var: &Var, kernel: Kernel) -> Result<Self> {
        let host = kernel == Kernel::Auto && var.device().is_cpu() && var.dtype() == DType::F32;
        Ok(if host {
            let n = var.elem_count();
            Moments::Host {
                m: vec![0.0; n],
                v: vec![0.0; n],
            }
        } else {
            let z = var.as_tensor().zeros_like()?.to_dtype(DType::F32)?;
            Moments::Tensors { m: z.clone(), v: z }
        })
    }

    fn tensors(&self, shape: &[usize]) -> Result<(Tensor, Tensor)> {
        match self {
            Moments::Host { m, v } => Ok((
                Tensor::from_slice(m, shape, &Device::Cpu)?,
                Tensor::from_slice(v, shape, &Device::Cpu)?,
            )),
            Moments::Tensors { m, v } => Ok((m.clone(), v.clone())),
        }
    }

    fn set(&mut self, m_new: &Tensor, v_new: &Tensor) -> Result<()> {
        match self {
            Moments::Host { m, v } => {
                *m = m_new.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
                *v = v_new.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
            }
            Moments::Tensors { m, v } => {
                *m = m_new.to_dtype(DType::F32)?;
                *v = v_new.to_dtype(DType::F32)?;
            }
        }
        Ok(())
    }
}

/// The f32 constants of one update, cast from f64 exactly as candle's `affine` casts its arguments.
#[derive(Debug, Clone, Copy)]
struct UpdateConsts {
    /// The clipping factor.
    scale: f32,
    beta1: f32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    /// `1 − lr·λ`.
    decay: f32,
    inv_bias1: f32,
    inv_bias2: f32,
    eps: f32,
    lr: f32,
}

/// candle's CPU `affine`, `x·mul + add` (the `+ 0.0` it adds turns a −0 into +0: kept for the same bits).
#[inline(always)]
fn affine(x: f32, mul: f32, add: f32) -> f32 {
    x * mul + add
}

/// One AdamW update of a parameter in one pass: `theta`, `m`, `v` in place from the gradient `g`. Each
/// line is one tensor op of [`AdamW`]'s tensor-op path, in its order.
fn adamw_slices(c: &UpdateConsts, theta: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
    for (((t, m), v), &g) in theta.iter_mut().zip(m).zip(v).zip(g) {
        let g = affine(g, c.scale, 0.0);
        *m = affine(*m, c.beta1, 0.0) + affine(g, c.one_minus_beta1, 0.0);
        *v = affine(*v, c.beta2, 0.0) + affine(g * g, c.one_minus_beta2, 0.0);
        let decayed = affine(*t, c.decay, 0.0);
        let denom = affine(*v, c.inv_bias2, 0.0).sqrt() + c.eps;
        let update = affine(*m, c.inv_bias1, 0.0) / denom;
        *t = decayed - affine(update, c.lr, 0.0);
    }
}

/// The fused update as an in-place op on the weight, reading the gradient; the moments are the
/// optimizer's own vectors, lent for the call.
struct FusedAdamW<'a> {
    consts: UpdateConsts,
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
}

impl InplaceOp2 for FusedAdamW<'_> {
    fn name(&self) -> &'static str {
        "bridgevla-adamw"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let (CpuStorage::F32(theta), CpuStorage::F32(g)) = (s1, s2) else {
            candle_core::bail!("{}: the weight and its gradient must be f32", self.name());
        };
        let (Some((t0, t1)), Some((g0, g1))) = (l1.contiguous_offsets(), l2.contiguous_offsets()) else {
            candle_core::bail!("{}: the weight and its gradient must be contiguous", self.name());
        };
        let (mut m, mut v) = (self.m.borrow_mut(), self.v.borrow_mut());
        let n = t1 - t0;
        if g1 - g0 != n || m.len() != n || v.len() != n {
            candle_core::bail!(
                "{}: weight of {n} values, gradient of {}, moments of {} and {}",
                self.name(),
                g1 - g0,
                m.len(),
                v.len()
            );
        }
        adamw_slices(&self.consts, &mut theta[t0..t1], &mut m, &mut v, &g[g0..g1]);
        Ok(())
    }
}

pub struct AdamW {
    config: AdamWConfig,
    params: Vec<(String, Var)>,
    shard: Shard,
    /// The parameters (indices into `params`) whose moments this rank keeps and updates.
    owned: Range<usize>,
    /// The moments of the owned parameters, in order.
    moments: Vec<Moments>,
    steps: u64,
}

impl AdamW {
    /// The whole state in this process, updated by the fused pass where it applies.
    pub fn new(params: Vec<(String, Var)>, config: AdamWConfig) -> Result<Self> {
        Self::with_options(params, config, AdamWOptions::default())
    }

    /// `params` are sorted by name so that state files, reductions and shards have one order everywhere.
    pub fn with_options(
        mut params: Vec<(String, Var)>,
        config: AdamWConfig,
        options: AdamWOptions,
    ) -> Result<Self> {
        let AdamWOptions { shard, kernel } = options;
        if shard.world_size == 0 || shard.rank >= shard.world_size {
            candle_core::bail!("optimizer shard {} of {}", shard.rank, shard.world_size);
        }
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let sizes: Vec<usize> = params.iter().map(|(_, v)| v.elem_count()).collect();
        let owned = shard_ranges(&sizes, shard.world_size)[shard.rank].clone();
        let moments = params[owned.clone()]
            .iter()
            .map(|(_, v)| Moments::zeros(v, kernel))
            .collect::<Result<_>>()?;
        Ok(AdamW {
            config,
            params,
            shard,
            owned,
            moments,
            steps: 0,
        })
    }

    pub fn params(&self) -> &[(String, Var)] {
        &self.params
    }

    pub fn shard(&self) -> Shard {
        self.shard
    }

    /// Every rank's parameter indices ([`shard_ranges`] of this optimizer's parameters).
    pub fn shard_ranges(&self) -> Vec<Range<usize>> {
        let sizes: Vec<usize> = self.params.iter().map(|(_, v)| v.elem_count()).collect();
        shard_ranges(&sizes, self.shard.world_size)
    }

    /// The parameters this rank keeps moments for and updates.
    pub fn owned(&self) -> Range<usize> {
        self.owned.clone()
    }

    /// Updates applied so far (skipped steps do not count).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One update with learning rate `lr`, gradients clipped to global norm `max_norm` when given.
    pub fn step_clipped(&mut self, grads: &Grads, lr: f64, max_norm: Option<f64>) -> Result<StepReport> {
        let grad_norm = grads.global_norm()?;
        if !grad_norm.is_finite() {
            return Ok(StepReport {
                grad_norm,
                applied: false,
            });
        }
        let scale = match max_norm {
            // PyTorch's clip_grad_norm_: scale by max_norm / (norm + 1e-6) when that is below one.
            Some(max) if grad_norm > max => max / (grad_norm + 1e-6),
            _ => 1.0,
        };
        self.apply(grads, lr, scale)?;
        Ok(StepReport {
            grad_norm,
            applied: true,
        })
    }

    /// One update without clipping.
    pub fn step(&mut self, grads: &Grads, lr: f64) -> Result<StepReport> {
        self.step_clipped(grads, lr, None)
    }

    fn apply(&mut self, grads: &Grads, lr: f64, scale: f64) -> Result<()> {
        self.steps += 1;
        let c = self.config;
        let t = self.steps as i32;
        let bias1 = 1.0 - c.beta1.powi(t);
        let bias2 = 1.0 - c.beta2.powi(t);
        let consts = UpdateConsts {
            scale: scale as f32,
            beta1: c.beta1 as f32,
            one_minus_beta1: (1.0 - c.beta1) as f32,
            beta2: c.beta2 as f32,
            one_minus_beta2: (1.0 - c.beta2) as f32,
            decay: (1.0 - lr * c.weight_decay) as f32,
            inv_bias1: (1.0 / bias1) as f32,
            inv_bias2: (1.0 / bias2) as f32,
            eps: c.eps as f32,
            lr: lr as f32,
        };
        for (i, moments) in self.owned.clone().zip(self.moments.iter_mut()) {
            let Some(g) = grads.0.get(i).and_then(Option::as_ref) else {
                continue;
            };
            let var = &self.params[i].1;
            match moments {
                Moments::Host { m, v } => {
                    let g = g.to_dtype(DType::F32)?.contiguous()?;
                    var.as_tensor().inplace_op2(
                        &g,
                        &FusedAdamW {
                            consts,
                            m: RefCell::new(m),
                            v: RefCell::new(v),
                        },
                    )?;
                }
                Moments::Tensors { m, v } => {
                    let g = g.to_dtype(DType::F32)?.affine(scale, 0.0)?;
                    let m_new = ((&*m * c.beta1)? + (&g * (1.0 - c.beta1))?)?;
                    let v_new = ((&*v * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
                    let theta = var.as_tensor().to_dtype(DType::F32)?;
                    let decayed = (&theta * (1.0 - lr * c.weight_decay))?;
                    let denom = ((&v_new / bias2)?.sqrt()? + c.eps)?;
                    let update = ((&m_new / bias1)? / denom)?;
                    let new = (decayed - (update * lr)?)?;
                    var.set(&new.to_dtype(var.dtype())?)?;
                    *m = m_new;
                    *v = v_new;
                }
            }
        }
        Ok(())
    }

    /// The moments this rank keeps, as named tensors (`m.<param>`, `v.<param>`) for the checkpoint.
    pub fn state_tensors(&self) -> Result<HashMap<String, Tensor>> {
        let mut out = HashMap::new();
        for (i, moments) in self.owned.clone().zip(&self.moments) {
            let (name, var) = &self.params[i];
            let (m, v) = moments.tensors(var.dims())?;
            out.insert(format!("m.{name}"), m);
            out.insert(format!("v.{name}"), v);
        }
        Ok(out)
    }

    /// This rank's moments as one buffer: `m` then `v` of each owned parameter, in order.
    pub fn flat_state(&self) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        for moments in &self.moments {
            match moments {
                Moments::Host { m, v } => {
                    out.extend_from_slice(m);
                    out.extend_from_slice(v);
                }
                Moments::Tensors { m, v } => {
                    out.extend(m.flatten_all()?.to_vec1::<f32>()?);
                    out.extend(v.flatten_all()?.to_vec1::<f32>()?);
                }
            }
        }
        Ok(out)
    }

    /// The length of every rank's [`AdamW::flat_state`], in rank order.
    pub fn flat_state_lens(&self) -> Vec<usize> {
        self.shard_ranges()
            .into_iter()
            .map(|r| 2 * self.params[r].iter().map(|(_, v)| v.elem_count()).sum::<usize>())
            .collect()
    }

    /// The whole optimizer's named moments (as [`AdamW::state_tensors`] of an unsharded one) from the
    /// concatenation of every rank's [`AdamW::flat_state`] in rank order, on the CPU.
    pub fn state_from_flat(&self, all: &[f32]) -> Result<HashMap<String, Tensor>> {
        let want: usize = self.flat_state_lens().iter().sum();
        if all.len() != want {
            candle_core::bail!(
                "gathered optimizer state of {} values, expected {want}",
                all.len()
            );
        }
        let mut out = HashMap::new();
        let mut offset = 0;
        // Rank order is parameter order: the ranges are contiguous and in order.
        for (name, var) in &self.params {
            let n = var.elem_count();
            for kind in ["m", "v"] {
                let t = Tensor::from_slice(&all[offset..offset + n], var.dims(), &Device::Cpu)?;
                out.insert(format!("{kind}.{name}"), t);
                offset += n;
            }
        }
        Ok(out)
    }

    /// Restores the moments of the parameters this rank owns (others in `tensors` are ignored, so a full
    /// state file serves every shard) and the step count written by [`AdamW::state_tensors`].
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, steps: u64) -> Result<()> {
        for (i, moments) in self.owned.clone().zip(self.moments.iter_mut()) {
            let (name, var) = &self.params[i];
            let mut pair = Vec::with_capacity(2);
            for kind in ["m", "v"] {
                let key = format!("{kind}.{name}");
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| candle_core::Error::Msg(format!("optimizer state lacks {key}")))?;
                if t.dims() != var.dims() {
                    candle_core::bail!(
                        "optimizer state {key}: shape {:?}, parameter has {:?}",
                        t.dims(),
                        var.dims()
                    );
                }
                pair.push(t.to_device(var.device())?);
            }
            moments.set(&pair[0], &pair[1])?;
        }
        self.steps = steps;
        Ok(())
    }
}

/// An exponential moving average of the parameters (optional in the recipes).
pub struct Ema {
    decay: f64,
    shadow: Vec<Tensor>,
}

impl Ema {
    pub fn new(params: &[(String, Var)], decay: f64) -> Result<Self> {
        Ok(Ema {
            decay,
            shadow: params
                .iter()
                .map(|(_, v)| v.as_tensor().copy())
                .collect::<Result<_>>()?,
        })
    }

    pub fn update(&mut self, params: &[(String, Var)]) -> Result<()> {
        for (s, (_, v)) in self.shadow.iter_mut().zip(params) {
            *s = ((&*s * self.decay)? + (v.as_tensor() * (1.0 - self.decay))?)?;
        }
        Ok(())
    }

    pub fn tensors(&self) -> &[Tensor] {
        &self.shadow
    }

    pub fn load(&mut self, shadow: Vec<Tensor>) {
        self.shadow = shadow;
    }
}
