//! Our own f32 matrix product for the CPU, as a differentiable candle op, used by [`super::Linear`]
//! and attention.
//!
//! Shapes: `a: (..., m, k)`, `b: (..., k, n)` with equal leading dimensions -> `(..., m, n)`, like
//! `Tensor::matmul`. Operands may be transposed or strided views (`x · Wᵀ` packs `W` directly);
//! leading dimensions that cannot be folded into one batch stride are made contiguous first.
//!
//! candle 0.11.1's CPU matmul (the `gemm` 0.19 crate, whose stable build has AVX2 kernels only)
//! reaches 62–91 GFLOPS on the 2-core AVX-512 machines where PyTorch's MKL reaches 219–259, and
//! candle's `mkl` feature needs a download. [`matmul`] runs a micro-kernel of [`kernel`] when the
//! tensors are f32 on the CPU: the AVX-512 one or the AVX2 + FMA one, as the CPU kernel path of
//! [`super::cpu_kernels`] says (`BRIDGEVLA_CPU_KERNELS`), and candle's matmul on the `portable` path
//! and otherwise (CUDA, other dtypes, products with fewer than [`MIN_ROWS`] rows).
//! `BRIDGEVLA_GEMM=candle` in the environment switches our GEMM alone off for a whole process,
//! [`set_enabled`] at run time (the `gemm_ab` example alternates both on one model).
//!
//! The op records its backward pass (`∂a = g · bᵀ`, `∂b = aᵀ · g`, through [`matmul`] again), so
//! tracked training graphs use it as well as untracked inference.
//! [`matmul_bias`] adds a linear layer's bias in the kernel's store rather than in a pass of its own.
//! [`PackedLinear`] holds a weight packed once for inference products (no backward pass).
//!
//! ```
//! use bridgevla_model::layers::gemm::matmul;
//! use candle_core::{Device, Tensor};
//! let a = Tensor::new(&[[1f32, 2.], [3., 4.]], &Device::Cpu)?;
//! let w = Tensor::new(&[[1f32, 0.], [1., -1.], [2., 1.]], &Device::Cpu)?; // (out 3, in 2)
//! let y = matmul(&a, &w.t()?)?; // a · wᵀ without copying wᵀ
//! assert_eq!(y.to_vec2::<f32>()?, vec![vec![1., -1., 4.], vec![3., -1., 10.]]);
//! # Ok::<(), candle_core::Error>(())
//! ```

#[cfg(target_arch = "x86_64")]
pub mod kernel;

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, DType, Layout, Shape, Tensor};

use super::cpu_kernels::{self, CpuKernelsError};

/// Products with fewer rows than this go to candle's matmul: the kernel computes whole MR-row
/// tiles, so a 1-row product (a decoding step) would waste most of each tile.
pub const MIN_ROWS: usize = 4;

/// What can go wrong inside the GEMM op (reported through candle's error type).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GemmError {
    #[error("gemm: {reason}")]
    Unsupported { reason: &'static str },
    #[error("gemm: expected f32 operands, got {lhs:?} and {rhs:?}")]
    DType { lhs: DType, rhs: DType },
    #[error("gemm: cannot multiply {lhs:?} by {rhs:?} (expected (..., m, k) · (..., k, n))")]
    Shape { lhs: Vec<usize>, rhs: Vec<usize> },
    #[error(
        "gemm: operand {operand} of shape {dims:?} has leading dimensions with strides {strides:?} that do not fold into one batch stride"
    )]
    Strides {
        operand: &'static str,
        dims: Vec<usize>,
        strides: Vec<usize>,
    },
    #[error(
        "gemm: the bias must be a contiguous f32 vector of the product's {n} columns, got {dtype:?} of shape {dims:?}"
    )]
    Bias {
        dtype: DType,
        dims: Vec<usize>,
        n: usize,
    },
    #[error(
        "gemm: a weight packed as ({k} × {n}) cannot multiply a batch of {batch} products of depth {got_k}"
    )]
    Packed {
        k: usize,
        n: usize,
        batch: usize,
        got_k: usize,
    },
    #[error("gemm: operand {operand} reads index {index} of a {len}-element buffer")]
    OutOfBounds {
        operand: &'static str,
        index: usize,
        len: usize,
    },
    #[error(transparent)]
    Kernels(#[from] CpuKernelsError),
}

impl From<GemmError> for candle_core::Error {
    fn from(e: GemmError) -> Self {
        candle_core::Error::wrap(e)
    }
}

/// Run-time switch of [`set_enabled`]; on by default.
static ENABLED: AtomicBool = AtomicBool::new(true);

/// Whether [`matmul`] may use our kernel on this thread: the CPU kernel path
/// ([`cpu_kernels::kernels`]) is `avx512` or `avx2`, `BRIDGEVLA_GEMM` is not set to `candle`, and
/// [`set_enabled`] has not switched it off. False where `BRIDGEVLA_CPU_KERNELS` is invalid (the
/// products then fail with its error).
pub fn available() -> bool {
    matches!(active(), Ok(Some(_)))
}

/// Switches our kernel on or off for the whole process (it stays off where it is not
/// [`available`]); for benchmarks that compare it with candle's matmul on one model.
pub fn set_enabled(on: bool) {
    ENABLED.store(on, Ordering::Relaxed);
}

/// Whether `BRIDGEVLA_GEMM=candle` switched our GEMM off for the process (read once).
fn switched_off() -> bool {
    static OFF: OnceLock<bool> = OnceLock::new();
    *OFF.get_or_init(|| std::env::var("BRIDGEVLA_GEMM").is_ok_and(|v| v.eq_ignore_ascii_case("candle")))
}

/// The kernel [`matmul`] runs on this thread, `None` for candle's matmul (see [`available`]).
#[cfg(target_arch = "x86_64")]
pub fn active() -> Result<Option<kernel::Isa>, CpuKernelsError> {
    let isa = kernel::Isa::of(cpu_kernels::kernels()?);
    Ok(isa.filter(|_| !switched_off() && ENABLED.load(Ordering::Relaxed)))
}

/// The kernel [`matmul`] runs: none off x86-64 (the `BRIDGEVLA_CPU_KERNELS` check still applies).
#[cfg(not(target_arch = "x86_64"))]
pub fn active() -> Result<Option<std::convert::Infallible>, CpuKernelsError> {
    cpu_kernels::kernels()?;
    let _ = switched_off();
    Ok(None)
}

/// `a · b` over the last two dimensions (see the module doc): our kernel where it applies, else
/// candle's `Tensor::matmul`.
pub fn matmul(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    if let Some(low) = autocast_to(a, b) {
        // Autocast: the product in `low`, the result (and so the gradient into `a`, `b`) in f32.
        return a.to_dtype(low)?.matmul(&b.to_dtype(low)?)?.to_dtype(DType::F32);
    }
    if !uses_kernel_checked(a, b)? {
        return a.matmul(b);
    }
    let a = foldable(a)?;
    let b = foldable(b)?;
    // Records the backward pass only when an operand is tracked.
    a.apply_op2(&b, Gemm)
}

/// `a · b + bias` with `bias: (n)` added to every row: [`matmul`] then a broadcast add, except that
/// our kernel adds the bias in its own store (no extra pass over the output) where it runs.
pub fn matmul_bias(a: &Tensor, b: &Tensor, bias: &Tensor) -> candle_core::Result<Tensor> {
    let n = b.dims().last().copied().unwrap_or(0);
    let fused = autocast_to(a, b).is_none()
        && uses_kernel_checked(a, b)?
        && bias.device().is_cpu()
        && bias.dtype() == DType::F32
        && bias.dims() == [n];
    if !fused {
        return matmul(a, b)?.broadcast_add(bias);
    }
    let a = foldable(a)?;
    let b = foldable(b)?;
    a.apply_op3(&b, &bias.contiguous()?, GemmBias)
}

/// The lower precision [`matmul`] computes f32 products in under autocast, if any.
fn autocast_to(a: &Tensor, b: &Tensor) -> Option<DType> {
    super::autocast::compute_dtype()
        .filter(|&low| low != DType::F32 && a.dtype() == DType::F32 && b.dtype() == DType::F32)
}

/// True when [`matmul`] would run our kernel for these operands.
pub fn uses_kernel(a: &Tensor, b: &Tensor) -> bool {
    uses_kernel_checked(a, b).unwrap_or(false)
}

/// [`uses_kernel`], or the error of an invalid `BRIDGEVLA_CPU_KERNELS` for CPU operands.
fn uses_kernel_checked(a: &Tensor, b: &Tensor) -> Result<bool, GemmError> {
    let (ad, bd) = (a.dims(), b.dims());
    let on_cpu_f32 = a.device().is_cpu()
        && b.device().is_cpu()
        && a.dtype() == DType::F32
        && b.dtype() == DType::F32
        && ad.len() >= 2
        && ad.len() == bd.len()
        && ad[ad.len() - 2] >= MIN_ROWS;
    Ok(on_cpu_f32 && active()?.is_some())
}

/// `t` itself when its leading dimensions fold into one batch stride, else a contiguous copy.
fn foldable(t: &Tensor) -> candle_core::Result<Tensor> {
    if batch_stride(t.dims(), t.stride()).is_some() {
        Ok(t.clone())
    } else {
        t.contiguous()
    }
}

/// The single stride of the folded leading dimensions of a `(..., rows, cols)` view, if they fold
/// (each leading stride is the next one times its size; size-1 dimensions are free).
fn batch_stride(dims: &[usize], strides: &[usize]) -> Option<usize> {
    let lead = dims.len().checked_sub(2)?;
    let mut folded: Option<(usize, usize)> = None; // (stride of the innermost kept dim, elements below it)
    for d in (0..lead).rev() {
        if dims[d] == 1 {
            continue;
        }
        folded = match folded {
            None => Some((strides[d], dims[d])),
            Some((s, count)) if strides[d] == s * count => Some((s, count * dims[d])),
            Some(_) => return None,
        };
    }
    Some(folded.map_or(0, |(s, _)| s))
}

/// The GEMM as a candle op with a backward pass; see the module doc.
#[derive(Debug, Clone, Copy)]
pub struct Gemm;

impl Gemm {
    #[cfg(target_arch = "x86_64")]
    fn run(
        a: &[f32],
        la: &Layout,
        b: &[f32],
        lb: &Layout,
        bias: Option<&[f32]>,
    ) -> Result<(Vec<f32>, Shape), GemmError> {
        let (ad, bd) = (la.dims(), lb.dims());
        let shape_err = || GemmError::Shape {
            lhs: ad.to_vec(),
            rhs: bd.to_vec(),
        };
        let r = ad.len();
        if r < 2 || bd.len() != r || ad[..r - 2] != bd[..r - 2] || ad[r - 1] != bd[r - 2] {
            return Err(shape_err());
        }
        let (m, k, n) = (ad[r - 2], ad[r - 1], bd[r - 1]);
        let batch = ad[..r - 2].iter().product();
        let view = |operand, data, l: &Layout| -> Result<kernel::MatRef, GemmError> {
            let (dims, strides) = (l.dims(), l.stride());
            let batch_stride = batch_stride(dims, strides).ok_or_else(|| GemmError::Strides {
                operand,
                dims: dims.to_vec(),
                strides: strides.to_vec(),
            })?;
            Ok(kernel::MatRef {
                data,
                offset: l.start_offset(),
                batch_stride,
                row_stride: strides[r - 2],
                col_stride: strides[r - 1],
            })
        };
        let dims = kernel::Dims { batch, m, k, n };
        let c = kernel::gemm(
            op_isa()?,
            dims,
            view("a", a, la)?,
            view("b", b, lb)?,
            bias,
            kernel::pool_threads(),
        )?;
        let mut out = ad.to_vec();
        out[r - 1] = n;
        Ok((c, Shape::from(out)))
    }

    #[cfg(not(target_arch = "x86_64"))]
    fn run(
        _: &[f32],
        _: &Layout,
        _: &[f32],
        _: &Layout,
        _: Option<&[f32]>,
    ) -> Result<(Vec<f32>, Shape), GemmError> {
        Err(GemmError::Unsupported {
            reason: "the kernel is x86-64 only",
        })
    }
}

/// The kernel the [`Gemm`] op runs on this thread: that of the CPU kernel path (the op runs ours
/// even where `BRIDGEVLA_GEMM` or [`set_enabled`] route [`matmul`] to candle's), none on `portable`.
#[cfg(target_arch = "x86_64")]
fn op_isa() -> Result<kernel::Isa, GemmError> {
    kernel::Isa::of(cpu_kernels::kernels()?).ok_or(GemmError::Unsupported {
        reason: "the portable CPU kernels have no GEMM of ours (matmul uses candle's there)",
    })
}

/// The two f32 operands of a product, or the error naming their dtypes.
fn f32_operands<'a>(s1: &'a CpuStorage, s2: &'a CpuStorage) -> Result<(&'a [f32], &'a [f32]), GemmError> {
    match (s1, s2) {
        (CpuStorage::F32(a), CpuStorage::F32(b)) => Ok((a, b)),
        _ => Err(GemmError::DType {
            lhs: s1.dtype(),
            rhs: s2.dtype(),
        }),
    }
}

/// `∂a = g · bᵀ`, `∂b = aᵀ · g`, both through [`matmul`] on transposed views (no copies), each only for
/// an operand a gradient flows to: an untracked one (a frozen weight under LoRA, the input pixels) would
/// cost a product and a weight-sized tensor in the gradient store that nothing reads.
fn product_grads(
    a: &Tensor,
    b: &Tensor,
    grad: &Tensor,
) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
    let grad_a = a.track_op().then(|| matmul(grad, &b.t()?)).transpose()?;
    let grad_b = b.track_op().then(|| matmul(&a.t()?, grad)).transpose()?;
    Ok((grad_a, grad_b))
}

impl candle_core::CustomOp2 for Gemm {
    fn name(&self) -> &'static str {
        "bridgevla-gemm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (a, b) = f32_operands(s1, s2)?;
        let (c, shape) = Self::run(a, l1, b, l2, None)?;
        Ok((CpuStorage::F32(c), shape))
    }

    /// See [`product_grads`].
    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        product_grads(a, b, grad)
    }
}

/// [`Gemm`] with a bias `(n)` added to every row of the product (see [`matmul_bias`]).
#[derive(Debug, Clone, Copy)]
pub struct GemmBias;

impl candle_core::CustomOp3 for GemmBias {
    fn name(&self) -> &'static str {
        "bridgevla-gemm-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (a, b) = f32_operands(s1, s2)?;
        let n = l2.dims().last().copied().unwrap_or(0);
        let bias = match (s3, l3.contiguous_offsets()) {
            (CpuStorage::F32(bias), Some((start, end))) if l3.dims() == [n] => &bias[start..end],
            _ => {
                return Err(GemmError::Bias {
                    dtype: s3.dtype(),
                    dims: l3.dims().to_vec(),
                    n,
                }
                .into());
            }
        };
        let (c, shape) = Gemm::run(a, l1, b, l2, Some(bias))?;
        Ok((CpuStorage::F32(c), shape))
    }

    /// As [`Gemm`]'s, and `∂bias` = the gradient summed over every row.
    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (grad_a, grad_b) = product_grads(a, b, grad)?;
        let grad_bias = bias
            .track_op()
            .then(|| crate::layers::rows::sum_leading(grad))
            .transpose()?;
        Ok((grad_a, grad_b, grad_bias))
    }
}

/// A linear layer's weight `W (out, in)` packed once for the kernel's inference products
/// `x · Wᵀ (+ bias)` ([`kernel::PackedB`]): the products then neither transpose W nor wait for it
/// in bursts, the next block streaming into L2 while the kernel uses the current one. It replaces
/// the weight (the same memory, padded to whole panels of the kernel's tile width) and records no backward pass.
#[derive(Debug, Clone)]
pub struct PackedLinear {
    #[cfg(target_arch = "x86_64")]
    weight: std::sync::Arc<kernel::PackedB>,
    bias: Option<std::sync::Arc<Vec<f32>>>,
    out_dim: usize,
}

impl PackedLinear {
    /// Packs `weight (out, in)` for this thread's kernel ([`active`]) and copies `bias (out)`, or
    /// gives `None` where our kernel does not run them: not f32 on the CPU, no kernel [`available`],
    /// or a bias that is not `(out)`. The packed layer keeps that kernel for all its products.
    pub fn new(weight: &Tensor, bias: Option<&Tensor>) -> candle_core::Result<Option<Self>> {
        let cpu_f32 = |t: &Tensor| t.device().is_cpu() && t.dtype() == DType::F32;
        let (out_dim, in_dim) = weight.dims2()?;
        if !cpu_f32(weight) || bias.is_some_and(|b| !cpu_f32(b) || b.dims() != [out_dim]) {
            return Ok(None);
        }
        match active().map_err(GemmError::from)? {
            Some(isa) => Self::pack(isa, weight, bias, out_dim, in_dim).map(Some),
            None => Ok(None),
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn pack(
        isa: kernel::Isa,
        weight: &Tensor,
        bias: Option<&Tensor>,
        out_dim: usize,
        in_dim: usize,
    ) -> candle_core::Result<Self> {
        // Packed straight from the tensor's storage, through its strides: no copy of W first.
        let (storage, layout) = weight.storage_and_layout();
        let candle_core::Storage::Cpu(CpuStorage::F32(data)) = &*storage else {
            return Err(GemmError::DType {
                lhs: weight.dtype(),
                rhs: DType::F32,
            }
            .into());
        };
        let &[out_stride, in_stride] = layout.stride() else {
            return Err(GemmError::Shape {
                lhs: weight.dims().to_vec(),
                rhs: vec![out_dim, in_dim],
            }
            .into());
        };
        // B = Wᵀ: element (p, j) is W[j][p].
        let view = kernel::MatRef {
            data,
            offset: layout.start_offset(),
            batch_stride: 0,
            row_stride: in_stride,
            col_stride: out_stride,
        };
        let weight = std::sync::Arc::new(kernel::PackedB::new(isa, view, in_dim, out_dim)?);
        let bias = bias
            .map(|b| b.to_vec1::<f32>().map(std::sync::Arc::new))
            .transpose()?;
        Ok(Self {
            weight,
            bias,
            out_dim,
        })
    }

    #[cfg(not(target_arch = "x86_64"))]
    fn pack(
        isa: std::convert::Infallible,
        _: &Tensor,
        _: Option<&Tensor>,
        _: usize,
        _: usize,
    ) -> candle_core::Result<Self> {
        match isa {}
    }

    /// The layer's output width.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// The error for an input that is not `(rows, in)`.
    #[cfg(target_arch = "x86_64")]
    fn shape_error(&self, l: &Layout) -> GemmError {
        GemmError::Shape {
            lhs: l.dims().to_vec(),
            rhs: vec![self.weight.k(), self.weight.n()],
        }
    }

    /// `x (rows, in) -> (rows, out)`, f32 on the CPU. A backward pass through it fails with
    /// candle's "backward not supported" naming this op, rather than dropping the gradient.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.apply_op1(self.clone())
    }
}

impl candle_core::CustomOp1 for PackedLinear {
    fn name(&self) -> &'static str {
        "bridgevla-packed-linear"
    }

    #[cfg(target_arch = "x86_64")]
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(x) = s else {
            return Err(GemmError::DType {
                lhs: s.dtype(),
                rhs: DType::F32,
            }
            .into());
        };
        let (k, n) = (self.weight.k(), self.weight.n());
        let (&[m, in_dim], &[row_stride, col_stride]) = (l.dims(), l.stride()) else {
            return Err(self.shape_error(l).into());
        };
        if in_dim != k {
            return Err(self.shape_error(l).into());
        }
        let a = kernel::MatRef {
            data: x,
            offset: l.start_offset(),
            batch_stride: 0,
            row_stride,
            col_stride,
        };
        let dims = kernel::Dims { batch: 1, m, k, n };
        let bias = self.bias.as_deref().map(Vec::as_slice);
        let c = kernel::gemm_packed(dims, a, &self.weight, bias, kernel::pool_threads())?;
        Ok((CpuStorage::F32(c), Shape::from((m, n))))
    }

    #[cfg(not(target_arch = "x86_64"))]
    fn cpu_fwd(&self, _: &CpuStorage, _: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        Err(GemmError::Unsupported {
            reason: "the kernel is x86-64 only",
        }
        .into())
    }
}

#[cfg(test)]
mod tests {
    use super::batch_stride;

    #[test]
    fn leading_dimensions_fold_when_their_strides_chain() {
        assert_eq!(batch_stride(&[4, 5], &[5, 1]), Some(0));
        assert_eq!(batch_stride(&[2, 3, 4, 5], &[60, 20, 5, 1]), Some(20));
        // A transposed (b, h, d, s) view of a contiguous (b, h, s, d) tensor still folds.
        assert_eq!(batch_stride(&[2, 3, 5, 4], &[60, 20, 1, 5]), Some(20));
        assert_eq!(batch_stride(&[2, 1, 4, 5], &[20, 7, 5, 1]), Some(20));
        assert_eq!(batch_stride(&[3, 2, 4, 5], &[20, 60, 5, 1]), None);
    }
}
