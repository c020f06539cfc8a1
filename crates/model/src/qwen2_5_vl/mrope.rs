//! Multimodal rotary positions (M-RoPE) of the Qwen2.5-VL LLM.
//!
//! Every token has three position ids (t, h, w). Text tokens use the same value on all three axes,
//! counting up; the tokens of an image with merged grid `(t, h, w)` get `(s + 0, s + row, s + col)`
//! where `s` is the next free position (still images: the temporal id is 0), and the text after
//! the image resumes at one past the largest id used so far (transformers' `get_rope_index`).
//! The head's `d/2` frequencies are split into `mrope_section = [n_t, n_h, n_w]` blocks: frequency
//! j rotates by the position on the axis its block belongs to.
//!
//! Shapes: ids `(s)` -> positions `(s, 3)` -> a [`RotaryTable`] of `(b, s, d/2)`.
//!
//! ```
//! use bridgevla_model::qwen2_5_vl::mrope::mrope_positions;
//! // text, text, a 1×2×2 merged image (4 tokens, id 9), text
//! let (pos, next) = mrope_positions(&[1, 2, 9, 9, 9, 9, 3], 9, &[[1, 4, 4]], 2)?;
//! assert_eq!(pos, vec![[0, 0, 0], [1, 1, 1], [2, 2, 2], [2, 2, 3], [2, 3, 2], [2, 3, 3], [4, 4, 4]]);
//! assert_eq!(next, 5);
//! # Ok::<(), bridgevla_model::ModelError>(())
//! ```

use candle_core::Device;

use super::config::TextConfig;
use crate::error::{ModelError, Result};
use crate::layers::RotaryTable;

/// Position ids (t, h, w) of each token and one past the largest id (where generation continues).
/// `grids` are the images' patch grids `(t, h, w)` in prompt order; `merge` the spatial merge size.
pub fn mrope_positions(
    input_ids: &[u32],
    image_token_id: u32,
    grids: &[[usize; 3]],
    merge: usize,
) -> Result<(Vec<[u32; 3]>, u32)> {
    let mut pos = Vec::with_capacity(input_ids.len());
    let mut next: u32 = 0;
    let mut i = 0;
    let mut image = 0;
    while i < input_ids.len() {
        if input_ids[i] != image_token_id {
            pos.push([next; 3]);
            next += 1;
            i += 1;
            continue;
        }
        let grid = grids.get(image).ok_or_else(|| ModelError::Shape {
            op: "mrope_positions",
            expected: format!("{} image(s)", grids.len()),
            got: format!("image tokens for image #{}", image + 1),
        })?;
        let (gt, gh, gw) = (grid[0], grid[1] / merge, grid[2] / merge);
        let n = gt * gh * gw;
        let run = input_ids[i..]
            .iter()
            .take_while(|&&t| t == image_token_id)
            .count();
        if run < n {
            return Err(ModelError::Shape {
                op: "mrope_positions",
                expected: format!("{n} image tokens for grid {grid:?}"),
                got: format!("{run}"),
            });
        }
        let mut max = next;
        for _t in 0..gt {
            for r in 0..gh {
                for c in 0..gw {
                    // Still images: temporal id 0 (transformers multiplies by second_per_grid_t = 0).
                    let p = [next, next + r as u32, next + c as u32];
                    max = max.max(p[1]).max(p[2]);
                    pos.push(p);
                }
            }
        }
        next = max + 1;
        i += n;
        image += 1;
    }
    if image != grids.len() {
        return Err(ModelError::Shape {
            op: "mrope_positions",
            expected: format!("image tokens for {} image(s)", grids.len()),
            got: format!("{image}"),
        });
    }
    Ok((pos, next))
}

/// The M-RoPE frequencies and sections of one LLM.
#[derive(Debug, Clone)]
pub struct MRope {
    inv_freq: Vec<f32>,
    section: [usize; 3],
}

impl MRope {
    pub fn new(cfg: &TextConfig) -> Self {
        let d = cfg.head_dim();
        let inv_freq = (0..d / 2)
            .map(|j| (1.0 / cfg.rope_theta.powf(2.0 * j as f64 / d as f64)) as f32)
            .collect();
        let s = &cfg.mrope_section;
        Self {
            inv_freq,
            section: [s[0], s[1], s[2]],
        }
    }

    /// Cos/sin tables `(b, s, d/2)` for positions laid out `(b, s)` row-major.
    pub fn table(&self, positions: &[[u32; 3]], b: usize, device: &Device) -> Result<RotaryTable> {
        let half = self.inv_freq.len();
        let s = positions.len() / b.max(1);
        let mut angles = Vec::with_capacity(positions.len() * half);
        for p in positions {
            for (j, f) in self.inv_freq.iter().enumerate() {
                let axis = if j < self.section[0] {
                    0
                } else if j < self.section[0] + self.section[1] {
                    1
                } else {
                    2
                };
                angles.push(p[axis] as f32 * f);
            }
        }
        Ok(RotaryTable::from_angles(&angles, b, s, half, device)?)
    }
}
