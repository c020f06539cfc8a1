//! The AVX-512 micro-kernel of [`super`]: 12 × 32 tiles (24 of the 32 zmm registers accumulate,
//! two hold B's vectors), its depth loop in inline assembly with embedded broadcasts of A, and the
//! 16 × 16 register transposition the packing uses.

use std::arch::x86_64::{
    __m512, __mmask16, _MM_HINT_T0, _mm_prefetch, _mm512_add_ps, _mm512_loadu_ps, _mm512_mask_storeu_ps,
    _mm512_maskz_loadu_ps, _mm512_setzero_ps, _mm512_shuffle_f32x4, _mm512_shuffle_ps, _mm512_storeu_ps,
    _mm512_unpackhi_ps, _mm512_unpacklo_ps,
};

use super::{Isa, Kernel};

/// The AVX-512F kernel.
pub(super) struct Avx512;

/// Rows of one micro-tile: 12 rows × 2 vectors = 24 accumulators of the 32 zmm registers, leaving
/// room for the two B vectors and the broadcast A value.
const MR: usize = 12;
/// Columns of one micro-tile: two 16-lane f32 vectors.
const NR: usize = 32;

// SAFETY: the functions below keep to the contracts of `Kernel` (see their own docs).
unsafe impl Kernel for Avx512 {
    const ISA: Isa = Isa::Avx512;
    const MR: usize = MR;
    const NR: usize = NR;
    const LANES: usize = 16;
    /// An MR × KC A micro-panel is 12 KiB of the 48 KiB L1d, a KC × NR B micro-panel (streamed)
    /// 32 KiB; MC × KC × 4 B = 240 KiB of A.
    const MC: usize = 240;
    /// KC × NC × 4 B = 1 MiB of the 2 MiB L2.
    const NC: usize = 1024;
    /// The next block is prefetched into L2 while this one is used, and the two (2 × 512 KiB) must
    /// fit beside the A panels and the C tiles.
    const NC_PACKED: usize = 512;

    #[inline(always)]
    unsafe fn transpose_into(runs: &[&[f32]], depth: usize, dst: &mut [f32], ld: usize, width: usize) {
        // SAFETY: AVX-512F is present (caller).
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

/// Writes the transposition of up to 16 contiguous runs of `depth` values: `dst[p·ld + i] =
/// runs[i][p]` for `p < depth` and `i < width`, with zeros in the lanes past `runs.len()`.
/// Works in 16 × 16 blocks in registers; the last, shorter block uses masked loads.
#[target_feature(enable = "avx512f")]
fn transpose_into(runs: &[&[f32]], depth: usize, dst: &mut [f32], ld: usize, width: usize) {
    debug_assert!(runs.len() <= 16 && width <= 16 && runs.iter().all(|r| r.len() == depth));
    let store = lanes(width);
    for p0 in (0..depth).step_by(16) {
        let len = 16.min(depth - p0);
        let load = lanes(len);
        let mut block = [_mm512_setzero_ps(); 16];
        for (v, run) in block.iter_mut().zip(runs) {
            let src = &run[p0..p0 + len];
            // SAFETY: the mask enables only the first `len` lanes, all inside `src`.
            *v = unsafe { _mm512_maskz_loadu_ps(load, src.as_ptr()) };
        }
        transpose16(&mut block);
        for (q, v) in block.iter().enumerate().take(len) {
            let row = &mut dst[(p0 + q) * ld..(p0 + q) * ld + width];
            // SAFETY: the mask enables only the first `width` lanes, all inside `row`.
            unsafe { _mm512_mask_storeu_ps(row.as_mut_ptr(), store, *v) };
        }
    }
}

/// Transposes a 16 × 16 block held as 16 row vectors, in 4 shuffle stages: pairs of rows
/// interleaved, then 2 × 2 blocks, then 128-bit lanes twice.
#[target_feature(enable = "avx512f")]
fn transpose16(r: &mut [__m512; 16]) {
    let mut t = [_mm512_setzero_ps(); 16];
    for i in 0..8 {
        t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
        t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
    }
    for base in [0, 4, 8, 12] {
        r[base] = _mm512_shuffle_ps::<0x44>(t[base], t[base + 2]);
        r[base + 1] = _mm512_shuffle_ps::<0xEE>(t[base], t[base + 2]);
        r[base + 2] = _mm512_shuffle_ps::<0x44>(t[base + 1], t[base + 3]);
        r[base + 3] = _mm512_shuffle_ps::<0xEE>(t[base + 1], t[base + 3]);
    }
    for half in [0, 8] {
        for j in 0..4 {
            t[half + j] = _mm512_shuffle_f32x4::<0x88>(r[half + j], r[half + j + 4]);
            t[half + 4 + j] = _mm512_shuffle_f32x4::<0xDD>(r[half + j], r[half + j + 4]);
        }
    }
    for j in 0..8 {
        r[j] = _mm512_shuffle_f32x4::<0x88>(t[j], t[j + 8]);
        r[j + 8] = _mm512_shuffle_f32x4::<0xDD>(t[j], t[j + 8]);
    }
}

/// The lane mask selecting the first `count` (≤ 16) lanes.
#[inline]
fn lanes(count: usize) -> __mmask16 {
    if count >= 16 {
        u16::MAX
    } else {
        (1u16 << count) - 1
    }
}

/// One depth of the 12 × 32 tile in assembly: the two B vectors, then two FMAs per row whose A
/// value is an embedded broadcast (`{1to16}`) at byte `$a + 4 · row` of the A panel. `$a` and `$b`
/// are the depth's byte offsets into the panels.
#[rustfmt::skip]
macro_rules! depth {
    ($a:literal, $b:literal) => {
        concat!(
            "vmovups zmm24, [{b} + ", $b, "]\n",
            "vmovups zmm25, [{b} + ", $b, " + 64]\n",
            row!(0, 1, $a, 0), row!(2, 3, $a, 4), row!(4, 5, $a, 8), row!(6, 7, $a, 12),
            row!(8, 9, $a, 16), row!(10, 11, $a, 20), row!(12, 13, $a, 24), row!(14, 15, $a, 28),
            row!(16, 17, $a, 32), row!(18, 19, $a, 36), row!(20, 21, $a, 40), row!(22, 23, $a, 44),
        )
    };
}

/// A row's two FMAs of [`depth!`]: accumulators `zmm$lo`, `zmm$hi` += A[row] · (zmm24, zmm25).
#[rustfmt::skip]
macro_rules! row {
    ($lo:literal, $hi:literal, $a:literal, $i:literal) => {
        concat!(
            "vfmadd231ps zmm", $lo, ", zmm24, dword ptr [{a} + ", $a, " + ", $i, "]{{1to16}}\n",
            "vfmadd231ps zmm", $hi, ", zmm25, dword ptr [{a} + ", $a, " + ", $i, "]{{1to16}}\n",
        )
    };
}

/// The micro-kernel's depth loop: rounds of 8 depths with one prefetch each, then the remaining
/// depths one by one. It is assembly so that each A value is an embedded broadcast of its FMAs:
/// a depth is then 26 fused micro-ops, where the compiler's separate broadcast loads made it 38.
/// With every operand in L1 that took the tile from ~100 to ~115 GFLOP/s on one core here, and
/// the prefix's products 5-18 % faster. The sums are the same FMAs in the same order as a loop
/// of `_mm512_fmadd_ps`.
///
/// # Safety
/// AVX-512F is present; `a` holds `kc · MR` and `b` `kc · NR` readable f32. `prefetch` is only
/// prefetched (any address).
#[target_feature(enable = "avx512f")]
unsafe fn depth_loop(kc: usize, a: *const f32, b: *const f32, prefetch: *const f32) -> [[__m512; 2]; MR] {
    const { assert!(MR == 12 && NR == 32, "depth! is written for 12 × 32 tiles") };
    let mut acc: [[__m512; 2]; MR] = [[_mm512_setzero_ps(); 2]; MR];
    // SAFETY: round r reads depths 8r..8r + 8 ≤ kc and the tail the depths 8·(kc / 8)..kc, inside
    // the panels (caller); it writes only the declared registers.
    unsafe {
        std::arch::asm!(
            "test {rounds}, {rounds}",
            "jz 3f",
            "2:",
            "prefetcht1 [{pf}]",
            depth!(0, 0),
            depth!(48, 128),
            depth!(96, 256),
            depth!(144, 384),
            depth!(192, 512),
            depth!(240, 640),
            depth!(288, 768),
            depth!(336, 896),
            "add {pf}, 64",
            "add {a}, 384",
            "add {b}, 1024",
            "dec {rounds}",
            "jnz 2b",
            "3:",
            "test {rest}, {rest}",
            "jz 5f",
            "4:",
            depth!(0, 0),
            "add {a}, 48",
            "add {b}, 128",
            "dec {rest}",
            "jnz 4b",
            "5:",
            a = inout(reg) a => _,
            b = inout(reg) b => _,
            pf = inout(reg) prefetch => _,
            rounds = inout(reg) kc / 8 => _,
            rest = inout(reg) kc % 8 => _,
            inout("zmm0") acc[0][0], inout("zmm1") acc[0][1],
            inout("zmm2") acc[1][0], inout("zmm3") acc[1][1],
            inout("zmm4") acc[2][0], inout("zmm5") acc[2][1],
            inout("zmm6") acc[3][0], inout("zmm7") acc[3][1],
            inout("zmm8") acc[4][0], inout("zmm9") acc[4][1],
            inout("zmm10") acc[5][0], inout("zmm11") acc[5][1],
            inout("zmm12") acc[6][0], inout("zmm13") acc[6][1],
            inout("zmm14") acc[7][0], inout("zmm15") acc[7][1],
            inout("zmm16") acc[8][0], inout("zmm17") acc[8][1],
            inout("zmm18") acc[9][0], inout("zmm19") acc[9][1],
            inout("zmm20") acc[10][0], inout("zmm21") acc[10][1],
            inout("zmm22") acc[11][0], inout("zmm23") acc[11][1],
            out("zmm24") _, out("zmm25") _,
            options(nostack, readonly),
        );
    }
    acc
}

/// `C[mr × nr] = Ã · B̃` (or `+=` when `accumulate`), then `+ bias` if given, for one MR × NR tile.
///
/// # Safety
/// - the CPU supports AVX-512F;
/// - `a` points to `kc · MR` readable f32 (an A panel) and `b` to `kc · NR` readable f32 (a B panel);
/// - `bias` is null or points to `nr` readable f32 (the tile's columns of the bias);
/// - `mr ≤ MR`, `nr ≤ NR`, and `c` points to `mr` rows of `nr` writable f32 with row stride `ldc`
///   that no other thread accesses during the call.
///
/// `prefetch` is where to start pulling `kc / 8` lines (of some later B block) into L2, one every 8
/// depths; any address will do, as a prefetch never faults.
#[target_feature(enable = "avx512f")]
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
        // SAFETY: a prefetch never faults; the address is inside the tile anyway (row i < mr).
        let row = unsafe { c.add(i * ldc) } as *const i8;
        _mm_prefetch::<_MM_HINT_T0>(row);
        _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(64));
    }
    // SAFETY: the panels hold kc depths (caller); `prefetch` is only prefetched.
    let acc = unsafe { depth_loop(kc, a, b, prefetch) };
    let (m0, m1) = (lanes(nr), lanes(nr.saturating_sub(16)));
    for (i, row) in acc.iter().enumerate().take(mr) {
        // SAFETY: i < mr, so the row lies inside the tile; full stores only when nr = NR, masked
        // stores (and loads) touch only the first nr elements of the row and of the bias.
        unsafe {
            let dst = c.add(i * ldc);
            if nr == NR {
                let (mut v0, mut v1) = (row[0], row[1]);
                if accumulate {
                    v0 = _mm512_add_ps(v0, _mm512_loadu_ps(dst));
                    v1 = _mm512_add_ps(v1, _mm512_loadu_ps(dst.add(16)));
                }
                if !bias.is_null() {
                    v0 = _mm512_add_ps(v0, _mm512_loadu_ps(bias));
                    v1 = _mm512_add_ps(v1, _mm512_loadu_ps(bias.add(16)));
                }
                _mm512_storeu_ps(dst, v0);
                _mm512_storeu_ps(dst.add(16), v1);
            } else {
                let (mut v0, mut v1) = (row[0], row[1]);
                // With nr ≤ 16 the second half's mask is empty: its address may lie past the row.
                let (dst1, bias1) = (dst.wrapping_add(16), bias.wrapping_add(16));
                if accumulate {
                    v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, dst));
                    v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, dst1));
                }
                if !bias.is_null() {
                    v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, bias));
                    v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, bias1));
                }
                _mm512_mask_storeu_ps(dst, m0, v0);
                _mm512_mask_storeu_ps(dst1, m1, v1);
            }
        }
    }
}
