//! RMSNorm `y = x / sqrt(mean(x²) + eps) · w` over the last dimension (Qwen2RMSNorm).
//!
//! Shapes: `x: (..., d)`, `w: (d) -> (..., d)`. candle's fused kernel when nothing is tracked; when
//! something is, [`RmsNormOp`] on the CPU (f32, f64) and the composite (differentiable) form on
//! other devices, all in the input dtype. [`RmsNormOp`] is a row kernel whose backward is fused
//! too: `∂x = r·(g⊙w) − x·r³·mean((g⊙w)⊙x)` and `∂w = Σ_rows g ⊙ x·r`, with
//! `r = 1/sqrt(mean(x²) + eps)`.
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

use candle_core::{CpuStorage, CustomOp2, CustomOp3, D, DType, Layout, Result, Shape, Tensor};
use candle_nn::{Init, VarBuilder};

use super::is_tracked;
use super::rows::{Real, column_sums, fused_cpu, last_dim, map_rows, real_storages};

/// RMSNorm over the last dimension, differentiable whenever `x` or `w` is tracked.
pub fn rms_norm(x: &Tensor, w: &Tensor, eps: f64) -> Result<Tensor> {
    let tracked = is_tracked(x) || is_tracked(w);
    if (tracked || x.dtype() == DType::F64) && fused_cpu(x) && w.dtype() == x.dtype() {
        // candle's fused kernel has no backward pass and no f64 version.
        x.contiguous()?.apply_op2(&w.contiguous()?, RmsNormOp { eps })
    } else if tracked || x.dtype() == DType::F64 {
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

/// The fused RMSNorm `(x, w) -> y` as a candle op (CPU, f32/f64), differentiable in both inputs.
#[derive(Debug, Clone, Copy)]
pub struct RmsNormOp {
    pub eps: f64,
}

/// `1 / sqrt(mean(x²) + eps)` of one row.
fn inv_rms<T: Real>(row: &[T], eps: f64) -> T {
    let ms = row.iter().map(|&v| v * v).sum::<T>() / T::from_f64(row.len() as f64);
    T::one() / (ms + T::from_f64(eps)).sqrt()
}

/// `y = x · r · w` per row.
fn rms_norm_rows<T: Real>(x: &[T], w: &[T], eps: f64) -> Vec<T> {
    map_rows(x, w.len(), |_, row, out| {
        let r = inv_rms(row, eps);
        for ((o, &v), &w) in out.iter_mut().zip(row).zip(w) {
            *o = v * r * w;
        }
    })
}

/// `∂x = r·(g⊙w) − x·r³·mean((g⊙w)⊙x)` per row.
fn rms_norm_grad_x_rows<T: Real>(x: &[T], w: &[T], g: &[T], eps: f64) -> Vec<T> {
    let n = w.len();
    map_rows(x, n, |i, row, out| {
        let g = &g[i * n..(i + 1) * n];
        let r = inv_rms(row, eps);
        let dot: T = row.iter().zip(g).zip(w).map(|((&x, &g), &w)| g * w * x).sum();
        let c = r * r * r * dot / T::from_f64(n as f64);
        for (((o, &x), &g), &w) in out.iter_mut().zip(row).zip(g).zip(w) {
            *o = r * g * w - x * c;
        }
    })
}

impl CustomOp2 for RmsNormOp {
    fn name(&self) -> &'static str {
        "bridgevla-rms-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        check_weight(self.name(), l1, l2)?;
        let out = real_storages!(self.name(), (s1, l1, "x", s2, l2, "w"), |x, w| {
            rms_norm_rows(x, w, self.eps)
        });
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _y: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let dx = x.apply_op3_no_bwd(w, &g, &RmsNormGradX { eps: self.eps })?;
        let dw = x.apply_op2_no_bwd(
            &g,
            &RmsNormGradW {
                eps: self.eps,
                n: w.elem_count(),
            },
        )?;
        Ok((Some(dx), Some(dw)))
    }
}

fn check_weight(name: &str, lx: &Layout, lw: &Layout) -> Result<()> {
    let n = lx.dims().last().copied().unwrap_or(0);
    if lw.dims() != [n] {
        candle_core::bail!("{name}: weight of shape {:?} for rows of {n}", lw.dims())
    }
    Ok(())
}

/// The backward kernel of [`RmsNormOp`] for `w`: `(x, g) -> ∂w = Σ_rows g ⊙ x·r`, one pass over both
/// ([`column_sums`]) instead of a product tensor and candle's reduction over dim 0.
#[derive(Debug, Clone, Copy)]
struct RmsNormGradW {
    eps: f64,
    n: usize,
}

impl CustomOp2 for RmsNormGradW {
    fn name(&self) -> &'static str {
        "bridgevla-rms-norm-grad-w"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if l1.dims() != l2.dims() || last_dim(l1) != self.n {
            candle_core::bail!(
                "{}: x {:?} and its gradient {:?} for rows of {}",
                self.name(),
                l1.dims(),
                l2.dims(),
                self.n
            )
        }
        let n = self.n;
        let out = real_storages!(self.name(), (s1, l1, "x", s2, l2, "g"), |x, g| {
            let rows = x.len() / n.max(1);
            let r: Vec<_> = x
                .chunks_exact(n.max(1))
                .map(|row| inv_rms(row, self.eps))
                .collect();
            column_sums(rows, n, |i, cols, acc| {
                let (x, g) = (&x[i * n..(i + 1) * n], &g[i * n..(i + 1) * n]);
                for ((a, &x), &g) in acc.iter_mut().zip(&x[cols.clone()]).zip(&g[cols]) {
                    *a += g * (x * r[i]);
                }
            })
        });
        Ok((out, Shape::from(n)))
    }
}

/// The backward kernel of [`RmsNormOp`] for `x`: `(x, w, g) -> ∂x`.
#[derive(Debug, Clone, Copy)]
struct RmsNormGradX {
    eps: f64,
}

impl CustomOp3 for RmsNormGradX {
    fn name(&self) -> &'static str {
        "bridgevla-rms-norm-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        check_weight(self.name(), l1, l2)?;
        let out = real_storages!(self.name(), (s1, l1, "x", s2, l2, "w", s3, l3, "g"), |x, w, g| {
            rms_norm_grad_x_rows(x, w, g, self.eps)
        });
        Ok((out, l1.shape().clone()))
    }
}
