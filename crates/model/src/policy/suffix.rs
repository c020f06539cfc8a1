//! The action suffix (SPEC §4): three blocks of k tokens in the order `wrist3d → eef6d → gripper`, each
//! present or absent per sample.
//!
//! - Input: per component `x_c: (b, k, d_c)` → its own projection `d_c → width`; time enters as in pi0,
//!   `W_out · swish(W_in · [W_c·x ; sincos(τ)])` with one time MLP shared by the blocks, plus a learned
//!   per-component embedding. Absent blocks are fed zeros.
//! - Optional proprioceptive state (an ablation; [`bridgevla_actions::robot_state`]): `W_s · [s ; 1]`, no
//!   bias, added to every token; a sample without a state (human data) feeds zeros, so nothing is added.
//! - Output: the expert's hidden states of each block → its own projection `width → d_c`.
//! - Mask `(b, 1, 3k, p + 3k)`: present tokens see every valid prefix token; block-causal between blocks
//!   (a block sees itself and every earlier present block), or bidirectional as an option; nothing attends
//!   to an absent block, whose queries see only themselves (an all-masked softmax row would be NaN).
//! - Positions: token i of every block gets `P + i`, P one past the prefix's largest position, on all three
//!   M-RoPE axes (timestep-aligned, so dropping a block shifts nothing).

use bridgevla_actions::{Component, ComponentSet, STATE_DIM};
use candle_core::{D, DType, Device, Result, Tensor};
use candle_nn::VarBuilder;

use crate::layers::{Linear, RotaryTable};
use crate::qwen2_5_vl::mrope::MRope;

/// How suffix blocks see each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SuffixAttention {
    /// A block sees itself and the present blocks before it (the paper's ordering prior).
    #[default]
    BlockCausal,
    /// Every present block sees every other (ablation).
    Bidirectional,
}

/// pi0's sin-cos embedding of τ: `(b) -> (b, width)`, periods from 4e-3 to 4.0.
pub fn sincos_time(tau: &Tensor, width: usize) -> Result<Tensor> {
    let (min_p, max_p) = (4e-3f64, 4.0f64);
    let half = width / 2;
    let scale: Vec<f32> = (0..half)
        .map(|i| {
            let frac = if half > 1 {
                i as f64 / (half - 1) as f64
            } else {
                0.0
            };
            (2.0 * std::f64::consts::PI / (min_p * (max_p / min_p).powf(frac))) as f32
        })
        .collect();
    let scale = Tensor::from_vec(scale, (1, half), tau.device())?.to_dtype(tau.dtype())?;
    let x = tau.unsqueeze(1)?.broadcast_mul(&scale)?;
    Tensor::cat(&[x.sin()?, x.cos()?], D::Minus1)
}

fn swish(x: &Tensor) -> Result<Tensor> {
    // x·σ(x), from differentiable ops (candle's fused silu has a backward, but this keeps it explicit).
    x * candle_nn::ops::sigmoid(x)?
}

/// Input and output layers of the three blocks.
#[derive(Debug, Clone)]
pub struct ActionTokens {
    in_proj: Vec<Linear>,
    out_proj: Vec<Linear>,
    time_in: Linear,
    time_out: Linear,
    component_emb: Tensor,
    /// `STATE_DIM + 1 → width` (the extra input is 1 where a state is present), when the policy takes one.
    state_proj: Option<Linear>,
    width: usize,
    horizon: usize,
}

impl ActionTokens {
    pub fn new(vb: VarBuilder, width: usize, horizon: usize, state: bool) -> Result<Self> {
        let in_proj = Component::ALL
            .iter()
            .map(|c| {
                Linear::new(
                    vb.pp(format!("action_in_proj.{}", c.name())),
                    c.dim(),
                    width,
                    true,
                )
            })
            .collect::<Result<_>>()?;
        let out_proj = Component::ALL
            .iter()
            .map(|c| {
                Linear::new(
                    vb.pp(format!("action_out_proj.{}", c.name())),
                    width,
                    c.dim(),
                    true,
                )
            })
            .collect::<Result<_>>()?;
        let component_emb = vb.get_with_hints(
            (Component::ALL.len(), width),
            "component_embedding",
            candle_nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        )?;
        Ok(ActionTokens {
            in_proj,
            out_proj,
            time_in: Linear::new(vb.pp("action_time_mlp_in"), 2 * width, width, true)?,
            time_out: Linear::new(vb.pp("action_time_mlp_out"), width, width, true)?,
            component_emb,
            state_proj: state
                .then(|| Linear::new(vb.pp("state_proj"), STATE_DIM + 1, width, false))
                .transpose()?,
            width,
            horizon,
        })
    }

    /// Whether the tokens take a proprioceptive state.
    pub fn takes_state(&self) -> bool {
        self.state_proj.is_some()
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// `x[c]: (b, k, d_c)` for the three components, `tau: (b)` and, when the tokens take one, the state
    /// `(b, STATE_DIM + 1)` -> tokens `(b, 3k, width)`.
    pub fn embed(&self, x: &[Tensor; 3], tau: &Tensor, state: Option<&Tensor>) -> Result<Tensor> {
        let (b, k) = (tau.dim(0)?, self.horizon);
        let t = sincos_time(tau, self.width)?
            .unsqueeze(1)?
            .broadcast_as((b, k, self.width))?;
        let mut blocks = Vec::with_capacity(3);
        for (i, xc) in x.iter().enumerate() {
            let a = self.in_proj[i].forward(xc)?;
            let h = self.time_in.forward(&Tensor::cat(&[&a, &t], D::Minus1)?)?;
            let h = self.time_out.forward(&swish(&h)?)?;
            let e = self.component_emb.narrow(0, i, 1)?.unsqueeze(0)?; // (1, 1, width)
            blocks.push(h.broadcast_add(&e)?);
        }
        let tokens = Tensor::cat(&blocks, 1)?;
        match (&self.state_proj, state) {
            (Some(proj), Some(s)) => tokens.broadcast_add(&proj.forward(s)?.unsqueeze(1)?),
            _ => Ok(tokens),
        }
    }

    /// Expert outputs `(b, 3k, width)` -> per-component velocities `(b, k, d_c)`.
    pub fn project_out(&self, h: &Tensor) -> Result<[Tensor; 3]> {
        let k = self.horizon;
        let out = |i: usize| self.out_proj[i].forward(&h.narrow(1, i * k, k)?);
        Ok([out(0)?, out(1)?, out(2)?])
    }
}

/// The additive suffix mask `(b, 1, 3k, p + 3k)` (0 = attend, −∞ = blocked).
/// `prefix_valid[j]` marks sample j's real (not padding) prefix tokens; `present[j]` its blocks.
pub fn suffix_mask(
    prefix_valid: &[Vec<bool>],
    present: &[ComponentSet],
    k: usize,
    mode: SuffixAttention,
    device: &Device,
) -> Result<Tensor> {
    let b = present.len();
    let p = prefix_valid.first().map_or(0, Vec::len);
    let n = 3 * k;
    let mut m = vec![f32::NEG_INFINITY; b * n * (p + n)];
    for j in 0..b {
        let blocks: Vec<bool> = Component::ALL.iter().map(|&c| present[j].contains(c)).collect();
        for qi in 0..n {
            let qb = qi / k;
            let row = &mut m[(j * n + qi) * (p + n)..(j * n + qi + 1) * (p + n)];
            if !blocks[qb] {
                row[p + qi] = 0.0;
                continue;
            }
            for (s, v) in prefix_valid[j].iter().enumerate() {
                if *v {
                    row[s] = 0.0;
                }
            }
            for ki in 0..n {
                let kb = ki / k;
                let visible = match mode {
                    SuffixAttention::BlockCausal => kb <= qb,
                    SuffixAttention::Bidirectional => true,
                };
                if blocks[kb] && visible {
                    row[p + ki] = 0.0;
                }
            }
        }
    }
    Tensor::from_vec(m, (b, 1, n, p + n), device)
}

/// Rotary table of the suffix: token i of every block at `next_position[j] + i` on all M-RoPE axes.
pub fn suffix_rope(mrope: &MRope, next_position: &[u32], k: usize, device: &Device) -> Result<RotaryTable> {
    let positions: Vec<[u32; 3]> = next_position
        .iter()
        .flat_map(|&p| (0..3).flat_map(move |_| (0..k as u32).map(move |i| [p + i; 3])))
        .collect();
    mrope
        .table(&positions, next_position.len(), device)
        .map_err(|e| candle_core::Error::Msg(e.to_string()))
}

/// `(b, k, d_c)` mask (in `dtype`) of the loss entries of one component: block present in the draw and step not padded.
pub fn entry_mask(
    c: Component,
    targets: &[ComponentSet],
    is_pad: &[Vec<bool>],
    dtype: DType,
    device: &Device,
) -> Result<Tensor> {
    let (b, k, d) = (targets.len(), is_pad.first().map_or(0, Vec::len), c.dim());
    let mut m = Vec::with_capacity(b * k * d);
    for (set, pads) in targets.iter().zip(is_pad) {
        for pad in pads {
            let on = set.contains(c) && !pad;
            m.extend(std::iter::repeat_n(if on { 1f32 } else { 0.0 }, d));
        }
    }
    Tensor::from_vec(m, (b, k, d), device)?.to_dtype(dtype)
}
