//! The two ALOHA tasks of the ACT paper, as in `gym-aloha` 0.1.5: initial states, reward stages and the
//! scripted experts.
//!
//! - **Initial states** ([`AlohaSetup::new`]): the wheel's `sample_box_pose` / `sample_insertion_pose`
//!   ranges, drawn from our seeded generator (the same distribution, not numpy's stream): cube at
//!   x ∈ [0, 0.2], y ∈ [0.4, 0.6], z = 0.05; peg at x ∈ [0.1, 0.2], socket at x ∈ [−0.2, −0.1], both
//!   y ∈ [0.4, 0.6], z = 0.05, all upright (they drop onto the table in the first frames).
//! - **Reward stages** ([`RewardGeoms::stage`], `gym_aloha/tasks/sim.py`), from MuJoCo's contact list:
//!   transfer cube — 1 the right gripper's `10_right_gripper_finger` touches `red_box`, 2 … and the box
//!   is off the `table`, 3 the left gripper's `10_left_gripper_finger` touches it, 4 … and it is off the
//!   table; insertion — 1 the right finger touches `red_peg` and the left finger a `socket-*` wall,
//!   2 … with neither on the table, 3 peg touches socket with neither on the table, 4 peg touches `pin`.
//!   An episode succeeds when it reaches stage 4 at some frame (ACT's `max reward == 4`).
//! - **Experts** ([`AlohaSetup::plan`]): ACT's `scripted_policy.py` waypoints (frame times at 50 Hz,
//!   end-effector positions and orientations, gripper), linearly interpolated, expressed in our
//!   end-effector frame (`sim.rs`): an ACT mocap quaternion `q` is `q` for the left gripper and
//!   `q · Rz(π)` for the right (the right arm's base is turned half a turn). Two changes, both for the
//!   kinematic grasp: grippers close at the start of a closing segment and open at the end of an
//!   opening one (the original ramps a physical gripper across the segment; a kinematic hold has no
//!   ramp, and the handover needs the right gripper closed until the left one has the cube), and the
//!   insertion's final approach ends at ±4.5 cm from the meeting point instead of ±5 cm, because the
//!   original's last centimetre came from the compliant weld pushing the peg home.
//!
//! ```
//! use bridgevla_sim::aloha::{AlohaSetup, AlohaTask};
//! let s = AlohaSetup::new(AlohaTask::TransferCube, 3);
//! let p = s.objects[0].translation.vector;
//! assert!((0.0..=0.2).contains(&p.x) && (0.4..=0.6).contains(&p.y) && p.z == 0.05);
//! assert_eq!(s.objects, AlohaSetup::new(AlohaTask::TransferCube, 3).objects);
//! ```

use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::AlohaTask;
use super::sim::AlohaSim;
use crate::error::{Result, SimError};
use crate::geom::lerp_pose;
use crate::rng::SimRng;
use crate::tasks::heldout::{clear_of, heldout_start};
use crate::tasks::{Plan, PlanFrame};

/// Frames of one episode (the original `episode_len` of both sim tasks: 8 s at 50 Hz).
pub const EPISODE_FRAMES: usize = 400;
/// The stage that counts as success.
pub const MAX_STAGE: u8 = 4;

/// One episode's initial state.
#[derive(Debug, Clone, PartialEq)]
pub struct AlohaSetup {
    pub task: AlohaTask,
    pub seed: u64,
    /// World poses of the task's objects (cube; or peg, socket) as sampled.
    pub objects: Vec<Isometry3<f64>>,
    pub instruction: String,
}

fn sample(rng: &mut SimRng, x: (f64, f64), y: (f64, f64)) -> Isometry3<f64> {
    let px = rng.uniform(x.0, x.1);
    let py = rng.uniform(y.0, y.1);
    Isometry3::translation(px, py, 0.05)
}

impl AlohaSetup {
    /// The training initial state of `seed` (what `sim collect --seed` draws).
    pub fn new(task: AlohaTask, seed: u64) -> Self {
        // A per-task stream, so that the same seed gives unrelated layouts across tasks.
        let rng = SimRng::new(seed).fork(train_salt(task));
        Self::from_rng(task, seed, rng)
    }

    /// The held-out initial state of trial `trial` under evaluation layout seed `layout_seed`: the same
    /// distribution as [`AlohaSetup::new`], on a stream that shares no state with any training seed's
    /// below 2³² (the guard of the benchmark's `LayoutMode::Heldout`, for ALOHA's few draws), so an
    /// evaluation never replays a collected episode's layout. `seed` is then `layout_seed`.
    pub fn heldout(task: AlohaTask, layout_seed: u64, trial: u64) -> Self {
        let h = heldout_start(
            HELDOUT_DOMAIN,
            layout_seed,
            trial,
            train_salt(task),
            clear_of_training,
        );
        Self::from_rng(task, layout_seed, SimRng::from_fork_state(h))
    }

    fn from_rng(task: AlohaTask, seed: u64, mut rng: SimRng) -> Self {
        let objects = match task {
            AlohaTask::TransferCube => vec![sample(&mut rng, (0.0, 0.2), (0.4, 0.6))],
            AlohaTask::Insertion => vec![
                sample(&mut rng, (0.1, 0.2), (0.4, 0.6)),
                sample(&mut rng, (-0.2, -0.1), (0.4, 0.6)),
            ],
        };
        Self {
            task,
            seed,
            objects,
            instruction: task.instruction().to_string(),
        }
    }

    /// A simulation in this initial state, from the assets in `dir`.
    pub fn sim(&self, dir: &super::assets::AssetDir) -> Result<AlohaSim> {
        AlohaSim::new(self.task, dir, &self.objects)
    }

    /// The scripted expert's plan from the initial state of `sim`: [`EPISODE_FRAMES`] frames.
    pub fn plan(&self, sim: &AlohaSim) -> Plan {
        let start = sim.eef_poses();
        let o = |i: usize, d: [f64; 3]| self.objects[i].translation.vector + Vector3::from(d);
        let (left, right) = match self.task {
            AlohaTask::TransferCube => {
                let meet = Vector3::new(0.0, 0.5, 0.25);
                let m = |d: [f64; 3]| meet + Vector3::from(d);
                let meet_left = rot(Vector3::x(), 90.0);
                let pick = act_quat(1, rot(Vector3::y(), -60.0));
                let id = UnitQuaternion::identity();
                (
                    vec![
                        wp(0, start[0], false),
                        wp(100, at(m([-0.1, 0.0, -0.02]), meet_left), true),
                        wp(260, at(m([0.02, 0.0, -0.02]), meet_left), true),
                        wp(310, at(m([0.02, 0.0, -0.02]), meet_left), false),
                        wp(360, at(m([-0.1, 0.0, -0.02]), id), false),
                        wp(400, at(m([-0.1, 0.0, -0.02]), id), false),
                    ],
                    vec![
                        wp(0, start[1], false),
                        wp(90, at(o(0, [0.0, 0.0, 0.08]), pick), true),
                        wp(130, at(o(0, [0.0, 0.0, -0.015]), pick), true),
                        wp(170, at(o(0, [0.0, 0.0, -0.015]), pick), false),
                        wp(200, at(m([0.05, 0.0, 0.0]), pick), false),
                        wp(220, at(meet, pick), false),
                        wp(310, at(meet, pick), true),
                        wp(360, at(m([0.1, 0.0, 0.0]), pick), true),
                        wp(400, at(m([0.1, 0.0, 0.0]), pick), true),
                    ],
                )
            }
            AlohaTask::Insertion => {
                let meet = Vector3::new(0.0, 0.5, 0.15);
                let m = |d: [f64; 3]| meet + Vector3::from(d);
                let lift_right = 0.00715;
                let ql = act_quat(0, rot(Vector3::y(), 60.0));
                let qr = act_quat(1, rot(Vector3::y(), -60.0));
                (
                    vec![
                        wp(0, start[0], false),
                        wp(120, at(o(1, [0.0, 0.0, 0.08]), ql), true),
                        wp(170, at(o(1, [0.0, 0.0, -0.03]), ql), true),
                        wp(220, at(o(1, [0.0, 0.0, -0.03]), ql), false),
                        wp(285, at(m([-0.1, 0.0, 0.0]), ql), false),
                        wp(340, at(m([-0.045, 0.0, 0.0]), ql), false),
                        wp(400, at(m([-0.045, 0.0, 0.0]), ql), false),
                    ],
                    vec![
                        wp(0, start[1], false),
                        wp(120, at(o(0, [0.0, 0.0, 0.08]), qr), true),
                        wp(170, at(o(0, [0.0, 0.0, -0.03]), qr), true),
                        wp(220, at(o(0, [0.0, 0.0, -0.03]), qr), false),
                        wp(285, at(m([0.1, 0.0, lift_right]), qr), false),
                        wp(340, at(m([0.045, 0.0, lift_right]), qr), false),
                        wp(400, at(m([0.045, 0.0, lift_right]), qr), false),
                    ],
                )
            }
        };
        let frames = (0..EPISODE_FRAMES)
            .map(|t| {
                let (pl, gl) = interpolate(&left, t + 1);
                let (pr, gr) = interpolate(&right, t + 1);
                PlanFrame {
                    pose: [pl, pr],
                    grip: [gl, gr],
                }
            })
            .collect();
        Plan { frames }
    }
}

/// The salt of a task's training stream (`SimRng::new(seed).fork(salt)`).
fn train_salt(task: AlohaTask) -> u64 {
    0xA10A + task as u64
}

/// Separates the held-out stream's hashing from every other use of `SimRng::new(seed)`.
const HELDOUT_DOMAIN: u64 = 0x414C_4F48_4148_4C44;

/// Draws either way within which a held-out stream must not meet a training stream: a layout takes at
/// most 4 (insertion), plus the one `fork` discards.
const GUARD_DRAWS: u64 = 16;

/// Whether a stream from raw state `h` shares no state, within [`GUARD_DRAWS`], with the training stream
/// of any seed below 2³² of either task (collection counts seeds up from small integers).
fn clear_of_training(h: u64) -> bool {
    clear_of(h, AlohaTask::ALL.iter().map(|&t| train_salt(t)), GUARD_DRAWS)
}

/// An ACT waypoint: frame time (50 Hz), end-effector pose, gripper open (ACT's 1) or closed (0).
#[derive(Debug, Clone, Copy)]
struct Waypoint {
    t: usize,
    pose: Isometry3<f64>,
    open: bool,
}

fn wp(t: usize, pose: Isometry3<f64>, open: bool) -> Waypoint {
    Waypoint { t, pose, open }
}

fn at(p: Vector3<f64>, q: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(p), q)
}

fn rot(axis: Vector3<f64>, deg: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians())
}

/// An ACT mocap orientation as our end-effector orientation of `side` (see the module docs).
fn act_quat(side: usize, q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    if side == 0 {
        q
    } else {
        q * rot(Vector3::z(), 180.0)
    }
}

/// Pose (linear in position, slerp in rotation) and gripper (true = closed) at frame time `t`.
fn interpolate(path: &[Waypoint], t: usize) -> (Isometry3<f64>, bool) {
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        if t <= b.t {
            let s = (t.saturating_sub(a.t)) as f64 / (b.t - a.t).max(1) as f64;
            // Closing starts with the segment, opening waits for its end (module docs).
            let closed = !b.open || (!a.open && t < b.t);
            return (lerp_pose(&a.pose, &b.pose, s.clamp(0.0, 1.0)), closed);
        }
    }
    let last = path[path.len() - 1];
    (last.pose, !last.open)
}

/// The geoms the original reward functions name, resolved once per scene.
#[derive(Debug, Clone)]
pub struct RewardGeoms {
    task: AlohaTask,
    table: usize,
    /// `red_box` or `red_peg`.
    object: usize,
    /// `socket-1` … `socket-4` (insertion only).
    socket: Vec<usize>,
    pin: Option<usize>,
    /// `vx300s_left/10_left_gripper_finger`, `vx300s_right/10_right_gripper_finger`.
    left_finger: usize,
    right_finger: usize,
}

impl RewardGeoms {
    pub fn resolve(task: AlohaTask, m: &MjModel) -> Result<Self> {
        let g = |n: &str| {
            m.name_to_id(MjtObjBase::mjOBJ_GEOM, n)
                .ok_or_else(|| SimError::MissingName {
                    kind: "geom",
                    name: n.to_string(),
                })
        };
        let (object, socket, pin) = match task {
            AlohaTask::TransferCube => (g("red_box")?, Vec::new(), None),
            AlohaTask::Insertion => (
                g("red_peg")?,
                (1..=4)
                    .map(|i| g(&format!("socket-{i}")))
                    .collect::<Result<Vec<_>>>()?,
                Some(g("pin")?),
            ),
        };
        Ok(Self {
            task,
            table: g("table")?,
            object,
            socket,
            pin,
            left_finger: g("vx300s_left/10_left_gripper_finger")?,
            right_finger: g("vx300s_right/10_right_gripper_finger")?,
        })
    }

    /// The original `get_reward` of the current contacts of `sim`, in 0..=4.
    pub fn stage(&self, sim: &AlohaSim) -> u8 {
        let touch = |a: usize, b: usize| sim.touching(a, b);
        match self.task {
            AlohaTask::TransferCube => {
                let left = touch(self.object, self.left_finger);
                let right = touch(self.object, self.right_finger);
                let table = touch(self.object, self.table);
                let mut r = 0;
                if right {
                    r = 1;
                }
                if right && !table {
                    r = 2; // lifted
                }
                if left {
                    r = 3; // attempted transfer
                }
                if left && !table {
                    r = 4; // transferred
                }
                r
            }
            AlohaTask::Insertion => {
                let right = touch(self.object, self.right_finger);
                let left = self.socket.iter().any(|&s| touch(s, self.left_finger));
                let peg_table = touch(self.object, self.table);
                let socket_table = self.socket.iter().any(|&s| touch(s, self.table));
                let peg_socket = self.socket.iter().any(|&s| touch(self.object, s));
                let pin = self.pin.is_some_and(|p| touch(self.object, p));
                let mut r = 0;
                if left && right {
                    r = 1; // touch both
                }
                if left && right && !peg_table && !socket_table {
                    r = 2; // grasp both
                }
                if peg_socket && !peg_table && !socket_table {
                    r = 3; // peg and socket touching
                }
                if pin {
                    r = 4; // inserted
                }
                r
            }
        }
    }
}

/// What one episode reached.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeOutcome {
    pub task: String,
    pub seed: u64,
    /// The stage after every frame.
    pub stages: Vec<u8>,
    /// The highest stage reached.
    pub highest: u8,
    pub success: bool,
}

/// Runs the scripted expert of `task` on seed `seed` through [`AlohaSim::frame`], the same call a
/// policy's targets go through.
pub fn run_expert(task: AlohaTask, seed: u64, dir: &super::assets::AssetDir) -> Result<EpisodeOutcome> {
    let setup = AlohaSetup::new(task, seed);
    let mut sim = setup.sim(dir)?;
    let plan = setup.plan(&sim);
    let mut stages = Vec::with_capacity(plan.len());
    for f in &plan.frames {
        sim.frame(f.pose, f.grip);
        stages.push(sim.stage());
    }
    let highest = stages.iter().copied().max().unwrap_or(0);
    Ok(EpisodeOutcome {
        task: task.name().to_string(),
        seed,
        stages,
        highest,
        success: highest >= MAX_STAGE,
    })
}
