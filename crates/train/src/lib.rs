//! Training: TOML recipes for the three stages, AdamW with checkpointable state, atomic
//! checkpoints, metrics and plots, and data-parallel training (SPEC §5–§6).
//!
//! Owned by the training issue; this crate is a placeholder until it lands.
