//! The blocked f32 GEMM behind [`super::Gemm`]: packing, the cache blocking and the split over
//! threads, generic over the micro-kernel of one instruction set ([`Isa`]): AVX-512F (`avx512.rs`,
//! 12 × 32 tiles) or AVX2 + FMA (`avx2.rs`, 6 × 16 tiles). All of this crate's `unsafe` for the GEMM
//! lives here and in those two files.
//!
//! Shapes: `a: (batch, m, k)`, `b: (batch, k, n)`, each an arbitrary strided view of an `f32`
//! slice ([`MatRef`]) -> `c: (batch, m, n)`, a fresh row-major `Vec<f32>`.
//!
//! Loop nest (per batch element and per thread's share of the output), as in the BLIS design:
//!
//! ```text
//! for jc in 0..n step NC            B block (KC × NC) stays in L2
//!   for pc in 0..k step KC          pack B[pc.., jc..] into NR-column panels
//!     for ic in 0..m step MC        pack A[ic.., pc..] into MR-row panels (or find it packed)
//!       for ir in 0..MC step MR     one A micro-panel (MR × KC) stays in L1
//!         for jr in 0..NC step NR   micro-kernel: C[MR × NR] (+)= Ã[MR × KC] · B̃[KC × NR]
//! ```
//!
//! The tile (MR × NR) and the block widths (MC, NC) are the kernel's (the `Kernel` trait); the
//! depth of a block, [`KC`], is the same for both, and both kernels sum each depth block with one
//! FMA per depth in depth order, so they give the same bits as each other and as a scalar loop of
//! `mul_add` over the same depth blocks (the tests check all three).
//!
//! When a product is split by columns, every part would pack the same rows of A, so A is packed
//! whole once before the parts start ([`gemm`] with `shares_a`) and the parts only pack B.
//!
//! A weight used for inference can be packed once instead ([`PackedB`], [`gemm_packed`]): the
//! products then only read its blocks (NC_PACKED columns), and each micro-kernel call prefetches a
//! share of the next block into L2, so the weight streams in while the current block is used.
//! Packing on the fly reads a weight's 16-row groups at a few GB/s, in a burst before each block's
//! products; with few rows (the LLM's 226 tokens) that burst took 13-19 % of the product.
//!
//! The kernels broadcast A and load B as vectors, so A's micro-panel plays the part BLIS gives
//! the broadcast operand: the small one that sits in L1 while the vector operand streams from L2.
//!
//! Packing reads the operands through their strides, so a transposed weight (`x · Wᵀ`) or a
//! transposed activation (`aᵀ · g` in a backward pass) is never materialised. Panels are zero
//! padded to whole MR / NR, so the micro-kernel always runs full tiles and only its store is
//! masked at the edges.

mod avx2;
mod avx512;

use std::cell::RefCell;
use std::ops::Range;

use super::GemmError;
use crate::layers::cpu_kernels::CpuKernels;
use crate::layers::rows::{OutPtr, run_tasks};

/// Depth of one packed block, for both kernels (so that they round alike): an A micro-panel is
/// 12 KiB (AVX-512) or 6 KiB (AVX2) of L1d, a streamed B micro-panel 32 KiB or 16 KiB.
pub const KC: usize = 256;
/// Below this many flops (2·batch·m·n·k) one thread does the whole product: waking a second
/// thread costs a few microseconds.
const PARALLEL_MIN_FLOPS: usize = 4_000_000;
/// Batched products whose single GEMM is under this many flops are shared out by batch element
/// rather than by splitting each product (attention over many small windows).
const SPLIT_GEMM_MIN_FLOPS: usize = 32_000_000;
/// Products above this many flops are cut into two parts per thread, which the pool's threads take
/// as they become free: on a machine shared with other processes one descheduled thread then
/// delays the product by half a part rather than by a whole one. The cost is one more packing of
/// the operand that is not split (none for A split by columns: it is packed once, see `shares_a`).
const FINE_SPLIT_MIN_FLOPS: usize = 100_000_000;
/// Wide products split by columns get up to four parts per thread, as long as each part keeps at
/// least this many columns: a narrower part re-reads all of packed A for too few columns (measured
/// with the AVX-512 kernel on the 3B prefix's products, in one process: 4 parts per thread were
/// 3-4 % faster for the LLM's gate/up and the vision MLP's up projection, but 2-5 % slower for the
/// down projections at 5-8 32-column tiles per part, and 15-18 % slower at 2-4).
const MIN_PART_COLS: usize = 512;

/// The largest whole packing of A (in f32 values, 64 MiB) kept for the next product; a larger one
/// (a training step's long batches) is freed after its product rather than held for the process.
const SHARED_A_KEEP: usize = 16 << 20;

/// The instruction set of one of our micro-kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Isa {
    /// AVX-512F: 12 × 32 tiles.
    Avx512,
    /// AVX2 with FMA: 6 × 16 tiles.
    Avx2,
}

impl Isa {
    /// Both kernels, widest first.
    pub const ALL: [Isa; 2] = [Isa::Avx512, Isa::Avx2];

    /// Our kernel for a CPU kernel path: none on `portable` (candle's matmul).
    pub fn of(kernels: CpuKernels) -> Option<Isa> {
        match kernels {
            CpuKernels::Avx512 => Some(Isa::Avx512),
            CpuKernels::Avx2 => Some(Isa::Avx2),
            CpuKernels::Portable => None,
        }
    }

    /// The CPU kernel path this kernel belongs to.
    pub fn kernels(self) -> CpuKernels {
        match self {
            Isa::Avx512 => CpuKernels::Avx512,
            Isa::Avx2 => CpuKernels::Avx2,
        }
    }

    /// The micro-tile, `(MR, NR)`.
    pub fn tile(self) -> (usize, usize) {
        match self {
            Isa::Avx512 => (avx512::Avx512::MR, avx512::Avx512::NR),
            Isa::Avx2 => (avx2::Avx2::MR, avx2::Avx2::NR),
        }
    }

    /// An error unless this CPU runs the kernel, so the entry points' unchecked loads are sound.
    fn require(self) -> Result<(), GemmError> {
        self.kernels().require("gemm")?;
        Ok(())
    }
}

/// One instruction set's micro-kernel and the block sizes around it; the driver below is generic
/// over it.
///
/// # Safety
/// Implementations do what the methods' docs say given their preconditions, and touch no memory
/// beyond what those name; the driver calls them only after [`Isa::require`] for `ISA`.
unsafe trait Kernel {
    const ISA: Isa;
    /// Rows of one micro-tile (at most LANES).
    const MR: usize;
    /// Columns of one micro-tile (a multiple of LANES).
    const NR: usize;
    /// f32 lanes of one vector: the block of the transposition.
    const LANES: usize;
    /// Rows of one packed A block (a multiple of MR).
    const MC: usize;
    /// Columns of one B block packed as the product goes (a multiple of NR).
    const NC: usize;
    /// Columns of one block of a [`PackedB`] (a multiple of NR).
    const NC_PACKED: usize;

    /// Writes the transposition of up to LANES contiguous runs of `depth` values:
    /// `dst[p·ld + i] = runs[i][p]` for `p < depth` and `i < width` (≤ LANES), with zeros in the
    /// lanes past `runs.len()`; nothing else of `dst` is written.
    ///
    /// # Safety
    /// The CPU runs `ISA`.
    unsafe fn transpose_into(runs: &[&[f32]], depth: usize, dst: &mut [f32], ld: usize, width: usize);

    /// `C[mr × nr] = Ã · B̃` (or `+=` when `accumulate`), then `+ bias` if given, for one MR × NR
    /// tile: each element is the sum of its `kc` products, one FMA per depth in depth order from
    /// zero, to which the tile's old value and then the bias are added.
    ///
    /// # Safety
    /// - the CPU runs `ISA`;
    /// - `a` points to `kc · MR` readable f32 (an A panel) and `b` to `kc · NR` readable f32 (a B
    ///   panel);
    /// - `bias` is null or points to `nr` readable f32 (the tile's columns of the bias);
    /// - `mr ≤ MR`, `nr ≤ NR`, and `c` points to `mr` rows of `nr` writable f32 with row stride
    ///   `ldc` that no other thread accesses during the call.
    ///
    /// `prefetch` is where to start pulling `kc / 8` lines (of some later B block) into L2, one
    /// every 8 depths; any address will do, as a prefetch never faults.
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
    );
}

/// The problem size: `batch` independent `(m × k) · (k × n)` products.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub batch: usize,
    pub m: usize,
    pub k: usize,
    pub n: usize,
}

/// A read-only strided view of a `(batch, rows, cols)` operand inside `data`: element
/// `(t, i, j)` is `data[offset + t·batch_stride + i·row_stride + j·col_stride]`.
#[derive(Debug, Clone, Copy)]
pub struct MatRef<'a> {
    pub data: &'a [f32],
    pub offset: usize,
    pub batch_stride: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

impl MatRef<'_> {
    /// The largest index this view reads for a `(batch, rows, cols)` shape, or `None` if empty.
    fn last_index(&self, batch: usize, rows: usize, cols: usize) -> Option<usize> {
        if batch == 0 || rows == 0 || cols == 0 {
            return None;
        }
        Some(
            self.offset
                + (batch - 1) * self.batch_stride
                + (rows - 1) * self.row_stride
                + (cols - 1) * self.col_stride,
        )
    }

    /// An error naming `operand` unless every element of a `(batch, rows, cols)` shape is inside
    /// the slice.
    fn check_bounds(
        &self,
        operand: &'static str,
        batch: usize,
        rows: usize,
        cols: usize,
    ) -> Result<(), GemmError> {
        match self.last_index(batch, rows, cols) {
            Some(index) if index >= self.data.len() => Err(GemmError::OutOfBounds {
                operand,
                index,
                len: self.data.len(),
            }),
            _ => Ok(()),
        }
    }

    /// Element `(i, j)` of the matrix starting at `base` (a batch element's offset).
    #[inline(always)]
    fn at(&self, base: usize, i: usize, j: usize) -> f32 {
        self.data[base + i * self.row_stride + j * self.col_stride]
    }
}

/// One thread's share of the output: batch elements × rows × columns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Part {
    pub batches: Range<usize>,
    pub rows: Range<usize>,
    pub cols: Range<usize>,
}

/// Splits `dims` into disjoint parts of the output for `threads` threads. Small products stay
/// whole; batches of small products are shared by batch element; a large product is split along
/// n (each part packs only its own columns of B, the weight in `x · Wᵀ`) unless n is too narrow,
/// then along m, in whole tiles of `isa`'s kernel. Above [`FINE_SPLIT_MIN_FLOPS`] there are two to
/// four parts per thread.
pub fn plan(isa: Isa, dims: Dims, threads: usize) -> Vec<Part> {
    let (mr, nr) = isa.tile();
    let Dims { batch, m, k, n } = dims;
    let whole = Part {
        batches: 0..batch,
        rows: 0..m,
        cols: 0..n,
    };
    let gemm_flops = 2 * m * n * k;
    if threads <= 1 || batch * gemm_flops < PARALLEL_MIN_FLOPS {
        return vec![whole];
    }
    let fine = batch * gemm_flops >= FINE_SPLIT_MIN_FLOPS;
    let parts = if fine { 2 * threads } else { threads };
    if batch >= parts && (gemm_flops < SPLIT_GEMM_MIN_FLOPS || batch % parts == 0) {
        return split(batch, parts, 1)
            .into_iter()
            .map(|batches| Part {
                batches,
                rows: 0..m,
                cols: 0..n,
            })
            .collect();
    }
    let n_tiles = n.div_ceil(nr);
    let m_tiles = m.div_ceil(mr);
    if n_tiles >= 2 * parts || n_tiles >= m_tiles {
        let parts = if fine {
            threads * (n_tiles / (threads * MIN_PART_COLS.div_ceil(nr))).clamp(2, 4)
        } else {
            parts
        };
        split(n, parts, nr)
            .into_iter()
            .map(|cols| Part {
                batches: 0..batch,
                rows: 0..m,
                cols,
            })
            .collect()
    } else {
        split(m, parts, mr)
            .into_iter()
            .map(|rows| Part {
                batches: 0..batch,
                rows,
                cols: 0..n,
            })
            .collect()
    }
}

/// `0..len` in at most `parts` contiguous ranges whose starts are multiples of `align`, as even
/// as the alignment allows; empty ranges are dropped.
fn split(len: usize, parts: usize, align: usize) -> Vec<Range<usize>> {
    let units = len.div_ceil(align);
    let parts = parts.min(units).max(1);
    (0..parts)
        .map(|p| {
            let start = (units * p / parts * align).min(len);
            let end = (units * (p + 1) / parts * align).min(len);
            start..end
        })
        .filter(|r| !r.is_empty())
        .collect()
}

/// `c = a · b (+ bias)` for every batch element with `isa`'s kernel, shared over the `threads`
/// threads of candle's CPU pool ([`pool_threads`]); `bias` (n values) is added to every row in the
/// store of the last depth block, so it costs no pass of its own over `c` and rounds as adding it
/// to the product would.
///
/// Checks that the views and the bias stay inside their slices and that the CPU runs `isa`, so the
/// unchecked loads below are sound.
pub fn gemm(
    isa: Isa,
    dims: Dims,
    a: MatRef,
    b: MatRef,
    bias: Option<&[f32]>,
    threads: usize,
) -> Result<Vec<f32>, GemmError> {
    match isa {
        Isa::Avx512 => product::<avx512::Avx512>(dims, a, BSource::View(b), bias, threads),
        Isa::Avx2 => product::<avx2::Avx2>(dims, a, BSource::View(b), bias, threads),
    }
}

/// `c = a · b (+ bias)` as [`gemm`], with `b` packed in advance ([`PackedB::new`], whose kernel runs
/// the product): the product only
/// reads its blocks, and prefetches the next one into L2 while it uses the current one. `dims.k`
/// and `dims.n` must be `b`'s and `dims.batch` 1.
pub fn gemm_packed(
    dims: Dims,
    a: MatRef,
    b: &PackedB,
    bias: Option<&[f32]>,
    threads: usize,
) -> Result<Vec<f32>, GemmError> {
    if (dims.batch, dims.k, dims.n) != (1, b.k, b.n) {
        return Err(GemmError::Packed {
            k: b.k,
            n: b.n,
            batch: dims.batch,
            got_k: dims.k,
        });
    }
    match b.isa {
        Isa::Avx512 => product::<avx512::Avx512>(dims, a, BSource::Packed(b), bias, threads),
        Isa::Avx2 => product::<avx2::Avx2>(dims, a, BSource::Packed(b), bias, threads),
    }
}

/// The operand B of a product: a strided view packed block by block as the product goes, or packed
/// whole in advance.
#[derive(Clone, Copy)]
enum BSource<'a> {
    View(MatRef<'a>),
    Packed(&'a PackedB),
}

/// [`gemm`] and [`gemm_packed`] with the kernel `K` (a [`PackedB`] in `b` is packed for it).
fn product<K: Kernel>(
    dims: Dims,
    a: MatRef,
    b: BSource,
    bias: Option<&[f32]>,
    threads: usize,
) -> Result<Vec<f32>, GemmError> {
    K::ISA.require()?;
    if let BSource::Packed(packed) = b
        && packed.isa != K::ISA
    {
        return Err(GemmError::Unsupported {
            reason: "a weight packed for one kernel cannot run on another",
        });
    }
    a.check_bounds("a", dims.batch, dims.m, dims.k)?;
    if let BSource::View(b) = b {
        b.check_bounds("b", dims.batch, dims.k, dims.n)?;
    }
    if let Some(bias) = bias
        && bias.len() < dims.n
    {
        return Err(GemmError::OutOfBounds {
            operand: "bias",
            index: dims.n - 1,
            len: bias.len(),
        });
    }
    let len = dims.batch * dims.m * dims.n;
    if len == 0 || dims.k == 0 {
        let mut c = vec![0f32; len];
        if let Some(bias) = bias {
            for row in c.chunks_exact_mut(dims.n) {
                row.copy_from_slice(&bias[..dims.n]);
            }
        }
        return Ok(c);
    }
    // Not zeroed first: the first depth block's store writes every element (the parts cover the
    // output), and a zeroing pass over a fresh output cost 2 % of the 3B prefix.
    let mut c: Vec<f32> = Vec::with_capacity(len);
    let parts = plan(K::ISA, dims, threads);
    let out = OutPtr(c.as_mut_ptr());
    if !shares_a::<K>(dims, &b, &parts) {
        // SAFETY: `c` has room for batch·m·n elements and outlives the call; the parts from `plan`
        // are disjoint; the views were bounds-checked above and the CPU runs K (checked above).
        run_tasks(parts.len(), |i| unsafe {
            run_part::<K>(dims, &a, &b, bias, None, out, &parts[i])
        });
    } else {
        // SAFETY: as above.
        unsafe { run_parts_sharing_a::<K>(dims, &a, &b, bias, out, &parts) };
    }
    // SAFETY: the parts cover all batch·m·n elements (`plan`), and `run_part` writes each of them
    // (the store of depth block 0 does not read the tile) before any is read.
    unsafe { c.set_len(len) };
    Ok(c)
}

/// Packs A whole once ([`pack_a_shared`]) and runs the parts on it.
///
/// # Safety
/// As [`run_part`] for each of `parts`, which are disjoint and all have every row of A.
unsafe fn run_parts_sharing_a<K: Kernel>(
    dims: Dims,
    a: &MatRef,
    b: &BSource,
    bias: Option<&[f32]>,
    out: OutPtr<f32>,
    parts: &[Part],
) {
    let run_shared = |buf: &mut AlignedBuf| {
        let packed = buf.get(packed_a_len::<K>(dims));
        // SAFETY: the CPU runs K and `a` is in bounds (caller); `packed` has the length
        // `pack_a_shared` needs.
        unsafe { pack_a_shared::<K>(dims, a, packed) };
        let packed = &*packed;
        // SAFETY: the caller's invariants, and `packed` holds all of A, packed by `pack_a_shared`.
        run_tasks(parts.len(), |i| unsafe {
            run_part::<K>(dims, a, b, bias, Some(packed), out, &parts[i])
        });
    };
    if packed_a_len::<K>(dims) <= SHARED_A_KEEP {
        SHARED_A.with_borrow_mut(run_shared);
    } else {
        run_shared(&mut AlignedBuf::new());
    }
}

/// Whether A is packed once for the whole product, before the parts run, rather than by each part
/// for each of its column blocks: worth it when several parts (or column blocks) share A's rows.
/// Each part would otherwise pack all of A again, which for the vision tower's products is more
/// packing than the weight itself.
fn shares_a<K: Kernel>(dims: Dims, b: &BSource, parts: &[Part]) -> bool {
    let whole_rows = parts
        .iter()
        .all(|p| p.rows == (0..dims.m) && p.batches == (0..dims.batch));
    let packings: usize = parts
        .iter()
        .map(|p| p.cols.len().div_ceil(b.block_cols::<K>()))
        .sum();
    whole_rows && packings > 1
}

/// Rows of A padded to whole micro-panels.
fn padded_rows<K: Kernel>(m: usize) -> usize {
    m.div_ceil(K::MR) * K::MR
}

/// The length of A packed whole: every batch element's rows, padded to MR, at every depth.
fn packed_a_len<K: Kernel>(dims: Dims) -> usize {
    dims.batch * padded_rows::<K>(dims.m) * dims.k
}

/// Where A's depth block starting at `pc` of batch element `t` begins in the whole packing: the
/// blocks are laid out one after the other, each `padded_rows(m) × kc` in MR-row panels, so row
/// panel `i / MR` of that block starts `i · kc` further on.
fn packed_a_block<K: Kernel>(dims: Dims, t: usize, pc: usize) -> usize {
    padded_rows::<K>(dims.m) * (t * dims.k + pc)
}

/// Packs all of A into `dst` (length [`packed_a_len`]) in the layout of [`packed_a_block`], in tasks
/// of MC rows by one depth block shared over candle's CPU pool.
///
/// # Safety
/// The CPU runs K, `a` was bounds-checked for `dims`, and `dst` has length
/// [`packed_a_len`]`(dims)`.
unsafe fn pack_a_shared<K: Kernel>(dims: Dims, a: &MatRef, dst: &mut [f32]) {
    let Dims { batch, m, k, .. } = dims;
    let (row_blocks, depth_blocks) = (m.div_ceil(K::MC), k.div_ceil(KC));
    let tasks = batch * depth_blocks * row_blocks;
    let out = OutPtr(dst.as_mut_ptr());
    let run = |task: usize| {
        let (t, rest) = (
            task / (depth_blocks * row_blocks),
            task % (depth_blocks * row_blocks),
        );
        let (pc, ic) = (rest / row_blocks * KC, rest % row_blocks * K::MC);
        let (kc, mc) = (KC.min(k - pc), K::MC.min(m - ic));
        let start = packed_a_block::<K>(dims, t, pc) + ic * kc;
        // SAFETY: the tasks' ranges are disjoint (distinct blocks, or distinct rows of one block) and
        // end inside `dst`: the block holds padded_rows(m)·kc values and ic + mc.div_ceil(MR)·MR ≤
        // padded_rows(m). The CPU runs K and `a` is in bounds (caller).
        unsafe {
            let panels =
                std::slice::from_raw_parts_mut(out.get().add(start), mc.div_ceil(K::MR) * K::MR * kc);
            pack_a::<K>(panels, a, a.offset + t * a.batch_stride, ic, mc, pc, kc);
        }
    };
    run_tasks(tasks, run);
}

/// The threads of candle's CPU pool, the calling thread included: what [`gemm`] shares a product over.
pub fn pool_threads() -> usize {
    candle_core::utils::barrier_pool().n_workers() + 1
}

thread_local! {
    /// Packing buffers reused by each thread across calls: (A block, B block).
    static PACK: RefCell<(AlignedBuf, AlignedBuf)> = const { RefCell::new((AlignedBuf::new(), AlignedBuf::new())) };
    /// All of A packed once, shared by the parts of one product (see [`shares_a`]); it lives on the
    /// thread that calls [`gemm`], and holds at most [`SHARED_A_KEEP`] values.
    static SHARED_A: RefCell<AlignedBuf> = const { RefCell::new(AlignedBuf::new()) };
}

/// A growable f32 buffer whose working slice starts on a 64-byte (cache-line) boundary, so every
/// packed row of a panel is one or two whole cache lines.
struct AlignedBuf {
    raw: Vec<f32>,
}

impl AlignedBuf {
    /// f32 values in a cache line: the most the start of the slice moves by.
    const LANES: usize = 16;

    const fn new() -> Self {
        Self { raw: Vec::new() }
    }

    /// A zero-initialised-once, 64-byte-aligned slice of `len` elements (contents unspecified).
    fn get(&mut self, len: usize) -> &mut [f32] {
        if self.raw.len() < len + Self::LANES {
            self.raw = vec![0f32; len + Self::LANES];
        }
        let skip = self.skip();
        &mut self.raw[skip..skip + len]
    }

    /// The first `len` elements of the aligned slice [`AlignedBuf::get`] gave.
    fn slice(&self, len: usize) -> &[f32] {
        let skip = self.skip();
        &self.raw[skip..skip + len]
    }

    /// Elements skipped at the start to reach a 64-byte boundary (at most [`AlignedBuf::LANES`]).
    fn skip(&self) -> usize {
        self.raw.as_ptr().align_offset(64).min(Self::LANES)
    }
}

/// Runs one part of the product on the calling thread, packing its own blocks of A unless
/// `packed_a` holds all of A already.
///
/// # Safety
/// - the CPU runs K, and a [`PackedB`] in `b` was packed for K;
/// - `a` and `b` were bounds-checked for `dims` (every element they address is inside the slice),
///   and `bias`, if any, holds at least `dims.n` values;
/// - `packed_a`, if any, is A packed by [`pack_a_shared`] for `dims`;
/// - `c` points to `dims.batch · dims.m · dims.n` writable f32 (row-major `(batch, m, n)`), and no
///   other thread reads or writes the elements of `part` while this runs.
unsafe fn run_part<K: Kernel>(
    dims: Dims,
    a: &MatRef,
    b: &BSource,
    bias: Option<&[f32]>,
    packed_a: Option<&[f32]>,
    c: OutPtr<f32>,
    part: &Part,
) {
    let Dims { m, k, n, .. } = dims;
    let (mr_max, nr_max) = (K::MR, K::NR);
    let block_cols = b.block_cols::<K>();
    PACK.with_borrow_mut(|(abuf, bbuf)| {
        let kc_max = k.min(KC);
        let a_len = if packed_a.is_some() {
            0
        } else {
            K::MC.min(part.rows.len()).div_ceil(mr_max) * mr_max * kc_max
        };
        let a_own = abuf.get(a_len);
        let b_len = match b {
            BSource::View(_) => block_cols.min(part.cols.len()).div_ceil(nr_max) * nr_max * kc_max,
            BSource::Packed(_) => 0,
        };
        let b_own = bbuf.get(b_len);
        for t in part.batches.clone() {
            let a_base = a.offset + t * a.batch_stride;
            let c_batch = t * m * n;
            // Blocks go depth first within each column block: a packed B's next block is the next
            // depth of these columns, or the first depth of the next columns.
            let mut blocks = part
                .cols
                .clone()
                .step_by(block_cols)
                .flat_map(|jc| (0..k).step_by(KC).map(move |pc| (jc, pc)))
                .peekable();
            while let Some((jc, pc)) = blocks.next() {
                let next_block = blocks.peek().copied();
                let nc = block_cols.min(part.cols.end - jc);
                let kc = KC.min(k - pc);
                let (b_block, next): (&[f32], &[f32]) = match b {
                    BSource::View(view) => {
                        // SAFETY: the CPU runs K and the view is in bounds (caller).
                        unsafe {
                            pack_b::<K>(b_own, view, view.offset + t * view.batch_stride, pc, kc, jc, nc)
                        };
                        (&*b_own, &[])
                    }
                    BSource::Packed(packed) => {
                        let next = next_block.map_or(&[][..], |(jn, pn)| {
                            packed.block(pn, jn, block_cols.min(part.cols.end - jn))
                        });
                        (packed.block(pc, jc, nc), next)
                    }
                };
                // Each micro-kernel call prefetches one line per 8 depths of the next block, so
                // the block is in L2 by the time the calls on this one are done, given NR / 2
                // or more A panels (AVX-512: 16 panels, 192 rows; AVX2: 8 panels, 48 rows; the
                // LLM's prompt of three views has 226).
                let pf_step = kc.div_ceil(8) * 16;
                let mut pf = 0;
                for ic in part.rows.clone().step_by(K::MC) {
                    let mc = K::MC.min(part.rows.end - ic);
                    // The rows ic.. of this depth block, packed, whichever buffer holds them.
                    let a_block = match packed_a {
                        Some(all) => &all[packed_a_block::<K>(dims, t, pc) + ic * kc..],
                        None => {
                            // SAFETY: the CPU runs K and `a` is in bounds (caller).
                            unsafe { pack_a::<K>(a_own, a, a_base, ic, mc, pc, kc) };
                            &*a_own
                        }
                    };
                    // The A micro-panel (MR × KC) stays in L1 while the B micro-panels of the
                    // block stream from L2 past it. (The other order, B's micro-panel in L1 and A's
                    // streaming, measured the same with the AVX2 kernel on the LLM's products.)
                    for ir in (0..mc).step_by(mr_max) {
                        let mr = mr_max.min(mc - ir);
                        let a_panel = &a_block[ir * kc..(ir + mr_max) * kc];
                        for jr in (0..nc).step_by(nr_max) {
                            let nr = nr_max.min(nc - jr);
                            let b_panel = &b_block[jr * kc..(jr + nr_max) * kc];
                            let tile = c_batch + (ic + ir) * n + jc + jr;
                            // The bias is added once, by the last depth block's store, after the
                            // partial sums: the same rounding as adding it to the product.
                            let tile_bias = match bias {
                                Some(bias) if pc + kc == k => bias[jc + jr..].as_ptr(),
                                _ => std::ptr::null(),
                            };
                            // Past the next block (or without one) the kernel prefetches its own
                            // B panel, which is in L2 already.
                            let prefetch = if pf < next.len() {
                                next[pf..].as_ptr()
                            } else {
                                b_panel.as_ptr()
                            };
                            pf += pf_step;
                            // SAFETY: the CPU runs K (caller); the panels hold kc·MR and kc·NR
                            // elements (sliced just above); ic + ir + mr ≤ m and jc + jr + nr ≤ n,
                            // so the tile's mr rows of nr elements (row stride n) lie inside
                            // row-major c and its nr bias values inside the bias (n values,
                            // caller); the tile is inside this part, which no other thread touches
                            // (caller); `prefetch` is inside `next` or the B panel, and only
                            // prefetched.
                            unsafe {
                                K::micro_kernel(
                                    kc,
                                    a_panel.as_ptr(),
                                    b_panel.as_ptr(),
                                    c.get().add(tile),
                                    n,
                                    mr,
                                    nr,
                                    pc > 0,
                                    tile_bias,
                                    prefetch,
                                )
                            }
                        }
                    }
                }
            }
        }
    })
}

impl BSource<'_> {
    /// Columns of one B block for the kernel K.
    fn block_cols<K: Kernel>(&self) -> usize {
        match self {
            BSource::View(_) => K::NC,
            BSource::Packed(_) => K::NC_PACKED,
        }
    }
}

/// A `(k × n)` operand B packed once, for every product it takes part in: a linear layer's weight
/// at inference (`B = Wᵀ`). The layout is that of the blocks [`gemm`] packs as it goes, all of them
/// one after the other: depth block `pc` starts at `pc · n_pad`, and in it the NR-column panel `r`
/// (NR values for each of the block's `kc` depths) at `r · NR · kc`, NR being the tile width of
/// the kernel it is packed for. Any NR-aligned range of columns of a depth block is then one
/// contiguous run. The data starts on a cache line ([`AlignedBuf`]), so no vector load of a panel
/// straddles two lines (a large `Vec` from the allocator starts 16 bytes past a page).
pub struct PackedB {
    data: AlignedBuf,
    k: usize,
    n: usize,
    isa: Isa,
}

impl std::fmt::Debug for PackedB {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedB")
            .field("k", &self.k)
            .field("n", &self.n)
            .field("isa", &self.isa)
            .finish_non_exhaustive()
    }
}

impl PackedB {
    /// Packs `b` (one `(k × n)` matrix, any strides) for `isa`'s kernel, sharing the work over
    /// candle's CPU pool.
    pub fn new(isa: Isa, b: MatRef, k: usize, n: usize) -> Result<Self, GemmError> {
        match isa {
            Isa::Avx512 => Self::pack::<avx512::Avx512>(b, k, n),
            Isa::Avx2 => Self::pack::<avx2::Avx2>(b, k, n),
        }
    }

    fn pack<K: Kernel>(b: MatRef, k: usize, n: usize) -> Result<Self, GemmError> {
        K::ISA.require()?;
        b.check_bounds("b", 1, k, n)?;
        let n_pad = n.div_ceil(K::NR) * K::NR;
        let mut data = AlignedBuf::new();
        let out = OutPtr(data.get(n_pad * k).as_mut_ptr());
        let depth_blocks = k.div_ceil(KC);
        run_tasks(depth_blocks, |i| {
            let pc = i * KC;
            let kc = KC.min(k - pc);
            // SAFETY: the depth blocks are disjoint ranges of `data` (n_pad·kc values from
            // pc·n_pad); the CPU runs K and `b` is in bounds (checked above).
            unsafe {
                let block = std::slice::from_raw_parts_mut(out.get().add(pc * n_pad), n_pad * kc);
                pack_b::<K>(block, &b, b.offset, pc, kc, 0, n);
            }
        });
        Ok(Self {
            data,
            k,
            n,
            isa: K::ISA,
        })
    }

    /// The kernel it is packed for (the one its products run).
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// The depth of B (rows).
    pub fn k(&self) -> usize {
        self.k
    }

    /// The width of B (columns).
    pub fn n(&self) -> usize {
        self.n
    }

    /// The panels of depth block `pc` for columns `jc..jc + nc` (`jc` a multiple of NR).
    fn block(&self, pc: usize, jc: usize, nc: usize) -> &[f32] {
        let nr = self.isa.tile().1;
        let kc = KC.min(self.k - pc);
        let start = pc * self.n.div_ceil(nr) * nr + jc * kc;
        &self.data.slice(self.n.div_ceil(nr) * nr * self.k)[start..start + nc.div_ceil(nr) * nr * kc]
    }
}

/// Packs rows `i0..i0 + mc`, depth `p0..p0 + kc` of A into MR-row panels: panel `r` holds, for
/// each depth `p`, the MR values `a[i0 + r·MR + i][p0 + p]`, zero past the last row.
///
/// # Safety
/// The CPU runs K.
unsafe fn pack_a<K: Kernel>(
    dst: &mut [f32],
    a: &MatRef,
    base: usize,
    i0: usize,
    mc: usize,
    p0: usize,
    kc: usize,
) {
    let mr_max = K::MR;
    for (r, panel) in dst
        .chunks_exact_mut(mr_max * kc)
        .take(mc.div_ceil(mr_max))
        .enumerate()
    {
        let row0 = i0 + r * mr_max;
        let rows = mr_max.min(mc - r * mr_max);
        if a.col_stride == 1 {
            // Row-major A (activations): each row is a run of kc contiguous values; transposing
            // LANES × LANES blocks in registers writes the zero rows past `rows` too.
            let mut runs: [&[f32]; 16] = [&[]; 16];
            for (i, run) in runs.iter_mut().enumerate().take(rows) {
                let start = base + (row0 + i) * a.row_stride + p0;
                *run = &a.data[start..start + kc];
            }
            // SAFETY: the CPU runs K (caller).
            unsafe { K::transpose_into(&runs[..rows], kc, panel, mr_max, mr_max) };
            continue;
        } else if a.row_stride == 1 && rows == mr_max {
            // Column-major A (a transposed activation): each depth is MR contiguous values.
            for p in 0..kc {
                let start = base + (p0 + p) * a.col_stride + row0;
                panel[p * mr_max..(p + 1) * mr_max].copy_from_slice(&a.data[start..start + mr_max]);
            }
        } else {
            for p in 0..kc {
                for i in 0..rows {
                    panel[p * mr_max + i] = a.at(base, row0 + i, p0 + p);
                }
            }
        }
        if rows < mr_max {
            for p in 0..kc {
                panel[p * mr_max + rows..(p + 1) * mr_max].fill(0.0);
            }
        }
    }
}

/// Packs depth `p0..p0 + kc`, columns `j0..j0 + nc` of B into NR-column panels: panel `r` holds,
/// for each depth `p`, the NR values `b[p0 + p][j0 + r·NR + j]`, zero past the last column.
///
/// # Safety
/// The CPU runs K.
unsafe fn pack_b<K: Kernel>(
    dst: &mut [f32],
    b: &MatRef,
    base: usize,
    p0: usize,
    kc: usize,
    j0: usize,
    nc: usize,
) {
    let (nr_max, lanes) = (K::NR, K::LANES);
    for (r, panel) in dst
        .chunks_exact_mut(nr_max * kc)
        .take(nc.div_ceil(nr_max))
        .enumerate()
    {
        let col0 = j0 + r * nr_max;
        let cols = nr_max.min(nc - r * nr_max);
        if b.col_stride == 1 {
            // Row-major B: each depth is a run of contiguous values.
            for p in 0..kc {
                let start = base + (p0 + p) * b.row_stride + col0;
                panel[p * nr_max..p * nr_max + cols].copy_from_slice(&b.data[start..start + cols]);
            }
        } else if b.row_stride == 1 {
            // B = Wᵀ of a row-major weight W (out, in): column j of B is row j of W, a contiguous
            // run; each LANES-column part of the panel is a LANES × LANES block transposition
            // (zero columns past `cols` included).
            for first in (0..nr_max).step_by(lanes) {
                let mut runs: [&[f32]; 16] = [&[]; 16];
                let count = cols.saturating_sub(first).min(lanes);
                for (j, run) in runs.iter_mut().enumerate().take(count) {
                    let start = base + (col0 + first + j) * b.col_stride + p0;
                    *run = &b.data[start..start + kc];
                }
                // SAFETY: the CPU runs K (caller).
                unsafe { K::transpose_into(&runs[..count], kc, &mut panel[first..], nr_max, lanes) };
            }
            continue;
        } else {
            for p in 0..kc {
                for j in 0..cols {
                    panel[p * nr_max + j] = b.at(base, p0 + p, col0 + j);
                }
            }
        }
        if cols < nr_max {
            for p in 0..kc {
                panel[p * nr_max + cols..(p + 1) * nr_max].fill(0.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_covers_the_range_with_aligned_starts() {
        assert_eq!(split(100, 2, 32), vec![0..64, 64..100]);
        assert_eq!(split(10, 4, 32), vec![0..10]);
        assert_eq!(split(7, 3, 1), vec![0..2, 2..4, 4..7]);
    }

    #[test]
    fn plan_keeps_small_products_whole_and_splits_large_ones_once() {
        let small = Dims {
            batch: 1,
            m: 8,
            k: 8,
            n: 8,
        };
        assert_eq!(plan(Isa::Avx512, small, 2).len(), 1);
        let linear = Dims {
            batch: 1,
            m: 226,
            k: 2048,
            n: 2048,
        };
        let cols: Vec<_> = plan(Isa::Avx512, linear, 2).into_iter().map(|p| p.cols).collect();
        assert_eq!(cols, vec![0..512, 512..1024, 1024..1536, 1536..2048]);
        // A wide product gets four parts per thread, a 3420-wide one three (each ≥ 16 tiles).
        let gate = Dims { n: 11008, ..linear };
        assert_eq!(plan(Isa::Avx512, gate, 2).len(), 8);
        let vision_up = Dims {
            m: 768,
            k: 1280,
            n: 3420,
            ..linear
        };
        assert_eq!(plan(Isa::Avx512, vision_up, 2).len(), 6);
        let tall = Dims {
            batch: 1,
            m: 4096,
            k: 64,
            n: 40,
        };
        assert_eq!(plan(Isa::Avx512, tall, 2)[1].rows, 2052..4096);
        let windows = Dims {
            batch: 48,
            m: 64,
            k: 80,
            n: 64,
        };
        assert_eq!(plan(Isa::Avx512, windows, 2)[1].batches, 24..48);
    }
}
