//! Shared plumbing of the fused row kernels (softmax, RMSNorm, rotary, the SwiGLU gate): the CPU custom ops of
//! those layers work on contiguous `(rows, n)` buffers, one row at a time, spread over candle's
//! own CPU threads (the ones its elementwise ops and our GEMM use, so nothing oversubscribes).
//!
//! ```
//! use bridgevla_model::layers::rows::map_rows;
//! let x = [1f32, 2., 3., 4., 5., 6.];
//! let y = map_rows(&x, 3, |i, row, out| {
//!     for (o, v) in out.iter_mut().zip(row) {
//!         *o = v * (i + 1) as f32;
//!     }
//! });
//! assert_eq!(y, vec![1., 2., 3., 8., 10., 12.]);
//! ```

use candle_core::{DType, Layout, Result};
use num_traits::Float;

use super::cpu_kernels::CpuKernels;

/// The element types the fused kernels run in: f32 (training) and f64 (gradient checks).
pub trait Real: Float + std::ops::AddAssign + Send + Sync + std::iter::Sum + 'static {
    fn from_f64(v: f64) -> Self;

    /// `x[i] = e^(x[i] − shift)` in place, 0 where `x[i]` is −∞; vectorised in f32 for `kernels`.
    fn exp_shifted(kernels: CpuKernels, x: &mut [Self], shift: Self);
}

impl Real for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }

    fn exp_shifted(kernels: CpuKernels, x: &mut [f32], shift: f32) {
        super::exp::exp_shifted_into(kernels, x, shift)
    }
}

impl Real for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }

    fn exp_shifted(_: CpuKernels, x: &mut [f64], shift: f64) {
        x.iter_mut().for_each(|v| *v = (*v - shift).exp());
    }
}

/// Rows per task handed to a thread: enough work to amortise the hand-off, small enough that
/// two threads split short tensors evenly.
fn rows_per_task(rows: usize, n: usize) -> usize {
    const ELEMENTS_PER_TASK: usize = 16 * 1024;
    (ELEMENTS_PER_TASK / n.max(1)).clamp(1, rows.div_ceil(2).max(1))
}

/// `out[i] = f(i, x[i])` for every length-`n` row `i` of `x`: each call writes its whole output
/// row. Rows are shared over candle's CPU threads in tasks of whole rows.
pub fn map_rows<T: Real>(x: &[T], n: usize, f: impl Fn(usize, &[T], &mut [T]) + Sync) -> Vec<T> {
    let rows = x.len().checked_div(n).unwrap_or(0);
    let mut out = vec![T::zero(); x.len()];
    if rows == 0 {
        return out;
    }
    let per_task = rows_per_task(rows, n);
    let tasks = rows.div_ceil(per_task);
    let ptr = OutPtr(out.as_mut_ptr());
    let run = |task: usize| {
        let first = task * per_task;
        let last = (first + per_task).min(rows);
        // SAFETY: `out` holds rows·n elements and outlives this call; tasks cover disjoint row
        // ranges, so no two threads write the same elements.
        let dst = unsafe { std::slice::from_raw_parts_mut(ptr.get().add(first * n), (last - first) * n) };
        for (k, i) in (first..last).enumerate() {
            f(i, &x[i * n..(i + 1) * n], &mut dst[k * n..(k + 1) * n]);
        }
    };
    run_tasks(tasks, run);
    out
}

/// `out[j] = Σ_i term(i, j)` over `rows` rows of `n` columns, where `add_row(i, cols, acc)` adds row `i`'s
/// terms of the columns `cols` into `acc` (`acc[c]` is column `cols.start + c`). Threads share the
/// columns, not the rows, so every column sums its rows in order, 0 to `rows − 1`, whatever the thread
/// count: the result is the same bits on any machine. Bias and norm-weight gradients (a sum over every
/// row of a batch) take one pass instead of candle's strided reduction over dim 0.
pub fn column_sums<T: Real>(
    rows: usize,
    n: usize,
    add_row: impl Fn(usize, std::ops::Range<usize>, &mut [T]) + Sync,
) -> Vec<T> {
    // Columns per task: whole cache lines of f32s, and enough rows·columns to amortise the hand-off.
    const ELEMENTS_PER_TASK: usize = 16 * 1024;
    let width = (ELEMENTS_PER_TASK / rows.max(1)).max(64).next_multiple_of(16);
    let width = width.min(n.div_ceil(2).next_multiple_of(16)).max(1);
    let mut out = vec![T::zero(); n];
    let tasks = n.div_ceil(width);
    let ptr = OutPtr(out.as_mut_ptr());
    run_tasks(tasks, |task| {
        let cols = task * width..((task + 1) * width).min(n);
        // SAFETY: `out` holds n elements and outlives this call; tasks cover disjoint column ranges.
        let acc = unsafe { std::slice::from_raw_parts_mut(ptr.get().add(cols.start), cols.len()) };
        for i in 0..rows {
            add_row(i, cols.clone(), acc);
        }
    });
    out
}

/// Runs `run(0..tasks)`, on the calling thread alone for one task, else shared over candle's CPU
/// pool, whose threads claim the tasks one at a time. candle's elementwise ops already keep these
/// threads busy (its idle workers spin before they park): a second pool would put four busy threads
/// on two cores, and each call would wait on the spinning ones.
pub(crate) fn run_tasks(tasks: usize, run: impl Fn(usize) + Sync) {
    if tasks == 1 {
        run(0);
    } else {
        candle_core::utils::barrier_pool().execute_chunked(tasks, |range| range.for_each(&run));
    }
}

/// The row length the row kernels work in: the last dimension (1 for a scalar).
pub(crate) fn last_dim(layout: &Layout) -> usize {
    layout.dims().last().copied().unwrap_or(1)
}

/// An output buffer shared by the threads of one pool call ([`map_rows`], the GEMM's parts), each of
/// which writes only its own disjoint part.
#[derive(Clone, Copy)]
pub(crate) struct OutPtr<T>(pub(crate) *mut T);
// SAFETY: users dereference it only on disjoint parts of a buffer that outlives the pool call they
// share it in, so sending and sharing it between threads cannot cause a data race.
unsafe impl<T> Send for OutPtr<T> {}
unsafe impl<T> Sync for OutPtr<T> {}

impl<T> OutPtr<T> {
    pub(crate) fn get(self) -> *mut T {
        self.0
    }
}

/// The contiguous elements of a CPU tensor, or an error naming the op and operand.
pub fn contiguous<'a, T>(data: &'a [T], layout: &Layout, op: &str, operand: &str) -> Result<&'a [T]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("{op}: operand {operand} must be contiguous"),
    }
}

/// The error for a dtype the fused kernels do not handle.
pub fn unsupported_dtype(op: &str, dtype: DType) -> candle_core::Error {
    candle_core::Error::Msg(format!(
        "{op}: the fused CPU kernel takes f32 or f64 operands of one dtype, got {dtype:?}"
    ))
}

/// True when a tracked op on `x` may use the fused CPU kernels (else: the composite form).
pub fn fused_cpu(x: &candle_core::Tensor) -> bool {
    x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64)
}

/// Binds the contiguous f32 (or f64) buffers of same-dtype CPU operands and wraps `$body`'s
/// `Vec` back into that storage variant; other dtypes are an error naming the op.
///
/// `real_storages!(name, (s1, l1, "x", s2, l2, "w"), |x, w| kernel(x, w))`
macro_rules! real_storages {
    ($name:expr, ($s0:ident, $l0:ident, $o0:literal $(, $s:ident, $l:ident, $o:literal)*), |$v0:ident $(, $v:ident)*| $body:expr) => {
        match ($s0, $($s),*) {
            (CpuStorage::F32($v0), $(CpuStorage::F32($v)),*) => {
                let $v0 = $crate::layers::rows::contiguous($v0, $l0, $name, $o0)?;
                $(let $v = $crate::layers::rows::contiguous($v, $l, $name, $o)?;)*
                CpuStorage::F32($body)
            }
            (CpuStorage::F64($v0), $(CpuStorage::F64($v)),*) => {
                let $v0 = $crate::layers::rows::contiguous($v0, $l0, $name, $o0)?;
                $(let $v = $crate::layers::rows::contiguous($v, $l, $name, $o)?;)*
                CpuStorage::F64($body)
            }
            _ => return Err($crate::layers::rows::unsupported_dtype($name, candle_core::backend::BackendStorage::dtype($s0))),
        }
    };
}
pub(crate) use real_storages;

/// `t: (..., n) -> (n)`, summed over every leading index (a bias's gradient), untracked: on the CPU in f32
/// and f64 one [`column_sums`] pass, elsewhere candle's reduction.
pub fn sum_leading(t: &candle_core::Tensor) -> Result<candle_core::Tensor> {
    let n = t.dims().last().copied().unwrap_or(1);
    if fused_cpu(t) {
        t.contiguous()?.apply_op1_no_bwd(&SumLeading)
    } else {
        t.reshape(((), n))?.sum(0)
    }
}

/// The CPU kernel of [`sum_leading`].
struct SumLeading;

impl candle_core::CustomOp1 for SumLeading {
    fn name(&self) -> &'static str {
        "bridgevla-sum-leading"
    }

    fn cpu_fwd(
        &self,
        s: &candle_core::CpuStorage,
        l: &Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        use candle_core::CpuStorage;
        let n = last_dim(l);
        let out = real_storages!(self.name(), (s, l, "t"), |t| {
            column_sums(t.len() / n.max(1), n, |i, cols, acc| {
                for (a, &v) in acc.iter_mut().zip(&t[i * n + cols.start..i * n + cols.end]) {
                    *a += v;
                }
            })
        });
        Ok((out, candle_core::Shape::from(n)))
    }
}
