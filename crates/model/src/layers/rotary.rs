//! Rotary position embedding in the "rotate half" convention of Qwen / Llama:
//! `y = x · cos + rotate_half(x) · sin`, with `rotate_half([x₁, x₂]) = [−x₂, x₁]`.
//!
//! Shapes: a [`RotaryTable`] holds `cos`, `sin` as `(b, s, d/2)` (the angle of each frequency at
//! each position; both halves of the head use the same angles) and rotates `x: (b, h, s, d)`.
//! The angles are built by the caller: plain 1-D positions, Qwen's 2-D vision rotary or M-RoPE.
//! Tracked inputs on the CPU (f32, f64) use [`RotaryOp`]; its backward is the same rotation by the
//! opposite angles (a rotation's transpose).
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

use candle_core::{CpuStorage, CustomOp3, D, Device, Layout, Result, Shape, Tensor};

use super::is_tracked;
use super::rows::{Real, fused_cpu, map_rows, real_storages};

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

    /// Rotates `x: (b, h, s, d)`: candle's fused kernel when `x` is untracked, ours (with a
    /// backward pass) when tracked on the CPU, the composite form otherwise.
    pub fn apply(&self, x: &Tensor) -> Result<Tensor> {
        let tracked = is_tracked(x);
        if tracked && !fused_cpu(x) {
            return self.apply_composite(x);
        }
        let (cos, sin) = self.tables(x.dtype())?;
        if tracked {
            x.contiguous()?.apply_op3(
                &cos.contiguous()?,
                &sin.contiguous()?,
                RotaryOp { inverse: false },
            )
        } else {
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

/// The fused rotation `(x (b, h, s, d), cos (b, s, d/2), sin (b, s, d/2)) -> y` as a candle op
/// (CPU, f32/f64), differentiable in `x` (the tables are constants); `inverse` rotates by the
/// opposite angles.
#[derive(Debug, Clone, Copy)]
pub struct RotaryOp {
    pub inverse: bool,
}

fn rotate_rows<T: Real>(
    x: &[T],
    cos: &[T],
    sin: &[T],
    heads: usize,
    seq: usize,
    d: usize,
    inverse: bool,
) -> Vec<T> {
    let half = d / 2;
    map_rows(x, d, |i, row, out| {
        // Row i is (batch i / (h·s), position i % s); the tables are (b, s, d/2).
        let t = (i / (heads * seq)) * seq + i % seq;
        let (c, s) = (&cos[t * half..(t + 1) * half], &sin[t * half..(t + 1) * half]);
        let (x1, x2) = row.split_at(half);
        let (y1, y2) = out.split_at_mut(half);
        for j in 0..half {
            let s = if inverse { -s[j] } else { s[j] };
            y1[j] = x1[j] * c[j] - x2[j] * s;
            y2[j] = x2[j] * c[j] + x1[j] * s;
        }
    })
}

impl CustomOp3 for RotaryOp {
    fn name(&self) -> &'static str {
        "bridgevla-rotary"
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
        let (b, h, s, d) = l1.shape().dims4()?;
        let table = [b, s, d / 2];
        if d % 2 != 0 || l2.dims() != table || l3.dims() != table {
            candle_core::bail!(
                "{}: x {:?} needs cos and sin of {table:?}, got {:?} and {:?}",
                self.name(),
                l1.dims(),
                l2.dims(),
                l3.dims()
            )
        }
        let out = real_storages!(
            self.name(),
            (s1, l1, "x", s2, l2, "cos", s3, l3, "sin"),
            |x, c, sn| rotate_rows(x, c, sn, h, s, d, self.inverse)
        );
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        _y: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let inverse = RotaryOp {
            inverse: !self.inverse,
        };
        Ok((
            Some(g.contiguous()?.apply_op3_no_bwd(cos, sin, &inverse)?),
            None,
            None,
        ))
    }
}
