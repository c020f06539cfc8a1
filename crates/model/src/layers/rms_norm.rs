//! RMSNorm `y = x / sqrt(mean(x²) + eps) · w` over the last dimension (Qwen2RMSNorm).
//!
//! Shapes: `x: (..., d)`, `w: (d) -> (..., d)`. Fused candle kernel when nothing is tracked,
//! composite (differentiable) form otherwise; both compute in the input dtype (f32 here).
//!
//! ```
//! use bridgevla_model::layers::rms_norm::rms_norm;
//! use candle_core::{Device, Tensor};
//! let x = Tensor::new(&[[3f32, 4.]], &Device::Cpu)?;
//! let w = Tensor::new(&[1f32, 2.], &Device::Cpu)?;
//! let y = rms_norm(&x, &w, 0.0)?.to_vec2::<f32>()?;
//! let r = (12.5f32).sqrt();
//! assert!((y[0][0] - 3. / r).abs() < 1e-6 && (y[0][1] - 8. / r).abs() < 1e-6);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{D, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::is_tracked;

/// RMSNorm over the last dimension, differentiable whenever `x` or `w` is tracked.
pub fn rms_norm(x: &Tensor, w: &Tensor, eps: f64) -> Result<Tensor> {
    // The fused kernel has no f64 version either.
    if is_tracked(x) || is_tracked(w) || x.dtype() == candle_core::DType::F64 {
        rms_norm_composite(x, w, eps)
    } else {
        candle_nn::ops::rms_norm(&x.contiguous()?, w, eps as f32)
    }
}

/// The composite form, always differentiable (also used as the reference in tests).
pub fn rms_norm_composite(x: &Tensor, w: &Tensor, eps: f64) -> Result<Tensor> {
    let ms = x.sqr()?.mean_keepdim(D::Minus1)?;
    let inv = (ms + eps)?.sqrt()?.recip()?;
    x.broadcast_mul(&inv)?.broadcast_mul(w)
}

/// An RMSNorm layer with the checkpoint's `weight` (d); a fresh weight is all ones.
#[derive(Debug, Clone)]
pub struct RmsNorm {
    weight: Tensor,
    eps: f64,
}

impl RmsNorm {
    pub fn new(vb: VarBuilder, dim: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.))?,
            eps,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        rms_norm(x, &self.weight, self.eps)
    }
}
