//! Softmax over the last dimension, `exp(x − max) / Σ exp(x − max)`.
//!
//! Shapes: `(..., n) -> (..., n)`. The max is detached: the shift leaves the value unchanged and
//! its true gradient is exactly zero, so detaching only saves work. A row must hold at least one
//! finite entry (an all −∞ row is NaN, as in torch).
//!
//! Tracked inputs on the CPU (f32, f64) go through [`SoftmaxLastDim`], one fused pass per row (the f32
//! exponentials vectorised) with its own fused backward `∂x = y ⊙ (g − Σ g ⊙ y)`; elsewhere (CUDA)
//! through the composite form. Attention's `softmax(scale · x + mask)` is [`scaled_masked_softmax`].
//!
//! ```
//! use bridgevla_model::layers::softmax_last_dim;
//! use candle_core::{Device, Tensor};
//! let p = softmax_last_dim(&Tensor::new(&[[0f32, f32::NEG_INFINITY]], &Device::Cpu)?)?;
//! assert_eq!(p.to_vec2::<f32>()?, vec![vec![1.0, 0.0]]);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{CpuStorage, CustomOp1, CustomOp2, D, Layout, Result, Shape, Tensor};

use super::cpu_kernels::{self, CpuKernels};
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

fn softmax_rows<T: Real>(kernels: CpuKernels, x: &[T], n: usize) -> Vec<T> {
    map_rows(x, n, |_, row, out| {
        out.copy_from_slice(row);
        normalise_exp(kernels, out);
    })
}

/// `out = softmax(out)` in place: the max, the shifted exponentials (vectorised in f32), their sum in
/// order (so every kernel path gives the same bits) and the division.
fn normalise_exp<T: Real>(kernels: CpuKernels, out: &mut [T]) {
    let max = out.iter().fold(T::neg_infinity(), |m, &v| m.max(v));
    T::exp_shifted(kernels, out, max);
    let inv = T::one() / out.iter().copied().sum::<T>();
    out.iter_mut().for_each(|o| *o = *o * inv);
}

/// `∂x = y ⊙ (g − Σ g ⊙ y)` per row, from the output `y` and its gradient `g`.
fn softmax_grad_rows<T: Real>(y: &[T], g: &[T], n: usize, scale: T) -> Vec<T> {
    map_rows(y, n, |i, y, out| {
        let g = &g[i * n..(i + 1) * n];
        let dot: T = y.iter().zip(g).map(|(&a, &b)| a * b).sum();
        for ((o, &y), &g) in out.iter_mut().zip(y).zip(g) {
            // Scaled after the product, as `x * scale` would be: a scale of 1 changes no bit.
            *o = y * (g - dot) * scale;
        }
    })
}

impl CustomOp1 for SoftmaxLastDim {
    fn name(&self) -> &'static str {
        "bridgevla-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = last_dim(l);
        // Read on the calling thread (a `with_kernels` scope holds there), used on the pool's.
        let kernels = cpu_kernels::kernels().map_err(candle_core::Error::wrap)?;
        let out = real_storages!(self.name(), (s, l, "x"), |x| softmax_rows(kernels, x, n));
        Ok((out, l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, y: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(y.apply_op2_no_bwd(
            &g.contiguous()?,
            &SoftmaxGrad { scale: 1.0 },
        )?))
    }
}

/// The backward kernel of [`SoftmaxLastDim`]: `(y, g) -> ∂x`.
#[derive(Debug, Clone, Copy)]
struct SoftmaxGrad {
    scale: f64,
}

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
            y,
            g,
            n,
            Real::from_f64(self.scale)
        ));
        Ok((out, l1.shape().clone()))
    }
}

/// Attention's probabilities `softmax(scale · x + mask)`, differentiable in `x` (the mask is a constant).
///
/// `x: (b, m, g·s_q, s_k)`, its rows in query order innermost (as attention folds the grouped heads),
/// `mask: (b or 1, 1, s_q, s_k)`. Tracked on the CPU (f32, f64) it is one fused pass per row, and its
/// backward one more, `∂x = scale · y ⊙ (g − Σ g ⊙ y)`: no scaled-scores, masked-scores or broadcast-mask
/// tensors, each of which would otherwise cost the backward pass a gradient of the scores' size.
/// Elsewhere, and for other mask shapes, the ops one by one (the same values: `x·scale`, then `+ mask`).
pub fn scaled_masked_softmax(x: &Tensor, scale: f64, mask: Option<&Tensor>) -> Result<Tensor> {
    let (b, h, rows, s_k) = x.dims4()?;
    let fused = is_tracked(x) && fused_cpu(x);
    match mask {
        None if fused => x.contiguous()?.apply_op1(ScaledSoftmax { scale }),
        None => softmax_last_dim(&(x * scale)?),
        Some(m) => {
            let m = m.to_dtype(x.dtype())?;
            let (m_b, _, s_q, _) = m.dims4()?;
            let fits = m.dims()[1] == 1 && m.dims()[3] == s_k && s_q > 0 && rows % s_q == 0;
            if fused && fits && (m_b == 1 || m_b == b) {
                x.contiguous()?.apply_op2(
                    &m.contiguous()?,
                    MaskedSoftmax {
                        scale,
                        s_q,
                        rows_per_mask: if m_b == 1 {
                            usize::MAX
                        } else {
                            x.elem_count() / (b * s_k)
                        },
                    },
                )
            } else {
                let scores = (x * scale)?.reshape((b, h, rows / s_q.max(1), s_q, s_k))?;
                softmax_last_dim(
                    &scores
                        .broadcast_add(&m.unsqueeze(1)?)?
                        .reshape((b, h, rows, s_k))?,
                )
            }
        }
    }
}

/// `softmax(scale · x + mask)` per row; `mask_row(i)` is row i's mask (None: no mask).
fn scaled_softmax_rows<'m, T: Real>(
    kernels: CpuKernels,
    x: &[T],
    n: usize,
    scale: T,
    mask_row: impl Fn(usize) -> Option<&'m [T]> + Sync,
) -> Vec<T> {
    map_rows(x, n, |i, row, out| {
        match mask_row(i) {
            Some(m) => {
                for ((o, &v), &m) in out.iter_mut().zip(row).zip(m) {
                    *o = v * scale + m;
                }
            }
            None => {
                for (o, &v) in out.iter_mut().zip(row) {
                    *o = v * scale;
                }
            }
        }
        normalise_exp(kernels, out);
    })
}

/// The backward of both scaled forms: `scale · y ⊙ (g − Σ g ⊙ y)`.
fn scaled_softmax_grad(y: &Tensor, g: &Tensor, scale: f64) -> Result<Tensor> {
    y.apply_op2_no_bwd(&g.contiguous()?, &SoftmaxGrad { scale })
}

/// [`scaled_masked_softmax`] without a mask.
#[derive(Debug, Clone, Copy)]
struct ScaledSoftmax {
    scale: f64,
}

impl CustomOp1 for ScaledSoftmax {
    fn name(&self) -> &'static str {
        "bridgevla-scaled-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = last_dim(l);
        let kernels = cpu_kernels::kernels().map_err(candle_core::Error::wrap)?;
        let out = real_storages!(self.name(), (s, l, "x"), |x| scaled_softmax_rows(
            kernels,
            x,
            n,
            Real::from_f64(self.scale),
            |_| None
        ));
        Ok((out, l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, y: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(scaled_softmax_grad(y, g, self.scale)?))
    }
}

/// [`scaled_masked_softmax`] with a mask of `s_q` rows per mask batch, `rows_per_mask` rows of `x` to
/// each (`usize::MAX`: one mask for every row).
#[derive(Debug, Clone, Copy)]
struct MaskedSoftmax {
    scale: f64,
    s_q: usize,
    rows_per_mask: usize,
}

impl CustomOp2 for MaskedSoftmax {
    fn name(&self) -> &'static str {
        "bridgevla-masked-softmax"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let n = last_dim(l1);
        let (s_q, per) = (self.s_q, self.rows_per_mask);
        let (rows, masks) = (
            l1.shape().elem_count() / n.max(1),
            l2.shape().elem_count() / (s_q * n).max(1),
        );
        let consistent = l2.shape().elem_count() == masks * s_q * n
            && if per == usize::MAX {
                masks == 1
            } else {
                masks * per == rows && rows % s_q == 0
            };
        if !consistent {
            candle_core::bail!(
                "{}: a mask of {:?} for scores of {:?} ({s_q} queries)",
                self.name(),
                l2.dims(),
                l1.dims()
            )
        }
        let kernels = cpu_kernels::kernels().map_err(candle_core::Error::wrap)?;
        let out = real_storages!(self.name(), (s1, l1, "x", s2, l2, "mask"), |x, m| {
            scaled_softmax_rows(kernels, x, n, Real::from_f64(self.scale), |i| {
                let r = if per == usize::MAX { 0 } else { i / per } * s_q + i % s_q;
                Some(&m[r * n..(r + 1) * n])
            })
        });
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _mask: &Tensor,
        y: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((Some(scaled_softmax_grad(y, g, self.scale)?), None))
    }
}
