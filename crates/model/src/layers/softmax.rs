//! Softmax over the last dimension, `exp(x − max) / Σ exp(x − max)`.
//!
//! Shapes: `(..., n) -> (..., n)`. The max is detached: the shift leaves the value unchanged and
//! its true gradient is exactly zero, so detaching only saves work. A row must hold at least one
//! finite entry (an all −∞ row is NaN, as in torch).
//!
//! Tracked inputs on the CPU (f32, f64) go through [`SoftmaxLastDim`], one fused pass per row with
//! its own fused backward `∂x = y ⊙ (g − Σ g ⊙ y)`; elsewhere (CUDA) through the composite form.
//!
//! ```
//! use bridgevla_model::layers::softmax_last_dim;
//! use candle_core::{Device, Tensor};
//! let p = softmax_last_dim(&Tensor::new(&[[0f32, f32::NEG_INFINITY]], &Device::Cpu)?)?;
//! assert_eq!(p.to_vec2::<f32>()?, vec![vec![1.0, 0.0]]);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{CpuStorage, CustomOp1, CustomOp2, D, Layout, Result, Shape, Tensor};

use super::is_tracked;
use super::rows::{Real, fused_cpu, last_dim, map_rows, real_storages};

/// Softmax over the last dimension: candle's fused kernel when untracked, ours (with a backward
/// pass) when tracked on the CPU, the differentiable composite otherwise.
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if !is_tracked(x) {
        candle_nn::ops::softmax_last_dim(&x.contiguous()?)
    } else if fused_cpu(x) {
        x.contiguous()?.apply_op1(SoftmaxLastDim)
    } else {
        softmax_composite(x)
    }
}

/// The composite form, always differentiable.
pub fn softmax_composite(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

/// The fused softmax over the last dimension as a candle op (CPU, f32/f64), differentiable.
#[derive(Debug, Clone, Copy)]
pub struct SoftmaxLastDim;

fn softmax_rows<T: Real>(x: &[T], n: usize) -> Vec<T> {
    map_rows(x, n, |_, row, out| {
        let max = row.iter().fold(T::neg_infinity(), |m, &v| m.max(v));
        for (o, &v) in out.iter_mut().zip(row) {
            *o = (v - max).exp();
        }
        let inv = T::one() / out.iter().copied().sum::<T>();
        out.iter_mut().for_each(|o| *o = *o * inv);
    })
}

/// `∂x = y ⊙ (g − Σ g ⊙ y)` per row, from the output `y` and its gradient `g`.
fn softmax_grad_rows<T: Real>(y: &[T], g: &[T], n: usize) -> Vec<T> {
    map_rows(y, n, |i, y, out| {
        let g = &g[i * n..(i + 1) * n];
        let dot: T = y.iter().zip(g).map(|(&a, &b)| a * b).sum();
        for ((o, &y), &g) in out.iter_mut().zip(y).zip(g) {
            *o = y * (g - dot);
        }
    })
}

impl CustomOp1 for SoftmaxLastDim {
    fn name(&self) -> &'static str {
        "bridgevla-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = last_dim(l);
        let out = real_storages!(self.name(), (s, l, "x"), |x| softmax_rows(x, n));
        Ok((out, l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, y: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(y.apply_op2_no_bwd(&g.contiguous()?, &SoftmaxGrad)?))
    }
}

/// The backward kernel of [`SoftmaxLastDim`]: `(y, g) -> ∂x`.
#[derive(Debug, Clone, Copy)]
struct SoftmaxGrad;

impl CustomOp2 for SoftmaxGrad {
    fn name(&self) -> &'static str {
        "bridgevla-softmax-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let n = last_dim(l1);
        let out = real_storages!(self.name(), (s1, l1, "y", s2, l2, "g"), |y, g| softmax_grad_rows(
            y, g, n
        ));
        Ok((out, l1.shape().clone()))
    }
}
