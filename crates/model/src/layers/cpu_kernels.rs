//! Which CPU kernels this process runs: `avx512`, `avx2` (AVX2 + FMA) or `portable`, chosen once
//! from what the CPU reports (`is_x86_feature_detected!`) and cached, or forced for the whole
//! process with `BRIDGEVLA_CPU_KERNELS=portable|avx2|avx512`.
//!
//! Every fast CPU path reads [`kernels`] on the thread that calls it and carries the answer into
//! the pool's threads: the GEMM ([`super::gemm`]: our AVX-512 or AVX2 micro-kernel, candle's matmul
//! on `portable`) and the SwiGLU gate ([`super::silu_mul`]: its exponential compiled for the path).
//! A path forced on a CPU that lacks it is a [`CpuKernelsError`] at the first kernel call (and at
//! [`kernels`] itself), never a crash on an illegal instruction. [`with_kernels`] runs a closure on
//! another path on the calling thread only, for tests and A/B benchmarks in one process.
//!
//! ```
//! use bridgevla_model::layers::cpu_kernels::{CpuKernels, kernels, with_kernels};
//! assert_eq!(CpuKernels::parse("AVX2")?, CpuKernels::Avx2);
//! assert_eq!(CpuKernels::Portable.name(), "portable");
//! assert!(CpuKernels::parse("sse").is_err());
//! let inside = with_kernels(CpuKernels::Portable, || kernels().map(CpuKernels::name))?;
//! assert_eq!(inside?, "portable");
//! # Ok::<(), bridgevla_model::layers::cpu_kernels::CpuKernelsError>(())
//! ```

use std::cell::Cell;
use std::sync::OnceLock;

/// The environment variable that forces a path for the whole process.
pub const ENV: &str = "BRIDGEVLA_CPU_KERNELS";

/// A family of CPU kernels, from the most portable to the widest vectors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CpuKernels {
    /// No instruction set beyond the build's baseline: candle's matmul, the gate's exponential as
    /// compiled for baseline x86-64 (SSE2) or the build's target elsewhere.
    Portable,
    /// AVX2 with FMA: our 6 × 16 GEMM micro-kernel, 8-lane exponentials.
    Avx2,
    /// AVX-512F: our 12 × 32 GEMM micro-kernel, 16-lane exponentials.
    Avx512,
}

/// A path that cannot run: an unknown name, or one this CPU lacks.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CpuKernelsError {
    #[error("{ENV}={value:?} names no CPU kernel path (expected portable, avx2 or avx512)")]
    Unknown { value: String },
    #[error(
        "{by} asks for the {requested} CPU kernels, but this CPU lacks {missing}; its best path is {best}"
    )]
    Unsupported {
        requested: &'static str,
        missing: &'static str,
        best: &'static str,
        /// Who asked: `BRIDGEVLA_CPU_KERNELS` or `with_kernels`.
        by: &'static str,
    },
}

impl CpuKernels {
    /// Every path, widest first: the order [`CpuKernels::best`] tries them in.
    pub const ALL: [CpuKernels; 3] = [CpuKernels::Avx512, CpuKernels::Avx2, CpuKernels::Portable];

    /// The path's name in `BRIDGEVLA_CPU_KERNELS` and in benchmarks' JSON (`"kernels"`).
    pub fn name(self) -> &'static str {
        match self {
            CpuKernels::Portable => "portable",
            CpuKernels::Avx2 => "avx2",
            CpuKernels::Avx512 => "avx512",
        }
    }

    /// The path named `s` (any case), without checking that the CPU has it.
    pub fn parse(s: &str) -> Result<Self, CpuKernelsError> {
        Self::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| CpuKernelsError::Unknown { value: s.to_string() })
    }

    /// The first CPU feature the path needs and this CPU lacks, or `None` where it runs.
    pub fn missing_feature(self) -> Option<&'static str> {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                CpuKernels::Portable => None,
                CpuKernels::Avx2 if !std::arch::is_x86_feature_detected!("avx2") => Some("avx2"),
                CpuKernels::Avx2 if !std::arch::is_x86_feature_detected!("fma") => Some("fma"),
                CpuKernels::Avx2 => None,
                CpuKernels::Avx512 if !std::arch::is_x86_feature_detected!("avx512f") => Some("avx512f"),
                CpuKernels::Avx512 => None,
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            match self {
                CpuKernels::Portable => None,
                CpuKernels::Avx2 | CpuKernels::Avx512 => Some("x86-64"),
            }
        }
    }

    /// Whether this CPU runs the path.
    pub fn is_supported(self) -> bool {
        self.missing_feature().is_none()
    }

    /// The widest path this CPU runs.
    pub fn best() -> Self {
        Self::ALL
            .into_iter()
            .find(|k| k.is_supported())
            .unwrap_or(CpuKernels::Portable)
    }

    /// `self` if this CPU runs it, else the error naming the missing feature and `by` (who asked).
    pub fn require(self, by: &'static str) -> Result<Self, CpuKernelsError> {
        match self.missing_feature() {
            None => Ok(self),
            Some(missing) => Err(CpuKernelsError::Unsupported {
                requested: self.name(),
                missing,
                best: Self::best().name(),
                by,
            }),
        }
    }
}

impl std::fmt::Display for CpuKernels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

thread_local! {
    /// The path [`with_kernels`] put in place on this thread, if any.
    static SCOPED: Cell<Option<CpuKernels>> = const { Cell::new(None) };
}

/// The process's path: `BRIDGEVLA_CPU_KERNELS` if set (and not empty), else [`CpuKernels::best`];
/// read once and cached, the error included.
fn process_kernels() -> Result<CpuKernels, CpuKernelsError> {
    static PROCESS: OnceLock<Result<CpuKernels, CpuKernelsError>> = OnceLock::new();
    PROCESS
        .get_or_init(|| match std::env::var(ENV) {
            Ok(v) if !v.trim().is_empty() => CpuKernels::parse(&v)?.require(ENV),
            _ => Ok(CpuKernels::best()),
        })
        .clone()
}

/// The path the kernels called on this thread run: the one [`with_kernels`] put in place, else the
/// process's (see the module doc). An error if `BRIDGEVLA_CPU_KERNELS` names an unknown path or one
/// this CPU lacks.
pub fn kernels() -> Result<CpuKernels, CpuKernelsError> {
    match SCOPED.get() {
        Some(k) => Ok(k),
        None => process_kernels(),
    }
}

/// The name of [`kernels`]' path (`"avx512"`, `"avx2"` or `"portable"`), for benchmarks' JSON.
pub fn kernels_name() -> Result<&'static str, CpuKernelsError> {
    kernels().map(CpuKernels::name)
}

/// Runs `f` with `kernels` as this thread's path (other threads keep theirs), then restores the
/// previous one, also if `f` panics. An error, without running `f`, if this CPU lacks the path.
pub fn with_kernels<R>(kernels: CpuKernels, f: impl FnOnce() -> R) -> Result<R, CpuKernelsError> {
    /// Puts the previous path back when dropped.
    struct Restore(Option<CpuKernels>);
    impl Drop for Restore {
        fn drop(&mut self) {
            SCOPED.set(self.0);
        }
    }
    let kernels = kernels.require("with_kernels")?;
    let _restore = Restore(SCOPED.replace(Some(kernels)));
    Ok(f())
}

/// The CPU's model name from `/proc/cpuinfo`, with its family and model numbers where it gives
/// them (a virtual machine may show only "AMD EPYC", which spans CPUs with and without AVX-512),
/// or `"unknown"`.
pub fn cpu_model() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |key: &str| {
        info.lines()
            .filter_map(|l| l.split_once(':'))
            .find(|(k, _)| k.trim() == key)
            .map(|(_, v)| v.trim().to_string())
    };
    match (field("model name"), field("cpu family"), field("model")) {
        (Some(name), Some(family), Some(model)) => format!("{name} (family {family}, model {model})"),
        (Some(name), _, _) => name,
        _ => "unknown".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_portable_always_runs() {
        for k in CpuKernels::ALL {
            assert_eq!(CpuKernels::parse(k.name()), Ok(k));
        }
        assert!(CpuKernels::Portable.is_supported());
        assert!(CpuKernels::best().is_supported());
        assert_eq!(
            CpuKernels::parse("neon"),
            Err(CpuKernelsError::Unknown { value: "neon".into() })
        );
    }

    #[test]
    fn a_path_the_cpu_lacks_is_an_error_naming_the_feature() {
        for k in CpuKernels::ALL {
            match k.missing_feature() {
                None => assert_eq!(with_kernels(k, kernels), Ok(Ok(k))),
                Some(missing) => {
                    let err = with_kernels(k, || ()).unwrap_err();
                    let text = err.to_string();
                    assert!(text.contains(missing) && text.contains(k.name()), "{text}");
                }
            }
        }
    }

    #[test]
    fn with_kernels_is_scoped_to_the_calling_thread() {
        let outer = kernels();
        let (inside, other_thread) = with_kernels(CpuKernels::Portable, || {
            (kernels(), std::thread::spawn(kernels).join().unwrap())
        })
        .unwrap();
        assert_eq!(inside, Ok(CpuKernels::Portable));
        assert_eq!(other_thread, outer);
        assert_eq!(kernels(), outer);
    }
}
