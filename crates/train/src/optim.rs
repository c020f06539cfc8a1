//! AdamW with checkpointable state, global-norm gradient clipping, and gradient accumulation (SPEC §6:
//! openpi's defaults, β = (0.9, 0.95), ε = 1e-8, clip 1.0).
//!
//! Parameters are candle `Var`s held in f32 (the master weights); moments are f32 tensors of the same
//! shapes. The update matches `torch.optim.AdamW` (decoupled weight decay `θ ← θ − lr·λ·θ` before the Adam
//! step, bias-corrected moments) — `tools/train/make_fixtures.py` records PyTorch's trajectory and
//! `tests/optim.rs` follows it. A parameter without a gradient this step is left alone, as in PyTorch.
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

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var};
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

    /// The global L2 norm over every gradient (f64).
    pub fn global_norm(&self) -> Result<f64> {
        let mut sq = 0.0f64;
        for g in self.0.iter().flatten() {
            sq += g.to_dtype(DType::F64)?.sqr()?.sum_all()?.to_scalar::<f64>()?;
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

/// What one call to [`AdamW::step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// False when the gradients were not finite and the update was skipped.
    pub applied: bool,
}

pub struct AdamW {
    config: AdamWConfig,
    params: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    steps: u64,
}

impl AdamW {
    /// `params` are sorted by name so that state files and reductions have one order everywhere.
    pub fn new(mut params: Vec<(String, Var)>, config: AdamWConfig) -> Result<Self> {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |v: &Var| v.as_tensor().zeros_like()?.to_dtype(DType::F32);
        let m = params.iter().map(|(_, v)| zeros(v)).collect::<Result<_>>()?;
        let v = params.iter().map(|(_, v)| zeros(v)).collect::<Result<_>>()?;
        Ok(AdamW {
            config,
            params,
            m,
            v,
            steps: 0,
        })
    }

    pub fn params(&self) -> &[(String, Var)] {
        &self.params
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
        for (i, (_, var)) in self.params.iter().enumerate() {
            let Some(g) = grads.0.get(i).and_then(Option::as_ref) else {
                continue;
            };
            let g = g.to_dtype(DType::F32)?.affine(scale, 0.0)?;
            let m = ((&self.m[i] * c.beta1)? + (&g * (1.0 - c.beta1))?)?;
            let v = ((&self.v[i] * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
            let theta = var.as_tensor().to_dtype(DType::F32)?;
            let decayed = (&theta * (1.0 - lr * c.weight_decay))?;
            let denom = ((&v / bias2)?.sqrt()? + c.eps)?;
            let update = ((&m / bias1)? / denom)?;
            let new = (decayed - (update * lr)?)?;
            var.set(&new.to_dtype(var.dtype())?)?;
            self.m[i] = m;
            self.v[i] = v;
        }
        Ok(())
    }

    /// Moments as named tensors (`m.<param>`, `v.<param>`) for the checkpoint.
    pub fn state_tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            out.insert(format!("m.{name}"), self.m[i].clone());
            out.insert(format!("v.{name}"), self.v[i].clone());
        }
        out
    }

    /// Restores moments and the step count written by [`AdamW::state_tensors`].
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, steps: u64) -> Result<()> {
        for (i, (name, var)) in self.params.iter().enumerate() {
            for (kind, slot) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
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
                *slot = t.to_dtype(DType::F32)?;
            }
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
