//! Gradients: every differentiable layer against central finite differences (f64), the fused
//! (untracked) and composite (tracked) paths against each other, and coverage — no trainable
//! tensor of any model preset may be left without a gradient after `backward()`.
//!
//! candle's fused softmax / rms_norm / rope record no backward pass, so these tests are what
//! catches a layer that silently drops gradients.

use bridgevla_model::layers::rms_norm::{rms_norm, rms_norm_composite};
use bridgevla_model::layers::softmax::{scaled_masked_softmax, softmax_composite};
use bridgevla_model::layers::{
    RotaryTable, causal_mask, scaled_dot_product_attention, silu_mul, softmax_last_dim,
};
use bridgevla_model::qwen2_5_vl::{NameLayout, Qwen25Vl, Qwen25VlConfig};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

/// Deterministic values in [-1, 1) (a 64-bit LCG), so failures reproduce.
fn values(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

fn tensor(shape: &[usize], seed: u64) -> Tensor {
    let n = shape.iter().product();
    Tensor::from_vec(values(n, seed), shape, &Device::Cpu).unwrap()
}

/// Checks d(Σ f(x)·r)/dx of every input against central differences at every element.
fn check_fd(name: &str, inputs: &[Tensor], f: impl Fn(&[Tensor]) -> candle_core::Result<Tensor>) {
    let vars: Vec<Var> = inputs.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
    let tracked: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let out = f(&tracked).unwrap();
    let r = tensor(out.dims(), 99);
    let loss = (&out * &r).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    // The numeric side runs on plain (untracked) tensors, i.e. through the fused kernels.
    let eval = |xs: &[Tensor]| -> f64 {
        (f(xs).unwrap() * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap()
    };
    let h = 1e-6;
    for (i, v) in vars.iter().enumerate() {
        let g = grads
            .get(v)
            .unwrap_or_else(|| panic!("{name}: input {i} got no gradient"));
        let g = g.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let base = inputs[i].flatten_all().unwrap().to_vec1::<f64>().unwrap();
        for k in 0..base.len() {
            let mut plus = inputs.to_vec();
            let mut minus = inputs.to_vec();
            let mut p = base.clone();
            p[k] += h;
            plus[i] = Tensor::from_vec(p, inputs[i].dims(), &Device::Cpu).unwrap();
            let mut m = base.clone();
            m[k] -= h;
            minus[i] = Tensor::from_vec(m, inputs[i].dims(), &Device::Cpu).unwrap();
            let num = (eval(&plus) - eval(&minus)) / (2.0 * h);
            assert!(
                (num - g[k]).abs() <= 1e-6 * (1.0 + num.abs()),
                "{name}: input {i} element {k}: analytic {} vs numeric {num}",
                g[k]
            );
        }
    }
}

// On the CPU, tracked f64 inputs run our fused kernels (softmax, RMSNorm, rotary); the composite
// forms, which other devices use, are checked separately.

#[test]
fn rms_norm_matches_finite_differences() {
    check_fd("rms_norm", &[tensor(&[3, 5], 1), tensor(&[5], 2)], |x| {
        rms_norm(&x[0], &x[1], 1e-6)
    });
    check_fd(
        "rms_norm composite",
        &[tensor(&[3, 5], 1), tensor(&[5], 2)],
        |x| rms_norm_composite(&x[0], &x[1], 1e-6),
    );
}

#[test]
fn softmax_matches_finite_differences_with_masked_entries() {
    let mask = causal_mask(3, 1, &Device::Cpu)
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .squeeze(0)
        .unwrap();
    check_fd("softmax", &[tensor(&[2, 3, 4], 3)], |x| {
        softmax_last_dim(&x[0].broadcast_add(&mask)?)
    });
    check_fd("softmax composite", &[tensor(&[2, 3, 4], 3)], |x| {
        softmax_composite(&x[0].broadcast_add(&mask)?)
    });
    // Attention's fused form: two query heads folded into the rows, one mask per batch element.
    let masks = Tensor::cat(&[&mask, &mask.flip(&[1]).unwrap()], 0)
        .unwrap()
        .unsqueeze(1)
        .unwrap();
    check_fd("scaled masked softmax", &[tensor(&[2, 2, 6, 4], 30)], |x| {
        scaled_masked_softmax(&x[0], 0.7, Some(&masks))
    });
    check_fd("scaled softmax", &[tensor(&[2, 2, 6, 4], 31)], |x| {
        scaled_masked_softmax(&x[0], 1.3, None)
    });
}

/// `softmax(scale · x + mask)` one op at a time, the mask `(b or 1, 1, s_q, s_k)` broadcast over
/// the heads and the query groups folded into `x`'s rows.
fn scaled_masked_softmax_composite(x: &Tensor, scale: f64, mask: &Tensor) -> candle_core::Result<Tensor> {
    let (b, h, rows, s_k) = x.dims4()?;
    let s_q = mask.dim(2)?;
    let scores = (x * scale)?.reshape((b, h, rows / s_q, s_q, s_k))?;
    softmax_composite(
        &scores
            .broadcast_add(&mask.unsqueeze(1)?)?
            .reshape((b, h, rows, s_k))?,
    )
}

#[test]
fn rotary_matches_finite_differences() {
    let angles: Vec<f32> = values(3 * 2, 4).iter().map(|v| (*v * 3.0) as f32).collect();
    let rt = RotaryTable::from_angles(&angles, 1, 3, 2, &Device::Cpu).unwrap();
    check_fd("rotary", &[tensor(&[1, 2, 3, 4], 5)], |x| rt.apply(&x[0]));
    check_fd("rotary composite", &[tensor(&[1, 2, 3, 4], 5)], |x| {
        rt.apply_composite(&x[0])
    });
    // Two batch elements with their own angles, a transposed (non-contiguous) input.
    let angles: Vec<f32> = values(2 * 3 * 2, 13).iter().map(|v| (*v * 3.0) as f32).collect();
    let rt = RotaryTable::from_angles(&angles, 2, 3, 2, &Device::Cpu).unwrap();
    check_fd("rotary batched", &[tensor(&[2, 3, 2, 4], 14)], |x| {
        rt.apply(&x[0].transpose(1, 2)?)
    });
}

#[test]
fn silu_mul_matches_finite_differences() {
    // Gates from −6 to 6: both tails of the logistic function.
    let g = (tensor(&[3, 7], 15) * 6.0).unwrap();
    let u = tensor(&[3, 7], 16);
    check_fd("silu_mul", &[g.clone(), u.clone()], |x| silu_mul(&x[0], &x[1]));
    check_fd("silu_mul composite", &[g, u], |x| x[0].silu()? * &x[1]);
}

#[test]
fn grouped_query_attention_matches_finite_differences() {
    // 4 query heads over 2 KV heads, 3 new queries after 2 cached keys, causal.
    let mask = causal_mask(3, 2, &Device::Cpu).unwrap();
    check_fd(
        "attention",
        &[
            tensor(&[1, 4, 3, 8], 6),
            tensor(&[1, 2, 5, 8], 7),
            tensor(&[1, 2, 5, 8], 8),
        ],
        |x| scaled_dot_product_attention(&x[0], &x[1], &x[2], Some(&mask), 0.35),
    );
}

#[test]
fn fused_and_composite_paths_agree() {
    let x = tensor(&[2, 3, 6, 8], 10).to_dtype(DType::F32).unwrap();
    let w = tensor(&[8], 11).to_dtype(DType::F32).unwrap();
    let diff = |a: Tensor, b: Tensor| -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    };
    let composite = rms_norm_composite(&x, &w, 1e-6).unwrap();
    assert!(diff(rms_norm(&x, &w, 1e-6).unwrap(), composite) < 1e-5);
    let sm = softmax_composite(&x).unwrap();
    assert!(diff(softmax_last_dim(&x).unwrap(), sm) < 1e-6);
    let angles: Vec<f32> = values(2 * 6 * 4, 12).iter().map(|v| (*v * 5.0) as f32).collect();
    let rt = RotaryTable::from_angles(&angles, 2, 6, 4, &Device::Cpu).unwrap();
    assert!(diff(rt.apply(&x).unwrap(), rt.apply_composite(&x).unwrap()) < 1e-5);
    // Untracked, the gate is still fused (one pass): values up to ±40 reach both saturations.
    let g = (&x * 40.0).unwrap();
    let u = x.flip(&[3]).unwrap();
    let composite = (g.silu().unwrap() * &u).unwrap();
    let scale = composite
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(diff(silu_mul(&g, &u).unwrap(), composite) < 1e-6 * scale);
}

/// The f32 gradients of a fused layer (tracked, CPU) against its composite form.
fn fused_grads_match_composite(
    name: &str,
    inputs: &[Tensor],
    fused: impl Fn(&[Tensor]) -> candle_core::Result<Tensor>,
    composite: impl Fn(&[Tensor]) -> candle_core::Result<Tensor>,
) {
    let grads = |f: &dyn Fn(&[Tensor]) -> candle_core::Result<Tensor>| -> (Vec<f32>, Vec<Vec<f32>>) {
        let vars: Vec<Var> = inputs
            .iter()
            .map(|t| Var::from_tensor(&t.to_dtype(DType::F32).unwrap()).unwrap())
            .collect();
        let xs: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let out = f(&xs).unwrap();
        let r = tensor(out.dims(), 77).to_dtype(DType::F32).unwrap();
        let g = (&out * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let gs = vars
            .iter()
            .map(|v| {
                flat(
                    g.get(v)
                        .unwrap_or_else(|| panic!("{name}: an input got no gradient")),
                )
            })
            .collect();
        (flat(&out), gs)
    };
    let (y_fused, g_fused) = grads(&fused);
    let (y_comp, g_comp) = grads(&composite);
    let close = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-5 * (1.0 + y.abs()))
    };
    assert!(close(&y_fused, &y_comp), "{name}: outputs differ");
    for (i, (a, b)) in g_fused.iter().zip(&g_comp).enumerate() {
        assert!(close(a, b), "{name}: gradient of input {i} differs");
    }
}

#[test]
fn fused_kernels_have_the_composite_gradients_in_f32() {
    // Many rows, so the kernels split them over threads, and widths that are not multiples of 16.
    fused_grads_match_composite(
        "rms_norm",
        &[tensor(&[4, 37, 67], 20), tensor(&[67], 21)],
        |x| rms_norm(&x[0], &x[1], 1e-6),
        |x| rms_norm_composite(&x[0], &x[1], 1e-6),
    );
    fused_grads_match_composite(
        "softmax",
        &[tensor(&[3, 41, 53], 22)],
        |x| softmax_last_dim(&x[0]),
        |x| softmax_composite(&x[0]),
    );
    // Additive masks of any finite values: one per batch element, one for all, one per key only.
    for (i, mask_shape) in [[3, 1, 41, 53], [1, 1, 41, 53], [3, 1, 1, 53]].iter().enumerate() {
        let mask = tensor(mask_shape, 40 + i as u64).to_dtype(DType::F32).unwrap();
        fused_grads_match_composite(
            "scaled masked softmax",
            &[tensor(&[3, 2, 82, 53], 27)],
            |x| scaled_masked_softmax(&x[0], 0.6, Some(&mask)),
            |x| scaled_masked_softmax_composite(&x[0], 0.6, &mask),
        );
    }
    let angles: Vec<f32> = values(2 * 29 * 12, 23)
        .iter()
        .map(|v| (*v * 4.0) as f32)
        .collect();
    let rt = RotaryTable::from_angles(&angles, 2, 29, 12, &Device::Cpu).unwrap();
    fused_grads_match_composite(
        "rotary",
        &[tensor(&[2, 5, 29, 24], 24)],
        |x| rt.apply(&x[0]),
        |x| rt.apply_composite(&x[0]),
    );
    fused_grads_match_composite(
        "silu_mul",
        &[
            (tensor(&[4, 37, 67], 25) * 8.0).unwrap(),
            tensor(&[4, 37, 67], 26),
        ],
        |x| silu_mul(&x[0], &x[1]),
        |x| x[0].silu()? * &x[1],
    );
}

/// A model on fresh variables, one 84×140 image (3×5 merged: partial windows) and a short prompt.
fn model_and_loss(
    cfg: &Qwen25VlConfig,
    dtype: DType,
) -> (VarMap, Qwen25Vl, Vec<u32>, Tensor, Vec<[usize; 3]>) {
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, dtype, &Device::Cpu);
    let model = Qwen25Vl::new(vb, cfg, NameLayout::Flat).unwrap();
    let grid = [1, 84 / cfg.vision.patch_size, 140 / cfg.vision.patch_size];
    let n_img = cfg.tokens_per_image(grid);
    let mut ids = vec![1u32, 2, cfg.vision_start_token_id];
    ids.extend(std::iter::repeat_n(cfg.image_token_id, n_img));
    ids.extend([cfg.vision_end_token_id, 5, 6, 7]);
    let rows = grid[1] * grid[2];
    let px = tensor(&[rows, cfg.vision.patch_dim()], 13)
        .to_dtype(dtype)
        .unwrap();
    (vm, model, ids, px, vec![grid])
}

fn lm_loss(model: &Qwen25Vl, ids: &[u32], px: &Tensor, grids: &[[usize; 3]]) -> Tensor {
    let prefix = model.prefix(ids, Some(px), grids).unwrap();
    let logits = model.forward_logits(&prefix).unwrap().squeeze(0).unwrap();
    let s = ids.len();
    let targets = Tensor::new(&ids[1..], &Device::Cpu).unwrap();
    let logits = logits.narrow(0, 0, s - 1).unwrap().to_dtype(DType::F32).unwrap();
    candle_nn::loss::cross_entropy(&logits, &targets).unwrap()
}

fn assert_every_variable_has_a_gradient(name: &str, cfg: &Qwen25VlConfig) {
    let (vm, model, ids, px, grids) = model_and_loss(cfg, DType::F32);
    let loss = lm_loss(&model, &ids, &px, &grids);
    let grads = loss.backward().unwrap();
    let data = vm.data().lock().unwrap();
    assert!(!data.is_empty());
    let mut missing = Vec::new();
    for (key, var) in data.iter() {
        match grads.get(var.as_tensor()) {
            None => missing.push(format!("{key} (none)")),
            Some(g) => {
                let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
                if norm == 0.0 || !norm.is_finite() {
                    missing.push(format!("{key} (|g|² = {norm})"));
                }
            }
        }
    }
    assert!(
        missing.is_empty(),
        "{name}: {} trainable tensors without gradient: {missing:?}",
        missing.len()
    );
}

#[test]
fn every_tiny_parameter_gets_a_gradient() {
    assert_every_variable_has_a_gradient("tiny", &Qwen25VlConfig::tiny());
}

#[test]
fn every_sim_s_parameter_gets_a_gradient() {
    assert_every_variable_has_a_gradient("sim-s", &Qwen25VlConfig::sim_s());
}

#[test]
fn every_bridge_4b_parameter_gets_a_gradient_on_a_two_layer_clone() {
    // SPEC §11: same shapes as Qwen2.5-VL-3B, two vision blocks (one windowed, one full) and two
    // LLM layers; the whole model's weights and gradients would not fit this machine.
    let mut cfg = Qwen25VlConfig::qwen2_5_vl_3b();
    cfg.vision.depth = 2;
    cfg.vision.fullatt_block_indexes = vec![1];
    cfg.text.num_hidden_layers = 2;
    assert_every_variable_has_a_gradient("bridge-4b (2-layer clone)", &cfg);
}

#[test]
fn whole_model_gradient_matches_finite_differences() {
    // f64 end to end on `tiny`: a handful of scalars spread over the vision tower and the LLM.
    let cfg = Qwen25VlConfig::tiny();
    let (vm, model, ids, px, grids) = model_and_loss(&cfg, DType::F64);
    let loss_of = |m: &Qwen25Vl| -> Tensor {
        let prefix = m.prefix(&ids, Some(&px), &grids).unwrap();
        let logits = m.forward_logits(&prefix).unwrap();
        let r = tensor(logits.dims(), 21);
        (logits * r).unwrap().sum_all().unwrap()
    };
    let grads = loss_of(&model).backward().unwrap();
    let data = vm.data().lock().unwrap();
    let names = [
        "visual.patch_embed.proj.weight",
        "visual.blocks.0.attn.qkv.bias",
        "visual.blocks.1.norm2.weight",
        "visual.merger.mlp.0.weight",
        "model.layers.0.self_attn.k_proj.bias",
        "model.layers.1.input_layernorm.weight",
        "model.embed_tokens.weight",
        "model.norm.weight",
    ];
    for name in names {
        let var = data.get(name).unwrap_or_else(|| panic!("no variable {name}"));
        let g = grads
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let base = var.as_tensor().flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let k = base.len() / 3 + 1;
        let h = 1e-5;
        let at = |delta: f64| -> f64 {
            let mut v = base.clone();
            v[k] += delta;
            var.set(&Tensor::from_vec(v, var.as_tensor().dims(), &Device::Cpu).unwrap())
                .unwrap();
            loss_of(&model).to_scalar::<f64>().unwrap()
        };
        let num = (at(h) - at(-h)) / (2.0 * h);
        at(0.0);
        assert!(
            (num - g[k]).abs() <= 1e-5 * (1.0 + num.abs()),
            "{name}[{k}]: analytic {} vs numeric {num}",
            g[k]
        );
    }
}

#[test]
fn fused_kernels_name_mismatched_operands() {
    let x = Var::from_tensor(&tensor(&[2, 3, 5], 30).to_dtype(DType::F32).unwrap()).unwrap();
    let w = tensor(&[4], 31).to_dtype(DType::F32).unwrap();
    let err = rms_norm(x.as_tensor(), &w, 1e-6).unwrap_err().to_string();
    assert!(err.contains("weight of shape [4] for rows of 5"), "{err}");
    let angles = vec![0.5f32; 3 * 2];
    let rt = RotaryTable::from_angles(&angles, 1, 3, 2, &Device::Cpu).unwrap();
    let q = Var::from_tensor(&tensor(&[1, 2, 4, 4], 32).to_dtype(DType::F32).unwrap()).unwrap();
    let err = rt.apply(q.as_tensor()).unwrap_err().to_string();
    assert!(err.contains("needs cos and sin of [1, 4, 2]"), "{err}");
}

#[test]
fn backward_sums_every_contribution_and_keeps_gradients_contiguous() {
    // candle's backward is patched (vendor/README.md): a first contribution is stored, not added to
    // zeros. `x` reaches the loss three times (a transposed view into a product, a square, itself),
    // `w` once: ∂/∂x Σ(xᵀ·w + (x ⊙ x)ᵀ·1 + x) and ∂/∂w checked against their closed forms, and both
    // gradients contiguous, as their variables (a transpose's gradient is a transposed view).
    let x = Var::from_tensor(&tensor(&[3, 4], 50)).unwrap();
    let w = Var::from_tensor(&tensor(&[3, 5], 51)).unwrap();
    let ones = Tensor::ones((3, 5), DType::F64, &Device::Cpu).unwrap();
    let xt = x.as_tensor().t().unwrap();
    let loss = (xt.matmul(w.as_tensor()).unwrap().sum_all().unwrap()
        + x.as_tensor()
            .sqr()
            .unwrap()
            .t()
            .unwrap()
            .matmul(&ones)
            .unwrap()
            .sum_all()
            .unwrap()
        + x.as_tensor().sum_all().unwrap())
    .unwrap();
    let grads = loss.backward().unwrap();
    let (gx, gw) = (grads.get(&x).unwrap(), grads.get(&w).unwrap());
    assert!(gx.is_contiguous() && gw.is_contiguous());
    // ∂/∂x: Σ_j w[i, j] (the product) + 2·x·5 (the squares, summed over 5 columns) + 1.
    let w_rows = w
        .as_tensor()
        .sum_keepdim(1)
        .unwrap()
        .broadcast_as((3, 4))
        .unwrap();
    let want_x = ((w_rows + (x.as_tensor() * 10.0).unwrap()).unwrap() + 1.0).unwrap();
    // ∂/∂w: Σ_k x[i, k], the same for every column.
    let want_w = x
        .as_tensor()
        .sum_keepdim(1)
        .unwrap()
        .broadcast_as((3, 5))
        .unwrap();
    for (got, want) in [(gx, want_x), (gw, want_w)] {
        let d = (got - want)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!(d < 1e-12, "gradient off by {d}");
    }
}
