//! # bridgevla-serve
//!
//! Serving policies to robots over openpi's websocket protocol, so that robot stacks already written
//! against `openpi-client` drive bridgevla unchanged (SPEC §9).
//!
//! Brief overview:
//! - [`wire`] — msgpack frames with openpi's numpy-array encoding.
//! - [`protocol`] — the request ([`Observation`]) and reply layouts, with validation that names the bad key.
//! - [`server`] — the websocket server with `/healthz`, request batching across clients, error frames
//!   (text + close 1011), a connection limit and a graceful drain; any [`Policy`] plugs in.
//! - [`signals`] — SIGTERM / SIGINT caught, so that `bridgevla serve` drains and exits 0.
//! - [`model_policy`] — a trained checkpoint as the server's [`Policy`] ([`ModelPolicy`]).
//! - [`client`] — a blocking client ([`PolicyClient`]).
//! - [`replay`] — a recorded episode replayed against a server: latency percentiles and action error
//!   (`bridgevla client --replay`).
//! - [`bench`] — server overhead (round trip minus model time) and requests/s over loopback
//!   (`bridgevla bench serve`).
//! - [`execution`] — temporal ensembling of absolute poses and re-expression of a chunk's remainder for
//!   real-time chunking (whose inpainting happens inside the model's sampler: `prev_actions`, `delay`).

pub mod bench;
pub mod client;
pub mod execution;
pub mod model_policy;
pub mod protocol;
pub mod replay;
pub mod server;
pub mod signals;
pub mod wire;

pub use bridgevla_actions::TemporalEnsemble;
pub use client::{ClientError, PolicyClient, Reply};
pub use execution::reexpress_remainder;
pub use model_policy::ModelPolicy;
pub use protocol::{ACTION_COLUMNS, ImageU8, Observation, PolicyOutput, RequestError};
pub use replay::{ReplayConfig, ReplayReport, replay};
pub use server::{DrainReport, Policy, ServerConfig, ServerHandle, spawn};
pub use signals::TerminationSignals;
