//! LoRA (Hu et al. 2021, as PyTorch's `peft`): a linear layer whose base weight stays frozen and a trainable
//! rank-r update beside it, `y = base(x) + (alpha / r) · (x · Aᵀ) · Bᵀ`.
//!
//! Shapes: `x: (..., in) -> y: (..., out)`, `A = lora_a: (r, in)`, `B = lora_b: (out, r)`, both stored under
//! the layer's own prefix (`...q_proj.lora_a` beside `...q_proj.weight`). A fresh `A` is peft's
//! `kaiming_uniform_(a = √5)`, i.e. uniform in ±1/√in, and a fresh `B` is zero, so a fresh adapter leaves
//! the layer's output exactly the base's. [`LoraLinear::merge`] folds the update into the base weight,
//! `W + (alpha / r) · B · A`, for inference and export.
//!
//! A [`LoraLinear`] without an adapter is its base [`Linear`] and nothing else: the same forward pass, bit
//! for bit, so the models build every projection as one and attach adapters only where [`LoraConfig`] asks.
//!
//! ```
//! use bridgevla_model::layers::{Linear, LoraLinear};
//! use candle_core::{Device, Tensor};
//! let dev = Device::Cpu;
//! let w = Tensor::new(&[[1f32, 2.], [0., -1.]], &dev)?;
//! let mut lin = LoraLinear::from(Linear::from_weights(w, None));
//! let a = Tensor::new(&[[1f32, 1.]], &dev)?; // r = 1
//! let b = Tensor::new(&[[0.5f32], [0.]], &dev)?;
//! lin.set_adapter(a, b, 2.0); // alpha / r = 2
//! let x = Tensor::new(&[[3f32, 4.]], &dev)?;
//! // base: [11, -4]; update: 2 · (3 + 4) · [0.5, 0] = [7, 0].
//! assert_eq!(lin.forward(&x)?.to_vec2::<f32>()?, vec![vec![18., -4.]]);
//! lin.merge()?;
//! assert_eq!(lin.forward(&x)?.to_vec2::<f32>()?, vec![vec![18., -4.]]);
//! # Ok::<(), candle_core::Error>(())
//! ```

use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

use super::{Linear, matmul};

/// The names of an adapter's two matrices under its layer's prefix.
pub const LORA_A: &str = "lora_a";
pub const LORA_B: &str = "lora_b";

/// Whether a variable name is one of an adapter's matrices.
pub fn is_adapter_name(name: &str) -> bool {
    name.rsplit('.')
        .next()
        .is_some_and(|last| last == LORA_A || last == LORA_B)
}

/// A linear layer of the LLM's decoder that can carry an adapter (openpi's `gemma_2b_lora` adapts all seven).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoraTarget {
    QProj,
    KProj,
    VProj,
    OProj,
    GateProj,
    UpProj,
    DownProj,
}

impl LoraTarget {
    pub const ALL: [LoraTarget; 7] = [
        LoraTarget::QProj,
        LoraTarget::KProj,
        LoraTarget::VProj,
        LoraTarget::OProj,
        LoraTarget::GateProj,
        LoraTarget::UpProj,
        LoraTarget::DownProj,
    ];

    /// The layer's checkpoint name (`q_proj`, ..., `down_proj`).
    pub fn name(self) -> &'static str {
        match self {
            LoraTarget::QProj => "q_proj",
            LoraTarget::KProj => "k_proj",
            LoraTarget::VProj => "v_proj",
            LoraTarget::OProj => "o_proj",
            LoraTarget::GateProj => "gate_proj",
            LoraTarget::UpProj => "up_proj",
            LoraTarget::DownProj => "down_proj",
        }
    }

    /// The target a layer name denotes.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// Which of the LLM's linear layers get adapters, and their rank and scale (what `lora.json` holds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoraConfig {
    /// r, at least 1.
    pub rank: usize,
    /// The update is scaled by `alpha / rank`.
    pub alpha: f64,
    pub targets: Vec<LoraTarget>,
}

impl LoraConfig {
    /// `alpha / rank`.
    pub fn scale(&self) -> f64 {
        self.alpha / self.rank as f64
    }

    pub fn targets(&self, t: LoraTarget) -> bool {
        self.targets.contains(&t)
    }
}

/// `A (r, in)` and `B (out, r)` as linear layers, so both products run through our GEMM and its backward.
#[derive(Debug, Clone)]
struct Adapter {
    down: Linear,
    up: Linear,
    scale: f64,
}

/// A [`Linear`] with an optional LoRA adapter; see the module doc.
#[derive(Debug, Clone)]
pub struct LoraLinear {
    base: Linear,
    adapter: Option<Adapter>,
}

impl From<Linear> for LoraLinear {
    fn from(base: Linear) -> Self {
        Self { base, adapter: None }
    }
}

impl LoraLinear {
    /// A plain layer ([`Linear::new`]); [`LoraLinear::attach`] adds an adapter later.
    pub fn new(vb: VarBuilder, in_dim: usize, out_dim: usize, bias: bool) -> Result<Self> {
        Ok(Linear::new(vb, in_dim, out_dim, bias)?.into())
    }

    /// Loads (or, from a `VarMap`, creates) `lora_a (rank, in)` and `lora_b (out, rank)` from `vb`, the
    /// layer's own prefix, and puts the adapter beside the base. Fails on a packed base (its shape is gone).
    pub fn attach(&mut self, vb: VarBuilder, rank: usize, alpha: f64) -> Result<()> {
        let Some(w) = self.base.weight() else {
            candle_core::bail!("lora: cannot attach an adapter to a layer packed for inference")
        };
        let (out_dim, in_dim) = w.dims2()?;
        // peft: kaiming_uniform_(A, a=√5), gain √(2 / (1 + 5)), bound gain·√(3 / in) = 1 / √in.
        let bound = 1.0 / (in_dim as f64).sqrt();
        let a = vb.get_with_hints(
            (rank, in_dim),
            LORA_A,
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        let b = vb.get_with_hints((out_dim, rank), LORA_B, Init::Const(0.))?;
        self.set_adapter(a, b, alpha / rank as f64);
        Ok(())
    }

    /// Puts `a (r, in)` and `b (out, r)` with the update's `scale` (alpha / r) beside the base.
    pub fn set_adapter(&mut self, a: Tensor, b: Tensor, scale: f64) {
        self.adapter = Some(Adapter {
            down: Linear::from_weights(a, None),
            up: Linear::from_weights(b, None),
            scale,
        });
    }

    pub fn has_adapter(&self) -> bool {
        self.adapter.is_some()
    }

    pub fn base(&self) -> &Linear {
        &self.base
    }

    /// Folds the adapter into the base weight, `W + scale · B · A`, and drops it; returns whether there
    /// was one. The merged layer's outputs equal the adapted one's up to f32 rounding (a sum of two
    /// products taken as one product), and it records no gradient for the adapter any more.
    pub fn merge(&mut self) -> Result<bool> {
        let Some(adapter) = self.adapter.take() else {
            return Ok(false);
        };
        let (Some(w), Some(a), Some(b)) = (self.base.weight(), adapter.down.weight(), adapter.up.weight())
        else {
            candle_core::bail!("lora: cannot merge into a layer packed for inference")
        };
        let update = matmul(b, a)?.affine(adapter.scale, 0.)?;
        let merged = (w + update.to_dtype(w.dtype())?)?;
        self.base = Linear::from_weights(merged, self.base.bias().cloned());
        Ok(true)
    }

    /// Packs the base for inference ([`Linear::pack_for_inference`]) unless an adapter is attached (a layer
    /// being trained; merge it first to serve it); returns whether the layer is now packed.
    pub fn pack_for_inference(&mut self) -> Result<bool> {
        if self.adapter.is_some() {
            return Ok(false);
        }
        self.base.pack_for_inference()
    }

    /// `(..., in) -> (..., out)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.base.forward(x)?;
        let Some(adapter) = &self.adapter else {
            return Ok(y);
        };
        // The scale goes on the (rows, r) product, the smallest tensor of the three.
        let mut h = adapter.down.forward(x)?;
        if adapter.scale != 1.0 {
            h = h.affine(adapter.scale, 0.)?;
        }
        y + adapter.up.forward(&h)?
    }
}

/// [`LoraLinear::pack_for_inference`] on each layer; returns how many are packed.
pub fn pack_all_lora(layers: &mut [&mut LoraLinear]) -> Result<usize> {
    let mut packed = 0;
    for layer in layers {
        packed += usize::from(layer.pack_for_inference()?);
    }
    Ok(packed)
}
