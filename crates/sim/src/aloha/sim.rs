//! The running ALOHA scene: the wheel's MJCF (two ViperX 300s arms, table, task objects) compiled with
//! one added site per arm (the end-effector frame the IK tracks), stepped one [`FRAME_HZ`] Hz control
//! frame ([`SUBSTEPS`] × 2 ms) at a time from end-effector targets and gripper commands — the same
//! interface as [`crate::physics::Sim::frame`].
//!
//! - **End effector**: site `aloha_eef_l` / `aloha_eef_r` on `vx300s_*/gripper_link` at [`TCP_OFFSET`],
//!   the point between the fingertips that the original end-effector environment's mocap weld holds, with
//!   the gripper link's orientation (x = approach, y = finger axis).
//! - **Arms**: each frame the 6-DoF IK ([`crate::ik::ChainIk`], damped least squares on `mj_jacSite`)
//!   turns the target into joint values, warm-started from the current ones; over the substeps the joints
//!   move linearly there, written with matching velocities (a kinematic joint drive, as for our 7-DoF
//!   arms), so contacts see the arm's real motion.
//! - **Fingers**: the real slide joints `left_finger` / `right_finger` (range 21–57 mm), moved at
//!   [`FINGER_SPEED`] towards open or closed.
//!
//! Grasping is kinematic on contact, as in `physics.rs`, not the original's friction grasp. Why: with
//! the wheel's actuators (position servos with kp 10–1600 against joint frictionloss 30–60) the arms
//! track IK targets with pose-dependent errors of centimetres, and under our kinematic arm drive the
//! physical two-finger grasp let the cube slip out on the lift on each of the seeds we tried (a Python
//! prototype on the same scenes; the original only reaches its success rates with a stiff mocap weld
//! on the gripper, whose joint trajectories it then replays). A
//! kinematic hold keeps one grasp model across the benchmark, so a policy trained on both sees the same
//! gripper. After a close command the fingers close until *both* of them touch the same object (MuJoCo
//! contacts of the wheel's finger meshes, penetration at most one substep's travel), then stop, and the
//! object's pose relative to the end effector is frozen. The other gripper can take a held object over
//! (the transfer-cube handover): the first gripper then holds nothing but stays stopped until it opens.
//! Opening releases the object to the physics. A held object does not yield to what it meets (the peg
//! ends the insertion overlapping the pin by about a centimetre). Because the fingers stay where they touched, the
//! contacts the original reward stages test (`red_box`–`10_right_gripper_finger`, ...) persist while
//! an object is held, so the success checks stay contact-based as in the originals.
//!
//! ```
//! use bridgevla_sim::aloha::sim::{FRAME_HZ, SUBSTEPS, eef_site, arm_prefix};
//! // 50 Hz frames of ten 2 ms physics steps, as the original environments.
//! assert_eq!(1.0 / (FRAME_HZ * SUBSTEPS as f64), 0.002);
//! assert_eq!((arm_prefix(1), eef_site(1)), ("vx300s_right", "aloha_eef_r"));
//! ```

use std::rc::Rc;

use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Vector3};

use super::AlohaTask;
use super::assets::AssetDir;
use super::human::HumanBodies;
use super::render::CAMERAS;
use super::task::RewardGeoms;
use crate::error::{Result, SimError};
use crate::geom::{from_mujoco, quat_wxyz};
use crate::ik::{Chain, ChainIk, ChainSolution, IkConfig, site_pose};
use crate::scene::Embodiment;

/// Control rate: the original environments' (DT = 0.02 s).
pub const FRAME_HZ: f64 = 50.0;
/// Physics steps per frame (MuJoCo's default 2 ms timestep, which the wheel's scenes keep).
pub const SUBSTEPS: usize = 10;
/// Arm joints per side, in chain order.
pub const ARM_JOINTS: [&str; 6] = [
    "waist",
    "shoulder",
    "elbow",
    "forearm_roll",
    "wrist_angle",
    "wrist_rotate",
];
/// The original start posture of each arm (`START_ARM_POSE`), also the IK's nominal posture.
pub const START_ARM_POSE: [f64; 6] = [0.0, -0.96, 1.16, 0.0, -0.3, 0.0];
/// `left_finger` opening (metres) open and closed: the joint range (the original commands 58 / 18.4 mm,
/// beyond both ends, and lets the joint limit or the object stop the finger).
pub const FINGER_OPEN: f64 = 0.057;
pub const FINGER_CLOSED: f64 = 0.021;
/// The original start opening (`START_ARM_POSE`'s 22.39 mm: nearly closed).
pub const FINGER_START: f64 = 0.02239;
/// Finger travel per substep (metres): 0.6 m/s, closed to open in 6 frames.
pub const FINGER_SPEED: f64 = 0.0012;
/// The end-effector site in `gripper_link`'s frame: where the original mocap weld holds the gripper
/// (the offset between `mocap_left` and `vx300s_left/gripper_link` at the model's reference pose).
pub const TCP_OFFSET: [f64; 3] = [0.134706, 0.0, -0.00205];
/// IK residuals (metres, radians) above which a frame's warm-started solve is retried from the start
/// posture.
pub const RESTART_POS: f64 = 2e-3;
pub const RESTART_ROT: f64 = 2e-2;

/// The geom and site group of what is in the model but not drawn (MuJoCo draws groups 0–2 by default):
/// the end-effector sites, and a human scene's arms.
pub const HIDDEN_GROUP: i32 = 3;

/// MJCF prefix of arm `side` (0 = left, 1 = right).
pub fn arm_prefix(side: usize) -> &'static str {
    if side == 0 { "vx300s_left" } else { "vx300s_right" }
}

/// Name of the end-effector site added to arm `side`.
pub fn eef_site(side: usize) -> &'static str {
    if side == 0 { "aloha_eef_l" } else { "aloha_eef_r" }
}

#[derive(Debug, Clone, Copy)]
struct Slot {
    qpos: usize,
    dof: usize,
    body: usize,
}

/// The live simulation of one ALOHA task.
pub struct AlohaSim {
    task: AlohaTask,
    data: MjData<Rc<MjModel>>,
    ik: ChainIk,
    /// Arm joint values per side (what is written to `qpos`).
    q: [[f64; 6]; 2],
    /// qpos / dof addresses of the two finger slides per side ([left_finger, right_finger]).
    fingers: [[(usize, usize); 2]; 2],
    /// Actuator ids per side: six arm joints then the two fingers.
    actuators: [[usize; 8]; 2],
    /// The finger geoms per side: [`10_left_gripper_finger`, `10_right_gripper_finger`].
    finger_geoms: [[usize; 2]; 2],
    /// The task's free objects (cube; or peg, socket), in the wheel's order.
    objects: Vec<Slot>,
    /// `left_finger` opening per side.
    opening: [f64; 2],
    grip: [bool; 2],
    /// Object index held per side, with its pose in the end-effector frame.
    held: [Option<(usize, Isometry3<f64>)>; 2],
    /// A gripper whose object the other one took over: its fingers stay put until it opens.
    handed_over: [bool; 2],
    eef: [Isometry3<f64>; 2],
    targets: [Isometry3<f64>; 2],
    last_ik: [Option<ChainSolution>; 2],
    reward: RewardGeoms,
    /// A human scene's mocap head and hands (None: the robot's).
    human: Option<HumanBodies>,
    timestep: f64,
    frame: usize,
}

impl std::fmt::Debug for AlohaSim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AlohaSim")
            .field("task", &self.task)
            .field("frame", &self.frame)
            .field("held", &self.held)
            .finish()
    }
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str, what: &'static str) -> Result<usize> {
    model.name_to_id(kind, name).ok_or_else(|| SimError::MissingName {
        kind: what,
        name: name.to_string(),
    })
}

/// The task's scene from `dir`, with the end-effector sites added (and for a human the changes of
/// [`super::human`]), compiled.
pub fn load_model(task: AlohaTask, dir: &AssetDir, embodiment: Embodiment) -> Result<MjModel> {
    let path = dir.scene(task.scene_file())?;
    let compile = |e: &dyn std::fmt::Display| SimError::Compile {
        message: format!("{}: {e}", path.display()),
    };
    let mut spec = MjSpec::from_xml(&path).map_err(|e| compile(&e))?;
    for side in 0..2 {
        let link = format!("{}/gripper_link", arm_prefix(side));
        let body = spec
            .world_body_mut()
            .child_mut(&link)
            .ok_or_else(|| SimError::MissingName {
                kind: "body",
                name: link.clone(),
            })?;
        let site = body.add_site();
        site.set_name(eef_site(side)).map_err(|e| compile(&e))?;
        *site.pos_mut() = TCP_OFFSET;
        // Ours, not the scene's: not drawn.
        site.set_group(HIDDEN_GROUP);
    }
    if embodiment.is_human() {
        super::human::humanize(&mut spec)?;
    }
    spec.compile().map_err(|e| compile(&e))
}

impl AlohaSim {
    /// Compiles `task`'s scene from `dir` and puts it in the original initial state: both arms at
    /// `START_ARM_POSE`, the objects at `object_poses` (world frame, in the wheel's order).
    pub fn new(task: AlohaTask, dir: &AssetDir, object_poses: &[Isometry3<f64>]) -> Result<Self> {
        Self::with_embodiment(task, dir, object_poses, Embodiment::Robot)
    }

    /// [`AlohaSim::new`] for `embodiment`: a human scene draws hands and a head camera instead of the
    /// arms ([`super::human`]), which still move the objects.
    pub fn with_embodiment(
        task: AlohaTask,
        dir: &AssetDir,
        object_poses: &[Isometry3<f64>],
        embodiment: Embodiment,
    ) -> Result<Self> {
        let model = Rc::new(load_model(task, dir, embodiment)?);
        let m: &MjModel = &model;
        let mut chains = Vec::new();
        let mut fingers = [[(0, 0); 2]; 2];
        let mut actuators = [[0; 8]; 2];
        let mut finger_geoms = [[0; 2]; 2];
        for side in 0..2 {
            let p = arm_prefix(side);
            let joints: Vec<String> = ARM_JOINTS.iter().map(|j| format!("{p}/{j}")).collect();
            chains.push(Chain::resolve(m, &joints, eef_site(side), &START_ARM_POSE)?);
            let mut names = joints;
            let finger_names = [
                ("left_finger", "10_left_gripper_finger"),
                ("right_finger", "10_right_gripper_finger"),
            ];
            for (k, (joint, geom)) in finger_names.iter().enumerate() {
                let j = id(m, MjtObjBase::mjOBJ_JOINT, &format!("{p}/{joint}"), "joint")?;
                fingers[side][k] = (m.jnt_qposadr()[j] as usize, m.jnt_dofadr()[j] as usize);
                names.push(format!("{p}/{joint}"));
                finger_geoms[side][k] = id(m, MjtObjBase::mjOBJ_GEOM, &format!("{p}/{geom}"), "geom")?;
            }
            for (k, n) in names.iter().enumerate() {
                let j = id(m, MjtObjBase::mjOBJ_JOINT, n, "joint")? as i32;
                actuators[side][k] = m.actuator_trnid().iter().position(|t| t[0] == j).ok_or_else(|| {
                    SimError::MissingName {
                        kind: "actuator on joint",
                        name: n.clone(),
                    }
                })?;
            }
        }
        let mut objects = Vec::new();
        for (body, joint) in task.objects() {
            let b = id(m, MjtObjBase::mjOBJ_BODY, body, "body")?;
            let j = id(m, MjtObjBase::mjOBJ_JOINT, joint, "joint")?;
            objects.push(Slot {
                qpos: m.jnt_qposadr()[j] as usize,
                dof: m.jnt_dofadr()[j] as usize,
                body: b,
            });
        }
        if object_poses.len() != objects.len() {
            return Err(SimError::Invalid {
                op: "aloha_initial_state",
                message: format!(
                    "{task} has {} objects, got {} poses",
                    objects.len(),
                    object_poses.len()
                ),
            });
        }
        let timestep = m.ffi().opt.timestep;
        let mut ik = ChainIk::new(model.clone(), chains);
        ik.config = IkConfig {
            max_iterations: 100,
            ..IkConfig::default()
        };
        let reward = RewardGeoms::resolve(task, m)?;
        let human = embodiment
            .is_human()
            .then(|| HumanBodies::resolve(m))
            .transpose()?;
        let data = MjData::new(model);
        let mut sim = Self {
            task,
            data,
            ik,
            q: [START_ARM_POSE; 2],
            fingers,
            actuators,
            finger_geoms,
            objects,
            opening: [FINGER_START; 2],
            grip: [true, true],
            held: [None, None],
            handed_over: [false, false],
            eef: [Isometry3::identity(); 2],
            targets: [Isometry3::identity(); 2],
            last_ik: [None, None],
            reward,
            human,
            timestep,
            frame: 0,
        };
        for (i, p) in object_poses.iter().enumerate() {
            sim.set_object_pose(i, p);
        }
        sim.write_robot(&[[0.0; 6]; 2], [0.0; 2]);
        sim.settle();
        sim.targets = sim.eef;
        if sim.human.is_some() {
            // Until told otherwise, the head is where the top camera is and the hands hold the grippers' poses.
            let top = super::rollout::camera_pose(
                &sim,
                id(sim.model(), MjtObjBase::mjOBJ_CAMERA, CAMERAS[0], "camera")?,
            );
            let hands = sim.eef.map(|e| super::human::benchmark_frame(&e));
            sim.set_human(&top, &hands, sim.opening.map(super::human::closure))?;
        }
        Ok(sim)
    }

    pub fn task(&self) -> AlohaTask {
        self.task
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    pub fn data(&self) -> &MjData<Rc<MjModel>> {
        &self.data
    }

    pub(crate) fn data_mut(&mut self) -> &mut MjData<Rc<MjModel>> {
        &mut self.data
    }

    /// The head view's camera: the `top` camera, or a human scene's swaying `human_head`.
    pub fn head_camera(&self) -> Result<usize> {
        match &self.human {
            Some(h) => Ok(h.head_camera),
            None => id(self.model(), MjtObjBase::mjOBJ_CAMERA, CAMERAS[0], "camera"),
        }
    }

    /// Poses a human scene's head (MuJoCo camera convention) and hands (closed by `closure` ∈ [0, 1]),
    /// and brings the cameras and bodies up to date for rendering; the physics is untouched.
    pub fn set_human(
        &mut self,
        head: &Isometry3<f64>,
        hands: &[Isometry3<f64>; 2],
        closure: [f64; 2],
    ) -> Result<()> {
        let bodies = self.human.as_ref().ok_or_else(|| SimError::Invalid {
            op: "aloha set_human",
            message: "this ALOHA scene was built for the robot, not a human".into(),
        })?;
        bodies.write(&mut self.data, head, hands, closure);
        self.data.forward();
        Ok(())
    }

    pub fn frame_index(&self) -> usize {
        self.frame
    }

    /// End-effector poses [left, right] as reached (MuJoCo's pose of the `aloha_eef_*` sites).
    pub fn eef_poses(&self) -> [Isometry3<f64>; 2] {
        self.eef
    }

    /// Commanded end-effector poses of the latest frame (the start poses before the first).
    pub fn commanded(&self) -> [Isometry3<f64>; 2] {
        self.targets
    }

    /// Gripper commands (true = closed). The original episode starts with both grippers (nearly) closed.
    pub fn grip(&self) -> [bool; 2] {
        self.grip
    }

    /// `left_finger` opening per side (metres).
    pub fn opening(&self) -> [f64; 2] {
        self.opening
    }

    /// Arm joint values per side.
    pub fn arm_q(&self) -> [[f64; 6]; 2] {
        self.q
    }

    /// Which object (index in the task's order) each side holds.
    pub fn held(&self) -> [Option<usize>; 2] {
        [self.held[0].map(|h| h.0), self.held[1].map(|h| h.0)]
    }

    /// The latest frame's IK solution per side.
    pub fn ik_solution(&self, side: usize) -> Option<&ChainSolution> {
        self.last_ik[side].as_ref()
    }

    /// The IK solver (for tests and tools that want the ViperX chain's FK / IK directly).
    pub fn ik_mut(&mut self) -> &mut ChainIk {
        &mut self.ik
    }

    /// World pose of object `i`.
    pub fn object_pose(&self, i: usize) -> Isometry3<f64> {
        let q = self.data.qpos();
        let a = self.objects[i].qpos;
        from_mujoco(
            &[q[a], q[a + 1], q[a + 2]],
            &[q[a + 3], q[a + 4], q[a + 5], q[a + 6]],
        )
    }

    /// Whether geoms `a` and `b` are in MuJoCo's current contact list (either order), as the original
    /// reward functions test `(name1, name2) in all_contact_pairs`.
    pub fn touching(&self, a: usize, b: usize) -> bool {
        self.data.contact().iter().any(|c| {
            let (g1, g2) = (c.geom1 as usize, c.geom2 as usize);
            (g1 == a && g2 == b) || (g1 == b && g2 == a)
        })
    }

    /// The original environment's reward of the current state: the stage in 0..=4 (see `task.rs`).
    pub fn stage(&self) -> u8 {
        self.reward.stage(self)
    }

    /// Geom id by name.
    pub fn geom(&self, name: &str) -> Result<usize> {
        id(self.model(), MjtObjBase::mjOBJ_GEOM, name, "geom")
    }

    /// The finger geoms of `side`: [`10_left_gripper_finger`, `10_right_gripper_finger`].
    pub fn finger_geoms(&self, side: usize) -> [usize; 2] {
        self.finger_geoms[side]
    }

    fn set_object_pose(&mut self, i: usize, pose: &Isometry3<f64>) {
        let Slot { qpos: a, dof: d, .. } = self.objects[i];
        let t = pose.translation.vector;
        let q = quat_wxyz(&pose.rotation);
        let qpos = self.data.qpos_mut();
        qpos[a..a + 3].copy_from_slice(&[t.x, t.y, t.z]);
        qpos[a + 3..a + 7].copy_from_slice(&q);
        self.data.qvel_mut()[d..d + 6].fill(0.0);
    }

    /// Writes the arm joints and finger openings with the given joint and finger velocities, and the
    /// actuators' targets to match (so the servos add no force of their own during a step).
    fn write_robot(&mut self, arm_vel: &[[f64; 6]; 2], finger_vel: [f64; 2]) {
        for side in 0..2 {
            let chain = self.ik.chain(side);
            let (qpos, dof) = (chain.qpos.clone(), chain.dof.clone());
            for j in 0..6 {
                self.data.qpos_mut()[qpos[j]] = self.q[side][j];
                self.data.qvel_mut()[dof[j]] = arm_vel[side][j];
                self.data.ctrl_mut()[self.actuators[side][j]] = self.q[side][j];
            }
            // The right finger mirrors the left one (negative slide), as the original commands them.
            for (k, sign) in [1.0, -1.0].into_iter().enumerate() {
                let (a, d) = self.fingers[side][k];
                self.data.qpos_mut()[a] = sign * self.opening[side];
                self.data.qvel_mut()[d] = sign * finger_vel[side];
                self.data.ctrl_mut()[self.actuators[side][6 + k]] = sign * self.opening[side];
            }
        }
    }

    /// Held objects follow their grippers (call after kinematics of the written robot state).
    fn write_held(&mut self) {
        for side in 0..2 {
            if let Some((i, rel)) = self.held[side] {
                let p = site_pose(&self.data, self.ik.chain(side).site) * rel;
                self.set_object_pose(i, &p);
            }
        }
    }

    /// Makes the data consistent with the written state (kinematics, contacts) and reads the reached
    /// end-effector poses.
    fn settle(&mut self) {
        self.data.kinematics();
        self.write_held();
        self.data.forward();
        for side in 0..2 {
            self.eef[side] = site_pose(&self.data, self.ik.chain(side).site);
        }
    }

    /// Objects both fingers of `side` touch (MuJoCo contacts, penetrating or at contact).
    fn touched_by_both(&self, side: usize) -> Option<usize> {
        let m = self.data.model();
        let mut touched = [Vec::new(), Vec::new()];
        for c in self.data.contact() {
            if c.dist > 0.0 {
                continue;
            }
            let (g1, g2) = (c.geom1 as usize, c.geom2 as usize);
            for (k, &f) in self.finger_geoms[side].iter().enumerate() {
                let other = if g1 == f {
                    g2
                } else if g2 == f {
                    g1
                } else {
                    continue;
                };
                let body = m.geom_bodyid()[other] as usize;
                if let Some(i) = self.objects.iter().position(|o| o.body == body) {
                    touched[k].push(i);
                }
            }
        }
        touched[0].iter().copied().find(|i| touched[1].contains(i))
    }

    /// Runs one control frame: end effectors move to `targets`, grippers take `grip` (true = closed).
    pub fn frame(&mut self, mut targets: [Isometry3<f64>; 2], grip: [bool; 2]) {
        for (t, now) in targets.iter_mut().zip(&self.eef) {
            let finite = t.translation.vector.iter().all(|v| v.is_finite())
                && t.rotation.coords.iter().all(|v| v.is_finite());
            if !finite {
                // A non-finite command (a diverged policy) holds the effector where it is.
                *t = *now;
            }
        }
        for (side, &closed) in grip.iter().enumerate() {
            if !closed {
                // Opening releases what the gripper holds to the physics.
                self.held[side] = None;
                self.handed_over[side] = false;
            }
        }
        self.grip = grip;
        let q_from = self.q;
        let mut q_to = self.q;
        for side in 0..2 {
            let mut sol = self.ik.solve(side, &self.q[side], &targets[side]);
            if sol.pos_err > RESTART_POS || sol.rot_err > RESTART_ROT {
                // A stuck warm start (a joint limit, a wrist flip): a fresh solve from the start posture
                // usually finds the target; the arm then swings there within this frame.
                let fresh = self.ik.solve(side, &START_ARM_POSE, &targets[side]);
                let cost = |x: &ChainSolution| x.pos_err.powi(2) + x.rot_err.powi(2);
                if cost(&fresh) < cost(&sol) {
                    sol = fresh;
                }
            }
            q_to[side].copy_from_slice(&sol.q);
            self.last_ik[side] = Some(sol);
        }
        let dt = self.timestep;
        for k in 0..SUBSTEPS {
            let u = (k + 1) as f64 / SUBSTEPS as f64;
            let mut arm_vel = [[0.0; 6]; 2];
            let mut finger_vel = [0.0; 2];
            for side in 0..2 {
                for j in 0..6 {
                    let q = q_from[side][j] + (q_to[side][j] - q_from[side][j]) * u;
                    arm_vel[side][j] = (q - self.q[side][j]) / dt;
                    self.q[side][j] = q;
                }
                // A gripper that holds something (or handed it over) stays where its fingers touched.
                let stopped = self.grip[side] && (self.held[side].is_some() || self.handed_over[side]);
                if !stopped {
                    let goal = if self.grip[side] {
                        FINGER_CLOSED
                    } else {
                        FINGER_OPEN
                    };
                    let d = (goal - self.opening[side]).clamp(-FINGER_SPEED, FINGER_SPEED);
                    self.opening[side] += d;
                    finger_vel[side] = d / dt;
                }
            }
            self.write_robot(&arm_vel, finger_vel);
            self.data.kinematics();
            self.write_held();
            self.data.step();
            for side in 0..2 {
                if !self.grip[side] || self.held[side].is_some() || self.handed_over[side] {
                    continue;
                }
                // `step` judged contacts at the state written above, so they are the fingers' touches.
                if let Some(i) = self.touched_by_both(side) {
                    let other = 1 - side;
                    if self.held[other].is_some_and(|h| h.0 == i) {
                        self.held[other] = None;
                        self.handed_over[other] = true;
                    }
                    // The relative pose at the written state (before `step` integrated the object).
                    self.write_robot(&arm_vel, finger_vel);
                    self.data.kinematics();
                    let eef = site_pose(&self.data, self.ik.chain(side).site);
                    self.held[side] = Some((i, eef.inverse() * self.object_pose(i)));
                }
            }
        }
        // Leave the data consistent with the state (`step` integrated past the written joints), so site
        // poses, contacts for the reward stages, and renders all agree.
        self.write_robot(&[[0.0; 6]; 2], [0.0; 2]);
        self.settle();
        self.targets = targets;
        self.frame += 1;
    }

    /// World-frame translation helper.
    pub fn translate(p: &Isometry3<f64>, d: Vector3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts((p.translation.vector + d).into(), p.rotation)
    }
}
