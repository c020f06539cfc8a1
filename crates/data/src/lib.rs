//! Episodes and datasets: EgoDex, LeRobot and vision-language readers and writers, converters,
//! pooled statistics and the training loader. Everything here produces plain buffers (no tensors);
//! actions are computed from poses at load time with `bridgevla-actions` (SPEC §7).
//!
//! Owned by the data-layer issue; this crate is a placeholder until it lands.
