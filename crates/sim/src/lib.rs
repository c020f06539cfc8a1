//! Simulation: procedural MuJoCo scenes, the paper's bi-manual tasks with scripted experts, robot and
//! human embodiments, data collection and closed-loop evaluation against a policy.
//!
//! Brief overview:
//! - [`scene`] — a [`scene::Layout`] (table, fixtures, objects, head camera, two effectors) and its MJCF.
//! - [`physics::Sim`] — the compiled scene, stepped one 15 Hz control frame at a time from end-effector
//!   targets and gripper commands: the robot's two 7-DoF arms ([`arm`]) follow them through
//!   [`ik`] (damped least squares on MuJoCo's Jacobians); human hands are mocap-driven. Grasps are
//!   kinematic holds that the robot makes only when both fingers touch the object (MuJoCo contacts).
//! - [`render::Renderer`] — offscreen EGL rendering of the head and wrist cameras.
//! - [`tasks`] — the paper's 15 tasks and "put {object} into {container}": layouts, scripted experts,
//!   progress scores and success tests.
//! - [`embodiment`] — the human embodiment: hand rotations, estimator noise, a moving head.
//! - [`collect`] — expert episodes into the data layer's episodes / LeRobot datasets; [`perturb`] pushes a
//!   robot expert off its plan once and records its recovery (DART-style demonstrations).
//! - [`dagger`] — on-policy corrections: a policy drives, the expert takes over and is recorded (DAgger).
//! - [`policy`] and [`eval`] — the closed-loop `Policy` trait, chunked execution with replanning, results
//!   per task and group as JSON and Markdown, each success rate with its 95 % Wilson interval
//!   ([`interval`]); every trial on its own held-out layout ([`tasks::LayoutMode::Heldout`]) or on the
//!   paper's two fixed scenes.
//! - [`vl`] — vision-language question–answer pairs from scene state.
//! - [`aloha`] — the ACT paper's ALOHA tasks (`aloha_transfer_cube`, `aloha_insertion`) on the original
//!   ViperX 300s scenes from the `gym-aloha` wheel: 6-DoF IK, contact-based reward stages, ACT's experts.
//! - [`bench`] — the expert success sweep and collection throughput (examples `sweep`, `bench`).
//!
//! Building needs MuJoCo 3.17.0's `libmujoco.so` (the release `mujoco-rs` 7.0.0 binds), which
//! `scripts/setup_mujoco.sh` unpacks from PyPI's `mujoco` wheel; export
//! `MUJOCO_DYNAMIC_LINK_DIR=$HOME/.cache/bridgevla/mujoco-3.17.0/lib` (and put it on `LD_LIBRARY_PATH`
//! for binaries outside this crate). Rendering is offscreen EGL (Mesa's software rasterizer on CPU).
//!
//! Simplifications, on purpose: the arms are driven kinematically in joint space (positions written, no
//! torque control), a grasp freezes the held object's pose relative to the gripper once both fingers
//! touch it (see [`physics`]), and only the fingers collide (with graspable things), so arm links pass
//! through furniture and "close" tasks push through a grasped handle.

pub mod aloha;
pub mod arm;
pub mod bench;
pub mod collect;
pub mod dagger;
pub mod embodiment;
pub mod error;
pub mod eval;
pub mod geom;
pub mod ik;
pub mod interval;
pub mod media;
pub mod perturb;
pub mod physics;
pub mod policy;
pub mod render;
pub mod rng;
pub mod scene;
pub mod tasks;
pub mod vl;

pub use error::{Result, SimError};
