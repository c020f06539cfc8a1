//! Simulation: procedural MuJoCo scenes, the paper's bi-manual tasks with scripted experts, robot and
//! human embodiments, data collection and closed-loop evaluation against a policy.
//!
//! Owned by the simulation issue; this crate is a placeholder until it lands.
