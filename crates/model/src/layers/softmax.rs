//! Softmax over the last dimension, `exp(x − max) / Σ exp(x − max)`.
//!
//! Shapes: `(..., n) -> (..., n)`. The max is detached: the shift leaves the value unchanged and
//! its true gradient is exactly zero, so detaching only saves work. A row must hold at least one
//! finite entry (an all −∞ row is NaN, as in torch).
//!
//! ```
//! use bridgevla_model::layers::softmax_last_dim;
//! use candle_core::{Device, Tensor};
//! let p = softmax_last_dim(&Tensor::new(&[[0f32, f32::NEG_INFINITY]], &Device::Cpu)?)?;
//! assert_eq!(p.to_vec2::<f32>()?, vec![vec![1.0, 0.0]]);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{D, Result, Tensor};

use super::is_tracked;

/// Softmax over the last dimension; fused when untracked, differentiable composite otherwise.
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if is_tracked(x) {
        softmax_composite(x)
    } else {
        candle_nn::ops::softmax_last_dim(&x.contiguous()?)
    }
}

/// The composite form, always differentiable.
pub fn softmax_composite(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}
