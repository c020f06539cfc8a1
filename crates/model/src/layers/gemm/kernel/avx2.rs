//! The AVX2 + FMA micro-kernel of [`super`]: 6 × 16 tiles (12 of the 16 ymm registers accumulate,
//! two hold B's vectors, one the broadcast A value), written with intrinsics, and the 8 × 8
//! register transposition the packing uses.
//!
//! Without AVX-512 there is no embedded broadcast: each A value is one `vbroadcastss` load, and
//! each depth is 2 loads of B, 6 broadcasts and 12 FMAs (the two FMA pipes' 6 cycles), so loads
//! (8 per 6 cycles) stay under the load ports' limit. The compiler keeps the 12 accumulators in
//! registers here, and the same loop in inline assembly measured no faster (Zen 3, one thread,
//! the LLM's products, 7 alternating rounds). 4 × 24 tiles (3 B vectors, 4 broadcasts a depth)
//! spill an accumulator when compiled; in assembly they were 1-5 % slower than 6 × 16 on the same
//! products (a 24-KiB B micro-panel, and more padding of n = 256 to whole tiles).

use std::arch::x86_64::{
    __m128i, __m256, __m256i, _MM_HINT_T0, _MM_HINT_T1, _mm_castps_si128, _mm_movehl_ps, _mm_prefetch,
    _mm_store_ss, _mm_storel_epi64, _mm_storeu_ps, _mm256_add_ps, _mm256_broadcast_ss,
    _mm256_castps256_ps128, _mm256_cmpgt_epi32, _mm256_extractf128_ps, _mm256_fmadd_ps, _mm256_loadu_ps,
    _mm256_maskload_ps, _mm256_permute2f128_ps, _mm256_set1_epi32, _mm256_setr_epi32, _mm256_setzero_ps,
    _mm256_shuffle_ps, _mm256_storeu_ps, _mm256_unpackhi_ps, _mm256_unpacklo_ps,
};

use super::{Isa, Kernel};

/// The AVX2 + FMA kernel.
pub(super) struct Avx2;

/// Rows of one micro-tile: 6 rows × 2 vectors = 12 accumulators of the 16 ymm registers, leaving
/// room for the two B vectors and the broadcast A value.
const MR: usize = 6;
/// Columns of one micro-tile: two 8-lane f32 vectors.
const NR: usize = 16;

// SAFETY: the functions below keep to the contracts of `Kernel` (see their own docs).
unsafe impl Kernel for Avx2 {
    const ISA: Isa = Isa::Avx2;
    const MR: usize = MR;
    const NR: usize = NR;
    const LANES: usize = 8;
    /// MC × KC × 4 B = 240 KiB of A (packed per block when A is not packed whole).
    const MC: usize = 240;
    /// KC × NC × 4 B = 256 KiB of the 512 KiB L2 (Zen 3), beside the A micro-panel (6 KiB) and
    /// the B micro-panel (16 KiB) in the 32 KiB L1d. (512 measured 1-2 % slower on the LLM's
    /// products on Zen 3.)
    const NC: usize = 256;
    /// This block and the next one, prefetched while this one is used: 2 × 192 KiB of the L2.
    /// (96 and 384 measured the same on the LLM's products on Zen 3, within 1 %.)
    const NC_PACKED: usize = 192;

    #[inline(always)]
    unsafe fn transpose_into(runs: &[&[f32]], depth: usize, dst: &mut [f32], ld: usize, width: usize) {
        // SAFETY: AVX2 is present (caller).
        unsafe { transpose_into(runs, depth, dst, ld, width) }
    }

    #[inline(always)]
    unsafe fn micro_kernel(
        kc: usize,
        a: *const f32,
        b: *const f32,
        c: *mut f32,
        ldc: usize,
        mr: usize,
        nr: usize,
        accumulate: bool,
        bias: *const f32,
        prefetch: *const f32,
    ) {
        // SAFETY: the trait's contract is `micro_kernel`'s.
        unsafe { micro_kernel(kc, a, b, c, ldc, mr, nr, accumulate, bias, prefetch) }
    }
}

/// The lane mask selecting the first `count` (≤ 8) lanes, as `maskload` / `maskstore` take it.
#[target_feature(enable = "avx2")]
fn lanes(count: usize) -> __m256i {
    _mm256_cmpgt_epi32(
        _mm256_set1_epi32(count.min(8) as i32),
        _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
    )
}

/// Stores the first `width` (≤ 8) lanes of `v` at `dst` in pieces of 8, 4, 2 and 1 lanes.
/// (`vmaskmovps` would do it in one instruction, but its stores are slow on AMD's cores: masked
/// stores in the packing made the LLM's k/v projection a fifth slower on Zen 3.)
///
/// # Safety
/// AVX is present and `dst` has `width` writable f32.
#[target_feature(enable = "avx2")]
unsafe fn store_lanes(dst: *mut f32, v: __m256, width: usize) {
    // SAFETY: every store below writes lanes below `width` only (caller: inside `dst`).
    unsafe {
        if width >= 8 {
            return _mm256_storeu_ps(dst, v);
        }
        let (mut rest, mut at) = (_mm256_castps256_ps128(v), 0);
        if width >= 4 {
            _mm_storeu_ps(dst, rest);
            rest = _mm256_extractf128_ps::<1>(v);
            at = 4;
        }
        if width - at >= 2 {
            _mm_storel_epi64(dst.add(at).cast::<__m128i>(), _mm_castps_si128(rest));
            rest = _mm_movehl_ps(rest, rest);
            at += 2;
        }
        if width > at {
            _mm_store_ss(dst.add(at), rest);
        }
    }
}

/// Writes the transposition of up to 8 contiguous runs of `depth` values: `dst[p·ld + i] =
/// runs[i][p]` for `p < depth` and `i < width`, with zeros in the lanes past `runs.len()`.
/// Works in 8 × 8 blocks in registers; the last, shorter block uses masked loads.
#[target_feature(enable = "avx2")]
fn transpose_into(runs: &[&[f32]], depth: usize, dst: &mut [f32], ld: usize, width: usize) {
    debug_assert!(runs.len() <= 8 && width <= 8 && runs.iter().all(|r| r.len() == depth));
    for p0 in (0..depth).step_by(8) {
        let len = 8.min(depth - p0);
        let load = lanes(len);
        let mut block = [_mm256_setzero_ps(); 8];
        for (v, run) in block.iter_mut().zip(runs) {
            let src = &run[p0..p0 + len];
            // SAFETY: a full load reads 8 values of `src` when it has them; otherwise the mask
            // enables only the first `len` lanes, all inside `src`.
            *v = unsafe {
                if len == 8 {
                    _mm256_loadu_ps(src.as_ptr())
                } else {
                    _mm256_maskload_ps(src.as_ptr(), load)
                }
            };
        }
        transpose8(&mut block);
        for (q, v) in block.iter().enumerate().take(len) {
            let row = &mut dst[(p0 + q) * ld..(p0 + q) * ld + width];
            // SAFETY: `row` holds `width` f32.
            unsafe { store_lanes(row.as_mut_ptr(), *v, width) };
        }
    }
}

/// Transposes an 8 × 8 block held as 8 row vectors, in 3 shuffle stages: pairs of rows
/// interleaved, then 2 × 2 blocks, then the 128-bit halves.
#[target_feature(enable = "avx2")]
fn transpose8(r: &mut [__m256; 8]) {
    let mut t = [_mm256_setzero_ps(); 8];
    for i in 0..4 {
        t[2 * i] = _mm256_unpacklo_ps(r[2 * i], r[2 * i + 1]);
        t[2 * i + 1] = _mm256_unpackhi_ps(r[2 * i], r[2 * i + 1]);
    }
    let mut s = [_mm256_setzero_ps(); 8];
    for base in [0, 4] {
        s[base] = _mm256_shuffle_ps::<0x44>(t[base], t[base + 2]);
        s[base + 1] = _mm256_shuffle_ps::<0xEE>(t[base], t[base + 2]);
        s[base + 2] = _mm256_shuffle_ps::<0x44>(t[base + 1], t[base + 3]);
        s[base + 3] = _mm256_shuffle_ps::<0xEE>(t[base + 1], t[base + 3]);
    }
    for j in 0..4 {
        r[j] = _mm256_permute2f128_ps::<0x20>(s[j], s[j + 4]);
        r[j + 4] = _mm256_permute2f128_ps::<0x31>(s[j], s[j + 4]);
    }
}

/// One depth of the 6 × 16 tile: the two B vectors at `b`, then for each row its A value at `a`
/// broadcast and two FMAs, `acc += A[row] · B`.
///
/// # Safety
/// AVX2 and FMA are present; `a` holds MR and `b` NR readable f32.
#[inline(always)]
unsafe fn depth(acc: &mut [[__m256; 2]; MR], a: *const f32, b: *const f32) {
    // SAFETY: inside the panels (caller); the features are present (caller).
    unsafe {
        let b0 = _mm256_loadu_ps(b);
        let b1 = _mm256_loadu_ps(b.add(8));
        for (i, row) in acc.iter_mut().enumerate() {
            let av = _mm256_broadcast_ss(&*a.add(i));
            row[0] = _mm256_fmadd_ps(av, b0, row[0]);
            row[1] = _mm256_fmadd_ps(av, b1, row[1]);
        }
    }
}

/// The micro-kernel's depth loop: rounds of 8 depths with one prefetch each, then the remaining
/// depths one by one. The sums are one FMA per depth in depth order, as the AVX-512 kernel's.
///
/// # Safety
/// AVX2 and FMA are present; `a` holds `kc · MR` and `b` `kc · NR` readable f32. `prefetch` is only
/// prefetched (any address).
#[target_feature(enable = "avx2,fma")]
unsafe fn depth_loop(kc: usize, a: *const f32, b: *const f32, prefetch: *const f32) -> [[__m256; 2]; MR] {
    let mut acc = [[_mm256_setzero_ps(); 2]; MR];
    let (mut a, mut b, mut pf) = (a, b, prefetch);
    // SAFETY: round r reads depths 8r..8r + 8 ≤ kc and the tail the depths 8·(kc / 8)..kc, inside
    // the panels (caller); a prefetch never faults.
    unsafe {
        for _ in 0..kc / 8 {
            _mm_prefetch::<_MM_HINT_T1>(pf as *const i8);
            pf = pf.wrapping_add(16);
            for d in 0..8 {
                depth(&mut acc, a.add(d * MR), b.add(d * NR));
            }
            a = a.add(8 * MR);
            b = b.add(8 * NR);
        }
        for _ in 0..kc % 8 {
            depth(&mut acc, a, b);
            a = a.add(MR);
            b = b.add(NR);
        }
    }
    acc
}

/// `C[mr × nr] = Ã · B̃` (or `+=` when `accumulate`), then `+ bias` if given, for one MR × NR tile.
///
/// # Safety
/// As `Kernel::micro_kernel`, with AVX2 and FMA for the CPU's features.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn micro_kernel(
    kc: usize,
    a: *const f32,
    b: *const f32,
    c: *mut f32,
    ldc: usize,
    mr: usize,
    nr: usize,
    accumulate: bool,
    bias: *const f32,
    prefetch: *const f32,
) {
    // Start pulling the C tile towards L1 now: it is read (when accumulating) and written only after
    // the kc-long loop, and between depth blocks it has usually left the cache.
    for i in 0..mr {
        // SAFETY: a prefetch never faults; the addresses are inside the tile anyway (row i < mr).
        let row = unsafe { c.add(i * ldc) } as *const i8;
        _mm_prefetch::<_MM_HINT_T0>(row);
        _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(60));
    }
    // SAFETY: the panels hold kc depths (caller); `prefetch` is only prefetched.
    let acc = unsafe { depth_loop(kc, a, b, prefetch) };
    let (m0, m1) = (lanes(nr), lanes(nr.saturating_sub(8)));
    // Edge tiles (nr < NR) store through `store_lanes`, not masked stores (slow on AMD).
    for (i, row) in acc.iter().enumerate().take(mr) {
        // SAFETY: i < mr, so the row lies inside the tile; full stores only when nr = NR, masked
        // stores (and loads) touch only the first nr elements of the row and of the bias.
        unsafe {
            let dst = c.add(i * ldc);
            let (mut v0, mut v1) = (row[0], row[1]);
            if nr == NR {
                if accumulate {
                    v0 = _mm256_add_ps(v0, _mm256_loadu_ps(dst));
                    v1 = _mm256_add_ps(v1, _mm256_loadu_ps(dst.add(8)));
                }
                if !bias.is_null() {
                    v0 = _mm256_add_ps(v0, _mm256_loadu_ps(bias));
                    v1 = _mm256_add_ps(v1, _mm256_loadu_ps(bias.add(8)));
                }
                _mm256_storeu_ps(dst, v0);
                _mm256_storeu_ps(dst.add(8), v1);
            } else {
                // With nr ≤ 8 the second half's mask is empty: its address may lie past the row.
                let (dst1, bias1) = (dst.wrapping_add(8), bias.wrapping_add(8));
                if accumulate {
                    v0 = _mm256_add_ps(v0, _mm256_maskload_ps(dst, m0));
                    v1 = _mm256_add_ps(v1, _mm256_maskload_ps(dst1, m1));
                }
                if !bias.is_null() {
                    v0 = _mm256_add_ps(v0, _mm256_maskload_ps(bias, m0));
                    v1 = _mm256_add_ps(v1, _mm256_maskload_ps(bias1, m1));
                }
                store_lanes(dst, v0, nr.min(8));
                if nr > 8 {
                    store_lanes(dst1, v1, nr - 8);
                }
            }
        }
    }
}
