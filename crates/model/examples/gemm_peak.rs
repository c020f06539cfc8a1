//! Our GEMM against the FMA peak of this machine: a loop of independent fused multiply-adds on
//! registers only (no loads, the ceiling of any micro-kernel), then the LLM's products of the 3B
//! prefix (226 tokens), alternating in each round, so that the shared machine's drifting load
//! affects both alike:
//!
//! ```text
//! cargo run --release -p bridgevla-model --example gemm_peak -- [rounds] [seconds per peak run]
//! RAYON_NUM_THREADS=1 .../gemm_peak 7     # one thread: the kernel against one core's peak
//! GEMM_PEAK_VISION=1 ...                  # the vision tower's products too
//! ```
//!
//! The vector width is the CPU kernel path's (`BRIDGEVLA_CPU_KERNELS`: AVX2 ymm or AVX-512 zmm).
//! The peak loop runs on every thread of candle's pool at once (each its own copy), the products
//! on the same threads: as `PackedLinear` (the weight packed once, as inference runs) and through
//! `matmul` on the view `x · Wᵀ` (packed as the product goes, as training runs), and candle's
//! `Tensor::matmul` on the same view (the `portable` path's product). Each figure is the
//! best of 5 runs (other processes can only slow a run down), the peak measured right before each
//! product; on one thread the runs are timed by the thread's CPU time, which leaves out the time
//! other processes held the core (everything then runs on the calling thread). Each round prints one JSON line; the last line has, per product, the median GFLOP/s
//! and the median of the per-round ratios to the peak.

use std::time::Instant;

use bridgevla_model::layers::cpu_kernels::{self, CpuKernels};
use bridgevla_model::layers::gemm::{self, PackedLinear, kernel::pool_threads};
use candle_core::{Device, Tensor};

/// `(name, m, k, n)`: the LLM's linear layers in the 3B prefix (`x (m, k) · Wᵀ`, `W (n, k)`), then
/// the vision tower's (768 patches), which run only with `GEMM_PEAK_VISION=1`.
const SHAPES: &[(&str, usize, usize, usize)] = &[
    ("llm q/o proj", 226, 2048, 2048),
    ("llm k/v proj", 226, 2048, 256),
    ("llm gate/up", 226, 2048, 11008),
    ("llm down", 226, 11008, 2048),
    ("vision qkv", 768, 1280, 3840),
    ("vision proj", 768, 1280, 1280),
    ("vision mlp up", 768, 1280, 3420),
    ("vision mlp down", 768, 3420, 1280),
];

/// Independent accumulator chains of the ymm loop: more than the 8 that cover the FMA latency
/// (4 cycles) on two pipes.
const CHAINS: usize = 12;

/// `iters` rounds of CHAINS independent `acc += x · y` on ymm registers, in assembly so that
/// nothing but the FMAs and the loop counter runs (the registers start at zero: no denormals).
///
/// # Safety
/// The CPU supports AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_loop_avx2(iters: usize) {
    // SAFETY: registers only; every one written is declared.
    unsafe {
        std::arch::asm!(
            "vxorps ymm0, ymm0, ymm0", "vxorps ymm1, ymm1, ymm1", "vxorps ymm2, ymm2, ymm2",
            "vxorps ymm3, ymm3, ymm3", "vxorps ymm4, ymm4, ymm4", "vxorps ymm5, ymm5, ymm5",
            "vxorps ymm6, ymm6, ymm6", "vxorps ymm7, ymm7, ymm7", "vxorps ymm8, ymm8, ymm8",
            "vxorps ymm9, ymm9, ymm9", "vxorps ymm10, ymm10, ymm10", "vxorps ymm11, ymm11, ymm11",
            "vxorps ymm12, ymm12, ymm12", "vxorps ymm13, ymm13, ymm13",
            "2:",
            "vfmadd231ps ymm0, ymm12, ymm13", "vfmadd231ps ymm1, ymm12, ymm13",
            "vfmadd231ps ymm2, ymm12, ymm13", "vfmadd231ps ymm3, ymm12, ymm13",
            "vfmadd231ps ymm4, ymm12, ymm13", "vfmadd231ps ymm5, ymm12, ymm13",
            "vfmadd231ps ymm6, ymm12, ymm13", "vfmadd231ps ymm7, ymm12, ymm13",
            "vfmadd231ps ymm8, ymm12, ymm13", "vfmadd231ps ymm9, ymm12, ymm13",
            "vfmadd231ps ymm10, ymm12, ymm13", "vfmadd231ps ymm11, ymm12, ymm13",
            "dec {n}",
            "jnz 2b",
            n = inout(reg) iters.max(1) => _,
            out("ymm0") _, out("ymm1") _, out("ymm2") _, out("ymm3") _, out("ymm4") _,
            out("ymm5") _, out("ymm6") _, out("ymm7") _, out("ymm8") _, out("ymm9") _,
            out("ymm10") _, out("ymm11") _, out("ymm12") _, out("ymm13") _,
            options(nostack, nomem),
        );
    }
}

/// As [`fma_loop_avx2`] on 24 zmm registers.
///
/// # Safety
/// The CPU supports AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_loop_avx512(iters: usize) {
    // SAFETY: registers only; every one written is declared.
    unsafe {
        std::arch::asm!(
            "vpxord zmm24, zmm24, zmm24", "vpxord zmm25, zmm25, zmm25",
            "vmovaps zmm0, zmm24", "vmovaps zmm1, zmm24", "vmovaps zmm2, zmm24", "vmovaps zmm3, zmm24",
            "vmovaps zmm4, zmm24", "vmovaps zmm5, zmm24", "vmovaps zmm6, zmm24", "vmovaps zmm7, zmm24",
            "vmovaps zmm8, zmm24", "vmovaps zmm9, zmm24", "vmovaps zmm10, zmm24", "vmovaps zmm11, zmm24",
            "vmovaps zmm12, zmm24", "vmovaps zmm13, zmm24", "vmovaps zmm14, zmm24", "vmovaps zmm15, zmm24",
            "vmovaps zmm16, zmm24", "vmovaps zmm17, zmm24", "vmovaps zmm18, zmm24", "vmovaps zmm19, zmm24",
            "vmovaps zmm20, zmm24", "vmovaps zmm21, zmm24", "vmovaps zmm22, zmm24", "vmovaps zmm23, zmm24",
            "2:",
            "vfmadd231ps zmm0, zmm24, zmm25", "vfmadd231ps zmm1, zmm24, zmm25",
            "vfmadd231ps zmm2, zmm24, zmm25", "vfmadd231ps zmm3, zmm24, zmm25",
            "vfmadd231ps zmm4, zmm24, zmm25", "vfmadd231ps zmm5, zmm24, zmm25",
            "vfmadd231ps zmm6, zmm24, zmm25", "vfmadd231ps zmm7, zmm24, zmm25",
            "vfmadd231ps zmm8, zmm24, zmm25", "vfmadd231ps zmm9, zmm24, zmm25",
            "vfmadd231ps zmm10, zmm24, zmm25", "vfmadd231ps zmm11, zmm24, zmm25",
            "vfmadd231ps zmm12, zmm24, zmm25", "vfmadd231ps zmm13, zmm24, zmm25",
            "vfmadd231ps zmm14, zmm24, zmm25", "vfmadd231ps zmm15, zmm24, zmm25",
            "vfmadd231ps zmm16, zmm24, zmm25", "vfmadd231ps zmm17, zmm24, zmm25",
            "vfmadd231ps zmm18, zmm24, zmm25", "vfmadd231ps zmm19, zmm24, zmm25",
            "vfmadd231ps zmm20, zmm24, zmm25", "vfmadd231ps zmm21, zmm24, zmm25",
            "vfmadd231ps zmm22, zmm24, zmm25", "vfmadd231ps zmm23, zmm24, zmm25",
            "dec {n}",
            "jnz 2b",
            n = inout(reg) iters.max(1) => _,
            out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _, out("zmm4") _,
            out("zmm5") _, out("zmm6") _, out("zmm7") _, out("zmm8") _, out("zmm9") _,
            out("zmm10") _, out("zmm11") _, out("zmm12") _, out("zmm13") _, out("zmm14") _,
            out("zmm15") _, out("zmm16") _, out("zmm17") _, out("zmm18") _, out("zmm19") _,
            out("zmm20") _, out("zmm21") _, out("zmm22") _, out("zmm23") _, out("zmm24") _,
            out("zmm25") _,
            options(nostack, nomem),
        );
    }
}

/// (flops per iteration, the loop) for a path.
fn kernel_for(k: CpuKernels) -> Option<(f64, fn(usize))> {
    #[cfg(target_arch = "x86_64")]
    match k {
        // SAFETY: `kernels()` only returns a path this CPU runs.
        CpuKernels::Avx2 => Some(((CHAINS * 8 * 2) as f64, |n| unsafe { fma_loop_avx2(n) })),
        CpuKernels::Avx512 => Some(((24 * 16 * 2) as f64, |n| unsafe { fma_loop_avx512(n) })),
        CpuKernels::Portable => None,
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = k;
        None
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// This thread's CPU time in seconds (`CLOCK_THREAD_CPUTIME_ID`): unlike the wall clock it does not
/// count the time other processes hold the core.
fn thread_cpu_secs() -> f64 {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec for the call to fill.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// The shortest of 5 timed runs of `f` (after one warm-up), in seconds: on a machine shared with
/// other processes, a run can only be slowed down by them, so the shortest is the least disturbed.
/// On one thread the time is the thread's CPU time, which leaves out the time it was descheduled.
fn best(one_thread: bool, mut f: impl FnMut() -> candle_core::Result<()>) -> candle_core::Result<f64> {
    f()?;
    let mut shortest = f64::INFINITY;
    for _ in 0..5 {
        let (t, cpu) = (Instant::now(), thread_cpu_secs());
        f()?;
        let secs = if one_thread {
            thread_cpu_secs() - cpu
        } else {
            t.elapsed().as_secs_f64()
        };
        shortest = shortest.min(secs);
    }
    Ok(shortest)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let rounds: usize = std::env::args().nth(1).map_or(Ok(5), |s| s.parse())?;
    let seconds: f64 = std::env::args().nth(2).map_or(Ok(0.05), |s| s.parse())?;
    let kernels = cpu_kernels::kernels()?;
    let (flops_per_iter, run) =
        kernel_for(kernels).ok_or("the portable path has no FMA loop (set BRIDGEVLA_CPU_KERNELS)")?;
    let threads = pool_threads();
    // Calibrate the iteration count to about `seconds` on one thread.
    let probe = 1_000_000;
    let t = Instant::now();
    run(probe);
    let iters = ((probe as f64 * seconds / t.elapsed().as_secs_f64()) as usize).max(probe);
    // The peak of all threads at once (each its own copy of the loop), in GFLOP/s.
    let peak = || -> candle_core::Result<f64> {
        let secs = best(threads == 1, || {
            std::thread::scope(|s| {
                for _ in 1..threads {
                    s.spawn(|| run(iters));
                }
                run(iters);
            });
            Ok(())
        })?;
        Ok(threads as f64 * flops_per_iter * iters as f64 / secs / 1e9)
    };
    let dev = Device::Cpu;
    let mut cases = Vec::new();
    let vision = std::env::var_os("GEMM_PEAK_VISION").is_some();
    for &(name, m, k, n) in SHAPES.iter().filter(|s| vision || s.0.starts_with("llm")) {
        let x = Tensor::randn(0f32, 1., (m, k), &dev)?;
        let w = Tensor::randn(0f32, 1., (n, k), &dev)?;
        let packed = PackedLinear::new(&w, None)?.ok_or("our GEMM does not run here")?;
        cases.push((name, 2.0 * (m * k * n) as f64, x, w, packed));
    }
    let mut peaks = Vec::new();
    let mut results: Vec<[Vec<f64>; 6]> = vec![Default::default(); cases.len()];
    for round in 0..rounds {
        let mut line = serde_json::json!({"round": round});
        // The peak is measured right before each product, so each ratio compares like with like.
        for ((name, flops, x, w, packed), r) in cases.iter().zip(results.iter_mut()) {
            let p = peak()?;
            peaks.push(p);
            let packed_g = flops / best(threads == 1, || packed.forward(x).map(drop))? / 1e9;
            let view_g = flops / best(threads == 1, || gemm::matmul(x, &w.t()?).map(drop))? / 1e9;
            let candle_g = flops / best(threads == 1, || x.matmul(&w.t()?).map(drop))? / 1e9;
            line[name] = serde_json::json!({
                "peak_gflops": p, "packed_gflops": packed_g, "view_gflops": view_g, "candle_gflops": candle_g,
            });
            for (list, v) in
                r.iter_mut()
                    .zip([packed_g, packed_g / p, view_g, view_g / p, candle_g, candle_g / p])
            {
                list.push(v);
            }
        }
        println!("{line}");
    }
    let mut summary = serde_json::json!({
        "kernels": kernels.name(), "cpu": cpu_kernels::cpu_model(), "threads": threads,
        "rounds": rounds, "peak_gflops": median(peaks),
    });
    for ((name, ..), r) in cases.iter().zip(results) {
        let [pg, pr, vg, vr, cg, cr] = r.map(median);
        summary[name] = serde_json::json!({
            "packed_gflops": pg, "packed_of_peak": pr, "view_gflops": vg, "view_of_peak": vr,
            "candle_gflops": cg, "candle_of_peak": cr,
        });
    }
    println!("{summary}");
    Ok(())
}
