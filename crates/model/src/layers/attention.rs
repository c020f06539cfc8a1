//! Scaled dot-product attention with grouped-query heads and an additive mask.
//!
//! Shapes: `q: (b, h, s_q, d)`, `k, v: (b, h_kv, s_k, d)` with `h = g · h_kv`,
//! `mask: (b or 1, 1, s_q, s_k)` holding 0 (attend) or −∞ (blocked) -> `(b, h, s_q, d)`.
//! Grouped heads are handled by folding the `g` query heads of each KV head into the query axis
//! (`(b, h_kv, g·s_q, d)`), so K and V are never copied `g` times.
//!
//! ```
//! use bridgevla_model::layers::{causal_mask, scaled_dot_product_attention};
//! use candle_core::{Device, Tensor};
//! let dev = Device::Cpu;
//! let q = Tensor::zeros((1, 2, 2, 4), candle_core::DType::F32, &dev)?;
//! let k = Tensor::zeros((1, 1, 2, 4), candle_core::DType::F32, &dev)?;
//! let v = Tensor::new(&[1f32, 1., 1., 1., 3., 3., 3., 3.], &dev)?.reshape((1, 1, 2, 4))?;
//! let mask = causal_mask(2, 0, &dev)?;
//! let o = scaled_dot_product_attention(&q, &k, &v, Some(&mask), 0.5)?;
//! // Row 0 sees only v₀; row 1 averages v₀ and v₁ (equal scores); both query heads share k, v.
//! let o = o.flatten_all()?.to_vec1::<f32>()?;
//! assert_eq!(o, vec![1., 1., 1., 1., 2., 2., 2., 2., 1., 1., 1., 1., 2., 2., 2., 2.]);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{DType, Device, Result, Tensor};

use super::matmul;
use super::softmax::scaled_masked_softmax;

/// `softmax(q·kᵀ·scale + mask)·v` with grouped-query heads; see the module doc for shapes.
pub fn scaled_dot_product_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    mask: Option<&Tensor>,
    scale: f64,
) -> Result<Tensor> {
    let (b, h, s_q, d) = q.dims4()?;
    let h_kv = k.dim(1)?;
    if h % h_kv != 0 {
        candle_core::bail!("attention: {h} query heads is not a multiple of {h_kv} kv heads")
    }
    let g = h / h_kv;
    let q = q.contiguous()?.reshape((b, h_kv, g * s_q, d))?;
    let probs = scaled_masked_softmax(&matmul(&q, &k.t()?)?, scale, mask)?;
    matmul(&probs, v)?.reshape((b, h, s_q, d))
}

/// Causal additive mask `(1, 1, s_q, past + s_q)`: query i sees keys `0..=past + i`.
pub fn causal_mask(s_q: usize, past: usize, device: &Device) -> Result<Tensor> {
    let s_k = past + s_q;
    let data: Vec<f32> = (0..s_q)
        .flat_map(|i| (0..s_k).map(move |j| if j <= past + i { 0.0 } else { f32::NEG_INFINITY }))
        .collect();
    Tensor::from_vec(data, (1, 1, s_q, s_k), device)?.to_dtype(DType::F32)
}
