//! The held-out evaluation layout stream: `(layout seed, trial, task)` → the generator a held-out layout
//! is drawn from. The layout distribution is the training one (same code path, same ranges, head offset,
//! 0..=2 distractors); only the generator states differ, and provably never meet a training layout's.
//!
//! Why it is disjoint. A training layout (`LayoutMode::Train { seed }`) draws from the SplitMix64 stream
//! that starts at `s = seed ^ SEED_XOR ^ salt(task)·G` and visits `s + i·G`, one state per draw. A
//! held-out stream starts at `h` and visits `h + j·G`. The two share a state only if `s = h + d·G` with
//! `|d|` at most the draws a layout takes. So for a candidate `h`, every `d` in `−MAX_DRAWS..=MAX_DRAWS`
//! and every task's salt names the one seed `(h + d·G) ^ SEED_XOR ^ salt·G` that could collide, and
//! [`clear_of_training`] requires it to be ≥ `TRAIN_SEED_LIMIT` (collection seeds are small integers); a
//! candidate that fails is rehashed (about 1 in 8000 do). As SplitMix64's output is a bijection of its
//! state, no held-out layout then draws a single 64-bit number that a training layout with a seed below
//! 2³² draws, of any task or embodiment, as long as layouts take at most `MAX_DRAWS` draws, which
//! `Setup::new` checks in debug builds (7000 layouts of the tests took a median of 17 and at most 647).
//!
//! ```
//! use bridgevla_sim::scene::Embodiment;
//! use bridgevla_sim::tasks::{LayoutMode, Setup, TaskKind};
//! let a = Setup::new(TaskKind::OpenDrawer, Embodiment::Robot, LayoutMode::Heldout { seed: 1, trial: 0 });
//! let b = Setup::new(TaskKind::OpenDrawer, Embodiment::Robot, LayoutMode::Heldout { seed: 1, trial: 0 });
//! let c = Setup::new(TaskKind::OpenDrawer, Embodiment::Robot, LayoutMode::Heldout { seed: 1, trial: 1 });
//! assert_eq!(a.layout, b.layout); // the same (seed, trial, task) is the same layout
//! assert_ne!(a.layout, c.layout);
//! ```

use super::TaskKind;
use crate::rng::{GOLDEN, SEED_XOR, SimRng};

/// Training seeds below this are guaranteed disjoint (collection and VL generation count up from small
/// integers).
pub(crate) const TRAIN_SEED_LIMIT: u64 = 1 << 32;

/// Draws a layout may take for the guarantee to hold (placement rejection sampling takes 2 per try, up
/// to 300 tries per object; layouts take 17 in the median, under 700 in the worst case seen). The guard's
/// cost grows with it: 16 × (2·MAX_DRAWS + 1) cheap checks per trial.
pub(crate) const MAX_DRAWS: u64 = 1 << 14;

/// Separates the held-out stream's hashing from every other use of `SimRng::new(seed)` (no other code
/// forks with it).
const HELDOUT_DOMAIN: u64 = 0x4845_4C44_4F55_5421;

/// The salt `LayoutMode::Train` forks its layout stream with; shared so the guard follows it.
pub(crate) fn train_salt(task: TaskKind) -> u64 {
    task as u64 + 1
}

/// Whether a stream starting at raw state `h` shares no state, within `MAX_DRAWS` draws either way, with
/// the layout stream of any training seed below `TRAIN_SEED_LIMIT` of any task.
pub(crate) fn clear_of_training(h: u64) -> bool {
    clear_of(h, TaskKind::ALL.iter().map(|&t| train_salt(t)), MAX_DRAWS)
}

/// Whether a stream starting at raw state `h` shares no state, within `max_draws` draws either way, with
/// the stream of any seed below `TRAIN_SEED_LIMIT` forked with one of `salts` (the module's argument, for
/// any family of training streams: the benchmark's tasks, the ALOHA scenes').
pub(crate) fn clear_of(h: u64, salts: impl Iterator<Item = u64> + Clone, max_draws: u64) -> bool {
    (-(max_draws as i64)..=max_draws as i64).all(|d| {
        let s = h.wrapping_add((d as u64).wrapping_mul(GOLDEN));
        salts
            .clone()
            .all(|salt| s ^ SEED_XOR ^ salt.wrapping_mul(GOLDEN) >= TRAIN_SEED_LIMIT)
    })
}

/// The raw start state of the held-out layout stream of `(seed, trial, task)`.
pub(crate) fn start_state(seed: u64, trial: u64, task: TaskKind) -> u64 {
    heldout_start(HELDOUT_DOMAIN, seed, trial, train_salt(task), clear_of_training)
}

/// The first state of the stream hashed from `(domain, seed, trial, salt)` that `clear` accepts.
pub(crate) fn heldout_start(
    domain: u64,
    seed: u64,
    trial: u64,
    salt: u64,
    clear: impl Fn(u64) -> bool,
) -> u64 {
    let mut h = SimRng::new(seed).fork(domain).fork(trial).fork(salt).next_u64();
    while !clear(h) {
        h = SimRng::from_fork_state(h).next_u64();
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_guard_rejects_states_on_a_training_stream() {
        for (seed, task) in [
            (0, TaskKind::OpenDrawer),
            (7, TaskKind::PickPlace),
            (u32::MAX as u64, TaskKind::OpenMicrowave),
        ] {
            let s = SimRng::new(seed).fork_state(train_salt(task));
            for d in [-(MAX_DRAWS as i64), -3, 0, 1, 40, MAX_DRAWS as i64] {
                let h = s.wrapping_add((d as u64).wrapping_mul(GOLDEN));
                assert!(!clear_of_training(h), "seed {seed} {task} shifted by {d}");
            }
        }
        // Just past the guarded seeds, and far enough along a stream, is clear.
        let s = SimRng::new(TRAIN_SEED_LIMIT + 5).fork_state(train_salt(TaskKind::OpenDrawer));
        assert!(clear_of_training(s));
    }

    #[test]
    fn held_out_streams_start_clear_and_are_distinct() {
        let mut seen = std::collections::HashSet::new();
        for seed in 0..4 {
            for trial in 0..20 {
                for task in TaskKind::ALL {
                    let h = start_state(seed, trial, task);
                    assert!(clear_of_training(h));
                    assert!(seen.insert(h), "({seed}, {trial}, {task}) repeats a stream");
                }
            }
        }
    }
}
