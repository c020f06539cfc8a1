//! Serving: an openpi-compatible websocket policy server and client, and chunk execution helpers
//! (temporal ensembling, real-time chunking) (SPEC §9).
//!
//! Owned by the policy-server issue; this crate is a placeholder until it lands.
