//! Affine layer `y = x · Wᵀ + b` with the checkpoint's `weight` (out, in) and optional `bias` (out).
//!
//! Shapes: `x: (..., in) -> y: (..., out)`. Leading dimensions are flattened into one matmul so
//! the weight is never broadcast (candle's broadcast matmul would copy it per batch element).
//!
//! ```
//! use bridgevla_model::layers::Linear;
//! use candle_core::{Device, Tensor};
//! let w = Tensor::new(&[[1f32, 2.], [0., -1.]], &Device::Cpu)?;
//! let b = Tensor::new(&[0.5f32, 1.], &Device::Cpu)?;
//! let lin = Linear::from_weights(w, Some(b));
//! let y = lin.forward(&Tensor::new(&[[3f32, 4.]], &Device::Cpu)?)?;
//! assert_eq!(y.to_vec2::<f32>()?, vec![vec![11.5, -3.0]]);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::{matmul, matmul_bias};

/// A linear layer whose parameters are named `weight` and `bias` like torch's `nn.Linear`.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// Loads (or, from a `VarMap`, creates) `weight` (out, in) and, if `bias`, `bias` (out).
    /// Fresh weights are N(0, 1/in), fresh biases zero.
    pub fn new(vb: VarBuilder, in_dim: usize, out_dim: usize, bias: bool) -> Result<Self> {
        let std = (1.0 / in_dim as f64).sqrt();
        let weight = vb.get_with_hints((out_dim, in_dim), "weight", Init::Randn { mean: 0., stdev: std })?;
        let bias = if bias {
            Some(vb.get_with_hints(out_dim, "bias", Init::Const(0.))?)
        } else {
            None
        };
        Ok(Self { weight, bias })
    }

    /// Wraps existing tensors (a tied LM head reuses the embedding matrix this way).
    pub fn from_weights(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self { weight, bias }
    }

    /// The weight, (out, in).
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// `(..., in) -> (..., out)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims();
        let in_dim = dims[dims.len() - 1];
        let rows = x.elem_count() / in_dim.max(1);
        let x2 = x.reshape((rows, in_dim))?;
        // Wᵀ is a view: on the CPU our GEMM packs W directly (see `gemm`).
        let wt = self.weight.t()?;
        let y = match &self.bias {
            Some(b) => matmul_bias(&x2, &wt, b)?,
            None => matmul(&x2, &wt)?,
        };
        let mut out_dims = dims.to_vec();
        let last = out_dims.len() - 1;
        out_dims[last] = self.weight.dim(0)?;
        y.reshape(out_dims)
    }
}
