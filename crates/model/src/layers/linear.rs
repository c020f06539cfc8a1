//! Affine layer `y = x · Wᵀ + b` with the checkpoint's `weight` (out, in) and optional `bias` (out).
//!
//! Shapes: `x: (..., in) -> y: (..., out)`. Leading dimensions are flattened into one matmul so
//! the weight is never broadcast (candle's broadcast matmul would copy it per batch element).
//!
//! For inference on the CPU, [`Linear::pack_for_inference`] replaces the weight by a
//! [`PackedLinear`], packed once for our GEMM; a packed layer records no backward pass.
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

use super::gemm::PackedLinear;
use super::{matmul, matmul_bias};

/// A linear layer whose parameters are named `weight` and `bias` like torch's `nn.Linear`.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Weight,
    bias: Option<Tensor>,
}

/// The weight as a tensor, or packed for inference by [`Linear::pack_for_inference`].
#[derive(Debug, Clone)]
enum Weight {
    Tensor(Tensor),
    Packed(PackedLinear),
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
        Ok(Self::from_weights(weight, bias))
    }

    /// Wraps existing tensors (a tied LM head reuses the embedding matrix this way).
    pub fn from_weights(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self {
            weight: Weight::Tensor(weight),
            bias,
        }
    }

    /// The weight, (out, in); `None` once packed.
    pub fn weight(&self) -> Option<&Tensor> {
        match &self.weight {
            Weight::Tensor(w) => Some(w),
            Weight::Packed(_) => None,
        }
    }

    /// The bias, (out), if the layer has one.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Packs the weight for inference products on the CPU ([`PackedLinear`]) and drops this layer's
    /// handle on the tensor, unless it is (or derives from) a variable being trained, or our kernel
    /// does not run it. Returns whether the layer is now packed. (A weight shared with another
    /// module, such as a tied LM head's, stays alive there, so packing it would add its size.)
    ///
    /// Gradients no longer flow through a packed layer: a backward pass through it fails.
    pub fn pack_for_inference(&mut self) -> Result<bool> {
        let weight = match &self.weight {
            Weight::Packed(_) => return Ok(true),
            Weight::Tensor(w) if w.track_op() => return Ok(false),
            Weight::Tensor(w) => w,
        };
        let Some(packed) = PackedLinear::new(weight, self.bias.as_ref())? else {
            return Ok(false);
        };
        self.weight = Weight::Packed(packed);
        Ok(true)
    }

    /// `(..., in) -> (..., out)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims();
        let in_dim = dims[dims.len() - 1];
        let rows = x.elem_count() / in_dim.max(1);
        let x2 = x.reshape((rows, in_dim))?;
        let (y, out_dim) = match (&self.weight, &self.bias) {
            (Weight::Packed(packed), _) => (packed.forward(&x2)?, packed.out_dim()),
            // Wᵀ is a view: on the CPU our GEMM packs W directly (see `gemm`).
            (Weight::Tensor(w), Some(b)) => (matmul_bias(&x2, &w.t()?, b)?, w.dim(0)?),
            (Weight::Tensor(w), None) => (matmul(&x2, &w.t()?)?, w.dim(0)?),
        };
        let mut out_dims = dims.to_vec();
        let last = out_dims.len() - 1;
        out_dims[last] = out_dim;
        y.reshape(out_dims)
    }
}

/// [`Linear::pack_for_inference`] on each layer; returns how many are packed.
pub fn pack_all(layers: &mut [&mut Linear]) -> Result<usize> {
    let mut packed = 0;
    for layer in layers {
        packed += usize::from(layer.pack_for_inference()?);
    }
    Ok(packed)
}
