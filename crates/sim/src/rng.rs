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

impl SimRng {
    pub fn new(seed: u64) -> Self {
        Self(CounterRng::from_state(seed ^ 0x5DEE_CE66_D1CE_4E5B))
    }

    /// An independent stream for a sub-purpose (layout, noise, policy), so adding draws to one purpose
    /// never shifts the others.
    pub fn fork(&self, salt: u64) -> Self {
        let mut r = Self(CounterRng::from_state(
            self.0.state() ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        r.next_u64();
        r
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
