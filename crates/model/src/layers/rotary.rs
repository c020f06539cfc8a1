//! Rotary position embedding in the "rotate half" convention of Qwen / Llama:
//! `y = x · cos + rotate_half(x) · sin`, with `rotate_half([x₁, x₂]) = [−x₂, x₁]`.
//!
//! Shapes: a [`RotaryTable`] holds `cos`, `sin` as `(b, s, d/2)` (the angle of each frequency at
//! each position; both halves of the head use the same angles) and rotates `x: (b, h, s, d)`.
//! The angles are built by the caller: plain 1-D positions, Qwen's 2-D vision rotary or M-RoPE.
//!
//! ```
//! use bridgevla_model::layers::RotaryTable;
//! use candle_core::{Device, Tensor};
//! // One position, angle π/2 on the single frequency: (1, 0) rotates to (0, 1).
//! let rt = RotaryTable::from_angles(&[std::f32::consts::FRAC_PI_2], 1, 1, 1, &Device::Cpu)?;
//! let x = Tensor::new(&[1f32, 0.], &Device::Cpu)?.reshape((1, 1, 1, 2))?;
//! let y = rt.apply(&x)?.flatten_all()?.to_vec1::<f32>()?;
//! assert!(y[0].abs() < 1e-6 && (y[1] - 1.).abs() < 1e-6);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{D, Device, Result, Tensor};

use super::is_tracked;

/// Cosines and sines of the rotary angles, `(b, s, d/2)` each.
#[derive(Debug, Clone)]
pub struct RotaryTable {
    cos: Tensor,
    sin: Tensor,
}

impl RotaryTable {
    /// From angles laid out `(b, s, d/2)` row-major.
    pub fn from_angles(angles: &[f32], b: usize, s: usize, half: usize, device: &Device) -> Result<Self> {
        let cos: Vec<f32> = angles.iter().map(|a| a.cos()).collect();
        let sin: Vec<f32> = angles.iter().map(|a| a.sin()).collect();
        Ok(Self {
            cos: Tensor::from_vec(cos, (b, s, half), device)?,
            sin: Tensor::from_vec(sin, (b, s, half), device)?,
        })
    }

    /// `cos`, `(b, s, d/2)`.
    pub fn cos(&self) -> &Tensor {
        &self.cos
    }

    /// `sin`, `(b, s, d/2)`.
    pub fn sin(&self) -> &Tensor {
        &self.sin
    }

    /// Rows `start..start + len` of the sequence axis (a decode step's positions, a window).
    pub fn narrow(&self, start: usize, len: usize) -> Result<Self> {
        Ok(Self {
            cos: self.cos.narrow(1, start, len)?,
            sin: self.sin.narrow(1, start, len)?,
        })
    }

    /// Rotates `x: (b, h, s, d)`; fused kernel when `x` is untracked, composite otherwise.
    pub fn apply(&self, x: &Tensor) -> Result<Tensor> {
        if is_tracked(x) {
            self.apply_composite(x)
        } else {
            let (cos, sin) = self.tables(x.dtype())?;
            candle_nn::rotary_emb::rope(&x.contiguous()?, &cos, &sin)
        }
    }

    /// The tables in `dtype` (they are built in f32).
    fn tables(&self, dtype: candle_core::DType) -> Result<(Tensor, Tensor)> {
        Ok((self.cos.to_dtype(dtype)?, self.sin.to_dtype(dtype)?))
    }

    /// The composite, always differentiable form.
    pub fn apply_composite(&self, x: &Tensor) -> Result<Tensor> {
        let half = x.dim(D::Minus1)? / 2;
        let (cos, sin) = self.tables(x.dtype())?;
        let cos = Tensor::cat(&[&cos, &cos], D::Minus1)?.unsqueeze(1)?;
        let sin = Tensor::cat(&[&sin, &sin], D::Minus1)?.unsqueeze(1)?;
        let x1 = x.narrow(D::Minus1, 0, half)?;
        let x2 = x.narrow(D::Minus1, half, half)?;
        let rotated = Tensor::cat(&[&x2.neg()?, &x1], D::Minus1)?;
        x.broadcast_mul(&cos)? + rotated.broadcast_mul(&sin)?
    }
}
