//! The f32 exponential of the fused kernels: one branch-free loop (Cephes' `expf`), vectorised by the
//! compiler and compiled once per CPU kernel path of [`super::cpu_kernels`] (AVX-512, AVX2 + FMA, the
//! build's baseline). It has no fused multiply-adds (Rust does not contract `a * b + c`), so every path
//! gives the same bits. The SwiGLU gate's logistic function and softmax use it.

use super::cpu_kernels::CpuKernels;

/// `e^x` in f32 to about 2 ulp (Cephes' `expf`: `x = n·ln 2 + r`, a degree-6 polynomial in `r`,
/// then `2^n` through the exponent bits), without branches; inputs are clamped to where `e^x` is a
/// normal f32, so `e^−∞ ≈ 1e−38` (`σ(−∞) = 0` still) and NaN stays NaN.
#[inline(always)]
pub(crate) fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two so that n·LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * LOG2E + 0.5).floor();
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    // n ∈ [−126, 127] after the clamp, so 2^n is a normal number, its biased exponent n + 127 an
    // integer below 2^23: added to 2^23 it is the low bits of that float. (A float-to-int cast
    // would not vectorise: its saturation is done lane by lane.)
    let biased = (n + 127.0 + 8_388_608.0).to_bits().wrapping_sub(0x4B00_0000);
    e * f32::from_bits(biased << 23)
}

/// `x[i] = e^(x[i] − shift)` in place, and exactly 0 where `x[i]` is −∞ (a masked score), for the path
/// `kernels` (one this CPU runs: [`super::cpu_kernels::kernels`] checked it).
pub(crate) fn exp_shifted_into(kernels: CpuKernels, x: &mut [f32], shift: f32) {
    // Checked here too: the unsafe calls below must not trust their caller's word.
    #[cfg(target_arch = "x86_64")]
    match kernels {
        CpuKernels::Avx512 if kernels.is_supported() => {
            // SAFETY: AVX-512F was detected.
            return unsafe { exp_shifted_avx512(x, shift) };
        }
        CpuKernels::Avx2 if kernels.is_supported() => {
            // SAFETY: AVX2 and FMA were detected.
            return unsafe { exp_shifted_avx2(x, shift) };
        }
        _ => {}
    }
    let _ = kernels;
    exp_shifted_plain(x, shift)
}

#[inline(always)]
fn exp_shifted_plain(x: &mut [f32], shift: f32) {
    for v in x.iter_mut() {
        let e = exp_f32(*v - shift);
        *v = if *v == f32::NEG_INFINITY { 0.0 } else { e };
    }
}

/// [`exp_shifted_plain`] compiled for AVX-512.
///
/// # Safety
/// The CPU supports AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn exp_shifted_avx512(x: &mut [f32], shift: f32) {
    exp_shifted_plain(x, shift)
}

/// [`exp_shifted_plain`] compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU supports AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn exp_shifted_avx2(x: &mut [f32], shift: f32) {
    exp_shifted_plain(x, shift)
}

#[cfg(test)]
mod tests {
    use super::{CpuKernels, exp_f32, exp_shifted_into};
    use crate::testing::kernels_to_test;

    #[test]
    fn exp_f32_is_within_a_few_ulp_of_the_library_exp() {
        let mut worst = 0f64;
        for i in 0..=200_000 {
            // The reference takes the same (f32) input.
            let x = (-87.0 + 175.0 * i as f64 / 200_000.0) as f32;
            let want = (x as f64).exp();
            let got = exp_f32(x) as f64;
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(
            worst < 4.0 * f32::EPSILON as f64,
            "worst relative error {worst:e}"
        );
        assert!(exp_f32(f32::NAN).is_nan());
        assert!(exp_f32(f32::NEG_INFINITY) < 1e-37);
    }

    #[test]
    fn every_kernel_path_gives_the_same_shifted_exp_bits_and_masked_entries_are_zero() {
        let x: Vec<f32> = (0..131)
            .map(|i| match i {
                3 | 70 => f32::NEG_INFINITY,
                5 => f32::NAN,
                _ => ((i * 7919) % 2001) as f32 / 10.0 - 150.0,
            })
            .collect();
        let run = |k: CpuKernels| {
            let mut v = x.clone();
            exp_shifted_into(k, &mut v, 20.0);
            v.into_iter().map(f32::to_bits).collect::<Vec<_>>()
        };
        let want = run(CpuKernels::Portable);
        assert_eq!(f32::from_bits(want[3]), 0.0);
        assert_eq!(f32::from_bits(want[70]), 0.0);
        assert!(f32::from_bits(want[5]).is_nan());
        assert_eq!(f32::from_bits(want[0]), exp_f32(x[0] - 20.0));
        for k in kernels_to_test("exp::every_kernel_path", &[CpuKernels::Avx512, CpuKernels::Avx2]) {
            assert_eq!(run(k), want, "{k}");
        }
    }
}
