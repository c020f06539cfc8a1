//! The Qwen2.5-VL vision tower: patch embedding, window-attention blocks, 2×2 patch merger.
//!
//! Shapes: `pixel_values: (n_patches, C·T·p·p)` in the processor's order (each 2×2 merge group
//! contiguous) with one `(t, h, w)` patch grid per image -> `(n_patches / 4, out_hidden_size)` in
//! the same image-major, row-major merged order the LLM's image tokens use.
//!
//! Steps (transformers' `Qwen2_5_VisionTransformerPretrainedModel`):
//! 1. the Conv3d patch embedding, whose kernel equals its stride, is one matmul with the kernel
//!    flattened to `(hidden, C·T·p·p)`;
//! 2. merge groups are permuted so each window (`window_size` px, e.g. 4×4 merged tokens) is
//!    contiguous; windows at the right/bottom edge may be partial;
//! 3. each block: `x + attn(rms(x))`, `x + swiglu(rms(x))`, attention within windows, or within
//!    the whole image in `fullatt_block_indexes`; 2-D rotary (row, col) on q and k;
//! 4. the merger: RMSNorm, concatenate each 2×2 group, `Linear → GELU → Linear`;
//! 5. the window permutation is undone.

use candle_core::{Device, Result, Tensor};
use candle_nn::VarBuilder;

use super::config::VisionConfig;
use crate::layers::{Linear, RmsNorm, RotaryTable, SwiGlu, scaled_dot_product_attention};

/// Qwen's vision RMSNorm epsilon (hard-coded in transformers).
const VISION_EPS: f64 = 1e-6;

/// One vision block.
#[derive(Debug, Clone)]
pub struct VisionBlock {
    norm1: RmsNorm,
    norm2: RmsNorm,
    qkv: Linear,
    proj: Linear,
    mlp: SwiGlu,
    num_heads: usize,
}

impl VisionBlock {
    pub fn new(vb: VarBuilder, cfg: &VisionConfig) -> Result<Self> {
        let h = cfg.hidden_size;
        Ok(Self {
            norm1: RmsNorm::new(vb.pp("norm1"), h, VISION_EPS)?,
            norm2: RmsNorm::new(vb.pp("norm2"), h, VISION_EPS)?,
            qkv: Linear::new(vb.pp("attn").pp("qkv"), h, 3 * h, true)?,
            proj: Linear::new(vb.pp("attn").pp("proj"), h, h, true)?,
            mlp: SwiGlu::new(vb.pp("mlp"), h, cfg.intermediate_size, true)?,
            num_heads: cfg.num_heads,
        })
    }

    /// `x: (s, hidden)`; `segments` are `(start, len)` runs that attend among themselves.
    pub fn forward(&self, x: &Tensor, rope: &RotaryTable, segments: &[(usize, usize)]) -> Result<Tensor> {
        let (s, hidden) = x.dims2()?;
        let hd = hidden / self.num_heads;
        let qkv = self.qkv.forward(&self.norm1.forward(x)?)?;
        // (s, 3, heads, hd) -> (3, heads, s, hd)
        let qkv = qkv.reshape((s, 3, self.num_heads, hd))?.permute((1, 2, 0, 3))?;
        let q = rope.apply(&qkv.get(0)?.unsqueeze(0)?)?;
        let k = rope.apply(&qkv.get(1)?.unsqueeze(0)?)?;
        let v = qkv.get(2)?.unsqueeze(0)?.contiguous()?;
        let scale = 1.0 / (hd as f64).sqrt();
        let mut outs = Vec::with_capacity(segments.len());
        let mut i = 0;
        while i < segments.len() {
            // Consecutive equal-length segments run as one batch (most windows are full).
            let (start, len) = segments[i];
            let mut n = 1;
            while i + n < segments.len() && segments[i + n].1 == len {
                n += 1;
            }
            let take = |t: &Tensor| -> Result<Tensor> {
                t.narrow(2, start, n * len)?
                    .reshape((self.num_heads, n, len, hd))?
                    .transpose(0, 1)?
                    .contiguous()
            };
            let o = scaled_dot_product_attention(&take(&q)?, &take(&k)?, &take(&v)?, None, scale)?;
            // (n, heads, len, hd) -> (n·len, heads·hd)
            outs.push(o.transpose(1, 2)?.reshape((n * len, hidden))?);
            i += n;
        }
        let attn = Tensor::cat(&outs, 0)?;
        let x = (x + self.proj.forward(&attn)?)?;
        &x + self.mlp.forward(&self.norm2.forward(&x)?)?
    }
}

/// The 2×2 patch merger: `Linear(4c, 4c) → GELU → Linear(4c, out)` after RMSNorm.
#[derive(Debug, Clone)]
pub struct PatchMerger {
    ln_q: RmsNorm,
    fc1: Linear,
    fc2: Linear,
    group: usize,
}

impl PatchMerger {
    pub fn new(vb: VarBuilder, cfg: &VisionConfig) -> Result<Self> {
        let group = cfg.spatial_merge_size * cfg.spatial_merge_size;
        let ctx = cfg.hidden_size * group;
        Ok(Self {
            ln_q: RmsNorm::new(vb.pp("ln_q"), cfg.hidden_size, VISION_EPS)?,
            fc1: Linear::new(vb.pp("mlp").pp("0"), ctx, ctx, true)?,
            fc2: Linear::new(vb.pp("mlp").pp("2"), ctx, cfg.out_hidden_size, true)?,
            group,
        })
    }

    /// `(s, hidden) -> (s / group, out)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (s, h) = x.dims2()?;
        let x = self.ln_q.forward(x)?.reshape((s / self.group, h * self.group))?;
        self.fc2.forward(&self.fc1.forward(&x)?.gelu_erf()?)
    }
}

/// Window layout of a batch of images, in merge groups ("units").
#[derive(Debug, Clone, PartialEq)]
pub struct WindowLayout {
    /// `window_index[k]` = original unit placed at permuted position k.
    pub window_index: Vec<u32>,
    /// `(start, len)` of each non-empty window, in patches, in the permuted sequence.
    pub windows: Vec<(usize, usize)>,
    /// `(start, len)` of each image frame, in patches (full-attention blocks).
    pub frames: Vec<(usize, usize)>,
}

/// transformers' `get_window_index`: windows of `win × win` merged units, partial at the edges.
pub fn window_layout(grids: &[[usize; 3]], merge: usize, win: usize) -> WindowLayout {
    let unit = merge * merge;
    let mut window_index = Vec::new();
    let mut windows = Vec::new();
    let mut frames = Vec::new();
    let mut offset = 0usize; // in patches, running over the permuted sequence
    let mut base = 0usize; // first unit of the current frame
    for g in grids {
        let (t, h, w) = (g[0], g[1] / merge, g[2] / merge);
        for _ in 0..t {
            frames.push((base * unit, h * w * unit));
            for wr in 0..h.div_ceil(win) {
                for wc in 0..w.div_ceil(win) {
                    let before = window_index.len();
                    for r in wr * win..((wr + 1) * win).min(h) {
                        for c in wc * win..((wc + 1) * win).min(w) {
                            window_index.push((base + r * w + c) as u32);
                        }
                    }
                    let len = (window_index.len() - before) * unit;
                    windows.push((offset, len));
                    offset += len;
                }
            }
            base += h * w;
        }
    }
    WindowLayout {
        window_index,
        windows,
        frames,
    }
}

/// The vision tower.
#[derive(Debug, Clone)]
pub struct VisionTower {
    patch_embed: Linear,
    blocks: Vec<VisionBlock>,
    merger: PatchMerger,
    cfg: VisionConfig,
    inv_freq: Vec<f32>,
}

impl VisionTower {
    pub fn new(vb: VarBuilder, cfg: &VisionConfig) -> Result<Self> {
        let c = cfg;
        let w = vb.pp("patch_embed").pp("proj").get_with_hints(
            (
                c.hidden_size,
                c.in_channels,
                c.temporal_patch_size,
                c.patch_size,
                c.patch_size,
            ),
            "weight",
            candle_nn::Init::Randn {
                mean: 0.,
                stdev: (1.0 / c.patch_dim() as f64).sqrt(),
            },
        )?;
        let patch_embed = Linear::from_weights(w.reshape((c.hidden_size, c.patch_dim()))?, None);
        let blocks = (0..c.depth)
            .map(|i| VisionBlock::new(vb.pp("blocks").pp(i), c))
            .collect::<Result<Vec<_>>>()?;
        let merger = PatchMerger::new(vb.pp("merger"), c)?;
        // VisionRotaryEmbedding(head_dim / 2, theta = 10000).
        let dim = c.head_dim() / 2;
        let inv_freq = (0..dim / 2)
            .map(|j| (1.0 / 10000f64.powf(2.0 * j as f64 / dim as f64)) as f32)
            .collect();
        Ok(Self {
            patch_embed,
            blocks,
            merger,
            cfg: cfg.clone(),
            inv_freq,
        })
    }

    pub fn config(&self) -> &VisionConfig {
        &self.cfg
    }

    /// 2-D rotary angles `(s, hd/2)` of the patches in permuted order.
    fn rotary(&self, grids: &[[usize; 3]], layout: &WindowLayout, device: &Device) -> Result<RotaryTable> {
        let m = self.cfg.spatial_merge_size;
        let unit = m * m;
        // (row, col) of each patch in processor order: (t, h/m, w/m, m, m).
        let mut rc = Vec::new();
        for g in grids {
            for _t in 0..g[0] {
                for br in 0..g[1] / m {
                    for bc in 0..g[2] / m {
                        for ir in 0..m {
                            for ic in 0..m {
                                rc.push(((br * m + ir) as f32, (bc * m + ic) as f32));
                            }
                        }
                    }
                }
            }
        }
        let q = self.inv_freq.len();
        let mut angles = Vec::with_capacity(rc.len() * 2 * q);
        for &u in &layout.window_index {
            for k in 0..unit {
                let (r, c) = rc[u as usize * unit + k];
                angles.extend(self.inv_freq.iter().map(|f| r * f));
                angles.extend(self.inv_freq.iter().map(|f| c * f));
            }
        }
        RotaryTable::from_angles(&angles, 1, rc.len(), 2 * q, device)
    }

    /// `pixel_values: (n_patches, C·T·p·p)`, `grids`: one `(t, h, w)` per image ->
    /// `(n_patches / merge², out_hidden_size)`.
    pub fn forward(&self, pixel_values: &Tensor, grids: &[[usize; 3]]) -> Result<Tensor> {
        let c = &self.cfg;
        let unit = c.spatial_merge_size * c.spatial_merge_size;
        let n: usize = grids.iter().map(|g| g[0] * g[1] * g[2]).sum();
        let (rows, dim) = pixel_values.dims2()?;
        if rows != n || dim != c.patch_dim() {
            candle_core::bail!(
                "vision tower: pixel_values {:?} do not match grids {grids:?} (expected ({n}, {}))",
                pixel_values.dims(),
                c.patch_dim()
            )
        }
        let m = c.spatial_merge_size;
        if let Some(g) = grids
            .iter()
            .find(|g| g[0] == 0 || !g[1].is_multiple_of(m) || !g[2].is_multiple_of(m))
        {
            candle_core::bail!("vision tower: grid {g:?} is not made of whole {m}×{m} merge groups")
        }
        let device = pixel_values.device();
        let layout = window_layout(grids, c.spatial_merge_size, c.merged_window());
        let x = self.patch_embed.forward(pixel_values)?;
        let idx = Tensor::new(layout.window_index.as_slice(), device)?;
        let x = x
            .reshape((n / unit, unit, c.hidden_size))?
            .index_select(&idx, 0)?
            .reshape((n, c.hidden_size))?;
        let rope = self.rotary(grids, &layout, device)?;
        let mut x = x;
        for (i, blk) in self.blocks.iter().enumerate() {
            let segs = if c.fullatt_block_indexes.contains(&i) {
                &layout.frames
            } else {
                &layout.windows
            };
            x = blk.forward(&x, &rope, segs)?;
        }
        let merged = self.merger.forward(&x)?;
        let mut inverse = vec![0u32; layout.window_index.len()];
        for (k, &u) in layout.window_index.iter().enumerate() {
            inverse[u as usize] = k as u32;
        }
        merged.index_select(&Tensor::new(inverse.as_slice(), device)?, 0)
    }
}
