//! The SwiGLU gate `silu(g) ⊙ u = g·σ(g) ⊙ u`, in one pass.
//!
//! Shapes: `g, u: (...) -> (...)`, equal. On the CPU (f32, f64) [`SiluMul`] computes it in one
//! fused pass over both operands (candle's `silu` then `mul` make two passes and two outputs), with
//! a vectorised exponential for f32, and its own backward:
//! `∂g = grad ⊙ u ⊙ σ(g)·(1 + g·(1 − σ(g)))`, `∂u = grad ⊙ silu(g)`. Elsewhere (CUDA) it is
//! candle's `silu` and `mul`.
//!
//! The f32 exponential is one branch-free loop compiled three times, for the CPU kernel paths of
//! [`super::cpu_kernels`]: AVX-512 (16 lanes a step), AVX2 + FMA (8 lanes) and portable (the
//! build's baseline: SSE2 on x86-64, whose missing `roundps` makes `floor` a call per element).
//! The loop has no fused multiply-adds (Rust does not contract `a * b + c`), so all three give the
//! same bits.
//!
//! ```
//! use bridgevla_model::layers::silu_mul;
//! use candle_core::{Device, Tensor};
//! let g = Tensor::new(&[0f32, 1e4], &Device::Cpu)?;
//! let u = Tensor::new(&[5f32, 2.], &Device::Cpu)?;
//! assert_eq!(silu_mul(&g, &u)?.to_vec1::<f32>()?, vec![0., 2e4]);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

use super::cpu_kernels::{self, CpuKernels};
use super::exp::exp_f32;
use super::rows::{Real, fused_cpu, last_dim, map_rows, real_storages};

/// `silu(g) ⊙ u`: the fused CPU op (differentiable) where it applies, else candle's ops.
pub fn silu_mul(g: &Tensor, u: &Tensor) -> Result<Tensor> {
    if fused_cpu(g) && g.dtype() == u.dtype() && g.device().same_device(u.device()) && g.dims() == u.dims() {
        g.contiguous()?.apply_op2(&u.contiguous()?, SiluMul)
    } else {
        g.silu()? * u
    }
}

/// The fused `silu(g) ⊙ u` as a candle op (CPU, f32/f64), differentiable.
#[derive(Debug, Clone, Copy)]
pub struct SiluMul;

/// The pieces of the gate that differ between f32 and f64: the logistic function.
trait Gate: Real {
    /// `σ(x) = 1 / (1 + e^−x)` for a whole slice, `out[i] = σ(x[i])`, compiled for `kernels`
    /// (a path this CPU runs: [`cpu_kernels::kernels`] checked it).
    fn sigmoid_into(kernels: CpuKernels, x: &[Self], out: &mut [Self]);
}

impl Gate for f64 {
    fn sigmoid_into(_: CpuKernels, x: &[f64], out: &mut [f64]) {
        for (o, &v) in out.iter_mut().zip(x) {
            *o = 1.0 / (1.0 + (-v).exp());
        }
    }
}

impl Gate for f32 {
    fn sigmoid_into(kernels: CpuKernels, x: &[f32], out: &mut [f32]) {
        // Checked here too: the unsafe calls below must not trust their caller's word.
        #[cfg(target_arch = "x86_64")]
        match kernels {
            CpuKernels::Avx512 if kernels.is_supported() => {
                // SAFETY: AVX-512F was detected.
                return unsafe { sigmoid_avx512(x, out) };
            }
            CpuKernels::Avx2 if kernels.is_supported() => {
                // SAFETY: AVX2 and FMA were detected.
                return unsafe { sigmoid_avx2(x, out) };
            }
            _ => {}
        }
        let _ = kernels;
        sigmoid_plain(x, out)
    }
}

/// The f32 logistic function through [`exp_f32`], written branch-free so that it vectorises.
#[inline(always)]
fn sigmoid_plain(x: &[f32], out: &mut [f32]) {
    for (o, &v) in out.iter_mut().zip(x) {
        *o = 1.0 / (1.0 + exp_f32(-v));
    }
}

/// [`sigmoid_plain`] compiled for AVX-512 (16 lanes a step).
///
/// # Safety
/// The CPU supports AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn sigmoid_avx512(x: &[f32], out: &mut [f32]) {
    sigmoid_plain(x, out)
}

/// [`sigmoid_plain`] compiled for AVX2 + FMA (8 lanes a step).
///
/// # Safety
/// The CPU supports AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn sigmoid_avx2(x: &[f32], out: &mut [f32]) {
    sigmoid_plain(x, out)
}

/// `silu(g) ⊙ u` over rows of `n` (the last dimension; the op is elementwise, rows only share the
/// work out).
fn silu_mul_slices<T: Gate>(kernels: CpuKernels, g: &[T], u: &[T], n: usize) -> Vec<T> {
    map_rows(g, n, |i, g, out| {
        let u = &u[i * n..(i + 1) * n];
        T::sigmoid_into(kernels, g, out);
        for ((o, &g), &u) in out.iter_mut().zip(g).zip(u) {
            *o = *o * g * u;
        }
    })
}

/// `∂g = grad ⊙ u ⊙ σ(g)·(1 + g·(1 − σ(g)))`.
fn silu_mul_grad_g<T: Gate>(kernels: CpuKernels, g: &[T], u: &[T], grad: &[T], n: usize) -> Vec<T> {
    map_rows(g, n, |i, g, out| {
        let range = i * n..(i + 1) * n;
        T::sigmoid_into(kernels, g, out);
        for (((o, &g), &u), &d) in out.iter_mut().zip(g).zip(&u[range.clone()]).zip(&grad[range]) {
            let s = *o;
            *o = d * u * s * (T::one() + g * (T::one() - s));
        }
    })
}

impl CustomOp2 for SiluMul {
    fn name(&self) -> &'static str {
        "bridgevla-silu-mul"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if l1.shape() != l2.shape() {
            candle_core::bail!(
                "{}: g has shape {:?} but u has {:?}",
                self.name(),
                l1.dims(),
                l2.dims()
            );
        }
        let n = last_dim(l1);
        // Read on the calling thread (a `with_kernels` scope holds there), used on the pool's.
        let kernels = cpu_kernels::kernels().map_err(candle_core::Error::wrap)?;
        let out = real_storages!(self.name(), (s1, l1, "g", s2, l2, "u"), |g, u| silu_mul_slices(
            kernels, g, u, n
        ));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        g: &Tensor,
        u: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let grad_g = g.apply_op3_no_bwd(u, &grad, &SiluMulGradG)?;
        let grad_u = g.apply_op2_no_bwd(&grad, self)?;
        Ok((Some(grad_g), Some(grad_u)))
    }
}

/// The backward kernel of [`SiluMul`] for `g`: `(g, u, grad) -> ∂g`.
#[derive(Debug, Clone, Copy)]
struct SiluMulGradG;

impl CustomOp3 for SiluMulGradG {
    fn name(&self) -> &'static str {
        "bridgevla-silu-mul-grad"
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
        if l1.shape() != l2.shape() || l1.shape() != l3.shape() {
            candle_core::bail!(
                "{}: g {:?}, u {:?} and grad {:?} differ in shape",
                self.name(),
                l1.dims(),
                l2.dims(),
                l3.dims()
            );
        }
        let n = last_dim(l1);
        let kernels = cpu_kernels::kernels().map_err(candle_core::Error::wrap)?;
        let out = real_storages!(
            self.name(),
            (s1, l1, "g", s2, l2, "u", s3, l3, "grad"),
            |g, u, d| silu_mul_grad_g(kernels, g, u, d, n)
        );
        Ok((out, l1.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::{CpuKernels, silu_mul_grad_g, silu_mul_slices};
    use crate::testing::kernels_to_test;

    #[test]
    fn every_kernel_path_gives_the_same_gate_bits() {
        // Rows of 67 (not a multiple of any vector width), values reaching both saturations and
        // the clamp, NaN and infinities.
        let n = 67;
        let g: Vec<f32> = (0..5 * n)
            .map(|i| match i {
                3 => f32::NAN,
                4 => f32::INFINITY,
                5 => f32::NEG_INFINITY,
                _ => ((i * 7919) % 2001) as f32 / 10.0 - 100.0,
            })
            .collect();
        let u: Vec<f32> = (0..5 * n).map(|i| ((i * 31) % 17) as f32 - 8.0).collect();
        let d: Vec<f32> = (0..5 * n).map(|i| ((i * 13) % 11) as f32 / 4.0 - 1.0).collect();
        let bits = |v: Vec<f32>| v.into_iter().map(f32::to_bits).collect::<Vec<_>>();
        let want = bits(silu_mul_slices(CpuKernels::Portable, &g, &u, n));
        let want_grad = bits(silu_mul_grad_g(CpuKernels::Portable, &g, &u, &d, n));
        for k in kernels_to_test(
            "silu_mul::every_kernel_path",
            &[CpuKernels::Avx512, CpuKernels::Avx2],
        ) {
            assert_eq!(bits(silu_mul_slices(k, &g, &u, n)), want, "{k}: gate");
            assert_eq!(
                bits(silu_mul_grad_g(k, &g, &u, &d, n)),
                want_grad,
                "{k}: gradient"
            );
        }
    }
}
