//! Mixed precision in the manner of `torch.autocast`: inside an [`autocast`] scope every large product
//! ([`matmul`](super::matmul): each `Linear`, attention's scores and values) runs in a low-precision
//! dtype (bf16 on GPUs), while parameters, norms, softmax, rotary embeddings and losses stay f32.
//!
//! The casts are ordinary candle ops, so gradients flow back through them: the f32 variables (the
//! master weights) receive f32 gradients, and the optimizer never sees a bf16 value. The scope is
//! per thread, like torch's, because a forward pass runs on the thread that calls it.
//!
//! ```
//! use bridgevla_model::layers::{autocast, matmul};
//! use candle_core::{DType, Device, Tensor};
//! let a = Tensor::new(&[[1.0f32 / 3.0]], &Device::Cpu)?;
//! let exact = matmul(&a, &a)?.to_vec2::<f32>()?[0][0];
//! let low = {
//!     let _bf16 = autocast(Some(DType::BF16));
//!     matmul(&a, &a)?
//! };
//! assert_eq!(low.dtype(), DType::F32); // results come back in f32 ...
//! let low = low.to_vec2::<f32>()?[0][0];
//! assert!(low != exact && (low - exact).abs() < 1e-2); // ... computed from bf16 operands
//! # Ok::<(), candle_core::Error>(())
//! ```

use std::cell::Cell;

use candle_core::DType;

thread_local! {
    static COMPUTE_DTYPE: Cell<Option<DType>> = const { Cell::new(None) };
}

/// Restores the previous autocast setting of this thread when dropped.
#[must_use = "autocast lasts only as long as its guard"]
pub struct AutocastGuard {
    previous: Option<DType>,
}

impl Drop for AutocastGuard {
    fn drop(&mut self) {
        COMPUTE_DTYPE.with(|c| c.set(self.previous));
    }
}

/// Runs this thread's f32 products in `dtype` (None: full precision) until the guard drops.
pub fn autocast(dtype: Option<DType>) -> AutocastGuard {
    let previous = COMPUTE_DTYPE.with(|c| c.replace(dtype));
    AutocastGuard { previous }
}

/// The dtype f32 products run in on this thread, if autocast is on.
pub fn compute_dtype() -> Option<DType> {
    COMPUTE_DTYPE.with(|c| c.get())
}
