//! A deterministic generator (the actions crate's SplitMix64) for layouts, noise and jitter, so that a seed
//! fully determines an episode on every platform without pulling in `rand`.
//!
//! ```
//! use bridgevla_sim::rng::SimRng;
//! let mut a = SimRng::new(7);
//! let mut b = SimRng::new(7);
//! assert_eq!(a.next_u64(), b.next_u64());
//! let u = a.uniform(-1.0, 1.0);
//! assert!((-1.0..1.0).contains(&u));
//! ```

use bridgevla_actions::rng::CounterRng;

/// SplitMix64 (the actions crate's [`CounterRng`]) with the helpers scene generation wants; the seed
/// and fork states are this crate's, so layouts stay what they were.
#[derive(Debug, Clone)]
pub struct SimRng(CounterRng);

/// [`SimRng::new`]'s whitening: a seed's state is `seed ^ SEED_XOR`.
pub(crate) const SEED_XOR: u64 = 0x5DEE_CE66_D1CE_4E5B;

/// SplitMix64's per-draw state increment (the actions crate's generator adds it before every output), also
/// [`SimRng::fork`]'s salt multiplier.
pub(crate) const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// GOLDEN⁻¹ mod 2⁶⁴ (GOLDEN is odd), by Newton's iteration `x ← x(2 − Gx)`: x = G is right to 3 bits
/// (G² ≡ 1 mod 8), and each step doubles that, so five steps give all 64.
const GOLDEN_INV: u64 = {
    let mut x = GOLDEN;
    let mut i = 0;
    while i < 5 {
        x = x.wrapping_mul(2u64.wrapping_sub(GOLDEN.wrapping_mul(x)));
        i += 1;
    }
    x
};

impl SimRng {
    pub fn new(seed: u64) -> Self {
        Self(CounterRng::from_state(seed ^ SEED_XOR))
    }

    /// An independent stream for a sub-purpose (layout, noise, policy), so adding draws to one purpose
    /// never shifts the others.
    pub fn fork(&self, salt: u64) -> Self {
        Self::from_fork_state(self.fork_state(salt))
    }

    /// The raw state `fork(salt)` starts from, before the draw it discards: its stream then visits
    /// `fork_state + i·GOLDEN`, i ≥ 1, one state per draw.
    pub(crate) fn fork_state(&self, salt: u64) -> u64 {
        self.0.state() ^ salt.wrapping_mul(GOLDEN)
    }

    /// The stream `fork` makes from a raw start state (one draw discarded, as `fork` does).
    pub(crate) fn from_fork_state(state: u64) -> Self {
        let mut r = Self(CounterRng::from_state(state));
        r.next_u64();
        r
    }

    /// Draws taken since the stream was at raw state `start` (each draw adds GOLDEN to the state).
    pub(crate) fn draws_since(&self, start: u64) -> u64 {
        self.0.state().wrapping_sub(start).wrapping_mul(GOLDEN_INV)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Standard normal by Box–Muller.
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(1e-300);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.unit() * n as f64) as usize % n.max(1)
    }

    pub fn coin(&mut self, p: f64) -> bool {
        self.unit() < p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_draw_advances_the_state_by_golden_and_draws_since_counts_them() {
        assert_eq!(GOLDEN.wrapping_mul(GOLDEN_INV), 1);
        let start = 0x1234_5678_9ABC_DEF0;
        let mut r = SimRng(CounterRng::from_state(start));
        for _ in 0..37 {
            r.unit();
        }
        assert_eq!(r.0.state(), start.wrapping_add(37u64.wrapping_mul(GOLDEN)));
        assert_eq!(r.draws_since(start), 37);
        let f = SimRng::new(9).fork(4);
        assert_eq!(
            f.draws_since(SimRng::new(9).fork_state(4)),
            1,
            "fork discards one draw"
        );
    }
}
