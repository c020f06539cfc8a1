//! Our CPU GEMM (`layers::gemm`) against a naive f64 product on random and edge shapes, through
//! transposed, strided and non-contiguous views; its thread split (bit-identical for every plan, and
//! to a scalar `mul_add` loop over the same depth blocks); its backward pass against candle's
//! matmul, the exact f64 gradients and central differences; weights packed for inference
//! (bit-identical to the view path); and the routing to candle's matmul where the kernel does not
//! apply (the `portable` path among others).
//!
//! Every test runs each micro-kernel this CPU has (AVX-512, AVX2 + FMA); each one it lacks is
//! reported as a `SKIP` line on stderr and in the skip log (`bridgevla_model::testing`).

use bridgevla_model::layers::cpu_kernels::{CpuKernels, with_kernels};
use bridgevla_model::layers::gemm::{self, Gemm, matmul};
use bridgevla_model::layers::{Linear, is_tracked};
use bridgevla_model::testing::kernels_to_test;
use candle_core::{D, DType, Device, IndexOp, Tensor, Var};

/// Our GEMM's CPU paths, widest first.
const OURS: [CpuKernels; 2] = [CpuKernels::Avx512, CpuKernels::Avx2];

/// Runs `f` on this thread under each of [`OURS`] the CPU has, reporting the others as skipped.
fn for_each_kernel(test: &str, f: impl Fn(CpuKernels)) {
    for k in kernels_to_test(test, &OURS) {
        with_kernels(k, || f(k)).unwrap();
    }
}

/// Our micro-kernels this CPU runs, reporting the others as skipped.
#[cfg(target_arch = "x86_64")]
fn isas(test: &str) -> Vec<gemm::kernel::Isa> {
    kernels_to_test(test, &OURS)
        .into_iter()
        .filter_map(gemm::kernel::Isa::of)
        .collect()
}

/// Deterministic values in [-1, 1) (a 64-bit LCG), so failures reproduce.
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0) as f32
        })
        .collect()
}

fn tensor(shape: &[usize], seed: u64) -> Tensor {
    Tensor::from_vec(values(shape.iter().product(), seed), shape, &Device::Cpu).unwrap()
}

/// The naive product in f64 of `(batch, m, k) · (batch, k, n)` tensors of any rank ≥ 2.
fn reference(a: &Tensor, b: &Tensor) -> Vec<f64> {
    let (ad, bd) = (a.dims(), b.dims());
    let r = ad.len();
    let (m, k, n) = (ad[r - 2], ad[r - 1], bd[r - 1]);
    let batch: usize = ad[..r - 2].iter().product();
    let av = a
        .flatten_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    let bv = b
        .flatten_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    let mut c = vec![0f64; batch * m * n];
    for t in 0..batch {
        for i in 0..m {
            for j in 0..n {
                c[(t * m + i) * n + j] = (0..k)
                    .map(|p| av[(t * m + i) * k + p] * bv[(t * k + p) * n + j])
                    .sum();
            }
        }
    }
    c
}

/// max|Δ| / max|reference| (SPEC §10's parity measure); 0 for an all-zero reference and output.
fn rel_err(got: &Tensor, want: &[f64]) -> f64 {
    let got = got
        .flatten_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    assert_eq!(got.len(), want.len(), "element count");
    let scale = want.iter().fold(0f64, |s, v| s.max(v.abs()));
    let diff = got.iter().zip(want).fold(0f64, |s, (g, w)| s.max((g - w).abs()));
    if scale == 0.0 { diff } else { diff / scale }
}

/// The op itself, bypassing `matmul`'s routing (so 1-row products run the kernel too).
fn op(a: &Tensor, b: &Tensor) -> Tensor {
    a.apply_op2_no_bwd(b, &Gemm).unwrap()
}

/// `(rows, cols)` operands in four layouts holding the same values: contiguous, a transposed view,
/// a column slice of a wider matrix (row stride > cols), and a view with no unit stride at all.
fn layouts(rows: usize, cols: usize, seed: u64) -> Vec<(&'static str, Tensor)> {
    let base = tensor(&[rows, cols], seed);
    let transposed = base.t().unwrap().contiguous().unwrap().t().unwrap();
    let wide = Tensor::cat(
        &[
            &tensor(&[rows, 3], seed + 1),
            &base,
            &tensor(&[rows, 2], seed + 2),
        ],
        1,
    )
    .unwrap()
    .narrow(1, 3, cols)
    .unwrap();
    // (cols, rows, 2) with `base` in channel 1, then (rows, cols): strides (2, 2·rows).
    let interleaved = Tensor::stack(
        &[
            &tensor(&[cols, rows], seed + 3),
            &base.t().unwrap().contiguous().unwrap(),
        ],
        2,
    )
    .unwrap()
    .narrow(2, 1, 1)
    .unwrap()
    .squeeze(2)
    .unwrap()
    .t()
    .unwrap();
    if rows > 1 && cols > 1 {
        assert!(!transposed.is_contiguous() && !wide.is_contiguous() && !interleaved.is_contiguous());
    }
    vec![
        ("contiguous", base),
        ("transposed", transposed),
        ("column slice", wide),
        ("no unit stride", interleaved),
    ]
}

#[test]
fn gemm_matches_an_f64_reference_on_random_and_edge_shapes() {
    for_each_kernel("gemm_matches_an_f64_reference", gemm_matches_an_f64_reference);
}

fn gemm_matches_an_f64_reference(kernels: CpuKernels) {
    // Edges of every blocking level: 1×1×1, single rows/columns, sizes one off the 12 × 32 and
    // 6 × 16 tiles, k not a multiple of anything and above the 256-deep block, m above the 240-row
    // block, n above the AVX2 kernel's 256-column block.
    let shapes = [
        (1, 1, 1),
        (1, 7, 1),
        (5, 1, 3),
        (2, 3, 5),
        (11, 17, 31),
        (12, 32, 32),
        (13, 33, 33),
        (25, 257, 65),
        (7, 600, 3),
        (241, 19, 70),
        (100, 300, 129),
        (7, 17, 300),
    ];
    for (si, &(m, k, n)) in shapes.iter().enumerate() {
        for (an, a) in layouts(m, k, 10 * si as u64) {
            for (bn, b) in layouts(k, n, 10 * si as u64 + 5) {
                let want = reference(&a.contiguous().unwrap(), &b.contiguous().unwrap());
                let got = op(&a, &b);
                assert_eq!(got.dims(), &[m, n]);
                let err = rel_err(&got, &want);
                assert!(
                    err <= 1e-5,
                    "{kernels}: {m}×{k}×{n}, a {an}, b {bn}: relative error {err:e}"
                );
            }
        }
    }
}

#[test]
fn gemm_handles_batches_broadcast_and_unfoldable_leading_dimensions() {
    for_each_kernel("gemm_handles_batches", |_| gemm_handles_batches());
}

fn gemm_handles_batches() {
    // Attention's shapes: (b, h, s, d) · (b, h, d, s) with the second a transposed view.
    let q = tensor(&[2, 3, 37, 20], 1);
    let k = tensor(&[2, 3, 29, 20], 2).t().unwrap();
    let want = reference(&q, &k.contiguous().unwrap());
    assert!(rel_err(&matmul(&q, &k).unwrap(), &want) <= 1e-5);
    // Leading dimensions permuted: they do not fold into one stride, so `matmul` copies them.
    let p = tensor(&[3, 2, 37, 20], 3).transpose(0, 1).unwrap();
    let want = reference(&p.contiguous().unwrap(), &k.contiguous().unwrap());
    assert!(rel_err(&matmul(&p, &k).unwrap(), &want) <= 1e-5);
    // A weight broadcast over the batch (stride 0) is read in place.
    let x = tensor(&[4, 9, 16], 4);
    let w = tensor(&[16, 5], 5)
        .unsqueeze(0)
        .unwrap()
        .broadcast_as((4, 16, 5))
        .unwrap();
    let want = reference(&x, &w.contiguous().unwrap());
    assert!(rel_err(&op(&x, &w), &want) <= 1e-5);
}

#[test]
fn empty_and_zero_depth_products() {
    for_each_kernel("empty_and_zero_depth_products", |_| empty_products());
}

fn empty_products() {
    let zero_k = op(
        &Tensor::zeros((5, 0), DType::F32, &Device::Cpu).unwrap(),
        &Tensor::zeros((0, 4), DType::F32, &Device::Cpu).unwrap(),
    );
    assert_eq!(zero_k.dims(), &[5, 4]);
    assert!(
        zero_k
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .all(|&v| v == 0.0)
    );
    let no_rows = op(
        &Tensor::zeros((0, 3), DType::F32, &Device::Cpu).unwrap(),
        &tensor(&[3, 4], 1),
    );
    assert_eq!(no_rows.dims(), &[0, 4]);
}

/// Row-major `(rows, cols)` data as a kernel operand.
#[cfg(target_arch = "x86_64")]
fn row_major(data: &[f32], cols: usize) -> gemm::kernel::MatRef<'_> {
    gemm::kernel::MatRef {
        data,
        offset: 0,
        batch_stride: 0,
        row_stride: cols,
        col_stride: 1,
    }
}

/// `Wᵀ (k × n)` of a row-major weight `W (n, k)`, as a kernel operand.
#[cfg(target_arch = "x86_64")]
fn transposed(data: &[f32], k: usize) -> gemm::kernel::MatRef<'_> {
    gemm::kernel::MatRef {
        row_stride: 1,
        col_stride: k,
        ..row_major(data, k)
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn packed_weights_give_the_view_paths_products_bit_for_bit() {
    for isa in isas("packed_weights_give_the_view_paths_products") {
        packed_weights_match_the_view_path(isa);
    }
}

#[cfg(target_arch = "x86_64")]
fn packed_weights_match_the_view_path(isa: gemm::kernel::Isa) {
    use gemm::kernel::{Dims, PackedB, gemm as run, gemm_packed};
    // `x · Wᵀ` with W (n, k): one row (a decoding step), edge panels in every dimension, several
    // depth blocks, and products split over threads into parts of one or several packed blocks.
    for (m, k, n) in [
        (1, 7, 5),
        (13, 300, 33),
        (50, 513, 64),
        (226, 600, 1100),
        (300, 260, 2100),
    ] {
        let (x, w, bias) = (values(m * k, 11), values(n * k, 12), values(n, 13));
        let (xv, wt) = (row_major(&x, k), transposed(&w, k));
        let packed = PackedB::new(isa, wt, k, n).unwrap();
        let dims = Dims { batch: 1, m, k, n };
        for threads in [1, 2, 3] {
            for bias in [None, Some(&bias[..])] {
                let want = run(isa, dims, xv, wt, bias, threads).unwrap();
                let got = gemm_packed(dims, xv, &packed, bias, threads).unwrap();
                assert!(
                    got == want,
                    "{isa:?}: {dims:?}, {threads} threads, bias {}: packed differs",
                    bias.is_some()
                );
            }
        }
        let xt = Tensor::from_vec(x.clone(), (m, k), &Device::Cpu).unwrap();
        let wtt = Tensor::from_vec(w.clone(), (n, k), &Device::Cpu)
            .unwrap()
            .t()
            .unwrap();
        let got = gemm_packed(dims, xv, &packed, None, 2).unwrap();
        let got = Tensor::from_vec(got, (m, n), &Device::Cpu).unwrap();
        assert!(rel_err(&got, &reference(&xt, &wtt)) <= 1e-5);
    }
    // A packed weight refuses a product of another depth.
    let (w, x) = (values(40 * 30, 14), values(8 * 31, 15));
    let packed = PackedB::new(isa, transposed(&w, 30), 30, 40).unwrap();
    let dims = Dims {
        batch: 1,
        m: 8,
        k: 31,
        n: 40,
    };
    let err = gemm_packed(dims, row_major(&x, 31), &packed, None, 1).unwrap_err();
    assert!(err.to_string().contains("(30 × 40)"), "{err}");
}

#[test]
fn a_linear_layer_packed_for_inference_keeps_its_outputs_and_refuses_gradients() {
    for_each_kernel("a_linear_layer_packed_for_inference", |_| packed_linear_layer());
}

fn packed_linear_layer() {
    let (w, b) = (tensor(&[70, 90], 21), tensor(&[70], 22));
    let x = tensor(&[2, 30, 90], 23);
    // The weight is packed through its strides: a transposed view packs as its copy would.
    let w_view = tensor(&[90, 70], 24).t().unwrap();
    for (w, bias) in [(&w, None), (&w, Some(b.clone())), (&w_view, None)] {
        let plain = Linear::from_weights(w.clone(), bias.clone());
        let mut packed = plain.clone();
        assert!(packed.pack_for_inference().unwrap());
        assert!(packed.weight().is_none());
        let (want, got) = (plain.forward(&x).unwrap(), packed.forward(&x).unwrap());
        assert_eq!(got.dims(), [2, 30, 70]);
        let diff = (got - want).unwrap().abs().unwrap().max_all().unwrap();
        assert_eq!(diff.to_scalar::<f32>().unwrap(), 0.0);
    }
    // Trainable weights stay as they are, so training is never cut off by a packed layer.
    let var = Var::from_tensor(&w).unwrap();
    let mut trained = Linear::from_weights(var.as_tensor().clone(), None);
    assert!(!trained.pack_for_inference().unwrap());
    assert!(trained.weight().is_some());
    // A tracked input through a packed layer: the backward pass fails instead of dropping ∂x.
    let mut packed = Linear::from_weights(w, None);
    assert!(packed.pack_for_inference().unwrap());
    let xv = Var::from_tensor(&x).unwrap();
    let y = packed.forward(xv.as_tensor()).unwrap();
    let err = y.sum_all().unwrap().backward().unwrap_err();
    assert!(err.to_string().contains("bridgevla-packed-linear"), "{err}");
}

#[cfg(target_arch = "x86_64")]
#[test]
fn every_thread_split_gives_bit_identical_results() {
    for isa in isas("every_thread_split_gives_bit_identical_results") {
        every_thread_split_is_bit_identical(isa);
    }
}

#[cfg(target_arch = "x86_64")]
fn every_thread_split_is_bit_identical(isa: gemm::kernel::Isa) {
    use gemm::kernel::{Dims, MatRef, gemm as run, plan};
    // Each case is large enough to be split: along n (a linear layer, and a batch of products
    // with more rows than one packed A block), along m (a narrow n), and by batch element (many
    // small products). Where parts split along n they share one packing of A, so these cases also
    // check that packing against the one thread's own.
    for (batch, m, k, n) in [
        (1, 60, 300, 700),
        (3, 250, 300, 300),
        (1, 900, 300, 20),
        (16, 40, 64, 50),
    ] {
        let a = values(batch * m * k, 7);
        let b = values(batch * k * n, 8);
        let dims = Dims { batch, m, k, n };
        let view = |data, rows: usize, cols: usize| MatRef {
            data,
            offset: 0,
            batch_stride: rows * cols,
            row_stride: cols,
            col_stride: 1,
        };
        let single = run(isa, dims, view(&a, m, k), view(&b, k, n), None, 1).unwrap();
        assert!(
            single == fma_reference(dims, &a, &b),
            "{isa:?}: {dims:?} differs from the scalar mul_add loop"
        );
        for threads in [2, 3, 4] {
            assert!(
                plan(isa, dims, threads).len() > 1,
                "{dims:?} should split over {threads} threads"
            );
            let split = run(isa, dims, view(&a, m, k), view(&b, k, n), None, threads).unwrap();
            assert!(
                single == split,
                "{isa:?}: {dims:?} over {threads} threads differs from one thread"
            );
            let bias = values(n, 9);
            let with_bias = run(isa, dims, view(&a, m, k), view(&b, k, n), Some(&bias), threads).unwrap();
            let added: Vec<f32> = single.iter().enumerate().map(|(i, c)| c + bias[i % n]).collect();
            assert!(
                with_bias == added,
                "{isa:?}: {dims:?} over {threads} threads: the bias is not added exactly once"
            );
        }
        let at = Tensor::from_vec(a.clone(), (batch, m, k), &Device::Cpu).unwrap();
        let bt = Tensor::from_vec(b.clone(), (batch, k, n), &Device::Cpu).unwrap();
        let c = Tensor::from_vec(single, (batch, m, n), &Device::Cpu).unwrap();
        assert!(rel_err(&c, &reference(&at, &bt)) <= 1e-5);
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn views_outside_their_buffer_are_refused() {
    for isa in isas("views_outside_their_buffer_are_refused") {
        views_outside_are_refused(isa);
    }
}

#[cfg(target_arch = "x86_64")]
fn views_outside_are_refused(isa: gemm::kernel::Isa) {
    use gemm::kernel::{Dims, MatRef, gemm as run};
    let data = vec![0f32; 10];
    let a = MatRef {
        data: &data,
        offset: 0,
        batch_stride: 0,
        row_stride: 4,
        col_stride: 1,
    };
    let err = run(
        isa,
        Dims {
            batch: 1,
            m: 3,
            k: 4,
            n: 1,
        },
        a,
        a,
        None,
        1,
    )
    .unwrap_err();
    assert_eq!(
        err,
        gemm::GemmError::OutOfBounds {
            operand: "a",
            index: 11,
            len: 10
        }
    );
}

#[test]
fn matmul_bias_adds_the_bias_once_to_every_row() {
    for_each_kernel("matmul_bias_adds_the_bias_once", |_| {
        matmul_bias_adds_the_bias_once()
    });
}

fn matmul_bias_adds_the_bias_once() {
    // Several depth blocks (k > 256), edge tiles, a batch, and a product split over threads.
    for (shape_a, shape_b) in [
        (vec![30, 600], vec![600, 70]),
        (vec![3, 13, 40], vec![3, 40, 33]),
        (vec![500, 300], vec![300, 900]),
    ] {
        let a = tensor(&shape_a, 1);
        let b = tensor(&shape_b, 2);
        let n = shape_b[shape_b.len() - 1];
        let bias = tensor(&[n], 3);
        let fused = gemm::matmul_bias(&a, &b, &bias).unwrap();
        let want = matmul(&a, &b).unwrap().broadcast_add(&bias).unwrap();
        assert_eq!(fused.dims(), want.dims());
        let diff = (fused - want).unwrap().abs().unwrap().max_all().unwrap();
        assert_eq!(diff.to_scalar::<f32>().unwrap(), 0.0, "{shape_a:?} · {shape_b:?}");
    }
    // No depth: the product is the bias alone.
    let empty = gemm::matmul_bias(&tensor(&[5, 0], 1), &tensor(&[0, 3], 2), &tensor(&[3], 3)).unwrap();
    let bias_rows = tensor(&[3], 3).unsqueeze(0).unwrap().repeat((5, 1)).unwrap();
    let diff = (empty - bias_rows).unwrap().abs().unwrap().max_all().unwrap();
    assert_eq!(diff.to_scalar::<f32>().unwrap(), 0.0);
    // A bias of the wrong length is refused (by broadcast_add's shape check), not read past its end.
    assert!(gemm::matmul_bias(&tensor(&[8, 4], 1), &tensor(&[4, 6], 2), &tensor(&[5], 3)).is_err());
}

/// Gradients of `Σ matmul(a, b) ⊙ r` for a and b.
fn grads_of(a: &Tensor, b: &Tensor, r: &Tensor, f: impl Fn(&Tensor, &Tensor) -> Tensor) -> (Tensor, Tensor) {
    let (va, vb) = (Var::from_tensor(a).unwrap(), Var::from_tensor(b).unwrap());
    let out = f(va.as_tensor(), vb.as_tensor());
    let grads = (out * r).unwrap().sum_all().unwrap().backward().unwrap();
    (grads.get(&va).unwrap().clone(), grads.get(&vb).unwrap().clone())
}

#[test]
fn backward_matches_candle_the_exact_gradients_and_finite_differences() {
    for_each_kernel("backward_matches_candle", |_| backward_matches());
}

fn backward_matches() {
    for (batch, m, k, n) in [(1, 13, 70, 37), (3, 20, 9, 33)] {
        let a = tensor(&[batch, m, k], 1);
        let b = tensor(&[batch, k, n], 2);
        let r = tensor(&[batch, m, n], 3);
        let (ga, gb) = grads_of(&a, &b, &r, |a, b| {
            let out = matmul(a, b).unwrap();
            assert!(is_tracked(&out), "the op records its backward pass");
            out
        });
        let (ca, cb) = grads_of(&a, &b, &r, |a, b| a.matmul(b).unwrap());
        // Exact: ∂a = r · bᵀ, ∂b = aᵀ · r, in f64.
        let want_a = reference(&r, &b.t().unwrap().contiguous().unwrap());
        let want_b = reference(&a.t().unwrap().contiguous().unwrap(), &r);
        for (name, got, candle, want) in [("a", &ga, &ca, &want_a), ("b", &gb, &cb, &want_b)] {
            let candle = candle
                .flatten_all()
                .unwrap()
                .to_dtype(DType::F64)
                .unwrap()
                .to_vec1::<f64>()
                .unwrap();
            let vs_candle = rel_err(got, &candle);
            let exact = rel_err(got, want);
            assert!(vs_candle <= 1e-5, "∂{name} vs candle's matmul: {vs_candle:e}");
            assert!(exact <= 1e-5, "∂{name} vs the exact f64 gradient: {exact:e}");
        }
        // Central differences at every element. The loss is linear in each input, so a large step
        // has no truncation error and the f32 rounding of the loss stays small against it.
        let loss = |a: &Tensor, b: &Tensor| -> f64 {
            (matmul(a, b).unwrap() * &r)
                .unwrap()
                .to_dtype(DType::F64)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        };
        let h = 0.5f32;
        for (which, x, g) in [(0, &a, &ga), (1, &b, &gb)] {
            let base = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let g = g.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let scale = g.iter().fold(0f32, |s, v| s.max(v.abs())) as f64;
            for e in 0..base.len() {
                let bump = |d: f32| {
                    let mut v = base.clone();
                    v[e] += d;
                    Tensor::from_vec(v, x.dims(), &Device::Cpu).unwrap()
                };
                let (plus, minus) = if which == 0 {
                    (loss(&bump(h), &b), loss(&bump(-h), &b))
                } else {
                    (loss(&a, &bump(h)), loss(&a, &bump(-h)))
                };
                let fd = (plus - minus) / (2.0 * h as f64);
                assert!(
                    (fd - g[e] as f64).abs() <= 1e-4 * scale,
                    "input {which}, element {e}: fd {fd} vs {}",
                    g[e]
                );
            }
        }
    }
}

#[test]
fn linear_gradients_through_the_op_match_candles_matmul() {
    for_each_kernel("linear_gradients_through_the_op", |_| linear_gradients_match());
}

fn linear_gradients_match() {
    let x = tensor(&[2, 9, 24], 1);
    let w = Var::from_tensor(&tensor(&[40, 24], 2)).unwrap();
    let bias = Var::from_tensor(&tensor(&[40], 3)).unwrap();
    let xv = Var::from_tensor(&x).unwrap();
    let lin = Linear::from_weights(w.as_tensor().clone(), Some(bias.as_tensor().clone()));
    let r = tensor(&[2, 9, 40], 4);
    let ours = (lin.forward(xv.as_tensor()).unwrap() * &r)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let plain = xv
        .as_tensor()
        .reshape((18, 24))
        .unwrap()
        .matmul(&w.as_tensor().t().unwrap())
        .unwrap();
    let plain = plain
        .broadcast_add(bias.as_tensor())
        .unwrap()
        .reshape((2, 9, 40))
        .unwrap();
    let theirs = (plain * &r).unwrap().sum_all().unwrap().backward().unwrap();
    for v in [&xv, &w, &bias] {
        let want = theirs
            .get(v)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        assert!(rel_err(ours.get(v).unwrap(), &want) <= 1e-5);
    }
}

#[test]
fn other_dtypes_short_products_and_bad_shapes_route_or_fail_clearly() {
    let a64 = tensor(&[8, 5], 1).to_dtype(DType::F64).unwrap();
    let b64 = tensor(&[5, 3], 2).to_dtype(DType::F64).unwrap();
    assert!(!gemm::uses_kernel(&a64, &b64), "f64 keeps candle's matmul");
    let want = a64
        .matmul(&b64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    assert_eq!(
        matmul(&a64, &b64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap(),
        want
    );
    let row = tensor(&[1, 16], 3);
    assert!(
        !gemm::uses_kernel(&row, &tensor(&[16, 4], 4)),
        "a 1-row product goes to candle"
    );
    for_each_kernel("other_dtypes_short_products_and_bad_shapes", |_| {
        assert!(gemm::uses_kernel(&tensor(&[8, 5], 1), &tensor(&[5, 3], 2)));
        let err = tensor(&[8, 5], 1)
            .apply_op2_no_bwd(&tensor(&[4, 3], 2), &Gemm)
            .unwrap_err();
        assert!(
            err.to_string().contains("gemm: cannot multiply [8, 5] by [4, 3]"),
            "{err}"
        );
        let err = matmul(&tensor(&[2, 8, 5], 1), &tensor(&[3, 5, 3], 2)).unwrap_err();
        assert!(err.to_string().contains("cannot multiply"), "{err}");
    });
    // Indexing and reductions over a result work as for any tensor (the op's shape is right).
    let c = matmul(&tensor(&[6, 4], 5), &tensor(&[4, 7], 6)).unwrap();
    assert_eq!(c.i(2).unwrap().dims(), &[7]);
    assert_eq!(c.sum(D::Minus1).unwrap().dims(), &[6]);
}

/// The kernels' sums in scalar code, for row-major `(batch, m, k) · (batch, k, n)` data: per depth
/// block of [`gemm::kernel::KC`], one `mul_add` per depth in order from zero, added to the earlier
/// blocks' sum. The same operations in the same order as both micro-kernels, so the same bits.
#[cfg(target_arch = "x86_64")]
fn fma_reference(dims: gemm::kernel::Dims, a: &[f32], b: &[f32]) -> Vec<f32> {
    let gemm::kernel::Dims { batch, m, k, n } = dims;
    let mut c = vec![0f32; batch * m * n];
    for t in 0..batch {
        for i in 0..m {
            for j in 0..n {
                let mut total = 0f32;
                for pc in (0..k).step_by(gemm::kernel::KC) {
                    let mut s = 0f32;
                    for p in pc..k.min(pc + gemm::kernel::KC) {
                        s = a[(t * m + i) * k + p].mul_add(b[(t * k + p) * n + j], s);
                    }
                    total = if pc == 0 { s } else { s + total };
                }
                c[(t * m + i) * n + j] = total;
            }
        }
    }
    c
}

/// A `(rows, cols)` kernel operand at `offset` with the given strides.
#[cfg(target_arch = "x86_64")]
fn strided(data: &[f32], offset: usize, row_stride: usize, col_stride: usize) -> gemm::kernel::MatRef<'_> {
    gemm::kernel::MatRef {
        data,
        offset,
        batch_stride: 0,
        row_stride,
        col_stride,
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn every_kernel_gives_the_scalar_fma_loops_bits_through_every_view() {
    use gemm::kernel::{Dims, gemm as run};
    // Edge tiles of both kernels, several depth blocks (one of them short), and the strided and
    // transposed views of `layouts` (packed through the transposition and the strided paths).
    for isa in isas("every_kernel_gives_the_scalar_fma_loops_bits") {
        for (m, k, n) in [(1, 1, 1), (13, 33, 17), (25, 600, 70), (7, 257, 300)] {
            let (a, b) = (tensor(&[m, k], 31), tensor(&[k, n], 32));
            let want = fma_reference(
                Dims { batch: 1, m, k, n },
                &a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                &b.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            );
            for (an, av) in layouts(m, k, 31) {
                for (bn, bv) in layouts(k, n, 32) {
                    let view = |t: &Tensor| -> (Vec<f32>, usize, usize, usize) {
                        let (storage, layout) = t.storage_and_layout();
                        let candle_core::Storage::Cpu(candle_core::CpuStorage::F32(data)) = &*storage else {
                            panic!("f32 CPU tensor expected")
                        };
                        (
                            data.clone(),
                            layout.start_offset(),
                            layout.stride()[0],
                            layout.stride()[1],
                        )
                    };
                    let ((ad, ao, ar, ac), (bd, bo, br, bc)) = (view(&av), view(&bv));
                    for threads in [1, 2] {
                        let got = run(
                            isa,
                            Dims { batch: 1, m, k, n },
                            strided(&ad, ao, ar, ac),
                            strided(&bd, bo, br, bc),
                            None,
                            threads,
                        )
                        .unwrap();
                        assert!(
                            got == want,
                            "{isa:?}: {m}×{k}×{n}, a {an}, b {bn}, {threads} threads: not the scalar loop's bits"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn the_portable_path_uses_candles_matmul_and_the_op_says_so() {
    with_kernels(CpuKernels::Portable, || {
        let (a, b) = (tensor(&[8, 5], 1), tensor(&[5, 3], 2));
        assert!(!gemm::available());
        assert!(!gemm::uses_kernel(&a, &b));
        let want = a
            .matmul(&b)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let got = matmul(&a, &b)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(got, want);
        let linear = Linear::from_weights(tensor(&[3, 5], 3), None);
        let mut packed = linear.clone();
        assert!(
            !packed.pack_for_inference().unwrap(),
            "nothing to pack for on portable"
        );
        let err = a.apply_op2_no_bwd(&b, &Gemm).unwrap_err();
        assert!(err.to_string().contains("portable"), "{err}");
    })
    .unwrap();
}
