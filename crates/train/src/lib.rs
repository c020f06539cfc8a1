//! # bridgevla-train
//!
//! Training infrastructure for the three-stage recipe (SPEC §5–§6).
//!
//! Brief overview:
//! - [`rng`] (from `bridgevla-actions`) — counter-based draws keyed by (seed, step, sample, repeat), so that
//!   batching, accumulation,
//!   resuming and the number of ranks never change what is drawn.
//! - [`optim`] — AdamW with f32 master weights and checkpointable moments, global-norm clipping, gradient
//!   accumulation, EMA.
//! - [`schedule`] — warm-up + cosine learning rate.
//! - [`overrides`] — `--set key=value` on a TOML recipe.
//! - [`targets`] — the target set of each draw: supervision ∩ stage ∩ the binding draw for robot data.
//! - [`checkpoint`] — atomic, fsynced checkpoint folders with keep-last-N, sealed by a manifest of sizes
//!   and checksums that loading and resuming verify.
//! - [`metrics`] — `metrics.jsonl`, safe across crashes and resumes.
//! - [`plots`] — PNG loss curves per component.
//! - [`distributed`] — the `RANK`/`WORLD_SIZE` rendezvous and a TCP all-reduce for data-parallel training,
//!   with a timeout that names a dead or hung rank.
//! - `nccl` (feature `nccl`) — the same all-reduce device to device over NCCL on GPUs.
//!
//! - [`recipe`] — the TOML recipes of the three stages and their ablations (`base` + overrides).
//! - [`objective`] — the flow-matching and next-token losses of one forward pass, `Σ w·loss / B_global`.
//! - [`vl_mixture`] — vision-language samples of the co-training mixture.
//! - [`trainer`] — the loop: accumulation, all-reduce, clipping, EMA, non-finite skips, checkpoints, logs.
//! - [`bench`] — the training-step benchmark with its time split.
//! - [`memory`] — the memory model of a training step (`bench memory`): peak bytes per rank, broken down.

pub mod bench;
pub mod checkpoint;
pub mod distributed;
pub mod error;
pub mod memory;
pub mod metrics;
#[cfg(feature = "nccl")]
pub mod nccl;
pub mod objective;
pub mod open_loop;
pub mod optim;
pub mod recipe;
pub mod trainer;
pub mod vl_mixture;
/// Counter-based draws (they live with the actions so that data, model and training share them).
pub use bridgevla_actions::rng;
pub mod overrides;
pub mod plots;

pub mod schedule;
pub mod targets;
