//! Counter-based randomness (SPEC §5): every random quantity of a training draw — noise ε, time τ and the
//! binding target set — is a pure function of `(seed, step, global sample id, repeat index, stream)`, so that
//! `kv_repeat`, gradient accumulation, resuming and the number of ranks change nothing but speed.
//!
//! The generator is SplitMix64 over a key that mixes the counters; each key gives an independent stream.
//!
//! ```
//! use bridgevla_actions::rng::{DrawKey, Stream};
//! let key = DrawKey { seed: 7, step: 3, sample: 12, repeat: 1 };
//! let a: Vec<f32> = key.stream(Stream::Noise).normals(4);
//! let b: Vec<f32> = key.stream(Stream::Noise).normals(4);
//! assert_eq!(a, b); // the same counters give the same draw, wherever and whenever it is computed
//! assert_ne!(a, DrawKey { repeat: 2, ..key }.stream(Stream::Noise).normals(4));
//! let tau = key.stream(Stream::Time).flow_time();
//! assert!((0.001..=1.0).contains(&tau));
//! ```

/// What a stream is used for; part of the key so that noise and time never share bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Noise = 1,
    Time = 2,
    Targets = 3,
    /// Data order (shuffling, mixture sampling).
    Data = 4,
}

/// The counters that identify one draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DrawKey {
    pub seed: u64,
    pub step: u64,
    pub sample: u64,
    pub repeat: u64,
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl DrawKey {
    pub fn stream(&self, stream: Stream) -> CounterRng {
        let mut h = splitmix(self.seed);
        for v in [self.step, self.sample, self.repeat, stream as u64] {
            h = splitmix(h ^ v);
        }
        CounterRng { state: h }
    }
}

/// A SplitMix64 stream.
#[derive(Debug, Clone)]
pub struct CounterRng {
    state: u64,
}

impl CounterRng {
    pub fn from_seed(seed: u64) -> Self {
        CounterRng {
            state: splitmix(seed),
        }
    }

    /// A stream that starts from a raw state (for generators that derive their own states).
    pub fn from_state(state: u64) -> Self {
        CounterRng { state }
    }

    /// The raw state: the seed state advanced once per draw.
    pub fn state(&self) -> u64 {
        self.state
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in (0, 1], safe for logarithms.
    fn uniform_open(&mut self) -> f64 {
        1.0 - self.uniform()
    }

    /// Standard normal values (Box–Muller, both outputs used).
    pub fn normals(&mut self, n: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(n + 1);
        while out.len() < n {
            let r = (-2.0 * self.uniform_open().ln()).sqrt();
            let theta = 2.0 * std::f64::consts::PI * self.uniform();
            out.push((r * theta.cos()) as f32);
            out.push((r * theta.sin()) as f32);
        }
        out.truncate(n);
        out
    }

    /// τ = 0.999·Beta(1.5, 1) + 0.001 (SPEC §5). Beta(1.5, 1) has CDF x^1.5, so x = u^(1/1.5).
    pub fn flow_time(&mut self) -> f32 {
        (0.999 * self.uniform_open().powf(1.0 / 1.5) + 0.001) as f32
    }

    /// An index drawn with the given (non-negative, not all zero) weights.
    pub fn categorical(&mut self, weights: &[f64]) -> usize {
        let total: f64 = weights.iter().sum();
        let mut u = self.uniform() * total;
        for (i, w) in weights.iter().enumerate() {
            if u < *w {
                return i;
            }
            u -= w;
        }
        weights.iter().rposition(|w| *w > 0.0).unwrap_or(0)
    }

    /// A uniform index below `n` (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.uniform() * n as f64) as usize).min(n.saturating_sub(1))
    }
}
