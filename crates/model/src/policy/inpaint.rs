//! Real-time chunking as inpainting inside the sampler (SPEC §9; Black et al. 2025, "Real-Time Execution
//! of Action Chunking Flow Policies").
//!
//! While a robot executes chunk n, chunk n+1 is computed from a newer observation. The robot sends the
//! unexecuted remainder of chunk n ([`PrevChunk`]: m ≤ k rows, re-expressed in the new end-effector frame,
//! row j being step t+j+1 exactly like the new chunk's row j) and `delay` d, the steps that will execute
//! before the new chunk arrives. Those d steps cannot change any more, so the sampler pins them:
//!
//! - per step j a weight `w_j` ([`inpaint_weights`]): 1 for j < d; with [`InpaintMask::Soft`] the
//!   exponentially decaying guidance weights of Black et al. over the rest of the remainder,
//!   `c·(e^c − 1)/(e − 1)` with `c = (m − j)/(m − d + 1)` for d ≤ j < m; 0 from m on;
//! - at every τ of the Euler grid (1, 1 − 1/steps, …, 0), before the velocity is evaluated and once more at
//!   τ = 0, `x ← (1 − w)·x + w·(τ·ε + (1 − τ)·a_prev)`: the noisy version of the previous actions along the
//!   same flow path (`x_τ = τ·ε + (1 − τ)·a`, τ = 1 noise) with the draw's own noise ε.
//!
//! Steps with w = 1 therefore come back exactly as `a_prev` (normalized, then unnormalized), the free steps
//! are integrated by the model conditioned on them (they attend to the pinned tokens), and soft steps are
//! pulled towards the remainder at every step but finish wherever the last Euler step takes them. This is the
//! blending form of inpainting, not the paper's vector-Jacobian guidance, which would need a backward pass
//! through the expert per Euler step.
//!
//! ```
//! use bridgevla_model::policy::{InpaintMask, inpaint_weights};
//! // k = 4, a remainder of m = 3 rows, d = 1 step executes before the new chunk lands.
//! assert_eq!(inpaint_weights(4, 3, 1, InpaintMask::Hard), vec![1.0, 0.0, 0.0, 0.0]);
//! let soft = inpaint_weights(4, 3, 1, InpaintMask::Soft);
//! let w = |c: f64| c * (c.exp() - 1.0) / (std::f64::consts::E - 1.0);
//! assert_eq!(soft[0], 1.0);
//! assert!((soft[1] - w(2.0 / 3.0)).abs() < 1e-15 && (soft[2] - w(1.0 / 3.0)).abs() < 1e-15);
//! assert_eq!(soft[3], 0.0);
//! ```

use bridgevla_actions::{Component, Normalizer};
use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// How the remainder beyond the first `delay` steps is treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InpaintMask {
    /// Only the first `delay` steps are pinned; the rest of the chunk is free.
    #[default]
    Hard,
    /// The first `delay` steps are pinned and the rest of the remainder is pulled towards the previous
    /// actions with exponentially decaying weights.
    Soft,
}

impl InpaintMask {
    /// The spelling on the wire (`"hard"`, `"soft"`).
    pub fn name(self) -> &'static str {
        match self {
            InpaintMask::Hard => "hard",
            InpaintMask::Soft => "soft",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "hard" => Some(InpaintMask::Hard),
            "soft" => Some(InpaintMask::Soft),
            _ => None,
        }
    }
}

/// The unexecuted remainder of the previous chunk for one request, unnormalized and already in the current
/// end-effector frame (`W[t]⁻¹·W[t']·a`): `m` rows, row j is step t+j+1 (the new chunk's row j).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrevChunk<'a> {
    /// m×12, relative `eef6d` as in [`crate::policy::PredictedChunk::eef6d`].
    pub eef6d: &'a [f64],
    /// m×2, gripper (the thresholded 0/1 of a reply's `actions`, or raw values).
    pub gripper: &'a [f64],
    /// Steps that execute before the new chunk arrives; `delay ≤ m`.
    pub delay: usize,
    pub mask: InpaintMask,
}

impl PrevChunk<'_> {
    /// Checks the remainder against horizon `k` and returns m. Errors name `prev_actions` or `delay`.
    pub fn validate(&self, k: usize) -> Result<usize> {
        let bad = |op: &'static str, expected: String, got: String| ModelError::Shape { op, expected, got };
        if !self.eef6d.len().is_multiple_of(12) || !self.gripper.len().is_multiple_of(2) {
            return Err(bad(
                "prev_actions",
                "m×12 eef6d and m×2 gripper values".into(),
                format!("{} and {}", self.eef6d.len(), self.gripper.len()),
            ));
        }
        let m = self.eef6d.len() / 12;
        if self.gripper.len() / 2 != m {
            return Err(bad(
                "prev_actions",
                format!("{m}×2 gripper values to match {m} eef6d rows"),
                format!("{} rows", self.gripper.len() / 2),
            ));
        }
        if m == 0 || m > k {
            return Err(bad(
                "prev_actions",
                format!("1 to {k} rows (the horizon)"),
                format!("{m} rows"),
            ));
        }
        if let Some(i) = self.eef6d.iter().chain(self.gripper).position(|v| !v.is_finite()) {
            return Err(bad(
                "prev_actions",
                "finite values".into(),
                format!("a non-finite value at flat index {i}"),
            ));
        }
        if self.delay > m {
            return Err(bad(
                "delay",
                format!("at most the {m} rows of prev_actions"),
                format!("{}", self.delay),
            ));
        }
        Ok(m)
    }
}

/// The k per-step weights of one remainder of `m` rows with `delay` pinned steps (see the module docs).
pub fn inpaint_weights(k: usize, m: usize, delay: usize, mask: InpaintMask) -> Vec<f64> {
    let e1 = std::f64::consts::E - 1.0;
    (0..k)
        .map(|j| {
            if j < delay {
                1.0
            } else if j < m && mask == InpaintMask::Soft {
                let c = (m - j) as f64 / (m - delay + 1) as f64;
                c * (c.exp() - 1.0) / e1
            } else {
                0.0
            }
        })
        .collect()
}

/// The sampler's constraint for a batch of draws: normalized targets and per-step weights.
#[derive(Debug, Clone)]
pub struct Inpaint {
    /// Per component in suffix order, `(b, k, d_c)`: the normalized previous actions (zeros where the weight
    /// is 0, and for `wrist3d`, which real-time chunking never constrains).
    pub target: [Tensor; 3],
    /// `(b, k, 1)` in [0, 1]; a draw without a remainder has all zeros.
    pub weight: Tensor,
}

impl Inpaint {
    /// Builds the constraint for a batch of `prev.len()` draws of horizon `k` (each remainder validated and
    /// normalized with `normalizer`, the statistics the chunk is unnormalized with).
    pub fn from_prev(
        prev: &[Option<PrevChunk<'_>>],
        k: usize,
        normalizer: &Normalizer,
        dtype: DType,
        device: &Device,
    ) -> Result<Self> {
        let b = prev.len();
        let mut eef = vec![0f32; b * k * 12];
        let mut grip = vec![0f32; b * k * 2];
        let mut weight = vec![0f32; b * k];
        for (j, p) in prev.iter().enumerate() {
            let Some(p) = p else { continue };
            let m = p.validate(k)?;
            let norm = |c: Component, v: &[f64]| -> Result<Vec<f64>> {
                let mut v = v.to_vec();
                normalizer.normalize(c, &mut v).map_err(|e| ModelError::Shape {
                    op: "prev_actions",
                    expected: format!("{c} values the statistics can normalize"),
                    got: e.to_string(),
                })?;
                Ok(v)
            };
            for (dst, src) in eef[j * k * 12..].iter_mut().zip(norm(Component::Eef6d, p.eef6d)?) {
                *dst = src as f32;
            }
            for (dst, src) in grip[j * k * 2..]
                .iter_mut()
                .zip(norm(Component::Gripper, p.gripper)?)
            {
                *dst = src as f32;
            }
            for (dst, w) in weight[j * k..(j + 1) * k]
                .iter_mut()
                .zip(inpaint_weights(k, m, p.delay, p.mask))
            {
                *dst = w as f32;
            }
        }
        let t = |v: Vec<f32>, d: usize| -> Result<Tensor> {
            Ok(Tensor::from_vec(v, (b, k, d), device)?.to_dtype(dtype)?)
        };
        Ok(Inpaint {
            target: [Tensor::zeros((b, k, 6), dtype, device)?, t(eef, 12)?, t(grip, 2)?],
            weight: t(weight, 1)?,
        })
    }
}
